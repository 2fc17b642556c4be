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
  next ``fmi2DoStep`` is refused. An invalid parameter set is detected when
  initialisation ends (pythonfmu cannot fail ``fmi2ExitInitializationMode``), logged
  naming the parameter, and every ``fmi2DoStep`` is refused until the instance is reset.
  Outputs keep their last good (finite) values;
* a step the unit cannot take (a step size that is not positive and finite, a step past
  the bound on work ``max_substeps``, a step whose computation fails) is refused too,
  with a log line naming the reason, before anything changes.

A refused step makes :meth:`AuvftcSlave.do_step` return False: auvftc's native binary
(``fmi/native/bridge.py``) answers it with **fmi2Error**, the FMI 2.0 answer to "the
simulation cannot go on", on which a master stops (fmpy's ``simulate_fmu`` raises)
instead of retrying the step as it retries an fmi2Discard. pythonfmu's own binary (win64,
``auvftc build --binary pythonfmu``) answers every False with fmi2Discard and then
reports fmi2Terminated = true (docs/interop.md, "The native layer").

Slave scripts register variables through :meth:`AuvftcSlave.reals` and friends,
implement ``configure()`` (build library objects from parameters) and
``step(t, h)`` (one communication step). Discrete-time units (observers, controllers)
derive from :class:`SampledSlave` instead, which implements ``step`` with the unit's own
sample clock and asks for ``sample(t_k)``.

