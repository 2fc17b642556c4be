"""Convex QP layer: the one-layer projection recurrent neural network and OSQP.

Problem (SPEC §5, thesis eq. 3.11)::

    min_x  1/2 x^T H x + f^T x    s.t.  lower <= E x <= upper

with ``H`` symmetric positive definite. Two backends solve it behind one interface:

``"rnn"``
    The one-layer projection recurrent neural network of thesis Ch. 2.8.1 / eq. 3.15-3.16
    (SPEC §5), integrated in neural time by explicit (Euler / Runge-Kutta-Chebyshev)
    steps. This is the solver the thesis's MPC-RNN is about; here the network's
    equilibrium really is what solves the QP.
``"osqp"``
    OSQP (ADMM) with tight tolerances and solution polishing: the reference the network
    is checked and timed against.

Use :func:`solve` for one-off problems and a solver object (:class:`RNNSolver`,
:class:`OSQPSolver`, or :func:`make_solver`) in a loop: the objects cache
factorisations (RNN) or the OSQP workspace (OSQP matrix updates + warm start).

Sign convention of the dual vector (both backends)
--------------------------------------------------
``QPResult.z`` is the multiplier of the row constraints in the convention of the
thesis's Lagrangian (eq. 3.12), ``L = 1/2 x'Hx + f'x - z'(Ex - eta)``:

* stationarity ``H x + f = E^T z``  (so ``x = H^-1 (E^T z - f)``, eq. 3.16), and
* ``z_i > 0`` only if row ``i`` sits on its lower bound, ``z_i < 0`` only if it sits on
  its upper bound, ``z_i = 0`` for inactive rows.

For the network this is its neuron state (unscaled). For OSQP, whose own multiplier
``y`` satisfies ``H x + f + E^T y = 0``, the result stores ``z = -y``. A ``QPResult``
from either backend can therefore warm-start either backend.

See ``docs/qp.md`` for the derivation, the scaling and step choice, the stopping rule
and measured accuracy/iteration counts.
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.linalg import lapack as _lapack

from ..errors import ConfigError

__all__ = [
    "BACKENDS",
    "STATUSES",
    "QP",
    "QPResult",
    "RNNSolver",
    "OSQPSolver",
    "make_solver",
    "solve",
]

BACKENDS = ("rnn", "osqp")
STATUSES = ("solved", "max_iter", "infeasible", "numerical_error")

# Relative asymmetry of H that is accepted (and removed by symmetrising).
_SYM_TOL = 1e-9


def _as_float_array(value: Any, name: str, ndim: int) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float, copy=True)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"{name} must be a numeric array, got {type(value).__name__}: {exc}") from None
    if arr.ndim != ndim:
        raise ConfigError(f"{name} must be {ndim}-D, got shape {arr.shape}")
    return arr


def _all_finite(arr: np.ndarray) -> bool:
    # Fast path: a NaN/inf anywhere makes the sum non-finite; a finite sum proves it.
    if math.isfinite(float(arr.sum())):
        return True
    return bool(np.isfinite(arr).all())


def _cholesky(H: np.ndarray) -> np.ndarray | None:
    """Lower Cholesky factor of ``H`` (LAPACK dpotrf), or None if not positive definite."""
    c, info = _lapack.dpotrf(H, lower=1, clean=1)
    if info != 0 or not np.all(np.diag(c) > 0.0):
        return None
    return c


def _chol_solve(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``H^-1 B`` from the lower Cholesky factor ``L`` (LAPACK dpotrs)."""
    x, info = _lapack.dpotrs(L, B, lower=1)
    if info != 0:  # pragma: no cover - only for malformed input
        raise ValueError(f"dpotrs failed (info={info})")
    return x


def _eigvalsh(A: np.ndarray) -> np.ndarray:
    """Eigenvalues (ascending) of a symmetric matrix (LAPACK dsyevd, no numpy wrapper)."""
    out = _lapack.dsyevd(A, compute_v=0)
    if out[-1] != 0:  # pragma: no cover
        return np.linalg.eigvalsh(A)
    return out[0]


def _lambda_max(A: np.ndarray) -> float:
    """Largest eigenvalue of a symmetric matrix (LAPACK dsyevr, top eigenvalue only)."""
    k = A.shape[0]
    out = _lapack.dsyevr(A, compute_v=0, range="I", il=k, iu=k)
    if out[-1] != 0:  # pragma: no cover
        return float(np.linalg.eigvalsh(A)[-1])
    return float(out[0][0])


# --------------------------------------------------------------------------------------
# Problem and result containers
# --------------------------------------------------------------------------------------


