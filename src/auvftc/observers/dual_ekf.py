"""Dual EKF: joint estimation of the state and the actuator effectiveness gamma
(SPEC §3, thesis Algorithm 2, eq. 4.5–4.7, 4.11; appendix A.2 lines 97–179).

Notation. The thesis calls the estimated parameters ``w``; here they are ``gamma`` (3,),
the effectiveness of the X, Y, N actuators (the applied input is ``Gamma tau``,
``Gamma = diag(gamma)``; estimated directly, not as ``Gamma - I``, SPEC §3). Its
covariance is ``P_gamma`` (thesis P_w), its gain ``K_gamma`` (K^w), the parameter
filter's output matrix ``C_gamma`` (C^w_k) and its innovation noise ``R_gamma``.
``C`` is the measurement (output) matrix of ``y = C x + n`` (thesis C; ``[I6, 0]``):
never the Coriolis matrix C(nu) of the model, which this module does not use (it enters
only through ``dynamics.jacobians`` / ``hessian_x``).

Two coupled EKFs share the innovation ``eps_k = y_k - C x-_k``. Per sample k >= 1,
from (x_{k-1}, P_{k-1}, gamma_{k-1}, P_gamma_{k-1}) and u(k-1):

Parameter filter, time update (random-walk parameters with forgetting, Algorithm 2 with
R^r_k = (1/lambda_w - 1) P_gamma as in the text after it):

    gamma-   = gamma_{k-1}
    P_gamma- = P_gamma_{k-1} / lambda_w                              ("uniform", thesis)
             = P_gamma^1/2 U diag(1 + (1/lambda_w - 1) a_i) U^T P_gamma^T/2
                                                                     ("directional")

  where for "directional" U, mu are the eigenvectors/values of
  ``P_gamma^T/2 C_gamma^T R_gamma^-1 C_gamma P_gamma^1/2`` (the information this sample
  brings, relative to the information stored, per direction) and
  ``a_i = mu_i / (mu_i + excitation_ref)``: only directions that the current input
  excites are forgotten. The eigenvalues of P_gamma- are then clipped to
  [pw_min, pw_max] (the covariance cap).

  "change_triggered": directional forgetting with lambda_w = lambda_slow (1.0: none)
  normally and lambda_fast (0.97) during a fast phase of change_hold_s. A fast phase
  starts at t_0 and whenever the windowed score test on the gamma-filter innovations
  fires (the test is suspended during a fast phase; docs/observers.md derives it):

    s_k = C_gamma^T S_k^-1 eps_k,   J_k = C_gamma^T S_k^-1 C_gamma,
    S_k = C_gamma P_gamma- C_gamma^T + R_gamma  (the innovation covariance),
    Z_k = rho Z_{k-1} + s_k,   V_k = rho^2 V_{k-1} + J_k,   T_k = Z_k^T V_k^+ Z_k,

  (rho = change_rho, Z = V = 0 at the first sample after a fast phase); a detection is
  T_k > change_threshold (chi2(3) 0.999 quantile) from the second sample after a fast
  phase on (so that every detection is a rising edge of ``adapting``). At a detection
  change_reset_sd^2 I is added to P_gamma- of that sample and a fast phase starts.

State filter, time update with the model at gamma- (Algorithm 2):

    A    = df/dx (x_{k-1}, u(k-1), gamma-),  [phi, G_gamma] = ZOH of (A, df/dgamma) over Ts
    x-   = F(x_{k-1}, u(k-1), gamma-),       P- = (phi P phi^T + Q_d) / lambda_x

Sensitivities (eq. 4.5, the real-time-recurrent-learning derivative):

    dx-_k/dgamma = phi dx_{k-1}/dgamma + G_gamma

  with ``G_gamma = zoh(A, df/dgamma, Ts)[1]`` (dF/dgamma of the ZOH-discretised model,
  consistent with F to first order; the thesis code used ``Ts df/dgamma``) —
  ``sensitivity = "zoh"``. With ``sensitivity = "exact"`` phi and G_gamma in this
  recursion are replaced by the exact Jacobians dF/dx, dF/dgamma of the RK4 step
  (forward-mode through its stages); the recurrent derivative then equals the
  finite-difference derivative of the filter.

Measurement updates (both on eps, Algorithm 2):

    Kx = P- C^T (C P- C^T + R)^-1,   x_k = x- + Kx eps,   P_k Joseph form
    C_gamma = C dx-_k/dgamma,
    K_gamma = P_gamma- C_gamma^T (C_gamma P_gamma- C_gamma^T + R_gamma)^-1,
    gamma_k = clip(gamma- + K_gamma eps),   P_gamma_k Joseph form
    R_gamma = Re ("Re", thesis)  or  Re + C P- C^T ("full": the whole innovation
              covariance; settings field ``weight_noise``)

Posterior sensitivity (eq. 4.6–4.7, 4.11), "recurrent":

    dA/dgamma_i   = T(x_{k-1}) . dx_{k-1}/dgamma_i     (eq. 4.11, T = d2f/dx2, the mixed
                                                        d2f/dx dgamma vanishes)
    dphi/dgamma_i = L_expm(Ts A, Ts dA/dgamma_i)       (Frechet derivative of expm)
    dP-/dgamma_i  = [dphi P phi^T + phi dP_{k-1} phi^T + phi P dphi^T + dQ_d] / lambda_x
    dKx/dgamma_i  = (I - Kx C) dP-/dgamma_i C^T S^-1     (eq. 4.7)
    dx_k/dgamma   = (I - Kx C) dx-_k/dgamma + dKx/dgamma eps     (eq. 4.6)
    dP_k/dgamma_i = (I - Kx C) dP-/dgamma_i (I - Kx C)^T

"static" drops dKx/dgamma (``dx_k/dgamma = (I - Kx C) dx-_k/dgamma``).

Drift-aware variant (``drift_aware = true``, beyond the thesis): the state filter's state
is augmented with the NED drift force ``d = [d_cx, d_cy]`` (SPEC §1, eq. 2.19–2.20), a
random walk ``d_dot = omega_d`` with intensity ``drift_q`` [N^2/s]; F is then
``F(x, u, gamma, d_c = [d, 0])``, A gains the columns ``M^-1 J(psi)^T [:, :2]`` and the
tensor T the mixed psi/d terms. C = [I6, 0]. gamma estimation is otherwise unchanged.

Sample 0 (the first call after reset) updates the prior only: the prior does not depend
on gamma, so dx-_0/dgamma = 0 and K_gamma = 0.

Compiled fast path (``kernel = "fast"``, the default): ``reset`` and ``step`` run the
standalone DualEKF core (``standalone/c/dual_ekf_core.c`` with ``sensor_fdi_core.c`` and
the compiled sample ``observers/kernel/dual_ekf_step.c``; :mod:`.kernel`), one ctypes call
per sample that does all of the above and what is around it here -- reject-and-hold, the
change test, sensor FDI and its filter bank, the drift hypothesis with its drift-free
twin (forced detections included), the fault detector and the outputs -- so that the
numerics exist once, in the C the standalone DualEKF FMU runs. The filters' state (``x``,
``P``, ``gamma``, ``P_gamma``, ``dx_dgamma``, ``dP_dgamma``, ``change_Z``, ``change_V``,
``change_stat``, ``fast_end``, ``adapting``, ``fault_detected``, ``detection_time``,
``drift_llr``, ...; ``alt`` for the twin) is then read from the core (the arrays also
written into it); it equals the numpy code below to 1e-9 relative on the E4.2 and E5
streams (tests/test_standalone_dual_ekf.py, tests/test_fast_observer_plant.py).
``kernel = "reference"`` is the numpy code, kept as the oracle. Where the two differ
(dual_ekf_core.h): a sample whose block matrix exponential has 1-norm above 64 (the numpy
code takes scipy's expm; never at Ts = 0.2 s with the bundled models) is a numerical
failure on the fast path (estimate held, the status says so); settings the core refuses
(a sensor FDI window beyond 256 samples, an aiding rate-test window beyond 512, a
duration of 2^53 samples) run the numpy code, ``kernel_note`` saying why; without a C compiler the fast path falls back to the numpy
code with a :class:`~auvftc.clib.KernelFallbackWarning`. ``kernel`` / ``kernel_note`` say
which path runs and why.
"""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from ..clib import warn_fallback
from ..model.dynamics import F, f, hessian_x, jacobians
from ..errors import NumericalError
from .aiding import AidingFilter
from .base import (STATUS_OK, Observer, ObserverOutput, expm_small, gain, joseph_update,
                   symmetrize)
