"""The aiding sensors in the observers (observers.aiding; docs/sensor_faults.md §4): the
retrodicted fix model, the fusion, the gyro heading's bias filter and rate test, the
compass-gyro disagreement, and the EKF / dual EKF / their FMUs with the suite."""

import math

import numpy as np
import pytest

from auvftc.errors import ConfigError, InputError
from auvftc.fmi.host import OK, FMUInstance
from auvftc.model.aiding import AidingSample
from auvftc.model.plant import Plant, PlantConfig
from auvftc.model.vehicle import load_vehicle
from auvftc.observers import make_observer, settings_for
from auvftc.observers.aiding import AidingFilter, AidingSettings, fix_model
from auvftc.observers.dual_ekf import DualEKF
from auvftc.observers.ekf import EKF

TS = 0.2
STATES = ["x", "y", "psi", "u", "v", "r"]
INPUTS = ["X", "Y", "N"]
#: E5's state noise (scenarios/e5_sensor.toml)
Q_E5 = [2.5e-5, 2.5e-5, 2.5e-6, 1e-6, 1e-6, 1e-6]


def command(t):
    return np.array([5.0 + 3.0 * math.sin(0.02 * t), 2.0 * math.sin(0.05 * t),
                     0.5 * math.cos(0.03 * t)])


def closed_run(obs, steps, seed=1, drift=0.0, y_fault=None, aid_fault=None, plant_kw=None):
    """The plant with its suite on, open-loop command, the observer fed y and aid (both
    optionally faulted: y_fault(t, y, state) -> y, aid_fault(t, aid) -> aid); returns the
    plant's true states, the outputs."""
    p = load_vehicle()
    plant = Plant(p, PlantConfig(seed=seed, aiding=True, drift_sigma=drift, **(plant_kw or {})))
    truth, outs, memo = [], [], {}
    for k in range(steps):
        t = k * TS
        tau = command(t)
        y = plant.y.copy() if y_fault is None else y_fault(t, plant.y.copy(), memo)
        aid = plant.aid if aid_fault is None else aid_fault(t, plant.aid)
        outs.append(obs.step(y, tau, aid))
        truth.append(plant.x.copy())
        plant.step(tau, TS)
    return np.array(truth), outs


def freeze_x(onset):
    def fault(t, y, memo):
        if t >= onset - 1e-9:
            memo.setdefault("x", y[0])
            y[0] = memo["x"]
        return y
    return fault


# -- the fix's measurement model ----------------------------------------------------------

def test_fix_model_at_age_zero_is_the_position():
    x = np.array([3.0, -2.0, 0.7, 0.4, -0.1, 0.02, 1.0, 2.0])
    h, H = fix_model(x, 0.0)
    assert h.tolist() == [3.0, -2.0]
    assert np.array_equal(H, np.eye(2, 8))


def test_fix_model_retrodicts_the_kinematics():
    """For constant nu and r the position a seconds earlier is on an arc; the mid-point
    rule takes its chord, off by |nu| a (r a)^2 / 24 (1.8e-5 m here, with r = 0.05 rad/s
    five times E5's), and its Jacobian is the derivative."""
    x = np.array([3.0, -2.0, 0.7, 0.8, -0.2, 0.05])
    a = 0.6
    # exact backward integration of eta_dot = R(psi) nu with psi(t) = psi - r s
    s = np.linspace(0.0, a, 20001)
    psi = x[2] - x[5] * s
    dx = np.trapezoid(np.cos(psi) * x[3] - np.sin(psi) * x[4], s)
    dy = np.trapezoid(np.sin(psi) * x[3] + np.cos(psi) * x[4], s)
    h, H = fix_model(x, a)
    chord = np.hypot(*(np.array([x[0] - dx, x[1] - dy]) - h))
    assert chord == pytest.approx(np.hypot(0.8, 0.2) * a * (x[5] * a) ** 2 / 24, rel=0.02)
    assert abs(h[0] - (x[0] - a * x[3] * math.cos(x[2]))) > 1e-3    # not the naive rule
    eps = 1e-6
    for j in range(6):
        d = np.zeros(6)
        d[j] = eps
        num = (fix_model(x + d, a)[0] - fix_model(x - d, a)[0]) / (2 * eps)
        assert np.allclose(H[:, j], num, atol=1e-8), j


