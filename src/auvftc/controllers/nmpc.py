"""Nonlinear MPC by Levenberg–Marquardt or Gauss–Newton SQP (SPEC §6; FT-NMPC, Ch. 4).

Cost (thesis eq. 3.2) over the control horizon, with the full nonlinear prediction of
the discrete model F (``dynamics.simulate_inputs``, effectiveness ``gamma_hat``)::

    J = sum_{i=1..N} |Q^1/2 (r(k+i) - y_hat(k+i|k))|^2 + sum_{j=0..Nu-1} |R^1/2 du(k+j|k)|^2

with the input held after the control horizon. J = |res|^2 for the residual vector
``res = [Q^1/2 (r_i - y_hat_i); R^1/2 du_j]``.

Bound handling: the optimisation variable is the input sequence ``U = u(k-1) + Itil du``
itself (a bijective change of variables: ``du_j = U_j - U_{j-1}``, so J is the same
function), because the input limits are then simple bounds ``u_min <= U_j <= u_max``.
The LM is a projected (box-constrained) LM: at each iterate, variables at a bound whose
gradient points outwards are fixed (active set), the damped Gauss-Newton system
``(J_F' J_F + mu I) p_F = -J_F' res`` is solved for the free ones, the trial point is
projected onto the box, and accepted if J decreases (gain ratio rho > 0, Nielsen's
damping update). Every iterate is feasible, J decreases monotonically.

Jacobian (``jacobian = "sensitivity"``): exact derivative of the RK4 model, by forward
propagation of the tangent ``dx/dU`` through every RK4 stage (RK4 applied to the
variational equation ``X' = A(x) X + B E_j``, with A at the stage states), so LM sees the
true gradient of the discrete prediction. ``"fd"``: forward differences (for checks).

Convergence ("solved"): MINPACK-style tests -- scaled projected gradient
``max_j |J_j' res| / (|J_j| |res|) <= gtol``, step ``|s| <= xtol (|U| + xtol)``, or
relative actual and predicted reductions <= ftol. Otherwise "max_iter" after max_iter
iterations (the best iterate is applied if ``accept_unconverged``, else fallback).

Gauss–Newton SQP (``solver = "sqp"``; docs/controllers.md, SPEC §6.1)
------------------------------------------------------------------------
Same cost, variables and bounds. At the iterate U (residual ``res``, Jacobian ``J``;
from the compiled :mod:`.kernel.sensitivity` when it is available, else
``dynamics.rollout_sensitivity``; ``jacobian = "fd"`` still gives forward differences)
the QP of the Gauss–Newton model of the cost is solved::

    min_p  p' (J'J) p + 2 (J' res)' p     s.t.  lo - U <= p <= hi - U

(``auvftc.qp``: ``QP.trusted(J'J, J'res, I, lo - U, hi - U)``; DAQP by default,
``qp_solver = "rnn"`` the compiled network; the solver object and its dual warm start
live across samples). Then a backtracking line search on the cost itself: the first
``a`` of 1, then quadratic-interpolation reductions safeguarded to [0.1 a, 0.5 a]
(at most MAX_BACKTRACKS), with the Armijo test
``|res(U + a p)|^2 <= |res(U)|^2 + ARMIJO_C1 a g'p``, ``g = 2 J' res`` (J here the
Jacobian); ``U + a p`` is clipped to the box (rounding only: the box is convex), so
every iterate is feasible and the cost decreases strictly.

Stopping rule (scale-free KKT residual of the bound-constrained problem). With the
column norms ``c_j = |J_j|`` and the coordinate Gauss–Newton steps
``s_j = J_j' res / c_j^2``::

    kkt(U) = max_j  c_j |U_j - clip(U_j - s_j, lo_j, hi_j)| / |res|

(0 when res = 0): the residual change each coordinate's projected Gauss–Newton step
would make, relative to |res|. It is 0 exactly at a first-order point of the box
problem, equals LM's scaled gradient ``|J_j' res| / (|J_j| |res|)`` for a variable
whose step stays inside the box, vanishes for a variable at a bound whose gradient
points outwards, and is invariant to the scaling of the cost (Q, R) and of each input.
"solved" when ``kkt <= kkt_tol`` (default 1e-6; its square, ~1e-12, is about the
relative cost decrease still available per coordinate), or when the QP model predicts
a relative decrease below ROUNDING_FLOOR (1e-13: the cost cannot resolve it; only
reached with a ``kkt_tol`` below ~1e-7). "max_iter" after ``max_iter`` steps, or
(rare) when the QP gives no descent direction or the line search fails; the last
iterate (feasible, cheaper than the warm start) is applied if ``accept_unconverged``.

Warm start: the previous plan shifted by one block (the last repeated), as for LM, and
the QP's previous multipliers shifted alike. ``rti = True`` (real-time iteration):
exactly one QP and line search per sample from that warm start, no KKT test; "solved"
then means the step was taken (``kkt`` in ``last_info`` is the value at the returned
plan). ``last_info``: LM's keys plus ``sqp_iterations``, ``kkt``, ``sqp_stop``,
``qp_iterations``, ``backtracks``, ``solver``.
"""

