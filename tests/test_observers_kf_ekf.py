"""KF and EKF (SPEC §3, Algorithm 1; appendix A lines 62–121) and the common interface."""

import math

import numpy as np
from thesis_reference import appendix_A_B
import pytest
import scipy.linalg
from scipy.stats import chi2

from auvftc.model.dynamics import simulate_inputs, wrap_angle
from auvftc.errors import InputError
from auvftc.observers import (EKF, KF, DualEKF, EKFSettings, KFSettings, ObserverOutput,
                              make_observer)
from auvftc.observers.accuracy import nees, pe_input, run, simulate
from auvftc.model.plant import PlantConfig
from auvftc.model.vehicle import load_vehicle

P = load_vehicle()
RN = np.diag([5e-2] * 3 + [1e-2] * 3) ** 2
X0 = np.array([0, 0, math.pi / 15, 0, 0, 0])


# -- KF -------------------------------------------------------------------------------
thesis_A_B = appendix_A_B


@pytest.mark.parametrize("q_mode", ["continuous", "discrete"])
def test_kf_matches_hand_computed_linear_kf(q_mode):
    Ts = 0.2
    x_lin = np.array([0.5, -0.3, 0.4, 0.3, 0.1, 0.05])
    u_lin = np.array([60.0, 10.0, 2.0])
    Q = np.diag([1e-4] * 3 + [1e-5] * 3)
    st = KFSettings(x0=x_lin, u0=u_lin, Q=Q, q_mode=q_mode, wrap_heading=False)
    kf = KF(P, st)
    # hand-computed model: thesis matrices, c2d via the augmented exponential
    A, B = thesis_A_B(x_lin)
    E = scipy.linalg.expm(np.block([[A, B], [np.zeros((3, 9))]]) * Ts)
    Ad, Bd = E[:6, :6], E[:6, 6:]
    np.testing.assert_allclose(kf.Ad, Ad, atol=1e-13)
    np.testing.assert_allclose(kf.Bd, Bd, atol=1e-13)
    Qd = Q if q_mode == "discrete" else (Ad @ Q @ Ad.T + Q) * Ts / 2
    # data from the linear model itself (so the KF is the optimal filter for it)
    rng = np.random.default_rng(7)
    K_steps = 150
    us = np.array([u_lin + [40 * math.sin(0.3 * k), 30 * math.cos(0.2 * k), 5 * math.sin(0.5 * k)]
                   for k in range(K_steps)])
    xt = x_lin + 0.1
    x, Pm = x_lin.copy(), np.eye(6)
    for k in range(K_steps):
        if k > 0:
            xt = Ad @ (xt - x_lin) + Bd @ (us[k - 1] - u_lin) + x_lin
        y = xt + rng.standard_normal(6) * np.sqrt(np.diag(RN))
        if k > 0:  # hand-computed recursion
            x = Ad @ (x - x_lin) + Bd @ (us[k - 1] - u_lin) + x_lin
            Pm = Ad @ Pm @ Ad.T + Qd
        Kg = Pm @ np.linalg.inv(Pm + RN)
        x = x + Kg @ (y - x)
        Pm = (np.eye(6) - Kg) @ Pm
        out = kf.step(y, us[k - 1] if k > 0 else u_lin)
        assert out.ok
        np.testing.assert_allclose(out.x_hat, x, rtol=0, atol=1e-10)
        np.testing.assert_allclose(kf.P, Pm, rtol=0, atol=1e-12)


# -- EKF accuracy and consistency -------------------------------------------------------
@pytest.fixture(scope="module")
def ekf_runs():
    """Seeded plant data (SPEC §7 x(0), noise Rn, 1000 steps, PE input) and EKF runs."""
    out = []
    for seed in (0, 1):
        data = simulate(P, 1000, gamma=(1, 1, 1), config=PlantConfig(seed=seed))
        out.append((data, run(EKF(P, EKFSettings()), data)))
    return out


def test_ekf_rms_below_measurement_noise(ekf_runs):
    for data, res in ekf_runs:
        assert all(s == "ok" for s in res.status)
        np.testing.assert_array_equal(data.x[0], X0)
        e = res.x_hat - data.x
        rms = np.sqrt(np.mean(e[1:] ** 2, axis=0))
        assert rms[0] < 0.05 and rms[1] < 0.05, rms          # target: below 0.05 m
        assert rms[0] < 0.01 and rms[1] < 0.01, rms          # measured ~0.005 m
        assert (rms < np.sqrt(np.diag(RN))).all(), rms       # every state beats its sensor
        assert np.abs(data.u).max(axis=0).tolist() <= P.tau_max.tolist()


