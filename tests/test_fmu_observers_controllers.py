"""Observer and controller FMUs alone through fmpy, on recorded input data: each must
reproduce its library object exactly, validate, and survive bad input."""

import math

import numpy as np
import pytest

from auvftc.controllers import CONTROLLERS
from auvftc.model.faults import apply_faults, loe_faults
from auvftc.fmi.host import DISCARD, ERROR, OK, FMUInstance
from auvftc.observers import make_observer, settings_for
from auvftc.model.plant import Plant, PlantConfig
from auvftc.model.vehicle import load_vehicle

STATES = ["x", "y", "psi", "u", "v", "r"]
INPUTS = ["X", "Y", "N"]
TS = 0.2


@pytest.fixture(scope="module")
def recorded():
    """Seeded plant data: a persistently exciting command, LOE G5 from t = 10 s."""
    p = load_vehicle()
    plant = Plant(p, PlantConfig(seed=4))
    faults = loe_faults((0.25, 0.5, 0.75), onset=10.0)
    ys, us = [], []
    u_prev = np.array([4.0, 4.0, 0.0])
    for k in range(150):
        t = k * TS
        ys.append(plant.y.copy())
        us.append(u_prev.copy())
        u = np.array([150 * math.sin(0.3 * t), 120 * math.cos(0.21 * t), 30 * math.sin(0.17 * t)])
        plant.step(apply_faults(u, t, faults, p.tau_min, p.tau_max), TS)
        u_prev = u
    return np.array(ys), np.array(us)


OBSERVERS = [("KalmanFilter", "kf", {}), ("ExtendedKalmanFilter", "ekf", {}),
             ("DualEKF", "dual_ekf", {}),
             ("DualEKF", "dual_ekf", {"derivative": "static", "lambda_w": 0.99})]


@pytest.mark.parametrize("fmu_name, kind, params", OBSERVERS)
def test_observer_fmu_reproduces_library_on_recorded_data(fmu_path, recorded, fmu_name, kind,
                                                          params):
    ys, us = recorded
    obs = make_observer(kind, load_vehicle(), settings_for(kind, params or None))
    fmu = FMUInstance(fmu_path(fmu_name), "obs")
    try:
        assert fmu.initialize(params) == OK and not fmu.messages()
        names = [f"x_hat.{s}" for s in STATES] + [f"gamma_hat[{i}]" for i in (1, 2, 3)]
        for k, (y, u) in enumerate(zip(ys, us)):
            fmu.set({**{f"y.{s}": v for s, v in zip(STATES, y)},
                     **{f"u.{n}": v for n, v in zip(INPUTS, u)}})
            assert fmu.do_step(TS, k * TS) == OK
            out = obs.step(y, u)
            got = fmu.get(names)
            assert got == [*out.x_hat.tolist(), *out.gamma_hat.tolist()], k
        if kind == "dual_ekf":
            g = fmu.get([f"gamma_hat[{i}]" for i in (1, 2, 3)])
            assert g != [1.0, 1.0, 1.0]   # it did estimate something after the onset
    finally:
        fmu.terminate()


def test_observer_fmu_bad_inputs_and_parameters(fmu_path):
    fmu = FMUInstance(fmu_path("DualEKF"), "bad")
    try:
        fmu.initialize({})
        fmu.set({"y.psi": math.nan})
        assert fmu.do_step(TS, 0.0) in (DISCARD, ERROR)
        assert any("y.psi" in m for m in fmu.messages())
        assert all(math.isfinite(v) for v in fmu.get(["x_hat.psi", "gamma_hat[1]"]))
        fmu.set({"y.psi": 0.2})
        assert fmu.do_step(TS, 0.0) == OK
        assert fmu.do_step(0.1, 0.2) == OK       # any step: own sample clock (SPEC §10)
        assert fmu.get(["sample_count"]) == [2]
    finally:
        fmu.terminate()
    for params, needle in [({"derivative": "sideways"}, "derivative"),
                           ({"lambda_w": 1.5}, "lambda_w"),
                           ({"R[2]": -1.0}, "R"),
                           ({"model": "missing_vehicle"}, "model"),
                           ({"settings": "lambda_w = [oops"}, "settings")]:
        fmu = FMUInstance(fmu_path("DualEKF"), "badp")
        try:
            fmu.initialize(params)
            assert any(needle in m for m in fmu.messages()), (params, fmu.messages())
            assert fmu.do_step(TS, 0.0) in (DISCARD, ERROR)
        finally:
            fmu.terminate()


def recorded_estimates(steps=60):
    """x_hat from a healthy closed loop of the library MPC with true-state feedback."""
    p = load_vehicle()
    ctrl = CONTROLLERS["mpc"][0](p, CONTROLLERS["mpc"][1].from_dict(
        {"preset": "E3.1", "qp_backend": "osqp"}))
    plant = Plant(p, PlantConfig(meas_noise=False))
    xs = []
    for k in range(steps):
        xs.append(plant.x.copy())
        plant.step(ctrl.step(plant.x, np.ones(3), k * TS).tau_cmd, TS)
    return np.array(xs)


