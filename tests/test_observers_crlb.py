"""Cramér–Rao bound on gamma from a run's own trajectory (auvftc.observers.crlb)."""

import numpy as np
import pytest

from auvftc.model.plant import PlantConfig
from auvftc.model.vehicle import load_vehicle
from auvftc.observers import DualEKFSettings
from auvftc.observers.accuracy import FAULT_SETS, pe_input, simulate
from auvftc.observers.crlb import (bound_from_information, fisher_information, gamma_crlb,
                                   gamma_crlb_path)

P = load_vehicle()


def test_scalar_gain_with_white_input_closed_form():
    """y_k = gamma u_k + v_k, v ~ N(0, r): I = sum u_k^2 / r, bound sqrt(r / sum u_k^2).
    As the routine's linear model: a one-dimensional state x_{k+1} = 0 x_k + u_k gamma
    measured directly (y_{k+1} = x_{k+1} + v), no process noise, known initial state."""
    rng = np.random.default_rng(7)
    K, r = 400, 0.37
    u = rng.standard_normal(K) * 3.0
    phis = np.zeros((K, 1, 1))
    Gs = u[:, None, None]
    info = fisher_information(phis, Gs, np.eye(1), [[r]])
    assert info.shape == (1, 1)
    assert abs(info[0, 0] - np.sum(u ** 2) / r) <= 1e-12 * info[0, 0]
    bound = bound_from_information(info)
    assert abs(bound[0] - np.sqrt(r / np.sum(u ** 2))) <= 1e-12 * bound[0]
    # a window: gamma acts from sample 100, measurements 101..300 (inputs u_100..u_299)
    info_w = fisher_information(phis, Gs, np.eye(1), [[r]], start=100, stop=300)
    assert abs(info_w[0, 0] - np.sum(u[100:300] ** 2) / r) <= 1e-12 * info_w[0, 0]


def test_two_gains_closed_form():
    """y_k = gamma_1 u1_k + gamma_2 u2_k + v_k: I = U' U / r, bound sqrt(diag((U'U)^-1) r)."""
    rng = np.random.default_rng(8)
    K, r = 300, 0.05
    U = rng.standard_normal((K, 2)) * [1.0, 0.2]
    U[:, 1] += 0.5 * U[:, 0]                                   # correlated inputs
    info = fisher_information(np.zeros((K, 1, 1)), U[:, None, :], np.eye(1), [[r]])
    np.testing.assert_allclose(info, U.T @ U / r, rtol=1e-12)
    np.testing.assert_allclose(bound_from_information(info),
                               np.sqrt(np.diag(np.linalg.inv(U.T @ U)) * r), rtol=1e-12)


def test_kalman_form_equals_stacked_gaussian_information():
    """With process noise and an uncertain initial state the innovations form equals the
    information M' Sigma^-1 M of all measurements stacked (y ~ N(M gamma, Sigma)): this
    checks the predictor-sensitivity recursion with its (I - K C) factor."""
    rng = np.random.default_rng(9)
    K, n, p, start, stop = 25, 2, 2, 5, 25
    phis = 0.9 * np.eye(n) + 0.1 * rng.standard_normal((K, n, n))
    Gs = rng.standard_normal((K, n, p))
    C = np.array([[1.0, 0.3]])
    R = np.array([[0.2]])
    Qd = np.array([[0.05, 0.01], [0.01, 0.02]])
    P0 = np.diag([1.0, 0.5])
    info = fisher_information(phis, Gs, C, R, Qd, P0, start=start, stop=stop)
    # stacked: x_k = Phi(k, 0) x_0 + sum_j Phi(k, j+1) (G_j gamma [j >= start] + w_j)
    Phi_from = {}                                           # Phi(k, j) for j <= k
    for k in range(stop + 1):
        Phi_from[(k, k)] = np.eye(n)
        for j in range(k - 1, -1, -1):
            Phi_from[(k, j)] = Phi_from[(k, j + 1)] @ phis[j]
    cov_x = np.zeros((stop + 1, stop + 1, n, n))
    mean_x = np.zeros((stop + 1, n, p))
    for k in range(stop + 1):
        for j in range(start, k):
            mean_x[k] += Phi_from[(k, j + 1)] @ Gs[j]
        for l in range(stop + 1):
            c = Phi_from[(k, 0)] @ P0 @ Phi_from[(l, 0)].T
            for j in range(min(k, l)):
                c = c + Phi_from[(k, j + 1)] @ Qd @ Phi_from[(l, j + 1)].T
            cov_x[k, l] = c
    M = np.vstack([C @ mean_x[k] for k in range(stop + 1)])
    Sigma = np.block([[C @ cov_x[k, l] @ C.T + (R if k == l else 0.0 * R)
                       for l in range(stop + 1)] for k in range(stop + 1)])
    ref = M.T @ np.linalg.solve(Sigma, M)
    np.testing.assert_allclose(info, ref, rtol=1e-9)


