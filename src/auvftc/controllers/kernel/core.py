"""The C core of the MPC-RNN sample behind the Python MPCNPL's fast path (docs/controllers.md,
"The compiled fast path"; docs/spec.md §4, §5, §10).

``standalone/c/mpcrnn_core_lib.c`` compiles the standalone MPCRNN FMU's core
(``mpcrnn_core.c``: input checks, excitation levels and dither, reference preview, DMC
offset, drift feedforward, ``mpc_build``, constraint rows, the network ``rnn_fast``,
warm-start shift, applied input, violation, every fallback) into one library
(:mod:`auvftc.clib`). :class:`CoreKernel` holds one core (its struct as bytes, so a
controller pickles into FMU states, auvftc.fmi.state) and runs a sample in one ctypes
call; :class:`CoreProblem` reads that sample's QP data back from the scratch the core
filled, so ``MPCNPL.last_info["problem"]`` is the QP the core solved.

The settings reach the core as the FMI layer sets them: field by field through the
core's field table (``mpcrnn_fields``) with the generic setters (:func:`core_config`);
the core validates them (``mpcrnn_core_init``). :func:`core_kernel` returns None and
why when the core does not apply (:func:`refusal`: another QP backend or the reference
network named in ``qp_settings``, a reference of another type, the core's capacities
such as N <= 100, no C compiler); the controller then runs its Python fast path.

The core has no clock: ``solve_time`` and ``last_info["qp_time"]`` are measured in
Python around the call (as the FMI layer measures around ``mpcrnn_core_sample``).
"""

from __future__ import annotations

import ctypes
from pathlib import Path
from typing import Any

import numpy as np

from ...clib import KernelObject, address, load_function
from ...errors import InputError
from ...model.vehicle import VehicleParams
from ...qp.rnn import RNNSolver
from ...qp.rnn_fast import INFO_KEYS, STATUS as QP_STATUS
from ..reference import Cosine, Setpoint, Waypoints

__all__ = ["SOURCE", "CoreKernel", "CoreProblem", "core_kernel", "core_config",
           "setting_value", "refusal", "fields", "vehicle_flat", "IO_IN", "IO_OUT"]

SOURCE = Path(__file__).resolve().parents[2] / "standalone" / "c" / "mpcrnn_core_lib.c"
#: the field types of the C table (mpcrnn_type)
REAL, INT, BOOL, CHOICE = range(4)
#: the scratch blocks (mpcrnn_core.h MPCRNN_SCR_*), in order
BLOCKS = ("in", "r_bar", "y0", "Ad", "Bd", "G", "H", "f", "work", "rbar2", "E", "lower",
          "upper", "du", "z", "info", "qp", "traj")
#: io of mpcrnn_lib_step: inputs x_hat (6), gamma_hat (3), d_hat (2), Pw_diag (3),
#: adapting (1), u(k-1) (3); then the outputs from IO_OUT: tau_cmd (3), excitation levels
#: (2), violation, qp_iterations, status, fallback, solve_time
IO_IN, IO_OUT, IO_SIZE = 18, 18, 28
#: the messages of the core's fallback reasons (as the Python fast path words them)
MESSAGES = {"prediction_nonfinite": "held-input prediction is not finite",
            "linearization_nonfinite": "linearised model is not finite",
            "qp_nonfinite": "QP data or solution is not finite",
            "qp_invalid": "QP data rejected: H must be positive definite (Cholesky "
                          "factorisation failed)",
            "numerical_error": "non-finite command"}

_P, _D, _I, _S = ctypes.c_void_p, ctypes.c_double, ctypes.c_int, ctypes.c_size_t
#: name -> (argument types, result type) of the library's functions used here
SIGNATURES = {
    "mpcrnn_lib_sizeof": ([_I], _S), "mpcrnn_lib_n_fields": ([], _S),
    "mpcrnn_lib_field": ([_I, _P, _P], ctypes.c_char_p),
    "mpcrnn_lib_field_choice": ([_I, _I], ctypes.c_char_p),
    "mpcrnn_config_defaults": ([_P], None),
    "mpcrnn_config_set_real": ([_P, ctypes.c_char_p, _P, _I, _P], _I),
    "mpcrnn_config_set_int": ([_P, ctypes.c_char_p, _I, _P], _I),
    "mpcrnn_config_set_choice": ([_P, ctypes.c_char_p, ctypes.c_char_p, _P], _I),
    "mpcrnn_lib_init": ([_P, _P, _P, _P], _I),
    "mpcrnn_core_scratch_layout": ([_P, _P], _S),
    "mpcrnn_lib_step": ([_P, _D, _P, _P, _P, _P], _I),
    "mpcrnn_lib_reset": ([_P, _P], None),
    "mpcrnn_lib_state": ([_P, _P], None),
}


