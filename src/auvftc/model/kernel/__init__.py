"""The compiled kernels of the plant model (SPEC §1; docs/performance.md).

``plant_rk4.c`` (:data:`SOURCE`) is the fixed-step RK4 of one communication step:
``substeps`` RK4 steps with tau, d_c and w held, with or without a constant current --
what :meth:`auvftc.model.plant.Plant._integrate` does for ``integrator = "rk4"`` on the
reference path (pure-Python floats, the oracle; ``PlantConfig.kernel = "reference"``).
It is linked into the standalone C plant core (``standalone/c/plant_core.c``), which the
plant's fast path runs whole through ctypes (:mod:`auvftc.model.kernel.core`); the C
code follows the Python expressions term by term, so both paths give the same state to
the last bit (tests/test_plant_core.py).

:func:`pack_vehicle` is the vehicle layout every compiled kernel of this package reads
(the plant core's, the MPC's and the dual EKF's, :mod:`auvftc.controllers.kernel`,
:mod:`auvftc.observers.kernel`): ``V_*`` in ``auv_dynamics.h``, the model header the C
kernels include.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..vehicle import VehicleParams

__all__ = ["SOURCE", "VEH_SIZE", "pack_vehicle"]

SOURCE = Path(__file__).resolve().parent / "plant_rk4.c"
#: length of the packed vehicle constants (m11, m22, m23, M^-1, D_lin, D_quad)
VEH_SIZE = 24


def pack_vehicle(p: VehicleParams) -> np.ndarray:
    """(24,) m11, m22, m23 [kg, kg, kg m], M^-1 (9, row-major), D_lin (9), D_quad (3)."""
    return np.concatenate(([p.M[0, 0], p.M[1, 1], p.M[1, 2]], np.ravel(p.M_inv),
                           np.ravel(p.D_lin), np.ravel(p.D_quad))).astype(float)

