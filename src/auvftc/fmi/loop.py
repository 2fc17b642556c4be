"""The master's compiled loop: :class:`~.master.Master`'s communication steps in C.

``master_loop.c`` (next to this module) runs the Gauss–Seidel and Jacobi steps of
:meth:`.master.Master.step` over the FMUs' own fmi2 functions (taken from the shared
library fmpy loaded), one C call for many steps. It computes exactly what the Python loop
does -- the same calls in the same order with the same values, so the recorded outputs
are equal bit for bit (tests/test_master_loop.py) -- without the ~3 us of fmpy's wrapper
per FMI call and the master's own Python per step (docs/performance.md, "The standalone C
FMUs"). The Python loop stays as the reference (``Master(kernel="reference")``) and is
what runs where the loop cannot be compiled.

The library is called with the GIL held (:class:`ctypes.PyDLL`): the Python FMUs' binaries
take the GIL themselves (PyGILState_Ensure nests), and the loggers are ctypes callbacks.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

from .. import clib

__all__ = ["CALLS", "CompiledLoop", "LOOP_SOURCE", "compiled_loop"]

LOOP_SOURCE = Path(__file__).with_name("master_loop.c")
#: fail[1] of auvftc_loop_run, in the C enum's order
CALLS = ("setReal", "setInteger", "setBoolean", "doStep", "getReal", "getInteger",
         "getBoolean")

_P = ctypes.c_void_p
_INT_P = ctypes.POINTER(ctypes.c_int)
_VR_P = ctypes.POINTER(ctypes.c_uint)


class Unit(ctypes.Structure):
    """``loop_unit`` of master_loop.c, field for field."""

    _fields_ = [("component", _P), ("set_real", _P), ("get_real", _P),
                ("set_integer", _P), ("get_integer", _P), ("set_boolean", _P),
                ("get_boolean", _P), ("do_step", _P),
                ("n_in_real", ctypes.c_int), ("n_in_int", ctypes.c_int),
                ("n_in_bool", ctypes.c_int),
                ("in_real_vr", _VR_P), ("in_int_vr", _VR_P), ("in_bool_vr", _VR_P),
                ("in_real_src", _INT_P), ("in_int_src", _INT_P), ("in_bool_src", _INT_P),
                ("n_out_real", ctypes.c_int), ("n_out_int", ctypes.c_int),
                ("n_out_bool", ctypes.c_int),
                ("out_real_vr", _VR_P), ("out_int_vr", _VR_P), ("out_bool_vr", _VR_P),
                ("n_out_other", ctypes.c_int), ("other_kind", _INT_P),
                ("other_index", _INT_P), ("offset", ctypes.c_int)]


_LIBRARY: list = []


def _library() -> tuple[ctypes.PyDLL | None, str]:
    """The loop's library (compiled once, :func:`auvftc.clib.find_or_build`), loaded as a
    PyDLL, or None and why not."""
    if _LIBRARY:
        return _LIBRARY[0]
    path, why = clib.find_or_build(LOOP_SOURCE)
    if path is None:
        return None, why
    try:
        lib = ctypes.PyDLL(str(path))
    except OSError as exc:
        return None, f"cannot load {path}: {exc}"
    lib.auvftc_loop_check.restype = ctypes.c_int
    lib.auvftc_loop_check.argtypes = [_P, ctypes.c_int]
    lib.auvftc_loop_run.restype = ctypes.c_int
    lib.auvftc_loop_run.argtypes = [_P, _P, ctypes.c_int, ctypes.c_int, ctypes.c_int,
                                    ctypes.c_double, ctypes.c_longlong, ctypes.c_int, _P,
                                    _P, ctypes.c_int, _P, _P]
    _LIBRARY.append((lib, why))
    return lib, why


def _function(slave, name: str) -> int:
    """The address of the fmi2 function ``name`` in the library fmpy loaded for ``slave``."""
    return ctypes.cast(getattr(slave.dll, name), ctypes.c_void_p).value


class CompiledLoop:
    """The ctypes tables of one master's units; :meth:`run` steps them.

    ``latest`` (width,) mirrors :attr:`Master._latest_all` unit after unit (the row
    layout); ``offsets[name]`` is where a unit's outputs start in it.
    """

    def __init__(self, lib: ctypes.PyDLL, master: "Master") -> None:
        self._lib = lib
        self.names = list(master.units)
        self.offsets: dict[str, int] = {}
        width = 0
        for name in self.names:
            self.offsets[name] = width
            width += len(master.outputs[name])
        self.width = width
        #: index in latest of each output: (unit, ref) of a Real, (unit, (type, ref)) else
        index: dict[tuple, int] = {}
        for name in self.names:
            base = self.offsets[name]
            for j, ref in enumerate(master._out_refs[name]):
                index.setdefault((name, ref), base + j)
            n_real = len(master._out_refs[name])
            for j, (kind, ref, _) in enumerate(master._other_outs[name]):
                index.setdefault((name, (kind, ref)), base + n_real + j)
        self._keep: list = []           # the arrays the structs point into
        self.units = (Unit * len(self.names))()
        for i, name in enumerate(self.names):
            self._fill(self.units[i], master, name, index)
        self.order = self._ints([self.names.index(n) for n in master.order])
        self.loop_break = self.names.index(master.loop_break) \
            if master.loop_break in self.names else 0
        self.latest = np.zeros(width)
        self.snapshot = np.zeros(width)
        self.fail = np.zeros(4, dtype=np.intc)

    def _ints(self, values, ctype=ctypes.c_int):
        arr = (ctype * max(1, len(values)))(*values)
        self._keep.append(arr)
        return arr

    def _fill(self, u: Unit, master: "Master", name: str, index: dict) -> None:
        slave = master.units[name].slave
        comp = slave.component
        u.component = comp.value if isinstance(comp, ctypes.c_void_p) else comp
        for field, fn in (("set_real", "fmi2SetReal"), ("get_real", "fmi2GetReal"),
                          ("set_integer", "fmi2SetInteger"),
                          ("get_integer", "fmi2GetInteger"),
                          ("set_boolean", "fmi2SetBoolean"),
                          ("get_boolean", "fmi2GetBoolean"), ("do_step", "fmi2DoStep")):
            setattr(u, field, _function(slave, fn))
        reals = master._in_by_unit.get(name, [])
        other = master._in_other.get(name, {"Integer": [], "Boolean": []})
        for kind, links, key in (("real", reals, None), ("int", other["Integer"], "Integer"),
                                 ("bool", other["Boolean"], "Boolean")):
            setattr(u, f"n_in_{kind}", len(links))
            setattr(u, f"in_{kind}_vr", ctypes.cast(
                self._ints([dst for _, _, dst in links], ctypes.c_uint), _VR_P))
            setattr(u, f"in_{kind}_src", ctypes.cast(self._ints(
                [index[(c.src_unit, src if key is None else (key, src))]
                 for c, src, _ in links]), _INT_P))
        for kind, refs in (("real", master._out_refs[name]), ("int", master._int_outs[name]),
                           ("bool", master._bool_outs[name])):
            setattr(u, f"n_out_{kind}", len(refs))
            setattr(u, f"out_{kind}_vr", ctypes.cast(self._ints(refs, ctypes.c_uint), _VR_P))
        others = master._other_outs[name]
        u.n_out_other = len(others)
        u.other_kind = ctypes.cast(self._ints([0 if k == "Integer" else 1
                                               for k, _, _ in others]), _INT_P)
        u.other_index = ctypes.cast(self._ints([i for _, _, i in others]), _INT_P)
        u.offset = self.offsets[name]

    def run(self, k0: int, steps: int, h: float, jacobi: bool
            ) -> tuple[np.ndarray, tuple[str, str, int, int] | None]:
        """``steps`` communication steps from t = k0 h: the recorded rows (done, width)
        and None, or the rows of the completed steps and (unit, call, status, step) of
        the call that stopped the run."""
        rows = np.empty((steps, self.width))
        ptr = lambda a: a.ctypes.data_as(ctypes.c_void_p)  # noqa: E731
        done = self._lib.auvftc_loop_run(
            ctypes.byref(self.units), self.order, len(self.names), int(jacobi),
            self.loop_break, h, k0, steps, ptr(self.latest), ptr(self.snapshot),
            self.width, ptr(rows), ptr(self.fail))
        if done == steps:
            return rows, None
        f = self.fail
        return rows[:done], (self.names[f[0]], CALLS[f[1]], int(f[2]), int(k0 + f[3]))


def compiled_loop(master: "Master") -> tuple[CompiledLoop | None, str]:
    """The compiled loop of ``master``'s units, or None and why it cannot run (no C
    compiler, a unit without fmpy's library handle, more Integer/Boolean variables in one
    call than the loop's buffers take)."""
    lib, why = _library()
    if lib is None:
        return None, why
    try:
        loop = CompiledLoop(lib, master)
    except (AttributeError, KeyError, ValueError) as exc:
        return None, f"the units cannot be stepped by the compiled loop: {exc}"
    bad = lib.auvftc_loop_check(ctypes.byref(loop.units), len(loop.names))
    if bad:
        return None, (f"unit '{loop.names[bad - 1]}' has more Integer/Boolean variables in "
                      "one call than the compiled loop takes")
    return loop, why
