"""The fmpy master (auvftc.fmi.master): call order, connection checks, and a closed loop of
real FMUs that reproduces the in-process library loop exactly."""

import math
from collections import defaultdict

import numpy as np
import pytest

from auvftc.controllers import CONTROLLERS
from auvftc.fmi.master import Connection, Master, UnitSpec, expand_connection, step_order
from auvftc.errors import ConfigError
from auvftc.model.faults import apply_faults, loe_faults
from auvftc.observers import make_observer
from auvftc.model.plant import Plant, PlantConfig
from auvftc.model.vehicle import load_vehicle

LOOP = [("plant.y", "observer.y"), ("controller.tau_cmd", "observer.u", True),
        ("observer.x_hat", "controller.x_hat"), ("observer.gamma_hat", "controller.gamma_hat"),
        ("controller.tau_cmd", "faults.tau_cmd"), ("faults.tau", "plant.tau")]


def loop_units(fmu_path, seed=3):
    g = (0.25, 0.5, 0.75)
    fault_params = {}
    for i, gi in enumerate(g, start=1):
        fault_params.update({f"fault[{i}].type": "loe", f"fault[{i}].gamma": gi,
                             f"fault[{i}].onset": 4.0})
    return [UnitSpec("plant", fmu_path("AUVPlant"), {"seed": seed}),
            UnitSpec("faults", fmu_path("ActuatorFaults"), fault_params),
            UnitSpec("observer", fmu_path("DualEKF"), {}),
            UnitSpec("controller", fmu_path("MPCRNN"),
                     {"settings": 'preset = "E3.1"\nqp_backend = "osqp"'})]


def connections(master_outputs, master_inputs):
    conns = []
    for src, dst, *delayed in LOOP:
        conns += expand_connection(src, dst, master_outputs, master_inputs, bool(delayed))
    return conns


def io_tables(fmu_path):
    from fmpy import read_model_description
    outs, ins = {}, {}
    for name, fmu in (("plant", "AUVPlant"), ("faults", "ActuatorFaults"),
                      ("observer", "DualEKF"), ("controller", "MPCRNN")):
        md = read_model_description(str(fmu_path(fmu)))
        outs[name] = [v.name for v in md.modelVariables if v.causality == "output"]
        ins[name] = [v.name for v in md.modelVariables if v.causality == "input"]
    return outs, ins


def test_step_order_breaks_the_loop_at_the_plant(fmu_path):
    conns = connections(*io_tables(fmu_path))
    order = step_order(["plant", "faults", "observer", "controller"], conns, "plant")
    assert order == ["observer", "controller", "faults", "plant"]
    undelayed = [Connection(c.src_unit, c.src_var, c.dst_unit, c.dst_var) for c in conns]
    with pytest.raises(ConfigError, match="delayed"):
        step_order(["plant", "faults", "observer", "controller"], undelayed, "plant")


@pytest.mark.parametrize("src, dst, needle", [
    ("plant.y", "observer.z", "groups do not match"),
    ("plant.nothing", "observer.y", "not an output"),
    ("rover.y", "observer.y", "unknown source unit 'rover'"),
    ("plant.y.x", "observer.x_hat.x", "not an input"),
    ("plant", "observer.y", "unit.variable"),
])
def test_bad_connections_are_named(fmu_path, src, dst, needle):
    outs, ins = io_tables(fmu_path)
    with pytest.raises(ConfigError, match=needle):
        expand_connection(src, dst, outs, ins)


