"""Sensor FDI in the EKF and the dual EKF (SPEC §12), open loop on seeded plant data."""

import math

import numpy as np
import pytest
from scipy.stats import chi2

from auvftc.model.plant import PlantConfig
from auvftc.model.sensor_faults import (MEAS_STD_THESIS, SensorFault, apply_sensor_faults,
                                        initial_state)
from auvftc.model.vehicle import load_vehicle
from auvftc.observers import make_observer
from auvftc.observers.accuracy import simulate
from auvftc.observers.sensor_fdi import SensorFDI, SensorFDISettings

STD = np.array(MEAS_STD_THESIS)
#: the state-noise intensity of scenarios/e5_sensor.toml
Q_E5 = [2.5e-5, 2.5e-5, 2.5e-6] + [1e-6] * 3
ON = {"Q": Q_E5, "sensor_fdi": {"enabled": True}}
ONSET = 40.0


@pytest.fixture(scope="module")
def params():
    return load_vehicle()


@pytest.fixture(scope="module")
def data(params):
    """70 s of open-loop data (the multisine of docs/observers.md), seeds 1 and 2."""
    return {seed: simulate(params, 350, config=PlantConfig(seed=seed)) for seed in (1, 2)}


def filter_run(params, d, kind, settings, faults=None, seed=1):
    """(flags (K, 6), outputs) of an observer on the data with sensor faults applied."""
    faults = faults or (SensorFault(),) * 6
    obs = make_observer(kind, params, settings)
    state = initial_state(seed)
    flags, outs = [], []
    for k in range(len(d.t)):
        y, _, _, state = apply_sensor_faults(d.y[k], d.t[k], faults, STD, state)
        out = obs.step(y, d.u[k - 1] if k else np.zeros(3))
        flags.append(out.sensor_fault)
        outs.append(out)
    return np.array(flags), outs


def on(channel, fault):
    return tuple(fault if i == channel else SensorFault() for i in range(6))


def test_thresholds_are_the_chi_square_quantiles():
    st = SensorFDISettings(enabled=True)
    fdi = SensorFDI(st, 0.2)
    assert fdi.L == 10
    assert fdi.h_gate == pytest.approx(chi2.isf(1e-7, 1))          # 28.37
    assert fdi.h_mean == pytest.approx(chi2.isf(1e-6 / 10, 1))     # Bonferroni over L
    assert fdi.h_var[-1] == pytest.approx(chi2.isf(1e-6, 9))       # about the mean
    assert fdi.h1 == pytest.approx(chi2.isf(1e-6, 1)) and fdi.h3 == pytest.approx(
        chi2.isf(1e-6, 3))


@pytest.mark.parametrize("kind", ["ekf", "dual_ekf"])
def test_off_by_default_changes_nothing(params, data, kind):
    d = data[1]
    a = make_observer(kind, params, {"Q": Q_E5})
    b = make_observer(kind, params, {"Q": Q_E5, "sensor_fdi": {"enabled": False}})
    for k in range(120):
        u = d.u[k - 1] if k else np.zeros(3)
        oa, ob = a.step(d.y[k], u), b.step(d.y[k], u)
        assert np.array_equal(oa.x_hat, ob.x_hat) and np.array_equal(oa.gamma_hat,
                                                                     ob.gamma_hat)
        assert oa.sensor_fault == (False,) * 6 and oa.sensor_detection_time == -1.0


@pytest.mark.parametrize("kind", ["ekf", "dual_ekf"])
@pytest.mark.parametrize("channel", range(6))
def test_a_five_sigma_bias_is_detected_within_5_s_on_its_channel(params, data, kind,
                                                                 channel):
    flt = SensorFault("bias", onset=ONSET, magnitude=5.0 * STD[channel])
    flags, outs = filter_run(params, data[1], kind, ON, on(channel, flt))
    t = data[1].t
    assert not flags[t < ONSET - 1e-9].any()                      # no alarm before onset
    first = int(np.argmax(flags.any(axis=1)))
    assert flags.any() and t[first] - ONSET <= 5.0, t[first] - ONSET
    assert flags[first].tolist() == [i == channel for i in range(6)]   # isolated
    assert outs[-1].sensor_detection_time == pytest.approx(t[first])


