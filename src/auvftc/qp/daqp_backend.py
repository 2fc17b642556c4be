"""DAQP backend of the QP layer: the dense dual active-set yardstick (docs/qp.md).

:class:`DAQPSolver` solves the QP of SPEC §5 (thesis eq. 3.11) with DAQP (Arnström,
Bemporad and Axehill's dual active-set method for dense QPs, pip package ``daqp``). For
the MPC's QPs (n = 3 Nu variables, a few dozen rows) it is the practical floor of a
dense solver, so ``auvftc bench`` times the network against it. The multiplier is
reported in the network's convention ``z = -lam`` (DAQP's ``lam`` satisfies
``H x + f + E' lam = 0``, thesis eq. 3.12). Warm start: the previous ``z`` seeds DAQP's
initial active set (``dual_start``).
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..errors import ConfigError
from .linalg import all_finite
from .problem import QP, QPResult, check_qp, check_settings, fallback_x, read_only, warm_vector

__all__ = ["DAQPSolver", "DAQP_STATUS"]

#: DAQP exit flag -> QPResult.status (DAQP documentation, "exitflag")
DAQP_STATUS = {
    1: "solved",            # optimal
    2: "solved",            # optimal with soft constraints (none are used here)
    -1: "infeasible",       # primal infeasible
    -2: "numerical_error",  # cycling detected
    -3: "numerical_error",  # unbounded (impossible with H > 0)
    -4: "max_iter",         # iteration limit
    -5: "numerical_error",  # non-convex
    -6: "numerical_error",  # initial active set overdetermined
}


class DAQPSolver:
    """DAQP with its own settings (``primal_tol``, ``dual_tol``, ``iter_limit``, ...; the
    names of ``daqp.solve``'s keyword arguments), plus ``kkt_check`` (``None``: off; a
    number: a "solved" answer whose relative KKT residual (:meth:`QP.kkt_residual_rel`)
    exceeds it is reported as ``"numerical_error"``, as for OSQP). Off by default: DAQP
    solves the KKT system of its final active set exactly, unlike ADMM, and the check
    (about 15 µs of numpy) would cost more than DAQP's solve, which is the floor this
    backend is there to measure; tests/test_qp_daqp.py checks its answers against OSQP.

    ``max_iter`` is accepted for ``iter_limit``. Defaults: ``primal_tol = 1e-10`` (the network's accuracy class, tighter than
    DAQP's 1e-6), ``iter_limit = 1000`` (DAQP's 10000 is never approached here).
    """

    backend = "daqp"
    DEFAULTS: Mapping[str, Any] = {"primal_tol": 1e-10, "iter_limit": 1000}
    _NAMES = ("primal_tol", "dual_tol", "zero_tol", "pivot_tol", "progress_tol",
              "cycle_tol", "iter_limit", "fval_bound", "eps_prox", "eta_prox",
              "rho_soft", "rel_subopt", "abs_subopt", "sing_tol", "refactor_tol",
              "time_limit")

    #: the QP layer's common names for DAQP's settings
    _ALIASES = {"max_iter": "iter_limit"}

    def __init__(self, **settings: Any) -> None:
        settings = {self._ALIASES.get(k, k): v for k, v in settings.items()}
        allowed: dict[str, Any] = dict.fromkeys(self._NAMES)
        allowed.update(self.DEFAULTS)
        allowed["kkt_check"] = None
        s = check_settings(self.backend, settings, allowed)
        self.kkt_check = s.pop("kkt_check")
        for k, v in s.items():
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
                raise ConfigError(f"daqp setting {k!r} must be a number, got {v!r}")
        self.settings = {k: v for k, v in s.items() if v is not None}
        try:
            import daqp  # noqa: F401  (a dependency; imported here to fail early)
        except ImportError as exc:  # pragma: no cover - a dependency of the package
            raise ConfigError(f"qp backend 'daqp' needs the daqp package: {exc}") from exc

    def solve(self, qp: QP, warm_start: QPResult | np.ndarray | None = None) -> QPResult:
        """Solve ``qp`` (n variables, m rows); ``warm_start`` (a QPResult or an (m,) ``z``)
        seeds the initial active set. Returns a :class:`QPResult` with ``x`` (n,),
        ``z`` (m,) = ``-lam`` and ``iterations`` = DAQP's active-set iterations."""
        import daqp  # not kept on the object: a solver is part of an FMU state (pickled)

        t0 = time.perf_counter()
        qp = check_qp(qp)
        n, m = qp.n, qp.m
        z0 = warm_vector(warm_start, m, "z")
        kwargs = dict(self.settings)
        if z0 is not None:
            kwargs["dual_start"] = np.ascontiguousarray(-z0)
        # daqp.solve takes writable buffers only (typed memoryviews); a QP's are read-only
        H, f = np.array(qp.H), np.array(qp.f)
        if m:
            A, upper, lower = np.array(qp.E), np.array(qp.upper), np.array(qp.lower)
        else:                                   # DAQP wants at least one row
            A, upper, lower = np.zeros((1, n)), np.array([np.inf]), np.array([-np.inf])
        x, _, flag, info = daqp.solve(H, f, A, upper, lower, **kwargs)
        status = DAQP_STATUS.get(int(flag), "numerical_error")
        x = np.array(x, dtype=float)
        z = -np.array(info.get("lam", np.zeros(max(m, 1))), dtype=float)[:m]
        if not (all_finite(x) and all_finite(z)):
            # an infeasible problem stays "infeasible" (DAQP leaves x undefined then);
            # a "solved" one with a non-finite answer is a numerical error
            status = "numerical_error" if status == "solved" else status
            x, z = fallback_x(n, warm_start), np.zeros(m)
        elif status == "solved" and self.kkt_check is not None and \
                qp.kkt_residual_rel(x, z) > self.kkt_check:
            status = "numerical_error"
        return QPResult(x=read_only(x), status=status, iterations=int(info["iterations"]),
                        residual=0.0, solve_time=time.perf_counter() - t0, z=read_only(z),
                        backend=self.backend, info={"exitflag": int(flag)})
