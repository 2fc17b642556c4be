"""The prediction of F under an input plan and its derivative (SPEC §3, §6).

``dynamics.rollout_sensitivity`` (numpy) is the oracle: its prediction is
``simulate_inputs``'s (with a drift force: ``integrate``'s), its derivative matches
central differences; the compiled ``SensitivityKernel`` (auv_sensitivity.h) equals it to
1e-12 relative over horizons, control horizons, substeps, effectiveness and drift forces,
and says None when the prediction is not finite.
"""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from auvftc.controllers.kernel.sensitivity import SensitivityKernel, sensitivity_kernel
from auvftc.model import dynamics
from auvftc.model.vehicle import load_vehicle

X = np.array([0.5, 0.3, 0.4, 0.2, 0.05, 0.03])
G5 = np.array([0.25, 0.5, 0.75])
DC = np.array([3.0, -2.0, 0.5])


@pytest.fixture(scope="module", params=["thesis_code", "thesis_text"])
def vehicle(request):
    return load_vehicle(request.param)


def _plan(Nu, seed=1, level=(60.0, -20.0, 5.0), spread=10.0):
    return (np.tile(level, Nu)
            + np.random.default_rng(seed).normal(0, spread, 3 * Nu)).reshape(Nu, 3)


def _kernel(p, N, Nu, Ts, substeps):
    kern, why = sensitivity_kernel(p, N, Nu, Ts, substeps)
    assert kern is not None, why
    return kern


def _held(U, N):
    """The (N, 3) input sequence of a plan: block j at step j, the last one held."""
    return U[np.minimum(np.arange(N), U.shape[0] - 1)]


# (N, Nu, substeps, gamma, d_c)
CASES = [
    (1, 1, 1, np.ones(3), np.zeros(3)),
    (9, 1, 1, np.ones(3), np.zeros(3)),
    (9, 3, 2, G5, np.zeros(3)),
    (20, 5, 1, G5, DC),
    (40, 5, 3, np.array([1.0, 0.1, 0.6]), -DC),
    (7, 7, 4, np.array([0.0, 1.0, 0.3]), DC),
]


@pytest.mark.parametrize("N, Nu, substeps, gamma, d_c", CASES)
def test_kernel_equals_the_numpy_oracle(vehicle, N, Nu, substeps, gamma, d_c):
    Ts = 0.2
    kern = _kernel(vehicle, N, Nu, Ts, substeps)
    for seed in range(3):
        U = _plan(Nu, seed)
        x0 = X + np.random.default_rng(100 + seed).normal(0, 0.1, 6)
        Y, dY = dynamics.rollout_sensitivity(vehicle, x0, U, N, Ts, gamma, d_c, substeps)
        out = kern.run(x0, U, gamma, d_c)
        assert out is not None
        Yc, dYc = out
        assert Yc.shape == (N, 6) and dYc.shape == (6 * N, 3 * Nu)
        np.testing.assert_allclose(Yc, Y, rtol=1e-12, atol=1e-12 * np.abs(Y).max())
        np.testing.assert_allclose(dYc, dY, rtol=1e-12, atol=1e-12 * np.abs(dY).max())
        # a flat (3Nu,) plan is the same plan
        Yf, dYf = kern.run(x0, U.ravel(), gamma, d_c)
        np.testing.assert_array_equal(Yf, Yc)
        np.testing.assert_array_equal(dYf, dYc)