from .fdi import FaultDetector
from .kernel import dual_ekf_core, unpack_outputs
from .kernel.core import STATE_ARRAYS, STATE_SCALARS
from .sensor_bank import bank_for
from .sensor_fdi import SensorFDI, loss_statistic, scaled_noise, score_statistic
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
    """Dual EKF (Algorithm 2) with the options of DualEKFSettings.

    Internal state (read by tests; the outputs are ``ObserverOutput``): ``x`` (n,),
    ``P`` (n, n) the state filter's estimate and covariance; ``gamma`` (3,), ``P_gamma``
    (3, 3) the parameter filter's; ``dx_dgamma`` (n, 3) = d x_k / d gamma and
    ``dP_dgamma`` (3, n, n) = d P_k / d gamma_i the posterior sensitivities.
    """

    settings_type = DualEKFSettings
    kind = "dual_ekf"

    def _setup(self) -> None:
        st, p = self.settings, self.params
        self.aug = bool(st.drift_aware)
        # the aiding sensors (observers.aiding): the gyro heading's bias is the last state
        self.bias = bool(st.aiding.enabled)
        n = (8 if self.aug else 6) + (1 if self.bias else 0)
        self.n = n
        # C: the measurement (output) matrix of y = C x + n, C = [I6, 0] (SPEC §1,
        # Algorithm 2) -- not the Coriolis matrix C(nu) (dynamics.coriolis).
        self.C = np.zeros((6, n))
        self.C[:, :6] = np.eye(6)
        self.I_n = np.eye(n)
        Qc = np.zeros((n, n))
        Qc[:6, :6] = st.Q
        if self.aug:
            Qc[6:8, 6:8] = st.drift_q * np.eye(2)
        if self.bias:
            Qc[n - 1, n - 1] = st.aiding.heading2_rw ** 2
        self.Qc = Qc
        self.R = np.array(st.R)
        self.Re = np.array(st.Re)
        self.Minv = np.array(p.M_inv)
        self.recurrent = st.derivative == "recurrent"
        self.exact = st.sensitivity == "exact"
        self.detector = FaultDetector(st.fdi, self.Ts)
        # sensor FDI (SPEC §12): None when off (the filter is then unchanged)
        self.sensor = SensorFDI(st.sensor_fdi, self.Ts) if st.sensor_fdi.enabled else None
        self.bank = bank_for(self.sensor, self.C, self.R, st.wrap_heading, st.change_rho)
        # the aiding sensors (observers.aiding): None when off (the filter is unchanged)
        self.aiding = (AidingFilter(st.aiding, self.Qc, float(self.R[2, 2]),
                                    float(self.R[5, 5]), self.Ts, st.wrap_heading,
                                    bias_index=n - 1) if self.bias else None)
        self.change = st.forgetting == "change_triggered"
        # samples of a fast phase (change-triggered forgetting); the phase after a
        # detection lasts at least one sample, so that it always shows in ``adapting``
        self.hold = int(round(st.change_hold_s / self.Ts))
        self._Z = np.zeros((n + 3, n + 3))  # augmented matrix for the ZOH of (A, Bg)
        self._Zb = np.zeros((4 * n + 3, 4 * n + 3))  # block matrix, recurrent variant
        #: the path that runs ("fast" or "reference") and why (module docstring)
        self.kernel, self.kernel_note = "reference", f"kernel = {st.kernel!r}"
        #: the C core of the fast path (kernel.core.DualEKFCore; None: the numpy code)
        self._core = None
        if st.kernel == "fast":
            self._core, why, available = dual_ekf_core(p, st)
            if self._core is not None:
                self.kernel, self.kernel_note = "fast", why
            elif available:                    # a documented setting the core refuses
                self.kernel_note = f"reference path: {why}"
            else:
                warn_fallback("dual EKF sample", why)
                self.kernel_note = f"fast kernel unavailable: {why}"
        # the drift hypothesis (drift_select): the same filter without the drift states,
        # weighed against this one by the log-likelihood of the innovations
        self.want_logdet = bool(st.drift_select)
        self.drift_min_samples = max(int(round(st.drift_select_min_s / self.Ts)), 1)
        self.alt = None
        #: take a detection this sample whatever the test says (set by the drift-aware
        #: filter on its drift-free one, see _compute)
        self.forced_change = False
        if st.drift_select:
            alt_st = dataclasses.replace(st, drift_aware=False, drift_select=False)
            if self._core is not None:                 # the core runs the twin too
                self.alt = _CoreTwin(self, alt_st)
            else:
                self.alt = DualEKF(p, dataclasses.replace(alt_st, kernel="reference"))
                self.alt.want_logdet = True

    def _reset_state(self) -> None:
        st, n = self.settings, self.n
        x = np.zeros(n)
        x[:6] = st.x0
        P = np.zeros((n, n))
        P[:6, :6] = st.P0
        if self.aug:
            x[6:8] = st.drift0
            P[6:8, 6:8] = st.drift_P0 * np.eye(2)
        if self.bias:                       # the gyro heading's bias: prior N(0, sd0^2)
            P[n - 1, n - 1] = st.aiding.heading2_bias_sd0 ** 2
        self.x, self.P = x, P
        self.gamma = np.array(st.gamma0, dtype=float)
        self.P_gamma = np.array(st.Pw0, dtype=float)
        self.dx_dgamma = np.zeros((n, 3))        # d x_k / d gamma (posterior sensitivity)
        self.dP_dgamma = np.zeros((3, n, n))     # d P_k / d gamma_i (recurrent variant only)
        self.detector.reset()
        self.sensor_state = self.sensor.initial() if self.sensor is not None else None
        self.bank_state = self.bank.initial(x, P) if self.bank is not None else None
        self.aiding_state = self.aiding.initial() if self.aiding is not None else None
        self.fault_detected = (False, False, False)
        self.detection_time = (-1.0, -1.0, -1.0)
        # change-triggered forgetting: the score test's window sums, the first sample
        # after the current fast phase (the initial one: samples 0 .. hold-1)
        self.change_Z = np.zeros(3)
        self.change_V = np.zeros((3, 3))
        self.change_stat = 0.0
        self.fast_end = self.hold if self.change else 0
        self.adapting = self.change and self.hold > 0
        # drift hypothesis: windowed log-likelihood ratio (drift-aware minus drift-free)
        # and which filter's estimate is output (the drift-aware one until the data say)
        self.drift_llr = 0.0
        self.drift_evidence = 0                  # samples since the last fast phase
        self.drift_selected = self.aug
        if self.alt is not None:
            self.alt.reset()

    # -- the fast path: the C core (kernel "fast"; module docstring) -------------------
    def __getattr__(self, name: str):
        # reached only for an attribute that is not set: on the fast path the filters'
        # state lives in the core (kernel.core.DualEKFCore.state) and is read from there
        core = self.__dict__.get("_core")
        if core is None or name not in _CORE_STATE:
            raise AttributeError(f"{type(self).__name__!r} object has no attribute "
                                 f"{name!r}")
        return core.state(0)[name]

    def __setattr__(self, name: str, value) -> None:
        core = self.__dict__.get("_core")
        if core is not None and name in _CORE_STATE:
            core.set_state(0, name, value)     # the arrays; the rest is read-only
        else:
            object.__setattr__(self, name, value)

    def reset(self) -> None:
        """Back to the prior at t_0 (Observer.reset; on the fast path the core's)."""
        if self._core is None:
            super().reset()
            return
        self._core.reset()
        self.k = 0
        self.status = STATUS_OK
        self.last = _core_output(self._core.outputs()[0], STATUS_OK, 0.0)

    def step(self, y, u, aid=None) -> ObserverOutput:
        """One sample (Observer.step): y (6,) at t_k, u (3,) = u(k-1), aid the aiding
        sensors' sample (None: no aiding data this sample). On the fast path one call of
        the C core computes it all, reject-and-hold and the aiding fusion included."""
        if self._core is None:
            return super().step(y, u, aid)
        t_start = time.perf_counter()
        y = self._vector(y, 6, "y")
        u = self._vector(u, 3, "u")
        aid = self._aiding_sample(aid)          # None too with the fusion off
        o, message = self._core.step(y, u, aid)
        self.k = int(o[46]) + 1
        self.status = message if o[17] else STATUS_OK
        out = _core_output(o, self.status, time.perf_counter() - t_start)
        self.last = out
        return out

    # -- model pieces -----------------------------------------------------------------
    def _d_c(self, x: np.ndarray) -> np.ndarray:
        return np.array([x[6], x[7], 0.0]) if self.aug else np.zeros(3)

    def _jacobian(self, x: np.ndarray, u: np.ndarray, gamma: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray]:
        """Continuous A = df/dx (n, n) and Bg = df/dgamma (n, 3) of the (augmented) model."""
        n = self.n
        A6, _B, Bg6 = jacobians(self.params, x[:6], u, gamma, self._d_c(x))
        if n == 6:
            return A6, Bg6
        A = np.zeros((n, n))                   # drift and bias states: random walks
        A[:6, :6] = A6
        if self.aug:
            c, s = math.cos(x[2]), math.sin(x[2])
            A[3:6, 6:8] = self.Minv @ np.array([[c, s], [-s, c], [0.0, 0.0]])
        Bg = np.zeros((n, 3))
        Bg[:6] = Bg6
        return A, Bg

    def _f(self, x: np.ndarray, u: np.ndarray, gamma: np.ndarray) -> np.ndarray:
        out = np.zeros(self.n)
        out[:6] = f(self.params, x[:6], u, gamma, self._d_c(x))
        return out

    def _flow_jacobians(self, x: np.ndarray, u: np.ndarray, gamma: np.ndarray
                        ) -> tuple[np.ndarray, np.ndarray]:
        """Exact (dF/dx (n, n), dF/dgamma (n, 3)) of the discrete model F (RK4 or Euler
        with ``substeps``), by forward-mode differentiation through its stages."""
        st, n = self.settings, self.n
        h = self.Ts / st.substeps
        X = np.array(x, dtype=float)
        S_x, S_gamma = np.eye(n), np.zeros((n, 3))
        for _ in range(st.substeps):
            if st.method == "euler":
                A, Bg = self._jacobian(X, u, gamma)
                k1 = self._f(X, u, gamma)
                S_x, S_gamma = S_x + h * (A @ S_x), S_gamma + h * (A @ S_gamma + Bg)
                X = X + h * k1
                continue
            ks, dxs, dgs = [], [], []
            Xi, S_xi, S_gammai = X, S_x, S_gamma
            for c in (0.5, 0.5, 1.0, None):
                A, Bg = self._jacobian(Xi, u, gamma)
                ki = self._f(Xi, u, gamma)
                dxi, dgi = A @ S_xi, A @ S_gammai + Bg
                ks.append(ki)
                dxs.append(dxi)
                dgs.append(dgi)
                if c is not None:
                    Xi, S_xi, S_gammai = (X + c * h * ki, S_x + c * h * dxi,
                                          S_gamma + c * h * dgi)
            X = X + h / 6.0 * (ks[0] + 2 * ks[1] + 2 * ks[2] + ks[3])
            S_x = S_x + h / 6.0 * (dxs[0] + 2 * dxs[1] + 2 * dxs[2] + dxs[3])
            S_gamma = S_gamma + h / 6.0 * (dgs[0] + 2 * dgs[1] + 2 * dgs[2] + dgs[3])
        return S_x, S_gamma

    def _hessian(self, x: np.ndarray) -> np.ndarray:
        """T[i, j, l] = d2 f_i / dx_j dx_l (n, n, n) of the (augmented) model (eq. 4.11)."""
        T6 = hessian_x(self.params, x[:6], self._d_c(x))
        if self.n == 6:
            return T6
        n = self.n
        T = np.zeros((n, n, n))
        T[:6, :6, :6] = T6
        if not self.aug:
            return T
        c, s = math.cos(x[2]), math.sin(x[2])
        mixed = self.Minv @ np.array([[-s, c], [-c, -s], [0.0, 0.0]])  # d2f/dpsi dd
        T[3:6, 2, 6:8] = mixed
        T[3:6, 6:8, 2] = mixed
        return T

    # -- state filter, time update (Algorithm 2; eq. 4.5, 4.11) ------------------------
    def _discretize(self, x: np.ndarray, u: np.ndarray, gamma_pred: np.ndarray
                    ) -> tuple[np.ndarray, np.ndarray, tuple | None]:
        """(phi, G_gamma, dphi): ZOH of (A, df/dgamma) at (x_{k-1}, u(k-1), gamma-), and for
        the recurrent derivative the three dphi/dgamma_i (eq. 4.11 through phi; else None).

        SPEC §3: phi = expm(Ts A). One block exponential
        expm([[Ts A, Ts dA_1, Ts dA_2, Ts dA_3, Ts Bg], [0, Ts A, ...], ..., [0, ..., 0]])
        has [phi, dphi_1, dphi_2, dphi_3, G_gamma] as its first block row, with
        dA_i = T . dx_{k-1}/dgamma_i (eq. 4.11) and dphi_i = L_expm(Ts A, Ts dA_i).
        """
        Ts, n = self.Ts, self.n
        A, Bg = self._jacobian(x, u, gamma_pred)
        At = A * Ts
        if not self.recurrent:
            Z = self._Z
            Z[:n, :n] = At
            Z[:n, n:] = Bg * Ts
            E = expm_small(Z)
            return E[:n, :n], E[:n, n:], None
        T = self._hessian(x)
        dA = (T.reshape(n * n, n) @ self.dx_dgamma).reshape(n, n, 3)  # T . dx/dgamma
        Zb = self._Zb
        for j in range(4):
            Zb[j * n:(j + 1) * n, j * n:(j + 1) * n] = At
        for i in range(3):
            Zb[:n, (i + 1) * n:(i + 2) * n] = dA[:, :, i] * Ts
        Zb[:n, 4 * n:] = Bg * Ts
        Eb = expm_small(Zb)
        dphi = tuple(Eb[:n, (i + 1) * n:(i + 2) * n] for i in range(3))
        return Eb[:n, :n], Eb[:n, 4 * n:], dphi

    def _predict_state(self, u: np.ndarray, gamma_pred: np.ndarray, phi: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray]:
        """(x-, P-): x- = F(x_{k-1}, u(k-1), gamma-), Q_d = (phi Q_c phi^T + Q_c) Ts/2,
        P- = (phi P phi^T + Q_d) / lambda_x (Algorithm 2 state time update, eq. 4.3a;
        SPEC §3). The drift states of the augmented variant are a random walk."""
        P_pred = symmetrize(phi @ self.P @ phi.T + self._Qd(phi)) * (1.0 / self.settings.lambda_x)
        return self._predict_x(self.x, u, gamma_pred), P_pred

    def _Qd(self, phi: np.ndarray) -> np.ndarray:
        """Q_d = (phi Q_c phi^T + Q_c) Ts/2 (n, n), the discrete state noise (SPEC §3)."""
        return (phi @ self.Qc @ phi.T + self.Qc) * (0.5 * self.Ts)

    def _predict_x(self, x: np.ndarray, u: np.ndarray, gamma_pred: np.ndarray) -> np.ndarray:
        """x- = F(x, u, gamma-) (n,): the discrete model (RK4 or Euler, ``substeps``); the
        drift states of the augmented variant are a random walk."""
        st = self.settings
        x_pred = np.empty(self.n)
        x_pred[:6] = F(self.params, x[:6], u, self.Ts, gamma=gamma_pred, d_c=self._d_c(x),
                       substeps=st.substeps, method=st.method)
        x_pred[6:] = x[6:]                     # drift and bias states: random walks
        return x_pred

    def _predict_sensitivity(self, u: np.ndarray, gamma_pred: np.ndarray, phi: np.ndarray,
                             G_gamma: np.ndarray) -> np.ndarray:
        """dx-_k/dgamma = dF/dx dx_{k-1}/dgamma + dF/dgamma (eq. 4.5; SPEC §3), with
        (phi, G_gamma) ("zoh") or the exact Jacobians of the RK4 step ("exact")."""
        if self.exact:
            Jx, J_gamma = self._flow_jacobians(self.x, u, gamma_pred)
            return Jx @ self.dx_dgamma + J_gamma
        return phi @ self.dx_dgamma + G_gamma

    def _predict_covariance_sensitivity(self, phi: np.ndarray, dphi: tuple) -> np.ndarray:
        """dP-/dgamma_i = [dphi P phi^T + phi dP_{k-1} phi^T + phi P dphi^T + dQ_d]
        / lambda_x (3, n, n), the derivative of the state time update that eq. 4.7 needs
        (dphi from eq. 4.11; SPEC §3, recurrent derivative)."""
        Ts, n = self.Ts, self.n
        inv_lx = 1.0 / self.settings.lambda_x
        dP_pred_dgamma = np.empty((3, n, n))
        PphiT = self.P @ phi.T
        QphiT = self.Qc @ phi.T
        for i in range(3):
            a = dphi[i] @ PphiT
            q = dphi[i] @ QphiT
            dP_pred_dgamma[i] = (a + a.T + phi @ self.dP_dgamma[i] @ phi.T
                                 + (q + q.T) * (0.5 * Ts)) * inv_lx
        return dP_pred_dgamma

    # -- measurement updates (Algorithm 2) ---------------------------------------------
    def _update_state(self, x_pred: np.ndarray, P_pred: np.ndarray, eps: np.ndarray,
                      R: np.ndarray | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """State filter measurement update (Algorithm 2; SPEC §3, Joseph form):
        Kx = P- C^T S^-1, S = C P- C^T + R, x_k = x- + Kx eps. Returns
        (x_k, P_k, Kx, S, S^-1)."""
        R = self.R if R is None else R      # R with excluded sensors scaled (SPEC §12)
        Kx, Sx, Sx_inv = gain(P_pred, self.C, R)
        x_new = x_pred + Kx @ eps
        P_new = joseph_update(P_pred, Kx, self.C, R)
        return x_new, P_new, Kx, Sx, Sx_inv

    def _parameter_noise(self, Sx: np.ndarray, R: np.ndarray | None = None,
                         Re: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(R_gamma, R_gamma^-1): the parameter filter's innovation noise, Re (the thesis's
        R^e, Algorithm 2) or Re + C P- C^T ("full"); SPEC §3."""
        st = self.settings
        R = self.R if R is None else R      # both scaled for excluded sensors (SPEC §12)
        Re = self.Re if Re is None else Re
        R_gamma = symmetrize(Re + (Sx - R if st.weight_noise == "full" else 0.0))
        try:
            L_inv = np.linalg.inv(np.linalg.cholesky(R_gamma))
        except np.linalg.LinAlgError as exc:  # pragma: no cover - PD by construction
            raise NumericalError(f"weight innovation noise not positive definite: {exc}")
        return R_gamma, L_inv.T @ L_inv

    def _forget(self, P_gamma: np.ndarray, C_gamma: np.ndarray, R_gamma_inv: np.ndarray,
                lam: float | None = None) -> np.ndarray:
        """Parameter filter time update P_gamma- (forgetting; Algorithm 2 with
        R^r = (1/lambda_w - 1) P_gamma, SPEC §3): "uniform" P_gamma / lambda_w, or
        "directional" (module docstring; also "change_triggered", with ``lam`` the
        factor of the current phase); eigenvalues then clipped to [pw_min, pw_max]."""
        st = self.settings
        lam = st.lambda_w if lam is None else lam
        if lam < 1.0:
            if st.forgetting == "uniform":
                P_gamma = P_gamma / lam
            else:
                ev, V = np.linalg.eigh(symmetrize(P_gamma))       # P_gamma = L L'
                L = V * np.sqrt(np.maximum(ev, st.pw_min))
                G = C_gamma @ L                                # (6, 3)
                Mx = G.T @ R_gamma_inv @ G
                mu, U = np.linalg.eigh(symmetrize(Mx))
                mu = np.maximum(mu, 0.0)
                a = mu / (mu + st.excitation_ref)
                LU = L @ U
                P_gamma = (LU * (1.0 + (1.0 / lam - 1.0) * a)) @ LU.T
        return _clip_eig(P_gamma, st.pw_min, st.pw_max)

    def _forgetting_factor(self) -> float | None:
        """lambda_w of this sample: lambda_fast in a fast phase, else lambda_slow
        ("change_triggered"); None (the settings' lambda_w) for the other modes."""
        if not self.change:
            return None
        st = self.settings
        return st.lambda_fast if self.k < self.fast_end else st.lambda_slow

    #: T = Z^T V^+ Z of the change test (the same statistic as the sensor tests' actuator
    #: hypothesis, sensor_fdi.score_statistic)
    _score_statistic = staticmethod(score_statistic)

    def _change_test(self, P_gamma_pred: np.ndarray, C_gamma: np.ndarray,
                     R_gamma: np.ndarray, eps: np.ndarray, explained: bool = False,
                     restart: bool = False) -> tuple[np.ndarray, dict]:
        """The windowed score test of change-triggered forgetting (module docstring,
        docs/observers.md): (P_gamma- with the reset added on a detection, the new test
        state). Suspended (Z = V = 0, T = 0) during a fast phase. ``explained``: the
        sensor filter bank isolates one sensor (SPEC §12, SensorFDI.bank_candidate), which
        explains the innovations: no detection is taken this sample. ``restart``: a
        sensor was excluded this sample, so the window sums (which hold the innovations
        of the filter that still used it) restart from zero. With ``change_direction =
        "loss"`` the statistic is the one-sided T_loss of a loss of effectiveness
        (sensor_fdi.loss_statistic) against ``change_loss_threshold``; ``change_stat`` is
        the statistic in use."""
        st, k, fast_end = self.settings, self.k, self.fast_end
        if k < fast_end:
            return P_gamma_pred, {"change_Z": np.zeros(3), "change_V": np.zeros((3, 3)),
                                  "change_stat": 0.0, "adapting": True}
        _K, _S, S_inv = gain(P_gamma_pred, C_gamma, R_gamma)
        CtS_inv = C_gamma.T @ S_inv
        rho = st.change_rho
        Z_prev, V_prev = (0.0, 0.0) if restart else (self.change_Z, self.change_V)
        Z = rho * Z_prev + CtS_inv @ eps                             # score s_k
        V = symmetrize(rho * rho * V_prev + CtS_inv @ C_gamma)       # information J_k
        if st.change_direction == "loss":
            T, threshold = loss_statistic(Z, V), st.change_loss_threshold
        else:
            T, threshold = self._score_statistic(Z, V), st.change_threshold
        detected = k > fast_end and T > threshold and not explained
        if detected or self.forced_change:       # forced: the drift hypothesis (_compute)
            P_gamma_pred = _clip_eig(P_gamma_pred + st.change_reset_sd ** 2 * np.eye(3),
                                     st.pw_min, st.pw_max)
            fast_end = k + max(self.hold, 1)
            Z, V = np.zeros(3), np.zeros((3, 3))
        return P_gamma_pred, {"change_Z": Z, "change_V": V, "change_stat": T,
                              "fast_end": fast_end, "adapting": k < fast_end}

    def _sensor_step(self, y: np.ndarray, u: np.ndarray, gamma_pred: np.ndarray,
                     phi: np.ndarray | None, x_pred: np.ndarray, P_pred: np.ndarray,
                     eps: np.ndarray, C_dx: np.ndarray, fuse=None) -> tuple:
        """The sensor tests and, with ``isolation = "bank"``, the one-channel-out filters
        (SPEC §12; sensor_fdi, sensor_bank): returns (x-, P-, eps, R, Re, new values,
        explained, restart). A newly excluded channel hands its filter's prediction to
        this sample's update (SensorBank.hand_over); ``explained`` (the bank isolates a
        sensor, or a sensor test fires this sample) and ``restart`` (a channel was
        excluded this sample) are for the change test (_change_test). ``fuse(x, P) ->
        (x, P)``: the aiding sensors' fusion, applied in every filter of the bank too."""
        sensor, st = self.sensor, self.settings
        # the innovation variances with the actuator estimate's uncertainty (large after
        # a change detection, when the innovations are the actuator fault's)
        S_diag = (np.diag(P_pred)[:6] + np.diag(self.R)
                  + np.einsum("ij,jk,ik->i", C_dx, self.P_gamma, C_dx))
        excluded = sensor.flags(self.sensor_state)[1]       # out of the update
        values, G, actuator_ok, explained, res = {}, None, None, False, None
        adapting = self.change and self.k < self.fast_end
        if self.bank is not None:
            bank_state = self.bank_state
            if self.change and self.k <= self.fast_end:   # the actuator score restarts
                bank_state = self.bank.reset_scores(bank_state)   # as the main filter's
            predict = None
            if phi is not None:
                Qd, inv_lx = self._Qd(phi), 1.0 / st.lambda_x

                def predict(x, P):
                    return (self._predict_x(x, u, gamma_pred),
                            symmetrize(phi @ P @ phi.T + Qd) * inv_lx)
            res = self.bank.step(bank_state, y, predict, excluded,
                                 sensor.gated(eps, S_diag, adapting),
                                 C_dx if self.change else None, post_update=fuse)
            values["bank_state"] = res.state
            G = res.G
            if self.change:
                actuator_ok = res.T < st.change_threshold
                # a sensor the bank isolates explains a change (_change_test)
                explained = sensor.bank_candidate(G, actuator_ok, excluded) >= 0
        # the main filter's own change statistic (last sample's) significant: an
        # actuator loss moves a velocity innovation at once and the positions only
        # later, and until they show it a sensor on that velocity explains the data as
        # well; the sensor tests an actuator fault can trigger wait (SensorFDI.step)
        actuator_alarm = self.change and self.change_stat >= st.change_threshold
        dec = sensor.step(self.sensor_state, y, eps, S_diag, self.k * self.Ts, C_dx,
                          G, actuator_ok, adapting, actuator_alarm)
        values["sensor_state"] = dec.state
        eps = dec.eps
        restart = bool(np.any(dec.excluded & ~excluded))
        # a sample on which a sensor test fires is explained by that sensor
        explained = explained or bool(np.any(dec.alarms))
        if res is not None:
            x_pred, P_pred, eps, values["bank_state"] = self.bank.hand_over(
                res, dec.excluded & ~excluded, dec.undated, x_pred, P_pred, eps, y,
                dec.R_scale)
        return (x_pred, P_pred, eps, scaled_noise(self.R, dec.R_scale),
                scaled_noise(self.Re, dec.R_scale), values, explained, restart)

    def _update_parameters(self, gamma_pred: np.ndarray, P_gamma_pred: np.ndarray,
                           C_gamma: np.ndarray, R_gamma: np.ndarray, eps: np.ndarray
                           ) -> tuple[np.ndarray, np.ndarray]:
        """Parameter filter measurement update (Algorithm 2; SPEC §3):
        K_gamma = P_gamma- C_gamma^T (C_gamma P_gamma- C_gamma^T + R_gamma)^-1,
        gamma_k = clip(gamma- + K_gamma eps, gamma_min, gamma_max), P_gamma_k Joseph form
        with its eigenvalues clipped to [pw_min, pw_max]."""
        st = self.settings
        K_gamma, _S_gamma, _ = gain(P_gamma_pred, C_gamma, R_gamma)
        gamma_new = np.clip(gamma_pred + K_gamma @ eps, st.gamma_min, st.gamma_max)
        P_gamma_new = _clip_eig(joseph_update(P_gamma_pred, K_gamma, C_gamma, R_gamma),
                                st.pw_min, st.pw_max)
        return gamma_new, P_gamma_new

    def _posterior_sensitivity(self, Kx: np.ndarray, Sx_inv: np.ndarray, eps: np.ndarray,
                               dx_pred_dgamma: np.ndarray, dP_pred_dgamma: np.ndarray | None,
                               first: bool) -> tuple[np.ndarray, np.ndarray]:
        """(dx_k/dgamma, dP_k/dgamma): "recurrent" dx_k/dgamma = (I - Kx C) dx-_k/dgamma
        + dKx/dgamma eps (eq. 4.6) with dKx/dgamma_i = (I - Kx C) dP-/dgamma_i C^T S^-1
        (eq. 4.7), dP_k/dgamma_i = (I - Kx C) dP-/dgamma_i (I - Kx C)^T; "static" drops
        dKx/dgamma (SPEC §3)."""
        IKC = self.I_n - Kx @ self.C
        dx_dgamma = IKC @ dx_pred_dgamma
        if not (self.recurrent and not first):
            return dx_dgamma, self.dP_dgamma
        Sx_inv_eps = Sx_inv @ eps
        dP_dgamma = np.empty((3, self.n, self.n))
        for i in range(3):
            IKC_dP = IKC @ dP_pred_dgamma[i]
            dx_dgamma[:, i] += IKC_dP @ (self.C.T @ Sx_inv_eps)      # dKx/dgamma_i eps, eq. 4.7
            dP_dgamma[i] = symmetrize(IKC_dP @ IKC.T)
        return dx_dgamma, dP_dgamma

    # -- one sample -------------------------------------------------------------------
    def _compute(self, y: np.ndarray, u: np.ndarray, first: bool, aid=None) -> dict:
        """One sample (no side effects): Algorithm 2 (:meth:`_compute_filter`) and, with
        ``drift_select``, the drift-free filter's sample and the drift hypothesis:

            l = -(eps^T S^-1 eps + ln det S) / 2      (each filter's innovation, S = C P- C^T + R)
            L_k = rho L_{k-1} + l_drift - l_free      (held in the drift-aware filter's fast phases)
            drift-aware output once L_k > h, drift-free once L_k < -h (h the threshold),
            decided only after drift_select_min_s without a fast phase

        A detection of the drift-aware filter's change test is one of the drift-free
        filter's too (its P_gamma reset and fast phase) unless that one is adapting.

        (rho = drift_select_rho, h = drift_select_threshold; docs/observers.md "Drift
        hypothesis")."""
        values = self._compute_filter(y, u, first, aid)
        if self.alt is None:
            return values
        st, alt = self.settings, self.alt
        alt.k = self.k
        # a change the drift-aware filter detects starts a fast phase in the drift-free
        # one too (unless it is adapting already): the hypotheses differ in the drift,
        # not in whether gamma changed (alone, the drift-free filter missed the
        # re-detection after a fault inside the initial fast phase and froze an error).
        # Not the other way: under drift the drift-free filter's own detections are the
        # drift's.
        alt.forced_change = (values.get("fast_end", self.fast_end) > self.fast_end
                             and self.k >= alt.fast_end)
        try:
            alt_values = alt._compute_filter(y, u, first, aid)
        finally:
            alt.forced_change = False
        # held during the drift-aware filter's fast phases: after an actuator fault its
        # drift states absorb part of the transient; the drift-free filter's own fast
        # phases count (a drift it cannot explain keeps triggering them)
        held = first or values.get("adapting", False)
        llr, evidence = self.drift_llr, 0
        if not held:
            l_drift = -0.5 * (values["innovation_norm"] ** 2 + values["innovation_logdet"])
            l_free = -0.5 * (alt_values["innovation_norm"] ** 2 + alt_values["innovation_logdet"])
            llr = st.drift_select_rho * llr + (l_drift - l_free)
            evidence = self.drift_evidence + 1
        # a decision needs drift_select_min_s of samples since the last fast phase: the
        # first ones after it carry the transient the phase was for
        h, selected = st.drift_select_threshold, self.drift_selected
        if evidence >= self.drift_min_samples:
            selected = True if llr > h else (False if llr < -h else selected)
        return {**values, "alt_values": alt_values, "drift_llr": llr,
                "drift_evidence": evidence, "drift_selected": selected}

    def _check_finite(self, values: dict) -> None:
        if "alt_values" not in values:                 # the usual sample: nothing to split
            super()._check_finite(values)
            return
        super()._check_finite({k: v for k, v in values.items() if k != "alt_values"})
        self.alt._check_finite(values["alt_values"])

    def _compute_filter(self, y: np.ndarray, u: np.ndarray, first: bool, aid=None) -> dict:
        """One sample of Algorithm 2 (SPEC §3), no side effects: time updates, the shared
        innovation eps = y - C x-, measurement updates of both filters, sensitivities;
        with ``aid``, the aiding sensors fused into the state filter after its update
        (observers.aiding; the parameter filter and the sensitivities use the six
        channels' innovations only: the fix carries ~180x less information per second
        than the position channels, docs/sensor_faults.md §4)."""
        gamma_pred = self.gamma                        # parameter time update: gamma- = gamma
        if first:                                      # sample 0: update of the prior only
            x_pred, P_pred = self.x, self.P
            dx_pred_dgamma = np.zeros((self.n, 3))
            dP_pred_dgamma = None
        else:
            phi, G_gamma, dphi = self._discretize(self.x, u, gamma_pred)
            x_pred, P_pred = self._predict_state(u, gamma_pred, phi)
            dx_pred_dgamma = self._predict_sensitivity(u, gamma_pred, phi, G_gamma)
            dP_pred_dgamma = (self._predict_covariance_sensitivity(phi, dphi)
                              if self.recurrent else None)
        eps = self._innovation(y, self.C @ x_pred)
        R = Re = None
        sensor, explained, restart = {}, False, False
        t = self.k * self.Ts
        fuse = None
        if self.aiding is not None and aid is not None:
            def fuse(x, P):
                return self.aiding.fuse(x, P, aid, t, self.aiding_state)[:2]
        if self.sensor is not None:        # flagged sensors out of both updates (SPEC §12)
            x_pred, P_pred, eps, R, Re, sensor, explained, restart = self._sensor_step(
                y, u, gamma_pred, None if first else phi, x_pred, P_pred, eps,
                self.C @ dx_pred_dgamma, fuse)
        # a channel out of this update (flagged, gated or excluded by the sensor FDI) is
        # out of the compass-gyro disagreement (the compass) and of the gyro's rate test
        # (the yaw rate)
        out_of_update = (np.zeros(6, dtype=bool) if R is None
                         else np.diag(R) > np.diag(self.R))
        x_new, P_new, Kx, Sx, Sx_inv = self._update_state(x_pred, P_pred, eps, R)
        if fuse is not None:
            x_new, P_new, d2 = self.aiding.fuse(x_new, P_new, aid, t, self.aiding_state)
            sensor["aiding_state"] = self.aiding.advance(
                self.aiding_state, aid, t, float(y[2]), float(y[5]), not out_of_update[2],
                not out_of_update[5], d2, x_new, P_new)
            P_new = self.aiding.on_new_flags(self.aiding_state, sensor["aiding_state"], P_new)
        C_gamma = self.C @ dx_pred_dgamma              # Algorithm 2: C^w_k = C dx-_k/dgamma
        R_gamma, R_gamma_inv = self._parameter_noise(Sx, R, Re)
        P_gamma_pred = (self.P_gamma if first
                        else self._forget(self.P_gamma, C_gamma, R_gamma_inv,
                                          self._forgetting_factor()))
        change = {}
        if self.change:
            if fuse is not None and self.aiding.newly_flagged(self.aiding_state, t - self.Ts):
                restart = True        # the windows hold the innovations of the gyro's drift
            if fuse is not None and not explained and not out_of_update[2]:
                # the compass, in this update, disagrees with the gyro heading: a heading
                # sensor explains the innovations (observers.aiding.AidingFilter.disagreeing)
                explained = self.aiding.disagreeing(self.aiding_state, aid, float(y[2]))
            P_gamma_pred, change = self._change_test(P_gamma_pred, C_gamma, R_gamma, eps,
                                                     explained, restart)
        gamma_new, P_gamma_new = self._update_parameters(gamma_pred, P_gamma_pred, C_gamma,
                                                         R_gamma, eps)
        dx_dgamma, dP_dgamma = self._posterior_sensitivity(Kx, Sx_inv, eps, dx_pred_dgamma,
                                                           dP_pred_dgamma, first)
        out = {"x": x_new, "P": P_new, "gamma": gamma_new, "P_gamma": P_gamma_new,
               "dx_dgamma": dx_dgamma, "dP_dgamma": dP_dgamma,
               "innovation_norm": self._mahalanobis(eps, Sx_inv), **change, **sensor}
        if self.want_logdet:                           # the drift hypothesis's likelihood
            out["innovation_logdet"] = float(np.linalg.slogdet(Sx)[1])
        return out

    def _commit(self, values: dict) -> None:
        alt_values = values.pop("alt_values", None)
        super()._commit(values)
        self.fault_detected, self.detection_time = self.detector.step(
            self.k * self.Ts, self.gamma, np.diag(self.P_gamma))
        if alt_values is not None:
            self.alt._commit(alt_values)

    def _output_fields(self) -> dict:
        def ro(a):
            a = np.array(a, dtype=float)
            a.setflags(write=False)
            return a
        if self.alt is not None and not self.drift_selected:
            return self.alt._output_fields()           # its drift_selected is False
        # output names are a contract (ObserverOutput, fmi/units.py): Pw_diag = diag(P_gamma)
        sensor = self.sensor.outputs(self.sensor_state) if self.sensor is not None else {}
        if self.aiding is not None:
            sensor.update(self.aiding.outputs(self.aiding_state))
        return {**sensor, "x_hat": ro(self.x[:6]), "gamma_hat": ro(self.gamma),
                "P_diag": ro(np.diag(self.P)[:6]), "Pw_diag": ro(np.diag(self.P_gamma)),
                "fault_detected": tuple(self.fault_detected),
                "detection_time": tuple(self.detection_time),
                "d_hat": ro(self._d_c(self.x)),
                "adapting": bool(self.adapting), "change_stat": float(self.change_stat),
                "drift_selected": bool(self.drift_selected)}


#: the DualEKF attributes the core holds on the fast path (kernel.core.DualEKFCore.state)
_CORE_STATE = frozenset(STATE_ARRAYS + STATE_SCALARS)


def _ro(a) -> np.ndarray:
    a = np.array(a, dtype=float)
    a.setflags(write=False)
    return a


def _core_output(o: np.ndarray, status: str, step_time: float) -> ObserverOutput:
    """The ObserverOutput of the core's outputs o (NOUT + NAID,) (kernel.core.unpack_outputs),
    with this status text and step_time [s]; d_hat (3,) with the moment 0, as
    _output_fields."""
    v = unpack_outputs(o)
    return ObserverOutput(
        x_hat=_ro(v["x_hat"]), gamma_hat=_ro(v["gamma_hat"]), P_diag=_ro(v["P_diag"]),
        innovation_norm=v["innovation_norm"], status=status, Pw_diag=_ro(v["Pw_diag"]),
        fault_detected=v["fault_detected"], detection_time=v["detection_time"],
        d_hat=_ro((o[18], o[19], 0.0)), adapting=v["adapting"],
        change_stat=v["change_stat"], drift_selected=v["drift_selected"],
        sensor_fault=v["sensor_fault"], sensor_bias_hat=_ro(v["sensor_bias_hat"]),
        sensor_detection_time=v["sensor_detection_time"], aiding_fault=v["aiding_fault"],
        aiding_detection_time=v["aiding_detection_time"],
        heading2_bias_hat=v["heading2_bias_hat"], step_time=float(step_time),
        t=v["t"], k=v["k"])


class _CoreTwin:
    """The drift-free filter of drift_select on the fast path, where the core runs it: a
    read-only view of the core's second filter with a DualEKF's attribute names (x, P,
    gamma, P_gamma, dx_dgamma, dP_dgamma, change_Z, change_V, change_stat, fast_end,
    adapting, innovation_norm, fault_detected, detection_time; ``settings`` those of the
    twin, ``k`` the owner's)."""

    def __init__(self, owner: DualEKF, settings: DualEKFSettings) -> None:
        self._owner = owner
        self.settings = settings
        self.kernel, self.kernel_note = owner.kernel, owner.kernel_note
        self.n = 6 + (1 if settings.aiding.enabled else 0)     # + the gyro heading's bias

    @property
    def k(self) -> int:
        return self._owner.k

    def __getattr__(self, name: str):
        owner = self.__dict__.get("_owner")
        if owner is None or name not in _CORE_STATE:
            raise AttributeError(f"'_CoreTwin' object has no attribute {name!r}")
        return owner._core.state(1)[name]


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
