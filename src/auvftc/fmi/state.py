"""The whole internal state of an auvftc FMU (fmi2Get/SetFMUstate, serialisation).

A state is every attribute of the slave object except pythonfmu's own bookkeeping,
pickled: the variable arrays, the library objects (filters with their covariances,
controllers with their warm starts and caches, the plant with its integrator state,
drift and random generators) and the bad-input / configuration bookkeeping. Restoring
updates arrays and tables in place, because the getters and setters pythonfmu holds
close over them.

Reading a state never runs code named by the bytes: the unpickler admits only auvftc
classes, numpy arrays, scalars and random generators, and builtin containers
(:data:`SAFE_GLOBALS`). Serialised states start with :data:`STATE_MAGIC`; its number
changes whenever a state of an older build can no longer be read (pickles name module
paths: version 2 came with the package layout by layer, see docs/interop.md).
"""

from __future__ import annotations

import copyreg
import io
import pickle
import types

import numpy as np

#: the name this package is imported under: ``auvftc``, or inside an FMU run by our
#: native binary its private ``auvftc_<hash>`` (classes in a state are named by it)
PACKAGE = __name__.split(".")[0]
#: header of a serialised state (fmi2SerializeFMUstate)
STATE_MAGIC = b"AUVFTC-FMUSTATE-2\n"
#: how a serialised state of a standalone FMU starts (src/auvftc/standalone/c/auvftc_fmi2.c)
STANDALONE_STATE_MAGIC = b"AUVFTCS1"
#: slave attributes that are not part of the state: pythonfmu's variable table (its
#: getters and setters close over the slave's own arrays, which are restored in place),
#: the log queue the C++ side holds a reference to, and pythonfmu's constant metadata
STATE_EXCLUDE = frozenset({"vars", "log_queue", "_state_error", "guid", "instance_name",
                            "resources", "visible", "author", "license", "version",
                            "copyright", "modelName", "description", "default_experiment"})
SAFE_BUILTINS = frozenset({"set", "frozenset", "slice", "complex", "range", "bytearray",
                            "object", "dict", "list", "tuple", "int", "float", "bool",
                            "str", "bytes"})
