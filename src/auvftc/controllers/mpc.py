"""MPC with nonlinear prediction and linearisation (MPC-NPL; "MPC-RNN"), SPEC §4.

At each sample k, from ``x_hat(k)``, ``gamma_hat(k)`` and the last applied ``u(k-1)``:

1. free trajectory ``y0`` (N, 6): the discrete model F (``dynamics.simulate_held``) from
   ``x_hat(k)`` with the input held at ``u(k-1)`` and effectiveness ``gamma_hat``
   (plus the DMC offset ``d(k) = y(k) - y(k|k-1)`` if enabled, eq. 2.38-2.39);
2. linearisation at ``(x_hat(k), u(k-1))``: ``A = df/dx``, ``B = df/dtau diag(gamma_hat)``,
   ZOH -> ``(Ad, Bd)``;
3. dynamic matrix ``G`` (6N x 3Nu) from the STEP response ``S_j = sum_{l<j} Ad^l Bd``:
   block (i, w) = ``S_{i-w+1}`` for i >= w (C = I6). The thesis (eq. 3.21, appendix A
   line 144) uses ``Ad^(i-w) Bd``, the impulse response, which is the response to a unit
   *pulse* of u, not to a unit *increment*; see docs/controllers.md and the tests;
4. ``H = 2 (G' Qbar G + Rbar)``, ``f = -2 G' Qbar (r_bar - y0)``;
5. constraints ``u_min <= u(k-1) + Itil du <= u_max``, ``du_min <= du <= du_max``,
   optional ``y_min <= y0 + G du <= y_max`` on psi and r (|psi| <= psi_max,
   |r| <= r_max); rows infinite on both sides are dropped;
6. QP (``auvftc.qp``, backend "rnn", "osqp" or "daqp"), warm-started from the previous
   solution; apply ``u(k) = sat(u(k-1) + du(k|k))``.

``kernel = "fast"`` (default) with ``qp_backend = "rnn"`` runs the whole sample (the
input checks of :class:`~.base.Controller` aside) in the standalone MPCRNN core
(:mod:`.kernel.core`, one ctypes call: excitation, preview, DMC, drift feedforward,
steps 1-6, the fallbacks of SPEC §10); ``last_info`` and the outputs are read back from
it. Where the core does not apply (``qp_backend`` "osqp"/"daqp", the numpy network in
``qp_settings``, the core's capacities; ``kernel_note`` says why) or with
``MPCNPL(..., core=False)`` the fast path is the Python orchestration below: steps 1-4
in compiled code (:mod:`.kernel`, one ctypes call), the QP through the lean
:meth:`auvftc.qp.QP.trusted` constructor and the network's compiled integrator
(``RNNSolver(kernel="fast")``). ``kernel = "reference"`` is the numpy code below, kept
as the oracle (:meth:`MPCNPL.build_problem`). Without a C compiler the fast path falls
back to the reference with a :class:`~auvftc.clib.KernelFallbackWarning`; ``kernel_note``
says which path runs and why (docs/controllers.md, "The compiled fast path").

Reference preview: the reference path evaluates ``r(t + i Ts)``, i = 1..N, in full at
every sample (the oracle). The fast path (the core and the Python orchestration alike)
keeps it by sample index: at t = k Ts (the
units' own sample clock) the preview is ``r((k + i) Ts)``; from sample k - 1 it is shifted
by one row and only ``r((k + N) Ts)`` is evaluated (:meth:`MPCNPL.reference_preview_fast`),
any other k (the first sample, a jump, a reset) rebuilds it point by point with the same
arithmetic, so the preview of sample k does not depend on the path that led there (equal
to the full evaluation at t + i Ts to rounding of the times, ~1e-16; tests/test_kernel.py).

Heading: the psi components of ``r_bar`` are unwrapped along the preview and shifted by
one multiple of 2 pi so that the heading error at the current estimate is in
[-pi, pi]; the same shifted reference is compared with every predicted psi, so the
controller never turns the long way round (``wrap_heading``, default on).
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from ..model import dynamics
from ..errors import ConfigError, NumericalError, SolverError
from ..model.vehicle import VehicleParams
from ..clib import warn_fallback
from ..qp import QP, QPResult, make_solver
from .base import Controller, failure
from .kernel import EXPM_LARGE_NORM, STATUS_REASONS, build_kernel
from .kernel.core import MESSAGES as CORE_MESSAGES, QP_STATUS, core_kernel
from .settings import MPCSettings

__all__ = ["MPCNPL", "MPCProblem", "step_response_G", "zoh_small", "impulse_response_G",
           "sqrt_psd", "align_heading"]


def sqrt_psd(Q: np.ndarray) -> np.ndarray:
    """Symmetric square root of a positive semidefinite matrix."""
    w, V = np.linalg.eigh(Q)
    return (V * np.sqrt(np.maximum(w, 0.0))) @ V.T


def zoh_small(A: np.ndarray, B: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """:func:`auvftc.model.dynamics.zoh`, with a non-finite linearisation reported as the
    controller's ``linearization_nonfinite`` fallback reason."""
    try:
        return dynamics.zoh(A, B, Ts)
    except NumericalError as exc:
        raise failure(NumericalError, "linearization_nonfinite",
                      "linearised model is not finite") from exc


