"""The one-channel-out filter bank (SPEC §12, auvftc.observers.sensor_bank) against a
hand-written Kalman filter that leaves the channel out, and its consistency statistic."""

import numpy as np
import pytest

from auvftc.observers.sensor_bank import SensorBank

N, L, SCALE = 6, 50, 1e10


def _model(seed=0):
    rng = np.random.default_rng(seed)
    A = np.eye(N) + 0.05 * rng.normal(size=(N, N))
    A *= 0.98 / max(abs(np.linalg.eigvals(A)))
    Q = 1e-6 * np.eye(N)          # small against R: a step bias is not a state jump
    R = np.diag([0.05, 0.05, 0.05, 0.01, 0.01, 0.01]) ** 2
    return rng, A, Q, R


def _kf_without(channel, A, Q, R, ys):
    """Kalman filter on y = x + v with channel ``channel`` carrying no information."""
    x, P = np.zeros(N), np.eye(N)
    Rs = R.copy()
    Rs[channel, channel] *= SCALE
    out = []
    for k, y in enumerate(ys):
        if k:
            x, P = A @ x, A @ P @ A.T + Q
        e = y - x
        e[channel] = 0.0
        S = P + Rs
        K = P @ np.linalg.inv(S)
        x = x + K @ e
        IK = np.eye(N) - K
        P = IK @ P @ IK.T + K @ Rs @ K.T
        out.append(x.copy())
    return np.array(out)


def _run_bank(A, Q, R, ys, flagged=None):
    bank = SensorBank(np.eye(N), R, L, SCALE, wrap_heading=False)
    state = bank.initial(np.zeros(N), np.eye(N))
    flagged = np.zeros(N, bool) if flagged is None else flagged
    xs, Gs = [], []
    for k, y in enumerate(ys):
        def predict(x, P):
            APA = A @ P @ A.T
            return A @ x, 0.5 * (APA + APA.T) + Q
        res = bank.step(state, y, None if k == 0 else predict, flagged, np.zeros(N, bool))
        state = res.state
        xs.append(bank.views(state)["x"].copy())
        Gs.append(res.G)
    return np.array(xs), np.array(Gs)


def _data(rng, A, Q, R, n=300, fault=None):
    x, ys = np.zeros(N), []
    for k in range(n):
        if k:
            x = A @ x + rng.multivariate_normal(np.zeros(N), Q)
        y = x + rng.multivariate_normal(np.zeros(N), R)
        if fault is not None and k >= fault[1]:
            y[fault[0]] += fault[2]
        ys.append(y)
    return np.array(ys)


@pytest.mark.parametrize("channel", [0, 3, 5])
def test_filter_i_is_the_kalman_filter_without_channel_i(channel):
    rng, A, Q, R = _model()
    ys = _data(rng, A, Q, R)
    xs, _ = _run_bank(A, Q, R, ys)
    ref = _kf_without(channel, A, Q, R, ys)
    assert np.max(np.abs(xs[:, channel, :] - ref)) < 1e-9


def test_a_bias_leaves_only_the_filter_without_it_consistent():
    """A 20-sd step on channel 4 (v) from sample 200: the statistic of filter 4 stays at
    chi-square size, every other filter's exceeds the consistency threshold (31.9);
    before the step all are consistent."""
    rng, A, Q, R = _model(1)
    ys = _data(rng, A, Q, R, fault=(4, 200, 0.2))
    _, G = _run_bank(A, Q, R, ys)
    assert G[150:200].max() < 31.9
    assert G[205:215, 4].max() < 31.9
    others = np.delete(G[205:215], 4, axis=1)
    assert others.min() > 31.9


def test_excluded_channels_are_out_of_every_filter_and_of_the_statistic():
    rng, A, Q, R = _model(2)
    ys = _data(rng, A, Q, R, fault=(1, 100, 0.5))
    flagged = np.zeros(N, bool)
    flagged[1] = True
    xs, G = _run_bank(A, Q, R, ys, flagged)
    assert G[100:].max() < 31.9                      # the faulty channel is out everywhere
    # filter 1 and filter 0 both lack channel 1; filter 0 lacks channel 0 too
    ref = _kf_without(1, A, Q, R, ys)
    assert np.max(np.abs(xs[:, 1, :] - ref)) < 1e-9


def test_hand_over_takes_the_bank_prediction_only_for_an_undated_fault():
    """A new exclusion by the mean test (undated) replaces the main filter's prediction
    by the bank's filter without the channel; one by the stuck test (dated) keeps the
    main filter's (the bank's filter may have dead-reckoned what only that channel
    measures); every filter restarts from the prediction that is kept."""
    rng, A, Q, R = _model(3)
    ys = _data(rng, A, Q, R, n=40)
    bank = SensorBank(np.eye(N), R, L, SCALE, wrap_heading=False)
    state = bank.initial(np.zeros(N), np.eye(N))
    for k, y in enumerate(ys):
        res = bank.step(state, y, None if k == 0 else (lambda x, P: (A @ x, A @ P @ A.T + Q)),
                        np.zeros(N, bool), np.zeros(N, bool))
        state = res.state
    x_main, P_main = np.full(N, 7.0), 2.0 * np.eye(N)
    new = np.arange(N) == 0
    R_scale = np.where(new, SCALE, 1.0)
    y = ys[-1]
    x, P, eps, st = bank.hand_over(res, new, new, x_main, P_main, np.zeros(N), y, R_scale)
    assert np.array_equal(x, res.x_pred[0]) and np.array_equal(P, res.P_pred[0])
    assert eps[0] == 0.0 and np.allclose(eps[1:], (y - res.x_pred[0])[1:])
    assert np.array_equal(bank.views(st)["x"][3], res.x_pred[0])
    x, P, eps, st = bank.hand_over(res, new, np.zeros(N, bool), x_main, P_main,
                                   np.zeros(N), y, R_scale)
    assert np.array_equal(x, x_main) and np.array_equal(P, P_main) and not eps.any()
    assert np.array_equal(bank.views(st)["x"][3], x_main)
    assert not bank.views(st)["z"].any()
