"""FMI conformance suite over every FMU (SPEC §10): each check is one test
parametrized by FMU, so the pytest report is the conformance matrix of docs/interop.md.

Checks: fmpy validation; model description (units declared, descriptions, no direct
feedthrough, capability flags); two instances in one process; reset; FMU state round trip
(in memory and serialised); every SPEC §10 bad-input case (NaN, +inf and -inf on every
input, out-of-range and inconsistent parameters, missing files, bad step sizes), each
answered with fmi2Error (never fmi2Discard, on which fmpy retries the step for ever), a
message naming the variable and no NaN output;
and ``fmpy.simulate_fmu`` on the FMU alone.
"""

import math

import numpy as np
import pytest

from auvftc.fmi.build import fmu_scripts, validate
from auvftc.fmi.host import ERROR, OK, FMUInstance

NAMES = [s.stem for s in fmu_scripts()]
TS = 0.2
DISCRETE = {"KalmanFilter", "ExtendedKalmanFilter", "DualEKF", "MPCRNN", "NMPC", "LinearMPC"}
TIMING = ("solve_time", "step_time")

#: SPEC §10 bad parameters per FMU: (parameters, text the error message must contain)
BAD_PARAMETERS = {
    "AUVPlant": [
        ({"model": "/nonexistent/vehicle.toml"}, "model"),                 # missing file
        ({"inline_model": True, "vehicle.M[1,1]": -200.0}, "vehicle.M[1,1]"),  # range
        ({"inline_model": True, "vehicle.M[2,3]": 300.0}, "positive definite"),  # inconsistent
        ({"integrator": "euler"}, "integrator"),
        ({"meas_std.y": -1.0}, "meas_std"),
    ],
    "ActuatorFaults": [
        ({"fault[1].type": "loe", "fault[1].gamma": 1.7}, "fault[1]"),       # range
        ({"fault[2].type": "melted"}, "fault[2].type"),
        ({"tau_min.X": 500.0}, "tau_min"),                                # inconsistent
        ({"fault[3].onset": -1.0}, "onset"),
    ],
    "SensorFaults": [
        ({"fault.psi.type": "stuck"}, "fault.psi.type"),
        ({"fault.r.type": "noise", "fault.r.magnitude": 0.5}, "fault.r.magnitude"),  # range
        ({"fault.x.type": "outlier", "fault.x.rate": 1.5}, "fault.x.rate"),
        ({"fault.u.onset": -1.0}, "onset"),
        ({"meas_std.v": -0.1}, "meas_std.v"),
    ],
    "KalmanFilter": [
        ({"model": "no_such_vehicle"}, "model"),
        ({"Ts": -0.2}, "Ts"),
        ({"settings": "Q = [oops"}, "settings"),
        ({"R[3]": -1.0}, "R"),
    ],
    "ExtendedKalmanFilter": [
        ({"model": "/nonexistent/vehicle.toml"}, "model"),
        ({"Ts": 0.0}, "Ts"),
        ({"P0[1]": -1.0}, "P0"),
    ],
    "DualEKF": [
        ({"model": "no_such_vehicle"}, "model"),
        ({"lambda_w": 1.5}, "lambda_w"),
        ({"derivative": "sideways"}, "derivative"),
        ({"gamma_min": 0.9, "gamma_max": 0.5}, "gamma_m"),                  # inconsistent
    ],
    "MPCRNN": [
        ({"model": "no_such_vehicle"}, "model"),
        ({"N": 0}, "N"),
        ({"N": 5, "Nu": 8}, "Nu"),                                           # inconsistent
        ({"qp_backend": "quadprog"}, "qp_backend"),
        ({"reference.kind": "waypoints", "reference.waypoints": "0 1 2"}, "reference.waypoints"),
    ],
    "NMPC": [
        ({"model": "/nonexistent/vehicle.toml"}, "model"),
        ({"Nu": 0}, "Nu"),
        ({"jacobian": "guess"}, "jacobian"),
    ],
    "LinearMPC": [
        ({"model": "no_such_vehicle"}, "model"),
        ({"N": -3}, "N"),
        ({"reference.kind": "spiral"}, "reference.kind"),
    ],
}


@pytest.fixture
def instance(fmu_path):
    made = []

    def make(name, params=None, check=True):
        inst = FMUInstance(fmu_path(name), f"{name}_{len(made)}")
        made.append(inst)
        status = inst.initialize(params or {})
        if check:
            assert status == OK and not inst.messages(), inst.messages()
        return inst
    yield make
    for inst in made:
        inst.terminate()


def io(inst):
    md = inst.model_description
    # Real inputs (the controllers' Boolean input 'adapting' keeps its default)
    ins = [v.name for v in md.modelVariables if v.causality == "input" and v.type == "Real"]
    outs = [v.name for v in md.modelVariables if v.causality == "output"
            and not v.name.endswith(TIMING)]
    return ins, outs


def stimulus(names, k, offset=0.0):
    """Finite, unit-appropriate inputs for step k."""
    out = {}
    for i, n in enumerate(names):
        if n.startswith(("tau", "u.")):
            out[n] = 60.0 * math.sin(0.3 * k + i + offset)
        elif n.startswith("gamma"):
            out[n] = 0.9 + 0.1 * math.cos(0.2 * k + i + offset)
        elif n.startswith("Pw_diag"):              # variances of gamma_hat: >= 0
            out[n] = 1e-4 * (1.0 + math.sin(0.2 * k + i + offset))
        else:
            out[n] = 0.4 * math.sin(0.1 * k + i + offset)
    return out


