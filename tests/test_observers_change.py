"""Change-triggered forgetting of the dual EKF (docs/observers.md): the windowed score test on the
gamma-filter innovations, its fast phases, outputs, settings and FMU variables.

Open loop with the persistently exciting multisine of auvftc.observers.accuracy on all
three forces; the effectiveness changes abruptly at CHANGE_T, after the initial fast
phase (change_hold_s = 20 s from t = 0)."""

import dataclasses
import math

import numpy as np
import pytest

from auvftc.errors import ConfigError
from auvftc.fmi.host import OK, FMUInstance
from auvftc.model.plant import PlantConfig
from auvftc.model.vehicle import load_vehicle
from auvftc.observers import EKF, KF, DualEKF, DualEKFSettings
from auvftc.observers.accuracy import FAULT_SETS, simulate
from observer_fmu import lockstep

P = load_vehicle()
TS = 0.2
CHANGE_T = 100.0
ST = DualEKFSettings(forgetting="change_triggered")
HOLD = int(round(ST.change_hold_s / TS))          # 100 samples


def trace(data, settings=ST):
    """Per sample: adapting, change_stat, gamma_hat, Pw_diag."""
    obs = DualEKF(P, settings)
    ad, T, g, pw = [], [], [], []
    for k in range(len(data.t)):
        out = obs.step(data.y[k], data.u[k - 1] if k else data.u[0])
        assert out.ok, out.status
        ad.append(out.adapting)
        T.append(out.change_stat)
        g.append(out.gamma_hat)
        pw.append(out.Pw_diag)
    return np.array(ad), np.array(T), np.array(g), np.array(pw)


def rising_edges(adapting):
    return np.nonzero(adapting[1:] & ~adapting[:-1])[0] + 1


def test_settings_defaults_and_validation():
    st = DualEKFSettings()
    assert st.forgetting == "directional"            # the default mode is unchanged
    assert (st.lambda_slow, st.lambda_fast, st.change_rho, st.change_threshold,
            st.change_hold_s, st.change_reset_sd) == (1.0, 0.97, 0.96, 16.27, 20.0, 0.1)
    assert DualEKFSettings.from_dict({"forgetting": "change_triggered"}).forgetting == \
        "change_triggered"
    for key, bad in [("lambda_slow", 0.0), ("lambda_slow", 1.01), ("lambda_fast", 0.0),
                     ("change_rho", 1.0), ("change_rho", 0.0), ("change_threshold", 0.0),
                     ("change_hold_s", -1.0), ("change_reset_sd", -0.1),
                     ("change_threshold", "high")]:
        with pytest.raises(ConfigError, match=key):
            DualEKFSettings.from_dict({key: bad})
    # the threshold is the 0.999 quantile of chi2(3)
    scipy_stats = pytest.importorskip("scipy.stats")
    assert scipy_stats.chi2.ppf(0.999, 3) == pytest.approx(16.266, abs=5e-4)
    assert abs(st.change_threshold - scipy_stats.chi2.ppf(0.999, 3)) < 0.01


def test_outputs_default_for_other_observers_and_modes():
    y = np.array([0.0, 0.0, math.pi / 15, 0.0, 0.0, 0.0])
    for obs in (KF(P), EKF(P), DualEKF(P), DualEKF(P, DualEKFSettings(forgetting="uniform"))):
        out = obs.step(y, np.zeros(3))
        assert out.adapting is False and out.change_stat == 0.0
    out = DualEKF(P, ST).last                       # after reset: in the initial fast phase
    assert out.adapting is True and out.change_stat == 0.0


@pytest.mark.parametrize("name", ["G5", "G3"])
def test_score_test_fires_within_5s_of_an_abrupt_change(name):
    """Abrupt LOE at t = 100 s (G5: all three actuators; G3: the yaw moment only, the
    least informative channel): one detection, within 5 s, none before; then gamma_hat
    is within 0.02 from 40 s after the change on."""
    data = simulate(P, int(160 / TS), gamma=FAULT_SETS[name], onset=CHANGE_T,
                    config=PlantConfig(seed=1))
    ad, T, g, _ = trace(data)
    edges = rising_edges(ad)
    assert ad[:HOLD].all() and not ad[HOLD:int(CHANGE_T / TS)].any()
    assert len(edges) == 1, data.t[edges]
    delay = data.t[edges[0]] - CHANGE_T
    assert 0.0 < delay <= 5.0, delay
    assert T[edges[0]] > ST.change_threshold
    assert np.abs(g - data.gamma)[data.t >= CHANGE_T + 40.0].max() <= 0.02


