"""The plant's compiled fast path: the standalone C plant core through ctypes (SPEC §1;
docs/performance.md, "The compiled fast path").

:class:`PlantCore` holds one ``auvftc_plant`` (``standalone/c/plant_core.h``) as an
opaque buffer and runs it through the flat entry points of
``standalone/c/plant_core_lib.c``, a unity source that compiles the core with the RK4
kernel (``plant_rk4.c``), the random streams and the message helpers into one library
(:mod:`auvftc.clib`). One ctypes call is one whole communication step -- the RK4 of the
state, the drift random walk, the process force and the measurement -- exactly what the
standalone AUVPlant FMU computes, so the plant's numerics exist once, in C; the Python
code of :class:`auvftc.model.plant.Plant` (``kernel = "reference"``) is the oracle it
equals to the last bit (tests/test_plant_core.py, tests/test_standalone_cores.py). With
``aiding = true`` the same call also runs the aiding sensors (docs/spec.md §1, "Aiding
sensors"; the C mirror of :class:`auvftc.model.aiding.AidingSuite`, on its two streams)
and publishes their sample (tests/test_aiding_plant.py).

:func:`plant_core` returns None and the reason when the core cannot run a configuration
(no C compiler, a seed of 2^32 or more, which the core's ``uint32_t`` seed cannot hold,
more acoustic fixes in flight than its queue holds), and the plant then runs its
reference path.
"""

from __future__ import annotations

import ctypes
import struct
from pathlib import Path

import numpy as np

from ...clib import address, load_function
from ...errors import NumericalError
from ..aiding import AIDING_FIELDS, AIDING_STREAMS
from ..disturbances import STREAMS
from ..random import Stream
from ..vehicle import VehicleParams
from . import pack_vehicle

__all__ = ["SOURCE", "OUT_SIZE", "CoreRefusal", "PlantCore", "core_covers", "plant_core"]

SOURCE = Path(__file__).resolve().parents[2] / "standalone" / "c" / "plant_core_lib.c"
#: the published state (OUT_* in plant_core_lib.c): t, x (6), y (6), d_c (3), w (3),
#: the aiding sample (6: fix_x, fix_y, fix_t, fix_valid 0/1, heading2, heading2's bias)
OUT_T, OUT_X, OUT_Y, OUT_DC, OUT_W, OUT_AID, OUT_SIZE = 0, 1, 7, 13, 16, 19, 25
#: the entries of auvftc_plant_lib_layout
LAYOUT_SIZE = 17
#: the largest seed and max_substeps the core's config holds (uint32_t, int32_t)
SEED_MAX, SUBSTEPS_MAX = 2**32 - 1, 2**31 - 1
#: the core's queue of acoustic fixes in flight (plant_core.h AUVFTC_AIDING_MAX_PENDING,
#: also in the layout): it takes aiding with fix_latency_s <= AIDING_MAX_LATENCY_PERIODS
#: fix_period_s, which never has more fixes in flight
AIDING_MAX_PENDING = 64
AIDING_MAX_LATENCY_PERIODS = AIDING_MAX_PENDING - 4
#: auvftc_plant_lib_init's code for a NumericalError of the reset's aiding sample
INIT_NUMERICAL = -2
#: the integrator codes of plant_core.h (auvftc_integrator): only rk4 runs in the core
INTEGRATOR_RK4 = 0

_VP, _DBL = ctypes.c_void_p, ctypes.c_double
#: the entry points of plant_core_lib.c and their arguments (pointers as integers)
ARGTYPES = {
    "auvftc_plant_lib_layout": [_VP],
    "auvftc_plant_lib_init": [_VP, _VP, _VP, _VP, _VP, _VP, _VP],
    "auvftc_plant_lib_reset": [_VP, _VP],
    "auvftc_plant_lib_step": [_VP, _VP, _DBL, _VP, _VP],
}


class CoreRefusal(NumericalError):
    """The core refused a step (its message; the plant reports it as InputError or
    NumericalError, with its own messages where they are its own checks)."""


def _function(name: str):
    """An entry point of the core library and the reason, or None and why."""
    return load_function(SOURCE, name, ARGTYPES[name])


def _layout() -> tuple[tuple[int, ...] | None, str]:
    """(sizeof auvftc_plant, AUVFTC_ERR_LEN, OUT_SIZE, offsets of the three rng structs,
    sizeof auvftc_rng, offsetof t, offsetof x, then the aiding suite's: offsets of its
    two rng structs, of bias, next_ping, n_pending, pending, last, and the queue's
    capacity), or None and why the library is not there."""
    fn, why = _function("auvftc_plant_lib_layout")
    if fn is None:
        return None, why
    out = np.zeros(LAYOUT_SIZE, dtype=np.int64)
    fn(address(out))
    return tuple(int(v) for v in out), why


