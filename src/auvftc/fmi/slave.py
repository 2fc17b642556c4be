"""Shared FMI 2.0 machinery for the slave scripts in ``fmus/`` (SPEC §10).

pythonfmu writes neither units nor output dependencies, and turns a Python exception
inside any FMI call into fmi2Fatal. This base class adds what the contract needs:

* every variable gets a description and a declared unit (``UnitDefinitions``);
* ``ModelStructure`` declares that outputs depend on no input: every unit computes in
  ``doStep`` from the inputs set before it, so outputs have no direct feedthrough and
  other masters see no false algebraic loop;
* full FMU state (``canGetAndSetFMUstate``, ``canSerializeFMUstate``): a state is
  the whole internal state of the instance, not only its registered variables (see
  :class:`FMUState`), so rollback masters work;
* bad input never raises into the host. A non-finite input value is rejected by its
  setter (the last good value is kept) and logged as an error naming the variable; the
  next ``fmi2DoStep`` then answers fmi2Discard. An invalid parameter set is detected
  when initialisation ends (pythonfmu cannot fail ``fmi2ExitInitializationMode``), logged
  naming the parameter, and every ``fmi2DoStep`` answers fmi2Discard until fixed.
  Outputs keep their last good (finite) values.

Slave scripts register variables through :meth:`AuvftcSlave.reals` and friends,
implement ``configure()`` (build library objects from parameters) and
``step(t, h)`` (one communication step).
"""

from __future__ import annotations

import copyreg
import io
import math
import pickle
import sys
import traceback
import types
from pathlib import Path
from typing import Callable, Sequence
from xml.etree.ElementTree import Element, SubElement

import numpy as np
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

from .. import __version__
from ..errors import AuvftcError, ConfigError
from ..paths import MODELS_DIR

#: Declared units: name -> SI base-unit exponents (FMI 2.0 BaseUnit), None where the
#: unit has no integer-exponent form.
UNIT_DEFINITIONS: dict[str, dict[str, int] | None] = {
    "1": {},
    "s": {"s": 1},
    "m": {"m": 1},
    "rad": {"rad": 1},
    "m/s": {"m": 1, "s": -1},
    "rad/s": {"rad": 1, "s": -1},
    "N": {"kg": 1, "m": 1, "s": -2},
    "N.m": {"kg": 1, "m": 2, "s": -2},
    "kg": {"kg": 1},
    "kg.m": {"kg": 1, "m": 1},
    "kg.m2": {"kg": 1, "m": 2},
    "kg/s": {"kg": 1, "s": -1},
    "kg.m/s": {"kg": 1, "m": 1, "s": -1},
    "kg.m2/s": {"kg": 1, "m": 2, "s": -1},
    "kg/m": {"kg": 1, "m": -1},
    "N/s0.5": None,
    "m2": {"m": 2},
    "rad2": {"rad": 2},
    "m2/s2": {"m": 2, "s": -2},
    "rad2/s2": {"rad": 2, "s": -2},
    "m2/s": {"m": 2, "s": -1},
    "rad2/s": {"rad": 2, "s": -1},
    "m2/s3": {"m": 2, "s": -3},
    "rad2/s3": {"rad": 2, "s": -3},
    "N2": {"kg": 2, "m": 2, "s": -4},
    "N2/s": {"kg": 2, "m": 2, "s": -5},
    "1/m2": {"m": -2},
    "1/rad2": {"rad": -2},
    "s2/m2": {"m": -2, "s": 2},
    "s2/rad2": {"rad": -2, "s": 2},
    "1/N2": {"kg": -2, "m": -2, "s": 4},
    "1/(N.m)2": {"kg": -2, "m": -4, "s": 4},
    "ms": {"s": 1},
}
_UNIT_FACTOR = {"ms": 1e-3}

PARAM = Fmi2Causality.parameter
INPUT = Fmi2Causality.input
OUTPUT = Fmi2Causality.output


#: header of a serialised state (fmi2SerializeFMUstate)
STATE_MAGIC = b"AUVFTC-FMUSTATE-1\n"
#: slave attributes that are not part of the state: pythonfmu's variable table (its
#: getters and setters close over the slave's own arrays, which are restored in place),
#: the log queue the C++ side holds a reference to, and pythonfmu's constant metadata
_STATE_EXCLUDE = frozenset({"vars", "log_queue", "_state_error", "guid", "instance_name",
                            "resources", "visible", "author", "license", "version",
                            "copyright", "modelName", "description", "default_experiment"})
