"""MPC-NPL prediction y0 + G du against the nonlinear model (SPEC §4 step 3).

The dynamic matrix must be built from the step response S_j = sum_{l<j} Ad^l Bd: the
decision variables are input *increments*, and an increment du(k+w) changes every later
input, so its effect on y(k+i) accumulates the impulse responses of all samples since.
The thesis's impulse-response blocks Ad^(i-w) Bd (eq. 3.21) describe a one-sample pulse
and fail this comparison already at first order.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from auvftc.model import dynamics
from auvftc.controllers import MPCNPL, MPCSettings, impulse_response_G, step_response_G
from auvftc.controllers.mpc import zoh_small
from auvftc.model.vehicle import load_vehicle

N, NU, TS = 20, 5, 0.2
SCALES = np.array([0.5, 1.0, 2.0, 4.0, 8.0])   # |du| [N, N·m]


@pytest.fixture(scope="module")
def ctrl():
    return MPCNPL(load_vehicle("thesis_code"), MPCSettings(N=N, Nu=NU, qp_backend="osqp"))


def _direction(seed: int = 0) -> np.ndarray:
    d = np.random.default_rng(seed).standard_normal(3 * NU)
    return d / np.linalg.norm(d)


def _nonlinear(p, x, u_prev, du, gamma):
    """Response of F to the input sequence u(k-1) + Itil du, held after Nu samples."""
    U = u_prev + np.cumsum(du.reshape(NU, 3), axis=0)
    taus = np.vstack([U, np.repeat(U[-1:], N - NU, axis=0)])
    return dynamics.simulate_inputs(p, x, taus, TS, gamma).ravel()


def _errors(ctrl, x, u_prev, gamma, G_kind="step"):
    prob = ctrl.build_problem(x, gamma, 0.0, u_prev=u_prev)
    G = prob.G if G_kind == "step" else impulse_response_G(prob.Ad, prob.Bd, N, NU)
    y0 = prob.y0.ravel()
    d = _direction()
    err, resp = [], []
    for s in SCALES:
        y = _nonlinear(ctrl.params, x, u_prev, s * d, gamma)
        err.append(np.linalg.norm(y0 + G @ (s * d) - y))
        resp.append(np.linalg.norm(y - y0))
    return np.array(err), np.array(resp)


def _slope(err):
    return np.polyfit(np.log(SCALES), np.log(err), 1)[0]


def test_builds_step_response_blocks(ctrl):
    x = np.array([0.3, -0.2, 0.4, 0.2, 0.1, 0.05])
    prob = ctrl.build_problem(x, np.ones(3), 0.0, u_prev=np.array([30.0, -10.0, 3.0]))
    Ad, Bd, G = prob.Ad, prob.Bd, prob.G
    for i in range(N):
        for w in range(NU):
            blk = G[6 * i:6 * i + 6, 3 * w:3 * w + 3]
            if i < w:
                assert not blk.any()
            else:
                S = sum(np.linalg.matrix_power(Ad, l) @ Bd for l in range(i - w + 1))
                np.testing.assert_allclose(blk, S, rtol=1e-12, atol=1e-15)
    np.testing.assert_array_equal(step_response_G(Ad, Bd, N, NU), G)


@pytest.mark.parametrize("gamma", [np.ones(3), np.array([0.25, 0.5, 0.75])])
def test_error_is_second_order_at_equilibrium(ctrl, gamma):
    # At an equilibrium (nu = 0, tau = 0) the free trajectory stays at x_hat, so the
    # linearisation at (x_hat, u(k-1)) *is* the linearisation along the whole free
    # trajectory: y0 + G du is then the exact first-order expansion of the prediction
    # and what is left is quadratic in du (Coriolis u r, v r terms and the rotation of
    # the velocity by the heading change). The only first-order remainder is the
    # difference between ZOH (exact) and the RK4 step of F, O(Ts^5), far below the
    # errors seen here.
    x = np.array([1.0, 2.0, 0.3, 0.0, 0.0, 0.0])
    err, resp = _errors(ctrl, x, np.zeros(3), gamma)
    slope = _slope(err)
    assert 1.9 < slope < 2.1, (slope, err)
    assert (err / resp < 0.01).all()
    # the thesis's impulse-response G is wrong at first order: slope 1, error ~ response
    err_i, _ = _errors(ctrl, x, np.zeros(3), gamma, "impulse")
    assert 0.95 < _slope(err_i) < 1.05
    assert (err_i / resp > 0.5).all()
    assert (err < 1e-2 * err_i).all()


@pytest.mark.parametrize("x, u_prev, gamma, rel", [
    # E3.1 start: x(0), u(0) = [4, 4, 0] (not an equilibrium)
    (np.array([0.0, 0.0, math.pi / 15, 0, 0, 0]), np.array([4.0, 4.0, 0.0]), np.ones(3), 0.03),
    # a moving vehicle with loss of effectiveness
    (np.array([1.0, 2.0, 0.3, 0.2, 0.05, 0.02]), np.array([40.0, 10.0, 2.0]),
     np.array([0.25, 0.5, 0.75]), 0.1),
])
def test_first_order_error_small_at_generic_state(ctrl, x, u_prev, gamma, rel):
    # Away from an equilibrium the free trajectory drifts from x_hat and the Jacobian
    # at x_hat is not the one along it, so a first-order error remains; it must stay
    # small relative to the response, while the impulse-response version is ~90 % off.
    err, resp = _errors(ctrl, x, u_prev, gamma)
    err_i, _ = _errors(ctrl, x, u_prev, gamma, "impulse")
    assert (err / resp < rel).all(), err / resp
    assert (err_i / resp > 0.5).all()
    assert (err < 0.2 * err_i).all()


@pytest.mark.parametrize("model", ["thesis_code", "thesis_text"])
def test_zoh_small_equals_matrix_exponential(model):
    p = load_vehicle(model)
    rng = np.random.default_rng(7)
    for i in range(20):
        x = rng.normal(0, 1, 6) * np.array([10, 10, 3, 3, 3, 2]) * (1 + i % 5)
        A, B, _ = dynamics.jacobians(p, x, rng.normal(0, 100, 3), rng.uniform(0.1, 1, 3))
        for Ts in (0.05, 0.2, 1.0):
            Ad, Bd = dynamics.zoh(A, B, Ts)
            Ad2, Bd2 = zoh_small(A, B, Ts)
            np.testing.assert_allclose(Ad2, Ad, rtol=0, atol=1e-11 * np.abs(Ad).max())
            np.testing.assert_allclose(Bd2, Bd, rtol=0, atol=1e-11 * np.abs(Bd).max())