@pytest.fixture(scope="module")
def g5_runs():
    """Open-loop G5 from 10 s with the multisine scaled by 0.5, 1, 2 (seed 1)."""
    return {s: simulate(P, 300, gamma=FAULT_SETS["G5"], onset=10.0,
                        config=PlantConfig(seed=1),
                        u_fun=lambda t, s=s: pe_input(t, (s, s, s)))
            for s in (0.5, 1.0, 2.0)}


def test_more_excitation_gives_a_smaller_bound(g5_runs):
    """Larger inputs (the same multisine scaled up) carry more information on every
    channel, over the 40 s after onset; the bound roughly scales as 1/amplitude."""
    st = DualEKFSettings()
    bounds = {s: gamma_crlb(P, d.x, d.u, 0.2, st.R, st.Q, (50, 250), gamma=d.gamma,
                            P0=st.P0) for s, d in g5_runs.items()}
    assert (bounds[2.0] < bounds[1.0]).all() and (bounds[1.0] < bounds[0.5]).all()
    ratio = bounds[0.5] / bounds[2.0]
    assert (ratio > 3.0).all() and (ratio < 5.0).all(), ratio
    # known figures (seed 1, G5, Chapter 4 noise model): a few thousandths
    assert (bounds[1.0] > 1e-3).all() and (bounds[1.0] < 1e-2).all(), bounds[1.0]
    # a deterministic model (Q = 0) knows the state better: a smaller bound
    b0 = gamma_crlb(P, g5_runs[1.0].x, g5_runs[1.0].u, 0.2, st.R, None, (50, 250))
    assert (b0 < bounds[1.0]).all()
    # a longer window, more information
    b_long = gamma_crlb(P, g5_runs[1.0].x, g5_runs[1.0].u, 0.2, st.R, st.Q, (50, 300))
    assert (b_long < bounds[1.0]).all()


def test_unexcited_channel_has_no_bound(g5_runs):
    """An actuator that is never used carries no information: bound inf for it."""
    d = g5_runs[1.0]
    u = d.u.copy()
    u[:, 2] = 0.0
    st = DualEKFSettings()
    b = gamma_crlb(P, d.x, u, 0.2, st.R, st.Q, (50, 250))
    assert np.isinf(b[2]) and np.isfinite(b[:2]).all()


def test_bound_path_is_the_bound_of_every_window(g5_runs):
    """gamma_crlb_path(k) is gamma_crlb over (start, k) for every k, from one pass:
    inf up to the start, then never increasing (information only accumulates)."""
    d, st = g5_runs[1.0], DualEKFSettings()
    path = gamma_crlb_path(P, d.x, d.u, 0.2, st.R, st.Q, 50, gamma=d.gamma, P0=st.P0)
    assert path.shape == (len(d.x), 3)
    assert np.isinf(path[:51]).all()
    for k in (51, 120, 250, len(d.x) - 1):
        ref = gamma_crlb(P, d.x, d.u, 0.2, st.R, st.Q, (50, k), gamma=d.gamma, P0=st.P0)
        assert np.allclose(path[k], ref, rtol=1e-12, atol=0.0), k
    assert (np.diff(path[51:], axis=0) <= 1e-15).all()
