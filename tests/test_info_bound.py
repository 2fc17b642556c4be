"""The information bound of a run (auvftc.observers.info_bound): a Kalman filter on the
true model with the fault known (SPEC §1, §12), against independent references."""

import math
import time

import numpy as np
import pytest
import scipy.linalg

from auvftc.errors import ConfigError, InputError
from auvftc.model.disturbances import MEAS_STD_THESIS
from auvftc.model.dynamics import f, integrate, jacobians, simulate_inputs
from auvftc.model.vehicle import load_vehicle
from auvftc.observers.info_bound import (SensorModel, bound_abs, delayed_kalman_covariances,
                                         discretise, information_bound)

P = load_vehicle()
STD = np.array(MEAS_STD_THESIS)
TS = 0.2


def _sensors(n1, off=(), k0=0, **kw):
    use = np.ones((n1, 6), dtype=bool)
    for c in off:
        use[k0:, c] = False
    return SensorModel(meas_std=STD, use=use, scale=np.ones((n1, 6)), **kw)


# ---- closed forms ---------------------------------------------------------------------

def test_random_walk_observed_with_noise_reaches_the_riccati_steady_state():
    """x_k+1 = x_k + w, Q = q; y = x + v, R = r: the posterior variance tends to
    P+ = (-q + sqrt(q^2 + 4 q r)) / 2 (the scalar discrete Riccati fixed point)."""
    q, r, K = 0.3, 2.0, 200
    phis, Qs = np.ones((K, 1, 1)), np.full((K, 1, 1), q)
    meas = [(np.eye(1), np.array([r]))] * (K + 1)
    Pk = delayed_kalman_covariances(phis, Qs, np.array([[5.0]]), meas)
    ref = 0.5 * (-q + math.sqrt(q * q + 4.0 * q * r))
    assert abs(Pk[-1, 0, 0] - ref) <= 1e-12 * ref
    # first step by hand: prior 5, one update
    assert abs(Pk[0, 0, 0] - 5.0 * r / (5.0 + r)) <= 1e-14


def _still_vehicle(K):
    """At rest with known (zero-variance) heading and velocities and no noise: x stays
    exactly constant, so each x measurement is one more look at one number."""
    x = np.zeros((K + 1, 6))
    tau = np.zeros((K, 3))
    P0 = np.diag([STD[0] ** 2, 0, 0, 0, 0, 0])
    return x, tau, P0


def test_a_constant_state_observed_n_times_has_sd_sigma_over_sqrt_n():
    K = 40
    x, tau, P0 = _still_vehicle(K)
    sens = _sensors(K + 1, off=(1, 2, 3, 4, 5))
    res = information_bound(P, x, tau, TS, sensors=sens, P0=P0)
    n = np.arange(K + 1) + 2                        # the prior counts as one look
    np.testing.assert_allclose(res.sd[:, 0], STD[0] / np.sqrt(n), rtol=1e-12)
    # noise x5 on some samples, channel off on others: information adds up per look
    scale = np.ones((K + 1, 6))
    scale[10:20, 0] = 5.0
    use = sens.use.copy()
    use[25:30, 0] = False
    sens2 = SensorModel(meas_std=STD, use=use, scale=scale)
    info = 1.0 / STD[0] ** 2 + np.cumsum(use[:, 0] / (STD[0] * scale[:, 0]) ** 2)
    res2 = information_bound(P, x, tau, TS, sensors=sens2, P0=P0)
    np.testing.assert_allclose(res2.sd[:, 0], 1.0 / np.sqrt(info), rtol=1e-12)