def step_response_G(Ad: np.ndarray, Bd: np.ndarray, N: int, Nu: int,
                    out: np.ndarray | None = None) -> np.ndarray:
    """Dynamic matrix (n N x m Nu) of step-response blocks S_{i-w+1}, S_j = sum_{l<j} Ad^l Bd.

    Impulse-response terms Ad^l Bd by repeated multiplication into one buffer, their
    running sum (cumsum) gives S_1..S_N, and the block-Toeplitz structure is filled by Nu
    column-block copies. ``out`` (zeros above the block diagonal) is reused if given.
    """
    n, m = Bd.shape
    P = np.empty((N, n, m))
    P[0] = Bd
    matmul = np.matmul
    for j in range(1, N):
        matmul(Ad, P[j - 1], out=P[j])
    S = np.cumsum(P, axis=0).reshape(N * n, m)
    G = np.zeros((N * n, Nu * m)) if out is None else out
    for w in range(Nu):
        G[w * n:, w * m:(w + 1) * m] = S[:(N - w) * n]
    return G


def impulse_response_G(Ad: np.ndarray, Bd: np.ndarray, N: int, Nu: int) -> np.ndarray:
    """The thesis's dynamic matrix (eq. 3.21, appendix A line 144): blocks Ad^(i-w) Bd.

    Kept for comparison only (it is wrong with input increments as decision variables).
    """
    n, m = Bd.shape
    S = np.empty((N * n, m))
    P = Bd
    S[:n] = P
    for j in range(1, N):
        P = Ad @ P
        S[j * n:(j + 1) * n] = P
    G = np.zeros((N * n, Nu * m))
    for w in range(Nu):
        G[w * n:, w * m:(w + 1) * m] = S[:(N - w) * n]
    return G


def align_heading(r_bar: np.ndarray, psi_now: float, smooth: bool = False) -> None:
    """In place: unwrap r_bar[:, 2] along the preview, then shift it by a multiple of
    2 pi so that r_bar[0, 2] - psi_now is in [-pi, pi]. ``smooth``: the caller knows
    that no step of the column exceeds pi (nothing to unwrap; the check is skipped)."""
    col = r_bar[:, 2]
    if not smooth and col.shape[0] > 1 and float(np.max(np.abs(np.diff(col)))) > math.pi:
        col[:] = np.unwrap(col)
    col += 2.0 * math.pi * round((psi_now - col[0]) / (2.0 * math.pi))


def free_trajectory(p: VehicleParams, x: np.ndarray, u: np.ndarray, Ts: float, N: int,
                    gamma: np.ndarray, substeps: int,
                    d_c: np.ndarray | None = None) -> np.ndarray:
    """y0 (N, 6) from F with u (and the NED drift force d_c) held; NumericalError if the
    prediction is not finite."""
    return finite_prediction(
        lambda: dynamics.simulate_held(p, x, u, Ts, N, gamma, substeps=substeps, d_c=d_c),
        "held-input prediction")


def finite_prediction(compute, what: str) -> np.ndarray:
    """``compute()`` (a model prediction), or NumericalError with the fallback reason
    ``prediction_nonfinite`` if it overflows or is not finite (e.g. the thesis_text
    vehicle with the Chapter 4 tuning, SPEC §1)."""
    try:
        y = compute()
    except (ValueError, OverflowError, ArithmeticError) as exc:
        raise failure(NumericalError, "prediction_nonfinite",
                      f"{what} overflowed: {exc}") from exc
    if not np.isfinite(y).all():
        raise failure(NumericalError, "prediction_nonfinite", f"{what} is not finite")
    return y


class MPCProblem:
    """The QP data of one sample (all arrays; see the module docstring for the symbols).

    y0 (N, 6) free response (incl. DMC offset; along a trajectory, the linear prediction's
    offset, SPEC §4.8), r_bar (N, 6) heading-aligned reference, G (6N, 3Nu), Ad (6, 6),
    Bd (6, 3) (None along a trajectory), H (3Nu, 3Nu), f (3Nu,), E (rows, 3Nu),
    lower/upper (rows,), and the row counts of the input, increment and output blocks.
    """

    __slots__ = ("y0", "r_bar", "G", "Ad", "Bd", "H", "f", "E", "lower", "upper",
                 "n_input", "n_du", "n_y")

    def closed_form(self) -> np.ndarray:
        """The unconstrained minimiser -H^-1 f = (G'QG+R)^-1 G'Q (r_bar - y0)."""
        return np.linalg.solve(self.H, -self.f)

    def violation(self, du: np.ndarray) -> float:
        """max(0, lower - E du, E du - upper) over all rows."""
        if self.E.shape[0] == 0:
            return 0.0
        Ex = self.E @ du
        return float(max(0.0, np.max(self.lower - Ex), np.max(Ex - self.upper)))


