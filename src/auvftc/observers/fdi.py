"""Fault detection and isolation on the dual EKF's effectiveness estimate (docs/observers.md).

Per actuator i the test statistic is the estimated loss ``l_i = 1 - gamma_hat_i`` and its
standard deviation ``s_i = sqrt(P_gamma_ii)`` (P_gamma: the covariance of gamma_hat,
output as ``Pw_diag``). The condition

    c_i(k) = (l_i > threshold)  and  (l_i > k_sigma * s_i)

must hold on ``hold`` consecutive samples (``hold = max(1, round(hold_time / Ts))``) for
actuator i to be flagged "fault detected"; the detection time ``t_d,i`` is the time of
the sample that completes the run (the moment a real system would know). The first term
fixes the smallest loss that counts as a fault; the second makes the test ignore an
estimate that is not yet (or no longer) backed by data — while the filter is converging
from ``Pw0`` and while an actuator is not excited, P_gamma is large and nothing is
flagged.
With ``latch`` (default) a flag stays raised until ``reset()``; otherwise it is cleared
after the condition has been false for ``hold`` samples (and ``t_d`` then is the time of
the latest detection). Isolation is per channel by construction: each actuator has its
own gamma.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from ..config import as_float
from ..errors import ConfigError
from ..settings import SettingsMixin

__all__ = ["FDISettings", "FaultDetector", "NOT_DETECTED"]

#: detection_time value of an actuator without a detected fault (never NaN).
NOT_DETECTED = -1.0


@dataclass(frozen=True)
class FDISettings(SettingsMixin):
    """threshold: smallest loss 1 - gamma_hat that is a fault [-]; k_sigma: the loss must
    exceed k_sigma standard deviations sqrt(P_gamma_ii); hold_time [s] the condition must
    hold; latch: keep a flag raised once detected; enabled: run the test at all."""

    threshold: float = 0.1
    k_sigma: float = 3.0
    hold_time: float = 1.0
    latch: bool = True
    enabled: bool = True

    section: ClassVar[str] = "fdi"

    def __post_init__(self) -> None:
        as_float(self.threshold, "fdi.threshold", lo=0.0, hi=1.0, lo_open=True)
        as_float(self.k_sigma, "fdi.k_sigma", lo=0.0)
        as_float(self.hold_time, "fdi.hold_time", lo=0.0)
        for key in ("latch", "enabled"):
            if not isinstance(getattr(self, key), bool):
                raise ConfigError(f"'fdi.{key}' must be true or false, "
                                  f"got {getattr(self, key)!r}")
        object.__setattr__(self, "threshold", float(self.threshold))
        object.__setattr__(self, "k_sigma", float(self.k_sigma))
        object.__setattr__(self, "hold_time", float(self.hold_time))


class FaultDetector:
    """The per-actuator test of the module docstring, one sample at a time."""

    def __init__(self, settings: FDISettings, Ts: float) -> None:
        self.settings = settings
        self.Ts = float(Ts)
        self.hold = max(1, int(round(settings.hold_time / self.Ts)))
        self.reset()

    def reset(self) -> None:
        self._count = [0, 0, 0]          # consecutive samples with c_i true
        self._clear = [0, 0, 0]          # consecutive samples with c_i false
        self.detected = [False, False, False]
        self.detection_time = [NOT_DETECTED] * 3

    def step(self, t: float, gamma_hat: np.ndarray, P_gamma_diag: np.ndarray
             ) -> tuple[tuple[bool, bool, bool], tuple[float, float, float]]:
        """Update with the estimate gamma_hat (3,) and the diagonal of its covariance
        P_gamma (3,) at time t [s]; returns (detected, detection_time)."""
        st = self.settings
        if st.enabled:
            for i in range(3):
                loss = 1.0 - float(gamma_hat[i])
                sd = math.sqrt(max(float(P_gamma_diag[i]), 0.0))
                if loss > st.threshold and loss > st.k_sigma * sd:
                    self._count[i] += 1
                    self._clear[i] = 0
                else:
                    self._count[i] = 0
                    self._clear[i] += 1
                if not self.detected[i] and self._count[i] >= self.hold:
                    self.detected[i] = True
                    self.detection_time[i] = float(t)
                elif self.detected[i] and not st.latch and self._clear[i] >= self.hold:
                    self.detected[i] = False
        return (tuple(bool(d) for d in self.detected),
                tuple(float(v) if math.isfinite(v) else NOT_DETECTED
                      for v in self.detection_time))