def test_a_delayed_fix_counts_only_from_its_delivery():
    """A fix valid at m = 5 delivered at d = 9 (and one with zero latency at 12): before d
    the bound is that without the fix, from d on the fix's information is added."""
    K = 20
    x, tau, P0 = _still_vehicle(K)
    use = np.zeros((K + 1, 6), dtype=bool)
    use[:, 0] = True
    fix_std = 0.3
    sens = SensorModel(meas_std=STD, use=use, scale=np.ones((K + 1, 6)),
                       fixes=((5, 9), (12, 12)), fix_std=fix_std)
    res = information_bound(P, x, tau, TS, sensors=sens, P0=P0)
    k = np.arange(K + 1)
    info = (k + 2) / STD[0] ** 2 + ((k >= 9).astype(float) + (k >= 12)) / fix_std ** 2
    np.testing.assert_allclose(res.sd[:, 0], 1.0 / np.sqrt(info), rtol=1e-12)
    # y is measured only by the fixes (its P0 is 0: known), so it stays 0
    assert np.all(res.sd[:, 1] == 0.0)


# ---- batch references -----------------------------------------------------------------

def _stacked_information_reference(phis, Qs, P0, immediate, delayed, k):
    """Covariance of s_k given the measurements delivered by k from the information matrix
    of the stacked states s_0..s_k (prior, dynamics, measurements), inverted."""
    n = P0.shape[0]
    N = (k + 1) * n
    J = np.zeros((N, N))

    def E(j):
        e = np.zeros((n, N))
        e[:, j * n:(j + 1) * n] = np.eye(n)
        return e

    J += E(0).T @ np.linalg.inv(P0) @ E(0)
    for j in range(k):
        D = E(j + 1) - phis[j] @ E(j)
        J += D.T @ np.linalg.inv(Qs[j]) @ D
    for j in range(k + 1):
        H, r = immediate[j]
        if len(r):
            J += (H @ E(j)).T @ np.diag(1.0 / r) @ (H @ E(j))
    for m, d, H, r in delayed:
        if d <= k:
            J += (H @ E(m)).T @ np.diag(1.0 / r) @ (H @ E(m))
    return np.linalg.inv(J)[k * n:, k * n:]


def _assert_cov_close(A, B, rtol):
    """|A - B| <= rtol sqrt(B_ii B_jj) entrywise (a relative test also for covariances)."""
    s = np.sqrt(np.abs(np.diag(B)))
    assert np.all(np.abs(A - B) <= rtol * np.outer(s, s)), np.max(
        np.abs(A - B) / np.outer(s, s))


def test_delayed_filter_equals_the_stacked_information_matrix_random_model():
    rng = np.random.default_rng(11)
    K, n = 30, 4
    phis = np.array([0.95 * scipy.linalg.expm(0.2 * (rng.standard_normal((n, n)) - 1.5 * np.eye(n)))
                     for _ in range(K)])
    L = rng.standard_normal((K, n, n)) * 0.3
    Qs = np.einsum("kij,klj->kil", L, L) + 0.01 * np.eye(n)
    A0 = rng.standard_normal((n, n))
    P0 = A0 @ A0.T + np.eye(n)
    immediate = []
    for j in range(K + 1):
        p = int(rng.integers(0, 3))             # 0, 1 or 2 rows, some samples measure nothing
        immediate.append((rng.standard_normal((p, n)), rng.uniform(0.1, 1.0, p)))
    # latencies 0..6, overlapping windows, one delivered before an older one, two at once
    pairs = [(2, 5), (4, 6), (6, 6), (8, 14), (10, 12), (11, 14), (20, 26), (29, 30)]
    delayed = [(m, d, rng.standard_normal((2, n)), rng.uniform(0.05, 0.5, 2))
               for m, d in pairs]
    out = delayed_kalman_covariances(phis, Qs, P0, immediate, delayed)
    for k in range(K + 1):                      # every k, including inside latency windows
        ref = _stacked_information_reference(phis, Qs, P0, immediate, delayed, k)
        _assert_cov_close(out[k], ref, 1e-9)