# -- settings --------------------------------------------------------------------------

def test_settings_are_validated_and_off_by_default():
    assert not AidingSettings().enabled
    with pytest.raises(ConfigError, match="aiding.fix_std"):
        AidingSettings(fix_std=-1.0)
    with pytest.raises(ConfigError, match="aiding.fix_gate_alpha"):
        AidingSettings(fix_gate_alpha=0.0)
    with pytest.raises(ConfigError, match="unknown key 'fix'"):
        settings_for("ekf", {"aiding": {"fix": 1}})
    with pytest.raises(ConfigError, match="the KF does not fuse"):
        settings_for("kf", {"aiding": {"enabled": True}})


def test_without_the_setting_the_aid_is_ignored_bit_for_bit():
    p = load_vehicle()
    a, b = EKF(p), EKF(p)
    plant = Plant(p, PlantConfig(seed=2, aiding=True))
    for k in range(50):
        tau = command(k * TS)
        oa, ob = a.step(plant.y, tau), b.step(plant.y, tau, plant.aid)
        assert np.array_equal(oa.x_hat, ob.x_hat) and np.array_equal(oa.P_diag, ob.P_diag)
        assert ob.aiding_fault == (False, False) and ob.heading2_bias_hat == 0.0
        plant.step(tau, TS)


def test_a_malformed_aid_is_an_input_error():
    obs = EKF(load_vehicle(), {"aiding": {"enabled": True}})
    with pytest.raises(InputError, match="'aid' must be an AidingSample"):
        obs.step(np.zeros(6), np.zeros(3), (1.0, 2.0))


# -- fusion in closed form ---------------------------------------------------------------

X7, P7 = np.zeros(7), np.eye(7)


def filt(**kw):
    st = AidingSettings(enabled=True, **kw)
    return AidingFilter(st, np.diag(Q_E5), 0.05 ** 2, 0.01 ** 2, TS)


def test_a_fix_is_a_kalman_update_of_the_position():
    """A fix of age 0 with a diagonal prior: x+ = x + P/(P + R) (z - x) per axis."""
    af = filt(fix_std=0.3)
    st = af.initial()._replace(flags=(False, True))          # gyro heading out
    x, P = np.zeros(6), np.diag([0.09, 0.04, 0.01, 1e-4, 1e-4, 1e-4])
    aid = AidingSample(0.5, -0.4, 10.0, True, math.nan)
    x1, P1, d2 = af.fuse(x, P, aid, 10.0, st)
    assert np.allclose(x1[:2], [0.5 * 0.09 / 0.18, -0.4 * 0.04 / 0.13], rtol=1e-12)
    assert np.allclose(np.diag(P1)[:2], [0.09 * 0.09 / 0.18, 0.04 * 0.09 / 0.13], rtol=1e-12)
    assert math.isclose(d2, 0.25 / 0.18 + 0.16 / 0.13, rel_tol=1e-12)


def test_outliers_and_stale_or_invalid_fixes_are_not_fused():
    af = filt()
    st = af.initial()._replace(flags=(False, True))
    x, P = np.zeros(6), np.diag([0.01] * 6)
    for aid, t in ((AidingSample(3.0, 0.0, 10.0, True, math.nan), 10.0),       # outlier
                   (AidingSample(0.1, 0.0, 1.0, True, math.nan), 10.0),        # 9 s old
                   (AidingSample(0.1, 0.0, 10.0, False, math.nan), 10.0)):     # not new
        x1, P1, _ = af.fuse(x, P, aid, t, st)
        assert np.array_equal(x1, x) and np.array_equal(P1, P)
    bad = AidingSample(3.0, 0.0, 10.0, True, math.nan)
    st2 = af.advance(st, bad, 10.0, 0.0, 0.0, True, True, af.fuse(x, P, bad, 10.0, st)[2],
                     X7, P7)
    assert st2.flags[0] and st2.fix_rejected == 1 and st2.flag_time[0] == 10.0