_SAFE_BUILTINS = frozenset({"set", "frozenset", "slice", "complex", "range", "bytearray",
                            "object", "dict", "list", "tuple", "int", "float", "bool",
                            "str", "bytes"})
#: the only non-auvftc callables a state may name (numpy arrays, scalars, dtypes and
#: random generators); anything else is refused when a state is deserialised
_SAFE_GLOBALS = frozenset({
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
    ("copyreg", "_reconstructor"), ("auvftc.fmi.slave", "_mappingproxy"),
})


class FMUState:
    """One FMU state (fmi2FMUstate): the whole internal state of a slave, pickled.

    ``blob`` is the pickle of every attribute of the slave except those in
    ``_STATE_EXCLUDE``: its variable arrays, the library objects (filters with their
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
    state = dict(solver.__dict__)
    state.update(_solver=None, _shape=None, _pidx=None)
    solver._solver, solver._shape, solver._pidx = None, None, None
    return (copyreg.__newobj__, (type(solver),), state)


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
        if isinstance(obj, types.ModuleType):
            return ("module", obj.__name__)       # modules by name (e.g. auvftc.qp)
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
        if isinstance(pid, tuple) and len(pid) == 2 and pid[0] == "module" and \
                pid[1] in sys.modules:
            return sys.modules[pid[1]]                # only modules already loaded
        raise pickle.UnpicklingError(f"unknown persistent reference {pid!r}")

    def find_class(self, module: str, name: str):
        if module == "builtins" and name in _SAFE_BUILTINS or (module, name) in _SAFE_GLOBALS:
            return super().find_class(module, name)
        if module == "auvftc" or module.startswith("auvftc."):
            obj = super().find_class(module, name)
            if isinstance(obj, type):
                return obj
        raise pickle.UnpicklingError(f"a state may not refer to {module}.{name}")


def _restore_into(current, saved):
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
            current[:] = [_restore_into(c, s) for c, s in zip(current, saved)]
        else:
            current[:] = saved
        return current
    if isinstance(current, dict) and isinstance(saved, dict):
        for key in [k for k in current if k not in saved]:
            del current[key]
        for key, value in saved.items():
            current[key] = _restore_into(current[key], value) if key in current else value
        return current
    if getattr(type(current), "_state_in_place", False) and type(saved) is type(current):
        for key, value in vars(saved).items():
            setattr(current, key, _restore_into(getattr(current, key, None), value))
        return current
    return saved


class AuvftcSlave(Fmi2Slave):
    """Base of every auvftc FMU. Subclasses implement ``configure`` and ``step``."""

    author = "auvftc"
    version = __version__
    license = "MIT"

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        self._units: dict[str, str] = {}
        self._bad_inputs: dict[str, str] = {}
        self._config_error: str | None = None
        self._configured = False
        self._state_error: str | None = None

    # ---- variable registration -------------------------------------------------
    def _register(self, var, unit: str | None) -> None:
        if unit is not None:
            if unit not in UNIT_DEFINITIONS:
                raise KeyError(f"unit '{unit}' missing from UNIT_DEFINITIONS")
            self._units[var.name] = unit
        self.register_variable(var, nested=False)

    def reals(self, names: Sequence[str], array: np.ndarray, causality, units: Sequence[str] | str,
              description: str) -> None:
        """Register one Real per element of ``array`` (read and written in place).

        ``description`` may contain ``{name}``, ``{i}`` (1-based) and ``{unit}``.
        Inputs get a finiteness check; parameters are validated in ``configure``.
        """
        units = [units] * len(names) if isinstance(units, str) else list(units)
        for i, (name, unit) in enumerate(zip(names, units)):
            desc = description.format(name=name.split(".")[-1], i=i + 1, unit=unit)
            setter = None
            if causality == INPUT:
                setter = self._input_setter(name, array, i)
            elif causality == PARAM:
                setter = self._param_setter(array, i)
            variability = Fmi2Variability.fixed if causality == PARAM else (
                Fmi2Variability.continuous)
            self._register(Real(name, causality=causality, variability=variability,
                                description=desc, getter=self._getter(array, i),
                                setter=setter), unit)

    def real_scalar(self, name: str, getter: Callable[[], float], causality, unit: str,
                    description: str, setter: Callable[[float], None] | None = None) -> None:
        variability = Fmi2Variability.fixed if causality == PARAM else Fmi2Variability.continuous
        self._register(Real(name, causality=causality, variability=variability,
                            description=description, getter=getter, setter=setter), unit)

    def integer(self, name: str, getter, causality, description: str, setter=None) -> None:
        variability = Fmi2Variability.fixed if causality == PARAM else Fmi2Variability.discrete
        self._register(Integer(name, causality=causality, variability=variability,
                               description=description, getter=getter, setter=setter), None)

    def boolean(self, name: str, getter, causality, description: str, setter=None) -> None:
        variability = Fmi2Variability.fixed if causality == PARAM else Fmi2Variability.discrete
        self._register(Boolean(name, causality=causality, variability=variability,
                               description=description, getter=getter, setter=setter), None)

    def string(self, name: str, getter, description: str, setter) -> None:
        self._register(String(name, causality=PARAM, variability=Fmi2Variability.fixed,
                              description=description, getter=getter, setter=setter), None)

    @staticmethod
    def _getter(array: np.ndarray, i: int) -> Callable[[], float]:
        return lambda: float(array[i])

    @staticmethod
    def _param_setter(array: np.ndarray, i: int) -> Callable[[float], None]:
        def set_(value: float) -> None:
            array[i] = value
        return set_

    def _input_setter(self, name: str, array: np.ndarray, i: int) -> Callable[[float], None]:
        def set_(value: float) -> None:
            value = float(value)
            if math.isfinite(value):
                self._bad_inputs.pop(name, None)
                array[i] = value
            else:
                msg = (f"input '{name}' = {value} is not finite: value rejected, last good "
                       f"value {float(array[i])} kept; the next doStep is discarded")
                self._bad_inputs[name] = msg
                self.log(msg, Fmi2Status.error)
        return set_

    # ---- resources ---------------------------------------------------------------
    def model_path(self, model: str) -> Path:
        """A vehicle (or settings) file: an existing path, else ``<name>.toml`` in the
        FMU's bundled ``resources/models``, else in the project's ``models/``."""
        path = Path(model)
        if path.is_file():
            return path
        for base in (Path(self.resources or ".") / "models", MODELS_DIR):
            candidate = base / (model if model.endswith(".toml") else f"{model}.toml")
            if candidate.is_file():
                return candidate
        return path  # missing: the loader raises ModelFileError naming it

    # ---- FMI life cycle ----------------------------------------------------------
    def configure(self) -> None:  # pragma: no cover - every unit overrides it
        """Build the library objects from the parameters; raise ConfigError if invalid."""
        raise NotImplementedError

    def step(self, t: float, h: float) -> None:  # pragma: no cover - every unit overrides it
        """One communication step from t [s] to t + h [s]."""
        raise NotImplementedError

    def exit_initialization_mode(self):
        try:
            self.configure()
            self._config_error = None
            self._configured = True
        except (AuvftcError, OSError, ValueError, TypeError) as exc:
            self._config_error = f"invalid parameters: {exc}"
            self.log(self._config_error, Fmi2Status.error)
        except Exception as exc:  # never let a bug crash the host
            self._config_error = f"configuration failed: {exc!r}"
            self.log(self._config_error + "\n" + traceback.format_exc(), Fmi2Status.error)
        return True

    def do_step(self, current_time: float, step_size: float) -> bool:
        if self._config_error is not None:
            self.log(f"doStep discarded: {self._config_error}", Fmi2Status.error)
            return False
        if not self._configured:
            self.log("doStep called before initialisation ended", Fmi2Status.error)
            return False
        if self._state_error is not None:
            self.log(f"doStep discarded: {self._state_error}", Fmi2Status.error)
            return False
        if self._bad_inputs:
            self.log("doStep discarded: " + "; ".join(self._bad_inputs.values()),
                     Fmi2Status.error)
            return False
        if not (step_size > 0 and math.isfinite(step_size)):
            self.log(f"doStep discarded: communication step size {step_size} must be "
                     "positive and finite", Fmi2Status.error)
            return False
        try:
            self.step(current_time, step_size)
            return True
        except AuvftcError as exc:
            self.log(f"doStep discarded at t = {current_time}: {exc}", Fmi2Status.error)
        except Exception as exc:
            self.log(f"doStep failed at t = {current_time}: {exc!r}\n{traceback.format_exc()}",
                     Fmi2Status.error)
        return False

    # ---- FMU state (fmi2GetFMUstate / fmi2SetFMUstate / serialisation) -------------
    def _get_fmu_state(self) -> FMUState:
        """The whole internal state (see :class:`FMUState`); pythonfmu keeps the returned
        object as the fmi2FMUstate. Never raises: a failure is logged and gives a state
        that is refused when set."""
        data = {k: v for k, v in self.__dict__.items() if k not in _STATE_EXCLUDE}
        buf = io.BytesIO()
        try:
            _StatePickler(buf, self).dump(data)
        except Exception as exc:
            msg = f"fmi2GetFMUstate failed: {exc!r}"
            self.log(msg, Fmi2Status.error)
            return FMUState(type(self).__name__, b"", msg)
        return FMUState(type(self).__name__, buf.getvalue())

    def _set_fmu_state(self, state) -> None:
        """Restore a state taken by :meth:`_get_fmu_state` (of this unit type). A state
        that cannot be used is refused: logged, the instance is left as it was and every
        doStep is discarded until a valid state is set (pythonfmu cannot return an error
        status from fmi2SetFMUstate without making it fmi2Fatal)."""
        error = None
        if not isinstance(state, FMUState):
            error = f"not an auvftc FMU state: {type(state).__name__}"
        elif state.error is not None:
            error = state.error
        elif state.unit != type(self).__name__:
            error = f"the state belongs to unit {state.unit!r}, not {type(self).__name__!r}"
        if error is None:
            try:
                saved = _StateUnpickler(io.BytesIO(state.blob), self).load()
                if not isinstance(saved, dict):
                    raise pickle.UnpicklingError("the state is not a table of attributes")
            except Exception as exc:
                error = f"the state cannot be read: {exc!r}"
        if error is not None:
            self._state_error = f"fmi2SetFMUstate refused: {error}"
            self.log(self._state_error + "; doSteps are discarded until a valid state "
                     "is set", Fmi2Status.error)
            return
        for name in [n for n in self.__dict__ if n not in saved and n not in _STATE_EXCLUDE]:
            delattr(self, name)                       # created after the state was taken
        for name, value in saved.items():
            setattr(self, name, _restore_into(self.__dict__.get(name), value))
        self._state_error = None

    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        if not isinstance(state, FMUState):
            return STATE_MAGIC + b"\n"
        return STATE_MAGIC + state.unit.encode() + b"\n" + state.blob

    @staticmethod
    def _fmu_state_from_bytes(data) -> FMUState:
        data = bytes(data)
        if not data.startswith(STATE_MAGIC):
            return FMUState("", b"", "the bytes are not a serialised auvftc FMU state")
        unit, _, blob = data[len(STATE_MAGIC):].partition(b"\n")
        return FMUState(unit.decode(errors="replace"), blob,
                        None if blob else "the serialised state is empty")

    # ---- model description -------------------------------------------------------
    def to_xml(self, model_options=dict()) -> Element:
        root = super().to_xml(model_options)
        for sv in root.iter("ScalarVariable"):
            real = sv.find("Real")
            unit = self._units.get(sv.get("name"))
            if unit is not None:
                real.set("unit", unit)
            if real is not None and real.get("start") in ("inf", "-inf"):
                # xs:double spells infinity INF (e.g. unbounded increment limits)
                real.set("start", real.get("start").upper())
        definitions = Element("UnitDefinitions")
        for unit in sorted(set(self._units.values())):
            node = SubElement(definitions, "Unit", name=unit)
            base = UNIT_DEFINITIONS[unit]
            if base is not None:
                attrib = {k: str(v) for k, v in base.items()}
                if unit in _UNIT_FACTOR:
                    attrib["factor"] = repr(_UNIT_FACTOR[unit])
                SubElement(node, "BaseUnit", attrib)
        children = list(root)
        position = next(i for i, c in enumerate(children) if c.tag == "CoSimulation") + 1
        root.insert(position, definitions)
        structure = root.find("ModelStructure")
        outputs = structure.find("Outputs")
        if outputs is not None:
            initial = SubElement(structure, "InitialUnknowns")
            for unknown in outputs:
                # computed in doStep from inputs set before it: no direct feedthrough
                unknown.set("dependencies", "")
                SubElement(initial, "Unknown", index=unknown.get("index"))
        return root


def check_choice(value: str, name: str, choices: Sequence[str]) -> str:
    """A string parameter's value must be one of ``choices`` (ConfigError otherwise)."""
    if value not in choices:
        raise ConfigError(f"parameter '{name}' must be one of {', '.join(choices)}; got {value!r}")
    return value