@dataclass(frozen=True, eq=False)
class QP:
    """``min 1/2 x'Hx + f'x  s.t.  lower <= E x <= upper`` (SPEC §5, thesis eq. 3.11).

    Parameters
    ----------
    H : (n, n) array
        Symmetric positive definite Hessian. Asymmetry up to a relative 1e-9 (rounding
        from ``G^T Q G`` products) is accepted and removed by symmetrising.
    f : (n,) array
        Linear term.
    E : (m, n) array or None
        Constraint rows (bounds on single variables are rows of ``E`` too). ``m`` may be
        0; ``None`` means no constraints.
    lower, upper : (m,) arrays or None
        Row bounds; ``-inf`` / ``+inf`` allowed (``None`` means all infinite). Must satisfy
        ``lower <= upper``, ``lower < +inf`` and ``upper > -inf`` element-wise.

    All arrays are copied to read-only float64 arrays; the Cholesky factor of ``H``
    computed during validation is kept (``qp.cholesky``) so solvers do not repeat it.

    Raises
    ------
    auvftc.errors.ConfigError
        Naming the offending argument: wrong shape, non-finite ``H``/``f``/``E``, NaN
        bounds, ``H`` not symmetric positive definite, ``lower > upper``.
    """

    H: np.ndarray
    f: np.ndarray
    E: np.ndarray | None = None
    lower: np.ndarray | None = None
    upper: np.ndarray | None = None
    _chol: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        H = _as_float_array(self.H, "H", 2)
        n = H.shape[0]
        if H.shape != (n, n) or n == 0:
            raise ConfigError(f"H must be a non-empty square (n, n) matrix, got shape {H.shape}")
        if not _all_finite(H):
            raise ConfigError("H contains NaN or inf")
        diff = H - H.T
        np.abs(diff, out=diff)
        asym = float(diff.max())
        if asym > 0.0:
            scale = float(np.abs(H).max())
            if asym > _SYM_TOL * scale:
                raise ConfigError(f"H must be symmetric: max |H - H^T| = {asym:.3g} (max |H| = {scale:.3g})")
            H = 0.5 * (H + H.T)
        chol = _cholesky(H)
        if chol is None:
            raise ConfigError("H must be positive definite (Cholesky factorisation failed)")

        f = _as_float_array(self.f, "f", 1)
        if f.shape != (n,):
            raise ConfigError(f"f must have shape ({n},) to match H, got {f.shape}")
        if not _all_finite(f):
            raise ConfigError("f contains NaN or inf")

        if self.E is None:
            E = np.zeros((0, n))
        else:
            E = _as_float_array(self.E, "E", 2)
            if E.shape[1] != n:
                if E.size == 0:
                    E = np.zeros((E.shape[0], n))
                else:
                    raise ConfigError(f"E must have shape (m, {n}) to match H, got {E.shape}")
            if not _all_finite(E):
                raise ConfigError("E contains NaN or inf")
        m = E.shape[0]

        bounds = []
        for name, value, fill in (("lower", self.lower, -np.inf), ("upper", self.upper, np.inf)):
            if value is None:
                b = np.full(m, fill)
            else:
                b = _as_float_array(value, name, 1)
                if b.shape != (m,):
                    raise ConfigError(f"{name} must have shape ({m},) to match E, got {b.shape}")
            bounds.append(b)
        lower, upper = bounds
        # One cheap test for the usual case; the detailed ones only to word the error.
        if m and not (
            bool((lower <= upper).all()) and float(lower.max()) < np.inf and float(upper.min()) > -np.inf
        ):
            for name, b in (("lower", lower), ("upper", upper)):
                if np.isnan(b).any():
                    raise ConfigError(f"{name} contains NaN (use -inf/+inf for absent bounds)")
            if (lower == np.inf).any():
                i = int(np.flatnonzero(lower == np.inf)[0])
                raise ConfigError(f"lower must be < +inf, got lower[{i}] = inf")
            if (upper == -np.inf).any():
                i = int(np.flatnonzero(upper == -np.inf)[0])
                raise ConfigError(f"upper must be > -inf, got upper[{i}] = -inf")
            bad = lower > upper
            i = int(np.flatnonzero(bad)[0])
            raise ConfigError(
                f"lower must be <= upper (problem is infeasible): lower[{i}] = {lower[i]:.6g} "
                f"> upper[{i}] = {upper[i]:.6g} ({int(bad.sum())} row(s))"
            )

        for arr in (H, f, E, lower, upper, chol):
            arr.setflags(write=False)
        object.__setattr__(self, "H", H)
        object.__setattr__(self, "f", f)
        object.__setattr__(self, "E", E)
        object.__setattr__(self, "lower", lower)
        object.__setattr__(self, "upper", upper)
        object.__setattr__(self, "_chol", chol)

    @property
    def n(self) -> int:
        """Number of variables."""
        return self.H.shape[0]

    @property
    def m(self) -> int:
        """Number of constraint rows."""
        return self.E.shape[0]

    @property
    def cholesky(self) -> np.ndarray:
        """Lower Cholesky factor ``L`` of ``H`` (``H = L L^T``), read-only."""
        return self._chol

    def objective(self, x: np.ndarray) -> float:
        """``1/2 x'Hx + f'x``."""
        x = np.asarray(x, dtype=float)
        return float(0.5 * x @ self.H @ x + self.f @ x)

    def _kkt_parts(self, x: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, ...]:
        x = np.asarray(x, dtype=float)
        z = np.asarray(z, dtype=float)
        Hx = self.H @ x
        Etz = self.E.T @ z
        s = self.E @ x
        prim = np.maximum(np.maximum(self.lower - s, s - self.upper), 0.0)
        # z_i > 0 points at lower_i, z_i < 0 at upper_i (module docstring)
        bound = np.where(z > 0, self.lower, np.where(z < 0, self.upper, 0.0))
        finite = np.isfinite(bound)
        gap = np.where(finite & (z != 0), np.abs(z) * np.abs(s - np.where(finite, bound, 0.0)), 0.0)
        dual_inf = np.where(finite, 0.0, np.abs(z))  # multiplier of an infinite bound
        return Hx, Etz, s, prim, gap, dual_inf, z

    def kkt_residual(self, x: np.ndarray, z: np.ndarray) -> float:
        """KKT residual in original units of the pair ``(x, z)`` (convention of ``QPResult.z``).

        Maximum of: stationarity ``||Hx + f - E'z||_inf``; primal violation of
        ``lower <= Ex <= upper``; complementarity ``|z_i| * |(Ex)_i - bound_i|`` for the
        bound the sign of ``z_i`` points at (``lower`` for ``z_i > 0``, ``upper`` for
        ``z_i < 0``); dual infeasibility ``|z_i|`` if that bound is infinite.
        """
        Hx, Etz, s, prim, gap, dual_inf, z = self._kkt_parts(x, z)
        stat = Hx + self.f - Etz
        return float(max(np.abs(stat).max(), prim.max(initial=0.0), gap.max(initial=0.0), dual_inf.max(initial=0.0)))

    def kkt_residual_rel(self, x: np.ndarray, z: np.ndarray) -> float:
        """:meth:`kkt_residual` with each part relative to the size of its terms."""
        Hx, Etz, s, prim, gap, dual_inf, z = self._kkt_parts(x, z)
        fmax = float(np.abs(self.f).max())
        stat = float(np.abs(Hx + self.f - Etz).max()) / (
            1.0 + max(float(np.abs(Hx).max()), fmax, float(np.abs(Etz).max(initial=0.0)))
        )
        ssc = 1.0 + float(np.abs(s).max(initial=0.0))
        zsc = 1.0 + float(np.abs(z).max(initial=0.0))
        return float(
            max(stat, prim.max(initial=0.0) / ssc, gap.max(initial=0.0) / (ssc * zsc), dual_inf.max(initial=0.0) / zsc)
        )


