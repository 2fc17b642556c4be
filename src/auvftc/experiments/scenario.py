"""Scenario files (``scenarios/*.toml``): schema, validation, expansion into runs.

A scenario lists the experiment (sample time, duration, vehicle models, reference,
fault cases, drift levels, Monte Carlo runs and seeds) and the variants to compare
(observer FMU + controller FMU with their settings). Every key is checked on load and
every message names the key and what is allowed; nothing in the file is evaluated.

Schema (all keys; `[]` marks optional ones, defaults in parentheses)::

    name = "E3.1"                       # short name
    [description] = "..."
    Ts = 0.2                            # communication step and sample time [s]
    T = 20.0                            # duration [s]; K = T / Ts steps
    [runs] = 20                         # Monte Carlo runs per table entry
    [seed] = 1                          # run i uses seed + i
    [algorithm] = "gauss-seidel"        # or "jacobi"
    [plant_model] = "thesis_code"       # vehicle of the plant (truth)
    [model] = "thesis_code"             # vehicle the observer and controller use
    [x0] = [0, 0, pi/15, 0, 0, 0]       # initial state of plant and estimators
    [drift] = [0.0]                     # drift intensities [N/sqrt(s)], each one run set
    [drift_bound] = 50.0                # [N]
    [plant] = {}                        # further AUVPlant parameters (FMU names)
    [reference] = {kind = ..., ...}     # setpoint | cosine | waypoints (SPEC §7)
    [faults] onset = 0.0, ramp = 0.0, cases = {NAME = [g1, g2, g3], ...}
            a case may instead be a table {gamma = [g1, g2, g3], sensors = {CHANNEL =
            {type, onset, magnitude, rate, duration}}}: sensor faults (SPEC §12) per
            channel x, y, psi, u, v, r; a scenario with any then runs every case through
            the SensorFaults FMU between plant.y and observer.y
    [sweep] N = [...], Nu = [...]       # optional grid over the controller horizons, and/or
            "KEY" = [...] | {from, to, steps}, [samples = K], [seed]: any scenario key
            (auvftc.experiments.sweep: a grid, or K Latin-hypercube points)
    [[variants]] name, observer, controller, [observer_settings], [controller_settings],
                 [plant_model] (the plant's vehicle for this variant, e.g. a model
                 mismatch; default the scenario's plant_model),
                 [thesis] = {metric = value or {x=, y=, psi=}}
    [[connections]] from = "unit.var", to = "unit.var", [delayed] = false
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Mapping

from ..config import as_array, as_choice, as_float, as_int, as_seed, check_keys, load_toml
from ..fmi.master import ALGORITHMS
from ..errors import ConfigError
from ..paths import SCENARIOS_DIR
from ..model.plant import X0_THESIS
from ..model.sensor_faults import sensor_faults_from_table

DEFAULT_SCENARIO = "default"

#: observer FMU -> library kind (for the in-process cross-check)
OBSERVER_FMUS = {"KalmanFilter": "kf", "ExtendedKalmanFilter": "ekf", "DualEKF": "dual_ekf"}
#: controller FMU -> library kind
CONTROLLER_FMUS = {"MPCRNN": "mpc", "NMPC": "nmpc", "LinearMPC": "lmpc"}
PLANT_FMU = "AUVPlant"
FAULTS_FMU = "ActuatorFaults"
SENSORS_FMU = "SensorFaults"

#: the closed loop of SPEC §10: (from, to, delayed)
DEFAULT_CONNECTIONS = (
    ("plant.y", "observer.y", False),
    ("controller.tau_cmd", "observer.u", True),
    ("observer.x_hat", "controller.x_hat", False),
    ("observer.gamma_hat", "controller.gamma_hat", False),
    ("observer.d_hat", "controller.d_hat", False),
    ("controller.tau_cmd", "faults.tau_cmd", False),
    ("faults.tau", "plant.tau", False),
)
#: made in the default loop in addition, for a controller whose information-gated
#: excitation is enabled, where the observer has the output (Pw_diag: the dual EKF;
#: adapting: the dual EKF) and the controller the input (MPCRNN, NMPC)
EXCITATION_CONNECTIONS = (
    ("observer.Pw_diag", "controller.Pw_diag", False),
    ("observer.adapting", "controller.adapting", False),
)
UNITS = ("plant", "faults", "observer", "controller", "sensors")
#: the default loop with a sensor-fault block: plant.y -> sensors -> observer.y
SENSOR_CONNECTIONS = (("plant.y", "sensors.y_true", False), ("sensors.y", "observer.y", False))
#: made in the default loop in addition when the plant's aiding sensors are on ([plant]
#: aiding = true; docs/spec.md §1 "Aiding sensors"): plant -> observer, or through the
#: SensorFaults block when the scenario has one (an observer fuses them only with its
#: settings' aiding.enabled)
AIDING_CONNECTIONS = (("plant.fix", "observer.fix", False),
                      ("plant.heading2", "observer.heading2", False))
SENSOR_AIDING_CONNECTIONS = (("plant.fix", "sensors.fix_true", False),
                             ("sensors.fix", "observer.fix", False),
                             ("plant.heading2", "sensors.heading2_true", False),
                             ("sensors.heading2", "observer.heading2", False))
#: work bounds: Monte Carlo runs per table entry, steps of one run (T / Ts), runs of one
#: scenario after the [sweep] (auvftc.experiments.sweep.MAX_RUNS_TOTAL)
MAX_RUNS = 10_000
MAX_STEPS = 100_000
THESIS_KEYS = ("mse", "mse_est", "sse", "control_cost_total", "controller_ms", "gamma_error")

_TOP = ("name", "description", "Ts", "T", "runs", "seed", "algorithm", "plant_model",
        "model", "x0", "drift", "drift_bound", "plant", "reference", "faults", "sweep",
        "variants", "connections")
_VARIANT = ("name", "observer", "controller", "observer_settings", "controller_settings",
            "plant_model", "thesis")


@dataclass(frozen=True)
class Variant:
    """One method: an observer FMU and a controller FMU with their settings tables."""

    name: str
    observer: str
    controller: str
    observer_settings: Mapping[str, Any] = field(default_factory=dict)
    controller_settings: Mapping[str, Any] = field(default_factory=dict)
    thesis: Mapping[str, Any] = field(default_factory=dict)
    #: the plant's vehicle for this variant (None: the scenario's plant_model)
    plant_model: str | None = None

    def thesis_for(self, case: str) -> dict:
        """The thesis's values for this method: common ones, then the case's own."""
        common = {k: v for k, v in self.thesis.items() if k in THESIS_KEYS}
        common.update(self.thesis.get(case, {}))
        return common


@dataclass(frozen=True)
class Scenario:
    """A validated scenario file."""

    name: str
    description: str
    path: Path
    Ts: float
    T: float
    runs: int
    seed: int
    algorithm: str
    plant_model: str
    model: str
    x0: tuple
    drift: tuple
    drift_bound: float
    plant: Mapping[str, Any]
    reference: Mapping[str, Any]
    onset: float
    ramp: float
    cases: Mapping[str, tuple]
    variants: tuple
    connections: tuple
    #: the [sweep]'s general keys (auvftc.experiments.sweep.Sweep), None without
    sweep: Any = None
    #: the parsed file (a sweep point is this with the point's values, validated again)
    source: Any = field(default=None, repr=False, compare=False)
    #: case -> six SensorFaults (SPEC §12), for the cases that have sensor faults; a
    #: scenario with any runs every case through the SensorFaults FMU
    sensor_cases: Mapping[str, tuple] = field(default_factory=dict, repr=False)

    @property
    def has_sensors(self) -> bool:
        return bool(self.sensor_cases)

    @property
    def steps(self) -> int:
        return round(self.T / self.Ts)

    def with_runs(self, runs: int) -> "Scenario":
        from dataclasses import replace
        as_int(runs, "--runs", lo=1, hi=MAX_RUNS)
        as_seed(self.seed, "seed", runs)
        return replace(self, runs=runs)


def resolve_scenario_path(scenario: str | Path | None) -> Path:
    """A scenario file: a path, or the name of a file in ``scenarios/``."""
    if scenario is None:
        scenario = DEFAULT_SCENARIO
    path = Path(scenario)
    if not path.is_file() and path.suffix != ".toml":
        path = SCENARIOS_DIR / f"{scenario}.toml"
    return path


def _table(value: Any, key: str) -> Mapping[str, Any]:
    if not isinstance(value, Mapping):
        raise ConfigError(f"'{key}' must be a table, got {type(value).__name__}")
    return value


def _string(value: Any, key: str) -> str:
    if not isinstance(value, str) or not value.strip():
        raise ConfigError(f"'{key}' must be a non-empty string, got {value!r}")
    return value


def _variants(data: Mapping[str, Any], sweep: Mapping[str, Any] | None,
              cases: Mapping[str, tuple]) -> tuple:
    raw = data.get("variants")
    if not isinstance(raw, list) or not raw:
        raise ConfigError("'variants' must be a non-empty array of tables [[variants]]")
    out = []
    for i, item in enumerate(raw):
        where = f"variants[{i}]"
        item = _table(item, where)
        check_keys(item, _VARIANT, where, required=("name", "observer", "controller"))
        name = _string(item["name"], f"{where}.name")
        obs = as_choice(item["observer"], f"{where}.observer", OBSERVER_FMUS)
        ctrl = as_choice(item["controller"], f"{where}.controller", CONTROLLER_FMUS)
        obs_set = dict(_table(item.get("observer_settings", {}), f"{where}.observer_settings"))
        ctrl_set = dict(_table(item.get("controller_settings", {}),
                               f"{where}.controller_settings"))
        thesis = dict(_table(item.get("thesis", {}), f"{where}.thesis"))
        plant_model = item.get("plant_model")
        if plant_model is not None:
            plant_model = _string(plant_model, f"{where}.plant_model")
        for key, value in thesis.items():
            if key in THESIS_KEYS:
                continue
            if key not in cases:
                raise ConfigError(f"{where}.thesis: unknown key '{key}'; allowed: "
                                  f"{', '.join(THESIS_KEYS)} or a fault case name "
                                  f"({', '.join(cases)})")
            check_keys(_table(value, f"{where}.thesis.{key}"), THESIS_KEYS,
                       f"{where}.thesis.{key}")
        if sweep:
            for N in sweep["N"]:
                for Nu in sweep["Nu"]:
                    if Nu > N:
                        continue
                    out.append(Variant(f"N={N} Nu={Nu} {name}", obs, ctrl, obs_set,
                                       {**ctrl_set, "N": N, "Nu": Nu}, thesis,
                                       plant_model))
        else:
            out.append(Variant(name, obs, ctrl, obs_set, ctrl_set, thesis, plant_model))
    if not out:
        raise ConfigError(f"'sweep': every pair of N = {sweep['N']} and Nu = {sweep['Nu']} "
                          "has Nu > N, so the sweep produces no run")
    names = [v.name for v in out]
    dupes = sorted({n for n in names if names.count(n) > 1})
    if dupes:
        raise ConfigError(f"'variants': names must be unique, repeated: {', '.join(dupes)}")
    return tuple(out)


def _connections(data: Mapping[str, Any]) -> tuple:
    raw = data.get("connections")
    if raw is None:
        return DEFAULT_CONNECTIONS
    if not isinstance(raw, list) or not raw:
        raise ConfigError("'connections' must be a non-empty array of tables [[connections]]")
    out = []
    for i, item in enumerate(raw):
        where = f"connections[{i}]"
        item = _table(item, where)
        check_keys(item, ("from", "to", "delayed"), where, required=("from", "to"))
        for key in ("from", "to"):
            ref = _string(item[key], f"{where}.{key}")
            unit = ref.split(".", 1)[0]
            if "." not in ref or unit not in UNITS:
                raise ConfigError(f"'{where}.{key}' = {ref!r} must be 'unit.variable' with "
                                  f"unit one of {', '.join(UNITS)}")
        delayed = item.get("delayed", False)
        if not isinstance(delayed, bool):
            raise ConfigError(f"'{where}.delayed' must be true or false, got {delayed!r}")
        out.append((item["from"], item["to"], delayed))
    return tuple(out)


def _check_controller_settings(variants: tuple, Ts: float, reference: Mapping) -> None:
    """Every variant's controller settings table as the run will build it (scenario Ts
    and reference first), so that a bad key (e.g. in ``excitation``) is named at load."""
    from ..controllers import CONTROLLERS
    for v in variants:
        table: dict = {"Ts": Ts, **({"reference": dict(reference)} if reference else {})}
        table.update(v.controller_settings)
        settings_cls = CONTROLLERS[CONTROLLER_FMUS[v.controller]][1]
        settings_cls.from_dict(table, where=f"variant '{v.name}'.controller_settings")


def _check_plant(extra: Mapping[str, Any], Ts: float) -> None:
    """The [plant] keys the plant's settings know (types, ranges, and the integrator
    steps per communication step), named as in the file; FMU-only keys (the inline
    vehicle) are checked by the plant FMU."""
    from ..model.plant import PlantConfig
    scalars = {}
    for key, value in extra.items():
        if not isinstance(value, (bool, int, float, str)):
            raise ConfigError(f"'plant.{key}' must be a number, boolean or string, got "
                              f"{type(value).__name__}")
        base, _, sub = key.partition(".")
        if base not in PlantConfig.__dataclass_fields__:
            continue                        # FMU-only (the inline vehicle, the model)
        if sub:
            as_float(value, f"plant.{key}")  # an entry of a vector (meas_std.x, ...)
        else:
            scalars[key] = value
    try:
        cfg = PlantConfig(**scalars)
    except ConfigError as exc:
        raise ConfigError(str(exc).replace("'", "'plant.", 1)) from exc
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"'plant': {exc}") from exc
    if cfg.integrator == "rk4" and Ts / cfg.max_step > cfg.max_substeps + 1e-9:
        raise ConfigError(f"'plant.max_step' = {cfg.max_step:g} s needs "
                          f"{math.ceil(Ts / cfg.max_step - 1e-9)} integrator steps per "
                          f"communication step 'Ts' = {Ts:g} s, more than the bound "
                          f"'max_substeps' = {cfg.max_substeps}")


def scenario_from_dict(data: Mapping[str, Any], path: Path) -> Scenario:
    """Validate a parsed scenario file (see the module docstring for the schema)."""
    where = str(path)
    try:
        check_keys(data, _TOP, "scenario", required=("name", "Ts", "T", "variants"))
        Ts = as_float(data["Ts"], "Ts", lo=0.0, lo_open=True, hi=10.0)
        T = as_float(data["T"], "T", lo=0.0, lo_open=True)
        if T / Ts > MAX_STEPS:
            raise ConfigError(f"'T' = {T:g} s is {T / Ts:.3g} steps of 'Ts' = {Ts:g} s, more "
                              f"than the bound of {MAX_STEPS} steps per run (MAX_STEPS)")
        if abs(T / Ts - round(T / Ts)) > 1e-9:
            raise ConfigError(f"'T' = {T} must be a whole number of steps 'Ts' = {Ts}")
        runs = as_int(data.get("runs", 20), "runs", lo=1, hi=MAX_RUNS)
        seed = as_seed(data.get("seed", 1), "seed", runs)
        algorithm = as_choice(data.get("algorithm", "gauss-seidel"), "algorithm", ALGORITHMS)
        drift = data.get("drift", [0.0])
        if not isinstance(drift, list) or not drift:
            raise ConfigError(f"'drift' must be a non-empty list of intensities, got {drift!r}")
        drift = tuple(as_float(d, f"drift[{i}]", lo=0.0) for i, d in enumerate(drift))
        faults = dict(_table(data.get("faults", {}), "faults"))
        check_keys(faults, ("onset", "ramp", "cases"), "faults")
        cases_raw = _table(faults.get("cases", {"healthy": [1.0, 1.0, 1.0]}), "faults.cases")
        if not cases_raw:
            raise ConfigError("'faults.cases' must name at least one case")
        cases, sensor_cases = {}, {}
        for name, gamma in cases_raw.items():
            if isinstance(gamma, Mapping):         # {gamma = [...], sensors = {...}}
                check_keys(gamma, ("gamma", "sensors"), f"faults.cases.{name}")
                if "sensors" in gamma:
                    sensor_cases[name] = sensor_faults_from_table(
                        gamma["sensors"], f"faults.cases.{name}.sensors")
                gamma = gamma.get("gamma", [1.0, 1.0, 1.0])
                arr = as_array(gamma, f"faults.cases.{name}.gamma", (3,))
            else:
                arr = as_array(gamma, f"faults.cases.{name}", (3,))
            if ((arr <= 0) | (arr > 1)).any():
                raise ConfigError(f"'faults.cases.{name}' entries must be in (0, 1], got "
                                  f"{arr.tolist()}")
            cases[name] = tuple(float(g) for g in arr)
        sweep = general = None
        if data.get("sweep") is not None:
            from .sweep import parse_sweep
            sweep, general = parse_sweep(_table(data["sweep"], "sweep"), scenario_from_dict)
        reference = dict(_table(data.get("reference", {}), "reference"))
        if reference:
            from ..controllers import reference_from_dict
            reference_from_dict(reference, where="reference")
        x0 = as_array(data.get("x0", list(X0_THESIS)), "x0", (6,))
        plant_extra = dict(_table(data.get("plant", {}), "plant"))
        _check_plant(plant_extra, Ts)
        variants = _variants(data, sweep, cases)
        _check_controller_settings(variants, Ts, reference)
        scn = Scenario(
            name=_string(data["name"], "name"),
            description=str(data.get("description", "")),
            path=path, Ts=Ts, T=T, runs=runs, seed=seed, algorithm=algorithm,
            plant_model=_string(data.get("plant_model", "thesis_code"), "plant_model"),
            model=_string(data.get("model", "thesis_code"), "model"),
            x0=tuple(float(v) for v in x0), drift=drift,
            drift_bound=as_float(data.get("drift_bound", 50.0), "drift_bound", lo=0.0),
            plant=plant_extra, reference=reference,
            onset=as_float(faults.get("onset", 0.0), "faults.onset", lo=0.0),
            ramp=as_float(faults.get("ramp", 0.0), "faults.ramp", lo=0.0),
            cases=cases, variants=variants,
            connections=_connections(data), sweep=general, source=data,
            sensor_cases=sensor_cases)
        if general is not None:
            general.check(scn)
        return scn
    except ConfigError as exc:
        raise ConfigError(f"scenario '{where}': {exc}") from exc


def load_scenario(scenario: str | Path | None = None) -> Scenario:
    """Load and validate a scenario by path or name (default: ``scenarios/default.toml``)."""
    path = resolve_scenario_path(scenario)
    return scenario_from_dict(load_toml(path), path)