def test_ekf_nees_consistent_with_matched_noise():
    """NEES check where the truth follows the filter's noise model.

    The plant gets a body-frame process force (std 2, 2, 0.5 N/N/N·m, held per sample)
    and the filter the equivalent continuous intensity Q = M^-1 diag(std^2 Ts) M^-T in the
    velocity block. Criterion: the fraction of samples whose NEES lies inside the per-step
    two-sided 95 % chi-square(6) band must be >= 0.9. The time-averaged bound for 6 K
    independent dof is not used because consecutive estimation errors are strongly
    correlated (the effective number of independent samples is far below K), which makes
    that band too narrow (measured means 5.1–6.5 over seeds, band [5.72, 6.29]).
    """
    std = np.array([2.0, 2.0, 0.5])
    Q = np.zeros((6, 6))
    Q[3:, 3:] = P.M_inv @ np.diag(std ** 2 * 0.2) @ P.M_inv.T
    lo, hi = chi2.ppf(0.025, 6), chi2.ppf(0.975, 6)
    for seed in (0, 1, 2):
        data = simulate(P, 1000, gamma=(1, 1, 1),
                        config=PlantConfig(seed=seed, process_std=std))
        res = run(EKF(P, EKFSettings(Q=Q)), data)
        v = nees(res, data)[1:]
        frac = np.mean((v >= lo) & (v <= hi))
        assert frac >= 0.9, (seed, frac, v.mean())
        assert 3.0 < v.mean() < 9.0, v.mean()   # gross check: neither far off nor trivial


def test_ekf_tracks_through_heading_wrap():
    """Measured heading in (-pi, pi] while the estimate is continuous: wrapped innovation."""
    data = simulate(P, 400, gamma=(1, 1, 1), config=PlantConfig(seed=3),
                    u_fun=lambda t: np.array([50.0, 0.0, 60.0]))
    assert data.x[-1, 2] > 3 * math.pi          # several turns
    y = data.y.copy()
    y[:, 2] = wrap_angle(y[:, 2])
    res = run(EKF(P), type(data)(data.t, data.x, y, data.u, data.gamma, data.d_c))
    err = wrap_angle(res.x_hat[:, 2] - data.x[:, 2])
    assert np.sqrt(np.mean(err[1:] ** 2)) < 0.02
    assert np.abs(res.x_hat[1:, :2] - data.x[1:, :2]).max() < 0.1


def test_first_sample_is_update_only():
    ekf = EKF(P, EKFSettings(P0=1.0))
    y = X0 + np.array([0.1, -0.1, 0.05, 0.02, 0.0, -0.01])
    out = ekf.step(y, [1e3, 1e3, 1e3])   # u is not used at t_0
    K = np.diag(1.0 / (1.0 + np.diag(RN)))
    np.testing.assert_allclose(out.x_hat, X0 + K @ (y - X0), atol=1e-14)
    assert out.t == 0.0 and out.k == 0
    out2 = ekf.step(y, [0, 0, 0])
    assert out2.t == pytest.approx(0.2) and out2.k == 1


# -- interface contract and robustness -----------------------------------------------------
@pytest.mark.parametrize("kind", ["kf", "ekf", "dual_ekf", "dual_ekf_drift"])
def test_output_contract(kind):
    obs = make_observer(kind, P)
    y = X0 + 0.01
    out = obs.step(y, [4, 4, 0])
    out = obs.step(y, [4, 4, 0])
    assert isinstance(out, ObserverOutput) and out.status == "ok"
    for name, shape in (("x_hat", (6,)), ("gamma_hat", (3,)), ("P_diag", (6,)),
                        ("Pw_diag", (3,)), ("d_hat", (3,))):
        a = getattr(out, name)
        assert a.shape == shape and a.dtype == float and np.isfinite(a).all(), name
        assert not a.flags.writeable, name
    assert isinstance(out.innovation_norm, float) and out.innovation_norm >= 0
    assert len(out.fault_detected) == 3 and all(isinstance(b, bool) for b in out.fault_detected)
    assert out.detection_time == (-1.0, -1.0, -1.0)
    assert 0 < out.step_time < 0.05
    with pytest.raises(Exception):
        out.status = "changed"
    if kind in ("kf", "ekf"):
        np.testing.assert_array_equal(out.gamma_hat, [1, 1, 1])
        np.testing.assert_array_equal(out.Pw_diag, [0, 0, 0])
    if kind != "dual_ekf_drift":
        np.testing.assert_array_equal(out.d_hat, [0, 0, 0])
    obs.reset()
    again = obs.step(y, [4, 4, 0])
    assert again.k == 0