def test_adapting_for_change_hold_s_after_a_detection_and_reset():
    """adapting is True from the detection sample for change_hold_s (HOLD samples), the
    test is suspended meanwhile (change_stat 0), P_gamma got change_reset_sd^2 at the
    detection; then adapting drops and the test resumes."""
    data = simulate(P, int(160 / TS), gamma=FAULT_SETS["G5"], onset=CHANGE_T,
                    config=PlantConfig(seed=2))
    ad, T, g, pw = trace(data)
    (kd,) = rising_edges(ad)
    assert ad[kd:kd + HOLD].all() and not ad[kd + HOLD:].any()
    assert (T[kd + 1:kd + HOLD] == 0.0).all() and (T[:HOLD] == 0.0).all()
    assert (T[kd + HOLD:] > 0.0).all()
    # the reset change_reset_sd^2 = 0.01 (before this sample's update: Pw_diag < 0.01)
    assert (pw[kd] > 100 * pw[kd - 1]).all() and (pw[kd] < ST.change_reset_sd ** 2).all()
    # with a different hold the fast phase has that length
    st = dataclasses.replace(ST, change_hold_s=8.0)
    ad8, *_ = trace(data, st)
    (kd8,) = rising_edges(ad8)
    assert ad8[:40].all() and not ad8[40:kd8].any()
    assert ad8[kd8:kd8 + 40].all() and not ad8[kd8 + 40:].any()


@pytest.mark.slow
def test_no_false_alarm_in_1000s_without_change():
    """1000 s open loop with the same excitation and no fault: no detection after the
    initial fast phase (measured: max T 5.4-6.2 over seeds 1-3, threshold 16.27)."""
    data = simulate(P, int(1000 / TS), gamma=(1.0, 1.0, 1.0), config=PlantConfig(seed=1))
    ad, T, g, pw = trace(data)
    assert ad[:HOLD].all() and not ad[HOLD:].any()
    assert len(rising_edges(ad)) == 0
    assert T.max() < ST.change_threshold
    assert np.abs(g[HOLD:] - 1.0).max() < 0.02 and np.abs(g[-1] - 1.0).max() < 0.003
    assert np.sqrt(pw[-1]).max() < 0.002           # lambda_slow = 1: information accumulates


def test_rejected_sample_holds_the_test_state():
    data = simulate(P, 200, gamma=(1.0, 1.0, 1.0), config=PlantConfig(seed=3))
    obs = DualEKF(P, ST)
    for k in range(150):
        obs.step(data.y[k], data.u[k - 1] if k else data.u[0])
    before = (obs.change_Z.copy(), obs.change_V.copy(), obs.change_stat, obs.fast_end)
    y = data.y[150].copy()
    y[3] = np.nan
    out = obs.step(y, data.u[149])
    assert not out.ok
    np.testing.assert_array_equal(obs.change_Z, before[0])
    np.testing.assert_array_equal(obs.change_V, before[1])
    assert (obs.change_stat, obs.fast_end) == before[2:]
    assert out.change_stat == before[2] and out.adapting is False


def test_score_statistic_pseudo_inverse():
    V = np.diag([4.0, 1.0, 0.0])
    Z = np.array([2.0, 1.0, 0.0])
    assert DualEKF._score_statistic(Z, V) == pytest.approx(2.0, rel=1e-14)
    assert DualEKF._score_statistic(np.zeros(3), np.zeros((3, 3))) == 0.0


def test_dual_ekf_fmu_outputs_adapting_and_change_stat(fmu_path):
    """The DualEKF FMU: outputs 'adapting' (Boolean) and 'change_stat' (Real), equal to the
    library's; the new settings are parameters."""
    data = simulate(P, 130, gamma=(1.0, 1.0, 1.0), config=PlantConfig(seed=4))
    obs = DualEKF(P, ST)
    fmu = FMUInstance(fmu_path("DualEKF"), "chg")
    try:
        assert fmu.initialize({"forgetting": "change_triggered", "change_hold_s": 20.0,
                               "change_rho": 0.96, "change_threshold": 16.27,
                               "lambda_slow": 1.0, "lambda_fast": 0.97,
                               "change_reset_sd": 0.1}) == OK, fmu.messages()
        for k, got, out in lockstep(fmu, obs, data, ["adapting", "change_stat", "Pw_diag[1]",
                                                     "gamma_hat[3]"], TS):
            assert got == [out.adapting, out.change_stat, out.Pw_diag[0],
                           out.gamma_hat[2]], k
        assert not got[0] and got[1] > 0.0          # after the initial fast phase
    finally:
        fmu.terminate()
