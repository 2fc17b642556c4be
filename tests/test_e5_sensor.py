"""scenarios/e5_sensor.toml end to end, shortened (SPEC §12): the schema of sensor-fault
cases, the loop through the SensorFaults FMU, detection and what the FTC buys."""

import dataclasses
import tomllib

import numpy as np
import pytest

from auvftc.errors import ConfigError
from auvftc.experiments.experiment import (fmu_names, observer_fuses_aiding, run_one,
                                           run_specs, sensor_fdi_enabled)
from auvftc.experiments.metrics import run_metrics
from auvftc.experiments.scenario import load_scenario, scenario_from_dict
from auvftc.paths import SCENARIOS_DIR

FTC = "AFT MPC-RNN + sensor FTC"
AIDED = "AFT MPC-RNN + sensor FTC + aiding"
NO_FTC = "MPC-RNN + EKF (no sensor FTC)"


@pytest.fixture(scope="module")
def scn():
    return load_scenario("e5_sensor")


def short(scn, T):
    return dataclasses.replace(scn, T=T)


def spec_of(scn, case, variant, seed=1, drift=0.0):
    return next(s for s in run_specs(scn) if s.case == case and s.variant.name == variant
                and s.seed == seed and s.drift == drift)


def test_the_scenario(scn):
    assert scn.has_sensors and scn.T == 200.0 and scn.runs == 20 and scn.drift == (0.0, 1.0)
    assert [v.name for v in scn.variants] == [NO_FTC, FTC, AIDED]
    assert set(scn.sensor_cases) == {"heading_bias", "x_freeze", "surge_drift",
                                     "yaw_rate_noise", "position_outliers", "fix_outliers",
                                     "fix_dropout", "gyro_drift"}
    assert scn.plant["aiding"] is True
    assert observer_fuses_aiding(scn, spec_of(scn, "healthy", AIDED))
    assert not observer_fuses_aiding(scn, spec_of(scn, "healthy", FTC))
    assert {"healthy", "actuator_G5"} < set(scn.cases)
    assert scn.sensor_cases["heading_bias"][2].magnitude == 0.1
    assert "SensorFaults" in fmu_names(scn)
    assert sensor_fdi_enabled(scn, spec_of(scn, "healthy", FTC))
    assert not sensor_fdi_enabled(scn, spec_of(scn, "healthy", NO_FTC))


@pytest.mark.parametrize("case, needle", [
    ({"sensors": {"heading": {"type": "bias"}}},
     "faults.cases.bad.sensors: unknown key 'heading'; allowed keys: psi, r, u, v, x, y"),
    ({"sensors": {"psi": {"type": "dropout"}}},
     "'faults.cases.bad.sensors.psi.type' must be one of none, bias, drift, freeze, noise, "
     "outlier; got 'dropout'"),
    ({"sensors": {"psi": {"type": "stuck"}}},
     "'faults.cases.bad.sensors.psi.type' must be one of none, bias, drift, freeze, noise, "
     "outlier; got 'stuck'"),
    ({"sensors": {"r": {"type": "noise", "magnitude": 0.5}}},
     "'faults.cases.bad.sensors.r.magnitude' must be in [1.0"),
    ({"gamma": [1.0, 1.0, 1.0], "actuators": {}},
     "faults.cases.bad: unknown key 'actuators'; allowed keys: gamma, sensors"),
    ({"gamma": [1.0, 2.0, 1.0]}, "'faults.cases.bad' entries must be in (0, 1]"),
])
def test_bad_sensor_cases_name_the_key(case, needle):
    data = tomllib.loads((SCENARIOS_DIR / "e5_sensor.toml").read_text())
    data["faults"]["cases"]["bad"] = case
    with pytest.raises(ConfigError) as exc:
        scenario_from_dict(data, SCENARIOS_DIR / "e5_sensor.toml")
    assert needle in str(exc.value), str(exc.value)


def test_a_scenario_without_sensor_faults_has_no_sensor_unit():
    scn = load_scenario("e4_2")
    assert not scn.has_sensors and "SensorFaults" not in fmu_names(scn)