def function(name: str):
    """The library's C function ``name`` (types set) and the reason, or None and why."""
    args, res = SIGNATURES[name]
    return load_function(SOURCE, name, args, res)


def _fn(name: str):
    return function(name)[0]


_FIELDS: dict[str, tuple] | None = None


def fields() -> dict[str, tuple]:
    """The core's field table: key -> (type, count, rows, fmu_parameter, list, width,
    choices, offset) (read once per process; the library must be loadable)."""
    global _FIELDS
    if _FIELDS is None:
        out = {}
        field, choice = _fn("mpcrnn_lib_field"), _fn("mpcrnn_lib_field_choice")
        for i in range(_fn("mpcrnn_lib_n_fields")()):
            ints = (ctypes.c_int * 7)()
            offs = (ctypes.c_size_t * 2)()
            key = field(i, ints, offs).decode()
            choices = tuple(choice(i, j).decode() for j in range(ints[6]))
            out[key] = (*ints[:6], choices, offs[0])
        _FIELDS = out
    return _FIELDS


#: the Python reference classes and the core's reference.kind
REFERENCE_KINDS = {Setpoint: "setpoint", Cosine: "cosine", Waypoints: "waypoints"}


def setting_value(s: Any, key: str) -> Any:
    """The value of a core settings key (as the C table names it, e.g.
    ``"excitation.sd_on"``) in MPCSettings ``s``; None if the settings do not hold it (a
    field of another reference kind). ``qp_settings.*`` are the network's settings as
    the controller's solver gets them (RNNSolver.DEFAULTS, the controller's kernel, the
    table's own entries; mpc.make_qp_solver)."""
    if key.startswith("reference."):
        sub, ref = key.split(".", 1)[1], s.reference
        if sub == "kind":
            return REFERENCE_KINDS[type(ref)]
        return getattr(ref, sub, None)
    if key.startswith("qp_settings."):
        table = {**RNNSolver.DEFAULTS, "kernel": s.kernel, **dict(s.qp_settings)}
        return table.get(key.split(".", 1)[1])
    if key.startswith("excitation."):
        return getattr(s.excitation, key.split(".", 1)[1])
    return getattr(s, key)


def refusal(s: Any) -> str | None:
    """Why MPCSettings ``s`` do not run on the core (None: they do, if the core's own
    validation accepts them, :func:`core_kernel`)."""
    if s.qp_backend != "rnn":
        return (f"qp_backend = {s.qp_backend!r} solves with the pip package in Python "
                "(the C core solves with 'rnn' only)")
    if dict(s.qp_settings).get("kernel", s.kernel) != "fast":
        return "qp_settings.kernel = 'reference' asks for the numpy network"
    if type(s.reference) not in REFERENCE_KINDS:
        return (f"the reference {type(s.reference).__name__} has no C form (setpoint, "
                "cosine and waypoints have)")
    unknown = set(dict(s.qp_settings)) - set(RNNSolver.DEFAULTS)
    if unknown:   # RNNSolver refuses them first; kept so the mapping below is total
        return f"qp_settings {sorted(unknown)} have no C form"
    return None


class _Err:
    """An auvftc_err buffer (never pickled: made per call that can fail)."""

    def __init__(self) -> None:
        self.buf = ctypes.create_string_buffer(int(_fn("mpcrnn_lib_sizeof")(2)))

    @property
    def text(self) -> str:
        return self.buf.value.decode(errors="replace")


def core_config(s: Any) -> tuple[ctypes.Array | None, str]:
    """An ``mpcrnn_config`` (bytes buffer) of MPCSettings ``s``, set from the defaults field
    by field through the table and the generic setters, as the FMI layer sets it; or
    None and the setter's message."""
    cfg = ctypes.create_string_buffer(int(_fn("mpcrnn_lib_sizeof")(0)))
    _fn("mpcrnn_config_defaults")(cfg)
    err = _Err()
    set_real, set_int = _fn("mpcrnn_config_set_real"), _fn("mpcrnn_config_set_int")
    set_choice = _fn("mpcrnn_config_set_choice")
    for key, (typ, *_rest) in fields().items():
        value = setting_value(s, key)
        if value is None:
            continue
        k = key.encode()
        if typ == REAL:
            arr = np.ascontiguousarray(np.asarray(value, dtype=float).ravel())
            rc = set_real(cfg, k, address(arr), arr.size, err.buf)
        elif typ in (INT, BOOL):
            rc = set_int(cfg, k, int(value), err.buf)
        else:
            rc = set_choice(cfg, k, str(value).encode(), err.buf)
        if rc:
            return None, err.text
    return cfg, ""


