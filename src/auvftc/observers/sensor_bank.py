"""Isolation of a sensor fault by a bank of one-channel-out filters (SPEC §12,
docs/sensor_faults.md, "Isolation by a filter bank"; the generalised observer scheme).

Beside the main filter run six state filters, filter i using every measured channel
but channel i (and but the channels already flagged, F): the same model, linearisation
and noise as the main filter, channel i's noise variance multiplied by
``exclusion_scale`` (no information). A fault on channel i leaves filter i consistent
and makes every other filter, which still uses channel i, inconsistent; an actuator
fault or an unmodelled force makes every filter inconsistent. One filter's consistency
is measured as the main filter's mean test measures it (the sliding-window GLR on the
normalised innovations, ``sensor_fdi`` module docstring), on its own channels:

    G_i = max_{j not in {i} + F} max_{m <= L} (sum_{l > k-m} z^(i)_j,l)^2 / m,
    z^(i)_j = eps^(i)_j / sqrt(S^(i)_jj),  eps^(i) = y - C x-^(i),  S^(i) = C P-^(i) C' + R^(i).

Beside the dual EKF, each filter also keeps the actuator score of change-triggered
forgetting on its own innovations (the same exponential window rho and directions
C_gamma, channel i's rows carrying no information):

    Z^(i) = rho Z^(i) + C_gamma' S^(i)^-1 eps^(i),  V^(i) = rho^2 V^(i) + C_gamma' S^(i)^-1 C_gamma,
    T^(i) = Z^(i)' V^(i)+ Z^(i).

A mean alarm of the main filter is then isolated to the channel whose filter is the most
consistent, if that one is consistent (G_i below the mean test's threshold), and a
change detection is not taken for an actuator fault while one filter explains it
(G_i and T^(i) both below their thresholds). The filters share the main filter's phi
and Q_d (its linearisation point; the state itself is propagated through the nonlinear
model from each filter's own estimate), so the bank costs six predictions and six
six-channel updates per sample.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from ..model.dynamics import wrap_angle
from .base import gain, joseph_update, symmetrize
from .sensor_fdi import N_CHANNELS, score_statistic, scaled_noise

__all__ = ["SensorBank", "BankResult", "bank_for"]


@dataclass(frozen=True, eq=False)
class BankResult:
    """One sample of the bank: state (the new packed state, for the observer to keep);
    G (6,) consistency statistic of each filter (max windowed GLR over its channels);
    T (6,) its actuator score (zeros without C_gamma); x_pred (6, n), P_pred (6, n, n)
    each filter's prediction of this sample (before its update)."""

    state: np.ndarray
    G: np.ndarray
    T: np.ndarray
    x_pred: np.ndarray
    P_pred: np.ndarray