@dataclass(frozen=True, eq=False)
class QPResult:
    """Result of :func:`solve` / ``Solver.solve``.

    Attributes
    ----------
    x : (n,) array
        Primal solution; always finite. If no finite iterate exists it is the warm-start
        ``x`` (when one was given and finite) or zeros, with a non-"solved" status.
    status : str
        ``"solved"`` (stopping rule met), ``"max_iter"`` (not converged within the
        iteration cap: x is the last iterate, not a solution), ``"infeasible"`` (primal
        infeasibility certificate found, or a zero constraint row with ``0`` outside
        its bounds), ``"numerical_error"`` (non-finite values, OSQP internal failure or
        an OSQP answer that fails the KKT check).
    iterations : int
        Network field evaluations = Euler steps / Chebyshev stages (rnn) or ADMM
        iterations (osqp).
    residual : float
        rnn: the network's fixed-point (natural) residual
        ``||P_X(W z + q - z) - (W z + q)||_inf`` in scaled units (rows scaled so that
        ``diag(W) = 1``), at the last check. osqp: ``max(prim_res, dual_res)`` as
        reported by OSQP (original units).
    solve_time : float
        Wall time of the solve call in seconds (``time.perf_counter``), including
        problem preprocessing (factorisations, scaling, OSQP setup/update).
    z : (m,) array
        Row multipliers, convention ``H x + f = E^T z`` (see module docstring); for rnn
        the unscaled neuron state, for osqp ``-y``.
    neural_time : float
        rnn: network time integrated, ``sum_k dt_k`` (``lam * dt_k`` the step of each
        Euler / Chebyshev super-step), in seconds for the thesis's gain ``lam``; 0.0 for
        osqp.
    backend : str
        ``"rnn"`` or ``"osqp"``.
    info : Mapping
        Backend-specific diagnostics (e.g. ``lambda_max``, ``step0``, ``step``,
        ``setups``, OSQP's raw status).
    """

    x: np.ndarray
    status: str
    iterations: int
    residual: float
    solve_time: float
    z: np.ndarray
    neural_time: float = 0.0
    backend: str = ""
    info: Mapping[str, Any] = field(default_factory=dict)

    @property
    def converged(self) -> bool:
        """``status == "solved"``."""
        return self.status == "solved"


# --------------------------------------------------------------------------------------
# Settings and shared helpers
# --------------------------------------------------------------------------------------


def _check_settings(backend: str, given: Mapping[str, Any], allowed: Mapping[str, Any]) -> dict[str, Any]:
    unknown = sorted(set(given) - set(allowed))
    if unknown:
        raise ConfigError(
            f"unknown {backend} setting(s) {', '.join(repr(u) for u in unknown)}; "
            f"allowed: {', '.join(sorted(allowed))}"
        )
    out = dict(allowed)
    out.update(given)
    return out


def _positive_float(settings: dict[str, Any], key: str, upper: float | None = None) -> float:
    try:
        val = float(settings[key])
    except (TypeError, ValueError):
        raise ConfigError(f"setting {key!r} must be a number, got {settings[key]!r}") from None
    if not (val > 0.0 and math.isfinite(val)) or (upper is not None and not val < upper):
        rng = f"(0, {upper})" if upper is not None else "(0, inf)"
        raise ConfigError(f"setting {key!r} must be in {rng}, got {val!r}")
    return val