CONTROLLER_CASES = [
    ("MPCRNN", "mpc", {"preset": "E3.1", "qp_backend": "rnn"}),
    ("MPCRNN", "mpc", {"preset": "E3.1", "qp_backend": "osqp"}),
    ("NMPC", "nmpc", {"preset": "E3.1"}),
    ("LinearMPC", "lmpc", {"preset": "E3.1"}),
]


@pytest.mark.parametrize("fmu_name, kind, table", CONTROLLER_CASES)
def test_controller_fmu_reproduces_library_on_recorded_estimates(fmu_path, fmu_name, kind,
                                                                 table):
    xs = recorded_estimates()
    cls, settings_cls = CONTROLLERS[kind]
    ctrl = cls(load_vehicle(), settings_cls.from_dict(table))
    gamma = np.array([0.5, 1.0, 0.75])
    fmu = FMUInstance(fmu_path(fmu_name), "ctrl")
    try:
        text = "\n".join(f"{k} = {v!r}" if not isinstance(v, str) else f'{k} = "{v}"'
                         for k, v in table.items())
        assert fmu.initialize({"settings": text}) == OK and not fmu.messages()
        for k, x in enumerate(xs):
            fmu.set({**{f"x_hat.{s}": v for s, v in zip(STATES, x)},
                     **{f"gamma_hat[{i + 1}]": g for i, g in enumerate(gamma)}})
            assert fmu.do_step(TS, k * TS) == OK
            out = ctrl.step(x, gamma, k * TS)
            assert fmu.get([f"tau_cmd.{n}" for n in INPUTS]) == out.tau_cmd.tolist(), k
            assert fmu.get(["qp_iterations", "fallback"]) == [out.iterations, out.fallback]
    finally:
        fmu.terminate()


def test_controller_fmu_parameters_and_bad_input(fmu_path):
    fmu = FMUInstance(fmu_path("MPCRNN"), "c")
    try:
        params = {"N": 9, "Nu": 1, "reference.kind": "setpoint", "reference.point[1]": 2.4,
                  "reference.point[2]": 2.0, "reference.point[3]": math.pi / 4}
        assert fmu.initialize(params) == OK and not fmu.messages()
        fmu.set({"x_hat.psi": math.pi / 15})
        assert fmu.do_step(TS, 0.0) == OK
        tau = fmu.get(["tau_cmd.X", "tau_cmd.Y"])
        assert tau[0] > 4 and tau[1] > 4          # pushes towards the setpoint (2.4, 2)
        cls, settings_cls = CONTROLLERS["mpc"]    # ... exactly as the library controller
        ctrl = cls(load_vehicle(), settings_cls.from_dict({"N": 9, "Nu": 1, "reference": {
            "kind": "setpoint", "point": [2.4, 2.0, math.pi / 4]}}))
        x0 = np.array([0.0, 0.0, math.pi / 15, 0.0, 0.0, 0.0])
        assert tau == ctrl.step(x0, np.ones(3), 0.0).tau_cmd[:2].tolist()
        fmu.set({"gamma_hat[2]": math.inf})
        assert fmu.do_step(TS, 0.2) in (DISCARD, ERROR)
        assert any("gamma_hat[2]" in m for m in fmu.messages())
        assert fmu.get(["tau_cmd.X", "tau_cmd.Y"]) == tau
    finally:
        fmu.terminate()
    for params, needle in [({"qp_backend": "quadprog"}, "qp_backend"),
                           ({"reference.kind": "spiral"}, "reference.kind"),
                           ({"reference.kind": "waypoints", "reference.waypoints": "0 1 2"},
                            "reference.waypoints"),
                           ({"N": 0}, "N")]:
        fmu = FMUInstance(fmu_path("MPCRNN"), "cp")
        try:
            fmu.initialize(params)
            assert any(needle in m for m in fmu.messages()), (params, fmu.messages())
            assert fmu.do_step(TS, 0.0) in (DISCARD, ERROR)
            assert all(math.isfinite(v) for v in fmu.get(["tau_cmd.X", "tau_cmd.N"]))
        finally:
            fmu.terminate()


def test_waypoint_reference_parameter(fmu_path):
    fmu = FMUInstance(fmu_path("MPCRNN"), "w")
    try:
        params = {"preset" if False else "N": 9, "Nu": 1, "reference.kind": "waypoints",
                  "reference.waypoints": "0 0 0 0; 10 5 0 0; 20 5 5 1.57"}
        assert fmu.initialize(params) == OK and not fmu.messages()
        fmu.set({"x_hat.x": 0.0})
        assert fmu.do_step(TS, 0.0) == OK
        assert fmu.get(["tau_cmd.X"])[0] > 4
        # the same command as the library controller with these waypoints as its reference
        cls, settings_cls = CONTROLLERS["mpc"]
        ctrl = cls(load_vehicle(), settings_cls.from_dict({"N": 9, "Nu": 1, "reference": {
            "kind": "waypoints", "times": [0, 10, 20],
            "points": [[0, 0, 0], [5, 0, 0], [5, 5, 1.57]]}}))
        out = ctrl.step(np.zeros(6), np.ones(3), 0.0)
        assert fmu.get([f"tau_cmd.{n}" for n in INPUTS]) == out.tau_cmd.tolist()
    finally:
        fmu.terminate()
