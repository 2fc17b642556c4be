"""The compiled fast path of the MPC-NPL sample (SPEC §1, §3, §4; docs/performance.md).

:class:`BuildKernel` wraps ``mpc_build.c``: one ctypes call computes the free trajectory
(RK4 rollout of the discrete model F), the Jacobians and their ZOH, the dynamic matrix
G and the QP's H and f -- what :meth:`auvftc.controllers.mpc.MPCNPL.build_problem` does
with numpy on the reference path (kept unchanged as the oracle; ``kernel = "reference"``).
The library is compiled once per source hash (:mod:`auvftc.clib`); :func:`build_kernel`
returns None and the reason when it cannot be had, and the controller then runs the
reference path. With ``qp_backend = "rnn"`` the controller's sample runs in the C core
instead (:mod:`.core`, which calls this kernel from C); this wrapper serves the Python
orchestration (other QP backends, settings the core refuses) and
:meth:`~auvftc.controllers.mpc.MPCNPL.build_problem_fast`.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

from ...clib import KernelObject, address, load_function
from ...model.kernel import pack_vehicle
from ...model.vehicle import VehicleParams

__all__ = ["SOURCE", "BuildKernel", "build_kernel", "pack_vehicle", "STATUS_REASONS",
           "EXPM_LARGE_NORM"]

SOURCE = Path(__file__).resolve().parent / "mpc_build.c"
#: the C function's return codes that are a fallback of the controller (SPEC §10), with
#: the reason the reference path gives for the same failure
STATUS_REASONS = {1: ("prediction_nonfinite", "held-input prediction is not finite"),
                  2: ("linearization_nonfinite", "linearised model is not finite"),
                  3: ("qp_nonfinite", "QP data is not finite")}
#: return code: the augmented matrix's norm needs scipy's expm (reference path)
EXPM_LARGE_NORM = 4
#: length of the fixed part of the input vector (x, u, gamma, d_c, DMC offset)
IN_FIXED = 21

#: mpc_build's arguments: veh, in, qh, rbar2, N, Nu, substeps, Ts, q_diag, out, work
ARGTYPES = ([ctypes.c_void_p] * 4 + [ctypes.c_int] * 3 + [ctypes.c_double, ctypes.c_int]
            + [ctypes.c_void_p] * 2)


#: mpc_build_traj's arguments: veh, in, U, qh, rbar2, N, Nu, substeps, Ts, q_diag, out, Y,
#: work
TRAJ_ARGTYPES = ([ctypes.c_void_p] * 5 + [ctypes.c_int] * 3 + [ctypes.c_double, ctypes.c_int]
                 + [ctypes.c_void_p] * 3)
def _sens_work(Nu: int) -> int:
    """Doubles of auv_rollout_sensitivity's work for Nu input blocks (AUV_SENS_WORK)."""
    return 36 + 108 * Nu


def _function():
    """The C function ``mpc_build`` and the reason, or None and why (auvftc.clib)."""
    return load_function(SOURCE, "mpc_build", ARGTYPES)


def _traj_function():
    """The C function ``mpc_build_traj`` (MPC-NPLT) and the reason, or None and why."""
    return load_function(SOURCE, "mpc_build_traj", TRAJ_ARGTYPES)