@pytest.mark.parametrize("kind, seconds, start_s", [("ekf", 1000.0, 5.0),
                                                    ("dual_ekf", 400.0, 20.0)])
def test_no_alarm_in_a_long_healthy_run(params, kind, seconds, start_s):
    """The dual EKF's tests start after its initial 20 s (gamma converging from its prior
    under the multisine's +-300 N biases the velocity innovations: with the default
    start_s = 5 s, seed 5 gives alarms at 5.2 s and 10.0 s, docs/sensor_faults.md)."""
    d = simulate(params, round(seconds / 0.2), config=PlantConfig(seed=5))
    settings = {"Q": Q_E5, "sensor_fdi": {"enabled": True, "start_s": start_s}}
    flags, outs = filter_run(params, d, kind, settings)
    assert not flags.any()
    assert outs[-1].sensor_detection_time == -1.0


def test_excluding_a_frozen_position_keeps_the_estimate(params, data):
    """The multisine moves the vehicle metres: the frozen x channel misleads the EKF
    without FDI; with it the channel is excluded and x comes from the model and the
    velocities."""
    d = data[2]
    faults = on(0, SensorFault("freeze", onset=ONSET))
    flags, with_fdi = filter_run(params, d, "ekf", ON, faults, seed=2)
    _, without = filter_run(params, d, "ekf", {"Q": Q_E5}, faults, seed=2)
    err_with = abs(with_fdi[-1].x_hat[0] - d.x[-1, 0])
    err_without = abs(without[-1].x_hat[0] - d.x[-1, 0])
    assert flags[-1, 0] and not flags[:, 1:].any()
    assert err_without > 0.5, err_without
    assert err_with < 0.1, err_with


def test_a_frozen_position_in_the_dual_ekf_keeps_the_estimate_at_the_exclusion(params, data):
    """The E5 sensor-FTC filter (drift-aware dual EKF, the bank): the stuck test dates the
    freeze, so the exclusion keeps the main filter's estimate (which absorbed 1 s of the
    frozen value) instead of the bank's filter without x, whose x is dead-reckoned since
    the start (40 s)."""
    d = data[2]
    st = {"Q": Q_E5, "drift_aware": True, "forgetting": "change_triggered",
          "change_threshold": 21.11, "sensor_fdi": {"enabled": True}}
    faults = on(0, SensorFault("freeze", onset=ONSET))
    flags, outs = filter_run(params, d, "dual_ekf", st, faults, seed=2)
    k_flag = int(np.argmax(flags[:, 0]))      # the gate at 40.2 s, the stuck test at 41 s
    assert d.t[k_flag] <= ONSET + 1.2 and not flags[:, 1:].any()
    near = slice(k_flag - 10, k_flag + 10)            # 2 s before to 2 s after the flag
    err = [abs(o.x_hat[0] - x) for o, x in zip(outs[near], d.x[near, 0])]
    assert max(err) < 0.03, err               # measured 0.011; taking the bank's: 0.097


def test_bias_estimate_and_recovery(params):
    """A 0.25 rad heading bias from 40 s to 65 s: estimated while flagged (an exponential
    mean with a 10 s time constant, at most 92 % after 25 s); the channel is re-admitted after
    the fault ends and the heading error it left has decayed (recovery_s = 20 s of
    quiet; measured: at 103.6 s, seed 1), by 150 s, and not flagged again."""
    d = simulate(params, 750, config=PlantConfig(seed=1))
    faults = on(2, SensorFault("bias", onset=ONSET, magnitude=0.25, duration=25.0))
    flags, outs = filter_run(params, d, "ekf", ON, faults)
    t = d.t
    k_end = int(np.searchsorted(t, ONSET + 25.0 - 1e-9))
    assert flags[k_end - 1, 2]
    # measured 0.187 (seed 1): below the exponential mean's 92 % because the heading
    # estimate absorbed part of the bias in the 1-2 s before the flag, and with psi
    # excluded only the weak position/velocity geometry pulls it back (docs/sensor_faults.md)
    assert 0.5 * 0.25 < outs[k_end - 1].sensor_bias_hat[2] <= 0.25
    assert not flags[-1, 2] and outs[-1].sensor_bias_hat[2] == 0.0
    assert np.sum(np.diff(flags[:, 2].astype(int)) == -1) == 1       # recovered once
    assert not flags[:, [0, 1, 3, 4, 5]].any()


