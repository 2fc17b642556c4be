"""Actuator faults (SPEC §2): every type, exact onset, ramp."""

import numpy as np
import pytest

from auvftc.errors import ConfigError
from auvftc.model.faults import (ActuatorFault, apply_faults, check_fault_limits, effectiveness,
                                 fault_from_dict, loe_faults)

LO = np.array([-400.0, -400.0, -100.0])
HI = np.array([400.0, 400.0, 100.0])
CMD = np.array([100.0, -50.0, 20.0])


@pytest.mark.parametrize("fault, expected", [
    (ActuatorFault("none"), CMD),
    (ActuatorFault("loe", gamma=0.25), 0.25 * CMD),
    (ActuatorFault("float"), np.zeros(3)),
    (ActuatorFault("lock", lock_value=7.0), np.full(3, 7.0)),
    (ActuatorFault("hardover", hardover="max"), HI),
    (ActuatorFault("hardover", hardover="min"), LO),
])
def test_each_type_switches_exactly_at_onset(fault, expected):
    onset = 10.0
    flt = ActuatorFault(fault.type, fault.gamma, fault.lock_value, fault.hardover, onset)
    faults = (flt, flt, flt)
    before = apply_faults(CMD, onset - 1e-6, faults, LO, HI)
    at = apply_faults(CMD, onset, faults, LO, HI)
    # t = 50 * 0.2 in floating point is 10.000000000000002 and must switch too
    assert np.array_equal(before, CMD)
    assert np.allclose(at, expected)
    assert np.allclose(apply_faults(CMD, 50 * 0.2, faults, LO, HI), expected)


def test_ramp_reaches_final_value_at_onset_plus_duration():
    flt = ActuatorFault("loe", gamma=0.2, onset=5.0, ramp=10.0)
    faults = (flt, ActuatorFault(), ActuatorFault())
    assert apply_faults(CMD, 5.0, faults, LO, HI)[0] == pytest.approx(CMD[0])
    assert apply_faults(CMD, 10.0, faults, LO, HI)[0] == pytest.approx(0.6 * CMD[0])
    assert apply_faults(CMD, 15.0, faults, LO, HI)[0] == pytest.approx(0.2 * CMD[0])
    assert apply_faults(CMD, 30.0, faults, LO, HI)[0] == pytest.approx(0.2 * CMD[0])
    assert effectiveness(15.0, faults) == pytest.approx([0.2, 1, 1])
    assert effectiveness(10.0, faults) == pytest.approx([0.6, 1, 1])


def test_effectiveness_of_non_multiplicative_faults_is_zero():
    faults = (ActuatorFault("float"), ActuatorFault("lock", lock_value=1.0),
              ActuatorFault("hardover"))
    assert np.array_equal(effectiveness(1.0, faults), np.zeros(3))


def test_loe_faults_helper_builds_thesis_cases():
    faults = loe_faults((1.0, 0.5, 0.75), onset=10.0)
    assert [f.type for f in faults] == ["none", "loe", "loe"]
    assert effectiveness(20.0, faults) == pytest.approx([1, 0.5, 0.75])


@pytest.mark.parametrize("table, needle", [
    ({"type": "melted"}, "type"),
    ({"type": "loe", "gamma": 0.0}, "gamma"),
    ({"type": "loe", "gamma": 1.5}, "gamma"),
    ({"type": "hardover", "hardover": "sideways"}, "hardover"),
    ({"type": "loe", "onset": -1.0}, "onset"),
    ({"type": "loe", "colour": 1}, "unknown key 'colour'"),
])
def test_bad_fault_tables(table, needle):
    with pytest.raises(ConfigError, match=needle):
        fault_from_dict(table)


def test_lock_value_outside_limits_is_rejected():
    with pytest.raises(ConfigError, match="lock_value"):
        check_fault_limits((ActuatorFault("lock", lock_value=500.0),) * 3, LO, HI)
