"""Extended Kalman filter (SPEC §3, thesis Algorithm 1; appendix A.1 lines 93–114).

Per sample k >= 1, from the estimate (x_{k-1}, P_{k-1}) and the input u(k-1):

    A_k  = df/dx (x_{k-1}, u(k-1))                       (dynamics.jacobians)
    phi  = expm(Ts A_k)
    Q_d  = (phi Q_c phi^T + Q_c) Ts / 2
    x-   = F(x_{k-1}, u(k-1))                            (dynamics.F, RK4 over Ts)
    P-   = phi P_{k-1} phi^T + Q_d
    eps  = y_k - C x-          (heading component wrapped to (-pi, pi])
    S    = C P- C^T + R,  K = P- C^T S^-1
    x_k  = x- + K eps,  P_k = (I - K C) P- (I - K C)^T + K R K^T   (Joseph form)

with C = I6 (all states measured, SPEC §1). Sample 0 is the update of the prior
(x0, P0) only. Algorithm 1 as printed uses Euler for the prediction and
``phi = I + Ts A``; the appendix code (which produced the tables) uses ``expm`` as here.
"""

from __future__ import annotations

import numpy as np

from ..model.dynamics import F, jacobians
from .base import Observer, expm_small, gain, joseph_update, symmetrize
from .sensor_bank import bank_for
from .sensor_fdi import SensorFDI, scaled_noise
from .settings import EKFSettings

__all__ = ["EKF"]

_ONES3 = np.ones(3)
_ZERO3 = np.zeros(3)


class EKF(Observer):
    """Extended Kalman filter (Algorithm 1). ``gamma_hat`` is constant ones."""

    settings_type = EKFSettings
    kind = "ekf"

    def _setup(self) -> None:
        st = self.settings
        self.C = np.eye(6)
        self.R = np.array(st.R)
        self.Qc = np.array(st.Q)
        # sensor FDI (SPEC §12): None when off, so the filter is then exactly Algorithm 1
        self.sensor = SensorFDI(st.sensor_fdi, self.Ts) if st.sensor_fdi.enabled else None
        self.bank = bank_for(self.sensor, self.C, self.R, st.wrap_heading)

    def _reset_state(self) -> None:
        self.x = np.array(self.settings.x0, dtype=float)
        self.P = np.array(self.settings.P0, dtype=float)
        self.sensor_state = self.sensor.initial() if self.sensor is not None else None
        self.bank_state = (self.bank.initial(self.x, self.P) if self.bank is not None
                           else None)

    def _predictor(self, u: np.ndarray):
        """``predict(x, P) -> (x-, P-)``: the time update with input u, linearised at this
        filter's estimate (the sensor bank propagates its filters with it)."""
        st, Ts = self.settings, self.Ts
        A = jacobians(self.params, self.x, u)[0]
        phi = expm_small(Ts * A)
        Qd = (phi @ self.Qc @ phi.T + self.Qc) * (0.5 * Ts)

        def predict(x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            return (F(self.params, x, u, Ts, substeps=st.substeps, method=st.method),
                    symmetrize(phi @ P @ phi.T + Qd))
        return predict

    def _compute(self, y: np.ndarray, u: np.ndarray, first: bool) -> dict:
        predict = None if first else self._predictor(u)
        x_pred, P_pred = (self.x, self.P) if first else predict(self.x, self.P)
        eps = self._innovation(y, self.C @ x_pred)
        R, extra = self.R, {}
        if self.sensor is not None:        # flagged channels out of the update (SPEC §12)
            S_diag = np.diag(P_pred) + np.diag(self.R)
            res = G = None
            excluded = self.sensor.flags(self.sensor_state)[1]   # out of the update
            if self.bank is not None:
                res = self.bank.step(self.bank_state, y, predict, excluded,
                                     self.sensor.gated(eps, S_diag))
                G = res.G
            dec = self.sensor.step(self.sensor_state, y, eps, S_diag, self.k * self.Ts,
                                   bank_G=G)
            eps, R = dec.eps, scaled_noise(self.R, dec.R_scale)
            extra = {"sensor_state": dec.state}
            if res is not None:
                x_pred, P_pred, eps, extra["bank_state"] = self.bank.hand_over(
                    res, dec.excluded & ~excluded, dec.undated, x_pred, P_pred, eps, y,
                    dec.R_scale)
        K, _S, S_inv = gain(P_pred, self.C, R)
        return {"x": x_pred + K @ eps, "P": joseph_update(P_pred, K, self.C, R),
                "innovation_norm": self._mahalanobis(eps, S_inv), **extra}

    def _output_fields(self) -> dict:
        x = self.x.copy()
        x.setflags(write=False)
        Pd = np.diag(self.P).copy()
        Pd.setflags(write=False)
        g = _ONES3.copy()
        g.setflags(write=False)
        out = {"x_hat": x, "gamma_hat": g, "P_diag": Pd}
        if self.sensor is not None:
            out.update(self.sensor.outputs(self.sensor_state))
        return out