def _independent_linearisation(x, tau, Ts, drift, pstd, rw):
    """(Phi_k, Gamma_k) with s_k+1 = Phi_k s_k + Gamma_k xi_k, xi_k ~ N(0, I6) (process
    force 3, drift increments 2, bias increment 1), built here from df/dx
    (dynamics.jacobians) and finite differences of f in d_c and w (f is affine in both),
    discretised by scipy's expm."""
    n = 9
    phis, gams = [], []
    for k in range(len(tau)):
        A = jacobians(P, x[k], tau[k])[0]
        Bd, Bw = np.zeros((6, 2)), np.zeros((6, 3))
        for i in range(2):
            e = np.zeros(3)
            e[i] = 1.0
            Bd[:, i] = 0.5 * (f(P, x[k], tau[k], d_c=e) - f(P, x[k], tau[k], d_c=-e))
        for i in range(3):
            e = np.zeros(3)
            e[i] = 1.0
            Bw[:, i] = 0.5 * (f(P, x[k], tau[k], w=e) - f(P, x[k], tau[k], w=-e))
        Z = np.zeros((n + 3, n + 3))
        Z[:6, :6], Z[:6, 6:8], Z[:6, n:] = A, Bd, Bw
        E = scipy.linalg.expm(Z * Ts)
        G = np.zeros((n, 6))
        G[:, :3] = E[:n, n:] * pstd
        G[6, 3] = G[7, 4] = drift * math.sqrt(Ts)
        G[8, 5] = rw * math.sqrt(Ts)
        phis.append(E[:n, :n])
        gams.append(G)
    return np.array(phis), np.array(gams)


def test_auv_bound_equals_the_batch_information_of_the_stacked_trajectory():
    """The AUV linearised along a made-up trajectory with every part of the model on
    (drift, process force, gyro heading with bias walk, channels off, x5 noise, delayed
    and zero-latency fixes): information_bound equals the batch least-squares information
    matrix of the stacked trajectory, parameterised by its driving noises
    ``[xi_0 (prior), xi_1..xi_k (per step)]`` (a singular prior and Q allowed), inverted,
    at every sample k, inside the latency windows too."""
    rng = np.random.default_rng(5)
    K = 30
    x = np.column_stack([rng.normal(0, 5, (K + 1, 2)), rng.uniform(-3, 3, K + 1),
                         rng.uniform(-1, 1.5, K + 1), rng.uniform(-0.5, 0.5, K + 1),
                         rng.uniform(-0.3, 0.3, K + 1)])
    tau = rng.uniform(-200, 200, (K, 3))
    drift, pstd, rw, sd0 = 1.0, np.array([5.0, 3.0, 1.0]), 3e-3, 1e-3
    use = rng.random((K + 1, 6)) > 0.3
    use[8:, 0] = False                           # x frozen from sample 8
    scale = np.where(rng.random((K + 1, 6)) > 0.8, 5.0, 1.0)
    h2 = rng.random(K + 1) > 0.2
    fixes = ((0, 3), (5, 8), (10, 13), (12, 12), (15, 18), (17, 20), (25, 30))
    sens = SensorModel(meas_std=STD, use=use, scale=scale, fixes=fixes, fix_std=0.3,
                       heading2=h2, heading2_std=0.002, heading2_rw=rw,
                       heading2_bias_sd0=sd0)
    res = information_bound(P, x, tau, TS, sensors=sens, drift_sigma=drift,
                            process_std=pstd)
    assert res.P.shape == (K + 1, 9, 9) and res.sd.shape == (K + 1, 6)
    assert res.names[6:] == ("d_cx", "d_cy", "heading2_bias")

    phis, gams = _independent_linearisation(x, tau, TS, drift, pstd, rw)
    p0 = np.concatenate([STD, [0.0, 0.0, sd0]])   # default prior: drift known
    L0 = np.diag(p0)[:, p0 > 0]
    n, n0 = 9, L0.shape[1]
    # T[k] (n, n0 + 6 k): s_k as a linear function of the driving noises
    T = [L0]
    for k in range(K):
        T.append(np.hstack([phis[k] @ T[k], gams[k]]))
    rows = []                                    # (sample, delivery, H, r)
    for j in range(K + 1):
        for i in np.flatnonzero(use[j]):
            H = np.zeros(n)
            H[i] = 1.0
            rows.append((j, j, H, (STD[i] * scale[j, i]) ** 2))
        if h2[j]:
            H = np.zeros(n)
            H[2] = H[8] = 1.0
            rows.append((j, j, H, 0.002 ** 2))
    for m, d in fixes:
        for i in (0, 1):
            H = np.zeros(n)
            H[i] = 1.0
            rows.append((m, d, H, 0.09))
    for k in range(K + 1):
        N = n0 + 6 * k
        J = np.eye(N)
        for m, d, H, r in rows:
            if d <= k:
                h = np.zeros(N)
                h[:T[m].shape[1]] = H @ T[m]
                J += np.outer(h, h) / r
        ref = T[k] @ np.linalg.solve(J, T[k].T)
        _assert_cov_close(res.P[k], ref, 1e-9)