from __future__ import annotations

import math

import numpy as np

from ..clib import warn_fallback
from ..model import dynamics
from ..errors import NumericalError
from ..model.vehicle import VehicleParams
from ..qp import QP, make_solver
from .base import Controller, failure
from .kernel.sensitivity import sensitivity_kernel
from .mpc import align_heading, finite_prediction, sqrt_psd
from .settings import NMPCSettings

__all__ = ["NMPC", "LMResult", "SQPResult", "ARMIJO_C1", "MAX_BACKTRACKS",
           "ROUNDING_FLOOR"]

#: Armijo constant of the SQP's backtracking line search: accept ``U + a p`` if
#: ``cost(U + a p) <= cost(U) + ARMIJO_C1 a grad' p``
ARMIJO_C1 = 1e-4
#: step-length reductions of one SQP line search before it gives up
MAX_BACKTRACKS = 30
#: the SQP stops ("solved", sqp_stop "rounding") when the QP model predicts a relative
#: decrease of the cost below this: the cost cannot resolve it (its rounding floor)
ROUNDING_FLOOR = 1e-13


class LMResult:
    """Outcome of one LM solve: U, cost (J of eq. 3.2), cost0 (at the warm start),
    iterations, status ("solved" | "max_iter"), evaluations (residual evaluations)."""

    __slots__ = ("U", "cost", "cost0", "iterations", "status", "evaluations")

    def __init__(self, U, cost, cost0, iterations, status, evaluations):
        self.U, self.cost, self.cost0 = U, cost, cost0
        self.iterations, self.status, self.evaluations = iterations, status, evaluations


class SQPResult:
    """Outcome of one SQP solve: as :class:`LMResult` (U, cost, cost0, iterations = SQP
    steps, status "solved" | "max_iter", evaluations = model evaluations) plus ``kkt``
    (the scaled projected gradient at U, module docstring), ``costs`` (the cost after
    each step, costs[0] = cost0: non-increasing), ``stop`` (why it stopped: "kkt",
    "rounding", "rti", "max_iter", "line_search" or "qp"), ``qp_iterations`` (summed
    over the QPs) and ``backtracks`` (step-length reductions, summed)."""

    __slots__ = ("U", "cost", "cost0", "iterations", "status", "evaluations", "kkt",
                 "costs", "stop", "qp_iterations", "backtracks")

    def __init__(self, U, cost, cost0, iterations, status, evaluations, kkt, costs, stop,
                 qp_iterations, backtracks):
        self.U, self.cost, self.cost0 = U, cost, cost0
        self.iterations, self.status, self.evaluations = iterations, status, evaluations
        self.kkt, self.costs, self.stop = kkt, costs, stop
        self.qp_iterations, self.backtracks = qp_iterations, backtracks


