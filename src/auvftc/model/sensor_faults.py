"""Sensor faults (SPEC §12, beyond the thesis): per measured channel, with onset, seeded.

The measured channels are the state ``y = [x, y, psi, u, v, r]`` (SPEC §1, C = I6). Each
channel i has one fault; with ``y_i`` the healthy measurement (true value plus the
plant's noise) at time t [s] and the fault active for onset <= t < onset + duration:

| type      | faulty measurement                                                   |
|-----------|----------------------------------------------------------------------|
| "none"    | y_i                                                                  |
| "bias"    | y_i + magnitude                                   (unit of channel i) |
| "drift"   | y_i + magnitude (t - onset)                   (magnitude: unit/s)    |
| "freeze"  | the value y_i had at the first sample of the fault, held (stuck)     |
| "noise"   | y_i + sigma_i sqrt(magnitude^2 - 1) n, n ~ N(0, 1): the total noise   |
|           | std becomes magnitude x sigma_i (sigma_i = ``meas_std`` of channel i)|
| "outlier" | y_i + s magnitude with probability ``rate`` per sample, s = +-1       |

The fault signal is ``f_i = faulty_i - y_i`` (what the metrics compare estimates with);
before onset and after onset + duration it is 0 and the channel is healthy. Every random
draw comes from the channel's own stream (:class:`auvftc.model.random.Stream` seeded with
numpy's SeedSequence of [seed, channel]; SPEC §1 "Random streams"), so the realisation of
one channel does not depend on the faults of the others. A sample
that starts within ONSET_TOLERANCE of an onset counts as at the onset (as for actuator
faults, SPEC §2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from ..config import as_choice, as_float, check_keys
from ..errors import ConfigError
from .disturbances import MEAS_STD_THESIS
from .dynamics import STATE_NAMES
from .faults import ONSET_TOLERANCE
from .random import stream

__all__ = ["SENSOR_FAULT_TYPES", "SENSOR_CHANNELS", "SensorFault", "SensorFaultState",
           "sensor_fault_from_dict", "sensor_faults_from_table", "initial_state",
           "apply_sensor_faults", "MEAS_STD_THESIS"]

SENSOR_FAULT_TYPES = ("none", "bias", "drift", "freeze", "noise", "outlier")
#: the measured channels, in the order of y (SPEC §1)
SENSOR_CHANNELS = STATE_NAMES
_KEYS = ("type", "onset", "magnitude", "rate", "duration")


@dataclass(frozen=True)
class SensorFault:
    """Fault of one measured channel (SPEC §12).

    type: one of SENSOR_FAULT_TYPES; onset [s]; duration [s] (> 0, inf: permanent);
    magnitude: bias [channel unit], drift rate [unit/s], noise std factor [-] (>= 1) or
    outlier size [unit] (>= 0); rate: outlier probability per sample, in [0, 1].
    """

    type: str = "none"
    onset: float = 0.0
    magnitude: float = 0.0
    rate: float = 0.0
    duration: float = math.inf

    def __post_init__(self) -> None:
        as_choice(self.type, "type", SENSOR_FAULT_TYPES)
        as_float(self.onset, "onset", lo=0.0)
        as_float(self.duration, "duration", lo=0.0, lo_open=True, allow_inf=True)
        as_float(self.rate, "rate", lo=0.0, hi=1.0)
        if self.type == "noise":
            as_float(self.magnitude, "magnitude", lo=1.0)
        elif self.type == "outlier":
            as_float(self.magnitude, "magnitude", lo=0.0)
        else:
            as_float(self.magnitude, "magnitude")

    def active(self, t: float) -> bool:
        """The fault acts at time t [s]."""
        return (self.type != "none" and t >= self.onset - ONSET_TOLERANCE
                and t < self.onset + self.duration - ONSET_TOLERANCE)


def sensor_fault_from_dict(data: Mapping[str, Any], where: str = "sensor fault"
                           ) -> SensorFault:
    """A SensorFault from a TOML table with keys of SensorFault (strict: an unknown key
    or a bad value is a ConfigError naming ``where`` and the key)."""
    if not isinstance(data, Mapping):
        raise ConfigError(f"'{where}' must be a table with keys {', '.join(_KEYS)}, "
                          f"got {data!r}")
    check_keys(data, _KEYS, where)
    try:
        return SensorFault(**dict(data))
    except ConfigError as exc:
        raise ConfigError(f"{where}: {exc}".replace(": '", f": '{where}.", 1)) from exc


def sensor_faults_from_table(table: Mapping[str, Any], where: str = "sensors"
                             ) -> tuple[SensorFault, ...]:
    """Six SensorFaults (one per channel of SENSOR_CHANNELS) from a table
    channel name -> fault table; channels not named are healthy."""
    if not isinstance(table, Mapping):
        raise ConfigError(f"'{where}' must be a table of channel = {{fault}}, channels "
                          f"{', '.join(SENSOR_CHANNELS)}; got {table!r}")
    check_keys(table, SENSOR_CHANNELS, where)
    return tuple(sensor_fault_from_dict(table[c], f"{where}.{c}") if c in table
                 else SensorFault() for c in SENSOR_CHANNELS)


@dataclass(frozen=True, eq=False)
class SensorFaultState:
    """What the fault model remembers between samples: held (6,) the frozen values,
    frozen (6,) bools (held is set), rngs: one random stream
    (:class:`auvftc.model.random.Stream`) per channel."""

    held: np.ndarray
    frozen: np.ndarray
    rngs: tuple


def initial_state(seed: int) -> SensorFaultState:
    """The state before the first sample; one stream per channel i from ``seed``: that of
    ``numpy.random.SeedSequence([seed, i])``."""
    rngs = tuple(stream([int(seed), i]) for i in range(len(SENSOR_CHANNELS)))
    return SensorFaultState(np.zeros(6), np.zeros(6, dtype=bool), rngs)


def apply_sensor_faults(y: np.ndarray, t: float, faults: Sequence[SensorFault],
                        meas_std: np.ndarray, state: SensorFaultState
                        ) -> tuple[np.ndarray, np.ndarray, np.ndarray, SensorFaultState]:
    """One sample (SPEC §12): healthy measurement y (6,) at time t [s] -> (faulty y (6,),
    fault signal f = faulty - y (6,), active (6,) bools, new state). ``meas_std`` (6,)
    the channels' healthy noise std (for "noise"). The streams of ``state`` advance (one
    normal draw for "noise", two uniforms -- the hit, then the sign -- for "outlier", per
    active sample); held values are copied, never changed in place."""
    out = np.array(y, dtype=float)
    held = state.held.copy()
    frozen = state.frozen.copy()
    active = np.zeros(6, dtype=bool)
    for i, flt in enumerate(faults):
        if not flt.active(t):
            frozen[i] = False          # a later fault of the channel freezes anew
            continue
        active[i] = True
        rng = state.rngs[i]
        if flt.type == "bias":
            out[i] = y[i] + flt.magnitude
        elif flt.type == "drift":
            out[i] = y[i] + flt.magnitude * max(0.0, t - flt.onset)
        elif flt.type == "freeze":
            if not frozen[i]:
                held[i], frozen[i] = y[i], True
            out[i] = held[i]
        elif flt.type == "noise":
            extra = float(meas_std[i]) * math.sqrt(flt.magnitude ** 2 - 1.0)
            out[i] = y[i] + extra * rng.standard_normal()
        elif flt.type == "outlier":
            hit = rng.random() < flt.rate
            sign = 1.0 if rng.random() < 0.5 else -1.0
            out[i] = y[i] + (sign * flt.magnitude if hit else 0.0)
    return out, out - np.asarray(y, dtype=float), active, \
        SensorFaultState(held, frozen, state.rngs)