def test_a_lost_fix_is_flagged_after_the_timeout_and_cleared_by_the_next():
    af = filt(fix_timeout_s=3.0)
    st = af.initial()
    good = AidingSample(0.0, 0.0, 0.0, True, 0.0)
    st = af.advance(st, good, 0.0, 0.0, 0.0, True, True, 0.5, X7, P7)
    for k in range(1, 20):
        t = k * TS
        st = af.advance(st, good._replace(fix_valid=False), t, 0.0, 0.0, True, True, math.nan,
                        X7, P7)
        assert st.flags[0] == (t > 3.0 + 1e-9), t
    st = af.advance(st, good._replace(fix_t=4.0), 4.0, 0.0, 0.0, True, True, 0.5, X7, P7)
    assert not st.flags[0] and st.flag_time[0] == pytest.approx(3.2)


def test_the_bias_state_converges_to_the_gyro_headings_bias():
    """The plant's gyro heading starts 0.006 rad off (heading2_bias0) and walks; the
    filter's bias state follows it within its own 4 sd, and that sd is of the order of
    the scalar steady state sqrt(q (heading2_std^2 + R_psi)) / ... (< 3e-3 rad)."""
    obs = dual(kernel="reference")
    p = load_vehicle()
    plant = Plant(p, PlantConfig(seed=7, aiding=True, heading2_bias0=0.006))
    for k in range(1000):
        tau = command(k * TS)
        out = obs.step(plant.y, tau, plant.aid)
        plant.step(tau, TS)
    sd = math.sqrt(obs.P[-1, -1])
    assert sd < 3e-3
    assert abs(out.heading2_bias_hat - plant.aid_bias) < 4 * sd, (out.heading2_bias_hat,
                                                                  plant.aid_bias, sd)
    assert abs(out.heading2_bias_hat) > 0.003            # it moved from its prior mean 0


# -- the gyro heading's tests in a run -------------------------------------------------

def dual(aiding=True, **kw):
    return DualEKF(load_vehicle(), {"Q": Q_E5, "drift_aware": True,
                                    "forgetting": "change_triggered",
                                    "change_direction": "loss",
                                    "sensor_fdi": {"enabled": True},
                                    "aiding": {"enabled": aiding}, **kw})


def test_gyro_drift_is_flagged_within_seconds_and_a_healthy_run_is_not():
    def drift(t, aid):
        return aid._replace(heading2=aid.heading2 + 0.02 * max(0.0, t - 40.0))
    _, outs = closed_run(dual(), 300, aid_fault=drift)
    t_flag = outs[-1].aiding_detection_time[1]
    assert 40.0 < t_flag <= 44.0, t_flag
    assert outs[-1].sensor_fault == (False,) * 6          # the compass is not blamed
    _, healthy = closed_run(dual(), 300)
    assert not any(any(o.aiding_fault) for o in healthy)
    assert not any(any(o.sensor_fault) for o in healthy)


def test_a_compass_bias_is_taken_for_the_compass_and_explains_the_innovations():
    """With the gyro heading the heading estimate ignores a biased compass, the compass is
    flagged and the change test takes no actuator change (docs/sensor_faults.md §4)."""
    def bias(t, y, memo):
        y[2] += 0.1 if t >= 40.0 - 1e-9 else 0.0
        return y
    truth, outs = closed_run(dual(), 400, seed=2, y_fault=bias)
    assert outs[-1].sensor_fault[2] and not outs[-1].aiding_fault[1]
    assert 40.0 < outs[-1].sensor_detection_time <= 45.0
    psi_err = np.array([o.x_hat[2] for o in outs[250:]]) - truth[250:, 2]
    assert np.max(np.abs(psi_err)) < 0.02
    assert not any(o.adapting for o in outs[220:])            # no change detection


