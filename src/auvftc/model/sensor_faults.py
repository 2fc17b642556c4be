"""Sensor faults (SPEC §12, beyond the thesis): per measured channel, with onset, seeded.

The measured channels are the state ``y = [x, y, psi, u, v, r]`` (SPEC §1, C = I6) and,
when the plant's aiding suite is on, the aiding channels ``fix_x``, ``fix_y`` (the
acoustic position fix, m) and ``heading2`` (the gyro heading, rad): channels 6, 7, 8 of
:data:`ALL_SENSOR_CHANNELS`. Each channel i has one fault; with ``y_i`` the healthy
measurement (true value plus the plant's noise) at time t [s] and the fault active for
onset <= t < onset + duration:

| type      | faulty measurement                                                   |
|-----------|----------------------------------------------------------------------|
| "none"    | y_i                                                                  |
| "bias"    | y_i + magnitude                                   (unit of channel i) |
| "drift"   | y_i + magnitude (t - onset)                   (magnitude: unit/s)    |
| "freeze"  | the value y_i had at the first sample of the fault, held (stuck)     |
| "noise"   | y_i + sigma_i sqrt(magnitude^2 - 1) n, n ~ N(0, 1): the total noise   |
|           | std becomes magnitude x sigma_i (sigma_i = ``meas_std`` of channel i;|
|           | ``fix_std`` for fix_x, fix_y, ``heading2_std`` for heading2)         |
| "outlier" | y_i + s magnitude with probability ``rate`` per sample, s = +-1       |
| "dropout" | fix_x, fix_y only: the fix is not delivered (``fix_valid`` false;     |
|           | both coordinates, one acoustic fix); magnitude and rate unused       |

The fault signal is ``f_i = faulty_i - y_i`` (what the metrics compare estimates with);
before onset and after onset + duration it is 0 and the channel is healthy. Every random
draw comes from the channel's own stream (:class:`auvftc.model.random.Stream` seeded with
numpy's SeedSequence of [seed, channel], channel 0..8; SPEC §1 "Random streams"), so the
realisation of one channel does not depend on the faults of the others, and a draw is
taken only when it applies (an active noise or outlier fault on a sample, or on a fix). A
sample that starts within ONSET_TOLERANCE of an onset counts as at the onset (as for
actuator faults, SPEC §2).

**The fix channels act per delivered fix** (:func:`apply_aiding_faults`): a fix is a
sample with ``fix_valid`` true, and its time of validity ``fix_t`` (not the sample time)
is the fault clock -- active if onset <= fix_t < onset + duration, drift
``magnitude (fix_t - onset)``; "freeze" holds the first faulty fix; noise and outlier
draw once per fix. Between fixes nothing happens: no draw, and the outputs hold the last
delivered (faulty) fix, its fault signal and active flags, as the plant holds its fix
output; before the first delivered fix they are 0 (the plant's convention). Two healthy
fix channels ("none") pass the fix input through unchanged whatever it is. heading2 is
sampled like the state channels (the sample time t is its clock).

:class:`SensorFaultMap` is the block the SensorFaults FMU steps: with ``kernel = "fast"``
(the default) each sample of the six state channels is one call of the standalone C
fault core (``standalone/c/sensor_faults_core.c`` through
:mod:`auvftc.model.kernel.faults_core`, the same streams in C), with ``kernel =
"reference"`` :func:`apply_sensor_faults`, which it equals to the last bit
(tests/test_faults_core.py). The aiding channels (:meth:`SensorFaultMap.step_aiding`)
run the Python reference :func:`apply_aiding_faults` here (the fast path's library entry
points have the six state channels; the standalone FMU's C core has the aiding channels
too, bit for bit); the streams are per channel, so the split is exact.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Mapping, NamedTuple, Sequence

import numpy as np

from ..clib import KERNELS, warn_fallback
from ..config import as_choice, as_float, check_keys
from ..errors import ConfigError, InputError
from .disturbances import MEAS_STD_THESIS
from .dynamics import STATE_NAMES
from .faults import ONSET_TOLERANCE
from .kernel.faults_core import CoreRefusal, SEED_MAX, sensor_faults_core
from .random import Stream, stream

if TYPE_CHECKING:                  # model.aiding is imported where a sample is built
    from .aiding import AidingSample

__all__ = ["SENSOR_FAULT_TYPES", "FIX_FAULT_TYPES", "SENSOR_CHANNELS", "AIDING_CHANNELS",
           "ALL_SENSOR_CHANNELS", "DROPOUT_CHANNELS", "channel_fault_types", "SensorFault",
           "SensorFaultState", "AidingFaultState", "sensor_fault_from_dict",
           "sensor_faults_from_table", "initial_state", "initial_aiding_state",
           "apply_sensor_faults", "apply_aiding_faults", "SensorFaultMap",
           "MEAS_STD_THESIS", "FIX_STD", "HEADING2_STD"]

#: the fault types of the state channels and heading2, in the order of the C fault
#: core's codes (standalone/c/sensor_faults_core.h)
SENSOR_FAULT_TYPES = ("none", "bias", "drift", "freeze", "noise", "outlier")
#: the fault types of the fix channels: those and "dropout" (a lost acoustic fix)
FIX_FAULT_TYPES = SENSOR_FAULT_TYPES + ("dropout",)
#: the measured channels, in the order of y (SPEC §1)
SENSOR_CHANNELS = STATE_NAMES
#: the aiding channels (the plant's aiding suite): channels 6, 7, 8
AIDING_CHANNELS = ("fix_x", "fix_y", "heading2")
#: every channel a fault may be given on, in channel-index order (index = stream id)
ALL_SENSOR_CHANNELS = SENSOR_CHANNELS + AIDING_CHANNELS
#: the channels "dropout" is allowed on (one fix: dropping either drops both)
DROPOUT_CHANNELS = ("fix_x", "fix_y")
#: default healthy noise std of the fix [m] and of the gyro heading [rad] (the plant's
#: fix_std and heading2_std defaults): what a "noise" fault on them scales
FIX_STD, HEADING2_STD = 0.3, 0.002
_KEYS = ("type", "onset", "magnitude", "rate", "duration")


def channel_fault_types(channel: str) -> tuple[str, ...]:
    """The fault types allowed on ``channel`` (a name of ALL_SENSOR_CHANNELS)."""
    return FIX_FAULT_TYPES if channel in DROPOUT_CHANNELS else SENSOR_FAULT_TYPES


def _check_channel_type(kind: Any, key: str, channel: str) -> None:
    """ConfigError if ``kind`` is not a fault type of ``channel`` (``key`` names it)."""
    choices = channel_fault_types(channel)
    if kind not in choices:
        hint = (f" (dropout, a lost acoustic fix, is a fault of "
                f"{' and '.join(DROPOUT_CHANNELS)} only)" if kind == "dropout" else "")
        raise ConfigError(f"'{key}' must be one of {', '.join(choices)}; got {kind!r}{hint}")


@dataclass(frozen=True)
class SensorFault:
    """Fault of one measured channel (SPEC §12).

    type: one of FIX_FAULT_TYPES ("dropout" only on the fix channels: checked where the
    channel is known, :func:`sensor_faults_from_table`, :class:`SensorFaultMap`);
    onset [s]; duration [s] (> 0, inf: permanent); magnitude: bias [channel unit], drift
    rate [unit/s], noise std factor [-] (>= 1) or outlier size [unit] (>= 0), unused by
    dropout; rate: outlier probability per sample (per fix on the fix channels), in
    [0, 1].
    """

    type: str = "none"
    onset: float = 0.0
    magnitude: float = 0.0
    rate: float = 0.0
    duration: float = math.inf

    def __post_init__(self) -> None:
        as_choice(self.type, "type", FIX_FAULT_TYPES)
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
    """Nine SensorFaults (one per channel of ALL_SENSOR_CHANNELS: the six state
    channels, then fix_x, fix_y, heading2) from a table channel name -> fault table;
    channels not named are healthy. A type the channel does not have ("dropout" but on
    fix_x, fix_y) is a ConfigError naming the channel's key."""
    allowed = (f"{', '.join(sorted(SENSOR_CHANNELS))} and the aiding channels "
               f"{', '.join(AIDING_CHANNELS)}")
    if not isinstance(table, Mapping):
        raise ConfigError(f"'{where}' must be a table of channel = {{fault}}, channels "
                          f"{', '.join(ALL_SENSOR_CHANNELS)}; got {table!r}")
    for key in table:
        if key not in ALL_SENSOR_CHANNELS:
            # the state channels first, as the six-channel message listed them
            raise ConfigError(f"{where}: unknown key '{key}'; allowed keys: {allowed}")
    faults = []
    for c in ALL_SENSOR_CHANNELS:
        if c not in table:
            faults.append(SensorFault())
            continue
        data = table[c]
        if isinstance(data, Mapping) and "type" in data and set(data) <= set(_KEYS):
            _check_channel_type(data["type"], f"{where}.{c}.type", c)
        faults.append(sensor_fault_from_dict(data, f"{where}.{c}"))
    return tuple(faults)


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
    fault signal f = faulty - y (6,), active (6,) bools, new state). ``faults``: the six
    state channels' (nine may be given, ALL_SENSOR_CHANNELS: the aiding channels' three
    are :func:`apply_aiding_faults`'s and ignored here). ``meas_std`` (6,) the channels'
    healthy noise std (for "noise"). The streams of ``state`` advance (one normal draw for
    "noise", two uniforms -- the hit, then the sign -- for "outlier", per active sample);
    held values are copied, never changed in place. ConfigError for an active "dropout"
    (a fault of the fix channels only)."""
    out = np.array(y, dtype=float)
    held = state.held.copy()
    frozen = state.frozen.copy()
    active = np.zeros(6, dtype=bool)
    for i, flt in enumerate(faults[:6]):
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
        else:
            _check_channel_type(flt.type, f"faults[{i}].type ({SENSOR_CHANNELS[i]})",
                                SENSOR_CHANNELS[i])
    return out, out - np.asarray(y, dtype=float), active, \
        SensorFaultState(held, frozen, state.rngs)


# ---- the aiding channels ------------------------------------------------------------

class AidingFaultState(NamedTuple):
    """What the aiding channels' fault model remembers between samples (immutable:
    :func:`apply_aiding_faults` returns a new one and never changes this one, its streams
    included).

    held (3,): the frozen values of fix_x, fix_y [m] and heading2 [rad]; frozen (3,):
    held is set; out (3,): the last delivered output fix (x [m], y [m], its time of
    validity t [s]), 0 before the first; signal (2,): that fix's fault signal
    (faulty - true) of fix_x, fix_y [m]; fix_active (2,): the fix channels' faults acted
    on the last fix received; rngs: the streams of fix_x, fix_y, heading2 (channels 6, 7,
    8: SeedSequence([seed, 6]) ...).
    """

    held: tuple
    frozen: tuple
    out: tuple
    signal: tuple
    fix_active: tuple
    rngs: tuple


def initial_aiding_state(seed: int) -> AidingFaultState:
    """The aiding channels' state before the first sample: nothing frozen or delivered;
    channel i = 6, 7, 8 draws from ``numpy.random.SeedSequence([seed, i])``."""
    first = len(SENSOR_CHANNELS)
    rngs = tuple(stream([int(seed), first + j]) for j in range(len(AIDING_CHANNELS)))
    return AidingFaultState((0.0, 0.0, 0.0), (False, False, False), (0.0, 0.0, 0.0),
                            (0.0, 0.0), (False, False), rngs)


def _fork(rng: Stream) -> Stream:
    """A copy of ``rng`` at its position (drawn from instead of the state's own, so
    that the state passed in never changes)."""
    twin = Stream.__new__(Stream)
    twin.__setstate__(rng.__getstate__())
    return twin


def _fault_value(flt: SensorFault, value: float, clock: float, std: float, held: float,
                 frozen: bool, rng: Stream) -> tuple[float, float, bool]:
    """One active fault of bias, drift, freeze, noise, outlier on one value at its
    clock [s] (a fix's time of validity, or the sample time): (faulty value, held,
    frozen); ``rng`` draws as for the state channels (noise: one normal; outlier: the
    hit's uniform, then the sign's)."""
    if flt.type == "bias":
        return value + flt.magnitude, held, frozen
    if flt.type == "drift":
        return value + flt.magnitude * max(0.0, clock - flt.onset), held, frozen
    if flt.type == "freeze":
        if not frozen:
            held, frozen = value, True
        return held, held, frozen
    if flt.type == "noise":
        extra = std * math.sqrt(flt.magnitude ** 2 - 1.0)
        return value + extra * rng.standard_normal(), held, frozen
    # outlier
    hit = rng.random() < flt.rate
    sign = 1.0 if rng.random() < 0.5 else -1.0
    return value + (sign * flt.magnitude if hit else 0.0), held, frozen


def apply_aiding_faults(aid: "AidingSample", t: float, faults: Sequence[SensorFault],
                        fix_std: float, heading2_std: float, state: AidingFaultState
                        ) -> tuple["AidingSample", np.ndarray, np.ndarray, AidingFaultState]:
    """One sample of the aiding channels at time t [s] (docs/sensor_faults.md §1).

    aid: the healthy :class:`~auvftc.model.aiding.AidingSample` (fix_x, fix_y [m], fix_t
    [s] its time of validity, fix_valid: a new fix is delivered at this sample, heading2
    [rad]); faults: the three SensorFault of fix_x, fix_y, heading2 (AIDING_CHANNELS);
    fix_std [m], heading2_std [rad]: the healthy noise std a "noise" fault scales.
    Returns (faulty AidingSample, fault signal f (3,) = faulty - healthy [m, m, rad],
    active (3,) bools, new state).

    The fix channels act per delivered fix, the fix's ``fix_t`` the fault clock: on a
    valid fix each active fault applies to its coordinate; an active "dropout" on either
    channel drops the fix (``fix_valid`` false, the outputs hold the last delivered fix;
    the other channel's fault does not see the lost fix: no draw, no freeze). Between
    fixes (``fix_valid`` false) nothing is drawn or changed: the outputs hold the last
    delivered faulty fix (0 before the first), its signal and the active flags of the
    last fix received. Two "none" fix channels pass the fix input through as it is.
    heading2 is one sample at t like a state channel (:func:`apply_sensor_faults`).
    Draws only where they apply, from the channel's own stream; ``state`` is never
    changed (its streams neither: the drawing ones are copied). ConfigError for a type a
    channel does not have ("dropout" on heading2).
    """
    from .aiding import AidingSample    # here: model.aiding may build on this module

    flt_x, flt_y, flt_h = faults
    held, frozen = list(state.held), list(state.frozen)
    rngs = list(state.rngs)
    out, signal, fix_active = state.out, state.signal, state.fix_active
    fix_x, fix_y, fix_t = float(aid.fix_x), float(aid.fix_y), float(aid.fix_t)
    valid = bool(aid.fix_valid)
    if flt_x.type == "none" and flt_y.type == "none":
        # healthy: the input as it is (a held fix included), nothing remembered
        new_fix = (fix_x, fix_y, fix_t, valid)
        f_fix, fix_active = (0.0, 0.0), (False, False)
    elif not valid:
        new_fix = (out[0], out[1], out[2], False)
        f_fix = signal
    else:
        acts = (flt_x.active(fix_t), flt_y.active(fix_t))
        for j in (0, 1):
            if not acts[j]:
                frozen[j] = False      # a later fault of the channel freezes anew
        fix_active = acts
        if any(a and flt.type == "dropout" for a, flt in zip(acts, (flt_x, flt_y))):
            new_fix = (out[0], out[1], out[2], False)
            f_fix = signal
        else:
            values = [fix_x, fix_y]
            for j, (flt, value) in enumerate(zip((flt_x, flt_y), (fix_x, fix_y))):
                if acts[j]:
                    if flt.type in ("noise", "outlier"):
                        rngs[j] = _fork(rngs[j])
                    values[j], held[j], frozen[j] = _fault_value(
                        flt, value, fix_t, fix_std, held[j], frozen[j], rngs[j])
            out = (values[0], values[1], fix_t)
            signal = f_fix = (values[0] - fix_x, values[1] - fix_y)
            new_fix = (values[0], values[1], fix_t, True)
    h_true = float(aid.heading2)
    h_out, h_active = h_true, flt_h.active(t)
    if not h_active:
        frozen[2] = False
    elif flt_h.type == "dropout":
        _check_channel_type(flt_h.type, "faults[2].type (heading2)", AIDING_CHANNELS[2])
    else:
        if flt_h.type in ("noise", "outlier"):
            rngs[2] = _fork(rngs[2])
        h_out, held[2], frozen[2] = _fault_value(flt_h, h_true, t, heading2_std, held[2],
                                                 frozen[2], rngs[2])
    sample = AidingSample(new_fix[0], new_fix[1], new_fix[2], new_fix[3], h_out)
    f = np.array([f_fix[0], f_fix[1], h_out - h_true])
    active = np.array([fix_active[0], fix_active[1], h_active], dtype=bool)
    return sample, f, active, AidingFaultState(tuple(held), tuple(frozen), tuple(out),
                                               tuple(signal), tuple(fix_active),
                                               tuple(rngs))


class SensorFaultMap:
    """The sensor faults of the six state channels and the three aiding channels as one
    block with its state (what the SensorFaults FMU steps): per sample at t, the faulty
    measurement of SPEC §12.

    faults: six SensorFault (channels SENSOR_CHANNELS: the aiding channels healthy) or
    nine (ALL_SENSOR_CHANNELS: the last three those of fix_x, fix_y, heading2; "dropout"
    only on fix_x, fix_y); meas_std (6,) the state channels' healthy noise std (>= 0,
    channel units); seed: the streams' seed (:func:`initial_state`,
    :func:`initial_aiding_state`); kernel: "fast" (default: each sample of the six state
    channels is one call of the C fault core, falling back to "reference" with a
    :class:`~auvftc.clib.KernelFallbackWarning` when it cannot be compiled or loaded; a
    seed beyond the core's 32 bits runs the reference, without a warning) or "reference"
    (:func:`apply_sensor_faults`, the oracle the core equals to the last bit, random
    draws included). ``kernel`` / ``kernel_note`` say which path runs the state channels
    and why (the note names the core's library); the aiding channels
    (:meth:`step_aiding`) run the Python reference :func:`apply_aiding_faults` (their
    streams are their own: the split is exact). fix_std [m] (default 0.3) and heading2_std [rad] (default 0.002): the
    healthy noise std of the fix and of the gyro heading (>= 0), scaled by a "noise"
    fault. Raises ConfigError for a bad configuration (the same checks and messages on
    both paths).

    Picklable (the FMU's state): the core pickles as its struct's bytes; restored in a
    process without its library, the block continues on the reference path from the
    core's streams and frozen values (warned).
    """

    def __init__(self, faults: Sequence[SensorFault], meas_std: np.ndarray, seed: int,
                 kernel: str = "fast", fix_std: float = FIX_STD,
                 heading2_std: float = HEADING2_STD) -> None:
        as_choice(kernel, "kernel", KERNELS)
        faults = tuple(faults)
        if len(faults) not in (6, 9) or not all(isinstance(f, SensorFault) for f in faults):
            raise ConfigError(f"'faults' must be 6 SensorFault ({', '.join(SENSOR_CHANNELS)})"
                              f" or 9 (and {', '.join(AIDING_CHANNELS)}), got {faults!r}")
        for i, (c, f) in enumerate(zip(ALL_SENSOR_CHANNELS, faults)):
            if f.type not in channel_fault_types(c):
                _check_channel_type(f.type, f"faults[{i}].type ({c})", c)
        std = np.array(meas_std, dtype=float).reshape(-1)
        if std.shape != (6,):
            raise ConfigError(f"'meas_std' must be 6 values, got {std.tolist()}")
        for c, v in zip(SENSOR_CHANNELS, std):
            as_float(float(v), f"meas_std.{c}", lo=0.0)
        self.fix_std = as_float(fix_std, "fix_std", lo=0.0)
        self.heading2_std = as_float(heading2_std, "heading2_std", lo=0.0)
        #: the state channels' six faults; the aiding channels' three
        self.faults, self.meas_std, self.seed = faults[:6], std, int(seed)
        self.aiding_faults = faults[6:] or (SensorFault(),) * len(AIDING_CHANNELS)
        self._aid_state = initial_aiding_state(self.seed)
        #: the path that runs ("fast": the C fault core, or "reference") and why
        self.kernel, self.kernel_note = "reference", f"kernel = {kernel!r}"
        self._core = None
        self._state = None
        faults = self.faults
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

    def aiding_state(self) -> AidingFaultState:
        """The aiding channels' state between samples (immutable)."""
        return self._aid_state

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

    def step_aiding(self, aid: "AidingSample", t: float
                    ) -> tuple["AidingSample", np.ndarray, np.ndarray]:
        """One sample at t [s] of the healthy aiding sample ``aid``
        (:class:`~auvftc.model.aiding.AidingSample`) -> (faulty AidingSample, fault
        signal f (3,) = faulty - healthy of fix_x, fix_y [m], heading2 [rad], active (3,)
        bools), as :func:`apply_aiding_faults` says; on the Python reference path.

        Raises InputError for a non-finite fix_x, fix_y, fix_t or heading2 (named as the
        SensorFaults FMU's inputs fix_true.x ... heading2_true), ConfigError if the faulty
        sample is not finite; the state is then unchanged (streams included).
        """
        names = ("fix_true.x", "fix_true.y", "fix_true.t", "heading2_true")
        values = (aid.fix_x, aid.fix_y, aid.fix_t, aid.heading2)
        for name, v in zip(names, values):
            if not math.isfinite(float(v)):
                raise InputError(f"input '{name}' = {float(v)} is not finite")
        out, f, active, state = apply_aiding_faults(aid, t, self.aiding_faults,
                                                    self.fix_std, self.heading2_std,
                                                    self._aid_state)
        if not all(math.isfinite(v) for v in (out.fix_x, out.fix_y, out.heading2)):
            raise ConfigError(f"faulty aiding sample not finite at t = {t}: "
                              f"fix = ({out.fix_x}, {out.fix_y}), heading2 = {out.heading2}")
        self._aid_state = state
        return out, f, active