class NMPC(Controller):
    """Levenberg–Marquardt (or Gauss–Newton SQP) NMPC: ``NMPC(params, NMPCSettings(...))``.

    With gamma_hat from the dual EKF it is the FT-NMPC of Chapter 4.
    """

    kind = "nmpc"
    settings_type = NMPCSettings

    def __init__(self, params: VehicleParams, settings: NMPCSettings | None = None) -> None:
        super().__init__(params, settings)
        s = self.settings
        self.N, self.Nu, self.Ts = s.N, s.Nu, s.Ts
        self._nd = 3 * s.Nu
        self._Qh = sqrt_psd(s.Q)
        self._Rh = sqrt_psd(s.R)
        self._lo = np.tile(self.u_min, s.Nu)
        self._hi = np.tile(self.u_max, s.Nu)
        nd = self._nd
        # du = D U - [u_prev; 0]: D = Itil^-1 (block bidiagonal)
        D = np.eye(nd)
        D[np.arange(3, nd), np.arange(0, nd - 3)] = -1.0
        self._D = D
        # residual Jacobian rows of the du part: blockdiag(Rh) D (constant)
        self._JR = np.kron(np.eye(s.Nu), self._Rh) @ D
        self._lead = s.Ts * np.arange(1, s.N + 1)
        # input index of each prediction step (held after the control horizon)
        self._blk = np.minimum(np.arange(s.N), s.Nu - 1)
        self._B = np.zeros((6, 3))
        self._qp_z = None
        #: which derivative the optimiser uses and why (informational)
        self.kernel_note = ("LM: forward-difference Jacobian (jacobian = 'fd')"
                            if s.jacobian == "fd" else
                            "LM: numpy sensitivity (dynamics.rollout_sensitivity)")
        if s.solver == "sqp":
            self._sqp_setup()
        self._reset()

    def _reset(self) -> None:
        self._U = None
        self._qp_z = None

    def _sqp_setup(self) -> None:
        """Everything the SQP iterations reuse: the QP solver object, the constant rows
        of the Jacobian, the compiled sensitivity (or why it is missing)."""
        s = self.settings
        N, nd = self.N, self._nd
        self._n_y = 6 * N
        self._n_res = 6 * N + nd
        self._qp_solver = (make_solver("daqp") if s.qp_solver == "daqp"
                           else make_solver("rnn", kernel="fast"))
        E = np.eye(nd)
        E.setflags(write=False)
        self._E = E
        Qh = self._Qh
        # Q^1/2 diagonal (the presets' scalar Q): rows scaled by a vector, no matmul
        self._qv = np.tile(np.diag(Qh), N) if not np.any(Qh - np.diag(np.diag(Qh))) \
            else None
        self._nqv = None if self._qv is None else -self._qv[:, None]
        self._zero3 = np.zeros(3)
        self._sens = None
        if s.jacobian == "fd":
            self.kernel_note = "SQP: forward-difference Jacobian (jacobian = 'fd')"
            return
        kern, why = sensitivity_kernel(self.params, N, self.Nu, s.Ts, s.model_substeps)
        if kern is None:
            warn_fallback("NMPC SQP sensitivity", why)
            self.kernel_note = f"SQP: numpy sensitivity, compiled kernel unavailable: {why}"
        else:
            self._sens = kern
            self.kernel_note = f"SQP: compiled sensitivity ({why})"

    # -- model evaluations ------------------------------------------------------------
    def _taus(self, U: np.ndarray) -> np.ndarray:
        return U.reshape(self.Nu, 3)[self._blk]

    def _predict(self, x: np.ndarray, g: np.ndarray, U: np.ndarray) -> np.ndarray:
        return finite_prediction(
            lambda: dynamics.simulate_inputs(self.params, x, self._taus(U), self.Ts, g,
                                             substeps=self.settings.model_substeps),
            "nonlinear prediction")

    def _residual_from(self, y: np.ndarray, r_bar: np.ndarray, U: np.ndarray,
                       u_prev: np.ndarray) -> np.ndarray:
        e = (r_bar - y) @ self._Qh          # rows: (Qh e_i)' (Qh symmetric)
        du = self._D @ U
        du[:3] -= u_prev
        return np.concatenate((e.ravel(), (du.reshape(self.Nu, 3) @ self._Rh).ravel()))

    def residual(self, x, g, r_bar, U, u_prev) -> np.ndarray:
        """Residual vector [Q^1/2 (r_i - y_i); R^1/2 du_j] (6N + 3Nu,) at inputs U."""
        return self._residual_from(self._predict(x, g, U), r_bar, U, u_prev)

    def sensitivity(self, x: np.ndarray, g: np.ndarray, U: np.ndarray):
        """Prediction y (N, 6) and its exact Jacobian dy/dU (6N, 3Nu) for the RK4 model.

        Forward tangent propagation through the RK4 stages (RK4 on the variational
        equation), with A = df/dx at every stage state and the constant B = df/dtau.
        Raises NumericalError if the prediction overflows.
        """
        try:
            return self._sensitivity(x, g, U)
        except (ValueError, OverflowError, ArithmeticError) as exc:
            if isinstance(exc, NumericalError):
                raise
            raise failure(NumericalError, "prediction_nonfinite",
                          f"nonlinear prediction overflowed: {exc}") from exc

    def _sensitivity(self, x: np.ndarray, g: np.ndarray, U: np.ndarray):
        Y, dY = dynamics.rollout_sensitivity(self.params, x, U, self.N, self.Ts, g,
                                             substeps=self.settings.model_substeps)
        if not (np.isfinite(Y).all() and np.isfinite(dY).all()):
            raise failure(NumericalError, "prediction_nonfinite",
                          "nonlinear prediction or its sensitivity is not finite")
        return Y, dY

    def _res_jac(self, x, g, r_bar, U, u_prev):
        if self.settings.jacobian == "fd":
            r = self.residual(x, g, r_bar, U, u_prev)
            J = np.empty((r.size, self._nd))
            for j in range(self._nd):
                step = 1e-6 * max(1.0, abs(U[j]))
                if U[j] + step > self._hi[j]:
                    step = -step
                Up = U.copy()
                Up[j] += step
                J[:, j] = (self.residual(x, g, r_bar, Up, u_prev) - r) / step
            return r, J
        y, dY = self.sensitivity(x, g, U)
        r = self._residual_from(y, r_bar, U, u_prev)
        N, nd = self.N, self._nd
        Jy = -np.matmul(self._Qh, dY.reshape(N, 6, nd)).reshape(6 * N, nd)
        return r, np.vstack((Jy, self._JR))

    # -- Levenberg–Marquardt ------------------------------------------------------------
    def solve(self, x: np.ndarray, g: np.ndarray, t: float, U0: np.ndarray | None = None,
              u_prev: np.ndarray | None = None) -> LMResult | SQPResult:
        """Minimise eq. 3.2 from U0 (default: held u(k-1)) with the configured solver
        (``settings.solver``: projected LM -> :class:`LMResult`, SQP ->
        :class:`SQPResult`); does not change the controller's state (the SQP's QP
        warm start aside)."""
        s = self.settings
        u_prev = self._u_prev if u_prev is None else np.asarray(u_prev, dtype=float)
        r_bar = self.reference_preview(t + self._lead)
        if s.wrap_heading:
            align_heading(r_bar, float(x[2]))
        if s.solver == "sqp":
            return self._solve_sqp(x, g, r_bar, U0, u_prev)
        return self._solve_lm(x, g, r_bar, U0, u_prev)

    def _solve_lm(self, x, g, r_bar, U0, u_prev) -> LMResult:
        s = self.settings
        lo, hi = self._lo, self._hi
        U = np.tile(u_prev, self.Nu) if U0 is None else np.asarray(U0, dtype=float).copy()
        U = np.minimum(np.maximum(U, lo), hi)
        r, J = self._res_jac(x, g, r_bar, U, u_prev)
        F = float(r @ r)
        F0 = F
        A = J.T @ J
        gr = J.T @ r
        mu = s.mu0 * max(float(np.max(np.diag(A))), 1e-300)
        nu = 2.0
        status = "max_iter"
        evals = 1
        it = 0
        tiny = 1e-300
        while it < s.max_iter:
            it += 1
            free = ~(((U <= lo) & (gr > 0)) | ((U >= hi) & (gr < 0)))
            rn = math.sqrt(F)
            if rn == 0.0:
                status = "solved"
                break
            cn = np.sqrt(np.maximum(np.diag(A), 0.0))
            gscaled = np.abs(gr[free]) / np.maximum(cn[free] * rn, tiny)
            if gscaled.size == 0 or float(np.max(gscaled)) <= s.gtol:
                status = "solved"
                break
            Af = A[np.ix_(free, free)]
            p = np.zeros_like(U)
            try:
                p[free] = np.linalg.solve(Af + mu * np.eye(Af.shape[0]), -gr[free])
            except np.linalg.LinAlgError:
                mu *= nu
                nu *= 2.0
                continue
            U_new = np.minimum(np.maximum(U + p, lo), hi)
            step = U_new - U
            if float(np.linalg.norm(step)) <= s.xtol * (float(np.linalg.norm(U)) + s.xtol):
                status = "solved"
                break
            try:
                r_new = self.residual(x, g, r_bar, U_new, u_prev)
                F_new = float(r_new @ r_new)
            except NumericalError:
                F_new = math.inf
            evals += 1
            pred = -(2.0 * float(gr @ step) + float(step @ (A @ step)))
            actual = F - F_new
            rho = actual / pred if pred > 0 else -1.0
            if rho > 0 and math.isfinite(F_new):
                small = actual <= s.ftol * F and pred <= s.ftol * F
                U = U_new
                r, J = self._res_jac(x, g, r_bar, U, u_prev)
                evals += 1
                F = float(r @ r)
                A = J.T @ J
                gr = J.T @ r
                mu *= max(1.0 / 3.0, 1.0 - (2.0 * rho - 1.0) ** 3)
                nu = 2.0
                if small:
                    status = "solved"
                    break
            else:
                mu *= nu
                nu *= 2.0
                if not math.isfinite(mu) or mu > 1e300:
                    break
        return LMResult(U, F, F0, it, status, evals)

    # -- Gauss–Newton SQP ------------------------------------------------------------------
    def _sqp_point(self, x, g, r_bar_flat, r_bar, U, u_prev, bR):
        """(cost, residual, dY) at U; cost = inf if the prediction is not finite. dY is
        the prediction's derivative (None with ``jacobian = "fd"``)."""
        nY = self._n_y
        if self._sens is not None:
            out = self._sens.run(x, U, g, self._zero3)
            if out is None:
                return math.inf, None, None
            Y, dY = out
        elif self.settings.jacobian == "sensitivity":
            Y, dY = dynamics.rollout_sensitivity(self.params, x, U, self.N, self.Ts, g,
                                                 substeps=self.settings.model_substeps)
            if not (np.isfinite(Y).all() and np.isfinite(dY).all()):
                return math.inf, None, None
        else:
            try:
                r = self.residual(x, g, r_bar, U, u_prev)
            except NumericalError:
                return math.inf, None, None
            F = float(r @ r)
            return (F if math.isfinite(F) else math.inf), r, None
        r = np.empty(self._n_res)
        e = r[:nY]
        if self._qv is not None:
            np.subtract(r_bar_flat, Y.ravel(), out=e)
            e *= self._qv
        else:
            e[:] = ((r_bar - Y) @ self._Qh).ravel()
        np.dot(self._JR, U, out=r[nY:])
        r[nY:] -= bR
        F = float(r @ r)
        return (F if math.isfinite(F) else math.inf), r, dY

    def _sqp_jacobian(self, x, g, r_bar, U, u_prev, dY):
        """The residual's Jacobian (6N + 3Nu, 3Nu) at U from dY (or by differences)."""
        if dY is None:                              # jacobian = "fd"
            return self._res_jac(x, g, r_bar, U, u_prev)[1]
        nY = self._n_y
        J = np.empty((self._n_res, self._nd))
        if self._nqv is not None:
            np.multiply(dY, self._nqv, out=J[:nY])
        else:
            J[:nY] = -np.matmul(self._Qh, dY.reshape(self.N, 6, self._nd)).reshape(nY, -1)
        J[nY:] = self._JR
        return J

    def kkt_residual(self, U: np.ndarray, r: np.ndarray, J: np.ndarray) -> float:
        """The SQP's stopping measure at U (module docstring): with ``c_j = |J_j|``,
        ``max_j c_j |U_j - clip(U_j - J_j' r / c_j^2, lo_j, hi_j)| / |r|`` (0 if r = 0)."""
        A = J.T @ J
        return self._kkt(U, J.T @ r, A, float(r @ r))

    def _kkt(self, U, gr, A, F) -> float:
        if not F > 0.0:
            return 0.0
        c2 = np.maximum(np.diagonal(A), 1e-300)
        d = U - np.minimum(np.maximum(U - gr / c2, self._lo), self._hi)
        return math.sqrt(float(np.max(c2 * d * d)) / F)

    def _solve_sqp(self, x, g, r_bar, U0, u_prev) -> SQPResult:
        s = self.settings
        lo, hi = self._lo, self._hi
        minimum, maximum = np.minimum, np.maximum
        U = np.tile(u_prev, self.Nu) if U0 is None else np.asarray(U0, dtype=float).copy()
        U = minimum(maximum(U, lo), hi)
        r_bar_flat = r_bar.ravel()
        bR = np.zeros(self._nd)
        bR[:3] = self._Rh @ u_prev                  # R-residual = JR U - [Rh u(k-1); 0]
        F, r, dY = self._sqp_point(x, g, r_bar_flat, r_bar, U, u_prev, bR)
        if not math.isfinite(F):
            raise failure(NumericalError, "prediction_nonfinite",
                          "nonlinear prediction or its sensitivity is not finite")
        J = self._sqp_jacobian(x, g, r_bar, U, u_prev, dY)
        F0 = F
        costs = [F]
        evals, it, qp_its, backtracks = 1, 0, 0, 0
        solver, E, z = self._qp_solver, self._E, self._qp_z
        rti, tol, max_iter = s.rti, s.kkt_tol, s.max_iter
        while True:
            A = J.T @ J                              # exactly symmetric (syrk)
            gr = J.T @ r                             # half the cost gradient
            kkt = self._kkt(U, gr, A, F)
            if rti:
                if it == 1:
                    status, stop = "solved", "rti"
                    break
            elif kkt <= tol:
                status, stop = "solved", "kkt"
                break
            elif it >= max_iter:
                status, stop = "max_iter", "max_iter"
                break
            # QP: min 1/2 p'Ap + gr'p  s.t.  lo - U <= p <= hi - U
            lower, upper = lo - U, hi - U
            res = solver.solve(QP.trusted(A, gr, E, lower, upper), warm_start=z)
            qp_its += res.iterations
            z = res.z if res.status == "solved" else None
            p = minimum(maximum(res.x, lower), upper)
            slope = 2.0 * float(gr @ p)              # directional derivative of the cost
            pred = -(slope + float(p @ (A @ p)))     # decrease the QP model predicts
            it += 1
            if not slope < 0.0 or not pred > ROUNDING_FLOOR * F:
                if pred <= ROUNDING_FLOOR * F and res.status == "solved":
                    status, stop = "solved", "rounding"
                else:
                    status, stop = "max_iter", "qp"
                break
            # backtracking (Armijo) line search on the cost, quadratic interpolation
            alpha = 1.0
            found = False
            for _ in range(MAX_BACKTRACKS + 1):
                Ut = minimum(maximum(U + alpha * p, lo), hi)
                Ft, rt, dYt = self._sqp_point(x, g, r_bar_flat, r_bar, Ut, u_prev, bR)
                evals += 1
                if Ft <= F + ARMIJO_C1 * alpha * slope:
                    found = True
                    break
                backtracks += 1
                if math.isfinite(Ft):
                    aq = -0.5 * slope * alpha * alpha / (Ft - F - slope * alpha)
                    alpha = min(max(aq, 0.1 * alpha), 0.5 * alpha)
                else:
                    alpha *= 0.1
            if not found:
                status, stop = "max_iter", "line_search"
                break
            U, F, r = Ut, Ft, rt
            costs.append(F)
            J = self._sqp_jacobian(x, g, r_bar, U, u_prev, dYt)
        self._qp_z = z
        return SQPResult(U, F, F0, it, status, evals, kkt, costs, stop, qp_its, backtracks)

    # -- one sample --------------------------------------------------------------------
    def _step(self, x: np.ndarray, g: np.ndarray, t: float):
        s = self.settings
        u_prev = self._u_prev
        if self._U is None:
            U0 = np.tile(u_prev, self.Nu)
        else:
            U0 = np.concatenate((self._U[3:], self._U[-3:]))  # shifted previous solution
            z = self._qp_z
            if z is not None and z.shape[0] == self._nd:    # the QP duals shift alike
                self._qp_z = np.concatenate((z[3:], z[-3:]))
        res = self.solve(x, g, t, U0, u_prev)
        self.last_info = {"cost": res.cost, "cost0": res.cost0, "lm_status": res.status,
                          "lm_iterations": res.iterations, "evaluations": res.evaluations,
                          "U": res.U, "solver": s.solver}
        if s.solver == "sqp":
            self.last_info.update({"sqp_iterations": res.iterations, "kkt": res.kkt,
                                   "sqp_stop": res.stop, "qp_iterations": res.qp_iterations,
                                   "backtracks": res.backtracks})
        if res.status != "solved" and not s.accept_unconverged:
            name = "SQP" if s.solver == "sqp" else "LM"
            raise failure(NumericalError, f"{s.solver}_{res.status}",
                          f"{name} not converged: {res.status}", res.iterations)
        U = res.U
        u = self.saturate(U[:3])
        viol = float(max(0.0, np.max(self._lo - U), np.max(U - self._hi)))
        self._U = U
        return u, res.iterations, res.status, viol