def test_x_freeze_detected_isolated_and_tolerated(scn):
    """400 steps (80 s), the x sensor frozen from 60 s: the FTC variant flags x within
    5 s and keeps tracking; the EKF without it follows the frozen value."""
    s = short(scn, 80.0)
    metrics = {}
    for variant in (FTC, NO_FTC):
        spec = spec_of(s, "x_freeze", variant)
        cols, _ = run_one(s, spec, None, "in-process")
        metrics[variant] = run_metrics(cols, s.Ts, [4.0, 4.0, 0.0], s.onset,
                                       estimates_gamma=variant == FTC,
                                       sensor_fdi=variant == FTC)
    ftc, plain = metrics[FTC], metrics[NO_FTC]
    assert ftc["sensor_detection_delay_s"] is not None
    assert ftc["sensor_detection_delay_s"] <= 5.0
    assert ftc["sensor_isolation"] == 1.0 and ftc["sensor_false_alarms"] == 0
    assert ftc["change_false_detections"] == 0          # the actuator test stayed quiet
    assert plain["sensor_detection_delay_s"] is None and plain["sensor_isolation"] is None
    # estimation error of x: the frozen reading misleads only the filter without FTC
    assert ftc["mse_est"]["x"] * 5 < plain["mse_est"]["x"], (ftc["mse_est"], plain["mse_est"])


def test_fmu_loop_equals_the_in_process_loop(scn, fmu_path):
    """The five FMUs wired by the master (plant.y -> sensors -> observer.y) give the
    library loop's columns exactly (175 steps; the heading bias moved to 25 s, after the
    dual EKF's initial fast phase of 20 s, in which only the stuck test runs, and made
    5 sigma, 0.25 rad, so that it is flagged)."""
    data = tomllib.loads((SCENARIOS_DIR / "e5_sensor.toml").read_text())
    data["faults"]["cases"]["heading_bias"]["sensors"]["psi"].update(onset=25.0,
                                                                    magnitude=0.25)
    s = short(scenario_from_dict(data, SCENARIOS_DIR / "e5_sensor.toml"), 35.0)
    fmus = {n: fmu_path(n) for n in fmu_names(s)}
    spec = spec_of(s, "heading_bias", FTC)
    a, _ = run_one(s, spec, fmus, "fmu")
    b, _ = run_one(s, spec, None, "in-process")
    assert "sensors.y.psi" in a and "observer.sensor_fault[3]" in a
    for c in b:
        if not c.endswith(("step_time", "solve_time")):
            assert np.array_equal(np.asarray(a[c], float), np.asarray(b[c], float)), c
    assert np.allclose(a["sensors.fault_signal.psi"][125:], 0.25)
    assert a["observer.sensor_fault[3]"][-1] > 0.5


def test_the_suite_flows_through_the_fmus_as_in_process(fmu_path):
    """The aiding variant through the five FMUs (plant.fix -> sensors.fix_true ->
    sensors.fix -> observer.fix, heading2 likewise) gives the library loop's columns
    exactly: 35 s with fix outliers on half of the fixes from 25 s, so that some are
    rejected and the fix is flagged."""
    data = tomllib.loads((SCENARIOS_DIR / "e5_sensor.toml").read_text())
    for c in ("fix_x", "fix_y"):
        data["faults"]["cases"]["fix_outliers"]["sensors"][c].update(onset=25.0, rate=0.5)
    s = short(scenario_from_dict(data, SCENARIOS_DIR / "e5_sensor.toml"), 35.0)
    fmus = {n: fmu_path(n) for n in fmu_names(s)}
    spec = spec_of(s, "fix_outliers", AIDED)
    a, _ = run_one(s, spec, fmus, "fmu")
    b, _ = run_one(s, spec, None, "in-process")
    assert {"plant.fix.valid", "sensors.fix.x", "observer.aiding_fault[1]"} <= set(b)
    for c in b:
        if not c.endswith(("step_time", "solve_time")):
            assert np.array_equal(np.asarray(a[c], float), np.asarray(b[c], float)), c
    assert np.sum(a["plant.fix.valid"]) == 35          # one fix a second, 0.6 s late
    assert np.any(a["sensors.fault_signal.fix_x"][125:] != 0.0)
    assert a["observer.aiding_fault[1]"].max() > 0.5   # a rejected fix flags the fix
    assert abs(a["observer.x_hat.x"][-1] - a["plant.eta.x"][-1]) < 0.05   # not pulled off
