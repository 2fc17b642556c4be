"""Actuator faults (SPEC §2, thesis eq. 2.22–2.23), per actuator, with onset and ramp.

| type       | applied input (after onset, fully developed)                  |
|------------|---------------------------------------------------------------|
| "none"     | tau_i                                                          |
| "loe"      | gamma_i tau_i, 0 < gamma_i < 1 (loss of effectiveness)         |
| "float"    | 0                                                              |
| "lock"     | lock_value_i (lock-in-place, a constant within the limits)     |
| "hardover" | tau_min_i or tau_max_i (``hardover = "min" | "max"``)          |

An incipient fault develops over ``ramp`` seconds: with the blend
s(t) = clip((t - onset) / ramp, 0, 1) (s = 1 for t >= onset when ramp = 0), the applied
input is (1 - s) tau_i + s faulty_i(tau_i). Before onset every actuator is healthy;
a step starting within ONSET_TOLERANCE of the onset counts as at the onset.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from ..config import as_choice, as_float, check_keys
from ..errors import ConfigError

FAULT_TYPES = ("none", "loe", "float", "lock", "hardover")
HARDOVER_SIDES = ("max", "min")
#: A step that starts within this time [s] of an onset counts as at the onset, so that
#: t = k Ts computed in floating point switches at the intended step.
ONSET_TOLERANCE = 1e-9


@dataclass(frozen=True)
class ActuatorFault:
    """Fault of one actuator. onset, ramp [s]; lock_value in the actuator's unit."""

    type: str = "none"
    gamma: float = 1.0
    lock_value: float = 0.0
    hardover: str = "max"
    onset: float = 0.0
    ramp: float = 0.0

    def __post_init__(self) -> None:
        as_choice(self.type, "type", FAULT_TYPES)
        as_choice(self.hardover, "hardover", HARDOVER_SIDES)
        as_float(self.onset, "onset", lo=0.0)
        as_float(self.ramp, "ramp", lo=0.0)
        as_float(self.lock_value, "lock_value")
        if self.type == "loe":
            as_float(self.gamma, "gamma", lo=0.0, hi=1.0, lo_open=True, hi_open=False)
        else:
            as_float(self.gamma, "gamma", lo=0.0, hi=1.0)

    def blend(self, t: float) -> float:
        """Development s(t) in [0, 1] of the fault at time t [s]."""
        if self.type == "none" or t < self.onset - ONSET_TOLERANCE:
            return 0.0
        if self.ramp == 0.0:
            return 1.0
        return min(1.0, max(0.0, t - self.onset) / self.ramp)

    def faulty_value(self, tau_i: float, tau_min_i: float, tau_max_i: float) -> float:
        """The fully developed faulty input for a commanded tau_i."""
        if self.type == "loe":
            return self.gamma * tau_i
        if self.type == "float":
            return 0.0
        if self.type == "lock":
            return self.lock_value
        if self.type == "hardover":
            return tau_max_i if self.hardover == "max" else tau_min_i
        return tau_i

    def effectiveness(self, t: float) -> float:
        """The multiplicative effectiveness the dual EKF estimates (the 'true gamma').

        1 when healthy, the ramped gamma for LOE, and the ramped 0 for float, lock and
        hard-over (there the command has no effect on the applied input).
        """
        s = self.blend(t)
        target = {"none": 1.0, "loe": self.gamma}.get(self.type, 0.0)
        return (1.0 - s) + s * target


def fault_from_dict(data: Mapping[str, Any], where: str = "fault") -> ActuatorFault:
    """An ActuatorFault from a TOML table with keys of ActuatorFault."""
    keys = ("type", "gamma", "lock_value", "hardover", "onset", "ramp")
    check_keys(data, keys, where)
    try:
        return ActuatorFault(**dict(data))
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}") from exc


def check_fault_limits(faults: Sequence[ActuatorFault], tau_min: np.ndarray,
                       tau_max: np.ndarray) -> None:
    """Lock values must lie within the actuator limits (SPEC §2)."""
    for i, flt in enumerate(faults):
        if flt.type == "lock" and not tau_min[i] <= flt.lock_value <= tau_max[i]:
            raise ConfigError(
                f"actuator {i + 1}: 'lock_value' {flt.lock_value} outside the limits "
                f"[{tau_min[i]}, {tau_max[i]}]")


def apply_faults(tau_cmd: np.ndarray, t: float, faults: Sequence[ActuatorFault],
                 tau_min: np.ndarray, tau_max: np.ndarray) -> np.ndarray:
    """Applied input (3,) for the commanded tau_cmd (3,) at time t [s] (eq. 2.22–2.23)."""
    out = np.empty(3)
    for i, flt in enumerate(faults):
        s = flt.blend(t)
        tau_i = float(tau_cmd[i])
        out[i] = tau_i if s == 0.0 else (
            (1.0 - s) * tau_i + s * flt.faulty_value(tau_i, tau_min[i], tau_max[i]))
    return out


def effectiveness(t: float, faults: Sequence[ActuatorFault]) -> np.ndarray:
    """True effectiveness gamma (3,) at time t [s] (see ActuatorFault.effectiveness)."""
    return np.array([flt.effectiveness(t) for flt in faults])


def loe_faults(gamma: Sequence[float], onset: float = 0.0, ramp: float = 0.0) -> tuple:
    """Three LOE faults diag(gamma) from one onset (the thesis scenarios G1–G6)."""
    return tuple(ActuatorFault(type="none") if math.isclose(g, 1.0) else
                 ActuatorFault(type="loe", gamma=float(g), onset=onset, ramp=ramp)
                 for g in gamma)