def _flat_config(config) -> tuple[np.ndarray, np.ndarray]:
    """PlantConfig -> the (33,) doubles and (5,) int64 of auvftc_plant_lib_init (the
    aiding fields in AIDING_FIELDS order after the others)."""
    c = np.concatenate([config.x0, config.meas_std, [config.drift_sigma, config.drift_bound],
                        config.drift0, config.current, config.process_std,
                        [config.max_step, config.rtol, config.atol],
                        [getattr(config, name) for name in AIDING_FIELDS]]).astype(float)
    ints = np.array([int(config.meas_noise), INTEGRATOR_RK4, int(config.max_substeps),
                     int(config.seed), int(config.aiding)], dtype=np.int64)
    return np.ascontiguousarray(c), ints


def _flat_vehicle(p: VehicleParams) -> np.ndarray:
    """(29,) M, D_lin (row-major), D_quad, tau_min, tau_max, r_max, psi_max."""
    return np.ascontiguousarray(np.concatenate(
        [np.ravel(p.M), np.ravel(p.D_lin), p.D_quad, p.tau_min, p.tau_max,
         [p.r_max, p.psi_max]]).astype(float))


class PlantCore:
    """One plant core (fixed vehicle and configuration, integrator rk4).

    ``reset()`` and ``step(tau, h)`` return the published state, a fresh (25,) array
    (OUT_*: t [s], x (6) [m, m, rad, m/s, m/s, rad/s], y (6), d_c (3) NED drift force
    [N, N, N·m], w (3) body-frame process force [N, N, N·m], the aiding sample (6):
    fix_x [m], fix_y [m], fix_t [s], fix_valid (1.0 / 0.0), heading2 [rad], the true
    heading2 bias [rad], all 0 with aiding off), or None if the library cannot be had
    (a state restored in a process without a compiler: the plant then continues on the
    reference path from :meth:`streams` and :meth:`aiding_state`). ``step`` raises
    :class:`CoreRefusal` with the core's message when the core refuses the step (the
    core is then unchanged).

    Part of the AUVPlant FMU's state (pickled, auvftc.fmi.state): it pickles as the
    struct's bytes and its layout; the buffers' addresses (``_ptrs``) are taken again
    on first use after unpickling.
    """

    __slots__ = ("_buf", "_layout", "_out", "_tau", "_msg", "_ptrs")

    def __init__(self, buf: np.ndarray, layout: tuple[int, ...]) -> None:
        # uint64 words: 8-byte aligned, as the struct's doubles and uint64 need
        self._buf = buf
        self._layout = layout
        self._ptrs: tuple | None = None
        self._out = np.zeros(OUT_SIZE)
        self._tau = np.zeros(3)
        self._msg = ctypes.create_string_buffer(layout[1])

    def __getstate__(self):
        return {"state": self._buf.tobytes(), "layout": self._layout}

    def __setstate__(self, state):
        self.__init__(np.frombuffer(state["state"], dtype=np.uint64).copy(),
                      tuple(state["layout"]))

    def _pointers(self) -> tuple | None:
        ptrs = self._ptrs
        if ptrs is None:
            reset, _ = _function("auvftc_plant_lib_reset")
            step, _ = _function("auvftc_plant_lib_step")
            layout, _ = _layout()
            if reset is None or step is None or layout != self._layout:
                return None        # no library, or one of another struct layout
            ptrs = self._ptrs = (address(self._buf), address(self._out),
                                 address(self._tau), self._msg, reset, step)
        return ptrs

    def reset(self) -> np.ndarray | None:
        ptrs = self._pointers()
        if ptrs is None:
            return None
        ptrs[4](ptrs[0], ptrs[1])
        return self._out.copy()

    def step(self, tau: np.ndarray, h: float) -> np.ndarray | None:
        """tau (3,) [N, N, N·m] (any float array of that shape), h [s]."""
        ptrs = self._pointers()
        if ptrs is None:
            return None
        self._tau[:] = tau
        if ptrs[5](ptrs[0], ptrs[2], h, ptrs[1], ptrs[3]):
            raise CoreRefusal(self._msg.value.decode("utf-8", "replace"))
        return self._out.copy()

    def why_unavailable(self) -> str:
        """Why :meth:`step` / :meth:`reset` returned None."""
        layout, why = _layout()
        if layout is None:
            return why
        return (f"the plant core library ({why}) has another struct layout than this "
                f"state's ({layout[0]} bytes, the state {self._layout[0]})")

    def streams(self) -> dict[str, Stream]:
        """The three random streams at the core's position (disturbances.STREAMS
        order), read from the struct's bytes without the library: the 128-bit PCG64
        state and increment of each (auvftc_rng: state hi, lo, inc hi, lo)."""
        raw = self._buf.tobytes()
        out = {}
        for name, offset in zip(STREAMS, self._layout[3:6]):
            s_hi, s_lo, i_hi, i_lo = struct.unpack_from("=4Q", raw, offset)
            stream = Stream.__new__(Stream)
            stream.__setstate__({"state": (s_hi << 64) | s_lo, "inc": (i_hi << 64) | i_lo})
            out[name] = stream
        return out

    def aiding_state(self) -> dict:
        """The aiding suite's state read from the struct's bytes without the library, as
        :class:`~auvftc.model.aiding.AidingSuite`'s attributes: ``streams`` ("fix",
        "heading2"), ``bias`` [rad], ``next_ping``, ``pending`` (the fixes in flight,
        oldest first, each (t_due, fix_t, fix_x, fix_y) [s, s, m, m]) and ``last`` (the
        held fix (fix_x, fix_y, fix_t) [m, m, s])."""
        raw = self._buf.tobytes()
        streams = {}
        for name, offset in zip(AIDING_STREAMS, self._layout[9:11]):
            s_hi, s_lo, i_hi, i_lo = struct.unpack_from("=4Q", raw, offset)
            stream = Stream.__new__(Stream)
            stream.__setstate__({"state": (s_hi << 64) | s_lo, "inc": (i_hi << 64) | i_lo})
            streams[name] = stream
        bias_at, next_at, count_at, pending_at, last_at = self._layout[11:16]
        (count,) = struct.unpack_from("=q", raw, count_at)
        return {"streams": streams,
                "bias": struct.unpack_from("=d", raw, bias_at)[0],
                "next_ping": struct.unpack_from("=q", raw, next_at)[0],
                "pending": [struct.unpack_from("=4d", raw, pending_at + 32 * k)
                            for k in range(count)],
                "last": struct.unpack_from("=3d", raw, last_at)}


