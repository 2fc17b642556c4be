"""Sensor fault models (SPEC §12): every type, onset and duration, seeded determinism."""

import math

import numpy as np
import pytest

from auvftc.errors import ConfigError
from auvftc.model.sensor_faults import (MEAS_STD_THESIS, SensorFault, apply_sensor_faults,
                                        initial_state, sensor_fault_from_dict,
                                        sensor_faults_from_table)

STD = np.array(MEAS_STD_THESIS)
TS = 0.2


def run(faults, steps=400, seed=7, y_fun=None):
    """Faulty y, fault signal and active flags over ``steps`` samples at t = k Ts, with
    healthy measurements y_k = y_fun(k) (default: a distinct ramp per channel)."""
    y_fun = y_fun or (lambda k: np.arange(1.0, 7.0) * (1.0 + 0.01 * k))
    state = initial_state(seed)
    ys, fs, act = [], [], []
    for k in range(steps):
        y, f, a, state = apply_sensor_faults(y_fun(k), k * TS, faults, STD, state)
        ys.append(y)
        fs.append(f)
        act.append(a)
    return np.array(ys), np.array(fs), np.array(act)


def on(channel, fault):
    return tuple(fault if i == channel else SensorFault() for i in range(6))


def test_none_is_the_identity():
    ys, fs, act = run((SensorFault(),) * 6)
    healthy = np.array([np.arange(1.0, 7.0) * (1.0 + 0.01 * k) for k in range(400)])
    assert np.array_equal(ys, healthy) and not fs.any() and not act.any()


def test_bias_from_the_exact_onset():
    ys, fs, act = run(on(2, SensorFault("bias", onset=10.0, magnitude=0.1)))
    k0 = 50                                 # t = 50 * 0.2 = 10.000000000000002
    assert not act[:k0].any() and act[k0:, 2].all() and not act[:, [0, 1, 3, 4, 5]].any()
    assert np.all(fs[:k0] == 0.0)
    assert np.allclose(fs[k0:, 2], 0.1, atol=1e-12) and np.all(fs[:, [0, 1, 3, 4, 5]] == 0)


def test_drift_grows_linearly_from_onset():
    _, fs, _ = run(on(3, SensorFault("drift", onset=20.0, magnitude=0.002)))
    k = np.arange(400)
    expected = np.where(k >= 100, 0.002 * (k * TS - 20.0), 0.0)
    assert np.allclose(fs[:, 3], expected, atol=1e-12)
    assert fs[-1, 3] == pytest.approx(0.002 * (399 * TS - 20.0))


def test_freeze_holds_the_value_of_the_first_faulty_sample():
    ys, fs, _ = run(on(0, SensorFault("freeze", onset=10.0)))
    assert np.all(ys[50:, 0] == ys[50, 0]) and ys[50, 0] == pytest.approx(1.0 * 1.5)
    assert np.all(ys[:50, 0] != ys[50, 0])
    assert fs[-1, 0] == pytest.approx(1.5 - 1.0 * (1.0 + 0.01 * 399))


def test_noise_multiplies_the_total_std():
    steps = 20000
    _, fs, _ = run(on(5, SensorFault("noise", onset=0.0, magnitude=5.0)), steps=steps,
                   y_fun=lambda k: np.zeros(6))
    extra = STD[5] * math.sqrt(24.0)        # healthy noise + this = 5 x healthy std
    # std of the sample std of 20000 normals is 0.5 %: 3 % is > 5 sigma
    assert np.std(fs[:, 5]) == pytest.approx(extra, rel=0.03)
    assert abs(np.mean(fs[:, 5])) < 5 * extra / math.sqrt(steps)


def test_outliers_have_the_rate_and_the_size():
    steps = 20000
    _, fs, _ = run(on(1, SensorFault("outlier", onset=0.0, magnitude=1.0, rate=0.01)),
                   steps=steps, y_fun=lambda k: np.zeros(6))
    hits = fs[:, 1] != 0.0
    assert set(np.abs(fs[hits, 1])) == {1.0}
    # binomial(20000, 0.01): mean 200, std 14; +-5 std
    assert 130 <= hits.sum() <= 270
    assert 0.3 < np.mean(fs[hits, 1] > 0) < 0.7


def test_duration_ends_the_fault():
    _, fs, act = run(on(4, SensorFault("bias", onset=10.0, magnitude=0.05, duration=10.0)))
    assert act[50:100, 4].all() and not act[100:, 4].any() and not act[:50, 4].any()
    assert np.all(fs[100:, 4] == 0.0)


def test_seeded_determinism_and_channel_independence():
    noisy = (SensorFault("noise", onset=0.0, magnitude=3.0),) * 6
    a = run(noisy, seed=3)[0]
    b = run(noisy, seed=3)[0]
    c = run(noisy, seed=4)[0]
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    # one channel's draws do not depend on the faults of the others
    only_r = run(on(5, noisy[5]), seed=3)[0]
    assert np.array_equal(only_r[:, 5], a[:, 5])


@pytest.mark.parametrize("table, needle", [
    ({"type": "stuck"}, "'s.type' must be one of none, bias, drift, freeze, noise, outlier"),
    ({"type": "noise", "magnitude": 0.5}, "'s.magnitude' must be in [1.0"),
    ({"type": "outlier", "magnitude": 1.0, "rate": 2.0}, "'s.rate' must be in [0.0, 1.0]"),
    ({"type": "bias", "onset": -1.0}, "'s.onset'"),
    ({"type": "bias", "size": 1.0}, "unknown key 'size'"),
])
def test_bad_fault_tables_name_the_key(table, needle):
    with pytest.raises(ConfigError) as exc:
        sensor_fault_from_dict(table, "s")
    assert needle in str(exc.value)


def test_table_of_channels():
    faults = sensor_faults_from_table({"psi": {"type": "bias", "magnitude": 0.1}})
    # the six state channels, then the aiding channels fix_x, fix_y, heading2
    assert [f.type for f in faults] == ["none", "none", "bias"] + ["none"] * 6
    with pytest.raises(ConfigError, match="unknown key 'heading'; allowed keys: psi, r, u"):
        sensor_faults_from_table({"heading": {"type": "bias"}})