#: the only non-auvftc callables a state may name (numpy arrays, scalars, dtypes and
#: random generators), and auvftc's random stream; anything else is refused when a state
#: is deserialised
SAFE_GLOBALS = frozenset({
    ("numpy", "ndarray"), ("numpy", "dtype"),
    ("numpy._core.multiarray", "_reconstruct"), ("numpy.core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "scalar"), ("numpy.core.multiarray", "scalar"),
    ("numpy._core.numeric", "_frombuffer"), ("numpy.core.numeric", "_frombuffer"),
    ("numpy.random._pickle", "__generator_ctor"),
    ("numpy.random._pickle", "__bit_generator_ctor"),
    ("numpy.random._pickle", "__randomstate_ctor"),
    ("numpy.random._pcg64", "PCG64"), ("numpy.random._philox", "Philox"),
    ("numpy.random._mt19937", "MT19937"), ("numpy.random._sfc64", "SFC64"),
    ("numpy.random.bit_generator", "SeedSequence"),
    ("numpy.random.bit_generator", "__pyx_unpickle_SeedSequence"),
    ("numpy.random._generator", "Generator"), ("numpy.random.mtrand", "RandomState"),
    ("collections", "OrderedDict"), ("collections", "deque"),
    ("copyreg", "_reconstructor"), (f"{PACKAGE}.fmi.state", "_mappingproxy"),
    # auvftc's random streams (the plant's disturbances, the sensor faults) pickle as
    # their PCG64 position only; auvftc classes are admitted anyway, named here because
    # every state holds them
    (f"{PACKAGE}.model.random", "Stream"),
})


class FMUState:
    """One FMU state (fmi2FMUstate): the whole internal state of a slave, pickled.

    ``blob`` is the pickle of every attribute of the slave except those in
    ``STATE_EXCLUDE``: its variable arrays, the library objects (filters with their
    covariances, controllers with their warm starts and caches, the plant with its
    integrator state, drift and random generators) and the bookkeeping (bad inputs,
    configuration error). References back to the slave are stored symbolically.
    ``error`` is set when the state could not be taken or read (setting it is refused).
    """

    __slots__ = ("unit", "blob", "error")

    def __init__(self, unit: str, blob: bytes, error: str | None = None) -> None:
        self.unit, self.blob, self.error = unit, blob, error

    def __repr__(self) -> str:
        return f"FMUState({self.unit!r}, {len(self.blob)} bytes, error={self.error!r})"


def _reduce_osqp(solver):
    """OSQP's workspace (a C object) cannot be copied: the state keeps the solver's
    settings and counters and drops the workspace. The live solver drops its workspace
    too, so that both rebuild it at their next solve and the run after the save and the
    run after a restore are identical."""
    solver.drop_workspace()
    return (copyreg.__newobj__, (type(solver),), solver.state_without_workspace())


def _mappingproxy(table: dict) -> types.MappingProxyType:
    """Rebuilds a read-only settings table (pickle cannot name the mappingproxy type)."""
    return types.MappingProxyType(table)


class _StatePickler(pickle.Pickler):
    def __init__(self, file, slave) -> None:
        super().__init__(file, protocol=pickle.HIGHEST_PROTOCOL)
        self.slave = slave
        from ..qp import OSQPSolver
        self._reducers = {OSQPSolver: _reduce_osqp,
                          types.MappingProxyType: lambda m: (_mappingproxy, (dict(m),))}

    def persistent_id(self, obj):
        if obj is self.slave:
            return "slave"
        return None

    def reducer_override(self, obj):
        hook = self._reducers.get(type(obj))
        return NotImplemented if hook is None else hook(obj)


class _StateUnpickler(pickle.Unpickler):
    """Reads only auvftc classes, numpy arrays/generators and builtin containers."""

    def __init__(self, file, slave) -> None:
        super().__init__(file)
        self.slave = slave

    def persistent_load(self, pid):
        if pid == "slave":
            return self.slave
        raise pickle.UnpicklingError(f"unknown persistent reference {pid!r}")

    def find_class(self, module: str, name: str):
        if module == "builtins" and name in SAFE_BUILTINS or (module, name) in SAFE_GLOBALS:
            return super().find_class(module, name)
        if module == PACKAGE or module.startswith(PACKAGE + "."):
            obj = super().find_class(module, name)
            if isinstance(obj, type):
                return obj
        raise pickle.UnpicklingError(f"a state may not refer to {module}.{name}")


def restore_into(current, saved):
    """``saved`` in place of ``current`` where identity matters: arrays, lists, dicts
    and helper objects marked ``_state_in_place`` are updated in place (the registered
    getters and setters close over them); anything else is replaced."""
    if isinstance(current, np.ndarray) and isinstance(saved, np.ndarray):
        if current.shape == saved.shape and current.dtype == saved.dtype and \
                current.flags.writeable:
            current[...] = saved
            return current
        return saved
    if isinstance(current, list) and isinstance(saved, list):
        if len(current) == len(saved):
            current[:] = [restore_into(c, s) for c, s in zip(current, saved)]
        else:
            current[:] = saved
        return current
    if isinstance(current, dict) and isinstance(saved, dict):
        for key in [k for k in current if k not in saved]:
            del current[key]
        for key, value in saved.items():
            current[key] = restore_into(current[key], value) if key in current else value
        return current
    if getattr(type(current), "_state_in_place", False) and type(saved) is type(current):
        for key, value in vars(saved).items():
            setattr(current, key, restore_into(getattr(current, key, None), value))
        return current
    return saved


def capture(slave) -> FMUState:
    """The state of ``slave`` (never raises: a failure gives a state with ``error``)."""
    data = {k: v for k, v in slave.__dict__.items() if k not in STATE_EXCLUDE}
    buf = io.BytesIO()
    try:
        _StatePickler(buf, slave).dump(data)
    except Exception as exc:
        return FMUState(type(slave).__name__, b"", f"fmi2GetFMUstate failed: {exc!r}")
    return FMUState(type(slave).__name__, buf.getvalue())


def restore(slave, state) -> str | None:
    """Put ``state`` into ``slave``; returns None, or why the state was refused (the slave
    is then left as it was)."""
    if not isinstance(state, FMUState):
        return f"not an auvftc FMU state: {type(state).__name__}"
    if state.error is not None:
        return state.error
    if state.unit != type(slave).__name__:
        return f"the state belongs to unit {state.unit!r}, not {type(slave).__name__!r}"
    try:
        saved = _StateUnpickler(io.BytesIO(state.blob), slave).load()
        if not isinstance(saved, dict):
            raise pickle.UnpicklingError("the state is not a table of attributes")
    except Exception as exc:
        return f"the state cannot be read: {exc!r}"
    for name in [n for n in slave.__dict__ if n not in saved and n not in STATE_EXCLUDE]:
        delattr(slave, name)                          # created after the state was taken
    for name, value in saved.items():
        setattr(slave, name, restore_into(slave.__dict__.get(name), value))
    return None


def to_bytes(state) -> bytes:
    """fmi2SerializeFMUstate: magic, unit name, newline, pickle."""
    if not isinstance(state, FMUState):
        return STATE_MAGIC + b"\n"
    return STATE_MAGIC + state.unit.encode() + b"\n" + state.blob


def from_bytes(data) -> FMUState:
    """fmi2DeSerializeFMUstate; bytes that are not a state give a state with ``error``."""
    data = bytes(data)
    if data.startswith(STANDALONE_STATE_MAGIC):
        return FMUState("", b"", "the bytes are a state serialised by the standalone (C) "
                        "FMU of the unit, which the Python FMU cannot load")
    if not data.startswith(STATE_MAGIC):
        return FMUState("", b"", "the bytes are not a serialised auvftc FMU state")
    unit, _, blob = data[len(STATE_MAGIC):].partition(b"\n")
    return FMUState(unit.decode(errors="replace"), blob,
                    None if blob else "the serialised state is empty")
