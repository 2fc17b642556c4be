"""The SensorFaults FMU through fmpy (SPEC §12): every type at the exact onset, the same
values as the library, seeded draws, bad parameters and inputs refused with messages."""

import math

import numpy as np
import pytest

from auvftc.fmi.host import DISCARD, ERROR, OK, FMUInstance
from auvftc.model.sensor_faults import (MEAS_STD_THESIS, SensorFault, apply_sensor_faults,
                                        initial_state)

CH = ("x", "y", "psi", "u", "v", "r")
IN = [f"y_true.{c}" for c in CH]
OUT = [f"y.{c}" for c in CH] + [f"fault_signal.{c}" for c in CH] + [f"active.{c}" for c in CH]
TS = 0.2


@pytest.fixture
def sensors(fmu_path):
    made = []

    def make(params):
        inst = FMUInstance(fmu_path("SensorFaults"), f"sensors{len(made)}")
        assert inst.initialize(params) in (OK, ERROR)
        made.append(inst)
        return inst
    yield make
    for inst in made:
        inst.terminate()


def healthy(k):
    return [0.1 * k + i for i in range(6)]


def drive(fmu, steps):
    rows = []
    for k in range(steps):
        fmu.set(dict(zip(IN, healthy(k))))
        assert fmu.do_step(TS, k * TS) == OK, fmu.messages()
        rows.append(fmu.get(OUT))
    return np.array(rows, dtype=float)


#: one fault per channel: (channel, type, magnitude, rate)
ALL = [("x", "freeze", 0.0, 0.0), ("y", "outlier", 1.0, 0.3), ("psi", "bias", 0.1, 0.0),
       ("u", "drift", 0.002, 0.0), ("v", "none", 0.0, 0.0), ("r", "noise", 5.0, 0.0)]


def test_every_type_matches_the_library_from_the_exact_onset(sensors):
    onset = 10.0                # step 50: t = 50 * 0.2 = 10.000000000000002
    params = {"seed": 11}
    for c, kind, mag, rate in ALL:
        params.update({f"fault.{c}.type": kind, f"fault.{c}.onset": onset,
                       f"fault.{c}.magnitude": mag, f"fault.{c}.rate": rate})
    rows = drive(sensors(params), 80)
    faults = tuple(SensorFault(kind, onset, mag, rate) for _, kind, mag, rate in ALL)
    state = initial_state(11)
    for k in range(80):
        y, f, a, state = apply_sensor_faults(np.array(healthy(k)), k * TS, faults,
                                             np.array(MEAS_STD_THESIS), state)
        assert np.array_equal(rows[k], np.concatenate([y, f, a.astype(float)])), k
    assert not rows[:50, 12:].any() and rows[50:, [12, 14, 15, 17]].all()
    assert np.all(rows[:50, :6] == np.array([healthy(k) for k in range(50)]))
    assert np.allclose(rows[50:, 8], 0.1)                  # heading bias
    assert np.all(rows[50:, 0] == rows[50, 0])               # x frozen
    assert rows[-1, 9] == pytest.approx(0.002 * (79 * TS - onset))   # surge drift


def test_seeded_and_reproducible(sensors):
    params = {"fault.r.type": "noise", "fault.r.magnitude": 3.0, "seed": 5}
    a, b = drive(sensors(params), 20), drive(sensors(params), 20)
    c = drive(sensors({**params, "seed": 6}), 20)
    assert np.array_equal(a, b) and not np.array_equal(a[:, 5], c[:, 5])


@pytest.mark.parametrize("params, needle", [
    ({"fault.v.type": "stuck"}, "fault.v.type"),
    ({"fault.r.type": "noise", "fault.r.magnitude": 0.5}, "'fault.r.magnitude' must be in"),
    ({"fault.x.type": "outlier", "fault.x.rate": 1.5}, "'fault.x.rate' must be in"),
    ({"fault.psi.onset": -2.0}, "'fault.psi.onset' must be in"),
    ({"fault.u.duration": 0.0}, "'fault.u.duration' must be in"),
])
def test_bad_parameters_are_named_and_discarded(sensors, params, needle):
    fmu = sensors(params)
    assert any(needle in m for m in fmu.messages()), fmu.messages()
    fmu.set(dict(zip(IN, healthy(0))))
    assert fmu.do_step(TS, 0.0) in (DISCARD, ERROR)
    assert all(math.isfinite(v) for v in fmu.get(OUT))


def test_nan_measurement_is_discarded(sensors):
    fmu = sensors({})
    fmu.set({"y_true.psi": math.nan})
    assert fmu.do_step(TS, 0.0) in (DISCARD, ERROR)
    assert any("y_true.psi" in m for m in fmu.messages())
    assert all(math.isfinite(v) for v in fmu.get(OUT))