def make_qp_solver(backend: str, settings: Any, kernel: str = "reference"):
    """A reusable solver object of the QP layer (caches factorisations / OSQP workspace).

    ``kernel`` ("reference" or "fast") selects the network's integrator for the "rnn"
    backend unless ``settings`` name one. Unknown or invalid solver settings raise
    ConfigError (from the QP layer).
    """
    settings = dict(settings)
    if backend == "rnn":
        settings.setdefault("kernel", kernel)
    return make_solver(backend, **settings)


class MPCNPL(Controller):
    """MPC-NPL / MPC-RNN (SPEC §4): ``MPCNPL(params, MPCSettings(...))``.

    With ``gamma_hat`` from the dual EKF this is the active fault-tolerant MPC-RNN of
    Chapter 4 (gamma_hat enters F and B). See :class:`~.base.Controller` for the API.
    """

    kind = "mpc"
    settings_type = MPCSettings
    #: the C core (set in __init__; the class default keeps a controller pickled without
    #: one on the Python orchestration)
    _core = None

    def __init__(self, params: VehicleParams, settings: MPCSettings | None = None, *,
                 core: bool = True) -> None:
        """``core=False`` keeps ``kernel = "fast"`` on the Python orchestration of the
        compiled kernels even where the C core would run (the core's independent
        cross-check, tests/test_standalone_mpcrnn.py)."""
        super().__init__(params, settings)
        s = self.settings
        N, Nu = s.N, s.Nu
        self.N, self.Nu, self.Ts = N, Nu, s.Ts
        nd = 3 * Nu
        self._nd = nd
        Qh = sqrt_psd(s.Q)
        self._q_diag = bool(np.count_nonzero(Qh - np.diag(np.diag(Qh))) == 0)
        self._Qh = Qh
        self._qh_tiled = np.tile(np.diag(Qh), N)            # (6N,) if Q is diagonal
        self._Rbar2 = 2.0 * np.kron(np.eye(Nu), s.R)         # 2 Rbar
        self._Itil = np.kron(np.tril(np.ones((Nu, Nu))), np.eye(3))
        self._u_min_t = np.tile(self.u_min, Nu)
        self._u_max_t = np.tile(self.u_max, Nu)
        # MPC-NPLPT's stop measures moves relative to the input ranges (1 if unbounded)
        span = self.u_max - self.u_min
        self._u_range_t = np.tile(np.where(np.isfinite(span) & (span > 0), span, 1.0), Nu)
        # increment rows with at least one finite bound
        dmin, dmax = np.tile(s.du_min, Nu), np.tile(s.du_max, Nu)
        keep = np.isfinite(dmin) | np.isfinite(dmax)
        self._du_rows = np.flatnonzero(keep)
        self._du_lo, self._du_hi = dmin[keep], dmax[keep]
        # output rows: psi (index 2) and r (index 5) of each predicted sample
        if s.output_constraints:
            rows, lo, hi = [], [], []
            for i in range(N):
                for j, bound in ((2, params.psi_max), (5, params.r_max)):
                    rows.append(6 * i + j)
                    lo.append(-bound)
                    hi.append(bound)
            self._y_rows = np.array(rows, dtype=int)
            self._y_lo, self._y_hi = np.array(lo), np.array(hi)
        else:
            self._y_rows = np.zeros(0, dtype=int)
            self._y_lo = self._y_hi = np.zeros(0)
        self._n_in, self._n_du, self._n_y = nd, len(self._du_rows), len(self._y_rows)
        n_rows = self._n_in + self._n_du + self._n_y
        E = np.zeros((n_rows, nd))
        E[:nd] = self._Itil
        E[nd + np.arange(self._n_du), self._du_rows] = 1.0
        self._E_const = E                       # y rows are filled per step (copy)
        self._lower = np.empty(n_rows)
        self._upper = np.empty(n_rows)
        self._lower[nd:nd + self._n_du] = self._du_lo
        self._upper[nd:nd + self._n_du] = self._du_hi
        self._lead = s.Ts * np.arange(1, N + 1)
        #: the path that runs ("fast" or "reference") and why (docs/controllers.md)
        self.kernel, self.kernel_note = "reference", "kernel = 'reference'"
        self._kernel = None
        if s.kernel == "fast":
            self._kernel, why = build_kernel(params, N, Nu, s.Ts, s.model_substeps, Qh,
                                             self._q_diag, self._Rbar2)
            if self._kernel is None:
                warn_fallback("MPC-NPL QP construction", why)
                self.kernel_note = f"fast kernel unavailable: {why}"
            else:
                self.kernel, self.kernel_note = "fast", why
        #: the C core of the whole sample (kernel.core; None: the Python orchestration)
        self._core = None
        if self._kernel is not None:
            if core:
                self._core, why = core_kernel(params, s)
            else:
                why = "core=False"
            self.kernel_note = (why if self._core is not None else
                                f"Python orchestration of the compiled kernels: {why}")
        # the excitation gate's inputs of the current sample (the core's; see _gate)
        self._pw, self._adapting = np.zeros(3), False
        self._zeros3, self._zeros6 = np.zeros(3), np.zeros(6)
        #: the fast path's preview cache (reference_preview_fast): nominal r((k + i) Ts),
        #: (N, 6), of sample ``_pv_k`` (None: empty), for the reference ``_pv_ref``, with
        #: the number of steps |psi_{i+1} - psi_i| > pi in it (then align_heading unwraps)
        self._pv = np.zeros((N, 6))
        self._pv_k: int | None = None
        self._pv_ref = None
        self._pv_jumps = 0
        self._pv_steps = np.arange(1, N + 1)
        self._solver = make_qp_solver(s.qp_backend, s.qp_settings, self.kernel)
        self._shift_warm = True
        self._maps = self._shift_maps()
        # the lighter shift of the fast path: z only, by one gather and one mask (the
        # compiled network reads nothing else of a warm start)
        zmap = self._maps[1]
        self._z_src, self._z_keep = np.maximum(zmap, 0), (zmap >= 0).astype(float)
        self._z_only = self.kernel == "fast" and s.qp_backend == "rnn"
        self._reset()

    # -- warm start ---------------------------------------------------------------------
    def _shift_maps(self) -> tuple[np.ndarray, np.ndarray]:
        """Index maps (new <- old) of the decision vector and of the constraint rows for
        the one-sample shift of the plan; -1 marks entries started at zero."""
        nd, N = self._nd, self.N
        xmap = np.full(nd, -1)
        xmap[:nd - 3] = np.arange(3, nd)
        # input rows: block j <- block j+1, the last block keeps the old last block
        # (du = 0 at the end of the shifted plan, so that row keeps its value)
        in_map = np.concatenate((np.arange(3, nd), np.arange(nd - 3, nd)))
        # increment rows: row for entry e <- row for entry e+3 (if it exists)
        pos = {int(e): r for r, e in enumerate(self._du_rows)}
        du_map = np.array([pos.get(int(e) + 3, -1) for e in self._du_rows], dtype=int)
        du_map = np.where(du_map >= 0, du_map + nd, -1)
        # output rows: sample i <- sample i+1, the last sample keeps the old last one
        per = self._n_y // N if N else 0
        y_map = np.zeros(0, dtype=int)
        if per:
            src = np.minimum(np.arange(N) + 1, N - 1)
            y_map = (src[:, None] * per + np.arange(per)[None, :]).ravel() + nd + self._n_du
        return xmap, np.concatenate((in_map, du_map, y_map)).astype(int)

    def _shifted_warm(self, res):
        """The previous QPResult with x and z shifted by one sample (SPEC §4 step 6)."""
        xmap, zmap = self._maps
        x_old, z_old = np.asarray(res.x), np.asarray(res.z)
        if z_old.shape != zmap.shape:
            return res
        x = np.where(xmap >= 0, x_old[np.maximum(xmap, 0)], 0.0)
        z = np.where(zmap >= 0, z_old[np.maximum(zmap, 0)], 0.0)
        return QPResult(x=x, status=res.status, iterations=0,
                                     residual=float(res.residual), solve_time=0.0, z=z,
                                     backend=getattr(res, "backend", ""))

    def shifted_warm_start(self, res):
        """The warm start this controller derives from a QP result for the next sample
        (``res`` shifted by one sample). Public so that recorded QPs
        (``last_info["problem"]``) can be replayed with the controller's own warm-start
        chain (``auvftc.bench.qp``); it does not change the controller's state."""
        return self._shifted_warm(res)

    # -- state ------------------------------------------------------------------------
    def _reset(self) -> None:
        self._warm = None            # previous QPResult (the QP layer's warm start)
        self._du_traj = None         # the plan MPC-NPLT linearises along (None: held input)
        self._pv_k = None            # rebuild the fast path's reference preview
        self._plan = np.zeros(self._nd)
        self._pred_next: np.ndarray | None = None   # y(k+1|k) for the DMC offset
        if self._core is not None:   # the core keeps its own (Controller.reset's u0)
            self._core.reset(self._u_prev)

    def _on_fallback(self) -> None:
        # the core dropped its warm start and DMC memory itself (set_fallback)
        if self._core is None:
            self._reset()

    def _gate(self, pw: np.ndarray, adapting: bool, g: np.ndarray) -> None:
        if self._core is None:
            super()._gate(pw, adapting, g)
        else:                        # the core updates the levels itself
            self._pw, self._adapting = pw, adapting

    @property
    def excitation_level(self) -> np.ndarray:
        if self._core is None:
            return super().excitation_level
        return self._core.outputs[3:5].copy()

    def _dmc_next(self) -> np.ndarray | None:
        """y(k+1|k) of the DMC offset (the core's, if it runs), or None."""
        if self._core is not None:
            return self._core.dmc_memory()
        return self._pred_next

    # -- QP construction -----------------------------------------------------------------
    def build_problem(self, x: np.ndarray, g: np.ndarray, t: float,
                      u_prev: np.ndarray | None = None) -> MPCProblem:
        """The QP of SPEC §4 steps 1-5 at (x_hat, gamma_hat, t) with u(k-1) = u_prev.

        Raises NumericalError (with ``reason``) if the prediction or linearisation is not
        finite. Does not change the controller's state.
        """
        s, p = self.settings, self.params
        N = self.N
        u_prev = self._u_prev if u_prev is None else np.asarray(u_prev, dtype=float)
        # drift feedforward (beyond the thesis): the observer's drift estimate enters the
        # prediction as the force J^T d_c of SPEC §1, held over the horizon
        d_c = self.d_hat if s.drift_feedforward else None
        y0 = free_trajectory(p, x, u_prev, s.Ts, N, g, s.model_substeps, d_c)
        pred_next = self._dmc_next() if s.dmc_offset else None
        if pred_next is not None:
            d = x - pred_next
            d[2] = dynamics.wrap_angle(d[2])
            y0 += d
        A, B, _ = dynamics.jacobians(p, x, u_prev, g, d_c)
        Ad, Bd = zoh_small(A, B, s.Ts)
        if not (np.isfinite(Ad).all() and np.isfinite(Bd).all()):
            raise failure(NumericalError, "linearization_nonfinite",
                          "linearised model is not finite")
        # (G, H, f are then finite unless they overflow: checked on H and f below)
        G = step_response_G(Ad, Bd, N, self.Nu)
        r_bar = self.reference_preview(t + self._lead)
        if s.wrap_heading:
            align_heading(r_bar, float(x[2]))
        H, f = self._qp_data(G, y0, r_bar)
        return self._problem(u_prev, y0, r_bar, G, Ad, Bd, H, f)

    def _qp_data(self, G: np.ndarray, y0: np.ndarray, r_bar: np.ndarray):
        """H = 2 (G' Qbar G + Rbar), f = -2 G' Qbar (r_bar - y0) (SPEC §4 step 4) of the
        dynamic matrix G (6N, 3Nu) and the prediction y0 (N, 6) it is linearised around;
        NumericalError ``qp_nonfinite`` if they are not finite."""
        N = self.N
        e = (r_bar - y0).ravel()
        if self._q_diag:
            Gs = G * self._qh_tiled[:, None]
            es = e * self._qh_tiled
        else:
            Gs = np.matmul(self._Qh, G.reshape(N, 6, -1)).reshape(6 * N, -1)
            es = (e.reshape(N, 6) @ self._Qh).ravel()
        H = 2.0 * (Gs.T @ Gs) + self._Rbar2
        f = -2.0 * (Gs.T @ es)
        if not (np.isfinite(H).all() and np.isfinite(f).all()):
            raise failure(NumericalError, "qp_nonfinite", "QP data is not finite")
        return H, f

    # -- linearisation along the trajectory (MPC-NPLT, MPC-NPLPT) ----------------------
    def plan_inputs(self, du_plan: np.ndarray, u_prev: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray]:
        """The inputs U (Nu, 3) [N, N, N·m] of the increments du_plan (3Nu,) from u(k-1) =
        u_prev, clipped to the input limits, and the increments (3Nu,) of the clipped plan
        (docs/spec.md §4, "Linearisation along the trajectory")."""
        U = u_prev + np.cumsum(np.reshape(du_plan, (self.Nu, 3)), axis=0)
        U = np.minimum(np.maximum(U, self.u_min), self.u_max)
        du = np.diff(U, axis=0, prepend=u_prev[None, :]).ravel()
        return U, du

    def trajectory_context(self, x: np.ndarray, t: float, fast: bool
                           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(r_bar (N, 6) heading-aligned, dmc (6,) the DMC offset or zeros, d_c (3,) the
        drift force of the prediction or zeros) of one sample, for every linearisation of
        it; ``fast``: the preview by :meth:`reference_preview_fast`."""
        s = self.settings
        if fast:
            r_bar, smooth = self.reference_preview_fast(t)
        else:
            r_bar, smooth = self.reference_preview(t + self._lead), False
        if s.wrap_heading:
            align_heading(r_bar, float(x[2]), smooth)
        pred_next = self._dmc_next() if s.dmc_offset else None
        dmc = np.zeros(6)
        if pred_next is not None:
            dmc = x - pred_next
            dmc[2] = dynamics.wrap_angle(dmc[2])
        d_c = np.array(self.d_hat, dtype=float) if s.drift_feedforward else np.zeros(3)
        return r_bar, dmc, d_c

    def build_problem_trajectory(self, x: np.ndarray, g: np.ndarray, du_plan: np.ndarray,
                                 context, u_prev: np.ndarray | None = None, *,
                                 fast: bool = False):
        """The QP of one MPC-NPLT linearisation along the plan du_plan (3Nu,) (docs/spec.md
        §4, "Linearisation along the trajectory"): ``(MPCProblem, Y (N, 6) the plan's
        nonlinear prediction, du (3Nu,) the plan's increments after clipping to the input
        limits)``. ``context`` is :meth:`trajectory_context`'s. ``fast``: the compiled
        kernel (``mpc_build_traj``), else numpy (:func:`dynamics.rollout_sensitivity`, the
        oracle). Ad and Bd of the problem are None (no point linearisation). Raises
        NumericalError (with ``reason``) as :meth:`build_problem`."""
        s = self.settings
        u_prev = self._u_prev if u_prev is None else np.asarray(u_prev, dtype=float)
        r_bar, dmc, d_c = context
        U, du = self.plan_inputs(du_plan, u_prev)
        if fast and self._kernel is not None:
            code, y0, G, H, f, Y = self._kernel.run_traj(x, u_prev, g, d_c, dmc, r_bar, U)
            if code:
                reason, message = STATUS_REASONS[code]
                raise failure(NumericalError, reason, message.replace("held-input",
                                                                      "planned-input"))
            return self._problem(u_prev, y0, r_bar, G, None, None, H, f), Y, du
        N, nd = self.N, self._nd
        try:
            Y, S = dynamics.rollout_sensitivity(self.params, x, U, N, s.Ts, g, d_c,
                                                s.model_substeps)
        except (ValueError, OverflowError, ArithmeticError) as exc:
            raise failure(NumericalError, "prediction_nonfinite",
                          f"planned-input prediction overflowed: {exc}") from exc
        if not (np.isfinite(Y).all() and np.isfinite(S).all()):
            raise failure(NumericalError, "prediction_nonfinite",
                          "planned-input prediction is not finite")
        # dY/dU -> dY/d du = dY/dU Itil: column block w sums the input blocks j >= w
        G = np.ascontiguousarray(
            np.cumsum(S.reshape(6 * N, self.Nu, 3)[:, ::-1], axis=1)[:, ::-1].reshape(6 * N, nd))
        y0 = Y + dmc - (G @ du).reshape(N, 6)
        H, f = self._qp_data(G, y0, r_bar)
        return self._problem(u_prev, y0, r_bar, G, None, None, H, f), Y, du

    def nonlinear_cost(self, Y: np.ndarray, du: np.ndarray, context) -> float:
        """The MPC cost (thesis eq. 3.2) of the increments du (3Nu,) with the nonlinear
        prediction Y (N, 6) plus the DMC offset: sum_i |Q^1/2 (r_i - y_i)|^2 + du' Rbar du."""
        r_bar, dmc, _ = context
        e = (r_bar - Y - dmc) @ self._Qh
        return float(np.sum(e * e) + 0.5 * du @ (self._Rbar2 @ du))

    def _problem(self, u_prev: np.ndarray, y0: np.ndarray, r_bar: np.ndarray,
                 G: np.ndarray, Ad: np.ndarray, Bd: np.ndarray, H: np.ndarray,
                 f: np.ndarray) -> MPCProblem:
        """The MPCProblem of H, f with the constraint rows and bounds at u(k-1) = u_prev
        (SPEC §4.5: the input bounds as increments from u_prev, the output rows G on
        the constrained outputs around the free trajectory y0)."""
        nd, n_du = self._nd, self._n_du
        lower, upper = self._lower.copy(), self._upper.copy()
        ut = np.tile(u_prev, self.Nu)
        np.subtract(self._u_min_t, ut, out=lower[:nd])
        np.subtract(self._u_max_t, ut, out=upper[:nd])
        if self._n_y:
            E = self._E_const.copy()
            E[nd + n_du:] = G[self._y_rows]
            y0f = y0.ravel()[self._y_rows]
            lower[nd + n_du:] = self._y_lo - y0f
            upper[nd + n_du:] = self._y_hi - y0f
        else:
            E = self._E_const
        prob = MPCProblem()
        prob.y0, prob.r_bar, prob.G, prob.Ad, prob.Bd = y0, r_bar, G, Ad, Bd
        prob.H, prob.f, prob.E, prob.lower, prob.upper = H, f, E, lower, upper
        prob.n_input, prob.n_du, prob.n_y = nd, n_du, self._n_y
        return prob

    def build_problem_fast(self, x: np.ndarray, g: np.ndarray, t: float,
                           u_prev: np.ndarray | None = None) -> MPCProblem:
        """:meth:`build_problem` by the compiled kernel (SPEC §4 steps 1-5; the same
        arrays to about 1e-16 relative, tests/test_kernel.py). Falls back to
        :meth:`build_problem` if the controller has no kernel or the ZOH needs scipy's
        matrix exponential (a linearisation norm that never occurs at Ts = 0.2 s).
        Raises NumericalError (with ``reason``) as :meth:`build_problem` does."""
        if self._kernel is None:
            return self.build_problem(x, g, t, u_prev)
        s = self.settings
        u_prev = self._u_prev if u_prev is None else np.asarray(u_prev, dtype=float)
        d_c = self.d_hat if s.drift_feedforward else self._zeros3
        pred_next = self._dmc_next() if s.dmc_offset else None
        if pred_next is not None:
            dmc = x - pred_next
            dmc[2] = dynamics.wrap_angle(dmc[2])
        else:
            dmc = self._zeros6
        r_bar, smooth = self.reference_preview_fast(t)
        if s.wrap_heading:
            align_heading(r_bar, float(x[2]), smooth)
        code, y0, Ad, Bd, G, H, f = self._kernel.run(x, u_prev, g, d_c, dmc, r_bar)
        if code == EXPM_LARGE_NORM:
            return self.build_problem(x, g, t, u_prev)
        if code:
            reason, message = STATUS_REASONS[code]
            raise failure(NumericalError, reason, message)
        return self._problem(u_prev, y0, r_bar, G, Ad, Bd, H, f)

    def reference_preview_fast(self, t: float) -> tuple[np.ndarray, bool]:
        """The fast path's ``r_bar`` (N, 6) at t = t_k [s] (a new array, before the
        heading alignment) and whether its psi column has no step > pi (``smooth`` of
        :func:`align_heading`). With t = k Ts exactly (the sample clock of the units and
        of the experiment loops) the nominal preview r((k + i) Ts), i = 1..N, is kept
        from sample to sample: the same k reuses it, k - 1 shifts it by one row and
        evaluates the new last point, any other k rebuilds it; each point by
        ``reference.position``, so that a shifted and a rebuilt preview are bit-equal.
        The excitation dither (levels change every sample) is added to the copy. Off
        that grid: :meth:`reference_preview` at t + i Ts (as the reference path)."""
        Ts, N = self.Ts, self.N
        k = round(t / Ts)
        ref = self.reference
        if k * Ts != t or not hasattr(ref, "position"):
            self._pv_k = None
            r = self.reference_preview(t + self._lead)
            return r, False
        c, pi = self._pv, math.pi
        if self._pv_k == k and self._pv_ref is ref:
            pass
        elif self._pv_k == k - 1 and self._pv_ref is ref:
            # drop row 0 (and its step to row 1), append r((k + N) Ts)
            jumps = self._pv_jumps - (N > 1 and abs(c[1, 2] - c[0, 2]) > pi)
            c[:-1] = c[1:]
            c[-1, :3] = ref.position((k + N) * Ts)
            self._pv_jumps = jumps + (N > 1 and abs(c[-1, 2] - c[-2, 2]) > pi)
        else:
            for i in range(N):
                c[i, :3] = ref.position((k + 1 + i) * Ts)
            self._pv_jumps = int(np.count_nonzero(np.abs(np.diff(c[:, 2])) > pi))
            self._pv_ref = ref
        self._pv_k = k
        r = c.copy()
        exc = self.excitation
        if exc is not None and (exc.level[0] != 0.0 or exc.level[1] != 0.0):
            # the dither moves psi too: align_heading checks the steps itself
            exc.add(r, (k + self._pv_steps) * Ts)
            return r, False
        return r, self._pv_jumps == 0

    # -- one sample ------------------------------------------------------------------------
    def _step(self, x: np.ndarray, g: np.ndarray, t: float):
        if self._core is not None:
            return self._step_core(x, g, t)
        s = self.settings
        u_prev = self._u_prev
        if s.linearisation == "point":
            if self._kernel is not None:
                prob = self.build_problem_fast(x, g, t)
            else:
                prob = self.build_problem(x, g, t)
            t0 = time.perf_counter()
            res = self._solve_qp(prob, self._warm)
            n_lin = 1
        else:   # qp_time: every linearisation and QP of the sample
            t0 = time.perf_counter()
            prob, res, n_lin = self._solve_along_trajectory(x, g, t)
        qp_time = time.perf_counter() - t0
        status = str(res.status)
        iters = int(res.iterations)
        du = np.asarray(res.x, dtype=float)
        self.last_info = {"qp_status": status, "qp_iterations": iters, "qp_time": qp_time,
                          "qp_residual": float(getattr(res, "residual", math.nan)),
                          "problem": prob, "linearisations": n_lin}
        if du.shape != (self._nd,) or not np.isfinite(du).all():
            raise failure(SolverError, "qp_nonfinite", "QP solution is not finite", iters)
        if status != "solved" and not (status == "max_iter" and s.accept_unconverged):
            raise failure(SolverError, f"qp_{status}", f"QP not solved: {status}", iters)
        du0 = np.minimum(np.maximum(du[:3], s.du_min), s.du_max)
        u = self.saturate(u_prev + du0)
        applied = du.copy()
        applied[:3] = u - u_prev
        viol = prob.violation(applied)
        self.last_info["du"] = du
        self._plan = du
        # the plan of the next sample's linearisation along the trajectory: this one
        # shifted by one block (first move as applied), the last block held
        self._du_traj = np.concatenate((applied[3:], self._zeros3))
        if not self._shift_warm:
            self._warm = res
        elif self._z_only and res.z.shape == self._z_src.shape:
            self._warm = res.z[self._z_src] * self._z_keep
        else:
            self._warm = self._shifted_warm(res)
        if s.dmc_offset:
            self._pred_next = dynamics.F(self.params, x, u, s.Ts, g,
                                         d_c=self.d_hat if s.drift_feedforward else None,
                                         substeps=s.model_substeps)
        return u, iters, ("solved" if status == "solved" else status), viol

    def _solve_qp(self, prob: MPCProblem, warm):
        """The QP of ``prob`` solved by the controller's solver from ``warm``; the QP
        layer's errors as the controller's fallbacks (qp_invalid, qp_solver_error)."""
        if self._kernel is not None:
            # the controller built this data itself: the lean constructor;
            # an H that is not positive definite is found by the solver (ConfigError)
            qp = QP.trusted(prob.H, prob.f, prob.E, prob.lower, prob.upper)
            invalid = (ConfigError,)
        else:
            try:
                qp = QP(prob.H, prob.f, prob.E, prob.lower, prob.upper)
            except ConfigError as exc:  # e.g. H not numerically positive definite
                raise failure(SolverError, "qp_invalid", f"QP data rejected: {exc}") from exc
            invalid = ()
        try:
            return self._solver.solve(qp, warm_start=warm)
        except invalid as exc:
            raise failure(SolverError, "qp_invalid", f"QP data rejected: {exc}") from exc
        except (SolverError, ConfigError) as exc:
            raise failure(SolverError, "qp_solver_error", f"QP solver failed: {exc}") from exc

    def _solve_along_trajectory(self, x: np.ndarray, g: np.ndarray, t: float):
        """MPC-NPLT / MPC-NPLPT (docs/spec.md §4, "Linearisation along the trajectory"):
        the QP linearised along the shifted previous plan; with "trajectory_repeated"
        re-linearised along each new plan until no input moves by more than
        ``linearisation_tol`` of its range, ``max_linearisations`` is reached, or a new plan's
        nonlinear cost is not below that of the plan it was linearised along (then that
        plan's QP solution stays). Returns (problem, QP result, linearisations)."""
        s = self.settings
        fast = self._kernel is not None
        ctx = self.trajectory_context(x, t, fast)
        du_plan = self._du_traj if self._du_traj is not None else np.zeros(self._nd)
        prob, _, du_plan = self.build_problem_trajectory(x, g, du_plan, ctx, fast=fast)
        res = self._solve_qp(prob, self._warm)
        n_lin = 1
        if s.linearisation != "trajectory_repeated":
            return prob, res, n_lin
        cost_plan = None          # the nonlinear cost of the plan of the last linearisation
        res_plan = None
        while n_lin < s.max_linearisations:
            du = np.asarray(res.x, dtype=float)
            if str(res.status) not in ("solved", "max_iter") or not np.isfinite(du).all():
                break
            if float(np.max(np.abs(du - du_plan) / self._u_range_t)) <= s.linearisation_tol:
                break
            try:
                prob_new, Y, du_new = self.build_problem_trajectory(x, g, du, ctx, fast=fast)
            except NumericalError:
                break
            cost_new = self.nonlinear_cost(Y, du_new, ctx)
            if cost_plan is not None and not cost_new < cost_plan:
                # the plan stays: the solution that gave it, with the latest problem
                # (linearised along the rejected plan; as the C core publishes it)
                res, prob = res_plan, prob_new
                break
            res_plan = res
            prob, du_plan, cost_plan = prob_new, du_new, cost_new
            res = self._solve_qp(prob, res)
            n_lin += 1
        return prob, res, n_lin

    def _step_core(self, x: np.ndarray, g: np.ndarray, t: float):
        """The sample by the C core (kernel.core): one ctypes call does SPEC §4 steps 1-6
        and the fallbacks of §10; ``last_info`` is read back from it (``qp_time``: the
        wall time of the call, the core has no clock)."""
        core = self._core
        if self.reference is not self.settings.reference:
            raise ConfigError("MPC-NPL: the C core runs the settings' reference; build the "
                              "controller with the new reference in its settings (or use "
                              "kernel = 'reference')")
        t0 = time.perf_counter()
        text = core.step(t, x, g, self.d_hat, self._pw, self._adapting, self._u_prev)
        qp_time = time.perf_counter() - t0
        code, du, info = core.qp()
        if 0 <= code < len(QP_STATUS) - 1:    # the network ran ("not_pd": qp_invalid)
            self.last_info = {"qp_status": QP_STATUS[code], "qp_iterations": int(info[0]),
                              "qp_time": qp_time, "qp_residual": float(info[1]),
                              "problem": core.problem(),
                              "linearisations": core.linearisations()}
        out = core.outputs
        if out[8]:
            reason = text.partition(":")[2]
            message = CORE_MESSAGES.get(reason, f"QP not solved: {reason[3:]}")
            cls = SolverError if reason.startswith("qp_") else NumericalError
            raise failure(cls, reason, message, int(out[6]))
        self.last_info["du"] = self._plan = du
        return out[0:3].copy(), int(out[6]), text, float(out[5])