def test_discretisation_against_scipy_and_the_plant_flow():
    """Phi and Q of :func:`discretise` equal the independent construction; the drift
    column agrees with the plant's own response to a held drift force over one step (to
    the linearisation's O(Ts^2) accuracy)."""
    rng = np.random.default_rng(3)
    K = 5
    x = np.column_stack([rng.normal(0, 5, (K + 1, 2)), rng.uniform(-3, 3, K + 1),
                         rng.uniform(0.2, 1.5, K + 1), rng.uniform(-0.5, 0.5, K + 1),
                         rng.uniform(-0.3, 0.3, K + 1)])
    tau = rng.uniform(-200, 200, (K, 3))
    pstd = np.array([5.0, 3.0, 1.0])
    phis, Qs = discretise(P, x, tau, TS, drift_sigma=1.0, process_std=pstd, bias_state=True,
                          heading2_rw=3e-3)
    ref_phi, gams = _independent_linearisation(x, tau, TS, 1.0, pstd, 3e-3)
    np.testing.assert_allclose(phis, ref_phi, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(Qs, np.einsum("kij,klj->kil", gams, gams), rtol=1e-10,
                               atol=1e-14)
    for k in range(K):
        dc = np.array([2.0, -1.0, 0.0])
        dx = (integrate(P, x[k], tau[k], TS, d_c=dc, substeps=20)
              - integrate(P, x[k], tau[k], TS, substeps=20))
        lin = phis[k][:6, 6:8] @ dc[:2]
        np.testing.assert_allclose(dx, lin, atol=0.05 * np.abs(lin).max())


# ---- behaviour on the AUV ---------------------------------------------------------------

K_RUN, K0 = 1000, 300


@pytest.fixture(scope="module")
def run():
    """A 200 s trajectory at 0.2 s: surge to ~1 m/s with slow sway and turns."""
    t = np.arange(K_RUN) * TS
    tau = np.column_stack([150 + 50 * np.sin(0.05 * t), 40 * np.sin(0.03 * t),
                           10 * np.sin(0.02 * t)])
    x0 = np.array([0.0, 0.0, math.pi / 15, 0.0, 0.0, 0.0])
    x = np.vstack([x0, simulate_inputs(P, x0, tau, TS)])
    return x, tau


FIXES = tuple((m, m + 3) for m in range(0, K_RUN - 2, 5))   # 1 s period, 0.5 s latency


def test_a_frozen_x_channel_without_fixes_loses_x_slowly_with_drift_fast(run):
    x, tau = run
    frozen = _sensors(K_RUN + 1, off=(0,), k0=K0)
    calm = information_bound(P, x, tau, TS, sensors=frozen).sd[:, 0]
    healthy = information_bound(P, x, tau, TS, sensors=_sensors(K_RUN + 1)).sd[:, 0]
    windy = information_bound(P, x, tau, TS, sensors=frozen, drift_sigma=1.0).sd[:, 0]
    # identical up to the freeze (nothing is known earlier about the later samples)
    np.testing.assert_allclose(calm[:K0], healthy[:K0], rtol=1e-12)
    # no drift, no process noise: the velocities are known (the damped model forgets its
    # initial state) and x only accumulates the heading's and the initial errors
    assert np.all(calm >= healthy - 1e-15)
    assert 1.3 * calm[K0 - 1] < calm[K0 + 100] < 0.02        # measured 0.0029 -> 0.0060
    # with the drift force a random walk, x drifts away much more (0.012 -> 0.045 m; not
    # monotonically: turns couple x to the measured y and the drift estimate improves)
    assert windy[-1] > 3.0 * windy[K0 - 1] and windy[-1] > 5.0 * calm[-1]
    assert np.all(windy[K0 + 100:] > 2.0 * windy[K0 - 1])


def test_fixes_hold_x_bounded_at_the_riccati_level(run):
    """Fixes every 1 s with 0.5 s latency after the x freeze, drift sigma = 1: the x sd
    stays bounded at the level of a position random walk of intensity q (the growth
    rate measured without fixes, 1.5e-5 m^2/s) observed every 1 s with the fix sd r: the
    steady state sqrt((-q + sqrt(q^2 + 4 q r^2))/2) of a unit-period random walk (0.029 m
    for a 0.3 m fix, 0.017 m for 0.1 m; measured 0.033 and 0.021 m: the walk of the
    position is not white between fixes)."""
    x, tau = run
    no_fix = information_bound(P, x, tau, TS, sensors=_sensors(K_RUN + 1, off=(0,), k0=K0),
                               drift_sigma=1.0).sd[:, 0]
    q = (no_fix[-1] ** 2 - no_fix[K0 + 500] ** 2) / (TS * (K_RUN - K0 - 500))  # m^2/s
    assert 5e-6 < q < 4e-5
    for fix_std, lo, hi in ((0.3, 0.025, 0.04), (0.1, 0.014, 0.03)):
        sens = _sensors(K_RUN + 1, off=(0,), k0=K0, fixes=FIXES, fix_std=fix_std)
        sd = information_bound(P, x, tau, TS, sensors=sens, drift_sigma=1.0).sd[:, 0]
        riccati = math.sqrt(0.5 * (-q + math.sqrt(q * q + 4 * q * fix_std ** 2)))
        assert lo < sd[-1] < hi and abs(sd[-1] / riccati - 1.0) < 0.35
        assert np.all(sd <= no_fix + 1e-12)               # more data, never worse
        assert sd[K0:].max() < hi                          # measured 0.034, 0.028 m
        tail = sd[K_RUN - 250:]                            # bounded: no growth (it varies
        assert tail.max() < 1.5 * tail.min()               # with the track: 0.017-0.024)


def test_a_gyro_heading_replaces_the_compass(run):
    """Compass off from the freeze, gyro heading (sd 0.002 rad, bias walk 1e-4
    rad/sqrt(s), bias known at 0) on throughout: psi stays known to below the gyro's sd
    (measured max 4.3e-4 rad without drift, 1.4e-3 rad with). Without the gyro the track
    (positions and body velocities measured: x_dot = cos(psi) u - sin(psi) v) still holds
    psi (2e-4 rad without drift: the deterministic model accumulates information; 5.9e-3
    with), and with the positions off too, with drift, psi is lost (0.031 rad at the end;
    gyro: 1.7e-3)."""
    x, tau = run
    h2 = np.ones(K_RUN + 1, dtype=bool)

    def psi_sd(drift, off, gyro):
        sens = _sensors(K_RUN + 1, off=off, k0=K0, heading2=h2 if gyro else None)
        res = information_bound(P, x, tau, TS, drift_sigma=drift, sensors=sens)
        assert res.P.shape[1] == 6 + (2 if drift else 0) + (1 if gyro else 0)
        return res.sd[:, 2]

    for drift, hi in ((0.0, 1e-3), (1.0, 2e-3)):
        gyro, track = psi_sd(drift, (2,), True), psi_sd(drift, (2,), False)
        assert gyro[K0:].max() < hi
        assert np.all(gyro <= track + 1e-15)
    assert track[-1] > 3.0 * gyro[-1]
    lost, held = psi_sd(1.0, (0, 1, 2), False), psi_sd(1.0, (0, 1, 2), True)
    assert lost[-1] > 0.02 and held[-1] < 0.002


def test_a_long_run_takes_well_under_a_second(run):
    x, tau = run
    sens = _sensors(K_RUN + 1, off=(0,), k0=K0, fixes=FIXES, heading2=np.ones(K_RUN + 1, bool))
    best = math.inf
    for _ in range(2):
        t0 = time.perf_counter()
        information_bound(P, x, tau, TS, sensors=sens, drift_sigma=1.0,
                          process_std=(1.0, 1.0, 0.5))
        best = min(best, time.perf_counter() - t0)
    assert best < 1.0, best                      # measured 0.1 s (0.25 s on a busy machine)


def test_bound_abs_is_the_mean_absolute_gaussian_error():
    assert bound_abs(1.0) == pytest.approx(math.sqrt(2 / math.pi), rel=1e-15)
    sd = np.array([[0.1, 2.0]])
    np.testing.assert_allclose(bound_abs(sd), sd * 0.7978845608028654, rtol=1e-15)
    e = np.random.default_rng(2).standard_normal(400_000) * 0.3
    assert abs(np.mean(np.abs(e)) / bound_abs(0.3) - 1.0) < 5e-3


# ---- validation -------------------------------------------------------------------------

def test_sensor_model_validation_names_the_field():
    n1 = 11
    ok = dict(meas_std=STD, use=np.ones((n1, 6), bool), scale=np.ones((n1, 6)))
    cases = [
        (dict(meas_std=STD[:5]), "meas_std"),
        (dict(meas_std=np.zeros(6)), "meas_std"),
        (dict(use=np.ones((n1, 5), bool)), "use"),
        (dict(use=np.ones((n1, 6))), "use"),               # not boolean
        (dict(scale=np.ones((n1 - 1, 6))), "scale"),
        (dict(scale=np.zeros((n1, 6))), "scale"),
        (dict(fixes=((3, 2),)), "fixes"),                  # delivered before validity
        (dict(fixes=((3, 11),)), "fixes"),                 # beyond K = 10
        (dict(fixes=((1.0, 2),)), "fixes"),
        (dict(fixes=(3,)), "fixes"),
        (dict(fix_std=0.0), "fix_std"),
        (dict(heading2=np.ones(n1 + 1, bool)), "heading2"),
        (dict(heading2_std=-1.0), "heading2_std"),
        (dict(heading2_rw=math.nan), "heading2_rw"),
        (dict(heading2_bias_sd0=-0.1), "heading2_bias_sd0"),
    ]
    for bad, key in cases:
        with pytest.raises(ConfigError, match=key):
            SensorModel(**{**ok, **bad})
    s = SensorModel(**ok, fixes=[(np.int64(2), 4)])
    assert s.fixes == ((2, 4),) and not s.use.flags.writeable


def test_information_bound_validation_names_the_argument():
    K = 10
    x, tau = np.zeros((K + 1, 6)), np.zeros((K, 3))
    sens = _sensors(K + 1)
    with pytest.raises(InputError, match="x_true"):
        information_bound(P, x[:-1], tau, TS, sensors=sens)
    with pytest.raises(InputError, match="x_true"):
        information_bound(P, np.full((K + 1, 6), np.nan), tau, TS, sensors=sens)
    with pytest.raises(InputError, match="tau"):
        information_bound(P, x, tau[:-2], TS, sensors=sens)
    with pytest.raises(InputError, match="d_c"):
        information_bound(P, x, tau, TS, sensors=sens, d_c=np.zeros((K, 4)))
    with pytest.raises(ConfigError, match="Ts"):
        information_bound(P, x, tau, 0.0, sensors=sens)
    with pytest.raises(ConfigError, match="drift_sigma"):
        information_bound(P, x, tau, TS, sensors=sens, drift_sigma=-1.0)
    with pytest.raises(ConfigError, match="process_std"):
        information_bound(P, x, tau, TS, sensors=sens, process_std=(1.0, 2.0))
    with pytest.raises(ConfigError, match="P0"):
        information_bound(P, x, tau, TS, sensors=sens, drift_sigma=1.0, P0=np.eye(7))
    with pytest.raises(ConfigError, match="sensors"):
        information_bound(P, x, tau, TS, sensors=None)
    # a (6, 6) P0 with drift states: the drift block keeps its default (known: 0)
    res = information_bound(P, x, tau, TS, sensors=sens, drift_sigma=1.0, P0=np.eye(6))
    assert res.P.shape == (K + 1, 8, 8)
    # tau with K+1 rows: the last is unused
    same = information_bound(P, x, np.zeros((K + 1, 3)), TS, sensors=sens)
    np.testing.assert_array_equal(same.sd, information_bound(P, x, tau, TS, sensors=sens).sd)


def test_an_offset_of_unknown_size_costs_between_nothing_and_the_channel():
    """A compass bias of unknown size from k0 (an offset state): the heading's posterior
    sd lies between the healthy one and the one with the compass off from k0; an
    offset whose coefficient is 0 everywhere changes nothing."""
    p = load_vehicle()
    K, k0 = 300, 100
    t = np.arange(K + 1) * TS
    x = np.zeros((K + 1, 6))
    x[:, 3] = 0.5 + 0.1 * np.sin(0.05 * t)
    x[:, 5] = 0.02 * np.cos(0.03 * t)
    x[:, 2] = np.cumsum(x[:, 5]) * TS
    x[:, 0] = np.cumsum(x[:, 3] * np.cos(x[:, 2])) * TS
    x[:, 1] = np.cumsum(x[:, 3] * np.sin(x[:, 2])) * TS
    tau = np.tile([20.0, 0.0, 1.0], (K, 1))
    std = np.array([0.05, 0.05, 0.05, 0.01, 0.01, 0.01])
    use = np.ones((K + 1, 6), dtype=bool)
    ones = np.ones((K + 1, 6))
    step = (np.arange(K + 1) >= k0).astype(float)
    healthy = information_bound(p, x, tau, TS, sensors=SensorModel(std, use, ones),
                                drift_sigma=1.0).sd
    off_use = use.copy()
    off_use[k0:, 2] = False
    off = information_bound(p, x, tau, TS, sensors=SensorModel(std, off_use, ones),
                            drift_sigma=1.0).sd
    biased = information_bound(p, x, tau, TS, drift_sigma=1.0,
                               sensors=SensorModel(std, use, ones, offsets=((2, step),))).sd
    zero = information_bound(p, x, tau, TS, drift_sigma=1.0,
                             sensors=SensorModel(std, use, ones,
                                                 offsets=((2, 0.0 * step),))).sd
    assert np.allclose(zero, healthy, rtol=1e-9, atol=1e-15)
    # the track keeps the heading observable at 0.5 m/s (the biased compass still tells
    # its changes), so the bias costs a few per cent here, and the compass off more
    late = slice(k0 + 20, None)
    assert np.all(biased[late, 2] >= healthy[late, 2] * (1 - 1e-9))
    assert np.all(biased[late, 2] <= off[late, 2] * (1 + 1e-9))
    assert np.mean(biased[late, 2]) > 1.02 * np.mean(healthy[late, 2])
    assert np.mean(off[late, 2]) > np.mean(biased[late, 2])
    with pytest.raises(ConfigError, match="offsets"):
        SensorModel(std, use, ones, offsets=((9, step),))
