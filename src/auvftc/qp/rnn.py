"""The one-layer projection recurrent neural network QP solver (SPEC §5, thesis eq. 3.14-3.16).

:class:`RNNSolver` runs the network of thesis Ch. 2.8.1 on a :class:`~.problem.QP`;
:class:`_RNNData` caches what depends only on ``(H, E)``; :class:`_Integration` is the
state of one integration of the network's ODE in neural time (the sections of a check
interval are its methods). Equations, sign conventions and numerics: the docstring of
:class:`RNNSolver` and ``docs/qp.md``.
"""

from __future__ import annotations

import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..clib import address, warn_fallback
from ..errors import ConfigError
from .linalg import all_finite, chol_solve, eigvalsh, lambda_max
from .rnn_fast import INFO_KEYS, fast_library
from .rnn_fast import STATUS as FAST_STATUS
from .problem import (
    QP,
    QPResult,
    check_qp,
    check_settings,
    fallback_x,
    positive_float,
    positive_int,
    read_only,
    warm_vector,
)

__all__ = ["RNNSolver"]

_EPS = np.finfo(float).eps


class _RNNData:
    """Everything of the network that depends only on ``(H, E)`` and which rows are
    bounded; cached by :class:`RNNSolver` between solves.

    With ``k`` the number of kept rows (bounded and not zero) and ``D = diag(d)`` the
    row scaling: ``L`` (n, n) Cholesky factor of ``H``; ``bounded`` (m,) bool; ``keep``
    (k,) and ``zero_rows`` row indices; ``Ek = E[keep]`` (k, n); ``R = H^-1 Ek^T D``
    (n, k), so ``x = R z + a`` (thesis eq. 3.16, ``z`` scaled); ``W = D Ek H^-1 Ek^T D``
    (k, k), unit diagonal (eq. 3.14); ``d = diag(Ek H^-1 Ek^T)^-1/2`` (k,).
    """

    __slots__ = ("H", "E", "L", "bounded", "keep", "zero_rows", "Ek", "R", "W", "d", "_lam_max")

    def __init__(self, qp: QP) -> None:
        H, E = qp.H, qp.E
        self.H, self.E, self.L = H, E, qp.cholesky
        n = H.shape[0]
        # Rows with both bounds infinite never constrain anything: dropped (SPEC §4.5).
        self.bounded = np.isfinite(qp.lower) | np.isfinite(qp.upper)
        nonzero = np.abs(E).max(axis=1, initial=0.0) > 0.0
        self.zero_rows = np.flatnonzero(self.bounded & ~nonzero)
        keep = np.flatnonzero(self.bounded & nonzero)
        self.keep = keep
        Ek = E[keep]
        self.Ek = Ek
        if keep.size:
            # R = H^-1 E^T by Cholesky solves (no explicit inverse); W = E H^-1 E^T (eq. 3.14).
            R = chol_solve(self.L, np.ascontiguousarray(Ek.T))
            W = Ek @ R
            # Row scaling E -> D E with D = diag(W)^-1/2 so that diag(D W D) = 1.
            d = 1.0 / np.sqrt(np.diag(W))
            W *= d[:, None]
            W *= d[None, :]
            W = W + W.T
            W *= 0.5
            np.fill_diagonal(W, 1.0)
            R *= d[None, :]  # x = R z_scaled - H^-1 f
        else:
            R = np.zeros((n, 0))
            W = np.zeros((0, 0))
            d = np.zeros(0)
        self.R, self.W, self.d = R, W, d
        self._lam_max: float | None = None

    @property
    def lam_max(self) -> float:
        """lambda_max of the scaled W (computed on first use: LAPACK dsyevr)."""
        if self._lam_max is None:
            self._lam_max = lambda_max(self.W) if self.W.size else 0.0
        return self._lam_max

    @property
    def lam_max_cached(self) -> float | None:
        """:attr:`lam_max` if it has been computed, else None (never computes it: the
        adaptive integrator needs it only when it falls back to the base step)."""
        return self._lam_max

    def matches(self, qp: QP) -> bool:
        """Can this cache serve ``qp``: equal ``H`` and ``E`` and the same bounded rows?"""
        if qp.H is not self.H and not (qp.H.shape == self.H.shape and np.array_equal(qp.H, self.H)):
            return False
        if qp.E is not self.E and not (qp.E.shape == self.E.shape and np.array_equal(qp.E, self.E)):
            return False
        return np.array_equal(np.isfinite(qp.lower) | np.isfinite(qp.upper), self.bounded)