Every unit declares the same ``DefaultExperiment`` (:data:`DEFAULT_EXPERIMENT`) and accepts
any communication step size (``canHandleVariableCommunicationStepSize``, SPEC §10).
"""

from __future__ import annotations

import math
import re
import traceback
from pathlib import Path
from typing import Any, Callable, Sequence
from xml.etree.ElementTree import Element, SubElement

import numpy as np
from pythonfmu import (Boolean, DefaultExperiment, Fmi2Causality, Fmi2Slave, Fmi2Variability,
                       Integer, Real, String)
from pythonfmu.enums import Fmi2Status

from .. import __version__, clib
from ..errors import AuvftcError, ConfigError, InputError
from ..model.plant import MAX_SUBSTEPS
from ..observers.settings import EKFSettings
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
    "rad/s0.5": None,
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

#: stopTime of the default experiment [s]: the length of the default scenario
#: (``scenarios/default.toml``, T = 60 s)
DEFAULT_STOP_TIME = 60.0
#: stepSize of the default experiment [s]: the default sample time ``Ts`` of the observer
#: settings (0.2 s), which the controller settings share (tests/test_fmu_step_sizes.py
#: checks both). One value for every unit, the plant and the fault block too: it is the
#: communication step of the closed loop, at which each discrete unit samples once.
DEFAULT_STEP_SIZE = float(EKFSettings.__dataclass_fields__["Ts"].default)
#: the DefaultExperiment every auvftc FMU declares
DEFAULT_EXPERIMENT = DefaultExperiment(start_time=0.0, stop_time=DEFAULT_STOP_TIME,
                                       step_size=DEFAULT_STEP_SIZE)
#: floating-point tolerance of the sample clock, in sample periods: a sample instant
#: closer than SAMPLE_TOLERANCE * Ts (0.2 ns at Ts = 0.2 s) to a communication point counts
#: as at it, and so belongs to the step that starts there. Far above the rounding error
#: of communication points summed step by step (about 1e-13 s after 10^4 steps of 60 s
#: scale), far below any meaningful offset between a step grid and the sample grid.
SAMPLE_TOLERANCE = 1e-9

#: what each component of the state x = [x, y, psi, u, v, r] (dynamics.STATE_NAMES) and of
#: the input tau = [X, Y, N] (dynamics.INPUT_NAMES) is, for variable descriptions
STATE_LABELS = ("north position x", "east position y", "heading psi", "surge velocity u",
                "sway velocity v", "yaw rate r")
INPUT_LABELS = ("surge force X", "sway force Y", "yaw moment N")
#: the two NED components of a drift force or current (x north, y east)
NED_LABELS = ("north (x)", "east (y)")


class AuvftcSlave(Fmi2Slave):
    """Base of every auvftc FMU. Subclasses implement ``configure`` and ``step``."""

    author = "auvftc"
    version = __version__
    license = "MIT"
    default_experiment = DEFAULT_EXPERIMENT

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        # pythonfmu's __init__ shadows the class attribute with None
        self.default_experiment = type(self).default_experiment
        if self.resources:
            # the compiled kernels this FMU ships (auvftc.clib): found in this FMU's own
            # bundle even when the package was imported from another FMU's folder
            clib.add_package_root(Path(self.resources) / "auvftc")
        self._units: dict[str, str] = {}
        self._bad_inputs: dict[str, str] = {}
        self._config_error: str | None = None
        self._configured = False
        self._state_error: str | None = None
        #: startTime of fmi2SetupExperiment [s] (t0 of the discrete units' sample clock)
        self.start_time = float(DEFAULT_EXPERIMENT.start_time)
        #: time reached [s]: the end of the last successful doStep (fmi2LastSuccessfulTime)
        self.time = self.start_time
        #: most internal steps of one doStep (parameter 'max_substeps' of the units that
        #: register it, see :meth:`register_max_substeps`; None: no such bound)
        self.max_substeps: int | None = None

    # ---- variable registration -------------------------------------------------
    def add_variable(self, var, unit: str | None) -> None:
        """Register one pythonfmu variable with its declared unit (None: no unit)."""
        if unit is not None:
            if unit not in UNIT_DEFINITIONS:
                raise KeyError(f"unit '{unit}' missing from UNIT_DEFINITIONS")
            self._units[var.name] = unit
        self.register_variable(var, nested=False)

    def reals(self, names: Sequence[str], array: np.ndarray, causality, units: Sequence[str] | str,
              description: str | Sequence[str]) -> None:
        """Register one Real per element of ``array`` (read and written in place).

        ``description``: one template for every name, or one per name (each variable of
        an FMU needs its own text, naming its component); a template may contain
        ``{name}``, ``{i}`` (1-based) and ``{unit}``.
        Inputs get a finiteness check; parameters are validated in ``configure``.
        """
        units = [units] * len(names) if isinstance(units, str) else list(units)
        descriptions = ([description] * len(names) if isinstance(description, str)
                        else list(description))
        for i, (name, unit, template) in enumerate(zip(names, units, descriptions)):
            desc = template.format(name=name.split(".")[-1], i=i + 1, unit=unit)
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

    def register_max_substeps(self, what: str) -> None:
        """The Integer parameter ``max_substeps`` (default :data:`MAX_SUBSTEPS`): the most
        internal steps (``what``) one doStep may take; a doStep that would need more is
        refused at once with a message (fmi2Error), so no communication step makes the
        unit hang."""
        self.max_substeps = MAX_SUBSTEPS
        self.integer("max_substeps", lambda: self.max_substeps, PARAM,
                     f"most {what} one doStep may take (>= 1); a doStep needing more is "
                     "refused with a message",
                     lambda v: setattr(self, "max_substeps", int(v)))

    @staticmethod
    def _getter(array: np.ndarray, i: int) -> Callable[[], float]:
        return lambda: float(array[i])

    @staticmethod
    def _item_getter(values, i: int) -> Callable[[], Any]:
        """values[i] as it is (a string or boolean table entry of a fault FMU)."""
        return lambda: values[i]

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
                       f"value {float(array[i])} kept; doSteps are refused until a "
                       "finite value is set")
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

    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        """fmi2SetupExperiment: startTime is t0 of the sample clock (SampledSlave)."""
        self.start_time = float(start_time)
        self.time = self.start_time

    def exit_initialization_mode(self):
        try:
            if self.max_substeps is not None and not self.max_substeps >= 1:
                raise ConfigError(f"parameter 'max_substeps' must be an integer >= 1, "
                                  f"got {self.max_substeps}")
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

    def refuse_step(self, t: float, h: float, reason: str) -> bool:
        """Refuse the doStep from t over h: log the reason (an error), return False."""
        self.log(f"doStep from t = {t} s over {h} s refused: {reason}", Fmi2Status.error)
        return False

    def do_step(self, current_time: float, step_size: float) -> bool:
        """One communication step; False (logged) if the unit cannot take it. The checks (parameters, state, inputs, step size, the bound on
        work) come before any work, so such a refusal leaves the unit as it was, and a
        later step is taken once the cause is gone (a finite input set, a valid FMU
        state set, a valid step size)."""
        t, h = current_time, step_size
        if self._config_error is not None:
            return self.refuse_step(t, h, f"{self._config_error} (reset the instance and "
                                    "set valid parameters)")
        if not self._configured:
            return self.refuse_step(t, h, "initialisation has not ended")
        if self._state_error is not None:
            return self.refuse_step(t, h, self._state_error)
        if self._bad_inputs:
            return self.refuse_step(t, h, "; ".join(self._bad_inputs.values()))
        if not (step_size > 0 and math.isfinite(step_size)):
            return self.refuse_step(t, h, f"communication step size {step_size} must be "
                                    "positive and finite")
        try:
            self.step(current_time, step_size)
            self.time = current_time + step_size
            return True
        except AuvftcError as exc:
            return self.refuse_step(t, h, str(exc))
        except Exception as exc:
            return self.refuse_step(t, h, f"internal error {exc!r}\n{traceback.format_exc()}")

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
        doStep is refused until a valid state is set (our native binary also answers
        fmi2SetFMUstate with fmi2Error; pythonfmu's cannot without making it fmi2Fatal)."""
        error = restore(self, state)
        if error is not None:
            self._state_error = f"fmi2SetFMUstate refused: {error}"
            self.log(self._state_error + "; doSteps are refused until a valid state "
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
        by_name = {v.name: v for v in self.vars.values()}
        for sv in root.iter("ScalarVariable"):
            real = sv.find("Real")
            unit = self._units.get(sv.get("name"))
            if unit is not None:
                real.set("unit", unit)
            if real is not None and real.get("start") is not None:
                # the exact value (pythonfmu rounds to 16 digits): FMUs start from their
                # declared start values (fmi/native/bridge.py), so they must round-trip;
                # xs:double spells infinity INF (e.g. unbounded increment limits)
                value = float(by_name[sv.get("name")].getter())
                real.set("start", "INF" if value == math.inf else "-INF"
                         if value == -math.inf else repr(value))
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


class SampledSlave(AuvftcSlave):
    """A discrete-time unit with its own sample clock (SPEC §10).

    Samples are at the instants t_k = t0 + k Ts (t0 = startTime of fmi2SetupExperiment,
    Ts = :meth:`sample_period`), whatever the communication steps. A doStep over
    [t, t + h) takes every sample instant before t + h not taken yet, in order, each with
    the inputs set before that doStep (held over the step), and publishes the outputs of
    the last one; a step with no sample instant in it holds the outputs. An instant within
    ``SAMPLE_TOLERANCE * Ts`` of a communication point counts as at it (it belongs to the
    step that starts there). With h = Ts on the sample grid this is one sample per step,
    as before; with h < Ts the outputs change at the first communication point after each
    sample instant; with h > Ts only the last sample of a step is visible. Every instant
    is taken exactly once: a host whose currentCommunicationPoint is not the end of the
    previous step (FMI 2.0 asks for it, unless an FMU state was set) gets a warning, and
    the clock neither repeats nor skips samples. More than ``max_substeps`` samples in one
    doStep: refused with a message (fmi2Error), nothing taken.

    Subclasses implement :meth:`sample_period` (Ts, known once configured) and
    :meth:`sample` (one sample: read inputs, compute, publish outputs), and call
    :meth:`register_clock` after their other variables (so existing value references stay).
    """

    def __init__(self, **kwargs) -> None:
        super().__init__(**kwargs)
        #: samples taken since initialisation; the next one is sample k = samples
        self.samples = 0

    def register_clock(self) -> None:
        """The output ``sample_count`` and the parameter ``max_substeps``."""
        self.integer("sample_count", lambda: self.samples, OUTPUT,
                     "samples taken since initialisation (sample k is at startTime + k Ts; "
                     "the outputs are those of sample sample_count - 1)")
        self.register_max_substeps("samples")

    def sample_period(self) -> float:  # pragma: no cover - every unit overrides it
        """Ts [s]."""
        raise NotImplementedError

    def sample(self, t_k: float) -> None:  # pragma: no cover - every unit overrides it
        """One sample at t_k [s] from the current inputs; publishes its outputs."""
        raise NotImplementedError

    def sample_instants(self, t: float, h: float) -> range:
        """Indices k of the samples a doStep over [t, t + h) takes (none taken yet)."""
        Ts = self.sample_period()
        end = (t + h - self.start_time) / Ts - SAMPLE_TOLERANCE
        if not math.isfinite(end):
            raise InputError(f"the end of the step t + h = {t + h} s is not a finite number "
                             f"of sample periods Ts = {Ts} s after startTime")
        if end - self.samples > self.max_substeps:   # before math.ceil of a huge number
            n = math.ceil(end) - self.samples if end < 1e15 else f"{end - self.samples:.3g}"
            raise InputError(
                f"a step from t = {t} s over {h} s would take {n} samples of Ts = {Ts} s, "
                f"more than 'max_substeps' = {self.max_substeps}: nothing taken (use "
                "shorter communication steps, or raise 'max_substeps')")
        return range(self.samples, max(self.samples, math.ceil(end)))

    def step(self, t, h):
        if abs(t - self.time) > SAMPLE_TOLERANCE * self.sample_period():
            self.log(f"doStep from t = {t} s, but the previous step ended at {self.time} s "
                     "(FMI 2.0: currentCommunicationPoint = previous one + step size); the "
                     "sample clock neither repeats nor skips samples: it takes the sample "
                     f"instants not taken yet before t + h = {t + h} s", Fmi2Status.warning)
        Ts = self.sample_period()
        for k in self.sample_instants(t, h):
            self.sample(self.start_time + k * Ts)
            self.samples = k + 1


def check_choice(value: str, name: str, choices: Sequence[str]) -> str:
    """A string parameter's value must be one of ``choices`` (ConfigError otherwise)."""
    if value not in choices:
        raise ConfigError(f"parameter '{name}' must be one of {', '.join(choices)}; got {value!r}")
    return value


#: a quoted key in a library message ('mpc.N', 'x0'); not a quoted value ("got 'x'")
_QUOTED_KEY = re.compile(r"(?<!got )'([A-Za-z_][\w.\[\],]*)'")


def quote_variables(names: Sequence[str]) -> str:
    """FMU variable names as a message quotes them: ``'N'``, ``'d.x', 'd.y'``, or a run
    ``'x0[1]'..'x0[6]'``."""
    if len(names) <= 2:
        return ", ".join(f"'{n}'" for n in names)
    return f"'{names[0]}'..'{names[-1]}'"


def rename_keys(message: str, rename: Callable[[str], str | None]) -> str:
    """``message`` with each quoted key ``'k'`` (a library's settings key) replaced by
    ``rename(k)`` (the FMU variables it is, already quoted), or kept if that is None."""
    def sub(match: re.Match) -> str:
        new = rename(match.group(1))
        return match.group(0) if new is None else new
    return _QUOTED_KEY.sub(sub, message)


