"""The ActuatorFaults FMU through fmpy: every type, exact onset, ramp, bad parameters."""

import math

import pytest

from auvftc.fmi.host import DISCARD, ERROR, OK, FMUInstance

CMD = ["tau_cmd.X", "tau_cmd.Y", "tau_cmd.N"]
OUT = ["tau.X", "tau.Y", "tau.N"]
TS = 0.2


@pytest.fixture
def faults(fmu_path):
    made = []

    def make(params):
        inst = FMUInstance(fmu_path("ActuatorFaults"), f"faults{len(made)}")
        inst.initialize(params)
        made.append(inst)
        return inst
    yield make
    for inst in made:
        inst.terminate()


def drive(fmu, steps, cmd=(100.0, -50.0, 20.0)):
    trace = []
    for k in range(steps):
        fmu.set(dict(zip(CMD, cmd)))
        assert fmu.do_step(TS, k * TS) == OK
        trace.append((k * TS, fmu.get(OUT), fmu.get([f"gamma_true[{i}]" for i in (1, 2, 3)])))
    return trace


@pytest.mark.parametrize("spec, expected", [
    ({"type": "none"}, [100.0, -50.0, 20.0]),
    ({"type": "loe", "gamma": 0.5}, [50.0, -25.0, 10.0]),
    ({"type": "float"}, [0.0, 0.0, 0.0]),
    ({"type": "lock", "lock_value": 12.0}, [12.0, 12.0, 12.0]),
    ({"type": "hardover", "hardover": "max"}, [400.0, 400.0, 100.0]),
    ({"type": "hardover", "hardover": "min"}, [-400.0, -400.0, -100.0]),
])
def test_every_type_switches_at_the_exact_onset(faults, spec, expected):
    onset = 10.0   # step 50: t = 50 * 0.2 (10.000000000000002 in floating point)
    params = {}
    for i in (1, 2, 3):
        params.update({f"fault[{i}].{k}": v for k, v in spec.items()})
        params[f"fault[{i}].onset"] = onset
    trace = drive(faults(params), 60)
    for t, applied, _ in trace:
        k = round(t / TS)
        if k < 50:
            assert applied == [100.0, -50.0, 20.0], (t, applied)
        else:
            assert applied == pytest.approx(expected), (t, applied)


def test_ramp_reaches_final_value_at_onset_plus_duration(faults):
    params = {"fault[1].type": "loe", "fault[1].gamma": 0.2, "fault[1].onset": 4.0,
              "fault[1].ramp": 6.0}
    trace = {round(t / TS): (a, g) for t, a, g in drive(faults(params), 70)}
    assert trace[19][0][0] == 100.0                      # before onset
    assert trace[20][0][0] == pytest.approx(100.0)       # at onset, not developed
    assert trace[35][0][0] == pytest.approx(60.0)        # half way: 1 - 0.8 * 0.5
    assert trace[50][0][0] == pytest.approx(20.0)        # onset + duration: final
    assert trace[65][0][0] == pytest.approx(20.0)
    assert trace[50][1] == pytest.approx([0.2, 1.0, 1.0])
    assert trace[35][1] == pytest.approx([0.6, 1.0, 1.0])


@pytest.mark.parametrize("params, needle", [
    ({"fault[2].type": "melted"}, "fault[2].type"),
    ({"fault[1].type": "loe", "fault[1].gamma": 1.7}, "fault[1]"),
    ({"fault[3].type": "hardover", "fault[3].hardover": "up"}, "fault[3].hardover"),
    ({"fault[1].type": "lock", "fault[1].lock_value": 900.0}, "lock_value"),
    ({"fault[1].onset": -2.0}, "onset"),
])
def test_bad_fault_parameters(faults, params, needle):
    fmu = faults(params)
    assert any(needle in m for m in fmu.messages()), fmu.messages()
    fmu.set(dict(zip(CMD, [1.0, 1.0, 1.0])))
    assert fmu.do_step(TS, 0.0) in (DISCARD, ERROR)
    assert all(math.isfinite(v) for v in fmu.get(OUT))


def test_nan_command_is_discarded(faults):
    fmu = faults({})
    fmu.set({"tau_cmd.N": math.nan})
    assert fmu.do_step(TS, 0.0) in (DISCARD, ERROR)
    assert any("tau_cmd.N" in m for m in fmu.messages())
    assert all(math.isfinite(v) for v in fmu.get(OUT))