class SettingsBinder:
    """FMU parameters for the fields of a frozen settings dataclass (observers,
    controllers), so each slave script stays a thin map.

    For each field of the default settings object: a float -> Real ``name``, an int ->
    Integer, a bool -> Boolean, a str -> String, a vector (n,) -> Reals ``name[i]``, a
    square matrix -> Reals ``name[i]`` holding its diagonal. Other fields (nested tables
    such as a reference trajectory or solver options) are reachable through the String
    parameter ``settings``: TOML text of the settings table (parsed as data by tomllib,
    never evaluated), which may name a ``preset``. ``build()`` starts from ``settings``
    and overrides only the parameters the host actually set, so a preset's values are not
    masked by build-time start values.
    """

    #: restored in place by fmi2SetFMUstate (the registered getters close over it)
    _state_in_place = True

    def __init__(self, slave: AuvftcSlave, settings_type, units: dict[str, object],
                 descriptions: dict[str, str], skip: Sequence[str] = ()) -> None:
        self.slave = slave
        self.settings_type = settings_type
        self.default = settings_type()
        self.text = ""
        self.values: dict[str, object] = {}
        self.touched: dict[str, set[int] | bool] = {}
        self.kinds: dict[str, str] = {}
        slave.string("settings", lambda: self.text,
                     "TOML text of the full settings table (optional; may set 'preset'); "
                     "parameters set explicitly override it", self._set_text)
        for name in settings_type.field_names():
            if name in skip:
                continue
            value = getattr(self.default, name)
            desc = descriptions.get(name, name.replace("_", " "))
            unit = units.get(name, "1")
            if isinstance(value, bool):
                self._scalar(name, bool(value), "bool", desc)
            elif isinstance(value, int):
                self._scalar(name, int(value), "int", desc)
            elif isinstance(value, float):
                self._scalar(name, float(value), "float", desc, unit)
            elif isinstance(value, str):
                self._scalar(name, value, "str", desc)
            elif isinstance(value, np.ndarray) and value.ndim == 1:
                self._vector(name, np.array(value, dtype=float), "vector", desc, unit)
            elif isinstance(value, np.ndarray) and value.ndim == 2 and \
                    value.shape[0] == value.shape[1]:
                self._vector(name, np.array(np.diag(value), dtype=float), "diag",
                             desc + " (diagonal entry {i}; full matrix via 'settings')", unit)

    def _set_text(self, text: str) -> None:
        self.text = text

    def _mark(self, name: str, index: int | None = None):
        def set_(v):
            if index is None:
                self.values[name] = v
                self.touched[name] = True
            else:
                self.values[name][index] = v
                self.touched.setdefault(name, set()).add(index)
        return set_

    def _scalar(self, name, value, kind, desc, unit="1"):
        self.values[name] = value
        self.kinds[name] = kind
        getter = lambda n=name: self.values[n]
        if kind == "bool":
            self.slave.boolean(name, getter, PARAM, desc, self._mark(name))
        elif kind == "int":
            self.slave.integer(name, getter, PARAM, desc, self._mark(name))
        elif kind == "str":
            self.slave.string(name, getter, desc, self._mark(name))
        else:
            self.slave.real_scalar(name, getter, PARAM, unit, desc, self._mark(name))

    def _vector(self, name, arr, kind, desc, unit):
        self.values[name] = arr
        self.kinds[name] = kind
        units = [unit] * len(arr) if isinstance(unit, str) else list(unit)
        for i in range(len(arr)):
            self.slave._register(Real(
                f"{name}[{i + 1}]", causality=PARAM, variability=Fmi2Variability.fixed,
                description=desc.format(i=i + 1), getter=lambda a=arr, j=i: float(a[j]),
                setter=self._mark(name, i)), units[i])

    def build(self, extra: dict[str, object] | None = None):
        """The settings: ``settings`` text, then explicitly set parameters, then ``extra``."""
        import tomllib
        try:
            table = tomllib.loads(self.text) if self.text.strip() else {}
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"parameter 'settings' is not valid TOML: {exc}") from exc
        base = self.settings_type.from_dict(table, where="parameter 'settings'")
        overrides: dict[str, object] = {}
        for name, touched in self.touched.items():
            kind, value = self.kinds[name], self.values[name]
            if kind in ("vector", "diag"):
                current = np.array(getattr(base, name), dtype=float)
                for i in touched:
                    if kind == "vector":
                        current[i] = value[i]
                    else:
                        current[i, i] = value[i]
                overrides[name] = current
            else:
                overrides[name] = value
        overrides.update(extra or {})
        if not overrides:
            return base
        merged = base.to_dict()
        merged.pop("preset", None)
        for k, v in overrides.items():
            merged[k] = v.tolist() if isinstance(v, np.ndarray) else v
        return self.settings_type.from_dict(merged, where="parameters")
