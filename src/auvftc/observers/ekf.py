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
(x0, P0) only. With ``aiding.enabled`` the gyro heading and the delayed acoustic fix are
fused after this update (observers.aiding), in the filter and in each filter of the
sensor bank. Algorithm 1 as printed uses Euler for the prediction and
``phi = I + Ts A``; the appendix code (which produced the tables) uses ``expm`` as here.
"""

from __future__ import annotations

import numpy as np

from ..model.dynamics import F, jacobians
from .aiding import AidingFilter, augment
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
        self.R = np.array(st.R)
        self.Qc = np.array(st.Q)
        # the aiding sensors (observers.aiding): the gyro heading's bias is a 7th state
        self.aiding = None
        if st.aiding.enabled:
            _x, _P, self.Qc = augment(np.zeros(6), np.eye(6), self.Qc, st.aiding)
            self.aiding = AidingFilter(st.aiding, self.Qc, float(self.R[2, 2]),
                                       float(self.R[5, 5]), self.Ts, st.wrap_heading,
                                       bias_index=6)
        self.n = self.Qc.shape[0]
        self.C = np.eye(6, self.n)             # y = [I6, 0] x
        # sensor FDI (SPEC §12): None when off, so the filter is then exactly Algorithm 1
        self.sensor = SensorFDI(st.sensor_fdi, self.Ts) if st.sensor_fdi.enabled else None
        self.bank = bank_for(self.sensor, self.C, self.R, st.wrap_heading)

    def _reset_state(self) -> None:
        self.x = np.array(self.settings.x0, dtype=float)
        self.P = np.array(self.settings.P0, dtype=float)
        if self.aiding is not None:
            self.x, self.P, _Q = augment(self.x, self.P, self.Qc[:6, :6], self.settings.aiding)
        self.sensor_state = self.sensor.initial() if self.sensor is not None else None
        self.bank_state = (self.bank.initial(self.x, self.P) if self.bank is not None
                           else None)
        self.aiding_state = self.aiding.initial() if self.aiding is not None else None

    def _predictor(self, u: np.ndarray):
        """``predict(x, P) -> (x-, P-)``: the time update with input u, linearised at this
        filter's estimate (the sensor bank propagates its filters with it)."""
        st, Ts, n = self.settings, self.Ts, self.n
        A = np.zeros((n, n))                   # the bias state (if any) is a random walk
        A[:6, :6] = jacobians(self.params, self.x[:6], u)[0]
        phi = expm_small(Ts * A)
        Qd = (phi @ self.Qc @ phi.T + self.Qc) * (0.5 * Ts)

        def predict(x: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
            x_pred = np.array(x, dtype=float)
            x_pred[:6] = F(self.params, x[:6], u, Ts, substeps=st.substeps, method=st.method)
            return x_pred, symmetrize(phi @ P @ phi.T + Qd)
        return predict

    def _compute(self, y: np.ndarray, u: np.ndarray, first: bool, aid=None) -> dict:
        predict = None if first else self._predictor(u)
        x_pred, P_pred = (self.x, self.P) if first else predict(self.x, self.P)
        eps = self._innovation(y, self.C @ x_pred)
        R, extra = self.R, {}
        t = self.k * self.Ts
        post_update = None
        if self.aiding is not None and aid is not None:
            def post_update(x, P):
                return self.aiding.fuse(x, P, aid, t, self.aiding_state)[:2]
        if self.sensor is not None:        # flagged channels out of the update (SPEC §12)
            S_diag = np.diag(P_pred) + np.diag(self.R)
            res = G = None
            excluded = self.sensor.flags(self.sensor_state)[1]   # out of the update
            if self.bank is not None:
                res = self.bank.step(self.bank_state, y, predict, excluded,
                                     self.sensor.gated(eps, S_diag),
                                     post_update=post_update)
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
        x, P = x_pred + K @ eps, joseph_update(P_pred, K, self.C, R)
        if self.aiding is not None and aid is not None:
            x, P, d2 = self.aiding.fuse(x, P, aid, t, self.aiding_state)
            # a channel out of this update (flagged, gated or excluded) is out of the
            # bias filter (the compass) and of the gyro's rate test (the yaw rate)
            out_of_update = np.diag(R) > np.diag(self.R)
            extra["aiding_state"] = self.aiding.advance(
                self.aiding_state, aid, t, float(y[2]), float(y[5]), not out_of_update[2],
                not out_of_update[5], d2, x, P)
            P = self.aiding.on_new_flags(self.aiding_state, extra["aiding_state"], P)
        return {"x": x, "P": P, "innovation_norm": self._mahalanobis(eps, S_inv), **extra}

    def _output_fields(self) -> dict:
        x = self.x[:6].copy()
        x.setflags(write=False)
        Pd = np.diag(self.P)[:6].copy()
        Pd.setflags(write=False)
        g = _ONES3.copy()
        g.setflags(write=False)
        out = {"x_hat": x, "gamma_hat": g, "P_diag": Pd}
        if self.sensor is not None:
            out.update(self.sensor.outputs(self.sensor_state))
        if self.aiding is not None:
            out.update(self.aiding.outputs(self.aiding_state))
        return out