class RNNSolver:
    """One-layer projection recurrent neural network QP solver (SPEC §5, thesis eq. 3.15).

    Network (thesis eq. 3.14-3.16, Ch. 2.8.1; SPEC §5)::

        W = E H^-1 E^T,   q = -E H^-1 f,
        dz/dt = lam * ( P_X(W z + q - z) - W z - q ),      x = H^-1 (E^T z - f)

    with ``P_X`` the clip of component i to ``[lower_i, upper_i]``. (The thesis writes
    ``x = R_y u + a`` with ``R_y = H^-1 E^T`` and, by a typo, ``a = -E H^-1 f``; the
    correct offset is ``a = -H^-1 f``, SPEC §5.)

    Signs, checked against the KKT conditions: with ``s = W z + q = E x``, the equilibrium
    ``P_X(s - z) = s`` (eq. 3.14) holds iff ``s`` is feasible and ``z_i > 0`` only at
    ``s_i = lower_i``, ``z_i < 0`` only at ``s_i = upper_i``; together with
    ``H x + f = E^T z`` (true by construction of the output equation 3.16) these are the
    KKT conditions of eq. 3.11 for the multiplier ``z`` of the Lagrangian eq. 3.12.
    OSQP's ``y`` is ``-z``. (Proof of the projection form: thesis eq. 3.13 with
    ``eta = E x``.)

    Numerics (details and measurements in ``docs/qp.md``):

    * rows with both bounds infinite are dropped; rows of ``E`` (and the bounds) are
      scaled by ``diag(W)^-1/2`` so the scaled ``W`` has unit diagonal; ``z`` is unscaled
      on output;
    * the vector field is piecewise linear. On the piece where the neurons ``S`` are
      clipped by ``P_X`` its Jacobian is ``-lam [[W_SS, W_SN], [0, I]]``, with the real
      eigenvalues ``{1} ∪ eig(W_SS)`` in ``[a, b]``, ``a = min(1, mu_min(W_SS))``,
      ``b = max(1, mu_max(W_SS)) <= lambda_max(W)``;
    * integration from ``z(0) = 0`` or the warm start, by explicit Euler,
      ``z+ = z + lam*dt (P_X(Wz+q-z) - Wz - q)``. The globally safe base step is
      ``lam*dt = step / lambda_max(W)`` (``step = 1.9``). With ``adaptive_step`` (the
      default) the step is fitted to the current piece: the rate-optimal stable Euler
      step ``2/(a+b)``, and, if the piece is stiff (``b/a > 16``) and stays the same,
      damped Chebyshev super-steps (an s-stage first-order Runge-Kutta-Chebyshev
      method whose stability polynomial is the Chebyshev polynomial on ``[a, b]``).
      A check where the residual grew (x1.5 after Euler, x10 after Chebyshev) rejects
      the steps since the last check (the state is restored) and falls back to the
      base step; so does too little progress over 3 checks (a tuned step can be stable
      on each piece yet cycle between two). Without ``adaptive_step`` it is plain
      constant-step Euler;
    * stop when the estimated error ``residual / sqrt(a)`` (``a`` of the current
      piece, or from the measured contraction) is below ``tol * (1 + ||W z + q||_inf)``,
      all in scaled units; or at the rounding floor;
    * ``status = "max_iter"`` after ``max_iter`` field evaluations without meeting the
      rule, ``"infeasible"`` if the neuron velocity converges to a primal
      infeasibility certificate (``W dz ~ 0`` with ``upper'y_+ + lower'y_- < 0`` for
      ``y = -dz``).

    Settings: ``lam`` (100.0, the thesis's gain), ``tol`` (1e-9), ``max_iter`` (20000),
    ``step`` (1.9, in (0, 2)), ``adaptive_step`` (True), ``check_every`` (5),
    ``eps_infeasible`` (1e-7), ``kernel`` ("reference": this numpy integrator, the
    oracle; "fast": the compiled network of :mod:`.rnn_fast` with the shortcut, the
    spectrum step and the active-set polish, falling back to "reference" with a
    :class:`~auvftc.clib.KernelFallbackWarning` if it cannot be compiled), ``polish``
    and ``shortcut`` (True; fast kernel only: ``False`` switches either off).

    The object caches everything that depends only on ``(H, E)`` (Cholesky solves,
    ``W``, scaling, ``lambda_max``) and reuses it while later problems have equal ``H``,
    ``E`` and the same set of bounded rows (``setups`` counts recomputations).
    """

    backend = "rnn"
    DEFAULTS: Mapping[str, Any] = {
        "lam": 100.0,
        "tol": 1e-9,
        "max_iter": 20000,
        "step": 1.9,
        "adaptive_step": True,
        "check_every": 5,
        "eps_infeasible": 1e-7,
        "kernel": "reference",
        "polish": True,
        "shortcut": True,
    }
    #: the integrators behind ``kernel``
    KERNELS = ("reference", "fast")
    # Pieces whose Jacobian spread b/a exceeds this use Chebyshev super-steps.
    _CHEB_KAPPA = 16.0
    # Stages per Chebyshev super-step: 2 sqrt(b/a), capped here (first cycles are shorter).
    _CHEB_MAX_STAGES = 256

    def __init__(self, **settings: Any) -> None:
        s = check_settings(self.backend, settings, self.DEFAULTS)
        self.lam = positive_float(s, "lam")
        self.tol = positive_float(s, "tol")
        self.max_iter = positive_int(s, "max_iter")
        self.step = positive_float(s, "step", upper=2.0)
        self.adaptive_step = bool(s["adaptive_step"])
        self.check_every = positive_int(s, "check_every")
        self.eps_infeasible = positive_float(s, "eps_infeasible")
        if s["kernel"] not in self.KERNELS:
            raise ConfigError(f"setting 'kernel' must be one of {', '.join(self.KERNELS)}, "
                              f"got {s['kernel']!r}")
        #: the integrator in use ("fast" only if its library could be had) and why
        self.kernel, self.kernel_note = "reference", "numpy reference integrator"
        if s["kernel"] == "fast":
            fn, why = fast_library()
            if fn is None:
                warn_fallback("rnn network", why)
                self.kernel_note = f"fast kernel unavailable: {why}"
            else:
                self.kernel, self.kernel_note = "fast", why
        # float settings vector of the compiled network (rnn_fast.SETTINGS_SIZE)
        self._fast_settings = np.array([self.tol, self.max_iter, self.check_every,
                                        self.eps_infeasible, self.lam, bool(s["polish"]),
                                        bool(s["shortcut"])], dtype=float)
        self.settings = s
        # the compiled network's input buffer and its address (never pickled)
        self._scratch: tuple | None = None
        self._data: _RNNData | None = None
        #: number of times the (H, E)-dependent preprocessing was (re)computed
        self.setups = 0

    def __getstate__(self) -> dict[str, Any]:
        # a raw address must not outlive its buffer (FMU states pickle the solver)
        return {k: v for k, v in self.__dict__.items() if k != "_scratch"}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        self._scratch = None

    def _prepare(self, qp: QP) -> _RNNData:
        data = self._data
        if data is None or not data.matches(qp):
            data = _RNNData(qp)
            self._data = data
            self.setups += 1
        return data

    def solve(self, qp: QP, warm_start: QPResult | np.ndarray | None = None) -> QPResult:
        """Run the network on ``qp``; ``warm_start`` seeds the neuron state ``z``.

        ``warm_start`` may be a previous :class:`QPResult` (its ``z``, from either
        backend) or a ``(m,)`` array in the convention of ``QPResult.z``; it is ignored
        if its length differs from ``qp.m`` or it is not finite.

        Returns a :class:`QPResult` with the output ``x = H^-1 (E^T z - f)`` (n,) (thesis
        eq. 3.16) at the network's final state ``z`` (m,, unscaled, 0 on dropped rows),
        ``iterations`` = field evaluations, ``neural_time`` in seconds of the gain
        ``lam`` and ``residual`` the fixed-point residual in scaled units.
        """
        t0 = time.perf_counter()
        qp = check_qp(qp)
        if self.kernel == "fast":
            return self._solve_fast(qp, warm_start, t0)
        data = self._prepare(qp)
        n, m = qp.n, qp.m
        a = chol_solve(data.L, qp.f)
        a *= -1.0  # unconstrained optimum -H^-1 f (thesis's output offset, SPEC §5)
        z_full = np.zeros(m)
        info: dict[str, Any] = {"rows_used": int(data.keep.size), "setups": self.setups}

        def result(x: np.ndarray, status: str, it: int, res: float, ntime: float) -> QPResult:
            return QPResult(
                x=read_only(x), status=status, iterations=it, residual=float(res),
                solve_time=time.perf_counter() - t0, z=read_only(z_full), neural_time=ntime,
                backend=self.backend, info=info,
            )

        zr = data.zero_rows
        if zr.size and (np.any(qp.lower[zr] > 0.0) or np.any(qp.upper[zr] < 0.0)):
            # A zero row needs 0 in [lower_i, upper_i]: impossible.
            return result(a if all_finite(a) else fallback_x(n, warm_start), "infeasible", 0, math.inf, 0.0)
        k = data.keep.size
        if k == 0:
            # Unconstrained (or only vacuous rows): no neurons, x = -H^-1 f.
            return result(a, "solved", 0, 0.0, 0.0)

        keep, d = data.keep, data.d
        q = data.Ek @ a
        q *= d  # scaled q = -D E H^-1 f
        lo = d * qp.lower[keep]
        hi = d * qp.upper[keep]
        z0 = warm_vector(warm_start, m, "z")
        z_init = z0[keep] / d if z0 is not None else np.zeros(k)

        with np.errstate(over="ignore", invalid="ignore"):  # blow-ups are rejected, not warned
            z, status, iters, res, ntime, run_info = self._integrate(data, q, lo, hi, z_init)
        info.update(run_info)
        x = data.R @ z + a
        if status == "numerical_error" or not all_finite(x):
            return result(fallback_x(n, warm_start), "numerical_error", iters, res, ntime)
        z_full[keep] = d * z
        return result(x, status, iters, res, ntime)

    def _solve_fast(self, qp: QP, warm_start: Any, t0: float) -> QPResult:
        """:meth:`solve` by the compiled network (:mod:`.rnn_fast`): one C call.

        ``H`` that is not positive definite raises ConfigError, as :class:`QP`'s
        validation does (a :meth:`QP.trusted` problem is not validated)."""
        n, m = qp.n, qp.m
        ni = len(INFO_KEYS)
        z0 = warm_vector(warm_start, m, "z")
        # one input buffer (H, f, E, lower, upper, z0) kept by the solver and one fresh
        # output buffer (x, z, info): two addresses per call instead of eleven (each
        # read-only array's address costs ~1.7 µs through numpy)
        sizes = (n * n, n, m * n, m, m, m)
        scratch = self._scratch
        if scratch is None or scratch[3] != (n, m):
            buf = np.empty(sum(sizes))
            scratch = self._scratch = (buf, address(buf), np.cumsum((0,) + sizes), (n, m))
        buf, base, off, _ = scratch
        buf[off[0]:off[1]] = qp.H.ravel()
        buf[off[1]:off[2]] = qp.f
        buf[off[2]:off[3]] = qp.E.ravel()
        buf[off[3]:off[4]] = qp.lower
        buf[off[4]:off[5]] = qp.upper
        if z0 is not None:
            buf[off[5]:off[6]] = z0
        out = np.empty(n + m + ni)
        po = address(out)
        step = out.itemsize
        fn = fast_library()[0]
        code = fn(n, m, base, base + int(off[1]) * step, base + int(off[2]) * step,
                  base + int(off[3]) * step, base + int(off[4]) * step,
                  None if z0 is None else base + int(off[5]) * step,
                  address(self._fast_settings), po, po + n * step, po + (n + m) * step)
        x, z, info_vec = out[:n], out[n:n + m], out[n + m:]
        status = FAST_STATUS[code]
        if status == "not_pd":
            raise ConfigError("H must be positive definite (Cholesky factorisation failed)")
        info: dict[str, Any] = dict(zip(INFO_KEYS, info_vec.tolist()))
        info["kernel"] = "fast"
        iters = int(info["iterations"])
        if status == "numerical_error":
            x = fallback_x(n, warm_start)
        return QPResult(x=read_only(x), status=status, iterations=iters,
                        residual=float(info["residual"]),
                        solve_time=time.perf_counter() - t0, z=read_only(z),
                        neural_time=float(info["neural_time"]), backend=self.backend,
                        info=info)

    def _integrate(
        self, data: _RNNData, q: np.ndarray, lo: np.ndarray, hi: np.ndarray, z_init: np.ndarray
    ) -> tuple[np.ndarray, str, int, float, float, dict[str, Any]]:
        """Integrate eq. 3.15 on the scaled network in neural time.

        ``q``, ``lo``, ``hi``: ``(k,)`` scaled ``q`` and bounds of the ``k`` kept rows;
        ``z_init``: ``(k,)`` scaled initial neuron state. Returns ``(z, status,
        iterations, residual, neural_time, info)`` with ``z`` the scaled final state
        ``(k,)`` and ``neural_time`` in seconds.

        Two explicit integrators of the same ODE (selection: class docstring).

        Euler, step ``alpha = lam*dt`` (4 numpy calls per step, no allocation)::

            [v; g] = Ke @ [z; 1]     v = alpha (W z + q - z),  g = v - (1 - alpha) z
            p      = clip(v, alpha*lo, alpha*hi)      # = alpha * P_X(W z + q - z)
            z_new  = p - g                            # = z + alpha (P_X(.) - W z - q)

        Chebyshev (restarted every ``s`` stages: one s-stage Runge-Kutta-Chebyshev
        super-step of first order, stability polynomial = Chebyshev polynomial of the
        piece's spectral interval ``[a, b]``; Saad, Iterative Methods, Alg. 12.1)::

            [v; s] = Kc @ [z; 1]     v = W z + q - z,  s = W z + q
            r      = clip(v, lo, hi) - s              # = F(z) / lam, the network's velocity
            d      = c1_j d + c2_j r;   z += d        # three-term Chebyshev recurrence

        Both only evaluate the network's vector field ``F(z)``. Neural time advances by
        ``alpha / lam`` per Euler step and by ``h_s / lam`` per super-step, where
        ``h_s = -P_s'(0)`` is its consistent step length.

        One pass of the loop is one check interval; its sections are the methods of
        :class:`_Integration`, in this order.
        """
        run = _Integration(self, data, q, lo, hi, z_init)
        max_iter = self.max_iter
        while run.it < max_iter:
            nsteps = min(run.nsteps_next, max_iter - run.it)
            nsteps = run.euler_steps(nsteps) if run.mode == "euler" else run.chebyshev_steps(nsteps)
            run.it += nsteps
            if not run.check_finite():
                break
            if run.reject_step():
                continue
            if run.converged(nsteps) or run.infeasible():
                break
            run.adapt(nsteps)
            run.choose_interval(nsteps)
        return run.outcome()

    def _region(self, W: np.ndarray, mask: np.ndarray) -> dict[str, Any]:
        """Spectrum of the network's Jacobian on the linear piece with clipped set ``mask``.

        There ``F(z)/lam = -(J z - c)`` with ``J = [[W_SS, W_SN], [0, I]]`` (clipped
        neurons S first), so ``eig(J) = eig(W_SS) ∪ {1}`` -- real, in ``[a, b]`` with
        ``a = min(1, mu_min(W_SS))`` (zero eigenvalues of dependent rows are ignored: they
        do not move x) and ``b = max(1, mu_max(W_SS))``. Returns the rate-optimal stable
        Euler step ``2/(a+b)`` (capped at ``step/b``), its contraction, and the
        Chebyshev recurrence coefficients for ``[a, b]`` when ``b/a`` is large.
        """
        idx = np.flatnonzero(mask)
        if idx.size == 0:
            a, b = 1.0, 1.0
        else:
            ev = eigvalsh(W[np.ix_(idx, idx)])
            top = float(ev[-1])
            nz = ev[ev > 1e-10 * max(top, 1.0)]
            a = min(1.0, float(nz[0])) if nz.size else 1.0
            b = max(1.0, top)
        alpha = min(2.0 / (a + b), self.step / b)
        rho_e = max(abs(1.0 - alpha * a), abs(1.0 - alpha * b))
        out: dict[str, Any] = {"a": a, "b": b, "kappa": b / a, "alpha": alpha, "rho_euler": rho_e}
        if b / a > self._CHEB_KAPPA:
            s = int(min(max(math.ceil(2.0 * math.sqrt(b / a)), 4), self._CHEB_MAX_STAGES))
            theta, delta = 0.5 * (b + a), 0.5 * (b - a)
            sigma = theta / delta
            c1 = np.empty(s)
            c2 = np.empty(s)
            c1[0], c2[0] = 0.0, 1.0 / theta
            rho_prev = 1.0 / sigma
            for j in range(1, s):
                rho_new = 1.0 / (2.0 * sigma - rho_prev)
                c1[j] = rho_new * rho_prev
                c2[j] = 2.0 * rho_new / delta
                rho_prev = rho_new
            t = math.acosh(sigma)
            jj = np.arange(1, s + 1)
            h = 2.0 * jj * np.tanh(jj * t) / ((b - a) * math.sinh(t))  # -P_j'(0)
            out.update(s=s, c1=c1, c2=c2, h=h, t=t)
        return out

    def _infeasible(self, W: np.ndarray, dz: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> bool:
        """Is ``y = -dz`` (the direction the neurons drift in) a Farkas certificate?

        ``{lo <= E x <= hi}`` is empty iff some ``y`` has ``E^T y = 0`` and
        ``hi' y_+ + lo' y_- < 0`` (``y_- = min(y, 0)``); in scaled units ``E^T y = 0`` iff
        ``W y = 0``.
        """
        nrm = float(np.abs(dz).max())
        if not nrm > 0.0:
            return False
        y = -dz / nrm
        y[np.abs(y) <= 1e-9] = 0.0
        if float(np.abs(W @ y).max()) > self.eps_infeasible:
            return False
        pos = y > 0
        neg = y < 0
        if np.any(pos & ~np.isfinite(hi)) or np.any(neg & ~np.isfinite(lo)):
            return False
        support = float(hi[pos] @ y[pos] + lo[neg] @ y[neg])
        size = float(np.abs(np.concatenate([hi[pos], lo[neg]])).max(initial=0.0))
        return support < -self.eps_infeasible * (1.0 + size)


class _Integration:
    """State of one integration of eq. 3.15 by :meth:`RNNSolver._integrate`.

    All quantities are in the scaled units of the network (rows scaled so that
    ``diag(W) = 1``); steps ``alpha = lam*dt`` are dimensionless, neural time is in
    seconds. The methods are the sections of one check interval: integrate
    (:meth:`euler_steps` / :meth:`chebyshev_steps`), :meth:`check_finite`,
    :meth:`reject_step`, :meth:`converged`, :meth:`infeasible`, :meth:`adapt`,
    :meth:`choose_interval`; :meth:`outcome` is the result.
    """

    __slots__ = (
        # problem (scaled) and the solver's settings
        "solver", "data", "W", "q", "lo", "hi", "k", "lam", "adaptive", "tol", "check",
        # buffers: two states [z; 1] used in turn, field products, the step matrices
        "zbuf", "cur", "vg", "v", "g", "p", "tmp", "dvec", "eye", "Ke", "Kc",
        # integrator: "euler" with step alpha (alpha0: base step, -1 until needed) or
        # "chebyshev" with super-steps of cheb_len stages of the piece cheb
        "mode", "alpha", "alpha0", "alo", "ahi", "cheb", "cheb_len",
        # the linear piece the integrator is tuned for, and the clipped sets seen
        "spec", "region", "region_a", "region_rho", "in_region", "mask", "prev_mask",
        # last check: residual, its scale; state to return to if the next is rejected
        "res", "scale", "res_prev", "z_save", "ntime_save", "prev_check_alpha",
        # progress reference and counters of the stall test and of the back-off
        "res_ref", "stall", "hold", "backoff_len",
        # totals and outcome
        "it", "ntime", "nsteps_next", "status", "adaptations", "backoffs", "stalls",
        "cheb_stages",
    )

    def __init__(
        self, solver: RNNSolver, data: _RNNData, q: np.ndarray, lo: np.ndarray, hi: np.ndarray,
        z_init: np.ndarray,
    ) -> None:
        W = data.W
        k = q.size
        self.solver, self.data, self.W, self.q, self.lo, self.hi, self.k = solver, data, W, q, lo, hi, k
        self.lam = solver.lam
        self.adaptive = solver.adaptive_step
        self.tol = solver.tol
        self.check = solver.check_every
        self.eye = np.eye(k)
        self.zbuf = [np.empty(k + 1), np.empty(k + 1)]
        self.zbuf[0][:k] = z_init
        self.zbuf[0][k] = 1.0
        self.zbuf[1][k] = 1.0
        self.cur = 0
        self.vg = np.empty(2 * k)
        self.v = self.vg[:k]
        self.g = self.vg[k:]
        self.p = np.empty(k)
        self.tmp = np.empty(k)
        self.dvec = np.empty(k)
        self.Ke = np.empty((2 * k, k + 1))
        self.Kc: np.ndarray | None = None
        self.spec: dict[str, Any] = {}
        self.region: np.ndarray | None = None
        self.region_a = 0.0
        self.region_rho = 1.0
        self.alpha0 = -1.0
        self.adaptations = 0
        if self.adaptive:
            # Start on the piece of z(0): clipped set of W z0 + q - z0.
            v0 = W @ z_init + q - z_init
            mask0 = (v0 < lo) | (v0 > hi)
            self.tune_to(mask0)
            self.region = mask0
            self.set_euler_step(self.spec["alpha"])
        else:
            self.set_euler_step(self.base_step())
        self.mode = "euler"
        self.cheb: dict[str, Any] = {}
        self.cheb_len = 0
        self.in_region = False
        self.mask: np.ndarray | None = None
        self.prev_mask: np.ndarray | None = None
        self.res = math.inf
        self.scale = 1.0
        self.res_prev = math.inf
        self.z_save = z_init.copy()
        self.ntime_save = 0.0
        self.prev_check_alpha = -1.0
        self.res_ref = math.inf  # progress reference for the stall test
        self.stall = 0
        self.hold = 0
        self.backoff_len = 2
        self.it = 0
        self.ntime = 0.0
        self.nsteps_next = 1  # first look after one step: catches inactive / warm-started cases
        self.status = "max_iter"
        self.backoffs = 0
        self.stalls = 0
        self.cheb_stages = 0

    # ---- integrator set-up ------------------------------------------------------------
    def base_step(self) -> float:
        """The globally stable Euler step ``step / lambda_max(W)``; ``lambda_max`` is only
        computed (once) when this is first needed."""
        if self.alpha0 < 0.0:
            self.alpha0 = self.solver.step / max(self.data.lam_max, 1.0)
        return self.alpha0

    def set_euler_step(self, alpha: float) -> None:
        """Euler with step ``alpha``: ``Ke = [[alpha (W - I), alpha q], [alpha W - I, alpha q]]``
        and the clip bounds ``alpha*lo``, ``alpha*hi``."""
        k, Ke, eye = self.k, self.Ke, self.eye
        np.multiply(self.W, alpha, out=Ke[:k, :k])
        Ke[:k, :k] -= alpha * eye
        Ke[:k, k] = alpha * self.q
        Ke[k:, :k] = Ke[:k, :k]
        Ke[k:, :k] -= (1.0 - alpha) * eye
        Ke[k:, k] = Ke[:k, k]
        self.alpha = alpha
        self.alo, self.ahi = alpha * self.lo, alpha * self.hi

    def tune_to(self, mask: np.ndarray) -> None:
        """Fit the integrator to the piece with clipped set ``mask`` (spectrum, optimal
        Euler step and its contraction: :meth:`RNNSolver._region`)."""
        spec = self.solver._region(self.W, mask)
        self.spec = spec
        self.region_a = spec["a"]
        self.region_rho = spec["rho_euler"]
        self.adaptations += 1

    # ---- one check interval -----------------------------------------------------------
    def euler_steps(self, nsteps: int) -> int:
        """``nsteps`` Euler steps, then the residual ``||F(z_prev)||_inf / lam``, its scale
        ``1 + ||W z + q||_inf`` and the clipped set. Returns ``nsteps``."""
        k, zbuf, cur, vg, v, g, p = self.k, self.zbuf, self.cur, self.vg, self.v, self.g, self.p
        Ke, alo, ahi, alpha = self.Ke, self.alo, self.ahi, self.alpha
        # local names: this is the per-step inner loop of every solve
        dot, maximum, minimum, subtract = np.dot, np.maximum, np.minimum, np.subtract
        for _ in range(nsteps):
            zc = zbuf[cur]
            dot(Ke, zc, out=vg)
            maximum(v, alo, out=p)
            minimum(p, ahi, out=p)
            subtract(p, g, out=zbuf[1 - cur][:k])
            cur = 1 - cur
        self.cur = cur
        self.ntime += nsteps * alpha / self.lam
        zc = zbuf[cur][:k]
        tmp = self.tmp
        subtract(zc, zbuf[1 - cur][:k], out=tmp)  # = alpha * F(z_prev) / lam
        self.res = float(np.abs(tmp).max()) / alpha
        self.scale = 1.0 + float(np.abs(p).max()) / alpha  # ~ ||W z + q||_inf
        self.mask = (v < alo) | (v > ahi)
        return nsteps

    def chebyshev_steps(self, nsteps: int) -> int:
        """One Chebyshev super-step of ``min(nsteps, cheb_len)`` stages, then the residual
        at the new state (a field evaluation for the check, not a step). Returns the
        number of stages."""
        k, zaug, vg, v, g, p = self.k, self.zbuf[self.cur], self.vg, self.v, self.g, self.p
        Kc, lo, hi, tmp, dvec, cheb = self.Kc, self.lo, self.hi, self.tmp, self.dvec, self.cheb
        zc = zaug[:k]
        c1, c2 = cheb["c1"], cheb["c2"]
        dot, maximum, minimum, subtract, multiply, add = (
            np.dot, np.maximum, np.minimum, np.subtract, np.multiply, np.add)
        nsteps = min(nsteps, self.cheb_len)
        for j in range(nsteps):
            dot(Kc, zaug, out=vg)  # v = Wz+q-z, g = s = Wz+q
            maximum(v, lo, out=p)
            minimum(p, hi, out=p)
            subtract(p, g, out=tmp)  # r = P_X(v) - s
            if j == 0:
                multiply(tmp, c2[0], out=dvec)
            else:
                multiply(dvec, c1[j], out=dvec)
                multiply(tmp, c2[j], out=p)
                add(dvec, p, out=dvec)
            add(zc, dvec, out=zc)
        self.ntime += cheb["h"][nsteps - 1] / self.lam
        self.cheb_stages += nsteps
        dot(Kc, zaug, out=vg)
        maximum(v, lo, out=p)
        minimum(p, hi, out=p)
        subtract(p, g, out=tmp)
        self.res = float(np.abs(tmp).max())
        self.scale = 1.0 + float(np.abs(p).max())
        self.mask = (v < lo) | (v > hi)
        return nsteps

    def check_finite(self) -> bool:
        """False (state restored, status ``"numerical_error"``) if the untuned network blew
        up; a blow-up of a tuned step only makes the residual infinite, so that
        :meth:`reject_step` undoes it."""
        if math.isfinite(self.res) and math.isfinite(self.scale):
            return True
        if not self.adaptive or (self.mode == "euler" and self.alpha == self.alpha0):
            self.zbuf[self.cur][: self.k] = self.z_save
            self.status = "numerical_error"
            return False
        self.res = math.inf
        return True

    def reject_step(self) -> bool:
        """Step rejection: a tuned step made the residual grow (x1.5 after Euler, x10
        after Chebyshev). Undo the interval and back off to the base step for a hold
        that doubles with each back-off (up to 64 checks). True if rejected."""
        tuned = self.mode != "euler" or self.alpha != self.alpha0
        growth = 10.0 if self.mode == "chebyshev" else 1.5
        if not (self.adaptive and tuned and self.res > growth * self.res_prev):
            return False
        self.zbuf[self.cur][: self.k] = self.z_save
        self.ntime = self.ntime_save
        self.res = self.res_prev
        self.mode = "euler"
        self.set_euler_step(self.base_step())
        self.region = None
        self.hold = self.backoff_len
        self.backoff_len = min(2 * self.backoff_len, 64)
        self.backoffs += 1
        self.nsteps_next = self.check
        self.prev_check_alpha = -1.0
        return True

    def converged(self, nsteps: int) -> bool:
        """Stopping rule: the estimated error ``res / sqrt(a)`` is below ``tol * scale``
        (``a`` of the tuned piece, else from the contraction measured over the last
        ``nsteps`` equal Euler steps, else assumed), or the residual stagnates at the
        rounding floor. Sets ``in_region`` for the sections after it."""
        res, res_prev, alpha = self.res, self.res_prev, self.alpha
        self.in_region = self.region is not None and np.array_equal(self.mask, self.region)
        if self.in_region:
            a_est = self.region_a
        elif self.mode == "euler" and self.prev_check_alpha == alpha and 0.0 < res_prev < math.inf:
            rho_hat = (res / res_prev) ** (1.0 / nsteps) if res > 0.0 else 0.0
            a_est = (1.0 - rho_hat) / alpha if rho_hat < 1.0 else 0.0
        else:
            a_est = 0.01 / alpha  # unknown rate: assume rho = 0.99 per Euler step
        if res == 0.0 or (a_est > 0.0 and res <= self.tol * self.scale * math.sqrt(a_est)):
            self.status = "solved"
            return True
        if res >= 0.5 * res_prev:
            zmax = float(np.abs(self.zbuf[self.cur][: self.k]).max())
            if res <= 64.0 * _EPS * (self.scale + zmax) * math.sqrt(self.k):
                self.status = "solved"  # stagnating at the rounding floor: met to precision
                return True
        return False

    def infeasible(self) -> bool:
        """Once past ``10 * check_every`` steps and progressing slowly: is the neuron
        velocity a Farkas certificate (:meth:`RNNSolver._infeasible`)?"""
        if self.it >= 10 * self.check and self.res >= 0.5 * self.res_prev:
            if self.mode == "euler":
                self.tmp /= self.alpha
            if self.solver._infeasible(self.W, self.tmp, self.lo, self.hi):
                self.status = "infeasible"
                return True
        return False

    def adapt(self, nsteps: int) -> None:
        """Integrator adaptation (with ``adaptive_step``), then accept the interval: its
        state becomes the one a rejection of the next interval returns to."""
        new_mode, new_alpha = self.mode, self.alpha
        if self.adaptive:
            new_mode, new_alpha = self._retune(nsteps)
        mode, alpha, res = self.mode, self.alpha, self.res
        self.prev_mask = self.mask
        np.copyto(self.z_save, self.zbuf[self.cur][: self.k])
        self.ntime_save = self.ntime
        self.res_prev = res
        self.prev_check_alpha = alpha if mode == "euler" else -1.0
        if new_mode != mode or new_alpha != alpha:
            self.res_ref, self.stall = res, 0
        if new_mode == "euler" and (mode != "euler" or new_alpha != alpha):
            self.set_euler_step(new_alpha)
        self.mode = new_mode

    def _stalled(self, nsteps: int, tuned: bool) -> bool:
        """Stall test: a tuned interval that did not achieve at least half the
        log-reduction its piece predicts, three times without the residual halving."""
        if self.mode == "chebyshev":
            pred = 1.0 / math.cosh(nsteps * self.cheb["t"])
        else:
            pred = self.region_rho**nsteps if self.region is not None else 1.0
        if self.res < 0.5 * self.res_ref:
            self.res_ref, self.stall = self.res, 0
        elif tuned and self.res > self.res_prev * math.sqrt(pred):
            self.stall += 1
        return tuned and self.stall >= 3

    def _retune(self, nsteps: int) -> tuple[str, float]:
        """The integrator ``(mode, alpha)`` for the next interval, from what this check saw."""
        mode, alpha, in_region = self.mode, self.alpha, self.in_region
        same = self.prev_mask is not None and np.array_equal(self.mask, self.prev_mask)
        if self._stalled(nsteps, mode != "euler" or alpha != self.alpha0):
            # too little progress with a tuned step (e.g. it is stable on each piece but
            # the state cycles between two): base step
            self.region = None
            self.hold = 2
            self.stalls += 1
            self.res_ref, self.stall = self.res, 0
            return "euler", self.base_step()
        if mode == "chebyshev" and not in_region:
            self.region = None
            return "euler", self.base_step()  # left the piece: restart
        if self.hold > 0:
            self.hold -= 1
        elif same and not in_region:
            # a new piece, stable over one check interval: its optimal Euler step
            self.tune_to(self.mask)
            self.region = self.mask.copy()
            return mode, self.spec["alpha"]
        elif in_region and mode == "euler" and same and self.spec["kappa"] > self.solver._CHEB_KAPPA:
            self._start_chebyshev()  # confirmed again and stiff: Chebyshev super-steps
            return "chebyshev", alpha
        elif in_region and mode == "chebyshev":
            # accepted: lengthen the super-step after a decrease, shorten after growth
            cheb_len, s = self.cheb_len, self.cheb["s"]
            self.cheb_len = min(2 * cheb_len, s) if self.res < self.res_prev else max(4, cheb_len // 2)
        return mode, alpha

    def _start_chebyshev(self) -> None:
        """Chebyshev super-steps on the tuned piece: ``Kc = [[W - I, q], [W, q]]`` (built
        once per solve) and the first, short, super-step length."""
        if self.Kc is None:
            k, W, q = self.k, self.W, self.q
            Kc = np.empty((2 * k, k + 1))
            Kc[:k, :k] = W - self.eye
            Kc[:k, k] = q
            Kc[k:, :k] = W
            Kc[k:, k] = q
            self.Kc = Kc
        self.cheb = self.spec
        self.cheb_len = min(8, self.spec["s"])

    def choose_interval(self, nsteps: int) -> None:
        """Steps to the next check: short after any change; inside a confirmed piece grow
        (at most doubling) towards the number its contraction rate predicts are needed."""
        check = self.check
        if self.mode == "chebyshev":
            self.nsteps_next = self.cheb_len
        elif self.in_region and self.region_rho < 1.0 and self.region_a > 0.0 and self.res > 0.0:
            if self.region_rho <= 0.0:
                self.nsteps_next = 1  # the step is exact on this piece
            else:
                need = math.log(self.tol * self.scale * math.sqrt(self.region_a) / self.res) / math.log(
                    self.region_rho
                )
                self.nsteps_next = int(min(max(1, math.ceil(need) + 1), 2 * max(nsteps, check), 64 * check))
        else:
            self.nsteps_next = check

    def outcome(self) -> tuple[np.ndarray, str, int, float, float, dict[str, Any]]:
        """``(z, status, iterations, residual, neural_time, info)`` of the run."""
        alpha0 = self.alpha0
        run_info = {
            "lambda_max": self.data.lam_max_cached,
            "step0": alpha0 if alpha0 > 0.0 else None,
            "step": self.alpha,
            "dt": self.alpha / self.lam,
            "adaptations": self.adaptations,
            "backoffs": self.backoffs,
            "stalls": self.stalls,
            "chebyshev_stages": self.cheb_stages,
            "final_mode": self.mode,
        }
        return self.zbuf[self.cur][: self.k].copy(), self.status, self.it, self.res, self.ntime, run_info
