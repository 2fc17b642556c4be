"""The plant's aiding sensors (docs/spec.md §1, "Aiding sensors"): an acoustic position
fix (USBL/LBL) at a low rate with latency, and a second heading from a gyro whose bias
drifts, beside the six measured channels y.

Everything here runs on the plant's communication points t_k, the only instants at which
the plant knows its state:

- ping n is due at t_n = n ``fix_period_s`` and is taken at the first communication point
  t_k >= t_n - :data:`FIX_TIME_TOLERANCE` (at most one fix per point: pings a long step
  passes over are not taken); its value is the TRUE position at t_k plus noise
  ``fix_std`` n per axis and, with probability ``fix_outlier_rate``, an outlier of
  +-``fix_outlier_size`` per axis; with probability ``fix_dropout_rate`` it is lost;
- the fix taken at t_k is delivered at the first communication point
  t_j >= t_k + ``fix_latency_s`` - :data:`FIX_TIME_TOLERANCE` (t_j = t_k when the latency
  is 0); of fixes that become due at the same point the newest is delivered, the older
  ones are lost. The last delivered fix is held (0 before the first);
- heading2(t_k) = psi(t_k) + b(t_k) + ``heading2_std`` n, with the bias random walk
  b(0) = ``heading2_bias0``, b(t + h) = b(t) + ``heading2_rw`` sqrt(h) n', advanced after
  each step (as the drift force is).

Two streams of their own, "fix" and "heading2" (:func:`aiding_streams`: spawn keys (3,)
and (4,) of the plant's seed, beside the plant's three), so the plant's other
realisations never change when the suite is switched on. Every draw is made whatever the
rates (the streams stay aligned across settings): per ping two normals (noise x, y), one
uniform (dropout: lost if u < rate), one uniform (outlier: hit if u < rate), two uniforms
(signs: + if u < 0.5); per communication point one normal for heading2's white noise,
and one normal per step for the bias increment.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np

from ..config import as_float
from ..errors import NumericalError
from .random import Stream

__all__ = ["FIX_TIME_TOLERANCE", "AIDING_STREAMS", "AIDING_FIELDS", "AidingSample",
           "AidingConfig", "aiding_streams", "AidingSuite"]

#: floating-point tolerance [s] of the suite's instants (pings, deliveries): an instant
#: closer than this to a communication point counts as at it. The value of
#: auvftc.fmi.slave.SAMPLE_TOLERANCE, defined here because the model layer cannot import
#: the FMI layer (which imports the plant)
FIX_TIME_TOLERANCE = 1e-9
#: the suite's streams and their spawn keys of SeedSequence(seed): after the plant's
#: "measurement", "drift", "process" (spawn keys (0,), (1,), (2,)), so those never change
AIDING_STREAMS = {"fix": (3,), "heading2": (4,)}


class AidingSample(NamedTuple):
    """What the aiding sensors deliver at one communication point (what an observer
    receives; the true bias is not part of it).

    fix_x, fix_y [m]: the last delivered acoustic fix (NED north, east; held, 0 before
    the first); fix_t [s]: its time of validity (the point it was taken at; held, 0
    before the first); fix_valid: True only at the point where a new fix is delivered;
    heading2 [rad]: the gyro heading at this point.
    """

    fix_x: float
    fix_y: float
    fix_t: float
    fix_valid: bool
    heading2: float


@dataclass(frozen=True)
class AidingConfig:
    """Settings of the aiding sensors (docs/spec.md §1, "Aiding sensors"; SI units).

    fix_period_s [s] time between acoustic pings (> 0); fix_std [m] fix noise sd per axis;
    fix_latency_s [s] delay from a fix's time of validity to its delivery;
    fix_outlier_rate [1] probability per fix of an outlier, in [0, 1]; fix_outlier_size
    [m] outlier size per axis (sign +-1 per axis); fix_dropout_rate [1] probability per
    ping that the fix is lost, in [0, 1]; heading2_std [rad] white noise sd of the gyro
    heading; heading2_rw [rad/sqrt(s)] intensity of its bias random walk; heading2_bias0
    [rad] its initial bias. All finite; sds, sizes and the latency >= 0.
    """

    fix_period_s: float = 1.0
    fix_std: float = 0.3
    fix_latency_s: float = 0.5
    fix_outlier_rate: float = 0.0
    fix_outlier_size: float = 5.0
    fix_dropout_rate: float = 0.0
    heading2_std: float = 0.002
    heading2_rw: float = 1e-4
    heading2_bias0: float = 0.0

    def __post_init__(self) -> None:
        limits = {"fix_period_s": dict(lo=0.0, lo_open=True),
                  "fix_outlier_rate": dict(lo=0.0, hi=1.0),
                  "fix_dropout_rate": dict(lo=0.0, hi=1.0), "heading2_bias0": {}}
        for f in fields(self):
            value = as_float(getattr(self, f.name), f.name, **limits.get(f.name, {"lo": 0.0}))
            object.__setattr__(self, f.name, value)

    @classmethod
    def from_plant_config(cls, config) -> "AidingConfig":
        """The suite's settings from the flat fields of a PlantConfig of the same names."""
        return cls(**{f.name: getattr(config, f.name) for f in fields(cls)})


