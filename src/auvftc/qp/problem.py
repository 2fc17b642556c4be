"""Problem and result containers of the QP layer and the input checks both backends share.

``QP`` is the problem of SPEC §5 / thesis eq. 3.11 (validated once, on construction),
``QPResult`` the answer of either backend in one sign convention for the multiplier
(thesis eq. 3.12, see :mod:`auvftc.qp`). The helpers below check solver settings and
warm starts and freeze result arrays; they are used by :mod:`.rnn` and
:mod:`.osqp_backend` and depend on nothing of either.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from ..errors import ConfigError
from .linalg import all_finite
from .linalg import cholesky as cholesky_factor

__all__ = [
    "STATUSES",
    "QP",
    "QPResult",
    "check_qp",
    "check_settings",
    "fallback_x",
    "positive_float",
    "positive_int",
    "read_only",
    "warm_vector",
]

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
        if not all_finite(H):
            raise ConfigError("H contains NaN or inf")
        diff = H - H.T
        np.abs(diff, out=diff)
        asym = float(diff.max())
        if asym > 0.0:
            scale = float(np.abs(H).max())
            if asym > _SYM_TOL * scale:
                raise ConfigError(f"H must be symmetric: max |H - H^T| = {asym:.3g} (max |H| = {scale:.3g})")
            H = 0.5 * (H + H.T)
        chol = cholesky_factor(H)
        if chol is None:
            raise ConfigError("H must be positive definite (Cholesky factorisation failed)")

        f = _as_float_array(self.f, "f", 1)
        if f.shape != (n,):
            raise ConfigError(f"f must have shape ({n},) to match H, got {f.shape}")
        if not all_finite(f):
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
            if not all_finite(E):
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

        self._freeze(H, f, E, lower, upper, chol)

    def _freeze(self, H: np.ndarray, f: np.ndarray, E: np.ndarray, lower: np.ndarray,
                upper: np.ndarray, chol: np.ndarray | None) -> None:
        """Store the data read-only (the frozen dataclass's fields and the factor)."""
        for arr in (H, f, E, lower, upper) + (() if chol is None else (chol,)):
            arr.setflags(write=False)
        for name, value in (("H", H), ("f", f), ("E", E), ("lower", lower),
                            ("upper", upper), ("_chol", chol)):
            object.__setattr__(self, name, value)

    @property
    def n(self) -> int:
        """Number of variables."""
        return self.H.shape[0]

    @property
    def m(self) -> int:
        """Number of constraint rows."""
        return self.E.shape[0]

    @classmethod
    def trusted(cls, H: np.ndarray, f: np.ndarray, E: np.ndarray, lower: np.ndarray,
                upper: np.ndarray) -> "QP":
        """The lean constructor for data a caller builds itself and has checked once
        (the MPC's own QPs): no copies, no validation, the Cholesky factor
        computed only when :attr:`cholesky` is first read.

        ``H`` (n, n) exactly symmetric float64, ``f`` (n,), ``E`` (m, n), ``lower``,
        ``upper`` (m,) with ``lower <= upper`` (SPEC §5, thesis eq. 3.11). Nothing is
        checked: a non-positive-definite ``H`` is found by the solver (the compiled
        network reports it, :attr:`cholesky` raises ConfigError) instead of here. The
        arrays are made read-only, as a validated QP's are.
        """
        qp = object.__new__(cls)
        qp._freeze(H, f, E, lower, upper, None)
        return qp

    @property
    def cholesky(self) -> np.ndarray:
        """Lower Cholesky factor ``L`` of ``H`` (``H = L L^T``), read-only.

        Raises ConfigError for a :meth:`trusted` QP whose ``H`` is not positive definite.
        """
        if self._chol is None:
            chol = cholesky_factor(self.H)
            if chol is None:
                raise ConfigError("H must be positive definite (Cholesky factorisation failed)")
            chol.setflags(write=False)
            object.__setattr__(self, "_chol", chol)
        return self._chol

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
        """KKT residual in original units of the pair ``(x, z)``, ``x`` of shape ``(n,)`` and
        ``z`` of shape ``(m,)`` in the convention of ``QPResult.z`` (the KKT conditions of
        thesis eq. 3.11 for the Lagrangian eq. 3.12, SPEC §5).

        Maximum of: stationarity ``||Hx + f - E'z||_inf``; primal violation of
        ``lower <= Ex <= upper``; complementarity ``|z_i| * |(Ex)_i - bound_i|`` for the
        bound the sign of ``z_i`` points at (``lower`` for ``z_i > 0``, ``upper`` for
        ``z_i < 0``); dual infeasibility ``|z_i|`` if that bound is infinite.
        """
        Hx, Etz, s, prim, gap, dual_inf, z = self._kkt_parts(x, z)
        stat = Hx + self.f - Etz
        return float(max(np.abs(stat).max(), prim.max(initial=0.0), gap.max(initial=0.0), dual_inf.max(initial=0.0)))

    def kkt_residual_rel(self, x: np.ndarray, z: np.ndarray) -> float:
        """:meth:`kkt_residual` with each part relative to the size of its terms
        (dimensionless): stationarity over ``1 + max(|Hx|, |f|, |E'z|)``, primal violation
        over ``1 + |Ex|``, complementarity over ``(1 + |Ex|)(1 + |z|)``, dual
        infeasibility over ``1 + |z|`` (all max-norms)."""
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
# Settings, warm starts and results: shared by both backends
# --------------------------------------------------------------------------------------


def check_settings(backend: str, given: Mapping[str, Any], allowed: Mapping[str, Any]) -> dict[str, Any]:
    """``allowed`` (the backend's setting names with their defaults) updated by ``given``.

    Raises :class:`~auvftc.errors.ConfigError` naming the unknown settings of ``backend``
    and listing the allowed ones.
    """
    unknown = sorted(set(given) - set(allowed))
    if unknown:
        raise ConfigError(
            f"unknown {backend} setting(s) {', '.join(repr(u) for u in unknown)}; "
            f"allowed: {', '.join(sorted(allowed))}"
        )
    out = dict(allowed)
    out.update(given)
    return out


def positive_float(settings: dict[str, Any], key: str, upper: float | None = None) -> float:
    """``settings[key]`` as a float in ``(0, upper)`` (``(0, inf)`` without ``upper``), in the
    setting's own unit (e.g. ``lam`` in 1/s, ``step`` dimensionless); else ConfigError."""
    try:
        val = float(settings[key])
    except (TypeError, ValueError):
        raise ConfigError(f"setting {key!r} must be a number, got {settings[key]!r}") from None
    if not (val > 0.0 and math.isfinite(val)) or (upper is not None and not val < upper):
        rng = f"(0, {upper})" if upper is not None else "(0, inf)"
        raise ConfigError(f"setting {key!r} must be in {rng}, got {val!r}")
    return val


def positive_int(settings: dict[str, Any], key: str) -> int:
    """``settings[key]`` as an int >= 1 (a count: iterations, steps); bools and floats are
    rejected with ConfigError."""
    val = settings[key]
    if isinstance(val, bool) or not isinstance(val, (int, np.integer)) or val < 1:
        raise ConfigError(f"setting {key!r} must be an integer >= 1, got {val!r}")
    return int(val)


def warm_vector(warm_start: Any, size: int, attr: str) -> np.ndarray | None:
    """A finite ``(size,)`` warm-start vector, or None if there is none of that size.

    ``attr`` is ``"x"`` (primal, ``(n,)``) or ``"z"`` (row multipliers, ``(m,)``, sign
    convention of ``QPResult.z``: ``H x + f = E^T z``, thesis eq. 3.12). A
    :class:`QPResult` supplies either; a plain array is taken as ``z`` only. A wrong
    length or a non-finite entry gives None (ignored, not an error); an argument that is
    not a 1-D numeric array raises ConfigError.
    """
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
    if vec.shape[0] != size or not all_finite(vec):
        return None
    return vec


def fallback_x(n: int, warm_start: Any) -> np.ndarray:
    """The ``(n,)`` primal returned with a failure status: a copy of the warm start's
    finite ``x`` if a :class:`QPResult` of that size was given, else zeros (QPResult.x is
    always finite)."""
    x = warm_vector(warm_start, n, "x") if isinstance(warm_start, QPResult) else None
    return np.zeros(n) if x is None else x.copy()


def read_only(arr: np.ndarray) -> np.ndarray:
    """``arr`` itself, made read-only (QPResult arrays are frozen like the dataclass)."""
    arr.setflags(write=False)
    return arr


def check_qp(qp: Any) -> QP:
    """``qp`` if it is a validated :class:`QP`, else ConfigError (solvers accept nothing
    else, so every solve starts from checked data)."""
    if not isinstance(qp, QP):
        raise ConfigError(f"qp must be an auvftc.qp.QP, got {type(qp).__name__}")
    return qp