class SensorBank:
    """Six one-channel-out state filters (module docstring) of an n-state filter with
    measurement matrix C (6, n), noise R (n_y = 6), window L samples, exclusion factor
    ``exclusion_scale``, and (dual EKF) the change test's window factor ``rho``."""

    def __init__(self, C: np.ndarray, R: np.ndarray, L: int, exclusion_scale: float,
                 rho: float = 0.96, wrap_heading: bool = True) -> None:
        self.C = np.array(C, dtype=float)
        self.n = self.C.shape[1]
        self.R = np.array(R, dtype=float)
        self.L = int(L)
        self.scale = float(exclusion_scale)
        self.rho = float(rho)
        self.wrap = bool(wrap_heading)

    def _shapes(self) -> tuple:
        c, n = N_CHANNELS, self.n
        return (("x", (c, n)), ("P", (c, n, n)), ("z", (c, self.L, c)), ("Z", (c, 3)),
                ("V", (c, 3, 3)), ("pos", ()), ("seen", ()))

    def views(self, state: np.ndarray) -> dict:
        """Named views into a packed state (one flat float array, so that the observer
        keeps it with its other values and a rejected sample leaves it unchanged):
        x (6, n), P (6, n, n) the filters' estimates, z (6, L, 6) their normalised
        innovation windows, Z (6, 3), V (6, 3, 3) their actuator score sums, pos the
        ring position, seen the samples seen."""
        out, i = {}, 0
        for name, shape in self._shapes():
            size = int(np.prod(shape))
            out[name] = state[i:i + size].reshape(shape) if shape else state[i:i + 1]
            i += size
        return out

    def initial(self, x0: np.ndarray, P0: np.ndarray) -> np.ndarray:
        """The bank before the first sample: every filter at the main filter's prior."""
        size = sum(int(np.prod(shape)) for _, shape in self._shapes())
        state = np.zeros(size)
        v = self.views(state)
        v["x"][:] = np.asarray(x0, dtype=float)
        v["P"][:] = np.asarray(P0, dtype=float)
        return state

    def step(self, state: np.ndarray, y: np.ndarray,
             predict: Callable[[np.ndarray, np.ndarray], tuple] | None,
             flagged: np.ndarray, gated: np.ndarray,
             C_gamma: np.ndarray | None = None,
             post_update: Callable[[np.ndarray, np.ndarray], tuple] | None = None
             ) -> BankResult:
        """One sample: y (6,) the measurement; ``predict(x, P) -> (x-, P-)`` the main
        filter's time update with this sample's input and linearisation (None at sample
        0: the prior is updated only); flagged (6,) bools the channels excluded from
        every filter (those the main filter excludes); gated (6,) this sample's outliers
        (out of every filter for this sample); C_gamma (6, 3) the dual EKF's actuator
        directions (None: no actuator score); ``post_update(x, P) -> (x, P)`` applied to
        each filter after its update (the aiding sensors' fusion, observers.aiding: every
        filter uses them, so that a filter without a position channel still has the
        fix). Pure: returns a new packed state."""
        C, L = self.C, self.L
        new = np.array(state, dtype=float)
        old, v = self.views(np.asarray(state, dtype=float)), self.views(new)
        pos, seen = int(old["pos"][0]), int(old["seen"][0])
        x_pred_all, P_pred_all = np.empty_like(old["x"]), np.empty_like(old["P"])
        zwin, Z, V = v["z"], v["Z"], v["V"]
        G, T = np.zeros(N_CHANNELS), np.zeros(N_CHANNELS)
        n_win = min(seen + 1, L)
        lengths = np.arange(1, n_win + 1)[:, None]
        out = flagged | gated
        for i in range(N_CHANNELS):
            if predict is None:
                x_pred, P_pred = old["x"][i], old["P"][i]
            else:
                x_pred, P_pred = predict(old["x"][i], old["P"][i])
            x_pred_all[i], P_pred_all[i] = x_pred, P_pred
            excl = out.copy()
            excl[i] = True
            R_i = scaled_noise(self.R, np.where(excl, self.scale, 1.0))
            eps = np.where(excl, 0.0, self._innovation(y, x_pred))
            K, S, S_inv = gain(P_pred, C, R_i)
            x_upd, P_upd = x_pred + K @ eps, joseph_update(P_pred, K, C, R_i)
            if post_update is not None:
                x_upd, P_upd = post_update(x_upd, P_upd)
            v["x"][i], v["P"][i] = x_upd, P_upd
            sd = np.sqrt(np.diag(S))
            zwin[i, pos] = np.where(excl, 0.0, eps / sd)
            recent = zwin[i][(pos - np.arange(n_win)) % L]           # newest first
            sums = np.cumsum(recent, axis=0)
            glr = np.max(sums ** 2 / lengths, axis=0)
            G[i] = float(np.max(np.where(flagged, 0.0, glr)))
            if C_gamma is not None:
                CtS = C_gamma.T @ S_inv
                Z[i] = self.rho * Z[i] + CtS @ eps
                V[i] = symmetrize(self.rho * self.rho * V[i] + CtS @ C_gamma)
                T[i] = score_statistic(Z[i], V[i])
        v["pos"][0], v["seen"][0] = (pos + 1) % L, seen + 1
        return BankResult(new, G, T, x_pred_all, P_pred_all)

    def hand_over(self, res: BankResult, new_excluded: np.ndarray, undated: np.ndarray,
                  x_pred: np.ndarray, P_pred: np.ndarray, eps: np.ndarray, y: np.ndarray,
                  R_scale: np.ndarray
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(x-, P-, eps, bank state) after this sample's decision: new_excluded (6,)
        bools the channels excluded from this sample on, undated (6,) those of them whose
        fault the test does not date (the mean test), eps (6,) the decision's
        innovation, y (6,) the measurement, R_scale (6,) the decision's noise factors
        (> 1: out of the update). One undated such channel hands its filter's prediction
        (which never used the channel) to the main filter's update, so that what the
        fault pushed into the estimate before the flag is dropped, and the innovation is
        taken again from it. A dated fault (stuck, noise) has been absorbed for a few
        samples only, while the filter without the channel may have dead-reckoned what
        only that channel measures (a position) since its last restart: the main
        filter's prediction stays. After any new exclusion every filter restarts from
        the main filter's prediction."""
        if not np.any(new_excluded):
            return x_pred, P_pred, eps, res.state
        if int(np.sum(new_excluded)) == 1 and np.any(new_excluded & undated):
            i = int(np.flatnonzero(new_excluded)[0])
            x_pred, P_pred = res.x_pred[i], res.P_pred[i]
            eps = np.where(R_scale > 1.0, 0.0, self._innovation(y, x_pred))
        return x_pred, P_pred, eps, self.restart(res.state, x_pred, P_pred)

    def _innovation(self, y: np.ndarray, x_pred: np.ndarray) -> np.ndarray:
        """y - C x- (6,), the heading component wrapped (as the observers')."""
        eps = y - self.C @ x_pred
        if self.wrap:
            eps[2] = wrap_angle(eps[2])
        return eps

    def restart(self, state: np.ndarray, x: np.ndarray, P: np.ndarray) -> np.ndarray:
        """A copy of the packed state with every filter at (x (n,), P (n, n)) and its
        windows cleared: after a new flag, when the filters that used the faulty channel
        have absorbed its fault, all restart from the estimate that never used it."""
        new = np.array(state, dtype=float)
        v = self.views(new)
        v["x"][:], v["P"][:] = x, P
        v["z"][:], v["Z"][:], v["V"][:] = 0.0, 0.0, 0.0
        return new

    def reset_scores(self, state: np.ndarray) -> np.ndarray:
        """A copy of the packed state with the actuator score sums and the innovation
        windows cleared (during a fast phase and after a change detection, as the main
        filter's: the innovations of the adaptation carry the actuator fault, and would
        make every filter look inconsistent, or one consistent, for a window's length
        after it)."""
        new = np.array(state, dtype=float)
        v = self.views(new)
        v["z"][:], v["Z"][:], v["V"][:] = 0.0, 0.0, 0.0
        return new



def bank_for(sensor, C: np.ndarray, R: np.ndarray, wrap_heading: bool,
             rho: float = 0.96) -> "SensorBank | None":
    """The bank of an observer with sensor FDI ``sensor`` (a SensorFDI, or None when
    off), measurement matrix C (6, n), noise R (6, 6), heading wrapping, and the change
    test's window factor rho (dual EKF); None unless ``isolation = "bank"``."""
    if sensor is None or sensor.settings.isolation != "bank":
        return None
    return SensorBank(C, R, sensor.L_bank, sensor.settings.exclusion_scale, rho,
                      wrap_heading)
