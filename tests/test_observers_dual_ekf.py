"""Dual EKF (SPEC §3, Algorithm 2, eq. 4.5–4.7, 4.11): fault estimation accuracy, FDI,
recurrent derivative, forgetting without excitation, drift-aware variant, robustness."""

import dataclasses
import math

import numpy as np
import pytest

from auvftc.model.dynamics import simulate_inputs
from auvftc.observers import DriftAwareDualEKF, DualEKF, DualEKFSettings
from auvftc.observers.accuracy import (FAULT_SETS, gamma_errors, pe_input, run, settle_time,
                                       simulate)
from auvftc.model.plant import PlantConfig
from auvftc.model.vehicle import load_vehicle

P = load_vehicle()
X0 = np.array([0, 0, math.pi / 15, 0, 0, 0])
RN = np.diag([5e-2] * 3 + [1e-2] * 3) ** 2
ONSET = 10.0
T_END = 120.0
TOL = 0.02
STEPS = int(round(T_END / 0.2))


def fault_run(gamma, settings=None, seed=1, drift=0.0, u_fun=pe_input, steps=STEPS):
    data = simulate(P, steps, gamma=gamma, onset=ONSET,
                    config=PlantConfig(seed=seed, drift_sigma=drift, drift_bound=50.0),
                    u_fun=u_fun)
    res = run(DualEKF(P, settings or DualEKFSettings()), data)
    return data, res, gamma_errors(res, data)


@pytest.mark.parametrize("name", sorted(FAULT_SETS))
def test_default_estimates_loe_within_40s_and_stays(name):
    """|gamma_hat - gamma| <= 0.02 on every channel within 40 s of onset (t = 10 s) and
    until the end (120 s); no detection before onset; exactly the faulty actuators
    (gamma < 0.9) detected after onset."""
    gamma = np.array(FAULT_SETS[name])
    data, res, err = fault_run(gamma)
    assert all(s == "ok" for s in res.status)
    ts = settle_time(err, data.t, TOL, ONSET)
    assert (ts <= 40.0).all(), (name, ts)
    assert err[data.t >= ONSET + 40.0].max() <= TOL
    # gamma_hat kept in the configured range
    assert res.gamma_hat.min() >= 0.01 and res.gamma_hat.max() <= 1.2
    # FDI: nothing before onset, the faulty channels after it, never the healthy ones
    assert not res.detected[data.t < ONSET].any()
    faulty = gamma < 0.9
    np.testing.assert_array_equal(res.detected[-1], faulty)
    td = res.detection_time
    assert (td[faulty] >= ONSET).all() and (td[faulty] <= ONSET + 15.0).all(), td
    assert (td[~faulty] == -1.0).all()


def test_thesis_preset_is_too_slow_for_the_target():
    """Measured fact behind the defaults: the thesis's lambda_w = 0.999 is still about
    0.1 off 40 s after the onset of G5 (and not within 0.02 by the end of the run)."""
    data, res, err = fault_run(FAULT_SETS["G5"], DualEKFSettings.preset("thesis"))
    assert err[data.t >= ONSET + 40.0].max() > 0.05
    assert not (settle_time(err, data.t, TOL, ONSET) <= 40.0).all()


@pytest.mark.parametrize("derivative", ["recurrent", "static"])
def test_recurrent_and_static_both_converge_on_g5(derivative):
    data, res, err = fault_run(FAULT_SETS["G5"], DualEKFSettings(derivative=derivative),
                               seed=2)
    assert (settle_time(err, data.t, TOL, ONSET) <= 40.0).all()