def test_master_rejects_bad_systems(fmu_path, tmp_path):
    outs, ins = io_tables(fmu_path)
    conns = connections(outs, ins)
    units = loop_units(fmu_path)
    with pytest.raises(ConfigError, match="not found"):
        Master([*units[:3], UnitSpec("controller", tmp_path / "missing.fmu")], conns, 0.2)
    bad = [*units[:3], UnitSpec("controller", fmu_path("MPCRNN"), {"horizon": 3})]
    with pytest.raises(ConfigError, match="unknown parameter"):
        Master(bad, conns, 0.2)
    twice = conns + [Connection("plant", "y.x", "controller", "x_hat.x")]
    with pytest.raises(ConfigError, match="connected twice"):
        Master(units, twice, 0.2)
    rejected = [*units[:3], UnitSpec("controller", fmu_path("MPCRNN"), {"N": -1})]
    with pytest.raises(ConfigError, match="rejected its parameters"):
        Master(rejected, conns, 0.2)


def in_process_loop(steps, seed=3):
    """The same closed loop on the library objects, in the Gauss-Seidel data flow."""
    p = load_vehicle()
    plant = Plant(p, PlantConfig(seed=seed))
    faults = loe_faults((0.25, 0.5, 0.75), onset=4.0)
    obs = make_observer("dual_ekf", p)
    cls, settings_cls = CONTROLLERS["mpc"]
    ctrl = cls(p, settings_cls.from_dict({"preset": "E3.1", "qp_backend": "osqp"}))
    u = np.array(ctrl.settings.u0)
    xs, us, gs = [], [], []
    for k in range(steps):
        t = k * 0.2
        xs.append(plant.x.copy())
        est = obs.step(plant.y, u)
        out = ctrl.step(est.x_hat, est.gamma_hat, t)
        u = out.tau_cmd
        plant.step(apply_faults(u, t, faults, p.tau_min, p.tau_max), 0.2)
        us.append(u.copy())
        gs.append(est.gamma_hat.copy())
    return np.array(xs), np.array(us), np.array(gs)


def test_master_reproduces_the_in_process_loop(fmu_path):
    steps = 60
    outs, ins = io_tables(fmu_path)
    with Master(loop_units(fmu_path), connections(outs, ins), 0.2) as master:
        rec = master.run(steps)
    x_ref, u_ref, g_ref = in_process_loop(steps)
    x = np.column_stack([rec["plant"][n] for n in
                         ("eta.x", "eta.y", "eta.psi", "nu.u", "nu.v", "nu.r")])
    u = np.column_stack([rec["controller"][f"tau_cmd.{n}"] for n in "XYN"])
    g = np.column_stack([rec["observer"][f"gamma_hat[{i}]"] for i in (1, 2, 3)])
    assert np.max(np.abs(x - x_ref)) <= 1e-12
    assert np.max(np.abs(u - u_ref)) <= 1e-12 * max(1.0, np.abs(u_ref).max())
    assert np.max(np.abs(g - g_ref)) <= 1e-12
    # heading to the setpoint (2.4, 2, pi/4): at t = 11.8 s the error is (-0.070, -0.061,
    # -0.014) (seeds 1-5: |x|, |y| <= 0.077, |psi| <= 0.018); a zero command leaves it
    # at (-2.4, -2.0, -0.58)
    assert np.isfinite(x).all()
    assert np.abs(x[-1, :2] - [2.4, 2.0]).max() < 0.25
    assert abs(x[-1, 2] - math.pi / 4) < 0.06


def test_jacobi_adds_one_step_of_delay_per_connection(fmu_path):
    outs, ins = io_tables(fmu_path)
    with Master(loop_units(fmu_path), connections(outs, ins), 0.2,
                algorithm="jacobi") as master:
        rec = master.run(5)
    # the controller's first command reaches the plant two steps later than in
    # Gauss-Seidel (controller -> faults -> plant), so the plant sees u0 = [4, 4, 0] for
    # its first steps
    u_plant = rec["faults"]["tau.X"]
    assert u_plant[0] == 0.0 and u_plant[1] == 4.0
    # ... and every force the fault block passes on is the controller's command of the
    # step before (before the onset at 4 s; in Gauss-Seidel it is the same step's)
    for n in "XYN":
        assert np.array_equal(rec["faults"][f"tau.{n}"][1:],
                              rec["controller"][f"tau_cmd.{n}"][:-1]), n
    assert math.isfinite(rec["plant"]["eta.x"][-1])


