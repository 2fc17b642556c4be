"""OSQP backend of the QP layer: the reference the network is checked and timed against.

:class:`OSQPSolver` solves the QP of SPEC §5 (thesis eq. 3.11) with OSQP (ADMM) at tight
tolerances with solution polishing, reusing its workspace between problems of the same
shape, and reports the multiplier in the network's convention ``z = -y`` (thesis
eq. 3.12). (Not called ``osqp``, so that it is not mistaken for the ``osqp`` package.)
"""

from __future__ import annotations

import functools
import math
import time
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..errors import ConfigError
from .linalg import all_finite
from .problem import QP, QPResult, check_qp, check_settings, fallback_x, positive_float, read_only, warm_vector

__all__ = ["OSQPSolver"]


@functools.lru_cache(maxsize=1)
def _osqp_setting_names() -> tuple[str, ...]:
    """Every setting name the installed OSQP accepts (read from its settings type)."""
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

    ``QPResult.z`` is ``-y`` (see :mod:`auvftc.qp`); ``residual = max(prim_res,
    dual_res)``.

    The workspace cannot be pickled: to save a solver's state use
    :meth:`drop_workspace` and :meth:`state_without_workspace`.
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
        s = check_settings(self.backend, settings, allowed)
        self.kkt_check = s.pop("kkt_check")
        if self.kkt_check is not None:
            self.kkt_check = positive_float({"kkt_check": self.kkt_check}, "kkt_check")
        self.settings = {k: v for k, v in s.items() if v is not None or k in settings}
        # The workspace: OSQP's C object, the (n, m) its dense pattern was built for and
        # the (rows, cols) of H's upper triangle in that pattern (see drop_workspace).
        self._solver: Any = None
        self._shape: tuple[int, int] | None = None
        self._pidx: tuple[np.ndarray, np.ndarray] | None = None
        #: number of OSQP setups and of in-place matrix updates performed
        self.setups = 0
        self.updates = 0

    def drop_workspace(self) -> None:
        """Discard the OSQP workspace (a C object: it cannot be copied or pickled).

        The next :meth:`solve` then starts with a fresh ``setup`` (``setups`` + 1)
        instead of an in-place update; settings and counters are kept. Call it on a
        solver whose state is saved, so that the saved and the live solver both rebuild
        the workspace and continue identically.
        """
        self._solver = None
        self._shape = None
        self._pidx = None

    def state_without_workspace(self) -> dict[str, Any]:
        """A copy of the solver's attributes with the workspace left out (as after
        :meth:`drop_workspace`), for pickling: ``(copyreg.__newobj__, (OSQPSolver,),
        solver.state_without_workspace())`` restores a solver that rebuilds its
        workspace at its next solve. The solver itself is not changed."""
        state = dict(self.__dict__)
        state.update(_solver=None, _shape=None, _pidx=None)
        return state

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

        Returns a :class:`QPResult` with ``x`` (n,), ``z = -y`` (m,) (``H x + f = E^T z``,
        thesis eq. 3.12), ``iterations`` = ADMM iterations (an unpolished re-solve
        included) and ``residual = max(prim_res, dual_res)`` in the QP's units.
        """
        t0 = time.perf_counter()
        qp = check_qp(qp)
        n, m = qp.n, qp.m
        lo = np.maximum(qp.lower, -1e30)
        up = np.minimum(qp.upper, 1e30)
        self._load(qp, lo, up)
        solver = self._solver
        x0 = warm_vector(warm_start, n, "x") if isinstance(warm_start, QPResult) else None
        z0 = warm_vector(warm_start, m, "z")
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
        if status == "solved" and self.kkt_check is not None and x.shape == (n,) and all_finite(x):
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
        if x.shape != (n,) or not all_finite(x):
            x = fallback_x(n, warm_start)
            if status == "solved":
                status = "numerical_error"
        if y.shape != (m,) or not all_finite(y):
            y = np.zeros(m)
        residual = max(float(info.prim_res), float(info.dual_res))
        return QPResult(
            x=read_only(x), status=status, iterations=iters,
            residual=residual if math.isfinite(residual) else math.inf,
            solve_time=time.perf_counter() - t0, z=read_only(-y if m else y), neural_time=0.0,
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
