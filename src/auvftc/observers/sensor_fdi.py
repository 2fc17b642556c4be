"""Sensor fault detection, isolation and exclusion on a filter's innovations (SPEC §12,
docs/sensor_faults.md).

Every measured channel i (y = [x, y, psi, u, v, r], C = I6 on the first six states) is
tested on its own normalised innovation

    z_i,k = eps_i,k / sqrt(S_ii,k),   eps = y - C x-,   S = C P- C' + R,

which is N(0, 1) and white for a consistent filter without faults. Four tests per channel
and sample, each with its threshold a chi-square quantile (derivation in
docs/sensor_faults.md; ``alpha`` is the false-alarm probability per sample, channel and
test under that null hypothesis):

* outlier gate: z_i,k^2 > chi2_1^-1(1 - gate_alpha) (one sample);
* mean shift (bias, drift, freeze), the GLR over a sliding window of L samples for a
  shift starting at any of them: max_{m <= L} (sum_{j > k-m} z_i,j)^2 / m
  > chi2_1^-1(1 - alpha / L) (each term is chi2(1); Bonferroni over the L lengths);
* variance increase (noise): the window's sum of squares about its mean,
  sum_j (z_i,j - mean z_i)^2 > chi2_{n-1}^-1(1 - alpha), n the samples in the window
  (n = L once it is full; about the mean, so that a mean shift does not fire it);
* stuck (freeze): the measurement repeats exactly for ``stuck_s`` [s] (probability zero
  for a sensor with continuous noise).

Gated samples enter the window as 0 (an outlier is handled by the gate alone). Any test
firing from ``start_s`` on flags the channel (isolation: each test is on one channel's
own innovation). Beside the dual EKF an actuator fault also shifts the innovations' mean,
in the directions C_gamma = C dx-/dgamma; there the mean test of channel i counts only
if the single-channel hypothesis explains the window better than a change of gamma,
penalised by their thresholds: (sum_j z_i,j)^2 / n - chi2_1^-1(1 - alpha) >
Z' V^+ Z - chi2_3^-1(1 - alpha), with Z = sum_j C_gamma,j' D_j^-1 eps_j and
V = sum_j C_gamma,j' D_j^-1 C_gamma,j over the window (D = diag S; the actuator score
statistic of change-triggered forgetting on the same window), so that an LOE is left to
the actuator test. A flagged channel is excluded from the filter's measurement update
(``response = "exclude"``: its innovation set to 0 and its noise variance multiplied by
``exclusion_scale``, i.e. no information), so the state is estimated from the other
channels and the model; a gated sample is excluded for that sample only. While flagged,
its bias is estimated as the exponentially weighted mean of its innovation (time
constant ``bias_window_s``): b_i <- b_i + beta (eps_i - b_i), beta = Ts / bias_window_s,
with standard deviation sqrt(beta / (2 - beta) S_ii) under "no bias". The channel is
re-admitted (recovers) after ``recovery_s`` without any test firing and with
|b_i| <= sqrt(chi2_1^-1(1 - alpha)) sd(b_i). ``response = "detect"`` flags without
excluding.

The state of the tests is one flat float array (:meth:`SensorFDI.pack`), so that the
observers keep it with their other values and a rejected sample leaves it unchanged.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..config import as_bool, as_choice, as_float
from ..errors import InputError
from ..settings import SettingsMixin

__all__ = ["SensorFDISettings", "SensorFDI", "SensorDecision", "RESPONSES", "ISOLATIONS",
           "N_CHANNELS",
           "chi2_isf", "scaled_noise", "score_statistic", "loss_statistic", "LOSS_FACES",
           "chi_bar_square_threshold"]

N_CHANNELS = 6
RESPONSES = ("exclude", "detect")
#: how a mean alarm is isolated: "bank" (the one-channel-out filters of
#: :mod:`auvftc.observers.sensor_bank`) or "own" (the alarm's own channel)
ISOLATIONS = ("bank", "own")
#: sensor_detection_time of a run without a detection (never NaN)
NOT_DETECTED = -1.0


def chi2_isf(alpha: float, dof: int) -> float:
    """The chi-square quantile chi2_dof^-1(1 - alpha) (SPEC §12)."""
    from scipy.stats import chi2
    return float(chi2.isf(alpha, dof))


@dataclass(frozen=True)
class SensorFDISettings(SettingsMixin):
    """Sensor FDI settings (SPEC §12). enabled: run the tests at all (off by default:
    the filters are then unchanged); alpha: false-alarm probability per sample, channel
    and test of the mean and variance tests; gate_alpha: that of the outlier gate;
    window_s [s] the sliding window; stuck_s [s] exact repetition that counts as stuck;
    start_s [s] no flag before it (the filter converging from P0); recovery_s [s] quiet
    time before a flagged channel is re-admitted; bias_window_s [s] averaging time of the
    bias estimate; response: "exclude" (flagged channels out of the update) or "detect";
    exclusion_scale: factor on an excluded channel's noise variance; isolation: "bank"
    (a mean alarm is isolated by the one-channel-out filter bank, and beside the dual
    EKF a change detection that one channel explains is not taken; sensor_bank module)
    or "own" (the alarm's own channel); bank_window_s [s] the sliding window of the
    bank's consistency test (longer than ``window_s``: it weighs two hypotheses that
    may differ only slowly); confirm_s [s] how long the bank's isolation must hold
    before a mean alarm flags the channel (an actuator fault looks like a sensor fault
    on the channel it acts on at first, until the integrated channels show it);
    confirm_ambiguous_s [s] the same while the dual EKF's own change statistic is
    significant (both hypotheses explain the data: the candidate must outlast the
    seconds an actuator loss needs to show in the positions, measured <= 2.2 s in E5)."""

    enabled: bool = False
    alpha: float = 1e-6
    gate_alpha: float = 1e-7
    window_s: float = 2.0
    stuck_s: float = 1.0
    start_s: float = 5.0
    recovery_s: float = 20.0
    bias_window_s: float = 10.0
    response: str = "exclude"
    exclusion_scale: float = 1e10
    isolation: str = "bank"
    bank_window_s: float = 10.0
    confirm_s: float = 2.0
    confirm_ambiguous_s: float = 3.0

    section: ClassVar[str] = "sensor_fdi"

    def __post_init__(self) -> None:
        s, w = object.__setattr__, self.section
        s(self, "enabled", as_bool(self.enabled, f"{w}.enabled"))
        s(self, "alpha", as_float(self.alpha, f"{w}.alpha", lo=0.0, hi=1.0, lo_open=True,
                                  hi_open=True))
        s(self, "gate_alpha", as_float(self.gate_alpha, f"{w}.gate_alpha", lo=0.0, hi=1.0,
                                       lo_open=True, hi_open=True))
        for key in ("window_s", "stuck_s", "bias_window_s", "bank_window_s"):
            s(self, key, as_float(getattr(self, key), f"{w}.{key}", lo=0.0, lo_open=True))
        for key in ("start_s", "recovery_s", "confirm_s", "confirm_ambiguous_s"):
            s(self, key, as_float(getattr(self, key), f"{w}.{key}", lo=0.0))
        s(self, "response", as_choice(self.response, f"{w}.response", RESPONSES))
        s(self, "exclusion_scale", as_float(self.exclusion_scale, f"{w}.exclusion_scale",
                                            lo=1.0))
        s(self, "isolation", as_choice(self.isolation, f"{w}.isolation", ISOLATIONS))


@dataclass(frozen=True, eq=False)
class SensorDecision:
    """One sample's outcome: state (packed, for the observer to keep), eps (6,) the
    innovation with excluded channels set to 0, R_scale (6,) the factor on each channel's
    noise variance (1 used, exclusion_scale excluded), flags (6,) bools, bias (6,) the
    bias estimates of flagged channels [channel units] (0 elsewhere), detection_time [s]
    of the first flag (-1 none), z (6,) the normalised innovations, excluded (6,) bools
    the flagged channels left out of the update beyond a gated sample, alarms (6,) bools
    the channels a test fired on this sample, undated (6,) bools the channels excluded
    from this sample on by the mean test (a fault of unknown age: the filter bank's
    estimate without the channel replaces the main filter's, SensorBank.hand_over)."""

    state: np.ndarray
    eps: np.ndarray
    R_scale: np.ndarray
    flags: np.ndarray
    bias: np.ndarray
    detection_time: float
    z: np.ndarray
    excluded: np.ndarray
    alarms: np.ndarray
    undated: np.ndarray


def score_statistic(Z: np.ndarray, V: np.ndarray) -> float:
    """Z' V^+ Z for Z (3,), V (3, 3) symmetric PSD (eigenvalues below 1e-10 of the
    largest dropped: directions without information)."""
    ev, U = np.linalg.eigh(0.5 * (V + V.T))
    if not ev[-1] > 0.0:
        return 0.0
    keep = ev > 1e-10 * ev[-1]
    z = U[:, keep].T @ Z
    return float(np.sum(z * z / ev[keep]))


#: the faces of the orthant delta <= 0 of R^3 by their free components (the others 0), in
#: the order :func:`loss_statistic` and the compiled kernel (dual_ekf_step.c) visit them
LOSS_FACES = ((0,), (1,), (2,), (0, 1), (0, 2), (1, 2), (0, 1, 2))


def _face_optimum(Z: np.ndarray, V: np.ndarray) -> tuple[np.ndarray, float]:
    """(V^+ Z, Z' V^+ Z) for Z (m,), V (m, m) symmetric PSD, with score_statistic's
    pseudo-inverse (eigenvalues below 1e-10 of the largest dropped; (0, 0.0) when V has
    no positive eigenvalue): the maximiser and the maximum of 2 delta' Z - delta' V delta
    over delta in R^m."""
    ev, U = np.linalg.eigh(V)
    if not ev[-1] > 0.0:
        return np.zeros(Z.shape[0]), 0.0
    keep = ev > 1e-10 * ev[-1]
    z = U[:, keep].T @ Z
    return U[:, keep] @ (z / ev[keep]), float(np.sum(z * z / ev[keep]))


def loss_statistic(Z: np.ndarray, V: np.ndarray) -> float:
    """The one-sided ("loss") score statistic of the change test (docs/observers.md,
    "Change-triggered forgetting"; docs/sensor_faults.md §3): for Z (3,), V (3, 3)
    symmetric PSD (the window sums of the scores and their information),

        T_loss = max_{delta <= 0} (2 delta' Z - delta' V delta)     (componentwise),

    the likelihood ratio of a change delta of gamma restricted to losses of
    effectiveness (gamma smaller; :func:`score_statistic` is the same maximum over all
    of R^3). The maximum of this concave quadratic over the orthant lies in the relative
    interior of one face (the components of the maximiser that are < 0), where it is
    that face's unconstrained maximum: T_loss is the largest Z_S' V_SS^+ Z_S over the
    faces S of :data:`LOSS_FACES` whose maximiser delta_S = V_SS^+ Z_S is <= 0, and 0
    (delta = 0) when none is. V_SS^+ is score_statistic's pseudo-inverse (a direction
    without information adds nothing). 0 <= T_loss <= score_statistic(Z, V)."""
    Z = np.asarray(Z, dtype=float)
    V = np.asarray(V, dtype=float)
    V = 0.5 * (V + V.T)
    T = 0.0
    for face in LOSS_FACES:
        idx = list(face)
        delta, value = _face_optimum(Z[idx], V[np.ix_(idx, idx)])
        if value > T and np.all(delta <= 0.0):
            T = value
    return T


def chi_bar_square_threshold(alpha: float, dof: int = 3) -> float:
    """The threshold t with P(T_loss > t) = alpha when Z ~ N(0, V) and V = I_dof (for V
    = I: T_loss is chi-bar-square, the mixture sum_k w_k chi2_k with the orthant's weights
    w_k = binomial(dof, k) / 2^dof, chi2_0 the point mass at 0; docs/observers.md). For
    another V the weights depend on its correlations: this is the test's level for
    uncorrelated components. ``alpha`` in (0, 1 - 2^-dof) (the upper end is
    P(T_loss > 0)), dof >= 1. The change test's default change_loss_threshold 19.60 is
    chi_bar_square_threshold(5e-5) = 19.602 (DualEKFSettings)."""
    from scipy.optimize import brentq
    from scipy.stats import chi2
    if isinstance(dof, bool) or not isinstance(dof, int) or dof < 1:
        raise InputError(f"chi_bar_square_threshold: dof must be an integer >= 1, got {dof!r}")
    alpha = float(alpha)
    if not 0.0 < alpha < 1.0 - 0.5 ** dof:
        raise InputError(f"chi_bar_square_threshold: alpha must be in (0, {1.0 - 0.5 ** dof})"
                         f" for dof = {dof}, got {alpha!r}")
    weights = [math.comb(dof, k) / 2.0 ** dof for k in range(1, dof + 1)]

    def excess(t: float) -> float:
        return sum(w * chi2.sf(t, k) for k, w in enumerate(weights, start=1)) - alpha

    hi = chi2.isf(alpha, dof)              # the mixture's tail is below chi2_dof's
    return float(brentq(excess, 0.0, hi, xtol=1e-12, rtol=1e-14))


def _normalised(eps: np.ndarray, S_diag: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(sd, z): the innovation standard deviations sqrt(S_ii) (6,) and the normalised
    innovations z_i = eps_i / sd_i (0 where sd_i = 0)."""
    sd = np.sqrt(np.maximum(np.asarray(S_diag, dtype=float), 0.0))
    z = np.divide(np.asarray(eps, dtype=float), sd, out=np.zeros(N_CHANNELS), where=sd > 0)
    return sd, z


def scaled_noise(R: np.ndarray, scale: np.ndarray) -> np.ndarray:
    """R (n, n) with channel i's variance multiplied by scale_i (and its covariances by
    sqrt(scale_i scale_j), so R stays positive definite); n >= 6, the first six
    channels scaled (SPEC §12: exclusion of a flagged channel)."""
    s = np.ones(R.shape[0])
    s[:N_CHANNELS] = scale
    r = np.sqrt(s)
    return R * np.outer(r, r)


#: the per-channel fields of the packed state (SensorFDI)
_PER_CHANNEL = ("y_prev", "stuck", "flag", "quiet", "bias", "confirm", "excluded",
                "last_gate", "prev_gate")


class SensorFDI:
    """The tests of the module docstring for one filter with sample time Ts [s].

    Packed state layout (floats): z window (L, 6) as a ring, then per channel the
    previous measurement, the stuck count, the flag, the quiet count, the bias estimate,
    the bank isolation's confirmation count, whether and why the channel is excluded
    (0 not; 1 for a mean shift, by the mean or the stuck test; 2 for its noise, by the
    variance test or a third outlier within the window; a flag by the outlier gate
    alone excludes only the gated samples), the sample count + 1 of its last and of its
    last but one gated sample (0: none), then the ring position, the samples seen and
    the first detection time.
    """

    def __init__(self, settings: SensorFDISettings, Ts: float) -> None:
        st = settings
        self.settings = st
        self.Ts = float(Ts)
        self.L = max(1, int(round(st.window_s / self.Ts)))
        self.n_stuck = max(1, int(round(st.stuck_s / self.Ts)))
        self.n_recover = max(1, int(round(st.recovery_s / self.Ts)))
        self.beta = min(1.0, self.Ts / st.bias_window_s)
        self.h_gate = chi2_isf(st.gate_alpha, 1)
        self.h_mean = chi2_isf(st.alpha / self.L, 1)
        #: threshold of the variance test with n = 1..L samples in the window (about the
        #: mean: n - 1 degrees of freedom; none with one sample)
        self.h_var = np.array([math.inf] + [chi2_isf(st.alpha, n - 1)
                                            for n in range(2, self.L + 1)])
        self.h_bias = math.sqrt(chi2_isf(st.alpha, 1))
        #: the bank's window [samples] and consistency threshold (the mean test's GLR,
        #: Bonferroni over its lengths)
        self.L_bank = max(1, int(round(st.bank_window_s / self.Ts)))
        self.h_bank = chi2_isf(st.alpha / self.L_bank, 1)
        self.h1, self.h3 = chi2_isf(st.alpha, 1), chi2_isf(st.alpha, 3)
        self.n_confirm = max(1, int(round(st.confirm_s / self.Ts)))
        self.n_confirm_ambiguous = max(1, int(round(st.confirm_ambiguous_s / self.Ts)))
        self._size = self.L * (N_CHANNELS + 12) + len(_PER_CHANNEL) * N_CHANNELS + 3

    def initial(self) -> np.ndarray:
        """The packed state before the first sample (no detection: time -1)."""
        state = np.zeros(self._size)
        state[-1] = NOT_DETECTED
        return state

    def gated(self, eps: np.ndarray, S_diag: np.ndarray, defer: bool = False) -> np.ndarray:
        """(6,) bools: the channels whose innovation eps (6,) fails the outlier gate
        (S_diag (6,) the innovation variances), as :meth:`step` decides them."""
        z = _normalised(eps, S_diag)[1]
        return (z * z > self.h_gate) & (not defer)

    def bank_candidate(self, bank_G: np.ndarray, actuator_ok: np.ndarray | None,
                       excluded: np.ndarray) -> int:
        """The channel the one-channel-out filters isolate (-1: none): the one whose
        filter, without it, is consistent (G < h_bank) while every other filter is worse
        by the chi2(1) quantile h1 (a likelihood ratio between two single-sensor
        hypotheses), and (beside the dual EKF) shows no actuator change (actuator_ok);
        bank_G (6,) the filters' statistics, excluded (6,) bools the channels already
        out. None (an actuator fault, an unmodelled force) or several (not yet
        separable) give -1."""
        G = np.where(excluded, np.inf, np.asarray(bank_G, dtype=float))
        best = int(np.argmin(G))
        separation = float(np.min(np.delete(G, best))) - G[best]
        if not (G[best] < self.h_bank and separation > self.h1):
            return -1
        return best if actuator_ok is None or bool(actuator_ok[best]) else -1

    def flags(self, state: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """((6,) bools, (6,) bools): the channels flagged in a packed state, and those of
        them excluded from the update (SensorDecision.excluded)."""
        v = self._views(np.asarray(state, dtype=float))
        flag = v["flag"] > 0.5
        return flag, flag & (v["excluded"] > 0.5)

    def _views(self, state: np.ndarray) -> dict:
        L6 = self.L * N_CHANNELS
        parts = {"zbuf": state[:L6].reshape(self.L, N_CHANNELS),
                 "abuf": state[L6:L6 + 12 * self.L].reshape(self.L, 12)}
        L6 += 12 * self.L
        for j, name in enumerate(_PER_CHANNEL):
            parts[name] = state[L6 + j * N_CHANNELS:L6 + (j + 1) * N_CHANNELS]
        parts["pos"], parts["seen"], parts["t_det"] = state[-3], state[-2], state[-1]
        return parts

    def step(self, state: np.ndarray, y: np.ndarray, eps: np.ndarray, S_diag: np.ndarray,
             t: float, C_gamma: np.ndarray | None = None,
             bank_G: np.ndarray | None = None, bank_actuator_ok: np.ndarray | None = None,
             defer: bool = False, actuator_alarm: bool = False) -> SensorDecision:
        """One sample at time t [s]: measurement y (6,), innovation eps (6,) (heading
        wrapped), S_diag (6,) diagonal of the innovation covariance, C_gamma (6, 3) the
        actuator-fault directions of the dual EKF (None: no actuator hypothesis),
        bank_G (6,) the consistency statistics of the one-channel-out filters
        (sensor_bank; None: a mean alarm names its own channel), bank_actuator_ok (6,)
        bools: which of them show no actuator change (None: all), defer: the dual EKF's
        actuator estimate is adapting (a fast phase of change-triggered forgetting): only
        the stuck test runs, nothing is gated; actuator_alarm: the dual EKF's change
        statistic is significant: nothing is gated (a large innovation is that fault's
        as much as an outlier's) and the bank's isolation must hold for
        confirm_ambiguous_s. Pure: ``state`` is not changed; the new one is in the
        decision."""
        st = self.settings
        new = np.array(state, dtype=float)
        v = self._views(new)
        eps = np.asarray(eps, dtype=float)
        sd, z = _normalised(eps, S_diag)
        # while the actuator estimate adapts its innovations carry the actuator fault:
        # only the stuck test (which does not use them) runs, and nothing is gated
        # with an actuator alarm a large innovation is that fault's as much as an
        # outlier's (a loss of X effectiveness moves u by many sigma within a second)
        gate = (z * z > self.h_gate) & (not defer) & (not actuator_alarm)
        pos, seen = int(v["pos"]), int(v["seen"])
        zbuf = v["zbuf"]
        # nor do they enter the windows, which would otherwise hold the actuator fault
        # for a window's length after the fast phase
        zbuf[pos] = np.where(gate | defer, 0.0, z)
        n = min(seen + 1, self.L)
        recent = zbuf[(pos - np.arange(n)) % self.L]          # newest first, (n, 6)
        sums = np.cumsum(recent, axis=0)
        glr = np.max(sums ** 2 / np.arange(1, n + 1)[:, None], axis=0)
        nis = np.sum(recent ** 2, axis=0) - sums[-1] ** 2 / n     # about the window mean
        mean_alarm = glr > self.h_mean
        if C_gamma is not None:             # the actuator hypothesis on the same window
            w = np.divide(1.0, sd * sd, out=np.zeros(N_CHANNELS), where=sd > 0)
            used = np.where(gate | defer, 0.0, eps)
            v["abuf"][pos, :3] = C_gamma.T @ (w * used)
            v["abuf"][pos, 3:] = (C_gamma.T @ (w[:, None] * C_gamma)).ravel()
            arecent = v["abuf"][(pos - np.arange(n)) % self.L]
            T_a = score_statistic(arecent[:, :3].sum(axis=0),
                                  arecent[:, 3:].sum(axis=0).reshape(3, 3))
            mean_alarm &= sums[-1] ** 2 / n - self.h1 > T_a - self.h3
        if bank_G is not None:
            # isolation by the bank (bank_candidate), from a mean alarm on, for
            # confirm_s in a row; no candidate restarts the count
            best = self.bank_candidate(bank_G, bank_actuator_ok,
                                       (v["flag"] > 0.5) & (v["excluded"] > 0.5))
            candidate = np.zeros(N_CHANNELS, dtype=bool)
            if best >= 0 and not defer and (mean_alarm.any() or v["confirm"][best] > 0):
                candidate[best] = True
            v["confirm"][:] = np.where(candidate, v["confirm"] + 1, 0)
            mean_alarm = v["confirm"] >= (self.n_confirm_ambiguous if actuator_alarm
                                          else self.n_confirm)
        y = np.asarray(y, dtype=float)
        repeat = (y == v["y_prev"]) if seen > 0 else np.zeros(N_CHANNELS, dtype=bool)
        v["stuck"][:] = np.where(repeat, v["stuck"] + 1, 0)
        v["y_prev"][:] = y
        if defer:
            mean_alarm = nis = np.zeros(N_CHANNELS)
        # three gated samples within the window are not outliers but a noise increase
        # (probability ~ L^2/2 gate_alpha^3 without a fault; 1.2e-4 per sample with 1 %
        # outliers, against 0.4 % for two, each exclusion a dead reckoning of the channel
        # for recovery_s at least): the channel is excluded
        repeated = gate & (v["prev_gate"] > 0) & (seen + 1 - v["prev_gate"] < self.L)
        v["prev_gate"][:] = np.where(gate, v["last_gate"], v["prev_gate"])
        v["last_gate"][:] = np.where(gate, seen + 1, v["last_gate"])
        stuck = v["stuck"] >= self.n_stuck
        persistent = (mean_alarm > 0) | (nis > self.h_var[n - 1]) | stuck | repeated
        alarm = gate | persistent
        flag = v["flag"] > 0.5
        excluded = v["excluded"] > 0.5
        # excluded for its noise (the variance test, repeated outliers; value 2) or for a
        # mean shift (the mean or the stuck test; value 1)
        for_noise = v["excluded"] > 1.5
        # the stuck and the variance tests date the fault within their window (a frozen
        # value or more noise, absorbed over a few samples); a mean shift may have been
        # absorbed for as long as it took to grow
        undated = (persistent & ~excluded & (mean_alarm > 0) & ~stuck
                   & (t >= st.start_s - 1e-9))
        if t >= st.start_s - 1e-9:
            rising = alarm & ~flag
            if rising.any() and v["t_det"] < 0:
                new[-1] = float(t)
            if (persistent & ~excluded).any() and bank_G is not None:
                # the windows held the innovations of the filter before the exclusion:
                # the tests restart on those of the filter after it
                zbuf[:] = 0.0
                v["abuf"][:] = 0.0
            shift = (mean_alarm > 0) | stuck
            for_noise = np.where(excluded, for_noise, persistent & ~shift) & ~shift
            # an outlier alone flags the channel but excludes only its own sample
            excluded = excluded | persistent
            v["bias"][:] = np.where(rising, 0.0, v["bias"])
            flag = flag | alarm
            # the bias of a flagged channel: exponential mean of its innovation (of an
            # excluded channel: always, its innovation is the bias; of a channel flagged
            # by outliers only or excluded for its noise: but the gated samples)
            upd = flag & ((excluded & ~for_noise) | ~gate)
            v["bias"][:] = np.where(upd, v["bias"] + self.beta * (eps - v["bias"]),
                                    v["bias"])
            b_sd = np.sqrt(self.beta / (2.0 - self.beta)) * sd
            # a lone outlier does not hold a channel out (re-admitted, the gate takes
            # such samples one by one), but keeps it flagged: the flag clears once no
            # sample has been gated for recovery_s either
            calm = ~persistent & (np.abs(v["bias"]) <= self.h_bias * b_sd)
            v["quiet"][:] = np.where(flag & calm, v["quiet"] + 1, 0)
            readmitted = flag & (v["quiet"] >= self.n_recover)
            no_gate = (v["last_gate"] <= 0) | (seen + 1 - v["last_gate"] >= self.n_recover)
            recovered = readmitted & no_gate
            flag = flag & ~recovered
            excluded = excluded & ~readmitted
            v["quiet"][:] = np.where(recovered, 0, v["quiet"])
            v["bias"][:] = np.where(flag, v["bias"], 0.0)
        v["flag"][:] = flag
        v["excluded"][:] = np.where(excluded, np.where(for_noise, 2.0, 1.0), 0.0)
        new[-3] = (pos + 1) % self.L
        new[-2] = seen + 1
        exclude = ((flag & excluded) | gate) if st.response == "exclude" \
            else np.zeros(N_CHANNELS, bool)
        if t < st.start_s - 1e-9:
            exclude = np.zeros(N_CHANNELS, dtype=bool)
        eps_used = np.where(exclude, 0.0, eps)
        R_scale = np.where(exclude, st.exclusion_scale, 1.0)
        return SensorDecision(new, eps_used, R_scale, flag.copy(), v["bias"].copy(),
                              float(new[-1]), z, flag & excluded,
                              alarm & (t >= st.start_s - 1e-9), undated)

    def outputs(self, state: np.ndarray) -> dict:
        """The observer outputs of a packed state: sensor_fault (6 bools),
        sensor_bias_hat (6,) read-only, sensor_detection_time [s] (-1: none)."""
        v = self._views(np.asarray(state, dtype=float))
        bias = np.array(v["bias"], dtype=float)
        bias.setflags(write=False)
        return {"sensor_fault": tuple(bool(f > 0.5) for f in v["flag"]),
                "sensor_bias_hat": bias, "sensor_detection_time": float(v["t_det"])}