#: the fmi2 functions counted, at the level of fmpy's C function wrappers (the master's
#: fast paths call them with cached arrays; fmpy's own methods go through them too)
FMI_CALLS = ("fmi2SetReal", "fmi2SetInteger", "fmi2SetBoolean", "fmi2GetReal",
             "fmi2GetInteger", "fmi2GetBoolean", "fmi2DoStep")


def count_calls(master):
    """unit -> FMI function -> number of calls, counted from now on (a wrapper around
    each slave's fmpy function wrapper)."""
    counts = {name: defaultdict(int) for name in master.units}
    for name, inst in master.units.items():
        for fn in FMI_CALLS:
            orig = getattr(inst.slave, fn)

            def wrapped(*args, _orig=orig, _c=counts[name], _fn=fn, **kwargs):
                _c[_fn] += 1
                return _orig(*args, **kwargs)
            setattr(inst.slave, fn, wrapped)
    return counts


def test_master_reads_and_sets_each_type_once_per_unit_and_step(fmu_path):
    # the loop plus the dual EKF's Boolean 'adapting' into the controller (a Boolean
    # connection): per unit and step at most one call per FMI function and type
    outs, ins = io_tables(fmu_path)
    conns = connections(outs, ins) + expand_connection(
        "observer.adapting", "controller.adapting", outs, ins)
    steps = 25
    with Master(loop_units(fmu_path), conns, 0.2) as master:
        counts = count_calls(master)
        recs = []
        for _ in range(steps):
            recs.append(master.step())
            # the batched Integer / Boolean outputs are those read one by one
            for name, inst in master.units.items():
                names = master.outputs[name]
                if name != master.loop_break:
                    assert recs[-1][name] == [float(v) for v in inst.get(names)], name
            assert master.units["controller"].get(["adapting"]) == \
                master.units["observer"].get(["adapting"])
        per_step = {n: {fn: c / steps for fn, c in cs.items()} for n, cs in counts.items()}
        # inst.get() above reads one by one: count only the master's own calls
        for name in master.units:
            for fn in ("fmi2GetInteger", "fmi2GetBoolean", "fmi2GetReal"):
                per_step[name].pop(fn, None)
    expect = {"plant": {"fmi2SetReal": 1, "fmi2DoStep": 1},
              "faults": {"fmi2SetReal": 1, "fmi2DoStep": 1},
              "observer": {"fmi2SetReal": 1, "fmi2DoStep": 1},
              "controller": {"fmi2SetReal": 1, "fmi2SetBoolean": 1, "fmi2DoStep": 1}}
    assert per_step == expect


def test_master_batches_integer_and_boolean_reads(fmu_path):
    # one getReal, one getInteger, one getBoolean per unit and step (those with such
    # outputs): 4 x (doStep + getReal) + 4 setReal + observer and controller each
    # getInteger + getBoolean + the plant's getBoolean (fix.valid of its aiding sensors,
    # an output even when they are off) = 17 calls per step (29 when read one variable at
    # a time)
    outs, ins = io_tables(fmu_path)
    steps = 10
    with Master(loop_units(fmu_path), connections(outs, ins), 0.2) as master:
        counts = count_calls(master)
        for _ in range(steps):
            master.step()
    for name in ("observer", "controller"):
        assert counts[name]["fmi2GetInteger"] == counts[name]["fmi2GetBoolean"] == steps
    assert counts["plant"]["fmi2GetInteger"] == 0
    assert counts["plant"]["fmi2GetBoolean"] == steps
    assert counts["faults"]["fmi2GetInteger"] == counts["faults"]["fmi2GetBoolean"] == 0
    assert all(counts[n]["fmi2GetReal"] == steps for n in counts)
    assert sum(sum(c.values()) for c in counts.values()) == 17 * steps
