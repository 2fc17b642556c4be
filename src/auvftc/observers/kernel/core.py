"""The standalone DualEKF core (src/auvftc/standalone/c/dual_ekf_core.{h,c}) through
ctypes: the compiled fast path of :class:`auvftc.observers.dual_ekf.DualEKF`
(``kernel = "fast"``; docs/observers.md "The compiled fast path", docs/spec.md §3, §12).

One call of ``dekf_lib_step_aided`` (``standalone/c/dual_ekf_core_lib.c``, the unity
build of the core, the sensor FDI core and the compiled sample ``dual_ekf_step.c``) runs a
whole sample of ``DualEKF.step(y, u, aid)``: the input checks and reject-and-hold, the
filter sample, the change test, the sensor FDI tests and filter bank, the aiding sensors'
fusion (observers.aiding: the gyro heading's bias as the filters' last state, the fix and
the gyro heading fused in the main filter and in every bank filter, the aiding tests and
their part in the change test), the drift hypothesis with its drift-free twin, the fault
detector and the outputs. The configuration is filled from DualEKFSettings through the core's own field table (``dual_ekf_fields``), so the mapping
cannot drift from the C. The core's state is one plain struct: :class:`DualEKFCore`
pickles it as bytes (the DualEKF FMU's get/set FMU state, auvftc.fmi.state).
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

from ...clib import KernelObject, address, load_function
from ...errors import ConfigError
from ...model.vehicle import VehicleParams

__all__ = ["CORE_SOURCE", "Layout", "DualEKFCore", "dual_ekf_core", "core_library",
           "NOUT", "NAID", "NEXTRA", "STATE_MAX", "ERR_LEN", "FIELD_TYPES", "settings_value",
           "vehicle29", "unpack_outputs", "config", "STATE_ARRAYS", "STATE_SCALARS"]


class Layout:
    """Offsets of one filter's state in the core (dual_ekf_step's ``layout``, the
    DEKF_STATE_MAX doubles of dual_ekf_filter.s) for state dimension n: x (n), P (n, n),
    gamma (3), P_gamma (3, 3), dx_dgamma (n, 3), dP_dgamma (3, n, n), change_Z (3),
    change_V (3, 3)."""

    __slots__ = ("n", "x", "P", "gamma", "Pg", "dx", "dP", "Z", "V", "size")

    def __init__(self, n: int) -> None:
        self.n = n
        self.x = 0
        self.P = self.x + n
        self.gamma = self.P + n * n
        self.Pg = self.gamma + 3
        self.dx = self.Pg + 9
        self.dP = self.dx + n * 3
        self.Z = self.dP + 3 * n * n
        self.V = self.Z + 3
        self.size = self.V + 9


CORE_SOURCE = (Path(__file__).resolve().parents[2] / "standalone" / "c"
               / "dual_ekf_core_lib.c")

#: doubles of dekf_lib_outputs (dual_ekf_outputs), of dekf_lib_filter's extra
NOUT, NEXTRA = 47, 14
#: doubles after those NOUT in dekf_lib_outputs_aided: aiding_fault (2),
#: aiding_detection_time (2), heading2_bias_hat
NAID = 5
#: doubles of a filter's state (DEKF_STATE_MAX: Layout(9), the largest state: the six, the
#: drift states and the aiding fusion's gyro-heading bias; dekf_lib_filter writes
#: Layout(n).size of them)
STATE_MAX = Layout(9).size
#: bytes of a message (AUVFTC_ERR_LEN)
ERR_LEN = 1024
#: dual_ekf_type
FIELD_TYPES = {0: "real", 1: "int", 2: "bool", 3: "choice"}

_vp, _ip = ctypes.c_void_p, ctypes.c_int
#: name -> (result type, argument types) of the library's entry points
_SIGNATURES = {
    "dekf_lib_core_size": (ctypes.c_size_t, []),
    "dekf_lib_config_size": (ctypes.c_size_t, []),
    "dekf_lib_n_fields": (ctypes.c_size_t, []),
    "dekf_lib_field": (ctypes.c_char_p, [ctypes.c_size_t] + [_vp] * 6 + [ctypes.c_size_t]),
    "dekf_lib_init": (_ip, [_vp] * 4),
    "dekf_lib_step": (_ip, [_vp] * 5),
    "dekf_lib_outputs": (None, [_vp] * 3),
    "dekf_lib_filter": (_ip, [_vp, _ip, _vp, _vp]),
    "dekf_lib_set_filter": (None, [_vp, _ip, _vp]),
    "dekf_lib_step_aided": (_ip, [_vp] * 6),
    "dekf_lib_outputs_aided": (None, [_vp] * 3),
    "dekf_lib_aiding_size": (ctypes.c_size_t, []),
    "dekf_lib_aiding": (_ip, [_vp, _ip, _vp]),
    "dual_ekf_core_reset": (None, [_vp]),
    "dual_ekf_config_defaults": (None, [_vp]),
    "dual_ekf_config_set_real": (_ip, [_vp, ctypes.c_char_p, _vp, _ip, _vp]),
    "dual_ekf_config_set_int": (_ip, [_vp, ctypes.c_char_p, _ip, _vp]),
    "dual_ekf_config_set_choice": (_ip, [_vp, ctypes.c_char_p, ctypes.c_char_p, _vp]),
}


class _Library:
    """The loaded entry points (attributes named as in C), the buffer sizes and the
    field table (key, type, count, offset)."""

    def __init__(self, functions: dict) -> None:
        self.__dict__.update(functions)
        self.core_size = int(self.dekf_lib_core_size())
        self.config_size = int(self.dekf_lib_config_size())
        self.aiding_size = int(self.dekf_lib_aiding_size())
        fields = []
        for i in range(self.dekf_lib_n_fields()):
            t, c, r, f = (ctypes.c_int(), ctypes.c_int(), ctypes.c_int(), ctypes.c_int())
            off = ctypes.c_size_t()
            ch = ctypes.create_string_buffer(256)
            key = self.dekf_lib_field(i, *(ctypes.byref(v) for v in (t, c, r, off, f)),
                                      ch, 256)
            fields.append((key.decode(), FIELD_TYPES[t.value], c.value, off.value))
        self.fields = tuple(fields)


#: the library of this process once loaded (like clib's function cache, a failure is
#: not kept)
_LOADED: list[_Library] = []


def core_library() -> tuple[_Library | None, str]:
    """The core's library (compiled once per source hash, :mod:`auvftc.clib`) and the
    reason (e.g. "shipped dual_ekf_core_lib-<key>.so"), or None and why not."""
    functions, why = {}, ""
    for name, (res, args) in _SIGNATURES.items():
        fn, why = load_function(CORE_SOURCE, name, args, res)
        if fn is None:
            return None, why
        functions[name] = fn
    if not _LOADED:
        _LOADED.append(_Library(functions))
    return _LOADED[0], why


def settings_value(st, key: str):
    """The value of a field-table key ("lambda_w", "fdi.threshold") in DualEKFSettings."""
    head, _, rest = key.partition(".")
    v = getattr(st, head)
    return getattr(v, rest) if rest else v


def vehicle29(p: VehicleParams) -> np.ndarray:
    """The vehicle as dekf_lib_init takes it (29,): M (9), D_lin (9), D_quad (3),
    tau_min (3), tau_max (3), r_max, psi_max."""
    return np.concatenate([np.ravel(p.M), np.ravel(p.D_lin), np.ravel(p.D_quad),
                           p.tau_min, p.tau_max, [p.r_max, p.psi_max]]).astype(float)


def _message(buf: np.ndarray) -> str:
    raw = buf.tobytes()
    return raw[:raw.find(b"\0")].decode(errors="replace") if b"\0" in raw else raw.decode()


def _buffer(nbytes: int) -> np.ndarray:
    """A zeroed buffer of at least nbytes for a C struct, 8-byte aligned (float64 items,
    whatever the pickle or the allocator does with a byte array)."""
    return np.zeros(-(-nbytes // 8))


def config(lib: _Library, st) -> np.ndarray:
    """The core's dual_ekf_config (a buffer of its bytes, :func:`_buffer`) of validated
    DualEKFSettings, set field by field through the core's field table (the defaults
    first). Raises ConfigError with the core's message if a value does not fit its field
    (a settings class out of step with dual_ekf_core.c)."""
    cfg = _buffer(lib.config_size)
    err = np.zeros(ERR_LEN, dtype=np.uint8)
    pc, pe = address(cfg), address(err)
    lib.dual_ekf_config_defaults(pc)
    for key, kind, _count, _offset in lib.fields:
        v, k = settings_value(st, key), key.encode()
        if kind == "real":
            a = np.ascontiguousarray(np.asarray(v, dtype=float).ravel())
            rc = lib.dual_ekf_config_set_real(pc, k, address(a), a.size, pe)
        elif kind == "choice":
            rc = lib.dual_ekf_config_set_choice(pc, k, str(v).encode(), pe)
        else:
            rc = lib.dual_ekf_config_set_int(pc, k, int(v), pe)
        if rc:
            raise ConfigError(f"DualEKF settings do not fit the C core's field {key!r}: "
                              f"{_message(err)} (update dual_ekf_core.c's field table)")
    return cfg


def unpack_outputs(o: np.ndarray) -> dict:
    """dekf_lib_outputs' 47 doubles (and the NAID of dekf_lib_outputs_aided after them, if
    ``o`` has them) as ObserverOutput's fields (views into ``o``, except the tuples and
    scalars): x_hat, gamma_hat, P_diag, innovation_norm, status (0 / 1), d_hat (2,),
    Pw_diag, detection_time, fault_detected, adapting, change_stat, drift_selected,
    sensor_fault, sensor_bias_hat, sensor_detection_time, t, k; aiding_fault (2 bools),
    aiding_detection_time (2,) [s], heading2_bias_hat [rad] (False, -1 and 0 without
    them, as with the fusion off)."""
    aid = o[NOUT:NOUT + NAID] if o.size >= NOUT + NAID else (0.0, 0.0, -1.0, -1.0, 0.0)
    return {"x_hat": o[0:6], "gamma_hat": o[6:9], "P_diag": o[9:15],
            "innovation_norm": float(o[15]), "status": int(o[17]), "d_hat": o[18:20],
            "Pw_diag": o[20:23], "detection_time": tuple(float(v) for v in o[23:26]),
            "fault_detected": tuple(bool(b) for b in o[26:29]), "adapting": bool(o[29]),
            "change_stat": float(o[30]), "drift_selected": bool(o[31]),
            "sensor_fault": tuple(bool(b) for b in o[32:38]), "sensor_bias_hat": o[38:44],
            "sensor_detection_time": float(o[44]), "t": float(o[45]), "k": int(o[46]),
            "aiding_fault": (bool(aid[0]), bool(aid[1])),
            "aiding_detection_time": (float(aid[2]), float(aid[3])),
            "heading2_bias_hat": float(aid[4])}


#: the filter state kept in the core (DualEKF's attributes; Layout order), writable
STATE_ARRAYS = ("x", "P", "gamma", "P_gamma", "dx_dgamma", "dP_dgamma", "change_Z",
                "change_V")
#: the read-only rest: each filter's scalars and fault detector, the drift hypothesis,
#: the aiding fusion's state (an observers.aiding.AidingState; None with the fusion off)
STATE_SCALARS = ("change_stat", "fast_end", "adapting", "innovation_norm",
                 "fault_detected", "detection_time", "drift_llr", "drift_evidence",
                 "drift_selected", "aiding_state")


class DualEKFCore(KernelObject):
    """One initialised DualEKF core (dual_ekf_core): ``reset()``, ``step(y, u, aid)`` ->
    the NOUT + NAID outputs (dekf_lib_outputs_aided; a view, valid until the next call)
    and the status message, ``state(which)`` -> filter ``which``'s state (0 the main
    filter, 1 the drift-free twin of drift_select) as DualEKF names it (STATE_ARRAYS,
    STATE_SCALARS: read-only arrays; x (n,), P (n, n), gamma (3,), P_gamma (3, 3),
    dx_dgamma (n, 3), dP_dgamma (3, n, n), change_Z (3,), change_V (3, 3); aiding_state
    an AidingState or None), ``set_state(which, name, value)`` for the arrays. Part of
    the DualEKF FMU's state: pickled as the struct's bytes (no addresses; KernelObject),
    the aiding fusion's state included."""

    __slots__ = ("_core", "_y", "_u", "_aid", "_o", "_msg", "_ptrs", "_cache")

    def __init__(self, core: np.ndarray) -> None:
        self._core = core
        self._y, self._u = np.zeros(6), np.zeros(3)
        self._aid = np.zeros(5)
        self._o = np.zeros(NOUT + NAID)
        self._msg = np.zeros(ERR_LEN, dtype=np.uint8)
        self._ptrs: tuple | None = None
        self._cache: dict = {}

    def __getstate__(self):
        state = super().__getstate__()
        state.pop("_cache")
        return state

    def __setstate__(self, state):
        super().__setstate__(state)
        self._cache = {}

    def _lib(self) -> _Library:
        """The library, with the buffers' addresses in ``_ptrs`` (lib, core, y, u, o,
        msg, aid): taken once per process (not pickled, KernelObject)."""
        if self._ptrs is not None:
            return self._ptrs[0]
        lib, why = core_library()
        if lib is None:               # a state restored where the library cannot be had
            raise ConfigError(f"the dual EKF core library is unavailable ({why}): install "
                              "a C compiler, or restore the state in the process that "
                              "saved it")
        self._ptrs = (lib, *(address(a) for a in (self._core, self._y, self._u, self._o,
                                                  self._msg, self._aid)))
        return lib

    def reset(self) -> None:
        """Observer.reset: back to the prior at t_0."""
        lib = self._lib()
        lib.dual_ekf_core_reset(self._ptrs[1])
        self._cache.clear()

    def outputs(self) -> tuple[np.ndarray, str]:
        """The latest sample's outputs (NOUT + NAID,) and its status message ("" when
        ok)."""
        lib = self._lib()
        p = self._ptrs
        lib.dekf_lib_outputs_aided(p[1], p[4], p[5])
        return self._o, (_message(self._msg) if self._o[17] else "")

    def step(self, y: np.ndarray, u: np.ndarray, aid=None) -> tuple[np.ndarray, str]:
        """One sample: y (6,) at t_k, u (3,) = u(k-1) [N, N, N·m], aid the aiding sensors'
        sample (an AidingSample, fix_t on the library's time axis; None: no aiding data
        this sample, nothing of the fusion runs; ignored with the fusion off); the
        outputs (NOUT + NAID,) and the status message ("" when ok). A non-finite input or
        a numerical failure is status 1 with the estimate held, as in Observer.step."""
        lib = self._lib()
        p = self._ptrs
        self._y[:] = y
        self._u[:] = u
        self._cache.clear()
        if aid is None:
            pa = None
        else:
            self._aid[:] = (aid.fix_x, aid.fix_y, aid.fix_t, 1.0 if aid.fix_valid else 0.0,
                            aid.heading2)
            pa = p[6]
        lib.dekf_lib_step_aided(p[1], p[2], p[3], pa, p[4], p[5])   # nonzero: uninitialised
        return self._o, (_message(self._msg) if self._o[17] else "")

    def _aiding_state(self, which: int):
        """Filter ``which``'s AidingState (observers.aiding), or None with the fusion
        off."""
        from ..aiding import AidingState
        lib = self._lib()
        a = np.zeros(lib.aiding_size)
        L = lib.dekf_lib_aiding(self._ptrs[1], which, address(a))
        if L == 0:
            return None
        w = a[14:]
        h2, r, d = (w[:L + 1].copy(), w[L + 1:2 * L + 2].copy(),
                    w[2 * L + 2:3 * L + 2].copy())
        for arr in (h2, r, d):
            arr.setflags(write=False)
        return AidingState(
            b_hat=float(a[0]), P_b=float(a[1]), last_fix_t=float(a[2]),
            outlier_until=float(a[3]), h2_window=h2, r_window=r, pos=int(a[4]),
            seen=int(a[5]), rate_alarm_t=float(a[6]), d_window=d, d_pos=int(a[7]),
            d_seen=int(a[8]), flags=(bool(a[9]), bool(a[10])), fix_rejected=int(a[11]),
            flag_time=(float(a[12]), float(a[13])))

    def state(self, which: int = 0) -> dict:
        """Filter ``which``'s state (see the class docstring), read-only."""
        hit = self._cache.get(which)
        if hit is not None:
            return hit
        lib = self._lib()
        s, extra = np.zeros(STATE_MAX), np.zeros(NEXTRA)
        n = lib.dekf_lib_filter(self._ptrs[1], which, address(s), address(extra))
        L = Layout(n)
        out = {"x": s[L.x:L.P], "P": s[L.P:L.gamma].reshape(n, n),
               "gamma": s[L.gamma:L.Pg], "P_gamma": s[L.Pg:L.dx].reshape(3, 3),
               "dx_dgamma": s[L.dx:L.dP].reshape(n, 3),
               "dP_dgamma": s[L.dP:L.Z].reshape(3, n, n), "change_Z": s[L.Z:L.V],
               "change_V": s[L.V:L.size].reshape(3, 3)}
        s.setflags(write=False)
        out.update(change_stat=float(extra[0]), fast_end=int(extra[1]),
                   adapting=bool(extra[2]), innovation_norm=float(extra[3]),
                   drift_llr=float(extra[4]), drift_evidence=int(extra[5]),
                   drift_selected=bool(extra[6]),
                   fault_detected=tuple(bool(b) for b in extra[8:11]),
                   detection_time=tuple(float(v) for v in extra[11:14]),
                   aiding_state=self._aiding_state(which))
        self._cache[which] = out
        return out

    def set_state(self, which: int, name: str, value) -> None:
        """Overwrite one array of filter ``which``'s state (STATE_ARRAYS; its shape)."""
        if name not in STATE_ARRAYS:
            raise AttributeError(f"{name!r} of the dual EKF is computed by the C core and "
                                 f"read-only (writable: {', '.join(STATE_ARRAYS)})")
        cur = self.state(which)
        v = np.asarray(value, dtype=float)
        if v.shape != cur[name].shape:
            raise ValueError(f"{name!r} must have shape {cur[name].shape}, got {v.shape}")
        n = cur["x"].size
        L = Layout(n)
        s = np.zeros(STATE_MAX)
        s[:L.size] = np.concatenate([np.ravel(cur[k]) for k in STATE_ARRAYS])
        start = {"x": L.x, "P": L.P, "gamma": L.gamma, "P_gamma": L.Pg, "dx_dgamma": L.dx,
                 "dP_dgamma": L.dP, "change_Z": L.Z, "change_V": L.V}[name]
        s[start:start + v.size] = v.ravel()
        lib = self._lib()
        lib.dekf_lib_set_filter(self._ptrs[1], which, address(s))
        self._cache.clear()


def dual_ekf_core(params: VehicleParams, settings) -> tuple[DualEKFCore | None, str, bool]:
    """(core, why, available): an initialised :class:`DualEKFCore` for these validated
    DualEKFSettings and the library's reason; or None, why, and whether the library was
    available (True: the core refuses these settings, ``why`` its message -- a sensor FDI
    window or an aiding rate-test window beyond its fixed arrays, a sample count beyond
    2^53; dual_ekf_core.h)."""
    lib, why = core_library()
    if lib is None:
        return None, why, False
    cfg = config(lib, settings)
    core = _buffer(lib.core_size)
    msg = np.zeros(ERR_LEN, dtype=np.uint8)
    veh = vehicle29(params)
    if lib.dekf_lib_init(address(core), address(cfg), address(veh), address(msg)):
        return None, f"the C core refuses these settings: {_message(msg)}", True
    return DualEKFCore(core), why, True
