"""The compiled prediction of F under an input plan and its derivative (SPEC §3, §6).

:class:`SensitivityKernel` wraps ``rollout.c`` (``auv_rollout_sensitivity`` of
``model/kernel/auv_sensitivity.h``): one ctypes call gives what
:func:`auvftc.model.dynamics.rollout_sensitivity` gives with numpy (the oracle, to
rounding: tests/test_sensitivity.py). The NMPC's SQP and MPC-NPLT on the Python
orchestration use it; :func:`sensitivity_kernel` returns None and the reason when the
library cannot be had (no C compiler), and the callers then run the numpy function.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

from ...clib import KernelObject, address, load_function
from ...model.kernel import pack_vehicle
from ...model.vehicle import VehicleParams

__all__ = ["SOURCE", "SensitivityKernel", "sensitivity_kernel"]

SOURCE = Path(__file__).resolve().parent / "rollout.c"
#: rollout_sensitivity's arguments: veh, x0, U, N, Nu, gamma, d_c, Ts, substeps, Y, dY, work
ARGTYPES = ([ctypes.c_void_p] * 3 + [ctypes.c_int] * 2 + [ctypes.c_void_p] * 2
            + [ctypes.c_double, ctypes.c_int] + [ctypes.c_void_p] * 3)


def _function():
    return load_function(SOURCE, "rollout_sensitivity", ARGTYPES)


class SensitivityKernel(KernelObject):
    """The compiled rollout of one controller (fixed vehicle, N, Nu, Ts, substeps).

    ``run(x0, U, gamma, d_c)`` -> ``(Y (N, 6), dY (6N, 3Nu))`` as
    :func:`~auvftc.model.dynamics.rollout_sensitivity` (fresh arrays every call), or
    None if the prediction or its derivative is not finite. Units: x0 [m, m, rad, m/s,
    m/s, rad/s], U (Nu, 3) or (3Nu,) [N, N, N·m], gamma [-], d_c NED [N, N, N·m].
    """

    __slots__ = ("N", "Nu", "Ts", "substeps", "_veh", "_work", "_x", "_U", "_g", "_dc",
                 "_ptrs")

    def __init__(self, params: VehicleParams, N: int, Nu: int, Ts: float,
                 substeps: int) -> None:
        self.N, self.Nu, self.Ts, self.substeps = int(N), int(Nu), float(Ts), int(substeps)
        self._veh = np.ascontiguousarray(pack_vehicle(params))
        self._work = np.empty(36 + 108 * self.Nu)       # AUV_SENS_WORK(Nu)
        self._x, self._U = np.empty(6), np.empty(3 * self.Nu)
        self._g, self._dc = np.empty(3), np.empty(3)
        self._ptrs: tuple | None = None

    def run(self, x0, U, gamma, d_c):
        ptrs = self._ptrs
        if ptrs is None:
            ptrs = self._ptrs = tuple(address(a) for a in (self._veh, self._x, self._U,
                                                           self._g, self._dc, self._work))
        self._x[:] = x0
        self._U[:] = np.ravel(U)
        self._g[:] = gamma
        self._dc[:] = d_c
        N, nd = self.N, 3 * self.Nu
        Y = np.empty((N, 6))
        dY = np.empty((6 * N, nd))
        code = _function()[0](ptrs[0], ptrs[1], ptrs[2], N, self.Nu, ptrs[3], ptrs[4],
                              self.Ts, self.substeps, address(Y), address(dY), ptrs[5])
        return None if code else (Y, dY)


def sensitivity_kernel(params: VehicleParams, N: int, Nu: int, Ts: float,
                       substeps: int) -> tuple[SensitivityKernel | None, str]:
    """A :class:`SensitivityKernel`, or None and why the compiled library is missing."""
    fn, why = _function()
    if fn is None:
        return None, why
    return SensitivityKernel(params, N, Nu, Ts, substeps), why
