"""The fault blocks' compiled fast path: the standalone C fault cores through ctypes
(SPEC §2, §12; docs/performance.md, "The compiled fast path").

:class:`ActuatorFaultsCore` and :class:`SensorFaultsCore` each hold one core struct
(``standalone/c/actuator_faults_core.h``, ``sensor_faults_core.h``) as an opaque buffer
and run it through the flat entry points of ``standalone/c/faults_core_lib.c``, a unity
source that compiles both cores with the random streams and the message helpers into one
library (:mod:`auvftc.clib`). One ctypes call is one whole doStep of the standalone
ActuatorFaults or SensorFaults FMU, so the faults' numerics exist once, in C; the Python
code of :mod:`auvftc.model.faults` and :mod:`auvftc.model.sensor_faults`
(``kernel = "reference"``) is the oracle they equal to the last bit
(tests/test_faults_core.py, tests/test_standalone_cores.py).

This module takes the faults already encoded (type codes in the order of
``faults.FAULT_TYPES`` / ``sensor_faults.SENSOR_FAULT_TYPES``), so that it imports
neither fault module: they import it.
"""

from __future__ import annotations

import ctypes
import struct
from pathlib import Path

import numpy as np

from ...clib import address, load_function
from ...errors import NumericalError

__all__ = ["SOURCE", "SEED_MAX", "CoreRefusal", "ActuatorFaultsCore", "SensorFaultsCore",
           "actuator_faults_core", "sensor_faults_core"]

SOURCE = Path(__file__).resolve().parents[2] / "standalone" / "c" / "faults_core_lib.c"
#: the largest seed the sensor core's config holds (uint32_t)
SEED_MAX = 2**32 - 1
#: the published outputs (AF_OUT_* and SF_OUT_* in faults_core_lib.c)
AF_OUT_SIZE, SF_OUT_SIZE = 6, 18

_VP, _DBL = ctypes.c_void_p, ctypes.c_double
#: the entry points of faults_core_lib.c and their arguments (pointers as integers)
ARGTYPES = {
    "auvftc_faults_lib_layout": [_VP],
    "auvftc_af_lib_init": [_VP, _VP, _VP, _VP, _VP],
    "auvftc_af_lib_step": [_VP, _VP, _DBL, _VP, _VP],
    "auvftc_sf_lib_init": [_VP, _VP, _VP, _VP, _VP],
    "auvftc_sf_lib_step": [_VP, _VP, _DBL, _VP, _VP],
}


class CoreRefusal(NumericalError):
    """A core refused a step (its message; the fault blocks report it with the kind and
    message of the reference path's own check)."""


def _function(name: str):
    """An entry point of the core library and the reason, or None and why."""
    return load_function(SOURCE, name, ARGTYPES[name])


def _layout() -> tuple[tuple[int, ...] | None, str]:
    """(sizeof the actuator struct, sizeof the sensor struct, AUVFTC_ERR_LEN, offsets of
    the sensor struct's rng, held and frozen, sizeof auvftc_rng, sizeof int, SF_OUT_SIZE),
    or None and why the library is not there."""
    fn, why = _function("auvftc_faults_lib_layout")
    if fn is None:
        return None, why
    out = np.zeros(9, dtype=np.int64)
    fn(address(out))
    return tuple(int(v) for v in out), why


class _Core:
    """One core struct as uint64 words (8-byte aligned, as its doubles and uint64 need),
    stepped by one entry point. Part of the fault FMUs' state (pickled,
    auvftc.fmi.state): it pickles as the struct's bytes and the library's layout; the
    buffers' addresses (``_ptrs``) are taken again on first use after unpickling."""

    __slots__ = ("_buf", "_layout", "_out", "_in", "_msg", "_ptrs")
    _STEP = ""
    _N_IN = 0
    _N_OUT = 0

    def __init__(self, buf: np.ndarray, layout: tuple[int, ...]) -> None:
        self._buf = buf
        self._layout = layout
        self._ptrs: tuple | None = None
        self._out = np.zeros(self._N_OUT)
        self._in = np.zeros(self._N_IN)
        self._msg = ctypes.create_string_buffer(layout[2])

    def __getstate__(self):
        return {"state": self._buf.tobytes(), "layout": self._layout}

    def __setstate__(self, state):
        self.__init__(np.frombuffer(state["state"], dtype=np.uint64).copy(),
                      tuple(state["layout"]))

    def _pointers(self) -> tuple | None:
        ptrs = self._ptrs
        if ptrs is None:
            step, _ = _function(self._STEP)
            layout, _ = _layout()
            if step is None or layout != self._layout:
                return None        # no library, or one of another struct layout
            ptrs = self._ptrs = (address(self._buf), address(self._in), address(self._out),
                                 self._msg, step)
        return ptrs

    def step(self, inputs: np.ndarray, t: float) -> np.ndarray | None:
        """The outputs after one doStep at t [s] for ``inputs`` (any float array of the
        input's shape), a view of the core's output buffer (valid until the next step),
        or None if the library cannot be had (a state restored in a process without a
        compiler). Raises :class:`CoreRefusal` with the core's message when the core
        refuses (the core is then unchanged)."""
        ptrs = self._pointers()
        if ptrs is None:
            return None
        self._in[:] = inputs
        if ptrs[4](ptrs[0], ptrs[1], t, ptrs[2], ptrs[3]):
            raise CoreRefusal(self._msg.value.decode("utf-8", "replace"))
        return self._out

    def why_unavailable(self) -> str:
        """Why :meth:`step` returned None."""
        layout, why = _layout()
        if layout is None:
            return why
        return (f"the fault core library ({why}) has another struct layout than this "
                f"state's")


