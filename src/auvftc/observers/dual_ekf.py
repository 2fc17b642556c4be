"""Dual EKF: joint estimation of the state and the actuator effectiveness gamma
(SPEC §3, thesis Algorithm 2, eq. 4.5–4.7, 4.11; appendix A.2 lines 97–179).

Two coupled EKFs share the innovation ``eps_k = y_k - C x-_k``. The parameters are
``w = gamma`` (3,), the effectiveness of the X, Y, N actuators (the applied input is
``Gamma tau``). Per sample k >= 1, from (x_{k-1}, P_{k-1}, w_{k-1}, Pw_{k-1}) and u(k-1):

Weight filter, time update (random-walk parameters with forgetting):

    w-  = w_{k-1}
    Pw- = Pw_{k-1} / lambda_w                      ("uniform", thesis)
        = Pw^1/2 U diag(1 + (1/lambda_w - 1) a_i) U^T Pw^T/2   ("directional")

  where for "directional" U, mu are the eigenvectors/values of
  ``Pw^T/2 Cw^T W^-1 Cw Pw^1/2`` (the information this sample brings, relative to the
  information stored, per direction) and ``a_i = mu_i / (mu_i + excitation_ref)``: only
  directions that the current input excites are forgotten. The eigenvalues of Pw- are
  then clipped to [pw_min, pw_max] (the covariance cap).

State filter, time update with the model at w-:

    A    = df/dx (x_{k-1}, u(k-1), w-),  [phi, G_w] = ZOH of (A, df/dgamma) over Ts
    x-   = F(x_{k-1}, u(k-1), w-),       P- = (phi P phi^T + Q_d) / lambda_x

Sensitivities (eq. 4.5, the real-time-recurrent-learning derivative):

    dx-_k/dw = phi dx_{k-1}/dw + G_w

  with ``G_w = zoh(A, df/dgamma, Ts)[1]`` (dF/dw of the ZOH-discretised model, consistent
  with F to first order; the thesis code used ``Ts df/dgamma``) — ``sensitivity = "zoh"``.
  With ``sensitivity = "exact"`` phi and G_w in this recursion are replaced by the exact
  Jacobians dF/dx, dF/dw of the RK4 step (forward-mode through its stages); the
  recurrent derivative then equals the finite-difference derivative of the filter.

Measurement updates (both on eps):

    Kx = P- C^T (C P- C^T + R)^-1,   x_k = x- + Kx eps,   P_k Joseph form
    Cw = C dx-_k/dw,   Kw = Pw- Cw^T (Cw Pw- Cw^T + W)^-1,   w_k = clip(w- + Kw eps)
    W  = Re ("Re", thesis)  or  Re + C P- C^T ("full": the whole innovation covariance)

Posterior sensitivity (eq. 4.6–4.7, 4.11), "recurrent":

    dA/dw_i   = T(x_{k-1}) . dx_{k-1}/dw_i          (eq. 4.11, T = d2f/dx2, the mixed
                                                     d2f/dx dgamma vanishes)
    dphi/dw_i = L_expm(Ts A, Ts dA/dw_i)            (Frechet derivative of expm)
    dP-/dw_i  = [dphi P phi^T + phi dP_{k-1} phi^T + phi P dphi^T + dQ_d] / lambda_x
    dKx/dw_i  = (I - Kx C) dP-/dw_i C^T S^-1         (eq. 4.7)
    dx_k/dw   = (I - Kx C) dx-_k/dw + dKx/dw eps     (eq. 4.6)
    dP_k/dw_i = (I - Kx C) dP-/dw_i (I - Kx C)^T

"static" drops dKx/dw (``dx_k/dw = (I - Kx C) dx-_k/dw``).

Drift-aware variant (``drift_aware = true``, beyond the thesis): the state filter's state
is augmented with the NED drift force ``d = [d_cx, d_cy]`` (SPEC §1, eq. 2.19–2.20), a
random walk ``d_dot = omega_d`` with intensity ``drift_q`` [N^2/s]; F is then
``F(x, u, w, d_c = [d, 0])``, A gains the columns ``M^-1 J(psi)^T [:, :2]`` and the
tensor T the mixed psi/d terms. C = [I6, 0]. gamma estimation is otherwise unchanged.

Sample 0 (the first call after reset) updates the prior only: the prior does not depend
on w, so dx-_0/dw = 0 and Kw = 0.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from ..model.dynamics import F, f, hessian_x, jacobians
from ..errors import NumericalError
from .base import Observer, expm_small, gain, joseph_update, symmetrize
from .fdi import FaultDetector
from .settings import DualEKFSettings

__all__ = ["DualEKF", "DriftAwareDualEKF"]


def _clip_eig(P: np.ndarray, lo: float, hi: float) -> np.ndarray:
    """Symmetric P with its eigenvalues clipped to [lo, hi]."""
    P = symmetrize(P)
    ev = np.linalg.eigvalsh(P)
    if ev[0] >= lo and ev[-1] <= hi:
        return P
    ev, V = np.linalg.eigh(P)
    return symmetrize((V * np.clip(ev, lo, hi)) @ V.T)


class DualEKF(Observer):
    """Dual EKF (Algorithm 2) with the options of DualEKFSettings."""

    settings_type = DualEKFSettings
    kind = "dual_ekf"

    def _setup(self) -> None:
        st, p = self.settings, self.params
        self.aug = bool(st.drift_aware)
        n = 8 if self.aug else 6
        self.n = n
        self.H = np.zeros((6, n))
        self.H[:, :6] = np.eye(6)
        self.I_n = np.eye(n)
        Qc = np.zeros((n, n))
        Qc[:6, :6] = st.Q
        if self.aug:
            Qc[6:, 6:] = st.drift_q * np.eye(2)
        self.Qc = Qc
        self.R = np.array(st.R)
        self.Re = np.array(st.Re)
        self.Minv = np.array(p.M_inv)
        self.recurrent = st.derivative == "recurrent"
        self.exact = st.sensitivity == "exact"
        self.detector = FaultDetector(st.fdi, self.Ts)
        self._Z = np.zeros((n + 3, n + 3))  # augmented matrix for the ZOH of (A, Bg)
        self._Zb = np.zeros((4 * n + 3, 4 * n + 3))  # block matrix, recurrent variant

    def _reset_state(self) -> None:
        st, n = self.settings, self.n
        x = np.zeros(n)
        x[:6] = st.x0
        P = np.zeros((n, n))
        P[:6, :6] = st.P0
        if self.aug:
            x[6:] = st.drift0
            P[6:, 6:] = st.drift_P0 * np.eye(2)
        self.x, self.P = x, P
        self.w = np.array(st.gamma0, dtype=float)
        self.Pw = np.array(st.Pw0, dtype=float)
        self.dxdw = np.zeros((n, 3))        # d x_k / d w (posterior sensitivity)
        self.dPdw = np.zeros((3, n, n))     # d P_k / d w_i (recurrent variant only)
        self.detector.reset()
        self.fault_detected = (False, False, False)
        self.detection_time = (-1.0, -1.0, -1.0)

    # -- model pieces -----------------------------------------------------------------
    def _d_c(self, x: np.ndarray) -> np.ndarray:
        return np.array([x[6], x[7], 0.0]) if self.aug else np.zeros(3)

    def _jacobian(self, x: np.ndarray, u: np.ndarray, w: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
        """Continuous A = df/dx (n, n) and Bg = df/dgamma (n, 3) of the (augmented) model."""
        n = self.n
        A6, _B, Bg6 = jacobians(self.params, x[:6], u, w, self._d_c(x))
        if not self.aug:
            return A6, Bg6
        A = np.zeros((n, n))
        A[:6, :6] = A6
        c, s = math.cos(x[2]), math.sin(x[2])
        A[3:6, 6:8] = self.Minv @ np.array([[c, s], [-s, c], [0.0, 0.0]])
        Bg = np.zeros((n, 3))
        Bg[:6] = Bg6
        return A, Bg

    def _f(self, x: np.ndarray, u: np.ndarray, w: np.ndarray) -> np.ndarray:
        out = np.zeros(self.n)
        out[:6] = f(self.params, x[:6], u, w, self._d_c(x))
        return out

    def _flow_jacobians(self, x: np.ndarray, u: np.ndarray, w: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
        """Exact (dF/dx (n, n), dF/dw (n, 3)) of the discrete model F (RK4 or Euler with
        ``substeps``), by forward-mode differentiation through its stages."""
        st, n = self.settings, self.n
        h = self.Ts / st.substeps
        X = np.array(x, dtype=float)
        Sx, Sw = np.eye(n), np.zeros((n, 3))
        for _ in range(st.substeps):
            if st.method == "euler":
                A, Bg = self._jacobian(X, u, w)
                k1 = self._f(X, u, w)
                Sx, Sw = Sx + h * (A @ Sx), Sw + h * (A @ Sw + Bg)
                X = X + h * k1
                continue
            ks, dxs, dws = [], [], []
            Xi, Sxi, Swi = X, Sx, Sw
            for c in (0.5, 0.5, 1.0, None):
                A, Bg = self._jacobian(Xi, u, w)
                ki = self._f(Xi, u, w)
                dxi, dwi = A @ Sxi, A @ Swi + Bg
                ks.append(ki)
                dxs.append(dxi)
                dws.append(dwi)
                if c is not None:
                    Xi, Sxi, Swi = X + c * h * ki, Sx + c * h * dxi, Sw + c * h * dwi
            X = X + h / 6.0 * (ks[0] + 2 * ks[1] + 2 * ks[2] + ks[3])
            Sx = Sx + h / 6.0 * (dxs[0] + 2 * dxs[1] + 2 * dxs[2] + dxs[3])
            Sw = Sw + h / 6.0 * (dws[0] + 2 * dws[1] + 2 * dws[2] + dws[3])
        return Sx, Sw

    def _hessian(self, x: np.ndarray) -> np.ndarray:
        """T[i, j, l] = d2 f_i / dx_j dx_l (n, n, n) of the (augmented) model (eq. 4.11)."""
        T6 = hessian_x(self.params, x[:6], self._d_c(x))
        if not self.aug:
            return T6
        n = self.n
        T = np.zeros((n, n, n))
        T[:6, :6, :6] = T6
        c, s = math.cos(x[2]), math.sin(x[2])
        mixed = self.Minv @ np.array([[-s, c], [-c, -s], [0.0, 0.0]])  # d2f/dpsi dd
        T[3:6, 2, 6:8] = mixed
        T[3:6, 6:8, 2] = mixed
        return T

    def _forget(self, Pw: np.ndarray, Cw: np.ndarray, W_inv: np.ndarray) -> np.ndarray:
        st = self.settings
        lam = st.lambda_w
        if lam < 1.0:
            if st.forgetting == "uniform":
                Pw = Pw / lam
            else:
                ev, V = np.linalg.eigh(symmetrize(Pw))              # Pw = L L'
                L = V * np.sqrt(np.maximum(ev, st.pw_min))
                G = Cw @ L                                     # (6, 3)
                Mx = G.T @ W_inv @ G
                mu, U = np.linalg.eigh(symmetrize(Mx))
                mu = np.maximum(mu, 0.0)
                a = mu / (mu + st.excitation_ref)
                LU = L @ U
                Pw = (LU * (1.0 + (1.0 / lam - 1.0) * a)) @ LU.T
        return _clip_eig(Pw, st.pw_min, st.pw_max)

    # -- one sample -------------------------------------------------------------------
    def _compute(self, y: np.ndarray, u: np.ndarray, first: bool) -> dict:
        st, Ts, n, H = self.settings, self.Ts, self.n, self.H
        w_pred = self.w
        if first:
            x_pred, P_pred = self.x, self.P
            S_pred = np.zeros((n, 3))
            dP_pred = np.zeros((3, n, n))
        else:
            x = self.x
            A, Bg = self._jacobian(x, u, w_pred)
            At = A * Ts
            if self.recurrent:
                # one block exponential gives phi, G_w and the Frechet derivatives
                # L(Ts A, Ts dA_i) of expm (eq. 4.11 through phi):
                # expm([[X, E1, E2, E3, Ts Bg], [0, X, ...], ..., [0, ..., 0]]) has
                # [phi, dphi_1, dphi_2, dphi_3, G_w] as its first block row.
                T = self._hessian(x)
                dA = (T.reshape(n * n, n) @ self.dxdw).reshape(n, n, 3)  # T . dx/dw
                Zb = self._Zb
                for j in range(4):
                    Zb[j * n:(j + 1) * n, j * n:(j + 1) * n] = At
                for i in range(3):
                    Zb[:n, (i + 1) * n:(i + 2) * n] = dA[:, :, i] * Ts
                Zb[:n, 4 * n:] = Bg * Ts
                Eb = expm_small(Zb)
                phi, Gw = Eb[:n, :n], Eb[:n, 4 * n:]
            else:
                Z = self._Z
                Z[:n, :n] = At
                Z[:n, n:] = Bg * Ts
                E = expm_small(Z)
                phi, Gw = E[:n, :n], E[:n, n:]
            Qd = (phi @ self.Qc @ phi.T + self.Qc) * (0.5 * Ts)
            x_pred = np.empty(n)
            x_pred[:6] = F(self.params, x[:6], u, Ts, gamma=w_pred, d_c=self._d_c(x),
                           substeps=st.substeps, method=st.method)
            if self.aug:
                x_pred[6:] = x[6:]
            inv_lx = 1.0 / st.lambda_x
            P_pred = symmetrize(phi @ self.P @ phi.T + Qd) * inv_lx
            if self.exact:
                Jx, Jw = self._flow_jacobians(x, u, w_pred)
                S_pred = Jx @ self.dxdw + Jw                            # eq. 4.5
            else:
                S_pred = phi @ self.dxdw + Gw                           # eq. 4.5
            if self.recurrent:
                dP_pred = np.empty((3, n, n))
                PphiT = self.P @ phi.T
                QphiT = self.Qc @ phi.T
                for i in range(3):
                    dphi = Eb[:n, (i + 1) * n:(i + 2) * n]
                    a = dphi @ PphiT
                    q = dphi @ QphiT
                    dP_pred[i] = (a + a.T + phi @ self.dPdw[i] @ phi.T
                                  + (q + q.T) * (0.5 * Ts)) * inv_lx
            else:
                dP_pred = self.dPdw
        eps = self._innovation(y, H @ x_pred)
        # state filter
        Kx, Sx, Sx_inv = gain(P_pred, H, self.R)
        x_new = x_pred + Kx @ eps
        P_new = joseph_update(P_pred, Kx, H, self.R)
        # weight filter
        Cw = H @ S_pred
        W = symmetrize(self.Re + (Sx - self.R if st.weight_noise == "full" else 0.0))
        try:
            L_inv = np.linalg.inv(np.linalg.cholesky(W))
        except np.linalg.LinAlgError as exc:  # pragma: no cover - W is PD by construction
            raise NumericalError(f"weight innovation noise not positive definite: {exc}")
        W_inv = L_inv.T @ L_inv
        Pw_pred = self.Pw if first else self._forget(self.Pw, Cw, W_inv)
        Kw, _Sw, _ = gain(Pw_pred, Cw, W)
        w_new = np.clip(w_pred + Kw @ eps, st.gamma_min, st.gamma_max)
        Pw_new = _clip_eig(joseph_update(Pw_pred, Kw, Cw, W), st.pw_min, st.pw_max)
        # posterior sensitivities
        IKC = self.I_n - Kx @ H
        if self.recurrent and not first:
            Sx_inv_eps = Sx_inv @ eps
            dxdw = IKC @ S_pred
            dPdw = np.empty((3, n, n))
            for i in range(3):
                M = IKC @ dP_pred[i]
                dxdw[:, i] += M @ (H.T @ Sx_inv_eps)                 # dKx/dw_i eps, eq. 4.7
                dPdw[i] = symmetrize(M @ IKC.T)
        else:
            dxdw = IKC @ S_pred
            dPdw = self.dPdw
        return {"x": x_new, "P": P_new, "w": w_new, "Pw": Pw_new, "dxdw": dxdw,
                "dPdw": dPdw, "innovation_norm": self._mahalanobis(eps, Sx_inv)}

    def _commit(self, values: dict) -> None:
        super()._commit(values)
        self.fault_detected, self.detection_time = self.detector.step(
            self.k * self.Ts, self.w, np.diag(self.Pw))

    def _output_fields(self) -> dict:
        def ro(a):
            a = np.array(a, dtype=float)
            a.setflags(write=False)
            return a
        return {"x_hat": ro(self.x[:6]), "gamma_hat": ro(self.w),
                "P_diag": ro(np.diag(self.P)[:6]), "Pw_diag": ro(np.diag(self.Pw)),
                "fault_detected": tuple(self.fault_detected),
                "detection_time": tuple(self.detection_time),
                "d_hat": ro(self._d_c(self.x))}


class DriftAwareDualEKF(DualEKF):
    """The dual EKF with the drift-force augmentation (``drift_aware`` forced on).

    Default settings: ``DualEKFSettings.preset("drift_aware")``.
    """

    kind = "dual_ekf_drift"

    def __init__(self, params, settings: DualEKFSettings | dict | None = None) -> None:
        if settings is None:
            settings = DualEKFSettings.preset("drift_aware")
        elif isinstance(settings, dict):
            settings = DualEKFSettings.from_dict({"drift_aware": True, **settings})
        if isinstance(settings, DualEKFSettings) and not settings.drift_aware:
            settings = dataclasses.replace(settings, drift_aware=True)
        super().__init__(params, settings)