@pytest.mark.parametrize("drift_aware", [False, True])
def test_recurrent_derivative_equals_finite_differences(drift_aware):
    """eq. 4.5–4.7 and 4.11: with the exact Jacobians of F in the sensitivity recursion,
    dx_k/dgamma and dP_k/dgamma of the filter equal central finite differences of runs
    with frozen gamma (Pw0 ~ 0); the static derivative (dKx/dgamma dropped) does not."""
    data = simulate(P, 80, gamma=(1, 1, 1), config=PlantConfig(seed=4))
    g0 = np.array([0.8, 0.7, 0.9])
    base = DualEKFSettings(Pw0=1e-12, pw_min=1e-14, lambda_w=1.0, sensitivity="exact",
                           drift_aware=drift_aware)

    def trajectory(g, derivative="recurrent"):
        obs = DualEKF(P, dataclasses.replace(base, gamma0=g, derivative=derivative))
        xs, S, dP, Ps = [], [], [], []
        for k in range(len(data.t)):
            obs.step(data.y[k], data.u[k - 1] if k else data.u[0])
            xs.append(obs.x.copy())
            S.append(obs.dx_dgamma.copy())
            dP.append(obs.dP_dgamma.copy())
            Ps.append(obs.P.copy())
        assert np.abs(obs.gamma - g).max() < 1e-6          # gamma effectively frozen
        return np.array(xs), np.array(S), np.array(dP), np.array(Ps)

    _, S, dP, _ = trajectory(g0)
    _, S_static, _, _ = trajectory(g0, "static")
    h = 1e-5
    for i in range(3):
        e = np.zeros(3)
        e[i] = h
        xp, _, _, Pp = trajectory(g0 + e)
        xm, _, _, Pm = trajectory(g0 - e)
        fd_x, fd_P = (xp - xm) / (2 * h), (Pp - Pm) / (2 * h)
        scale = np.abs(fd_x).max()
        assert np.abs(S[:, :, i] - fd_x).max() <= 1e-5 * scale
        assert np.abs(dP[:, i] - fd_P).max() <= 1e-5 * np.abs(fd_P).max()
        assert np.abs(S_static[:, :, i] - fd_x).max() > 1e-3 * scale


def test_zoh_sensitivity_is_first_order_close():
    """The default (ZOH) sensitivity recursion stays close to the exact one."""
    data = simulate(P, 80, gamma=(1, 1, 1), config=PlantConfig(seed=4))
    out = {}
    for sens in ("zoh", "exact"):
        obs = DualEKF(P, DualEKFSettings(Pw0=1e-12, pw_min=1e-14, lambda_w=1.0,
                                         sensitivity=sens))
        S = []
        for k in range(len(data.t)):
            obs.step(data.y[k], data.u[k - 1] if k else data.u[0])
            S.append(obs.dx_dgamma.copy())
        out[sens] = np.array(S)
    rel = np.abs(out["zoh"] - out["exact"]).max() / np.abs(out["exact"]).max()
    assert rel < 0.1, rel


def _weak_yaw(t):
    """PE input whose yaw moment drops to 2 % after 60 s (heading settled)."""
    u = pe_input(t)
    if t >= 60.0:
        u[2] *= 0.02
    return u


@pytest.mark.slow
def test_no_excitation_directional_forgetting_holds_estimate():
    """SPEC §3 last bullet: once N is barely used, uniform forgetting inflates Pw_33
    (windup) and gamma_3 wanders off on noise; directional forgetting keeps Pw_33 and
    gamma_3 where the data left them."""
    gamma = FAULT_SETS["G5"]
    steps = int(300 / 0.2)
    after = slice(int(60 / 0.2), None)
    d_dir, r_dir, e_dir = fault_run(gamma, DualEKFSettings(), u_fun=_weak_yaw, steps=steps)
    d_uni, r_uni, e_uni = fault_run(gamma, DualEKFSettings(forgetting="uniform"),
                                    u_fun=_weak_yaw, steps=steps)
    k60 = int(60 / 0.2)
    assert e_dir[after].max() <= TOL                            # all channels held/tracked
    assert r_dir.Pw_diag[after, 2].max() < 5 * r_dir.Pw_diag[k60, 2]
    assert r_uni.Pw_diag[after, 2].max() > 100 * r_uni.Pw_diag[k60, 2]
    assert e_uni[after, 2].max() > 0.1                          # windup: gamma_3 lost
    assert r_uni.Pw_diag.max() <= 1.0 + 1e-12                   # the cap pw_max = 1 holds