@pytest.mark.parametrize("N, Nu, substeps, gamma, d_c", CASES[1:5])
def test_numpy_prediction_is_the_model(vehicle, N, Nu, substeps, gamma, d_c):
    Ts = 0.2
    U = _plan(Nu)
    Y, _ = dynamics.rollout_sensitivity(vehicle, X, U, N, Ts, gamma, d_c, substeps)
    if not d_c.any():
        ref = dynamics.simulate_inputs(vehicle, X, _held(U, N), Ts, gamma, substeps=substeps)
        np.testing.assert_allclose(Y, ref, rtol=1e-13, atol=1e-13)
    x = X.copy()
    for i, tau in enumerate(_held(U, N)):
        x = dynamics.integrate(vehicle, x, tau, Ts, gamma=gamma, substeps=substeps, d_c=d_c)
        np.testing.assert_allclose(Y[i], x, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("N, Nu, substeps, gamma, d_c", CASES[2:])
def test_numpy_derivative_matches_central_differences(vehicle, N, Nu, substeps, gamma, d_c):
    Ts = 0.2
    U = _plan(Nu, seed=4).ravel()
    _, dY = dynamics.rollout_sensitivity(vehicle, X, U, N, Ts, gamma, d_c, substeps)
    fd = np.empty_like(dY)
    h = 1e-4                 # truncation ~1e-8 relative even for the light thesis_text
    for j in range(U.size):
        Up, Um = U.copy(), U.copy()
        Up[j] += h
        Um[j] -= h
        yp = dynamics.rollout_sensitivity(vehicle, X, Up, N, Ts, gamma, d_c, substeps)[0]
        ym = dynamics.rollout_sensitivity(vehicle, X, Um, N, Ts, gamma, d_c, substeps)[0]
        fd[:, j] = (yp - ym).ravel() / (2 * h)
    # central differences: O(h^2) truncation and eps / h rounding, <= ~1e-8 relative
    np.testing.assert_allclose(dY, fd, rtol=1e-6, atol=1e-8 * np.abs(dY).max())
    # causality: input block j has no effect before prediction step j
    for j in range(Nu):
        assert not dY[:6 * j, 3 * j:3 * j + 3].any()
        assert np.abs(dY[6 * j:, 3 * j:3 * j + 3]).max() > 0
    # a zero effectiveness makes the channel's inputs ineffective
    dead = np.flatnonzero(gamma == 0)
    for b in dead:
        assert not dY[:, b::3].any()


def test_nonfinite_prediction_gives_none(vehicle):
    kern = _kernel(vehicle, 9, 3, 0.2, 1)
    U = _plan(3)
    assert kern.run(X, U, np.ones(3), np.zeros(3)) is not None
    huge = np.array([0.0, 0.0, 0.0, 1e200, 1e200, 1e200])
    assert kern.run(huge, U, np.ones(3), np.zeros(3)) is None
    assert kern.run(np.array([0, 0, 0, np.nan, 0, 0]), U, np.ones(3), np.zeros(3)) is None
    Ubad = U.copy()
    Ubad[2, 1] = np.inf
    assert kern.run(X, Ubad, np.ones(3), np.zeros(3)) is None
    Ubad[2, 1] = np.nan
    assert kern.run(X, Ubad, np.ones(3), np.zeros(3)) is None
    assert kern.run(X, U, np.array([1.0, np.nan, 1.0]), np.zeros(3)) is None
    assert kern.run(X, U, np.ones(3), np.array([0.0, np.inf, 0.0])) is None
    # and the kernel is still usable afterwards
    Y, dY = kern.run(X, U, np.ones(3), np.zeros(3))
    Yr, dYr = dynamics.rollout_sensitivity(vehicle, X, U, 9, 0.2, np.ones(3), np.zeros(3), 1)
    np.testing.assert_allclose(dY, dYr, rtol=1e-12, atol=1e-12 * np.abs(dYr).max())


def test_fresh_arrays_and_pickling(vehicle):
    kern = _kernel(vehicle, 20, 5, 0.2, 2)
    U = _plan(5)
    Y1, dY1 = kern.run(X, U, G5, DC)
    Y2, dY2 = kern.run(X + 0.1, U, G5, DC)
    assert not np.shares_memory(Y1, Y2) and not np.shares_memory(dY1, dY2)
    assert not np.array_equal(Y1, Y2)
    clone = pickle.loads(pickle.dumps(kern))
    assert isinstance(clone, SensitivityKernel)
    Y3, dY3 = clone.run(X, U, G5, DC)
    np.testing.assert_array_equal(Y3, Y1)
    np.testing.assert_array_equal(dY3, dY1)


def test_without_a_compiler_none_and_why(no_compiler):
    kern, why = sensitivity_kernel(load_vehicle("thesis_code"), 9, 1, 0.2, 1)
    assert kern is None and isinstance(why, str) and why