def test_a_single_outlier_is_gated_and_flagged(params, data):
    d = data[1]
    k_out = 250                                                  # t = 50 s

    def faulty(k):
        y = d.y[k].copy()
        if k == k_out:
            y[1] += 1.0                                           # 20 sigma
        return y
    obs = make_observer("ekf", load_vehicle(), ON)
    ref = make_observer("ekf", load_vehicle(), {"Q": Q_E5})
    for k in range(k_out + 1):
        u = d.u[k - 1] if k else np.zeros(3)
        out, healthy = obs.step(faulty(k), u), ref.step(d.y[k], u)
    assert out.sensor_fault[1] and sum(out.sensor_fault) == 1
    # the outlier did not enter the estimate (the reference saw the healthy value)
    assert abs(out.x_hat[1] - healthy.x_hat[1]) < 0.02
    assert math.isclose(out.sensor_detection_time, k_out * 0.2)


def test_an_outlier_flag_excludes_only_the_outlier_sample():
    """A gate alarm alone flags the channel (detected, isolated) but leaves it in the
    update on the samples after it; a mean alarm excludes the channel until it recovers."""
    fdi = SensorFDI(SensorFDISettings(enabled=True, start_s=0.0), 0.2)
    state, S = fdi.initial(), np.full(6, 1.0)
    rng = np.random.default_rng(3)
    for k in range(20):
        dec = fdi.step(state, rng.normal(size=6), 0.1 * rng.normal(size=6), S, 0.2 * k)
        state = dec.state
    eps = 0.1 * rng.normal(size=6)
    eps[1] = 20.0                                                  # 20 sd: an outlier
    dec = fdi.step(state, rng.normal(size=6), eps, S, 4.0)
    assert dec.flags[1] and dec.R_scale[1] > 1.0 and dec.eps[1] == 0.0
    assert not dec.excluded.any()
    dec = fdi.step(dec.state, rng.normal(size=6), 0.1 * rng.normal(size=6), S, 4.2)
    assert dec.flags[1] and dec.R_scale[1] == 1.0 and not dec.excluded[1]   # used again
    state = dec.state
    for k in range(10):                                            # a 3-sd bias on x
        e = 0.1 * rng.normal(size=6)
        e[0] = 3.0
        dec = fdi.step(state, rng.normal(size=6), e, S, 4.4 + 0.2 * k)
        state = dec.state
    assert dec.flags[0] and dec.excluded[0] and dec.R_scale[0] > 1.0


def test_three_outliers_within_the_window_exclude_a_channel_and_it_comes_back():
    """Outliers (20 sd) on y: two within the window (L = 10 samples) are gated one by one,
    a third excludes the channel as noisy. Its bias estimate skips the gated samples, and
    with only lone outliers after it (every 6 s) it is re-admitted after recovery_s (20 s)
    of no persistent alarm, still flagged; the flag clears once no sample has been gated
    for recovery_s too."""
    fdi = SensorFDI(SensorFDISettings(enabled=True, start_s=0.0), 0.2)
    rng = np.random.default_rng(6)
    S = np.full(6, 1.0)
    state, k = fdi.initial(), 0

    def sample(outlier):
        nonlocal state, k
        e = 0.1 * rng.normal(size=6)
        e[1] += 20.0 if outlier else 0.0
        dec = fdi.step(state, rng.normal(size=6), e, S, 0.2 * k)
        state, k = dec.state, k + 1
        return dec
    for _ in range(20):
        sample(False)
    decs = [sample(j in (0, 5, 7)) for j in range(8)]         # outliers at 20, 25, 27
    assert decs[0].flags[1] and not decs[0].excluded[1] and not decs[5].excluded[1]
    assert decs[7].excluded[1] and decs[7].flags.sum() == 1
    decs = [sample(j % 30 == 29) for j in range(130)]          # a lone outlier every 6 s
    assert all(abs(d.bias[1]) < 0.05 for d in decs)            # outliers not in the bias
    back = next(j for j, d in enumerate(decs) if not d.excluded[1])
    assert 99 <= back <= 101 and all(d.flags[1] for d in decs)
    decs = [sample(False) for _ in range(110)]
    assert not decs[-1].flags[1] and not decs[0].excluded[1]