def _positive_int(settings: dict[str, Any], key: str) -> int:
    val = settings[key]
    if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < 1:
        raise ConfigError(f"setting {key!r} must be an integer >= 1, got {val!r}")
    return int(val)


def _warm_vector(warm_start: Any, size: int, attr: str) -> np.ndarray | None:
    """A finite (size,) vector from a QPResult attribute (``x``/``z``) or an array (``z``)."""
    if warm_start is None:
        return None
    if isinstance(warm_start, QPResult):
        vec = getattr(warm_start, attr)
    else:
        if attr != "z":
            return None
        vec = warm_start
    try:
        vec = np.asarray(vec, dtype=float)
    except (TypeError, ValueError):
        raise ConfigError(f"warm_start must be a QPResult or a 1-D array, got {type(warm_start).__name__}") from None
    if vec.ndim != 1:
        raise ConfigError(f"warm_start must be a QPResult or a 1-D array, got shape {vec.shape}")
    if vec.shape[0] != size or not _all_finite(vec):
        return None
    return vec


def _fallback_x(n: int, warm_start: Any) -> np.ndarray:
    x = _warm_vector(warm_start, n, "x") if isinstance(warm_start, QPResult) else None
    return np.zeros(n) if x is None else x.copy()


def _finish(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


def _check_qp(qp: Any) -> QP:
    if not isinstance(qp, QP):
        raise ConfigError(f"qp must be an auvftc.qp.QP, got {type(qp).__name__}")
    return qp


# --------------------------------------------------------------------------------------
# RNN backend
# --------------------------------------------------------------------------------------


class _RNNData:
    """Everything of the network that depends only on ``(H, E)`` and which rows are
    bounded; cached by :class:`RNNSolver` between solves."""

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
            R = _chol_solve(self.L, np.ascontiguousarray(Ek.T))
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
            self._lam_max = _lambda_max(self.W) if self.W.size else 0.0
        return self._lam_max

    def matches(self, qp: QP) -> bool:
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
    ``eps_infeasible`` (1e-7).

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
    }
    # Pieces whose Jacobian spread b/a exceeds this use Chebyshev super-steps.
    _CHEB_KAPPA = 16.0
    # Stages per Chebyshev super-step: 2 sqrt(b/a), capped here (first cycles are shorter).
    _CHEB_MAX_STAGES = 256

    def __init__(self, **settings: Any) -> None:
        s = _check_settings(self.backend, settings, self.DEFAULTS)
        self.lam = _positive_float(s, "lam")
        self.tol = _positive_float(s, "tol")
        self.max_iter = _positive_int(s, "max_iter")
        self.step = _positive_float(s, "step", upper=2.0)
        self.adaptive_step = bool(s["adaptive_step"])
        self.check_every = _positive_int(s, "check_every")
        self.eps_infeasible = _positive_float(s, "eps_infeasible")
        self.settings = s
        self._data: _RNNData | None = None
        self._trace: list | None = None  # debugging: per-check (it, mode, step, res, |S|, in_piece)
        #: number of times the (H, E)-dependent preprocessing was (re)computed
        self.setups = 0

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
        """
        t0 = time.perf_counter()
        qp = _check_qp(qp)
        data = self._prepare(qp)
        n, m = qp.n, qp.m
        a = _chol_solve(data.L, qp.f)
        a *= -1.0  # unconstrained optimum -H^-1 f (thesis's output offset, SPEC §5)
        z_full = np.zeros(m)
        info: dict[str, Any] = {"rows_used": int(data.keep.size), "setups": self.setups}

        def result(x: np.ndarray, status: str, it: int, res: float, ntime: float) -> QPResult:
            return QPResult(
                x=_finish(x), status=status, iterations=it, residual=float(res),
                solve_time=time.perf_counter() - t0, z=_finish(z_full), neural_time=ntime,
                backend=self.backend, info=info,
            )

        zr = data.zero_rows
        if zr.size and (np.any(qp.lower[zr] > 0.0) or np.any(qp.upper[zr] < 0.0)):
            # A zero row needs 0 in [lower_i, upper_i]: impossible.
            return result(a if _all_finite(a) else _fallback_x(n, warm_start), "infeasible", 0, math.inf, 0.0)
        k = data.keep.size
        if k == 0:
            # Unconstrained (or only vacuous rows): no neurons, x = -H^-1 f.
            return result(a, "solved", 0, 0.0, 0.0)

        keep, d = data.keep, data.d
        q = data.Ek @ a
        q *= d  # scaled q = -D E H^-1 f
        lo = d * qp.lower[keep]
        hi = d * qp.upper[keep]
        z0 = _warm_vector(warm_start, m, "z")
        z_init = z0[keep] / d if z0 is not None else np.zeros(k)

        with np.errstate(over="ignore", invalid="ignore"):  # blow-ups are rejected, not warned
            z, status, iters, res, ntime, run_info = self._integrate(data, q, lo, hi, z_init)
        info.update(run_info)
        x = data.R @ z + a
        if status == "numerical_error" or not _all_finite(x):
            return result(_fallback_x(n, warm_start), "numerical_error", iters, res, ntime)
        z_full[keep] = d * z
        return result(x, status, iters, res, ntime)

    # ------------------------------------------------------------------
    def _integrate(
        self, data: _RNNData, q: np.ndarray, lo: np.ndarray, hi: np.ndarray, z_init: np.ndarray
    ) -> tuple[np.ndarray, str, int, float, float, dict[str, Any]]:
        """Integrate eq. 3.15 on the scaled network in neural time.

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
        """
        W = data.W
        k = q.size
        lam = self.lam
        eye = np.eye(k)
        zbuf = [np.empty(k + 1), np.empty(k + 1)]
        zbuf[0][:k] = z_init
        zbuf[0][k] = 1.0
        zbuf[1][k] = 1.0
        vg = np.empty(2 * k)
        v = vg[:k]
        g = vg[k:]
        p = np.empty(k)
        tmp = np.empty(k)
        dvec = np.empty(k)
        z_save = z_init.copy()
        Ke = np.empty((2 * k, k + 1))
        Kc: np.ndarray | None = None

        def build_euler(alpha: float) -> tuple[np.ndarray, np.ndarray]:
            np.multiply(W, alpha, out=Ke[:k, :k])
            Ke[:k, :k] -= alpha * eye
            Ke[:k, k] = alpha * q
            Ke[k:, :k] = Ke[:k, :k]
            Ke[k:, :k] -= (1.0 - alpha) * eye
            Ke[k:, k] = Ke[:k, k]
            return alpha * lo, alpha * hi

        def base_step() -> float:
            return self.step / max(data.lam_max, 1.0)

        adaptive = self.adaptive_step
        spec: dict[str, Any] = {}
        region: np.ndarray | None = None  # clipped set the integrator is tuned for
        region_a = 0.0
        region_rho = 1.0
        if adaptive:
            # Start on the piece of z(0): clipped set of W z0 + q - z0.
            v0 = W @ z_init + q - z_init
            mask0 = (v0 < lo) | (v0 > hi)
            spec = self._region(W, mask0)
            region = mask0
            region_a = spec["a"]
            region_rho = spec["rho_euler"]
            alpha = spec["alpha"]
            alpha0 = -1.0  # base step, computed only if ever needed
            adaptations = 1
        else:
            alpha = alpha0 = base_step()
            adaptations = 0
        alo, ahi = build_euler(alpha)
        mode = "euler"
        cheb: dict[str, Any] = {}
        cheb_len = 0
        prev_mask: np.ndarray | None = None
        hold = 0
        backoff_len = 2
        backoffs = 0
        stalls = 0
        cheb_stages = 0
        res_prev = math.inf
        res_ref = math.inf  # progress reference for the stall test
        stall = 0
        prev_check_alpha = -1.0
        ntime = 0.0
        ntime_save = 0.0
        it = 0
        cur = 0
        status = "max_iter"
        res = math.inf
        scale = 1.0
        tol = self.tol
        check = self.check_every
        nsteps_next = 1  # first look after one step: catches inactive / warm-started cases
        max_iter = self.max_iter
        trace = self._trace
        dot = np.dot
        maximum = np.maximum
        minimum = np.minimum
        subtract = np.subtract
        multiply = np.multiply
        add = np.add
        eps = np.finfo(float).eps

        while it < max_iter:
            nsteps = min(nsteps_next, max_iter - it)
            if mode == "euler":
                for _ in range(nsteps):
                    zc = zbuf[cur]
                    dot(Ke, zc, out=vg)
                    maximum(v, alo, out=p)
                    minimum(p, ahi, out=p)
                    subtract(p, g, out=zbuf[1 - cur][:k])
                    cur = 1 - cur
                ntime += nsteps * alpha / lam
                zc = zbuf[cur][:k]
                subtract(zc, zbuf[1 - cur][:k], out=tmp)  # = alpha * F(z_prev) / lam
                res = float(np.abs(tmp).max()) / alpha
                scale = 1.0 + float(np.abs(p).max()) / alpha  # ~ ||W z + q||_inf
                mask = (v < alo) | (v > ahi)
            else:  # Chebyshev: one super-step of cheb_len stages
                zaug = zbuf[cur]
                zc = zaug[:k]
                c1, c2 = cheb["c1"], cheb["c2"]
                nsteps = min(nsteps, cheb_len)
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
                ntime += cheb["h"][nsteps - 1] / lam
                cheb_stages += nsteps
                # residual at the new state (a field evaluation for the check, not a step)
                dot(Kc, zaug, out=vg)
                maximum(v, lo, out=p)
                minimum(p, hi, out=p)
                subtract(p, g, out=tmp)
                res = float(np.abs(tmp).max())
                scale = 1.0 + float(np.abs(p).max())
                mask = (v < lo) | (v > hi)
            it += nsteps

            if not (math.isfinite(res) and math.isfinite(scale)):
                if not adaptive or (mode == "euler" and alpha == alpha0):
                    zbuf[cur][:k] = z_save
                    status = "numerical_error"
                    break
                res = math.inf  # an adapted step blew up: rejected below

            if trace is not None:
                trace.append((it, mode, alpha, res, int(mask.sum()), region is not None and np.array_equal(mask, region)))

            # ---- step rejection: an adapted step made things worse -> undo, base step ----
            if adaptive and (mode != "euler" or alpha != alpha0) and (
                res > (10.0 if mode == "chebyshev" else 1.5) * res_prev
            ):
                zbuf[cur][:k] = z_save
                ntime = ntime_save
                res = res_prev
                mask = prev_mask
                if alpha0 < 0.0:
                    alpha0 = base_step()
                mode, alpha = "euler", alpha0
                alo, ahi = build_euler(alpha)
                region = None
                hold = backoff_len
                backoff_len = min(2 * backoff_len, 64)
                backoffs += 1
                nsteps_next = check
                prev_check_alpha = -1.0
                continue

            # ---- stopping rule: estimated error in scaled units --------------------------
            in_region = region is not None and np.array_equal(mask, region)
            if in_region:
                a_est = region_a
            elif mode == "euler" and prev_check_alpha == alpha and 0.0 < res_prev < math.inf:
                rho_hat = (res / res_prev) ** (1.0 / nsteps) if res > 0.0 else 0.0
                a_est = (1.0 - rho_hat) / alpha if rho_hat < 1.0 else 0.0
            else:
                a_est = 0.01 / alpha  # unknown rate: assume rho = 0.99 per Euler step
            if res == 0.0 or (a_est > 0.0 and res <= tol * scale * math.sqrt(a_est)):
                status = "solved"
                break
            if res >= 0.5 * res_prev:
                zmax = float(np.abs(zbuf[cur][:k]).max())
                if res <= 64.0 * eps * (scale + zmax) * math.sqrt(k):
                    status = "solved"  # stagnating at the rounding floor: met to precision
                    break

            # ---- infeasibility: the neuron velocity tends to a Farkas certificate -------
            if it >= 10 * check and res >= 0.5 * res_prev:
                if mode == "euler":
                    tmp /= alpha
                if self._infeasible(W, tmp, lo, hi):
                    status = "infeasible"
                    break

            # ---- integrator adaptation ----------------------------------------------
            new_mode, new_alpha = mode, alpha
            if adaptive:
                same = prev_mask is not None and np.array_equal(mask, prev_mask)
                tuned = mode != "euler" or alpha != alpha0
                # progress = the residual halved since the reference, or this interval
                # achieved at least half the log-reduction the tuned piece predicts
                if mode == "chebyshev":
                    pred = 1.0 / math.cosh(nsteps * cheb["t"])
                else:
                    pred = region_rho**nsteps if region is not None else 1.0
                if res < 0.5 * res_ref:
                    res_ref, stall = res, 0
                elif tuned and res > res_prev * math.sqrt(pred):
                    stall += 1
                if tuned and stall >= 3:
                    # too little progress with a tuned step (e.g. it is stable on each
                    # piece but the state cycles between two): base step
                    if alpha0 < 0.0:
                        alpha0 = base_step()
                    new_mode, new_alpha = "euler", alpha0
                    region = None
                    hold = 2
                    stalls += 1
                    res_ref, stall = res, 0
                elif mode == "chebyshev" and not in_region:
                    if alpha0 < 0.0:
                        alpha0 = base_step()
                    new_mode, new_alpha = "euler", alpha0  # left the piece: restart
                    region = None
                elif hold > 0:
                    hold -= 1
                elif same and not in_region:
                    # a new piece, stable over one check interval: its optimal Euler step
                    spec = self._region(W, mask)
                    adaptations += 1
                    region = mask.copy()
                    region_a = spec["a"]
                    region_rho = spec["rho_euler"]
                    new_alpha = spec["alpha"]
                elif in_region and mode == "euler" and same and spec["kappa"] > self._CHEB_KAPPA:
                    # confirmed again and stiff: Chebyshev super-steps
                    if Kc is None:
                        Kc = np.empty((2 * k, k + 1))
                        Kc[:k, :k] = W - eye
                        Kc[:k, k] = q
                        Kc[k:, :k] = W
                        Kc[k:, k] = q
                    new_mode = "chebyshev"
                    cheb = spec
                    cheb_len = min(8, spec["s"])
                elif in_region and mode == "chebyshev":
                    # accepted: lengthen the super-step after a decrease, shorten after growth
                    cheb_len = min(2 * cheb_len, cheb["s"]) if res < res_prev else max(4, cheb_len // 2)
            prev_mask = mask
            np.copyto(z_save, zbuf[cur][:k])
            ntime_save = ntime
            res_prev = res
            prev_check_alpha = alpha if mode == "euler" else -1.0
            if new_mode != mode or new_alpha != alpha:
                res_ref, stall = res, 0
            if new_mode == "euler" and (mode != "euler" or new_alpha != alpha):
                alpha = new_alpha
                alo, ahi = build_euler(alpha)
            mode = new_mode

            # ---- next check interval -------------------------------------------------
            # Short after any change; inside a confirmed piece grow (at most doubling)
            # towards the number of steps its contraction rate predicts are needed.
            if mode == "chebyshev":
                nsteps_next = cheb_len
            elif in_region and new_alpha == alpha and region_rho < 1.0 and region_a > 0.0 and res > 0.0:
                if region_rho <= 0.0:
                    nsteps_next = 1  # the step is exact on this piece
                else:
                    need = math.log(tol * scale * math.sqrt(region_a) / res) / math.log(region_rho)
                    nsteps_next = int(min(max(1, math.ceil(need) + 1), 2 * max(nsteps, check), 64 * check))
            else:
                nsteps_next = check

        z = zbuf[cur][:k].copy()
        run_info = {
            "lambda_max": data._lam_max,
            "step0": alpha0 if alpha0 > 0.0 else None,
            "step": alpha,
            "dt": alpha / lam,
            "adaptations": adaptations,
            "backoffs": backoffs,
            "stalls": stalls,
            "chebyshev_stages": cheb_stages,
            "final_mode": mode,
        }
        return z, status, it, res, ntime, run_info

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
            ev = _eigvalsh(W[np.ix_(idx, idx)])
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


# --------------------------------------------------------------------------------------
# OSQP backend
# --------------------------------------------------------------------------------------


@functools.lru_cache(maxsize=1)
def _osqp_setting_names() -> tuple[str, ...]:
    import osqp

    names = [k for k in osqp.OSQP().ext.OSQPSettings.__dict__ if not k.startswith("_")]
    return tuple(sorted(set(names) | {"solver_type", "cg_preconditioner"}))


# OSQP status value (osqp.SolverStatus) -> QPResult.status
_OSQP_STATUS = {
    1: "solved",  # OSQP_SOLVED
    2: "max_iter",  # OSQP_SOLVED_INACCURATE: tolerance not reached
    3: "infeasible",  # OSQP_PRIMAL_INFEASIBLE
    4: "infeasible",  # OSQP_PRIMAL_INFEASIBLE_INACCURATE
    5: "numerical_error",  # OSQP_DUAL_INFEASIBLE (impossible with H > 0)
    6: "numerical_error",  # OSQP_DUAL_INFEASIBLE_INACCURATE
    7: "max_iter",  # OSQP_MAX_ITER_REACHED
    8: "max_iter",  # OSQP_TIME_LIMIT_REACHED
    9: "numerical_error",  # OSQP_NON_CVX
    10: "numerical_error",  # OSQP_SIGINT
    11: "numerical_error",  # OSQP_UNSOLVED
}


class OSQPSolver:
    """OSQP reference solver with warm start and in-place matrix updates.

    The matrices are passed to OSQP with a *dense* sparsity pattern (upper triangle of
    ``H``, all of ``E``, explicit zeros kept), so the pattern depends only on
    ``(n, m)``: when a later problem has the same shape the workspace is reused via
    ``OSQP.update(Px=, Ax=, q=, l=, u=)`` instead of a new ``setup`` (counters
    ``setups`` and ``updates``). Without ``warm_start`` each solve starts cold from
    ``x = 0, y = 0``, so results do not depend on the call history.

    Defaults (tight, because this is the reference): ``eps_abs = eps_rel = 1e-10``,
    ``polishing = True``, ``polish_refine_iter = 20``, ``max_iter = 100000``,
    ``verbose = False``; any other OSQP setting may be given (``polish`` and
    ``warm_start`` are accepted as aliases of ``polishing`` / ``warm_starting``).
    With OSQP's default 3 polish refinement steps polishing failed on ~12 % of
    cond(H) ~ 1e3-1e4 problems and left errors up to 1.4e-6; with 20 the failures are
    rare and harmless on the test distribution (docs/qp.md).

    A "solved" answer is checked: if its relative KKT residual
    (:meth:`QP.kkt_residual_rel`) exceeds ``kkt_check`` (1e-6; ``None`` disables), a
    polished answer is replaced by an unpolished re-solve (OSQP's polish can pick a
    wrong active set and still report success), and if that fails too the status is
    ``"numerical_error"``.

    ``QPResult.z`` is ``-y`` (see module docstring); ``residual = max(prim_res,
    dual_res)``.
    """

    backend = "osqp"
    DEFAULTS: Mapping[str, Any] = {
        "eps_abs": 1e-10,
        "eps_rel": 1e-10,
        "polishing": True,
        "polish_refine_iter": 20,
        "max_iter": 100000,
        "verbose": False,
    }
    _ALIASES = {"polish": "polishing", "warm_start": "warm_starting"}

    def __init__(self, **settings: Any) -> None:
        settings = {self._ALIASES.get(k, k): v for k, v in settings.items()}
        allowed: dict[str, Any] = dict.fromkeys(_osqp_setting_names())
        allowed.update(self.DEFAULTS)
        allowed["kkt_check"] = 1e-6
        s = _check_settings(self.backend, settings, allowed)
        self.kkt_check = s.pop("kkt_check")
        if self.kkt_check is not None:
            self.kkt_check = _positive_float({"kkt_check": self.kkt_check}, "kkt_check")
        self.settings = {k: v for k, v in s.items() if v is not None or k in settings}
        self._solver: Any = None
        self._shape: tuple[int, int] | None = None
        self._pidx: tuple[np.ndarray, np.ndarray] | None = None
        #: number of OSQP setups and of in-place matrix updates performed
        self.setups = 0
        self.updates = 0

    def _load(self, qp: QP, lo: np.ndarray, up: np.ndarray) -> None:
        import osqp
        import scipy.sparse as sp

        n, m = qp.n, qp.m
        if self._shape != (n, m):
            cols = np.repeat(np.arange(n), np.arange(1, n + 1))
            rows = np.concatenate([np.arange(j + 1) for j in range(n)])
            p_indptr = np.concatenate([[0], np.cumsum(np.arange(1, n + 1))])
            a_rows = np.tile(np.arange(m), n)
            a_indptr = np.arange(0, m * n + 1, m) if m else np.zeros(n + 1, dtype=int)
            P = sp.csc_matrix((qp.H[rows, cols], rows, p_indptr), shape=(n, n))
            A = sp.csc_matrix((qp.E.ravel(order="F"), a_rows, a_indptr), shape=(m, n))
            solver = osqp.OSQP()
            try:
                solver.setup(P, qp.f.copy(), A, lo, up, **self.settings)
            except (ValueError, TypeError) as exc:
                raise ConfigError(f"invalid osqp setting: {exc}") from None
            self._solver = solver
            self._shape = (n, m)
            self._pidx = (rows, cols)
            self.setups += 1
        else:
            rows, cols = self._pidx
            kw: dict[str, Any] = {"Px": qp.H[rows, cols], "q": qp.f.copy()}
            if m:
                kw.update(Ax=qp.E.ravel(order="F"), l=lo, u=up)
            self._solver.update(**kw)
            self.updates += 1

    def solve(self, qp: QP, warm_start: QPResult | np.ndarray | None = None) -> QPResult:
        """Solve ``qp`` with OSQP.

        ``warm_start``: a :class:`QPResult` warm-starts ``x`` and ``y = -z``; a ``(m,)``
        array is taken as ``z`` (only ``y`` is warm-started). Mismatched sizes are
        ignored. ``None`` means a cold start (``x = 0, y = 0``).
        """
        t0 = time.perf_counter()
        qp = _check_qp(qp)
        n, m = qp.n, qp.m
        lo = np.maximum(qp.lower, -1e30)
        up = np.minimum(qp.upper, 1e30)
        self._load(qp, lo, up)
        solver = self._solver
        x0 = _warm_vector(warm_start, n, "x") if isinstance(warm_start, QPResult) else None
        z0 = _warm_vector(warm_start, m, "z")
        xs = np.zeros(n) if x0 is None else x0
        ys = np.zeros(m) if z0 is None else -z0
        solver.warm_start(x=xs, y=ys)
        res = solver.solve(raise_error=False)
        info = res.info
        status = _OSQP_STATUS.get(int(info.status_val), "numerical_error")
        x = np.array(res.x, dtype=float)
        y = np.array(res.y, dtype=float)
        iters = int(info.iter)
        extra: dict[str, Any] = {}
        kkt = None
        if status == "solved" and self.kkt_check is not None and x.shape == (n,) and _all_finite(x):
            kkt = qp.kkt_residual_rel(x, -y)
            if not kkt <= self.kkt_check and self.settings.get("polishing"):
                # Polishing picked a wrong active set: re-solve unpolished.
                solver.update_settings(polishing=False)
                solver.warm_start(x=xs, y=ys)
                res = solver.solve(raise_error=False)
                solver.update_settings(polishing=True)
                info = res.info
                iters += int(info.iter)
                status = _OSQP_STATUS.get(int(info.status_val), "numerical_error")
                x = np.array(res.x, dtype=float)
                y = np.array(res.y, dtype=float)
                extra["polish_rejected"] = True
                kkt = qp.kkt_residual_rel(x, -y) if status == "solved" else None
            if status == "solved" and not (kkt is not None and kkt <= self.kkt_check):
                status = "numerical_error"
        if x.shape != (n,) or not _all_finite(x):
            x = _fallback_x(n, warm_start)
            if status == "solved":
                status = "numerical_error"
        if y.shape != (m,) or not _all_finite(y):
            y = np.zeros(m)
        residual = max(float(info.prim_res), float(info.dual_res))
        return QPResult(
            x=_finish(x), status=status, iterations=iters,
            residual=residual if math.isfinite(residual) else math.inf,
            solve_time=time.perf_counter() - t0, z=_finish(-y if m else y), neural_time=0.0,
            backend=self.backend,
            info={
                "osqp_status": str(info.status),
                "status_polish": int(info.status_polish),
                "kkt_rel": kkt,
                "setups": self.setups,
                "updates": self.updates,
                "osqp_run_time": float(info.run_time),
                **extra,
            },
        )


# --------------------------------------------------------------------------------------
# Convenience
# --------------------------------------------------------------------------------------

_SOLVERS = {"rnn": RNNSolver, "osqp": OSQPSolver}


def make_solver(backend: str = "rnn", **settings: Any) -> RNNSolver | OSQPSolver:
    """Reusable solver object for ``backend`` (``"rnn"`` or ``"osqp"``)."""
    cls = _SOLVERS.get(backend) if isinstance(backend, str) else None
    if cls is None:
        raise ConfigError(f"unknown backend {backend!r}; allowed: {', '.join(BACKENDS)}")
    return cls(**settings)


def solve(
    qp: QP, backend: str = "rnn", warm_start: QPResult | np.ndarray | None = None, **settings: Any
) -> QPResult:
    """Solve ``qp`` once with ``backend`` (``"rnn"`` network or ``"osqp"`` reference).

    ``settings`` are the backend's (see :class:`RNNSolver` and :class:`OSQPSolver`);
    unknown names raise :class:`~auvftc.errors.ConfigError` listing the allowed ones.
    For repeated solves use :func:`make_solver` to keep caches and the OSQP workspace.
    """
    return make_solver(backend, **settings).solve(qp, warm_start=warm_start)
