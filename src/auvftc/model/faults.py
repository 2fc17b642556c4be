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

:class:`ActuatorFaultMap` is the block the ActuatorFaults FMU steps: with ``kernel =
"fast"`` (the default) each step is one call of the standalone C fault core
(``standalone/c/actuator_faults_core.c`` through :mod:`auvftc.model.kernel.faults_core`),
with ``kernel = "reference"`` the functions below, which it equals to the last bit
(tests/test_faults_core.py).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Sequence

import numpy as np

from ..clib import KERNELS, warn_fallback
from ..config import as_choice, as_float, check_keys
from ..errors import ConfigError, InputError
from .dynamics import INPUT_NAMES
from .kernel.faults_core import CoreRefusal, actuator_faults_core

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


class ActuatorFaultMap:
    """The three actuator faults as one block (what the ActuatorFaults FMU steps): per
    step, the applied input and the true effectiveness at the step's start (SPEC §2,
    eq. 2.22–2.23; SPEC §10 for evaluating at the start).

    faults: three ActuatorFault (surge X, sway Y, yaw N); tau_min, tau_max (3,) the
    actuator limits [N, N, N·m] (finite, tau_min < tau_max; a lock value within them);
    kernel: "fast" (default: each step is one call of the C fault core, falling back to
    "reference" with a :class:`~auvftc.clib.KernelFallbackWarning` when it cannot be
    compiled or loaded) or "reference" (:func:`apply_faults` and :func:`effectiveness`,
    the oracle the core equals to the last bit). ``kernel`` / ``kernel_note`` say which
    path runs and why (the note names the core's library). Raises ConfigError for a bad
    configuration (the same checks and messages on both paths).

    Picklable (the FMU's state): the core pickles as its struct's bytes; restored in a
    process without its library, the block continues on the reference path (warned).
    """

    def __init__(self, faults: Sequence[ActuatorFault], tau_min: np.ndarray,
                 tau_max: np.ndarray, kernel: str = "fast") -> None:
        as_choice(kernel, "kernel", KERNELS)
        faults = tuple(faults)
        if len(faults) != 3 or not all(isinstance(f, ActuatorFault) for f in faults):
            raise ConfigError(f"'faults' must be 3 ActuatorFault (X, Y, N), got {faults!r}")
        lo, hi = (np.array(v, dtype=float).reshape(-1) for v in (tau_min, tau_max))
        if lo.shape != (3,) or hi.shape != (3,):
            raise ConfigError(f"'tau_min' and 'tau_max' must be 3 values each, got "
                              f"{lo.tolist()} and {hi.tolist()}")
        for i, n in enumerate(INPUT_NAMES):
            if not (math.isfinite(lo[i]) and math.isfinite(hi[i]) and lo[i] < hi[i]):
                raise ConfigError(f"'tau_min.{n}' < 'tau_max.{n}' (finite) required, got "
                                  f"{lo[i]} and {hi[i]}")
        check_fault_limits(faults, lo, hi)
        self.faults, self.tau_min, self.tau_max = faults, lo, hi
        #: the path that runs ("fast": the C fault core, or "reference") and why
        self.kernel, self.kernel_note = "reference", f"kernel = {kernel!r}"
        self._core = None
        if kernel == "fast":
            self._core, why = actuator_faults_core(
                [FAULT_TYPES.index(f.type) for f in faults],
                [HARDOVER_SIDES.index(f.hardover) for f in faults],
                [f.gamma for f in faults], [f.lock_value for f in faults],
                [f.onset for f in faults], [f.ramp for f in faults], lo, hi)
            if self._core is None:
                warn_fallback("actuator fault core", why)
                self.kernel_note = f"fast kernel unavailable: {why}"
            else:
                self.kernel, self.kernel_note = "fast", why   # names the library

    def _drop_core(self) -> None:
        """The core's library is gone (a state restored in a process without it): the
        reference path computes the same map from the faults (warned once)."""
        why = self._core.why_unavailable()
        self._core = None
        warn_fallback("actuator fault core", why)
        self.kernel, self.kernel_note = "reference", f"fast kernel unavailable: {why}"

    def step(self, tau_cmd: np.ndarray, t: float) -> tuple[np.ndarray, np.ndarray]:
        """(applied tau (3,) [N, N, N·m], true effectiveness gamma (3,) [-]) for the
        commanded tau_cmd (3,) at the step's start t [s]: fresh arrays. Raises InputError
        for a tau_cmd that is not 3 finite values (the core's message on both paths)."""
        tau_cmd = np.asarray(tau_cmd, dtype=float)
        if tau_cmd.shape != (3,):
            raise InputError(f"'tau_cmd' must be 3 finite values, got {tau_cmd.tolist()}")
        if self._core is not None:
            try:
                out = self._core.step(tau_cmd, float(t))
            except CoreRefusal as exc:     # only a non-finite command is refused
                raise InputError(str(exc)) from None
            if out is not None:
                return out[:3].copy(), out[3:].copy()
            self._drop_core()
        for i, n in enumerate(INPUT_NAMES):
            if not math.isfinite(tau_cmd[i]):
                raise InputError(f"input 'tau_cmd.{n}' = {float(tau_cmd[i])} is not finite")
        return (apply_faults(tau_cmd, t, self.faults, self.tau_min, self.tau_max),
                effectiveness(t, self.faults))