def test_drift_aware_variant_under_drift():
    """Drift sigma 1 N/sqrt(s), bound 50 N, G5 from 10 s, same seeded data for both.

    The plain dual EKF mistakes the drift force for loss of effectiveness; the
    drift-aware one estimates it. Stated bound for the drift-aware filter under drift:
    |gamma_hat - gamma| <= 0.03 from onset + 40 s on (measured worst 0.018-0.021 over
    seeds and G1-G6); without drift it meets the 0.02 target like the plain filter."""
    g = FAULT_SETS["G5"]
    late = None
    errs = {}
    for drift in (0.0, 1.0):
        data = simulate(P, STEPS, gamma=g, onset=ONSET,
                        config=PlantConfig(seed=1, drift_sigma=drift, drift_bound=50.0))
        late = data.t >= ONSET + 40.0
        for label, obs in (("plain", DualEKF(P)), ("aware", DriftAwareDualEKF(P))):
            res = run(obs, data)
            errs[label, drift] = gamma_errors(res, data)[late].max()
            if label == "aware":
                assert not res.detected[data.t < ONSET].any()
                if drift:
                    d_err = res.d_hat[late, :2] - data.d_c[late, :2]
                    assert np.sqrt(np.mean(d_err ** 2)) < 5.0     # drift force tracked [N]
    assert errs["plain", 1.0] > 0.05                 # plain: degraded by drift
    assert errs["aware", 1.0] <= 0.03                # drift-aware: stated bound
    assert errs["aware", 1.0] < errs["plain", 1.0] / 3
    assert errs["aware", 0.0] <= TOL and errs["plain", 0.0] <= TOL


def test_gamma_clamped_to_configured_range():
    """A fault below the range: gamma_hat stops at gamma_min."""
    st = DualEKFSettings(gamma_min=0.3, gamma_max=1.1)
    data, res, _ = fault_run((0.1, 1.0, 1.0), st, steps=300)
    assert res.gamma_hat[:, 0].min() >= 0.3 and res.gamma_hat.max() <= 1.1
    assert res.gamma_hat[-1, 0] == pytest.approx(0.3, abs=0.01)


def test_nan_measurement_keeps_weights_and_detection_state():
    data, _, _ = fault_run(FAULT_SETS["G4"], steps=150)
    obs = DualEKF(P)
    for k in range(120):
        obs.step(data.y[k], data.u[k - 1] if k else data.u[0])
    before = (obs.gamma.copy(), obs.P_gamma.copy(), obs.dx_dgamma.copy(), obs.dP_dgamma.copy(),
              obs.fault_detected, obs.detection_time)
    y = data.y[120].copy()
    y[0] = np.nan
    out = obs.step(y, data.u[119])
    assert not out.ok and "y[0]" in out.status
    np.testing.assert_array_equal(obs.gamma, before[0])
    np.testing.assert_array_equal(obs.P_gamma, before[1])
    np.testing.assert_array_equal(obs.dx_dgamma, before[2])
    np.testing.assert_array_equal(obs.dP_dgamma, before[3])
    assert (obs.fault_detected, obs.detection_time) == before[4:]
    assert out.fault_detected == before[4] and out.detection_time == before[5]
    assert all(math.isfinite(v) for v in out.detection_time)


def _check_cov(M):
    assert np.isfinite(M).all()
    np.testing.assert_array_equal(M, M.T)
    assert np.linalg.eigvalsh(M).min() > 0


@pytest.mark.slow
def test_100k_steps_dual_ekf_covariances_stay_symmetric_pd():
    """100,000 dual-EKF steps (default settings, recurrent derivative) near rest with
    noise and a small random input (weak, intermittent excitation)."""
    K = 100_000
    rng = np.random.default_rng(5)
    u = np.repeat(rng.standard_normal((K // 50, 3)) * [20.0, 20.0, 3.0], 50, axis=0)
    x = np.vstack([X0, simulate_inputs(P, X0, u[:-1], 0.2, substeps=2)])
    y = x + rng.standard_normal((K, 6)) * np.sqrt(np.diag(RN))
    obs = DualEKF(P)
    for k in range(K):
        out = obs.step(y[k], u[k - 1] if k else u[0])
        if k % 5000 == 0:
            assert out.ok, out.status
            _check_cov(obs.P)
            _check_cov(obs.P_gamma)
            assert np.isfinite(obs.dx_dgamma).all() and np.isfinite(obs.dP_dgamma).all()
    assert out.ok
    _check_cov(obs.P)
    _check_cov(obs.P_gamma)
    assert np.linalg.eigvalsh(obs.P_gamma).max() <= 1.0 + 1e-12
    assert not any(out.fault_detected)
    assert np.abs(out.gamma_hat - 1.0).max() < 0.1