class BuildKernel(KernelObject):
    """The compiled QP construction of one controller (fixed N, Nu, Ts, Q, R, vehicle).

    ``run(x, u_prev, gamma, d_c, dmc, r_bar)`` -> ``(status, y0 (N, 6), Ad (6, 6),
    Bd (6, 3), G (6N, 3Nu), H (3Nu, 3Nu), f (3Nu,))``, fresh arrays every call (they go
    into the controller's ``last_info["problem"]``). Units as SPEC §1/§4: x [m, m, rad,
    m/s, m/s, rad/s], u_prev [N, N, N·m], gamma [-], d_c (NED drift force) [N, N, N·m],
    dmc (6,) the DMC offset added to y0, r_bar (N, 6) the heading-aligned reference.
    """

    # The object is part of a controller's FMU state (pickled, auvftc.fmi.state): the
    # ctypes function is never kept, and the cached addresses of the constant buffers
    # (``_ptrs``) are dropped when pickled and taken again on first use (KernelObject).
    __slots__ = ("N", "Nu", "substeps", "Ts", "q_diag", "_veh", "_qh", "_rbar2", "_work",
                 "_inp", "_sizes", "_n_in", "_ptrs")

    def __init__(self, params: VehicleParams, N: int, Nu: int, Ts: float,
                 substeps: int, Qh: np.ndarray, q_diag: bool, Rbar2: np.ndarray) -> None:
        self.N, self.Nu, self.Ts, self.substeps = int(N), int(Nu), float(Ts), int(substeps)
        self.q_diag = bool(q_diag)
        # the constant inputs live as long as the kernel; their addresses are kept
        self._veh = np.ascontiguousarray(pack_vehicle(params))
        self._qh = np.ascontiguousarray(Qh, dtype=float)
        self._rbar2 = np.ascontiguousarray(Rbar2, dtype=float)
        ny, nd = 6 * self.N, 3 * self.Nu
        self._work = np.empty(ny * nd + ny + _sens_work(self.Nu))
        self._sizes = (ny, 36, 18, ny * nd, nd * nd, nd)
        self._n_in = IN_FIXED + ny
        self._inp = np.empty(self._n_in)
        self._ptrs: tuple | None = None

    def _packed(self, x, u_prev, gamma, d_c, dmc, r_bar) -> tuple:
        """The addresses of the constant buffers, the inputs written into ``_inp``."""
        ptrs = self._ptrs
        if ptrs is None:
            ptrs = self._ptrs = tuple(address(a) for a in (self._veh, self._inp, self._qh,
                                                           self._rbar2, self._work))
        inp = self._inp
        inp[0:6] = x
        inp[6:9] = u_prev
        inp[9:12] = gamma
        inp[12:15] = d_c
        inp[15:21] = dmc
        inp[21:] = r_bar.ravel()
        return ptrs

    def run(self, x, u_prev, gamma, d_c, dmc, r_bar):
        ptrs = self._packed(x, u_prev, gamma, d_c, dmc, r_bar)
        out = np.empty(sum(self._sizes))
        fn = _function()[0]
        status = fn(ptrs[0], ptrs[1], ptrs[2], ptrs[3], self.N, self.Nu, self.substeps,
                    self.Ts, int(self.q_diag), address(out), ptrs[4])
        ny, nd = 6 * self.N, 3 * self.Nu
        o = 0
        y0 = out[o:o + ny].reshape(self.N, 6)
        o += ny
        Ad = out[o:o + 36].reshape(6, 6)
        o += 36
        Bd = out[o:o + 18].reshape(6, 3)
        o += 18
        G = out[o:o + ny * nd].reshape(ny, nd)
        o += ny * nd
        H = out[o:o + nd * nd].reshape(nd, nd)
        o += nd * nd
        f = out[o:o + nd]
        return status, y0, Ad, Bd, G, H, f

    def run_traj(self, x, u_prev, gamma, d_c, dmc, r_bar, U):
        """The QP data of one MPC-NPLT linearisation along the plan U (Nu, 3) [N, N, N·m]
        (inputs within the limits): ``(status, y0 (N, 6), G, H, f, Y (N, 6))`` with y0 the
        linearised prediction's offset (y0 + G du; equal to the nonlinear prediction
        Y + dmc at the plan's own increments) and Y the plan's nonlinear prediction; the
        other arguments as :meth:`run`. Status as :meth:`run`'s (no EXPM_LARGE_NORM)."""
        ptrs = self._packed(x, u_prev, gamma, d_c, dmc, r_bar)
        Uc = np.ascontiguousarray(U, dtype=float)
        ny, nd = 6 * self.N, 3 * self.Nu
        out = np.empty(sum(self._sizes))
        Y = np.empty((self.N, 6))
        fn = _traj_function()[0]
        status = fn(ptrs[0], ptrs[1], address(Uc), ptrs[2], ptrs[3], self.N, self.Nu,
                    self.substeps, self.Ts, int(self.q_diag), address(out), address(Y),
                    ptrs[4])
        o = ny + 54
        G = out[o:o + ny * nd].reshape(ny, nd)
        o += ny * nd
        H = out[o:o + nd * nd].reshape(nd, nd)
        o += nd * nd
        f = out[o:o + nd]
        return status, out[:ny].reshape(self.N, 6), G, H, f, Y


def build_kernel(params: VehicleParams, N: int, Nu: int, Ts: float, substeps: int,
                 Qh: np.ndarray, q_diag: bool, Rbar2: np.ndarray
                 ) -> tuple[BuildKernel | None, str]:
    """A :class:`BuildKernel`, or None and why the compiled library is not available."""
    fn, why = _function()
    if fn is None:
        return None, why
    return BuildKernel(params, N, Nu, Ts, substeps, Qh, q_diag, Rbar2), why
