"""The compiled fast path of the plant's fixed-step RK4 (SPEC §1; docs/performance.md).

:class:`PlantKernel` wraps ``plant_rk4.c``: one ctypes call integrates one communication
step, ``substeps`` RK4 steps with tau, d_c and w held, with or without a constant current
-- what :meth:`auvftc.model.plant.Plant._integrate` does for ``integrator = "rk4"`` on
the reference path (pure-Python floats, kept unchanged as the oracle;
``PlantConfig.kernel = "reference"``). The C code follows the Python expressions term by
term, so both paths give the same state to the last bit (tests/test_fast_observer_plant.py).
The library is compiled once per source hash (:mod:`auvftc.clib`); :func:`plant_kernel`
returns None and the reason when it cannot be had, and the plant then runs the
reference path.

:func:`pack_vehicle` is the vehicle layout every compiled kernel of this package reads
(also the MPC's and the dual EKF's, :mod:`auvftc.controllers.kernel`,
:mod:`auvftc.observers.kernel`): ``V_*`` in ``auv_dynamics.h``, the model header the
three C kernels include.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

from ...clib import KernelObject, address, load_function, warn_fallback
from ..vehicle import VehicleParams

__all__ = ["SOURCE", "VEH_SIZE", "PlantKernel", "plant_kernel", "pack_vehicle"]

SOURCE = Path(__file__).resolve().parent / "plant_rk4.c"
#: length of the packed vehicle constants (m11, m22, m23, M^-1, D_lin, D_quad)
VEH_SIZE = 24
#: offsets of the input vector (IN_* in plant_rk4.c): x, tau, d_c, w, V_c
IN_X, IN_TAU, IN_DC, IN_W, IN_VC, IN_SIZE = 0, 6, 9, 12, 15, 17

#: plant_rk4's arguments: veh, in, substeps, h, current, out
ARGTYPES = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_int, ctypes.c_double, ctypes.c_int,
            ctypes.c_void_p]


def _function():
    """The C function ``plant_rk4`` and the reason, or None and why (auvftc.clib)."""
    return load_function(SOURCE, "plant_rk4", ARGTYPES)


def pack_vehicle(p: VehicleParams) -> np.ndarray:
    """(24,) m11, m22, m23 [kg, kg, kg m], M^-1 (9, row-major), D_lin (9), D_quad (3)."""
    return np.concatenate(([p.M[0, 0], p.M[1, 1], p.M[1, 2]], np.ravel(p.M_inv),
                           np.ravel(p.D_lin), np.ravel(p.D_quad))).astype(float)


class PlantKernel(KernelObject):
    """The compiled RK4 of one plant (fixed vehicle).

    ``run(x, tau, d_c, w, current, h, substeps)`` -> x(t + h) (6,), a fresh array, or
    None if the library cannot be had (a state restored in a process without a
    compiler; warned once: the caller then integrates on the reference path). Units
    as SPEC §1: x [m, m, rad, m/s, m/s, rad/s], tau [N, N, N·m], d_c (3,) NED drift force
    [N, N, N·m], w (3,) body-frame process force [N, N, N·m], current (2,) NED current
    velocity [m/s] or None (no current), h [s] the communication step, ``substeps`` RK4
    steps of h / substeps.
    """

    # Part of the plant's FMU state (pickled, auvftc.fmi.state): only arrays are kept,
    # the address of the constant vehicle buffer (``_ptrs``) is taken again after
    # unpickling (KernelObject).
    __slots__ = ("_veh", "_inp", "_ptrs")

    def __init__(self, params: VehicleParams) -> None:
        self._veh = np.ascontiguousarray(pack_vehicle(params))
        self._inp = np.zeros(IN_SIZE)
        self._ptrs: tuple | None = None

    def run(self, x, tau, d_c, w, current, h: float, substeps: int) -> np.ndarray | None:
        fn, why = _function()
        if fn is None:
            warn_fallback("plant RK4", why)
            return None
        ptrs = self._ptrs
        if ptrs is None:
            ptrs = self._ptrs = (address(self._veh),)
        inp = self._inp
        inp[IN_X:IN_TAU] = x
        inp[IN_TAU:IN_DC] = tau
        inp[IN_DC:IN_W] = d_c
        inp[IN_W:IN_VC] = w
        if current is not None:
            inp[IN_VC:IN_SIZE] = current
        out = np.empty(6)
        fn(ptrs[0], address(inp), int(substeps), float(h), int(current is not None),
           address(out))
        return out


def plant_kernel(params: VehicleParams) -> tuple[PlantKernel | None, str]:
    """A :class:`PlantKernel`, or None and why the compiled library is not available."""
    fn, why = _function()
    if fn is None:
        return None, why
    return PlantKernel(params), why
