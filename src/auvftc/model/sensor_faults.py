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

:class:`SensorFaultMap` is the block the SensorFaults FMU steps: with ``kernel = "fast"``
(the default) each sample is one call of the standalone C fault core
(``standalone/c/sensor_faults_core.c`` through :mod:`auvftc.model.kernel.faults_core`,
the same streams in C), with ``kernel = "reference"`` :func:`apply_sensor_faults`, which
it equals to the last bit (tests/test_faults_core.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from ..clib import KERNELS, warn_fallback
from ..config import as_choice, as_float, check_keys
from ..errors import ConfigError, InputError
from .disturbances import MEAS_STD_THESIS
from .dynamics import STATE_NAMES
from .faults import ONSET_TOLERANCE
from .kernel.faults_core import CoreRefusal, SEED_MAX, sensor_faults_core
from .random import stream

__all__ = ["SENSOR_FAULT_TYPES", "SENSOR_CHANNELS", "SensorFault", "SensorFaultState",
           "sensor_fault_from_dict", "sensor_faults_from_table", "initial_state",
           "apply_sensor_faults", "SensorFaultMap", "MEAS_STD_THESIS"]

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


class SensorFaultMap:
    """The six channels' sensor faults as one block with its state (what the SensorFaults
    FMU steps): per sample at t, the faulty measurement of SPEC §12.

    faults: six SensorFault (channels SENSOR_CHANNELS); meas_std (6,) the channels'
    healthy noise std (>= 0, channel units); seed: the streams' seed
    (:func:`initial_state`); kernel: "fast" (default: each sample is one call of the C
    fault core, falling back to "reference" with a
    :class:`~auvftc.clib.KernelFallbackWarning` when it cannot be compiled or loaded; a
    seed beyond the core's 32 bits runs the reference, without a warning) or "reference"
    (:func:`apply_sensor_faults`, the oracle the core equals to the last bit, random
    draws included). ``kernel`` / ``kernel_note`` say which path runs and why (the note
    names the core's library). Raises ConfigError for a bad configuration (the same
    checks and messages on both paths).

    Picklable (the FMU's state): the core pickles as its struct's bytes; restored in a
    process without its library, the block continues on the reference path from the
    core's streams and frozen values (warned).
    """

    def __init__(self, faults: Sequence[SensorFault], meas_std: np.ndarray, seed: int,
                 kernel: str = "fast") -> None:
        as_choice(kernel, "kernel", KERNELS)
        faults = tuple(faults)
        if len(faults) != 6 or not all(isinstance(f, SensorFault) for f in faults):
            raise ConfigError(f"'faults' must be 6 SensorFault ({', '.join(SENSOR_CHANNELS)}), "
                              f"got {faults!r}")
        std = np.array(meas_std, dtype=float).reshape(-1)
        if std.shape != (6,):
            raise ConfigError(f"'meas_std' must be 6 values, got {std.tolist()}")
        for c, v in zip(SENSOR_CHANNELS, std):
            as_float(float(v), f"meas_std.{c}", lo=0.0)
        self.faults, self.meas_std, self.seed = faults, std, int(seed)
        #: the path that runs ("fast": the C fault core, or "reference") and why
        self.kernel, self.kernel_note = "reference", f"kernel = {kernel!r}"
        self._core = None
        self._state = None
        if kernel == "fast":
            if not 0 <= self.seed <= SEED_MAX:   # no compiled path for it: not a fallback
                self.kernel_note = (f"the sensor fault core's seed is 32-bit: seed = "
                                    f"{self.seed} runs in Python")
            else:
                self._core, why = sensor_faults_core(
                    [SENSOR_FAULT_TYPES.index(f.type) for f in faults],
                    [f.onset for f in faults], [f.magnitude for f in faults],
                    [f.rate for f in faults], [f.duration for f in faults], std, self.seed)
                if self._core is None:
                    warn_fallback("sensor fault core", why)
                    self.kernel_note = f"fast kernel unavailable: {why}"
                else:
                    self.kernel, self.kernel_note = "fast", why   # names the library
        if self._core is None:
            self._state = initial_state(self.seed)

    def state(self) -> SensorFaultState:
        """The state between samples (held values, frozen flags, the streams at their
        position): the reference path's own, or read from the core's struct (a copy)."""
        if self._core is not None:
            return SensorFaultState(*self._core.reference_state())
        return self._state

    def _drop_core(self) -> None:
        """The core's library is gone (a state restored in a process without it):
        continue on the reference path from the core's state (warned once)."""
        why = self._core.why_unavailable()
        self._state = self.state()
        self._core = None
        warn_fallback("sensor fault core", why)
        self.kernel, self.kernel_note = "reference", f"fast kernel unavailable: {why}"

    def step(self, y_true: np.ndarray, t: float
             ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """One sample at t [s] of the healthy measurement y_true (6,) -> (faulty y (6,),
        fault signal f = y - y_true (6,), active (6,) bools): fresh arrays; the streams
        advance as :func:`apply_sensor_faults` says.

        Raises InputError for a y_true that is not 6 finite values, ConfigError if the
        faulty measurement is not finite (a fault's magnitude overflowed it); the same
        messages on both paths. The state is then unchanged (on the reference path the
        streams of a noise or outlier channel have moved on; the core's have not).
        """
        y = np.asarray(y_true, dtype=float)
        if y.shape != (6,):
            raise InputError(f"'y_true' must be 6 finite values, got {y.tolist()}")
        if self._core is not None:
            try:
                out = self._core.step(y, float(t))
            except CoreRefusal as exc:
                kind = InputError if not np.isfinite(y).all() else ConfigError
                raise kind(str(exc)) from None
            if out is not None:
                return out[:6].copy(), out[6:12].copy(), out[12:] != 0.0
            self._drop_core()
        for c, v in zip(SENSOR_CHANNELS, y):
            if not math.isfinite(v):
                raise InputError(f"input 'y_true.{c}' = {float(v)} is not finite")
        out, f, active, state = apply_sensor_faults(y, t, self.faults, self.meas_std,
                                                    self._state)
        if not np.all(np.isfinite(out)):
            raise ConfigError(f"faulty measurement not finite at t = {t}: {out.tolist()}")
        self._state = state
        return out, f, active
