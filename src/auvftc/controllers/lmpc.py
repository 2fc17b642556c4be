"""Linear MPC baseline (SPEC §6; thesis appendix A lines 62-86, 133-139; eq. 3.20).

The model is linearised once, at the initial state and input ``(x0, u0)`` of the
settings, with nominal effectiveness (gamma = 1), and discretised by ZOH. The free
response is that of the linear model around ``(x0, u0)`` with the input held at u(k-1)
(appendix A lines 134-139)::

    X_1 = Ad (x_hat - x0) + Bd (u(k-1) - u0),  X_{i+1} = Ad X_i + Bd (u(k-1) - u0),
    y_free_i = X_i + x0

i.e. ``y_free = Phi (x_hat - x0) + S (u(k-1) - u0) + x0`` with ``Phi_i = Ad^i`` and the
step-response blocks ``S_i``. As in the thesis the drift ``f(x0, u0)`` of the
linearisation point is not included (x0, u0 is not an equilibrium).

Unconstrained closed form (eq. 3.20, with the step-response G of SPEC §4.3):
``du = (G' Qbar G + Rbar)^-1 G' Qbar (r_bar - y_free)``, applied input saturated.
``gamma_hat`` is checked but not used (this is the non-fault-tolerant baseline).
"""

from __future__ import annotations

import numpy as np

from ..model import dynamics
from ..errors import NumericalError
from ..model.vehicle import VehicleParams
from .base import Controller, failure
from .mpc import align_heading, step_response_G
from .settings import LMPCSettings

__all__ = ["LinearMPC"]


class LinearMPC(Controller):
    """Linear MPC with the one-time linearisation: ``LinearMPC(params, LMPCSettings())``."""

    kind = "lmpc"
    settings_type = LMPCSettings

    def __init__(self, params: VehicleParams, settings: LMPCSettings | None = None) -> None:
        super().__init__(params, settings)
        s = self.settings
        N, Nu = s.N, s.Nu
        self.N, self.Nu, self.Ts = N, Nu, s.Ts
        self.x0 = np.array(s.x0)
        self.u0 = np.array(s.u0)
        A, B, _ = dynamics.jacobians(params, self.x0, self.u0, np.ones(3))
        self.Ad, self.Bd = dynamics.zoh(A, B, s.Ts)
        self.G = step_response_G(self.Ad, self.Bd, N, Nu)
        Phi = np.empty((6 * N, 6))
        P = np.eye(6)
        for i in range(N):
            P = self.Ad @ P
            Phi[6 * i:6 * i + 6] = P
        self._Phi = Phi
        self._S = self.G[:, :3].copy()              # step-response blocks S_1..S_N
        Qbar = np.kron(np.eye(N), s.Q)
        Rbar = np.kron(np.eye(Nu), s.R)
        GtQ = self.G.T @ Qbar
        #: K = (G'QbarG + Rbar)^-1 G'Qbar (3Nu x 6N), precomputed once
        self.K = np.linalg.solve(GtQ @ self.G + Rbar, GtQ)
        self._x0_t = np.tile(self.x0, N)
        self._lead = s.Ts * np.arange(1, N + 1)
        self._lo = np.tile(self.u_min, Nu)
        self._hi = np.tile(self.u_max, Nu)
        self._Itil = np.kron(np.tril(np.ones((Nu, Nu))), np.eye(3))
        if not (np.isfinite(self.K).all() and np.isfinite(Phi).all()):
            raise NumericalError("linear MPC: the linearised model is not finite")

    def free_response(self, x: np.ndarray, u_prev: np.ndarray | None = None) -> np.ndarray:
        """y_free (N, 6) of the linear model around (x0, u0) with u(k-1) held."""
        u_prev = self._u_prev if u_prev is None else np.asarray(u_prev, dtype=float)
        yf = self._Phi @ (x - self.x0) + self._S @ (u_prev - self.u0) + self._x0_t
        return yf.reshape(self.N, 6)

    def _step(self, x: np.ndarray, g: np.ndarray, t: float):
        s = self.settings
        u_prev = self._u_prev
        yf = self.free_response(x, u_prev)
        r_bar = self.reference.preview(t + self._lead)
        if s.wrap_heading:
            align_heading(r_bar, float(x[2]))
        du = self.K @ (r_bar - yf).ravel()
        if not np.isfinite(du).all():
            raise failure(NumericalError, "nonfinite", "linear MPC increment is not finite")
        u = self.saturate(u_prev + du[:3])
        applied = du.copy()
        applied[:3] = u - u_prev
        U = np.tile(u_prev, self.Nu) + self._Itil @ applied
        viol = float(max(0.0, np.max(self._lo - U), np.max(U - self._hi)))
        self.last_info = {"du": du, "y_free": yf, "r_bar": r_bar}
        return u, 0, "solved", viol