@pytest.mark.parametrize("kind", ["kf", "ekf", "dual_ekf", "dual_ekf_drift"])
@pytest.mark.parametrize("bad", ["y_nan", "y_inf", "u_nan", "u_inf"])
def test_non_finite_input_holds_last_good_estimate(kind, bad):
    obs = make_observer(kind, P)
    for k in range(5):
        good = obs.step(X0 + 0.01 * k, pe_input(0.2 * k))
    x_before, P_before = obs.x.copy(), obs.P.copy()
    gamma_before = getattr(obs, "gamma", np.ones(3)).copy()          # dual EKF only
    P_gamma_before = getattr(obs, "P_gamma", np.zeros((3, 3))).copy()
    y, u = X0 + 0.05, np.array([10.0, 10.0, 1.0])
    if bad.startswith("y"):
        y[2] = np.nan if bad == "y_nan" else np.inf
    else:
        u[1] = np.nan if bad == "u_nan" else -np.inf
    out = obs.step(y, u)
    assert out.status != "ok" and not out.ok
    assert ("y[2]" if bad.startswith("y") else "u[1]") in out.status
    np.testing.assert_array_equal(out.x_hat, good.x_hat)
    np.testing.assert_array_equal(obs.P, P_before)
    np.testing.assert_array_equal(obs.x, x_before)
    np.testing.assert_array_equal(out.gamma_hat, good.gamma_hat)
    np.testing.assert_array_equal(getattr(obs, "gamma", np.ones(3)), gamma_before)
    np.testing.assert_array_equal(getattr(obs, "P_gamma", np.zeros((3, 3))), P_gamma_before)
    assert kind.startswith("dual") == hasattr(obs, "gamma") == hasattr(obs, "P_gamma")
    assert out.innovation_norm == -1.0
    for v in (out.x_hat, out.gamma_hat, out.P_diag, out.Pw_diag, out.d_hat):
        assert np.isfinite(v).all()
    assert out.t == pytest.approx(1.0)       # the sample clock advanced
    nxt = obs.step(X0 + 0.05, [10.0, 10.0, 1.0])
    assert nxt.ok and np.isfinite(nxt.x_hat).all()


def test_wrong_shape_raises():
    ekf = EKF(P)
    with pytest.raises(InputError, match="'y'"):
        ekf.step(np.zeros(5), np.zeros(3))
    with pytest.raises(InputError, match="'u'"):
        ekf.step(np.zeros(6), np.zeros(4))


def test_numerical_failure_is_reported_not_raised():
    """A state so large that the model overflows: status says so, estimate held."""
    obs = DualEKF(P)
    obs.step(X0, [0, 0, 0])
    held = obs.x.copy()
    out = obs.step(np.array([0, 0, 0, 1e200, 1e200, 1e200]), [0, 0, 0])
    assert not out.ok and np.isfinite(out.x_hat).all()
    np.testing.assert_array_equal(obs.x, held)


def _check_cov(M):
    assert np.isfinite(M).all()
    np.testing.assert_array_equal(M, M.T)
    assert np.linalg.eigvalsh(M).min() > 0


@pytest.mark.slow
def test_100k_steps_ekf_covariance_stays_symmetric_pd():
    """100,000 EKF steps (5.6 h of data) with noise and a small random input."""
    K = 100_000
    rng = np.random.default_rng(11)
    u = np.repeat(rng.standard_normal((K // 50, 3)) * [20.0, 20.0, 3.0], 50, axis=0)
    x = np.vstack([X0, simulate_inputs(P, X0, u[:-1], 0.2, substeps=2)])
    y = x + rng.standard_normal((K, 6)) * np.sqrt(np.diag(RN))
    ekf = EKF(P)
    for k in range(K):
        out = ekf.step(y[k], u[k - 1] if k else u[0])
        if k % 5000 == 0:
            assert out.ok
            _check_cov(ekf.P)
    assert out.ok
    _check_cov(ekf.P)
    assert np.abs(out.x_hat - x[-1]).max() < 0.05


def test_expm_small_matches_scipy():
    from auvftc.observers.base import expm_small
    rng = np.random.default_rng(2)
    for n in (6, 9, 27, 35):
        for scale in (1e-3, 0.1, 1.0, 5.0, 100.0):
            Z = rng.standard_normal((n, n)) * scale / math.sqrt(n)
            ref = scipy.linalg.expm(Z)
            assert np.abs(expm_small(Z) - ref).max() <= 1e-12 * np.abs(ref).max()


@pytest.mark.parametrize("kind", ["ekf", "dual_ekf", "dual_ekf_drift"])
def test_coupled_mass_vehicle(kind):
    """The thesis_text vehicle (coupled M, m23 != 0): small input, estimates stay good."""
    pt = load_vehicle("thesis_text")
    data = simulate(pt, 300, gamma=(1, 1, 1), config=PlantConfig(seed=2),
                    u_fun=lambda t: pe_input(t, scale=(0.01, 0.01, 0.01)))
    res = run(make_observer(kind, pt), data)
    assert all(s == "ok" for s in res.status)
    e = res.x_hat - data.x
    rms = np.sqrt(np.mean(e[1:] ** 2, axis=0))
    assert rms[0] < 0.05 and rms[1] < 0.05, rms