def vehicle_flat(p: VehicleParams) -> np.ndarray:
    """(29,) the vehicle as mpcrnn_lib_init reads it: M (9), D_lin (9), D_quad (3),
    tau_min (3), tau_max (3), r_max, psi_max (SPEC §1 units)."""
    return np.concatenate([np.ravel(p.M), np.ravel(p.D_lin), np.ravel(p.D_quad),
                           p.tau_min, p.tau_max, [p.r_max, p.psi_max]]).astype(float)


class CoreProblem:
    """The QP data of one core sample (the attributes of :class:`..mpc.MPCProblem`), read
    from the scratch the core filled: views made on access, so a sample pays nothing for
    data nobody reads. y0 (N, 6) with the DMC offset, r_bar (N, 6), G (6N, 3Nu), Ad (6, 6),
    Bd (6, 3), H (3Nu, 3Nu), f (3Nu,), E (m, 3Nu), lower/upper (m,), row counts."""

    __slots__ = ("_buf", "_off", "_N", "_nd", "_m", "n_input", "n_du", "n_y")

    def __init__(self, buf: np.ndarray, off: tuple, N: int, nd: int, m: int,
                 n_du: int, n_y: int) -> None:
        self._buf, self._off, self._N, self._nd, self._m = buf, off, N, nd, m
        self.n_input, self.n_du, self.n_y = nd, n_du, n_y

    def _block(self, name: str, shape: tuple) -> np.ndarray:
        o = self._off[BLOCKS.index(name)]
        return self._buf[o:o + int(np.prod(shape))].reshape(shape)

    y0 = property(lambda self: self._block("y0", (self._N, 6)))
    r_bar = property(lambda self: self._block("r_bar", (self._N, 6)))
    G = property(lambda self: self._block("G", (6 * self._N, self._nd)))
    Ad = property(lambda self: self._block("Ad", (6, 6)))
    Bd = property(lambda self: self._block("Bd", (6, 3)))
    H = property(lambda self: self._block("H", (self._nd, self._nd)))
    f = property(lambda self: self._block("f", (self._nd,)))
    E = property(lambda self: self._block("E", (self._m, self._nd)))
    lower = property(lambda self: self._block("lower", (self._m,)))
    upper = property(lambda self: self._block("upper", (self._m,)))

    def closed_form(self) -> np.ndarray:
        """The unconstrained minimiser -H^-1 f (as MPCProblem.closed_form)."""
        return np.linalg.solve(self.H, -self.f)

    def violation(self, du: np.ndarray) -> float:
        """max(0, lower - E du, E du - upper) over all rows (as MPCProblem.violation)."""
        if self._m == 0:
            return 0.0
        Ex = self.E @ du
        return float(max(0.0, np.max(self.lower - Ex), np.max(Ex - self.upper)))

    def __getstate__(self):
        return {k: getattr(self, k) for k in self.__slots__}

    def __setstate__(self, state):
        for k, v in state.items():
            object.__setattr__(self, k, v)


