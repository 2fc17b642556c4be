"""The aiding sensors in the observers: the delayed acoustic position fix and the gyro
heading, fused after the filter's update of the six measured channels. The equations and
thresholds are in docs/spec.md §12 ("Fusion of the suite"); the design, its reasons and
the measured figures in docs/sensor_faults.md §4. In short:

- the fix: an out-of-sequence update by retrodiction (:func:`fix_model`: the current
  state run back through the kinematics over the fix's age), gated by chi2(2);
- the gyro heading: a measurement of psi + b, with the bias b the filter's last state
  (:func:`augment`), not a separate bias estimator (whose error, common to every sample,
  the filter would average away as if it were white);
- the tests (:meth:`AidingFilter.advance`): a rejected or missing fix flags the fix; the
  gyro heading is flagged when its change disagrees with the integrated yaw-rate
  measurement (a gyro heading is the integral of a rate, so its faults are rate faults);
  while the compass and the gyro heading disagree, a heading sensor explains the
  innovations and the dual EKF takes no actuator change (:meth:`AidingFilter.disagreeing`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar, NamedTuple

import numpy as np

from ..config import as_bool, as_float
from ..errors import ConfigError
from ..model.aiding import AidingSample
from ..model.dynamics import wrap_angle
from ..settings import SettingsMixin
from .base import gain, joseph_update, symmetrize

__all__ = ["AidingSettings", "AidingState", "AidingFilter", "fix_model", "augment",
           "AIDING_FLAGS"]

#: the aiding channels a flag can name, in the order of AidingState.flags
AIDING_FLAGS = ("fix", "heading2")


@dataclass(frozen=True, eq=False)
class AidingSettings(SettingsMixin):
    """Fusion of the aiding sensors (module docstring; off by default: the filter is then
    unchanged). enabled; fix_std [m] the fix noise the filter assumes; fix_gate_alpha the
    outlier gate's false-rejection probability per fix (chi2(2)); fix_max_age_s [s] the
    oldest fix used; fix_timeout_s [s] no fix for this long flags the fix as lost;
    outlier_hold_s [s] how long a rejected fix keeps the fix flagged; heading2_std [rad]
    the gyro heading's white noise; heading2_rw [rad/sqrt(s)] its bias random walk;
    heading2_bias_sd0 [rad] the prior sd of the bias (prior mean 0); heading2_alpha the
    false-alarm probability per sample of the gyro heading's rate test; heading2_window_s
    [s] its longest window; heading2_confirm_s [s] how long it must fire before the gyro
    heading is flagged (a noisy yaw-rate channel makes it fire for single samples until
    the sensor FDI flags that channel); disagreement_alpha the level at which the
    compass-gyro disagreement explains the innovations (no actuator change is then
    taken; module docstring)."""

    enabled: bool = False
    fix_std: float = 0.3
    fix_gate_alpha: float = 1e-4
    fix_max_age_s: float = 5.0
    fix_timeout_s: float = 3.0
    outlier_hold_s: float = 5.0
    heading2_std: float = 0.002
    heading2_rw: float = 1e-4
    heading2_bias_sd0: float = 0.01
    heading2_alpha: float = 1e-6
    heading2_window_s: float = 10.0
    heading2_confirm_s: float = 1.0
    disagreement_alpha: float = 1e-3

    section: ClassVar[str] = "aiding"

    def __post_init__(self) -> None:
        s, w = object.__setattr__, self.section
        s(self, "enabled", as_bool(self.enabled, f"{w}.enabled"))
        for key in ("fix_std", "heading2_std", "heading2_rw", "heading2_bias_sd0",
                    "heading2_confirm_s"):
            s(self, key, as_float(getattr(self, key), f"{w}.{key}", lo=0.0))
        for key in ("fix_max_age_s", "fix_timeout_s", "outlier_hold_s", "heading2_window_s"):
            s(self, key, as_float(getattr(self, key), f"{w}.{key}", lo=0.0, lo_open=True))
        for key in ("fix_gate_alpha", "heading2_alpha", "disagreement_alpha"):
            s(self, key, as_float(getattr(self, key), f"{w}.{key}", lo=0.0, hi=1.0,
                                  lo_open=True, hi_open=True))
        if self.enabled and not self.fix_std > 0.0:
            raise ConfigError(f"'{w}.fix_std' must be > 0 when the aiding sensors are fused "
                              f"(got {self.fix_std})")


class AidingState(NamedTuple):
    """What the aiding fusion remembers between samples.

    b_hat [rad], P_b [rad^2]: the filter's gyro-heading bias estimate and its variance
    after the last sample (the bias state's, for the disagreement test and the outputs);
    last_fix_t [s]: the delivery time of the last fix seen (-inf: none yet);
    outlier_until [s]: the fix stays flagged as an outlier until then;
    h2_window (L + 1,), r_window (L + 1,): the gyro headings [rad] and measured yaw
    rates [rad/s] of the last L + 1 samples (ring), pos, seen: ring position and samples
    in it (the rate test's); rate_alarm_t [s]: since when the rate test fires (nan: it
    does not); d_window (L,), d_pos, d_seen: the normalised compass-gyro disagreements
    (ring, the disagreement statistic's); flags (2,) bools: fix, heading2 (AIDING_FLAGS);
    fix_rejected: rejected fixes so far; flag_time (2,) [s]: the first flag of each
    (-1: never)."""

    b_hat: float
    P_b: float
    last_fix_t: float
    outlier_until: float
    h2_window: np.ndarray
    r_window: np.ndarray
    pos: int
    seen: int
    rate_alarm_t: float
    d_window: np.ndarray
    d_pos: int
    d_seen: int
    flags: tuple
    fix_rejected: int
    flag_time: tuple

    def finite_values(self) -> np.ndarray:
        """The values that must stay finite (Observer._check_finite)."""
        return np.concatenate([[self.b_hat, self.P_b], self.h2_window, self.r_window,
                               self.d_window])


def fix_model(x: np.ndarray, age: float) -> tuple[np.ndarray, np.ndarray]:
    """The fix predicted from the state x (n >= 6, [x, y, psi, u, v, r, ...]) by
    retrodiction over age a [s] (module docstring): (h (2,) [m], H (2, n) its Jacobian)."""
    n = x.shape[0]
    psi_m = x[2] - 0.5 * age * x[5]
    c, s = math.cos(psi_m), math.sin(psi_m)
    u, v = x[3], x[4]
    h = np.array([x[0] - age * (c * u - s * v), x[1] - age * (s * u + c * v)])
    # d h / d psi_m (then psi and r through psi_m = psi - a r / 2)
    dpsi = np.array([age * (s * u + c * v), -age * (c * u - s * v)])
    H = np.zeros((2, n))
    H[0, 0] = H[1, 1] = 1.0
    H[:, 2] = dpsi
    H[:, 3] = [-age * c, -age * s]
    H[:, 4] = [age * s, -age * c]
    H[:, 5] = -0.5 * age * dpsi
    return h, H


def augment(x: np.ndarray, P: np.ndarray, Qc: np.ndarray, settings: AidingSettings
            ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(x, P, Qc) of a filter with the gyro heading's bias appended as its last state:
    prior 0 with variance ``heading2_bias_sd0^2``, a random walk of intensity
    ``heading2_rw^2`` (module docstring)."""
    n = x.shape[0]
    xa, Pa, Qa = np.zeros(n + 1), np.zeros((n + 1, n + 1)), np.zeros((n + 1, n + 1))
    xa[:n], Pa[:n, :n], Qa[:n, :n] = x, P, Qc
    Pa[n, n] = settings.heading2_bias_sd0 ** 2
    Qa[n, n] = settings.heading2_rw ** 2
    return xa, Pa, Qa


class AidingFilter:
    """The aiding fusion of one observer (module docstring): ``initial()``, then per
    sample ``fuse`` (pure: the fix and the gyro heading into an estimate, applied to the
    main filter and to every filter of the sensor bank) and ``advance`` (the bias filter
    and the tests, once per sample). Qc (6, 6) the filter's state noise intensity (for
    the lag noise of the fix); R_psi [rad^2], R_r [rad^2/s^2] the compass's and the yaw
    rate's noise variances; Ts [s]; bias_index: where the filter's state holds the gyro
    heading's bias (its last state: :func:`augment`)."""

    def __init__(self, settings: AidingSettings, Qc: np.ndarray, R_psi: float, R_r: float,
                 Ts: float, wrap_heading: bool = True, bias_index: int = 6) -> None:
        from .sensor_fdi import chi2_isf
        self.settings = settings
        self.Qc = np.array(Qc, dtype=float)
        self.R_psi = float(R_psi)
        self.Ts = float(Ts)
        self.wrap = bool(wrap_heading)
        self.b = int(bias_index)
        self.gate = chi2_isf(settings.fix_gate_alpha, 2)
        self.rate_threshold = chi2_isf(settings.heading2_alpha, 1)
        self.explain_threshold = chi2_isf(settings.disagreement_alpha, 1)
        self.L = max(1, int(round(settings.heading2_window_s / self.Ts)))
        m = np.arange(1, self.L + 1)
        #: Var D_m of the rate test, m = 1..L (module docstring)
        self.rate_var = (2.0 * settings.heading2_std ** 2 + self.Ts ** 2 * R_r * (m - 0.5)
                         + settings.heading2_rw ** 2 * m * self.Ts)
        self.q_b = settings.heading2_rw ** 2 * self.Ts

    def initial(self) -> AidingState:
        """The state before the first sample: bias 0 with its prior, no fix, no flag."""
        return AidingState(0.0, self.settings.heading2_bias_sd0 ** 2, -math.inf, -math.inf,
                           np.zeros(self.L + 1), np.zeros(self.L + 1), 0, 0, math.nan,
                           np.zeros(self.L), 0, 0, (False, False), 0, (-1.0, -1.0))

    def _fix_noise(self, x: np.ndarray, age: float) -> np.ndarray:
        c, s = math.cos(x[2]), math.sin(x[2])
        rot = np.array([[c, -s], [s, c]])
        Q = self.Qc
        return (self.settings.fix_std ** 2 * np.eye(2) + age * Q[:2, :2]
                + age ** 3 / 3.0 * rot @ Q[3:5, 3:5] @ rot.T)

    def fuse(self, x: np.ndarray, P: np.ndarray, aid: AidingSample, t: float,
             state: AidingState) -> tuple[np.ndarray, np.ndarray, float]:
        """(x+, P+, d2): the estimate (x (n,), P (n, n)) after the gyro heading and, when
        a fix is delivered at t [s], the fix; d2 the fix's normalised innovation squared
        (nan: no fix this sample). A fix beyond the gate, or the gyro heading or the fix
        while flagged, is not fused. Pure."""
        st = self.settings
        h2_flag = state.flags[1]
        if not h2_flag and math.isfinite(aid.heading2):
            eps = aid.heading2 - x[self.b] - x[2]
            if self.wrap:
                eps = wrap_angle(eps)
            H = np.zeros((1, x.shape[0]))
            H[0, 2] = H[0, self.b] = 1.0
            R = np.array([[st.heading2_std ** 2]])
            K = gain(P, H, R)[0]
            x, P = x + K @ np.array([eps]), joseph_update(P, K, H, R)
        d2 = math.nan
        age = t - aid.fix_t
        if (aid.fix_valid and math.isfinite(aid.fix_x) and math.isfinite(aid.fix_y)
                and -1e-9 <= age <= st.fix_max_age_s):
            h, H = fix_model(x, max(age, 0.0))
            eps = np.array([aid.fix_x, aid.fix_y]) - h
            R = self._fix_noise(x, max(age, 0.0))
            K, _S, S_inv = gain(P, H, R)
            d2 = float(eps @ S_inv @ eps)
            if d2 <= self.gate:               # beyond it: an outlier, not fused
                x, P = x + K @ eps, joseph_update(P, K, H, R)
        return x, symmetrize(P), d2

    def _disagreement(self, aid: AidingSample, y_psi: float, b_hat: float) -> float:
        """heading2 - y_psi - b_hat [rad] (wrapped): the compass-gyro disagreement."""
        d = aid.heading2 - y_psi - b_hat
        return wrap_angle(d) if self.wrap else d

    def disagreeing(self, state: AidingState, aid: AidingSample | None, y_psi: float
                    ) -> bool:
        """The compass and the gyro heading disagree at this sample (the windowed GLR of
        the bias filter's normalised innovations, this sample's included, above the
        chi2(1) quantile of ``disagreement_alpha``): a heading sensor explains the
        innovations, which no actuator fault can (both see the true heading)."""
        if aid is None or state.flags[1] or not math.isfinite(aid.heading2):
            return False
        st = self.settings
        s_d = state.P_b + self.q_b + st.heading2_std ** 2 + self.R_psi
        z_now = self._disagreement(aid, y_psi, state.b_hat) / math.sqrt(s_d)
        n = min(state.d_seen, self.L - 1)
        recent = np.concatenate([[z_now],
                                 state.d_window[(state.d_pos - 1 - np.arange(n)) % self.L]])
        glr = np.cumsum(recent) ** 2 / np.arange(1, n + 2)
        return bool(np.max(glr) > self.explain_threshold)

    def _rate_alarm(self, h2: np.ndarray, r: np.ndarray, pos: int, seen: int) -> bool:
        """The rate test on the rings (newest at pos - 1; module docstring)."""
        n = min(seen, self.L + 1)
        if n < 2:
            return False
        idx = (pos - 1 - np.arange(n)) % (self.L + 1)        # newest first
        h, rr = h2[idx], r[idx]
        dh = h[0] - h[1:]                                     # heading2_k - heading2_{k-m}
        if self.wrap:
            dh = np.array([wrap_angle(v) for v in dh])
        integral = self.Ts * np.cumsum(0.5 * (rr[:-1] + rr[1:]))
        D = dh - integral
        return bool(np.max(D * D / self.rate_var[:n - 1]) > self.rate_threshold)

    def advance(self, state: AidingState, aid: AidingSample, t: float, y_psi: float,
                y_r: float, compass_ok: bool, rate_ok: bool, d2: float, x: np.ndarray,
                P: np.ndarray) -> AidingState:
        """The state after sample t [s]: the disagreement window (with the compass y_psi
        [rad] when ``compass_ok``), the fix's outlier and timeout tests (d2 from
        :meth:`fuse`), the gyro heading's rate test against the measured yaw rate y_r
        [rad/s] (while ``rate_ok``: the sensor FDI does not flag it; else its rings
        restart); (x, P) the filter's posterior, whose bias state is kept for the
        outputs and the next sample's disagreement."""
        st = self.settings
        fix_flag, h2_flag = state.flags
        flag_time = list(state.flag_time)
        b_hat, P_b = state.b_hat, state.P_b + self.q_b
        h2w, rw, pos, seen = state.h2_window.copy(), state.r_window.copy(), state.pos, state.seen
        rate_alarm_t = state.rate_alarm_t
        dw, d_pos, d_seen = state.d_window.copy(), state.d_pos, state.d_seen
        if math.isfinite(aid.heading2) and not h2_flag:
            if compass_ok:
                innov = self._disagreement(aid, y_psi, b_hat)
                dw[d_pos] = innov / math.sqrt(P_b + st.heading2_std ** 2 + self.R_psi)
                d_pos, d_seen = (d_pos + 1) % self.L, d_seen + 1
            else:
                d_pos, d_seen = 0, 0
            if rate_ok and math.isfinite(y_r):
                h2w[pos], rw[pos] = aid.heading2, y_r
                pos, seen = (pos + 1) % (self.L + 1), seen + 1
                if self._rate_alarm(h2w, rw, pos, seen):
                    rate_alarm_t = t if math.isnan(rate_alarm_t) else rate_alarm_t
                    h2_flag = t - rate_alarm_t >= st.heading2_confirm_s - 1e-9
                else:
                    rate_alarm_t = math.nan
            else:
                pos, seen, rate_alarm_t = 0, 0, math.nan
        fix_rejected = state.fix_rejected
        last_fix_t, outlier_until = state.last_fix_t, state.outlier_until
        if not math.isnan(d2):
            if d2 > self.gate:
                fix_rejected += 1
                outlier_until = t + st.outlier_hold_s
            else:
                last_fix_t = t
        lost = math.isfinite(last_fix_t) and t - last_fix_t > st.fix_timeout_s + 1e-9
        fix_flag = bool(lost or t < outlier_until)
        for i, flag in enumerate((fix_flag, h2_flag)):
            if flag and flag_time[i] < 0.0:
                flag_time[i] = t
        return state._replace(b_hat=float(x[self.b]), P_b=float(P[self.b, self.b]),
                              last_fix_t=last_fix_t,
                              outlier_until=outlier_until, h2_window=h2w, r_window=rw,
                              pos=pos, seen=seen, rate_alarm_t=rate_alarm_t, d_window=dw,
                              d_pos=d_pos, d_seen=d_seen, flags=(fix_flag, h2_flag),
                              fix_rejected=fix_rejected, flag_time=tuple(flag_time))

    def on_new_flags(self, old: AidingState, new: AidingState, P: np.ndarray) -> np.ndarray:
        """P (n, n) after this sample's flags: when the gyro heading is newly flagged, the
        heading it held the estimate to is suspect (a drift fused until the flag), so the
        heading variance gets the compass's (the filter re-learns the heading from it)."""
        if new.flags[1] and not old.flags[1]:
            P = P.copy()
            P[2, 2] += self.R_psi
        return P

    @staticmethod
    def newly_flagged(state: AidingState, t: float) -> bool:
        """The gyro heading was flagged at the sample at t [s]."""
        return bool(state.flags[1] and abs(state.flag_time[1] - t) < 1e-9)

    @staticmethod
    def outputs(state: AidingState) -> dict:
        """The observer outputs of a state: aiding_fault (2 bools: fix, heading2),
        aiding_detection_time (2,) [s] (-1: none), heading2_bias_hat [rad]."""
        return {"aiding_fault": tuple(bool(f) for f in state.flags),
                "aiding_detection_time": tuple(float(t) for t in state.flag_time),
                "heading2_bias_hat": float(state.b_hat)}