class ActuatorFaultsCore(_Core):
    """One actuator-fault core (``auvftc_actuator_faults``, its configuration fixed).

    ``step(tau_cmd, t)``: tau_cmd (3,) [N, N, N·m] commanded, t [s] the step's start ->
    (6,) tau (3,) the applied input and gamma_true (3,) the true effectiveness [-]
    (docs/spec.md §2, eq. 2.22–2.23). The core keeps no state but its configuration.
    """

    __slots__ = ()
    _STEP, _N_IN, _N_OUT = "auvftc_af_lib_step", 3, AF_OUT_SIZE


class SensorFaultsCore(_Core):
    """One sensor-fault core (``auvftc_sensor_faults``: the configuration, the six
    channels' streams and the frozen values).

    ``step(y_true, t)``: y_true (6,) the healthy measurement, t [s] -> (18,) y (6,) the
    faulty measurement, signal (6,) = y - y_true, active (6,) as 0.0/1.0 (docs/spec.md
    §12).
    """

    __slots__ = ()
    _STEP, _N_IN, _N_OUT = "auvftc_sf_lib_step", 6, SF_OUT_SIZE

    def reference_state(self) -> tuple[np.ndarray, np.ndarray, tuple]:
        """(held (6,), frozen (6,) bools, the six channels' streams at the core's
        position), read from the struct's bytes without the library -- what the
        reference path continues from (sensor_faults.SensorFaultState's fields)."""
        from ..random import Stream      # here: random imports nothing of the kernels
        raw = self._buf.tobytes()
        rng_at, held_at, frozen_at, rng_size, int_size = self._layout[3:8]
        held = np.array(struct.unpack_from("=6d", raw, held_at))
        code = {4: "i", 2: "h", 8: "q"}[int_size]
        frozen = np.array(struct.unpack_from(f"=6{code}", raw, frozen_at)) != 0
        rngs = []
        for i in range(6):
            s_hi, s_lo, i_hi, i_lo = struct.unpack_from("=4Q", raw, rng_at + i * rng_size)
            stream = Stream.__new__(Stream)
            stream.__setstate__({"state": (s_hi << 64) | s_lo, "inc": (i_hi << 64) | i_lo})
            rngs.append(stream)
        return held, frozen, tuple(rngs)


def _start(cls, init_name: str, size_at: int, ints: np.ndarray, p: np.ndarray,
           n_out: int):
    """A core of ``cls`` started by the entry point ``init_name`` from ints (int64) and p
    (float64), and the library's reason; or None and why not."""
    layout, why = _layout()
    if layout is None:
        return None, why
    init, _ = _function(init_name)
    buf = np.zeros(-(-layout[size_at] // 8), dtype=np.uint64)
    ints = np.ascontiguousarray(ints, dtype=np.int64)
    p = np.ascontiguousarray(p, dtype=float)
    out = np.zeros(n_out)
    msg = ctypes.create_string_buffer(layout[2])
    if init(address(buf), address(ints), address(p), address(out), msg):
        return None, f"the fault core refused the configuration: {msg.value.decode()}"
    return cls(buf, layout), why


def actuator_faults_core(types, sides, gamma, lock_value, onset, ramp, tau_min, tau_max
                         ) -> tuple[ActuatorFaultsCore | None, str]:
    """An :class:`ActuatorFaultsCore` and the library's reason ("compiled ...",
    "shipped ..."), or None and why not (no library, or the core refused the
    configuration: it checks what ActuatorFault and the FMU's configure check).

    types (3,) codes of faults.FAULT_TYPES, sides (3,) codes of faults.HARDOVER_SIDES;
    gamma (3,) [-], lock_value (3,) [N, N, N·m], onset, ramp (3,) [s], tau_min, tau_max
    (3,) the actuator limits [N, N, N·m].
    """
    ints = np.concatenate([types, sides])
    p = np.concatenate([gamma, lock_value, onset, ramp, tau_min, tau_max])
    return _start(ActuatorFaultsCore, "auvftc_af_lib_init", 0, ints, p, AF_OUT_SIZE)


def sensor_faults_core(types, onset, magnitude, rate, duration, meas_std, seed: int
                       ) -> tuple[SensorFaultsCore | None, str]:
    """A :class:`SensorFaultsCore` (streams seeded from ``seed`` as
    sensor_faults.initial_state seeds them, nothing frozen) and the library's reason, or
    None and why not (no library, a seed outside 0 .. SEED_MAX, or the core refused the
    configuration).

    types (6,) codes of sensor_faults.SENSOR_FAULT_TYPES; onset, duration (6,) [s];
    magnitude (6,) in the channels' units (drift: per second; noise: a factor); rate (6,)
    [-]; meas_std (6,) the channels' healthy noise std.
    """
    if not 0 <= int(seed) <= SEED_MAX:
        return None, f"the sensor fault core's seed is 32-bit: seed = {seed} runs in Python"
    ints = np.concatenate([types, [int(seed)]])
    p = np.concatenate([onset, magnitude, rate, duration, meas_std])
    return _start(SensorFaultsCore, "auvftc_sf_lib_init", 1, ints, p, SF_OUT_SIZE)