def test_a_mean_exclusion_is_undated_a_stuck_one_is_dated():
    """The decision's ``undated``: set on the sample the mean test excludes a channel
    (the bank's filter takes over), not when the stuck test does (the main filter has
    absorbed stuck_s of the fault only), and never on later samples."""
    fdi = SensorFDI(SensorFDISettings(enabled=True, start_s=0.0), 0.2)
    rng = np.random.default_rng(4)
    S = np.full(6, 1.0)

    def run(state, k0, n, y_of, eps_of):
        decs = []
        for k in range(k0, k0 + n):
            dec = fdi.step(state, y_of(k), eps_of(k), S, 0.2 * k)
            state = dec.state
            decs.append(dec)
        return state, decs

    state, _ = run(fdi.initial(), 0, 20, lambda k: rng.normal(size=6),
                   lambda k: 0.1 * rng.normal(size=6))
    # x stuck from sample 20: excluded after stuck_s = 1 s, dated
    y_x = rng.normal()
    _, decs = run(state, 20, 8, lambda k: np.r_[y_x, rng.normal(size=5)],
                  lambda k: 0.1 * rng.normal(size=6))
    first = next(i for i, d in enumerate(decs) if d.excluded[0])
    assert not any(d.undated.any() for d in decs) and first <= fdi.n_stuck
    # a 3-sd bias on u from sample 20: excluded by the mean test, undated on that sample
    _, decs = run(state, 20, 10, lambda k: rng.normal(size=6),
                  lambda k: 0.1 * rng.normal(size=6) + 3.0 * (np.arange(6) == 3))
    first = next(i for i, d in enumerate(decs) if d.excluded[3])
    assert decs[first].undated[3] and decs[first].undated.sum() == 1
    assert not any(d.undated.any() for d in decs[first + 1:])


def test_deferred_samples_stay_out_of_the_windows():
    """While the actuator estimate adapts (defer) the innovations carry the actuator
    fault: they must not raise a mean alarm after the fast phase. The same biased
    innovations without defer do."""
    fdi = SensorFDI(SensorFDISettings(enabled=True, start_s=0.0), 0.2)
    rng = np.random.default_rng(5)
    S = np.full(6, 1.0)
    for defer, expect in ((True, False), (False, True)):
        state = fdi.initial()
        for k in range(40):                       # 2 sd on u for 8 s (GLR 4 x 40 = 160)
            e = 0.1 * rng.normal(size=6) + 2.0 * (np.arange(6) == 3)
            state = fdi.step(state, rng.normal(size=6), e, S, 0.2 * k, defer=defer).state
        dec = fdi.step(state, rng.normal(size=6), 0.1 * rng.normal(size=6), S, 8.0)
        assert bool(dec.flags[3]) is expect


def test_while_the_actuator_statistic_is_significant_isolation_waits_and_nothing_is_gated():
    """actuator_alarm (the dual EKF's change statistic significant): the bank's candidate
    must hold for confirm_ambiguous_s (3 s) instead of confirm_s (2 s), and a 6-sd
    innovation is not gated (it is the actuator fault's as much as an outlier's; one of
    20 sd the variance test takes as a noise increase either way)."""
    fdi = SensorFDI(SensorFDISettings(enabled=True, start_s=0.0), 0.2)
    G = np.array([60.0, 55.0, 70.0, 3.0, 45.0, 60.0])           # filter 3 explains it
    S = np.full(6, 1.0)

    def first_flag(ambiguous):
        rng = np.random.default_rng(7)
        state = fdi.initial()
        for k in range(60):
            e = 0.1 * rng.normal(size=6)
            e[3] += 3.0 if k >= 20 else 0.0
            dec = fdi.step(state, rng.normal(size=6), e, S, 0.2 * k, bank_G=G,
                           actuator_alarm=ambiguous and k >= 20)
            state = dec.state
            if dec.flags[3]:
                return k
    k_plain, k_ambiguous = first_flag(False), first_flag(True)
    assert k_ambiguous - k_plain == fdi.n_confirm_ambiguous - fdi.n_confirm == 5
    rng = np.random.default_rng(8)
    state = fdi.initial()
    for k in range(20):
        state = fdi.step(state, rng.normal(size=6), 0.1 * rng.normal(size=6), S, 0.2 * k).state
    e = 0.1 * rng.normal(size=6)
    e[1] = 6.0                                   # gated (z^2 > 28.4), no variance alarm
    none = np.full(6, 60.0)                      # no filter of the bank explains it
    dec = fdi.step(state, rng.normal(size=6), e, S, 4.0, bank_G=none, actuator_alarm=True)
    assert not dec.flags.any() and np.all(dec.R_scale == 1.0)
    dec = fdi.step(state, rng.normal(size=6), e, S, 4.0, bank_G=none)
    assert dec.flags[1] and dec.R_scale[1] > 1.0