class CoreKernel(KernelObject):
    """One MPC-RNN core (``mpcrnn_core``) of a controller (fixed settings and vehicle).

    ``step(t, x, g, d, pw, adapting, u_prev)`` runs one sample (one ctypes call) and
    returns the status text ("solved", "max_iter", "fallback:<reason>"); the outputs are
    then in ``io[IO_OUT:]`` (tau_cmd [N, N, N·m], excitation levels, violation,
    iterations, status code, fallback) and the sample's QP data in ``scratch``
    (:meth:`problem`, :meth:`qp`). ``reset(u0)`` is Controller.reset.
    """

    # The struct is the core's whole state (auvftc_core.h: no pointers), kept in a numpy
    # byte array so that the controller pickles (FMU states): ``_ptrs`` (its address) is
    # taken again after unpickling (KernelObject).
    __slots__ = ("N", "nd", "m", "n_du", "n_y", "size", "_core", "_io", "_off", "_text",
                 "_err", "_o_qp", "_o_du", "_o_info", "scratch", "_ptrs")

    def __init__(self, core: np.ndarray, N: int, Nu: int, output_constraints: bool) -> None:
        self._core = core
        off = (ctypes.c_size_t * len(BLOCKS))()
        self.size = int(_fn("mpcrnn_core_scratch_layout")(address(core), off))
        self._off = tuple(int(o) for o in off)
        self._o_qp, self._o_du, self._o_info = (self._off[BLOCKS.index(b)]
                                                for b in ("qp", "du", "info"))
        # the row counts as the core laid them out: m from the size of its lower block
        lo = BLOCKS.index("lower")
        self.N, self.nd = int(N), 3 * int(Nu)
        self.m = self._off[lo + 1] - self._off[lo]
        self.n_y = 2 * self.N if output_constraints else 0
        self.n_du = self.m - self.nd - self.n_y
        self._io = np.zeros(IO_SIZE)
        self._text = np.zeros(64, dtype=np.uint8)
        self._err = np.zeros(int(_fn("mpcrnn_lib_sizeof")(2)), dtype=np.uint8)
        #: the last sample's scratch (a fresh array per sample: its QP data stays valid)
        self.scratch = np.zeros(self.size)
        self._ptrs = None

    def step(self, t: float, x: np.ndarray, g: np.ndarray, d: np.ndarray, pw: np.ndarray,
             adapting: bool, u_prev: np.ndarray) -> str:
        ptrs = self._ptrs
        if ptrs is None:
            ptrs = self._ptrs = (address(self._core), address(self._io), address(self._text),
                                 address(self._err))
        io = self._io
        io[0:6] = x
        io[6:9] = g
        io[9:11] = d[:2]
        io[11:14] = pw
        io[14] = 1.0 if adapting else 0.0
        io[15:18] = u_prev
        scratch = self.scratch = np.empty(self.size)
        if _fn("mpcrnn_lib_step")(ptrs[0], t, ptrs[1], address(scratch), ptrs[2], ptrs[3]):
            # the core refused an input (the controller checked them already) and is
            # unchanged
            text = self._err.tobytes().partition(b"\0")[0].decode(errors="replace")
            raise InputError(f"MPC-NPL core: {text}")
        return self._text.tobytes().partition(b"\0")[0].decode()

    @property
    def outputs(self) -> np.ndarray:
        """The last sample's outputs (view, 10): see the class docstring."""
        return self._io[IO_OUT:]

    def qp(self) -> tuple[int, np.ndarray, np.ndarray]:
        """The last sample's network: (rnn_fast's return code, -1 if it did not run; the
        plan du (3Nu,) as the network returned it; the info vector (INFO_KEYS))."""
        s, q, o, i = self.scratch, self._o_qp, self._o_du, self._o_info
        du = s[o:o + self.nd].copy()
        du[:3] = s[q:q + 3]
        return int(s[q + 3]), du, s[i:i + len(INFO_KEYS)]

    def linearisations(self) -> int:
        """The last sample's number of linearisations (MPC-NPLPT; 1 otherwise, 0 if the
        sample fell back before its QP): the traj block's U, du, Y, saved x, z, info,
        then this count (mpcrnn_core.h)."""
        o = (self._off[BLOCKS.index("traj")] + 3 * self.nd + 6 * self.N + self.m
             + len(INFO_KEYS))
        return int(self.scratch[o])

    def problem(self) -> CoreProblem:
        """The last sample's QP data (views of its scratch)."""
        return CoreProblem(self.scratch, self._off, self.N, self.nd, self.m, self.n_du,
                           self.n_y)

    def reset(self, u0: np.ndarray) -> None:
        u = np.ascontiguousarray(u0, dtype=float)
        _fn("mpcrnn_lib_reset")(address(self._core), address(u))

    def dmc_memory(self) -> np.ndarray | None:
        """y(k+1|k) the core keeps for the DMC offset (6,), or None."""
        out = np.zeros(8)
        _fn("mpcrnn_lib_state")(address(self._core), address(out))
        return out[2:].copy() if out[1] else None


def core_kernel(params: VehicleParams, settings: Any) -> tuple[CoreKernel | None, str]:
    """A :class:`CoreKernel` of the settings, or None and why the core does not run them
    (:func:`refusal`, the core's validation message, or the library is unavailable)."""
    why = refusal(settings)
    if why is not None:
        return None, why
    fn, lib_why = function("mpcrnn_lib_init")
    if fn is None:
        return None, f"C core unavailable: {lib_why}"
    cfg, msg = core_config(settings)
    if cfg is None:
        return None, f"the C core refuses the settings: {msg}"
    core = np.zeros(int(_fn("mpcrnn_lib_sizeof")(1)), dtype=np.uint8)
    veh = vehicle_flat(params)
    err = _Err()
    if fn(address(core), cfg, address(veh), err.buf):
        return None, f"the C core refuses the settings: {err.text}"
    return (CoreKernel(core, settings.N, settings.Nu, settings.output_constraints),
            f"C core {SOURCE.name} ({lib_why})")