def drive(inst, k0, k1, offset=0.0):
    ins, outs = io(inst)
    rows = []
    for k in range(k0, k1):
        inst.set(stimulus(ins, k, offset))
        assert inst.do_step(TS, k * TS) == OK, inst.messages()
        rows.append(inst.get(outs))
    return rows


@pytest.mark.parametrize("name", NAMES)
def test_fmpy_validation(fmu_path, name):
    assert validate(fmu_path(name)) == []


@pytest.mark.parametrize("name", NAMES)
def test_model_description_units_and_capabilities(fmu_path, name):
    from fmpy import read_model_description
    md = read_model_description(str(fmu_path(name)))
    units = {u.name for u in md.unitDefinitions}
    for v in md.modelVariables:
        assert v.description, v.name
        if v.type == "Real":
            assert v.unit and v.unit in units, v.name
    for out in md.outputs:
        assert out.dependencies == [], out.variable.name           # no direct feedthrough
    cs = md.coSimulation
    assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate
    assert not cs.canBeInstantiatedOnlyOncePerProcess
    assert md.fmiVersion == "2.0"


@pytest.mark.parametrize("name", NAMES)
def test_two_instances_in_one_process(instance, name):
    a, b, c = instance(name), instance(name), instance(name)
    ins, outs = io(a)
    ra, rb, rc = [], [], []
    for k in range(8):                                    # interleaved calls
        a.set(stimulus(ins, k))
        c.set(stimulus(ins, k, offset=1.0))
        b.set(stimulus(ins, k))
        for inst, rec in ((a, ra), (c, rc), (b, rb)):
            assert inst.do_step(TS, k * TS) == OK
            rec.append(inst.get(outs))
    assert ra == rb                                       # same inputs, same outputs
    assert ra != rc                                       # c's own inputs, own outputs


@pytest.mark.parametrize("name", NAMES)
def test_reset(instance, name):
    inst = instance(name)
    first = drive(inst, 0, 8)
    assert inst.reset() == OK
    assert inst.initialize({}) == OK
    assert drive(inst, 0, 8) == first


@pytest.mark.parametrize("name", NAMES)
def test_state_round_trip(instance, name):
    inst = instance(name)
    drive(inst, 0, 4)
    state = inst.slave.getFMUstate()
    first = drive(inst, 4, 12)
    inst.slave.setFMUstate(state)
    assert drive(inst, 4, 12) == first
    blob = inst.slave.serializeFMUstate(state)
    inst.slave.freeFMUstate(state)
    restored = inst.slave.deSerializeFMUstate(blob)
    inst.slave.setFMUstate(restored)
    inst.slave.freeFMUstate(restored)
    assert drive(inst, 4, 12) == first
    assert not inst.messages()


@pytest.mark.parametrize("name", NAMES)
def test_non_finite_inputs_are_refused_and_named(instance, name):
    inst = instance(name)
    ins, outs = io(inst)
    drive(inst, 0, 2)
    k = 2
    for var in ins:
        for bad in (math.nan, math.inf, -math.inf):
            before = inst.get(outs)
            n_msgs = len(inst.messages())
            inst.set({var: bad})
            assert inst.do_step(TS, k * TS) == ERROR, (var, bad)
            new = inst.messages()[n_msgs:]
            assert any(var in m for m in new), (var, new)
            after = inst.get(outs)
            assert after == before and all(math.isfinite(float(v)) for v in after)
            inst.set(stimulus(ins, k))                   # a good value: the unit goes on
            assert inst.do_step(TS, k * TS) == OK
            k += 1


@pytest.mark.parametrize("name", NAMES)
def test_bad_parameters_are_refused_and_named(instance, name):
    cases = BAD_PARAMETERS[name]
    assert len(cases) >= 3
    for params, needle in cases:
        inst = instance(name, params, check=False)
        errors = inst.messages()
        assert errors and any(needle in m for m in errors), (params, errors)
        ins, outs = io(inst)
        inst.set(stimulus(ins, 0))
        assert inst.do_step(TS, 0.0) == ERROR, params
        assert all(math.isfinite(float(v)) for v in inst.get(outs)), params


@pytest.mark.parametrize("name", NAMES)
def test_bad_step_sizes_are_refused(instance, name):
    inst = instance(name)
    ins, outs = io(inst)
    inst.set(stimulus(ins, 0))
    bad_steps = [0.0, -TS, math.nan, math.inf]   # any positive finite h is a valid step
    for h in bad_steps:
        before = inst.get(outs)
        assert inst.do_step(h, 0.0) == ERROR, h
        assert inst.get(outs) == before
    assert any("step" in m for m in inst.messages())
    assert inst.do_step(TS, 0.0) == OK


@pytest.mark.parametrize("name", NAMES)
def test_fmpy_simulate_fmu_alone(fmu_path, instance, name):
    from fmpy import simulate_fmu
    result = simulate_fmu(str(fmu_path(name)), stop_time=4.0, step_size=TS,
                          output_interval=TS)
    assert len(result) == round(4.0 / TS) + 1
    for field in result.dtype.names:
        assert np.isfinite(result[field].astype(float)).all(), field
    # the same outputs as our own host stepping the FMU with its default inputs: the row
    # after initialisation, then one per step (bitwise; timing outputs excluded)
    inst = instance(name)
    _, outs = io(inst)
    rows = [inst.get(outs)]
    for k in range(round(4.0 / TS)):
        assert inst.do_step(TS, k * TS) == OK
        rows.append(inst.get(outs))
    got = np.column_stack([result[n].astype(float) for n in outs])
    assert np.array_equal(got, np.array(rows, dtype=float))