def test_bank_candidate_needs_one_consistent_filter_separated_from_the_others():
    fdi = SensorFDI(SensorFDISettings(enabled=True), 0.2)
    none = np.zeros(6, dtype=bool)
    G = np.array([60.0, 55.0, 70.0, 3.0, 45.0, 60.0])
    assert fdi.bank_candidate(G, None, none) == 3
    assert fdi.bank_candidate(np.where(np.arange(6) == 4, 20.0, G), None, none) == -1  # two
    assert fdi.bank_candidate(G + 40.0, None, none) == -1          # none consistent
    assert fdi.bank_candidate(G, np.arange(6) != 3, none) == -1      # an actuator change
    two = G.copy()
    two[4] = 5.0
    assert fdi.bank_candidate(two, None, np.arange(6) == 4) == 3     # 4 already out


@pytest.mark.parametrize("isolation", ["bank", "own"])
def test_the_bank_isolates_a_surge_drift_that_the_drift_force_spreads(params, isolation):
    """Drift-aware dual EKF with change-triggered forgetting (the E5 sensor-FTC filter),
    open loop, surge-speed drift 0.01 m/s^2 from 40 s (5 sigma after 5 s): the drift
    state explains part of the u error, and the rest shows on other channels. Isolated
    by the one-channel-out bank: u alone, within 5 s of 5 sigma, and no change detection
    (measured 48.6 s: the change statistic is significant too, so the isolation waits
    confirm_ambiguous_s). By its own channel: other channels flagged too and a change
    detection (measured: x at 45.8 s, detection at 46.4 s, u at 66.4 s)."""
    d = simulate(params, 400, config=PlantConfig(seed=1))
    st = {"Q": Q_E5, "drift_aware": True, "forgetting": "change_triggered",
          "sensor_fdi": {"enabled": True, "isolation": isolation}}
    faults = on(3, SensorFault("drift", onset=ONSET, magnitude=0.01))
    flags, outs = filter_run(params, d, "dual_ekf", st, faults)
    t = d.t
    adapting = np.array([o.adapting for o in outs])
    detections = np.flatnonzero(np.diff(adapting.astype(int)) > 0)
    k5 = int(np.searchsorted(t, ONSET + 5.0 - 1e-9))
    if isolation == "bank":
        assert flags[:, 3].any() and t[np.argmax(flags[:, 3])] <= t[k5] + 5.0
        assert not flags[:, [0, 1, 2, 4, 5]].any()
        assert detections.size == 0
        # the bias estimate follows the drift (exponential mean: lag ~ 10 s x 0.01)
        assert abs(outs[-1].sensor_bias_hat[3] - 0.01 * (t[-1] - ONSET)) < 0.15
    else:
        assert flags[:, [0, 1, 2, 4, 5]].any() and detections.size > 0


def test_an_actuator_fault_is_not_taken_for_a_sensor_fault(params):
    """LOE diag(0.25, 0.5, 0.75) at 40 s in open loop (the E5 actuator case's size): the
    change test detects it and no sensor is flagged (the bank's candidate channel shows
    the actuator change once the integrated channels carry it, before confirm_s)."""
    d = simulate(params, 400, gamma=(0.25, 0.5, 0.75), onset=ONSET,
                 config=PlantConfig(seed=2))
    st = {"Q": Q_E5, "drift_aware": True, "forgetting": "change_triggered",
          "sensor_fdi": {"enabled": True}}
    flags, outs = filter_run(params, d, "dual_ekf", st)
    adapting = np.array([o.adapting for o in outs])
    k0 = int(np.searchsorted(d.t, ONSET - 1e-9))
    assert not flags.any()
    assert adapting[k0:k0 + 25].any()                     # detected within 5 s
    assert np.abs(outs[-1].gamma_hat - [0.25, 0.5, 0.75]).max() < 0.05
