"""Running a scenario: every (fault case, drift level, variant, seed) as one closed loop.

Each run wires the four FMUs (plant, fault block, observer, controller) with the
scenario's connections and steps them with the fmpy master (``mode = "fmu"``), or runs
the same loop on the library objects (``mode = "in-process"``, the cross-check). Both
return the same tidy columns (see :mod:`auvftc.experiments.metrics`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from ..config import seed_to_fmi, toml_dumps
from ..controllers import CONTROLLERS
from ..fmi.master import Master, UnitSpec, expand_connection
from ..model.dynamics import INPUT_NAMES, STATE_NAMES
from ..model.faults import apply_faults, effectiveness, loe_faults
from ..observers import make_observer
from ..model.plant import Plant, PlantConfig
from ..model.sensor_faults import (AIDING_CHANNELS, ALL_SENSOR_CHANNELS, SensorFault,
                                   apply_aiding_faults, apply_sensor_faults,
                                   initial_aiding_state, initial_state)
from ..errors import ConfigError, NumericalError
from .scenario import (AIDING_CONNECTIONS, CONTROLLER_FMUS, DEFAULT_CONNECTIONS,
                       EXCITATION_CONNECTIONS, FAULTS_FMU, OBSERVER_FMUS, PLANT_FMU,
                       SENSOR_AIDING_CONNECTIONS, SENSOR_CONNECTIONS, SENSORS_FMU, Scenario,
                       Variant)
from ..model.vehicle import VehicleParams, load_vehicle

MODES = ("fmu", "in-process")


@dataclass(frozen=True)
class RunSpec:
    """One closed-loop run of a scenario."""

    case: str
    gamma: tuple
    drift: float
    variant: Variant
    seed: int
    #: a [sweep] scenario's point: ((key, value), ...) (empty without a sweep)
    point: tuple = ()

    @property
    def group(self) -> str:
        """The metrics.json variant NAME: fault case | method [| drift level]
        [| key=value, ... of the sweep point]."""
        name = f"{self.case} | {self.variant.name}"
        name = name if self.drift == 0 else f"{name} | drift {self.drift:g}"
        if self.point:
            from .sweep import point_label
            name += point_label(self.point)
        return name


def run_specs(scn: Scenario) -> list[RunSpec]:
    """Every run of the scenario, grouped by (case, drift, variant), seeds innermost
    (a [sweep]: by sweep point first, :func:`auvftc.experiments.sweep.sweep_specs`)."""
    if getattr(scn, "sweep", None) is not None:
        from .sweep import sweep_specs
        return sweep_specs(scn, run_specs)
    return [RunSpec(case, gamma, drift, variant, scn.seed + i)
            for case, gamma in scn.cases.items() for drift in scn.drift
            for variant in scn.variants for i in range(scn.runs)]


#: the aiding-sensor settings an observer that fuses the suite takes from the scenario's
#: plant unless its variant sets them: the suite's specification (observer key: plant key)
AIDING_SPEC = {"fix_std": "fix_std", "heading2_std": "heading2_std",
               "heading2_rw": "heading2_rw"}


def observer_settings(scn: Scenario, variant: Variant) -> dict:
    """The observer's settings table: scenario Ts and x0 unless the variant sets them;
    an observer that fuses the aiding sensors (``aiding.enabled``) is told the plant's
    suite (:data:`AIDING_SPEC`, from the scenario's [plant]) unless the variant says."""
    table = {"Ts": scn.Ts, "x0": list(scn.x0)}
    table.update(variant.observer_settings)
    aiding = table.get("aiding")
    if isinstance(aiding, dict) and aiding.get("enabled", False):
        spec = {k: scn.plant[v] for k, v in AIDING_SPEC.items() if v in scn.plant}
        table["aiding"] = {**spec, **aiding}
    return table


def controller_settings(scn: Scenario, variant: Variant) -> dict:
    """The controller's settings table: scenario Ts, reference (and x0 for the LMPC)."""
    table: dict = {"Ts": scn.Ts}
    if scn.reference:
        table["reference"] = dict(scn.reference)
    if CONTROLLER_FMUS[variant.controller] == "lmpc":
        table["x0"] = list(scn.x0)
    table.update(variant.controller_settings)
    return table


def _fault_parameters(scn: Scenario, gamma: tuple) -> dict:
    params = {}
    for i, g in enumerate(gamma, start=1):
        if g < 1.0:
            params.update({f"fault[{i}].type": "loe", f"fault[{i}].gamma": g,
                           f"fault[{i}].onset": scn.onset, f"fault[{i}].ramp": scn.ramp})
    return params


def plant_model(scn: Scenario, spec: RunSpec) -> str:
    """The plant's vehicle of a run: the variant's ``plant_model``, else the scenario's."""
    return spec.variant.plant_model or scn.plant_model


def _plant_parameters(scn: Scenario, spec: RunSpec) -> dict:
    params = {"model": plant_model(scn, spec), "seed": seed_to_fmi(spec.seed),
              "drift_sigma": spec.drift,
              "drift_bound": scn.drift_bound}
    params.update({f"x0.{n}": v for n, v in zip(STATE_NAMES, scn.x0)})
    params.update(scn.plant)
    return params


def sensor_faults_of(scn: Scenario, spec: RunSpec) -> tuple:
    """The nine SensorFaults of a run's case (the six state channels, then the aiding
    channels fix_x, fix_y, heading2; healthy where the case has none)."""
    return scn.sensor_cases.get(spec.case, (SensorFault(),) * len(ALL_SENSOR_CHANNELS))


def has_aiding(scn: Scenario) -> bool:
    """The scenario's plant has its aiding sensors on ([plant] aiding = true)."""
    return bool(scn.plant.get("aiding", False))


def aiding_noise_of(scn: Scenario) -> tuple[float, float]:
    """(fix_std [m], heading2_std [rad]) of the plant with the scenario's [plant]
    overrides: the healthy noise the SensorFaults block scales for a "noise" fault."""
    cfg = PlantConfig()
    return (float(scn.plant.get("fix_std", cfg.fix_std)),
            float(scn.plant.get("heading2_std", cfg.heading2_std)))


def meas_std_of(scn: Scenario) -> np.ndarray:
    """The plant's measurement noise std (6,) with the scenario's [plant] overrides."""
    extra = plant_config_extra(scn.plant)
    return np.array(extra.get("meas_std", PlantConfig().meas_std), dtype=float)


def _sensor_parameters(scn: Scenario, spec: RunSpec) -> dict:
    params = {"seed": seed_to_fmi(spec.seed)}
    params.update({f"meas_std.{n}": float(v) for n, v in zip(STATE_NAMES, meas_std_of(scn))})
    if has_aiding(scn):
        params["fix_std"], params["heading2_std"] = aiding_noise_of(scn)
    for n, flt in zip(ALL_SENSOR_CHANNELS, sensor_faults_of(scn, spec)):
        if flt.type != "none":
            params.update({f"fault.{n}.type": flt.type, f"fault.{n}.onset": flt.onset,
                           f"fault.{n}.magnitude": flt.magnitude,
                           f"fault.{n}.rate": flt.rate, f"fault.{n}.duration": flt.duration})
    return params


def unit_specs(scn: Scenario, spec: RunSpec, fmus: Mapping[str, Path]) -> list[UnitSpec]:
    """The four units of a run with their parameters (five with sensor faults)."""
    v = spec.variant
    sensors = ([UnitSpec("sensors", fmus[SENSORS_FMU], _sensor_parameters(scn, spec))]
               if scn.has_sensors else [])
    return sensors + [
        UnitSpec("plant", fmus[PLANT_FMU], _plant_parameters(scn, spec)),
        UnitSpec("faults", fmus[FAULTS_FMU], _fault_parameters(scn, spec.gamma)),
        UnitSpec("observer", fmus[v.observer],
                 {"model": scn.model, "settings": toml_dumps(observer_settings(scn, v))}),
        UnitSpec("controller", fmus[v.controller],
                 {"model": scn.model, "settings": toml_dumps(controller_settings(scn, v))}),
    ]


def fmu_names(scn: Scenario) -> list[str]:
    """Every FMU the scenario needs."""
    names = {PLANT_FMU, FAULTS_FMU} | ({SENSORS_FMU} if scn.has_sensors else set())
    for v in scn.variants:
        names.update((v.observer, v.controller))
    return sorted(names)


def uses_excitation(scn: Scenario, spec: RunSpec) -> bool:
    """The run's controller adds the information-gated excitation (its settings'
    ``excitation.enabled``; MPC-RNN and NMPC only)."""
    settings_cls = CONTROLLERS[CONTROLLER_FMUS[spec.variant.controller]][1]
    exc = getattr(settings_cls.from_dict(controller_settings(scn, spec.variant)),
                  "excitation", None)
    return bool(exc is not None and exc.enabled)


def _has(names, ref: str) -> bool:
    var = ref.split(".", 1)[1]
    return any(n == var or n.startswith(var + ".") or n.startswith(var + "[") for n in names)


def loop_connections(scn: Scenario, spec: RunSpec, master_io: tuple[dict, dict]) -> list:
    """The expanded connections of a run: the scenario's, and with the default loop and
    a controller whose excitation is on, :data:`EXCITATION_CONNECTIONS` wherever the
    observer has the output and the controller the input (else the controller's inputs
    keep their defaults: Pw_diag 0, adapting false, i.e. no dither)."""
    outs, ins = master_io
    conns = []
    for src, dst, delayed in scn.connections:
        if scn.has_sensors and (src, dst, delayed) == DEFAULT_CONNECTIONS[0]:
            for s_src, s_dst, s_delayed in SENSOR_CONNECTIONS:   # plant.y -> sensors -> observer
                conns += expand_connection(s_src, s_dst, outs, ins, s_delayed)
            continue
        conns += expand_connection(src, dst, outs, ins, delayed)
    if scn.connections == DEFAULT_CONNECTIONS and has_aiding(scn):
        for src, dst, delayed in (SENSOR_AIDING_CONNECTIONS if scn.has_sensors
                                  else AIDING_CONNECTIONS):
            conns += expand_connection(src, dst, outs, ins, delayed)
    if scn.connections == DEFAULT_CONNECTIONS and uses_excitation(scn, spec):
        for src, dst, delayed in EXCITATION_CONNECTIONS:
            if _has(outs["observer"], src) and _has(ins["controller"], dst):
                conns += expand_connection(src, dst, outs, ins, delayed)
    return conns


def model_io(fmus: Mapping[str, Path], spec: RunSpec) -> tuple[dict, dict]:
    """unit -> output names, unit -> input names, from the model descriptions."""
    from ..fmi.host import cached_model_description as read_model_description
    outs, ins = {}, {}
    files = {"plant": fmus[PLANT_FMU], "faults": fmus[FAULTS_FMU],
             "observer": fmus[spec.variant.observer], "controller": fmus[spec.variant.controller]}
    if SENSORS_FMU in fmus:
        files["sensors"] = fmus[SENSORS_FMU]
    for unit, path in files.items():
        if not Path(path).is_file():
            raise ConfigError(f"unit '{unit}': FMU file '{path}' not found "
                              "(run 'auvftc build')")
        md = read_model_description(str(path))
        outs[unit] = [v.name for v in md.modelVariables if v.causality == "output"]
        ins[unit] = [v.name for v in md.modelVariables if v.causality == "input"]
    return outs, ins


def _reference_columns(scn: Scenario, spec: RunSpec, t: np.ndarray) -> dict:
    settings_cls = CONTROLLERS[CONTROLLER_FMUS[spec.variant.controller]][1]
    settings = settings_cls.from_dict(controller_settings(scn, spec.variant))
    ref = np.array([settings.reference(tk) for tk in t])
    return {"ref.x": ref[:, 0], "ref.y": ref[:, 1], "ref.psi": ref[:, 2]}


def gain_scale(plant: VehicleParams, model: VehicleParams) -> float | None:
    """k if the plant's M, D_lin and D_quad are all k times the model's (then the plant
    with effectiveness gamma is indistinguishable from the model with gamma / k), else
    None."""
    k = float(plant.M[0, 0] / model.M[0, 0])
    same = all(np.allclose(getattr(plant, n), k * getattr(model, n), rtol=1e-12, atol=0.0)
               for n in ("M", "D_lin", "D_quad"))
    return k if same else None


def _effective_gain_columns(scn: Scenario, spec: RunSpec, cols: Mapping) -> dict:
    """``ref.gamma_eff[i]`` = gamma_true_i / k for a plant that is the model scaled by
    k != 1 (uniform M, D mismatch; docs/controllers.md); none otherwise."""
    k = gain_scale(load_vehicle(plant_model(scn, spec)), load_vehicle(scn.model))
    if k is None or k == 1.0:
        return {}
    return {f"ref.gamma_eff[{i}]": np.asarray(cols[f"faults.gamma_true[{i}]"]) / k
            for i in (1, 2, 3)}


def run_fmu(scn: Scenario, spec: RunSpec, fmus: Mapping[str, Path],
            progress: Callable[[int], None] | None = None) -> dict[str, np.ndarray]:
    """One run through the fmpy master; columns ``unit.variable`` plus ``t``, ``ref.*``."""
    conns = loop_connections(scn, spec, model_io(fmus, spec))
    with Master(unit_specs(scn, spec, fmus), conns, scn.Ts, algorithm=scn.algorithm,
                loop_break="plant") as master:
        rec = master.run(scn.steps, progress)
    cols = {"t": rec["time"]["t"]}
    for unit, outputs in rec.items():
        if unit != "time":
            cols.update({f"{unit}.{name}": values for name, values in outputs.items()})
    cols.update(_reference_columns(scn, spec, cols["t"]))
    cols.update(_effective_gain_columns(scn, spec, cols))
    return cols


def run_in_process(scn: Scenario, spec: RunSpec) -> dict[str, np.ndarray]:
    """The same loop on the library objects in the Gauss–Seidel data flow of the master
    (plant y(t_k) -> observer with u(k-1) -> controller -> faults -> plant)."""
    if scn.algorithm != "gauss-seidel" or scn.connections != DEFAULT_CONNECTIONS:
        raise ConfigError("the in-process cross-check runs the standard Gauss-Seidel loop "
                          "only (no custom connections or Jacobi)")
    v = spec.variant
    plant_p, model_p = load_vehicle(plant_model(scn, spec)), load_vehicle(scn.model)
    cfg = {"x0": list(scn.x0), "seed": spec.seed, "drift_sigma": spec.drift,
           "drift_bound": scn.drift_bound}
    extra = {k: v_ for k, v_ in scn.plant.items()}
    plant = Plant(plant_p, PlantConfig.from_dict({**cfg, **plant_config_extra(extra)}))
    faults = loe_faults(spec.gamma, onset=scn.onset, ramp=scn.ramp)
    obs = make_observer(OBSERVER_FMUS[v.observer], model_p, observer_settings(scn, v))
    ctrl_cls, ctrl_settings = CONTROLLERS[CONTROLLER_FMUS[v.controller]]
    ctrl = ctrl_cls(model_p, ctrl_settings.from_dict(controller_settings(scn, v)))
    # the excitation's gate inputs, as the FMU loop connects them (loop_connections):
    # Pw_diag (zeros for KF/EKF) and the dual EKF's adapting flag
    has_exc = "excitation" in ctrl_settings.field_names()
    u = np.array(ctrl.settings.u0, dtype=float)
    rows: dict[str, list] = {}
    sensors = sensor_faults_of(scn, spec) if scn.has_sensors else None
    if sensors is not None:                 # the SensorFaults FMU's map (SPEC §12)
        sensor_state, meas_std = initial_state(spec.seed), meas_std_of(scn)
        aiding_state, aiding_std = initial_aiding_state(spec.seed), aiding_noise_of(scn)
    aiding = has_aiding(scn)

    def put(name, value):
        rows.setdefault(name, []).append(float(value))

    def put_aid(unit, aid):                 # the AUVPlant / SensorFaults aiding outputs
        for name, val in zip(("fix.x", "fix.y", "fix.t", "fix.valid", "heading2"), aid):
            put(f"{unit}.{name}", val)

    for k in range(scn.steps):
        t = k * scn.Ts
        put("t", t)
        for n, val in zip(("eta.x", "eta.y", "eta.psi", "nu.u", "nu.v", "nu.r"), plant.x):
            put(f"plant.{n}", val)
        for n, val in zip(STATE_NAMES, plant.y):
            put(f"plant.y.{n}", val)
        put("plant.d_c.x", plant.d_c[0])     # the information bound linearises with it
        put("plant.d_c.y", plant.d_c[1])
        y, aid = plant.y, plant.aid
        if aiding:
            put_aid("plant", aid)
            put("plant.heading2_bias", plant.aid_bias)
        if sensors is not None:
            y, f, active, sensor_state = apply_sensor_faults(y, t, sensors[:6], meas_std,
                                                             sensor_state)
            for n, yv, fv, av in zip(STATE_NAMES, y, f, active):
                put(f"sensors.y.{n}", yv)
                put(f"sensors.fault_signal.{n}", fv)
                put(f"sensors.active.{n}", av)
            if aiding:
                aid, f, active, aiding_state = apply_aiding_faults(
                    aid, t, sensors[6:], *aiding_std, aiding_state)
                put_aid("sensors", aid)
                for n, fv, av in zip(AIDING_CHANNELS, f, active):
                    put(f"sensors.fault_signal.{n}", fv)
                    put(f"sensors.active.{n}", av)
        est = obs.step(y, u, aid)
        if aiding:
            for i in range(2):
                put(f"observer.aiding_fault[{i + 1}]", est.aiding_fault[i])
                put(f"observer.aiding_detection_time[{i + 1}]", est.aiding_detection_time[i])
            put("observer.heading2_bias_hat", est.heading2_bias_hat)
        if sensors is not None:
            for i in range(6):
                put(f"observer.sensor_fault[{i + 1}]", est.sensor_fault[i])
                put(f"observer.sensor_bias_hat[{i + 1}]", est.sensor_bias_hat[i])
            put("observer.sensor_detection_time", est.sensor_detection_time)
        gate = ({"Pw_diag": est.Pw_diag, "adapting": bool(getattr(est, "adapting", False))}
                if ctrl.excitation is not None else {})
        out = ctrl.step(est.x_hat, est.gamma_hat, t, d_hat=(est.d_hat[0], est.d_hat[1], 0.0),
                        **gate)
        u = np.array(out.tau_cmd)
        applied = apply_faults(u, t, faults, plant_p.tau_min, plant_p.tau_max)
        for n, val in zip(STATE_NAMES, est.x_hat):
            put(f"observer.x_hat.{n}", val)
        for i, val in enumerate(est.gamma_hat, start=1):
            put(f"observer.gamma_hat[{i}]", val)
        put("observer.step_time", est.step_time)
        if OBSERVER_FMUS[v.observer] == "dual_ekf":   # the DualEKF FMU's extra outputs
            for i, val in enumerate(est.Pw_diag, start=1):
                put(f"observer.Pw_diag[{i}]", val)
            put("observer.adapting", est.adapting)
            put("observer.change_stat", est.change_stat)
            put("observer.drift_selected", est.drift_selected)
        for n, val in zip(INPUT_NAMES, u):
            put(f"controller.tau_cmd.{n}", val)
        put("controller.solve_time", out.solve_time)
        put("controller.fallback", out.fallback)
        if has_exc:
            lev = ctrl.excitation_level
            put("controller.excitation_level.psi", lev[0])
            put("controller.excitation_level.xy", lev[1])
        for n, val in zip(INPUT_NAMES, applied):
            put(f"faults.tau.{n}", val)
        for i, val in enumerate(effectiveness(t, faults), start=1):
            put(f"faults.gamma_true[{i}]", val)
        plant.step(applied, scn.Ts)
    cols = {k: np.array(v_) for k, v_ in rows.items()}
    cols.update(_reference_columns(scn, spec, cols["t"]))
    cols.update(_effective_gain_columns(scn, spec, cols))
    return cols


def plant_config_extra(extra: Mapping[str, object]) -> dict:
    """Scenario [plant] FMU parameters that the in-process PlantConfig understands."""
    out: dict = {}
    for key, value in extra.items():
        base, _, sub = key.partition(".")
        if sub:
            out.setdefault(base, {})[sub] = value
        else:
            out[key] = value
    order = {"meas_std": STATE_NAMES, "process_std": INPUT_NAMES, "drift0": ("x", "y"),
             "current": ("x", "y")}
    for key, names in order.items():
        if isinstance(out.get(key), dict):
            defaults = getattr(PlantConfig(), key)
            out[key] = [out[key].get(n, d) for n, d in zip(names, defaults)]
    return out



def run_one(scn: Scenario, spec: RunSpec, fmus: Mapping[str, Path] | None, mode: str
            ) -> tuple[dict[str, np.ndarray], float]:
    """One run in the given mode; returns (columns, wall time [s])."""
    if spec.point:                       # a [sweep] point: its own scenario
        from .sweep import scenario_for
        scn = scenario_for(scn, spec)
    t0 = time.perf_counter()
    cols = run_fmu(scn, spec, fmus) if mode == "fmu" else run_in_process(scn, spec)
    wall = time.perf_counter() - t0
    for name, values in cols.items():
        if not np.all(np.isfinite(values)):
            raise NumericalError(f"run {spec.group} seed {spec.seed}: column '{name}' "
                                 "has non-finite values")
    return cols, wall


def _observer_enables(scn: Scenario, spec: RunSpec, table: str) -> bool:
    """The run's observer's settings table ``table`` (a nested one) is enabled."""
    from ..observers import settings_for
    settings = settings_for(OBSERVER_FMUS[spec.variant.observer],
                            observer_settings(scn, spec.variant))
    return bool(getattr(getattr(settings, table, None), "enabled", False))


def sensor_fdi_enabled(scn: Scenario, spec: RunSpec) -> bool:
    """The run's observer runs the sensor FDI (SPEC §12: its settings' sensor_fdi)."""
    return _observer_enables(scn, spec, "sensor_fdi")


def observer_fuses_aiding(scn: Scenario, spec: RunSpec) -> bool:
    """The run's observer fuses the aiding sensors (its settings' aiding.enabled)."""
    return _observer_enables(scn, spec, "aiding")


def sensor_bound(scn: Scenario, spec: RunSpec, cols: Mapping[str, np.ndarray],
                 sse_final10: Mapping[str, float]) -> dict:
    """The information bound's metrics of a sensor-fault run (experiments.bound): the
    sensors the run's observer uses, every fault known."""
    from .bound import bound_metrics, sensor_model_of
    if spec.point:                       # a [sweep] point: its own scenario
        from .sweep import scenario_for
        scn = scenario_for(scn, spec)
    plant = PlantConfig.from_dict(plant_config_extra(scn.plant))
    sensors = sensor_model_of(cols, sensor_faults_of(scn, spec), scn.Ts, meas_std_of(scn),
                              plant, observer_fuses_aiding(scn, spec))
    return bound_metrics(cols, sensors, scn.Ts, plant_model(scn, spec), spec.drift, plant,
                         sse_final10)


def initial_input(scn: Scenario, spec: RunSpec) -> np.ndarray:
    """u(-1) of the run's controller [N, N, N·m], (3,): the reference for the control
    cost's first increment (SPEC §8)."""
    cls = CONTROLLERS[CONTROLLER_FMUS[spec.variant.controller]][1]
    return cls.from_dict(controller_settings(scn, spec.variant)).u0