def core_covers(config) -> str:
    """'' if the core runs a PlantConfig, else why not: integrator = "solve_ivp" (scipy's
    DOP853 is the named reference integrator; the core's C DOP853 agrees with it only to
    about 1e-11), a seed or max_substeps beyond the core's uint32_t / int32_t, or aiding
    (docs/spec.md §1, "Aiding sensors") with a latency of more than
    AIDING_MAX_LATENCY_PERIODS ping periods (more fixes in flight than the core's queue
    holds)."""
    if config.integrator != "rk4":
        return (f"integrator = {config.integrator!r} runs scipy's DOP853 in Python "
                "(the reference integrator; the plant core runs rk4 only)")
    if config.seed > SEED_MAX:
        return f"the plant core's seed is 32-bit: seed = {config.seed} runs in Python"
    if config.max_substeps > SUBSTEPS_MAX:
        return (f"the plant core's max_substeps is 32-bit: max_substeps = "
                f"{config.max_substeps} runs in Python")
    if (config.aiding and config.fix_latency_s
            > AIDING_MAX_LATENCY_PERIODS * config.fix_period_s):
        # the same comparison as the core's check (plant_core.c, check_aiding)
        return (f"the plant core holds at most {AIDING_MAX_PENDING} acoustic fixes in "
                f"flight: fix_latency_s = {config.fix_latency_s} s, more than "
                f"{AIDING_MAX_LATENCY_PERIODS} x fix_period_s = {config.fix_period_s} s, "
                "runs in Python")
    return ""


def plant_core(params: VehicleParams, config) -> tuple[PlantCore | None, str]:
    """A :class:`PlantCore` for ``params`` and a PlantConfig the core covers
    (:func:`core_covers`), reset, and the library's reason ("compiled ...", "shipped
    ..."); or None and why not (the library is not available, or the core refused the
    configuration). Raises NumericalError where the reference plant's reset does (the
    aiding sample at t = 0 not finite, docs/spec.md §1, "Aiding sensors"), with its
    message.

    The core runs with the vehicle constants as the Python model packed them
    (:func:`~auvftc.model.kernel.pack_vehicle`: M^-1 as numpy computed it), so that its
    state equals the reference path's to the last bit whatever LAPACK numpy uses.
    """
    layout, why = _layout()
    if layout is None:
        return None, why
    init, _ = _function("auvftc_plant_lib_init")
    if layout[16] != AIDING_MAX_PENDING:        # core_covers decided with the constant
        return None, (f"the plant core library holds {layout[16]} acoustic fixes in flight, "
                      f"this package expects {AIDING_MAX_PENDING}")
    buf = np.zeros(-(-layout[0] // 8), dtype=np.uint64)
    c, ints = _flat_config(config)
    vehicle = _flat_vehicle(params)
    veh = np.ascontiguousarray(pack_vehicle(params))
    out = np.zeros(OUT_SIZE)
    msg = ctypes.create_string_buffer(layout[1])
    rc = init(address(buf), address(c), address(ints), address(vehicle), address(veh),
              address(out), msg)
    if rc == INIT_NUMERICAL:
        raise NumericalError(msg.value.decode("utf-8", "replace"))
    if rc:
        return None, f"the plant core refused the configuration: {msg.value.decode()}"
    return PlantCore(buf, layout), why
