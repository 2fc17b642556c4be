"""Linear Kalman filter of the linear-MPC baseline (SPEC §3; appendix A lines 62–86, 115–121).

The model is linearised once at the initial state and input (x0, u0):
``A = df/dx (x0, u0)``, ``B = df/dtau (x0, u0)``, discretised by zero-order hold
(``(Ad, Bd) = dynamics.zoh(A, B, Ts)``, MATLAB's ``c2d`` in the code). Per sample k >= 1:

    x-  = Ad (x_{k-1} - x0) + Bd (u(k-1) - u0) + x0
    P-  = Ad P Ad^T + Q_d,   Q_d = (Ad Q Ad^T + Q) Ts/2   (q_mode "continuous")
                             Q_d = Q                      (q_mode "discrete", the code)
    K   = P- C^T (C P- C^T + R)^-1,  x_k = x- + K (y_k - C x-),  Joseph-form P_k

with C = I6. Sample 0 updates the prior (x0, P0) only. The heading innovation is wrapped
to (-pi, pi] (setting ``wrap_heading``).
"""

from __future__ import annotations

import numpy as np

from ..model.dynamics import jacobians, zoh
from .base import symmetrize
from .ekf import EKF
from .settings import KFSettings

__all__ = ["KF"]


class KF(EKF):
    """Linear KF: one linearisation at (x0, u0), ZOH; ``gamma_hat`` is constant ones."""

    settings_type = KFSettings
    kind = "kf"

    def _setup(self) -> None:
        super()._setup()
        st = self.settings
        A, B, _ = jacobians(self.params, st.x0, st.u0)
        self.A, self.B = A, B
        self.Ad, self.Bd = zoh(A, B, self.Ts)
        if st.q_mode == "discrete":
            self.Qd = np.array(st.Q)
        else:
            self.Qd = (self.Ad @ self.Qc @ self.Ad.T + self.Qc) * (0.5 * self.Ts)
        self.x_lin = np.array(st.x0, dtype=float)
        self.u_lin = np.array(st.u0, dtype=float)

    def _predictor(self, u: np.ndarray):
        """``predict(x, P) -> (x-, P-)``: the linear time update with input u."""
        def predict(x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            x_pred = self.Ad @ (x - self.x_lin) + self.Bd @ (u - self.u_lin) + self.x_lin
            return x_pred, symmetrize(self.Ad @ P @ self.Ad.T + self.Qd)
        return predict