#: the field names of the suite (the PlantConfig fields and AUVPlant FMU parameters of
#: the same name, beside the Boolean ``aiding``)
AIDING_FIELDS = tuple(f.name for f in fields(AidingConfig))


def aiding_streams(seed: int) -> dict[str, Stream]:
    """The suite's two streams of ``seed``: "fix" and "heading2", those of
    ``numpy.random.SeedSequence(seed, spawn_key=(3,))`` and ``(4,)``
    (:class:`auvftc.model.random.Stream`)."""
    return {name: Stream.from_seed_sequence(np.random.SeedSequence(seed, spawn_key=key))
            for name, key in AIDING_STREAMS.items()}


class AidingSuite:
    """The aiding sensors of one plant: ``reset(x0, t)``, then per communication step
    ``advance(h)`` and ``measure(t, x)`` (or ``step(h, t, x)``, both in one; docs/spec.md
    §1, "Aiding sensors").

    Attributes: ``bias`` [rad] the true heading2 bias b at the last measured point;
    ``pending`` the fixes taken but not yet delivered, oldest first, each
    ``(t_due, fix_t, fix_x, fix_y)`` [s, s, m, m]; ``next_ping`` the index n of the next
    ping; ``last`` the held fix ``(fix_x, fix_y, fix_t)``; ``streams`` the two streams.
    Plain attributes and Streams only: it pickles and deep-copies, and a copy continues
    with the same numbers.
    """

    def __init__(self, config: AidingConfig, seed: int) -> None:
        self.config = config
        self.seed = seed
        self._restart()

    def _restart(self) -> None:
        self.streams = aiding_streams(self.seed)
        self.bias = self.config.heading2_bias0
        self.pending: list[tuple[float, float, float, float]] = []
        self.next_ping = 0
        self.last = (0.0, 0.0, 0.0)

    def reset(self, x0: np.ndarray, t: float = 0.0) -> AidingSample:
        """Restart from the seed (ping 0 due at t = 0, nothing pending, bias
        ``heading2_bias0``, no fix held) and return the sample at the communication point
        t [s] for the state x0 (6,) (:meth:`measure`: ping 0 is taken there)."""
        self._restart()
        return self.measure(t, x0)

    def advance(self, h: float) -> None:
        """The bias random walk over a step of h [s]: b += heading2_rw sqrt(h) n' (one
        normal from the "heading2" stream, also when heading2_rw is 0). Raises
        NumericalError if b overflows; the suite then keeps its state (and its stream's
        position)."""
        rng = self.streams["heading2"]
        position = rng.__getstate__()
        bias = self.bias + rng.standard_normal() * (self.config.heading2_rw * math.sqrt(h))
        if not math.isfinite(bias):
            rng.__setstate__(position)
            raise NumericalError(f"the heading2 bias became non-finite over a step of "
                                 f"{h} s (check 'heading2_rw')")
        self.bias = bias

    def step(self, h: float, t: float, x: np.ndarray) -> AidingSample:
        """One communication step of h [s] ending at t [s] with the true state x (6,):
        :meth:`advance` then :meth:`measure`. On NumericalError the suite is as it was
        before the call (bias and streams included)."""
        bias, position = self.bias, self.streams["heading2"].__getstate__()
        try:
            self.advance(h)
            return self.measure(t, x)
        except NumericalError:
            self.bias = bias
            self.streams["heading2"].__setstate__(position)
            raise

    def measure(self, t: float, x: np.ndarray) -> AidingSample:
        """The sample at the communication point t [s] for the true state x (6,) [m, m,
        rad, m/s, m/s, rad/s]: the ping due at t (if any) is taken, the fixes due at t are
        delivered, heading2 is drawn. Raises NumericalError if a new value is not finite
        (absurd noise settings); the suite then keeps its state, its streams' positions
        included."""
        cfg = self.config
        saved = {name: s.__getstate__() for name, s in self.streams.items()}
        pending, next_ping, fix = list(self.pending), self.next_ping, None
        if t >= next_ping * cfg.fix_period_s - FIX_TIME_TOLERANCE:
            next_ping = self._after(t)          # before the draws: it may refuse
            fix = self._ping(t, x)
            if fix is not None:
                pending.append(fix)
        heading2 = (float(x[2]) + self.bias
                    + cfg.heading2_std * self.streams["heading2"].standard_normal())
        if not (math.isfinite(heading2)
                and (fix is None or (math.isfinite(fix[2]) and math.isfinite(fix[3])))):
            for name, state in saved.items():
                self.streams[name].__setstate__(state)
            raise NumericalError(
                f"an aiding measurement became non-finite at t = {t} s (check 'fix_std', "
                "'fix_outlier_size', 'heading2_std')")
        due = [p for p in pending if t >= p[0] - FIX_TIME_TOLERANCE]
        if due:
            # pending is oldest first: the newest due fix is delivered, older ones are lost
            _, fix_t, fix_x, fix_y = due[-1]
            self.last = (fix_x, fix_y, fix_t)
            pending = [p for p in pending if t < p[0] - FIX_TIME_TOLERANCE]
        self.pending, self.next_ping = pending, next_ping
        return AidingSample(self.last[0], self.last[1], self.last[2], bool(due), heading2)

    def _ping(self, t: float, x: np.ndarray) -> tuple[float, float, float, float] | None:
        """The fix of a ping taken at t for x: (t_due, t, fix_x, fix_y), or None if lost.
        Always the same six draws from the "fix" stream (module docstring)."""
        cfg, rng = self.config, self.streams["fix"]
        n1, n2 = rng.standard_normal(), rng.standard_normal()
        lost = rng.random() < cfg.fix_dropout_rate
        hit = rng.random() < cfg.fix_outlier_rate
        s1, s2 = rng.random(), rng.random()
        o1 = o2 = 0.0
        if hit:
            o1 = cfg.fix_outlier_size if s1 < 0.5 else -cfg.fix_outlier_size
            o2 = cfg.fix_outlier_size if s2 < 0.5 else -cfg.fix_outlier_size
        if lost:
            return None
        return (t + cfg.fix_latency_s, t, float(x[0]) + cfg.fix_std * n1 + o1,
                float(x[1]) + cfg.fix_std * n2 + o2)

    def _after(self, t: float) -> int:
        """The index of the first ping not yet due at t (> next_ping): the pings a long
        step passed over are skipped, not queued (one fix per communication point)."""
        period = self.config.fix_period_s
        q = (t + FIX_TIME_TOLERANCE) / period
        if not q < 2.0 ** 52:
            raise NumericalError(f"'fix_period_s' = {period} s is too small for t = {t} s "
                                 "(more than 2^52 pings)")
        n = math.floor(q) + 1
        # q is rounded: the first ping not due is n or one either side of it
        if (n - 1) * period - FIX_TIME_TOLERANCE > t:
            n -= 1
        elif n * period - FIX_TIME_TOLERANCE <= t:
            n += 1
        return max(n, self.next_ping + 1)
