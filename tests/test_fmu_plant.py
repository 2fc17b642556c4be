"""The AUVPlant FMU, built by pythonfmu and driven through fmpy's FMI 2.0 API."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from auvftc.fmi.host import ERROR, OK, FMUInstance
from auvftc.model.vehicle import load_vehicle

TRUE = ["eta.x", "eta.y", "eta.psi", "nu.u", "nu.v", "nu.r"]
MEAS = ["y.x", "y.y", "y.psi", "y.u", "y.v", "y.r"]
TAU = ["tau.X", "tau.Y", "tau.N"]


def spec_f(p, x, tau):
    """SPEC §1 written out in matrix form, independently of auvftc.model.dynamics."""
    psi, nu = x[2], x[3:]
    J = np.array([[math.cos(psi), -math.sin(psi), 0], [math.sin(psi), math.cos(psi), 0],
                  [0, 0, 1]])
    m11, m22, m23 = p.M[0, 0], p.M[1, 1], p.M[1, 2]
    u, v, r = nu
    C = np.array([[0, 0, -m22 * v - m23 * r], [0, 0, m11 * u], [m22 * v + m23 * r, -m11 * u, 0]])
    D = p.D_lin + np.diag(p.D_quad * np.abs(nu))
    return np.concatenate([J @ nu, np.linalg.solve(p.M, tau - C @ nu - D @ nu)])


def inputs(k, p=None):
    """A rich input sequence, scaled to the vehicle's inertia so that both model sets see
    manoeuvres of similar speed (about 1 m/s, 0.5 rad/s): the thesis_text vehicle is
    ~8x lighter and would otherwise spin at 40 rad/s."""
    scale = np.ones(3) if p is None else np.diag(p.M) / np.array([200.0, 250.0, 80.0])
    return list(scale * [200 * math.sin(0.11 * k), 150 * math.cos(0.07 * k),
                         40 * math.sin(0.05 * k + 1)])


@pytest.fixture
def plant(fmu_path):
    instances = []

    def make(params=None, name="plant"):
        inst = FMUInstance(fmu_path("AUVPlant"), name)
        inst.status = inst.initialize(params or {})
        instances.append(inst)
        return inst
    yield make
    for inst in instances:
        inst.terminate()


@pytest.mark.parametrize("model", ["thesis_code", "thesis_text"])
def test_true_state_matches_solve_ivp(plant, model):
    p = load_vehicle(model)
    fmu = plant({"model": model, "meas_noise": False, "drift_sigma": 0.0})
    x = np.array(fmu.get(TRUE))
    x_ref = x.copy()
    worst = 0.0
    for k in range(100):
        tau = inputs(k, p)
        fmu.set(dict(zip(TAU, tau)))
        assert fmu.do_step(0.2, k * 0.2) == OK
        x_ref = solve_ivp(lambda t, z: spec_f(p, z, np.array(tau)), (0, 0.2), x_ref,
                          method="DOP853", rtol=1e-10, atol=1e-12).y[:, -1]
        x = np.array(fmu.get(TRUE))
        worst = max(worst, np.max(np.abs(x - x_ref)))
        assert np.array_equal(np.array(fmu.get(MEAS)), x)  # noise off: y = x
    assert worst <= 1e-6, worst


def test_two_instances_are_independent(plant):
    a = plant({"meas_noise": False}, "a")
    b = plant({"meas_noise": False, "model": "thesis_text", "x0.x": 3.0}, "b")
    assert a.get(["eta.x"]) == [0.0] and b.get(["eta.x"]) == [3.0]
    for k in range(10):
        a.set(dict(zip(TAU, [100.0, 0.0, 0.0])))
        b.set(dict(zip(TAU, [-10.0, 0.0, 0.0])))
        assert a.do_step(0.2, 0.2 * k) == OK and b.do_step(0.2, 0.2 * k) == OK
    ua, ub = a.get(["nu.u"])[0], b.get(["nu.u"])[0]
    assert ua > 0 > ub
    # a third instance with a's parameters reproduces a exactly
    c = plant({"meas_noise": False}, "c")
    for k in range(10):
        c.set(dict(zip(TAU, [100.0, 0.0, 0.0])))
        c.do_step(0.2, 0.2 * k)
    assert c.get(TRUE) == a.get(TRUE)


def test_reset_returns_to_initial_state_and_same_seed_same_noise(plant):
    a = plant({"seed": 11, "drift_sigma": 1.0}, "a")
    y0 = a.get(MEAS)
    trace = []
    for k in range(20):
        a.set(dict(zip(TAU, inputs(k))))
        a.do_step(0.2, 0.2 * k)
        trace.append(a.get(MEAS + ["d_c.x"]))
    assert a.reset() == OK
    assert a.initialize({"seed": 11, "drift_sigma": 1.0}) == OK
    assert a.get(MEAS) == y0
    again = []
    for k in range(20):
        a.set(dict(zip(TAU, inputs(k))))
        a.do_step(0.2, 0.2 * k)
        again.append(a.get(MEAS + ["d_c.x"]))
    assert again == trace
    b = plant({"seed": 11, "drift_sigma": 1.0}, "b")
    assert b.get(MEAS) == y0
    other = plant({"seed": 12, "drift_sigma": 1.0}, "other")
    assert other.get(MEAS) != y0


@pytest.mark.parametrize("value", [math.nan, math.inf, -math.inf])
def test_non_finite_tau_is_refused_and_named(plant, value):
    fmu = plant({"meas_noise": False})
    fmu.set(dict(zip(TAU, [50.0, 0.0, 0.0])))
    assert fmu.do_step(0.2, 0.0) == OK
    before = fmu.get(TRUE + MEAS)
    fmu.set({"tau.Y": value})
    assert fmu.do_step(0.2, 0.2) == ERROR
    assert any("tau.Y" in m for m in fmu.messages())
    after = fmu.get(TRUE + MEAS)
    assert after == before and all(math.isfinite(v) for v in after)
    # a good value again: the unit goes on
    fmu.set({"tau.Y": 0.0})
    assert fmu.do_step(0.2, 0.2) == OK


@pytest.mark.parametrize("params, needle", [
    ({"inline_model": True, "vehicle.M[1,1]": -200.0}, "vehicle.M[1,1]"),
    ({"inline_model": True, "vehicle.M[2,3]": 300.0}, "positive definite"),
    ({"model": "no_such_model"}, "model"),
    ({"model": "/nonexistent/dir/vehicle.toml"}, "model"),
    ({"integrator": "magic"}, "integrator"),
    ({"meas_std.x": -1.0}, "meas_std"),
    ({"x0.psi": math.nan}, "x0"),
])
def test_bad_parameters_refuse_steps_with_message(plant, params, needle):
    fmu = plant(params)
    errors = fmu.messages()
    assert errors and any(needle in m for m in errors), errors
    fmu.set(dict(zip(TAU, [1.0, 1.0, 1.0])))
    assert fmu.do_step(0.2, 0.0) == ERROR
    assert all(math.isfinite(v) for v in fmu.get(TRUE + MEAS))


def test_inline_model_is_used(plant):
    heavy = plant({"inline_model": True, "vehicle.M[1,1]": 2000.0, "meas_noise": False}, "h")
    light = plant({"meas_noise": False}, "l")
    for fmu in (heavy, light):
        fmu.set(dict(zip(TAU, [100.0, 0.0, 0.0])))
        fmu.do_step(0.2, 0.0)
    assert 0 < heavy.get(["nu.u"])[0] < light.get(["nu.u"])[0] / 5


def test_units_descriptions_and_no_feedthrough(fmu_path):
    from fmpy import read_model_description
    md = read_model_description(str(fmu_path("AUVPlant")))
    by_name = {v.name: v for v in md.modelVariables}
    assert {u.name for u in md.unitDefinitions} >= {"m", "rad", "m/s", "rad/s", "N", "N.m"}
    for v in md.modelVariables:
        assert v.description, v.name
        if v.type == "Real":
            assert v.unit, v.name
    assert by_name["eta.psi"].unit == "rad" and by_name["tau.N"].unit == "N.m"
    for out in md.outputs:
        assert out.dependencies == [], out.variable.name


def test_huge_step_is_refused_quickly_naming_max_substeps(plant):
    """Bounded work (SPEC §10): h = 1e9 s would need 1e11 RK4 steps; refused at once."""
    import time
    from auvftc.model.plant import MAX_SUBSTEPS
    fmu = plant({"meas_noise": False})
    fmu.set(dict(zip(TAU, [50.0, 0.0, 0.0])))
    before = fmu.get(TRUE + MEAS)
    started = time.perf_counter()
    status = fmu.do_step(1e9, 0.0)
    elapsed = time.perf_counter() - started
    assert status == ERROR and elapsed < 1.0, (status, elapsed)   # fmi2Error, not Discard
    assert any("max_substeps" in m and str(MAX_SUBSTEPS) in m for m in fmu.messages())
    assert fmu.get(TRUE + MEAS) == before
    assert fmu.do_step(0.2, 0.0) == OK                    # the plant goes on


def test_max_substeps_parameter_of_the_plant(plant):
    fmu = plant({"max_substeps": 20}, "rk4")              # 20 RK4 steps of 0.01 s
    assert fmu.status == OK and fmu.get(["max_substeps"]) == [20]
    assert fmu.do_step(0.2, 0.0) == OK
    assert fmu.do_step(0.25, 0.2) == ERROR                # 25 steps > 20
    assert any("'max_substeps' = 20" in m for m in fmu.messages())
    # solve_ivp: its DOP853 steps are counted; a long step needing more is refused
    ivp = plant({"integrator": "solve_ivp", "max_substeps": 3}, "ivp")
    ivp.set(dict(zip(TAU, inputs(0))))
    assert ivp.do_step(100.0, 0.0) == ERROR
    assert any("solve_ivp" in m and "'max_substeps' = 3" in m for m in ivp.messages())
    assert all(math.isfinite(v) for v in ivp.get(TRUE + MEAS))
    for bad in (0, -1):
        fmu = plant({"max_substeps": bad}, f"bad{-bad}")
        assert any("max_substeps" in m for m in fmu.messages()), bad
        assert fmu.do_step(0.2, 0.0) == ERROR


def test_solve_ivp_step_that_does_not_advance_is_refused(plant):
    """With tau = 1e300 scipy's step size underflows and solve_ivp hands back its start
    value as if it had advanced: a plant step that does not reach t + h is never OK."""
    fmu = plant({"integrator": "solve_ivp", "meas_noise": False})
    fmu.set(dict(zip(TAU, [50.0, 0.0, 0.0])))
    assert fmu.do_step(0.2, 0.0) == OK
    before = fmu.get(TRUE + MEAS)
    fmu.set({"tau.X": 1e300})
    assert fmu.do_step(0.2, 0.2) == ERROR
    assert any("did not advance" in m and "solve_ivp" in m for m in fmu.messages())
    after = fmu.get(TRUE + MEAS)
    assert after == before and all(math.isfinite(v) for v in after)
    fmu.set({"tau.X": 50.0})
    assert fmu.do_step(0.2, 0.2) == OK and fmu.get(["eta.x"])[0] > before[0]


def test_plant_solve_ivp_steps_as_scipy_solve_ivp(plant):
    """Stepping DOP853 ourselves (to count its steps) gives solve_ivp's result exactly."""
    from auvftc.model.dynamics import f_current
    p = load_vehicle()
    fmu = plant({"integrator": "solve_ivp", "meas_noise": False})
    x_ref = np.array(fmu.get(TRUE))
    for k in range(20):
        tau = inputs(k, p)
        fmu.set(dict(zip(TAU, tau)))
        assert fmu.do_step(0.2, k * 0.2) == OK
        x_ref = solve_ivp(lambda _t, z: f_current(p, z, np.array(tau), None, np.zeros(3),
                                                  np.zeros(3), None),
                          (0.0, 0.2), x_ref, method="DOP853", rtol=1e-10, atol=1e-12).y[:, -1]
        assert fmu.get(TRUE) == x_ref.tolist(), k
