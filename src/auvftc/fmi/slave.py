"""Shared FMI 2.0 machinery for the slave scripts in ``fmus/`` (SPEC §10).

pythonfmu writes neither units nor output dependencies, and turns a Python exception
inside any FMI call into fmi2Fatal. This base class adds what the contract needs:

* every variable gets a description and a declared unit (``UnitDefinitions``);
* ``ModelStructure`` declares that outputs depend on no input: every unit computes in
  ``doStep`` from the inputs set before it, so outputs have no direct feedthrough and
  other masters see no false algebraic loop;
* full FMU state (``canGetAndSetFMUstate``, ``canSerializeFMUstate``): a state is
  the whole internal state of the instance, not only its registered variables (see
  :class:`auvftc.fmi.state.FMUState`), so rollback masters work;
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

import math
import traceback
from pathlib import Path
from typing import Callable, Sequence
from xml.etree.ElementTree import Element, SubElement

import numpy as np
from pythonfmu import Boolean, Fmi2Causality, Fmi2Slave, Fmi2Variability, Integer, Real, String
from pythonfmu.enums import Fmi2Status

from .. import __version__
from ..errors import AuvftcError, ConfigError
from ..paths import MODELS_DIR
from .state import FMUState, capture, from_bytes, restore, to_bytes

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
    def add_variable(self, var, unit: str | None) -> None:
        """Register one pythonfmu variable with its declared unit (None: no unit)."""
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
            self.add_variable(Real(name, causality=causality, variability=variability,
                                description=desc, getter=self._getter(array, i),
                                setter=setter), unit)

    def real_scalar(self, name: str, getter: Callable[[], float], causality, unit: str,
                    description: str, setter: Callable[[float], None] | None = None) -> None:
        variability = Fmi2Variability.fixed if causality == PARAM else Fmi2Variability.continuous
        self.add_variable(Real(name, causality=causality, variability=variability,
                            description=description, getter=getter, setter=setter), unit)

    def integer(self, name: str, getter, causality, description: str, setter=None) -> None:
        variability = Fmi2Variability.fixed if causality == PARAM else Fmi2Variability.discrete
        self.add_variable(Integer(name, causality=causality, variability=variability,
                               description=description, getter=getter, setter=setter), None)

    def boolean(self, name: str, getter, causality, description: str, setter=None) -> None:
        variability = Fmi2Variability.fixed if causality == PARAM else Fmi2Variability.discrete
        self.add_variable(Boolean(name, causality=causality, variability=variability,
                               description=description, getter=getter, setter=setter), None)

    def string(self, name: str, getter, description: str, setter) -> None:
        self.add_variable(String(name, causality=PARAM, variability=Fmi2Variability.fixed,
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
        """The whole internal state (see :class:`~auvftc.fmi.state.FMUState`); pythonfmu
        keeps the returned object as the fmi2FMUstate. Never raises: a failure is logged
        and gives a state that is refused when set."""
        state = capture(self)
        if state.error is not None:
            self.log(state.error, Fmi2Status.error)
        return state

    def _set_fmu_state(self, state) -> None:
        """Restore a state taken by :meth:`_get_fmu_state` (of this unit type). A state
        that cannot be used is refused: logged, the instance is left as it was and every
        doStep is discarded until a valid state is set (pythonfmu cannot return an error
        status from fmi2SetFMUstate without making it fmi2Fatal)."""
        error = restore(self, state)
        if error is not None:
            self._state_error = f"fmi2SetFMUstate refused: {error}"
            self.log(self._state_error + "; doSteps are discarded until a valid state "
                     "is set", Fmi2Status.error)
            return
        self._state_error = None

    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        return to_bytes(state)

    @staticmethod
    def _fmu_state_from_bytes(data) -> FMUState:
        return from_bytes(data)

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