def test_the_fix_holds_x_when_the_x_sensor_freezes():
    """x freeze from 60 s, drift 1 N/sqrt(s): without the fix x is dead-reckoned (posterior
    sd ~0.09 m at 200 s), with it the filter's own sd stays near the fix's bound
    (~0.044 m) and its error too."""
    err, sd = {}, {}
    for aiding in (False, True):
        truth, outs = closed_run(dual(aiding, kernel="reference"), 1000, drift=1.0,
                                 y_fault=freeze_x(60.0))
        assert outs[-1].sensor_fault[0]
        err[aiding] = np.mean(np.abs([o.x_hat[0] for o in outs[900:]] - truth[900:, 0]))
        sd[aiding] = math.sqrt(outs[-1].P_diag[0])
    assert sd[True] < 0.06 < 0.075 < sd[False], sd
    assert err[True] < 0.03 and err[True] < 0.5 * err[False], err


def test_the_ekf_fuses_the_suite_too():
    """The EKF with the suite: with E5's state noise the heading error falls well below
    the compass-limited one; with the Chapter 3 state noise (a model trusted 100x more,
    heading error 2.7e-4 rad) the gyro heading does not make it worse -- its bias is a
    state, not a white error (observers.aiding)."""
    for Q, better in ((Q_E5, 0.6), (None, 1.05)):
        rms = {}
        for aiding in (False, True):
            table = {"aiding": {"enabled": aiding}, **({"Q": Q} if Q else {})}
            truth, outs = closed_run(EKF(load_vehicle(), table), 600, seed=3)
            e = np.array([o.x_hat[2] for o in outs[300:]]) - truth[300:, 2]
            rms[aiding] = float(np.sqrt(np.mean(e ** 2)))
        assert rms[True] < better * rms[False], (Q, rms)


# -- the FMU --------------------------------------------------------------------------

@pytest.mark.parametrize("fmu_name, kind", [("ExtendedKalmanFilter", "ekf"), ("DualEKF", "dual_ekf")])
def test_observer_fmu_fuses_the_suite_as_the_library(fmu_path, fmu_name, kind):
    table = {"Q": Q_E5, "aiding": {"enabled": True}}
    if kind == "dual_ekf":
        table["kernel"] = "reference"
    obs = make_observer(kind, load_vehicle(), settings_for(kind, table))
    from auvftc.config import toml_dumps
    fmu = FMUInstance(fmu_path(fmu_name), "obs")
    p = load_vehicle()
    plant = Plant(p, PlantConfig(seed=5, aiding=True))
    try:
        assert fmu.initialize({"settings": toml_dumps(table)}) == OK, fmu.messages()
        names = [f"x_hat.{s}" for s in STATES] + ["heading2_bias_hat"]
        u = np.zeros(3)
        for k in range(60):
            aid = plant.aid
            fmu.set({**{f"y.{s}": v for s, v in zip(STATES, plant.y)},
                     **{f"u.{n}": v for n, v in zip(INPUTS, u)},
                     "fix.x": aid.fix_x, "fix.y": aid.fix_y, "fix.t": aid.fix_t,
                     "fix.valid": aid.fix_valid, "heading2": aid.heading2})
            assert fmu.do_step(TS, k * TS) == OK, k
            out = obs.step(plant.y, u, aid)
            assert fmu.get(names) == [*out.x_hat.tolist(), out.heading2_bias_hat], k
            u = command(k * TS)
            plant.step(u, TS)
        assert out.heading2_bias_hat != 0.0
    finally:
        fmu.terminate()
