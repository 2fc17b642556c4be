"""Nonlinear MPC by Levenberg–Marquardt least squares (SPEC §6; FT-NMPC of Chapter 4).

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
"""

from __future__ import annotations

import math

import numpy as np

from ..model import dynamics
from ..errors import NumericalError
from ..model.vehicle import VehicleParams
from .base import Controller, failure
from .mpc import align_heading, finite_prediction, sqrt_psd
from .settings import NMPCSettings

__all__ = ["NMPC", "LMResult"]


class LMResult:
    """Outcome of one LM solve: U, cost (J of eq. 3.2), cost0 (at the warm start),
    iterations, status ("solved" | "max_iter"), evaluations (residual evaluations)."""

    __slots__ = ("U", "cost", "cost0", "iterations", "status", "evaluations")

    def __init__(self, U, cost, cost0, iterations, status, evaluations):
        self.U, self.cost, self.cost0 = U, cost, cost0
        self.iterations, self.status, self.evaluations = iterations, status, evaluations


class NMPC(Controller):
    """Levenberg–Marquardt NMPC: ``NMPC(params, NMPCSettings(...))``.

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
        self._reset()

    def _reset(self) -> None:
        self._U = None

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
        p, s = self.params, self.settings
        nd, N = self._nd, self.N
        h = self.Ts / s.model_substeps
        B = self._B
        B[3:6, :] = p.M_inv * g
        taus = self._taus(U)
        Y = np.empty((N, 6))
        dY = np.zeros((N, 6, nd))
        X = np.zeros((6, nd))
        xk = np.array(x, dtype=float)
        f, jac = dynamics.f, dynamics.jacobians
        for i in range(N):
            tau = taus[i]
            j = self._blk[i]
            c = 3 * (j + 1)                    # columns that can be non-zero so far
            Xc = X[:, :c]
            Bu = np.zeros((6, c))
            Bu[:, 3 * j:c] = B
            for _ in range(s.model_substeps):
                k1 = f(p, xk, tau, g)
                K1 = jac(p, xk, tau, g)[0] @ Xc + Bu
                x2 = xk + 0.5 * h * k1
                k2 = f(p, x2, tau, g)
                K2 = jac(p, x2, tau, g)[0] @ (Xc + 0.5 * h * K1) + Bu
                x3 = xk + 0.5 * h * k2
                k3 = f(p, x3, tau, g)
                K3 = jac(p, x3, tau, g)[0] @ (Xc + 0.5 * h * K2) + Bu
                x4 = xk + h * k3
                k4 = f(p, x4, tau, g)
                K4 = jac(p, x4, tau, g)[0] @ (Xc + h * K3) + Bu
                xk = xk + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
                Xc = Xc + (h / 6.0) * (K1 + 2.0 * K2 + 2.0 * K3 + K4)
            X[:, :c] = Xc
            if not (np.isfinite(xk).all() and np.isfinite(Xc).all()):
                raise failure(NumericalError, "prediction_nonfinite",
                              "nonlinear prediction or its sensitivity is not finite")
            Y[i] = xk
            dY[i] = X
        return Y, dY.reshape(6 * N, nd)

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
              u_prev: np.ndarray | None = None) -> LMResult:
        """Projected LM from U0 (default: held u(k-1)); does not change the state."""
        s = self.settings
        u_prev = self._u_prev if u_prev is None else np.asarray(u_prev, dtype=float)
        r_bar = self.reference_preview(t + self._lead)
        if s.wrap_heading:
            align_heading(r_bar, float(x[2]))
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

    # -- one sample --------------------------------------------------------------------
    def _step(self, x: np.ndarray, g: np.ndarray, t: float):
        s = self.settings
        u_prev = self._u_prev
        if self._U is None:
            U0 = np.tile(u_prev, self.Nu)
        else:
            U0 = np.concatenate((self._U[3:], self._U[-3:]))  # shifted previous solution
        res = self.solve(x, g, t, U0, u_prev)
        self.last_info = {"cost": res.cost, "cost0": res.cost0, "lm_status": res.status,
                          "lm_iterations": res.iterations, "evaluations": res.evaluations,
                          "U": res.U}
        if res.status != "solved" and not s.accept_unconverged:
            raise failure(NumericalError, f"lm_{res.status}",
                          f"LM not converged: {res.status}", res.iterations)
        U = res.U
        u = self.saturate(U[:3])
        viol = float(max(0.0, np.max(self._lo - U), np.max(U - self._hi)))
        self._U = U
        return u, res.iterations, res.status, viol
