"""NMPC (Levenberg–Marquardt on eq. 3.2 with the nonlinear prediction)."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.optimize

from auvftc.model import dynamics
from auvftc.controllers import NMPC, NMPCSettings
from auvftc.model.vehicle import load_vehicle

X0 = np.array([0.0, 0.0, math.pi / 15, 0.0, 0.0, 0.0])
G5 = np.array([0.25, 0.5, 0.75])


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle("thesis_code")


def test_sensitivity_jacobian_matches_finite_differences(vehicle):
    s = NMPCSettings.preset("E4", model_substeps=2)
    ctrl = NMPC(vehicle, s)
    x = np.array([0.5, 0.3, 0.4, 0.2, 0.05, 0.03])
    U = np.tile([60.0, -20.0, 5.0], 5) + np.random.default_rng(1).normal(0, 10, 15)
    y, dY = ctrl.sensitivity(x, G5, U)
    np.testing.assert_allclose(y, dynamics.simulate_inputs(
        vehicle, x, ctrl._taus(U), 0.2, G5, substeps=2), rtol=1e-13, atol=1e-13)
    fd = np.empty_like(dY)
    for j in range(15):
        h = 1e-3
        Up, Um = U.copy(), U.copy()
        Up[j] += h
        Um[j] -= h
        yp, ym = ctrl.sensitivity(x, G5, Up)[0], ctrl.sensitivity(x, G5, Um)[0]
        fd[:, j] = (yp - ym).ravel() / (2 * h)
    np.testing.assert_allclose(dY, fd, rtol=1e-6, atol=1e-9 * np.abs(dY).max())
    # causality: input block j has no effect before prediction step j
    for j in range(5):
        assert not dY[:6 * j, 3 * j:3 * j + 3].any()


@pytest.mark.parametrize("preset, gamma", [("E3.1", np.ones(3)), ("E4", G5)])
def test_lm_decreases_cost_to_the_bounded_optimum(vehicle, preset, gamma):
    ctrl = NMPC(vehicle, NMPCSettings.preset(preset, gtol=1e-10))
    x = X0
    res = ctrl.solve(x, gamma, 0.0)
    assert res.status == "solved"
    assert res.cost < 0.99 * res.cost0
    lo, hi = ctrl._lo, ctrl._hi
    assert (res.U >= lo).all() and (res.U <= hi).all()
    # the reported cost is eq. 3.2 at the returned inputs
    r_bar = ctrl.reference.preview(0.2 * np.arange(1, ctrl.N + 1))
    from auvftc.controllers.mpc import align_heading
    align_heading(r_bar, x[2])
    fun = lambda U: ctrl.residual(x, gamma, r_bar, U, ctrl.u_prev)  # noqa: E731
    assert res.cost == pytest.approx(float(fun(res.U) @ fun(res.U)), rel=1e-12)
    # same optimum as scipy's bounded trust-region least squares
    ref = scipy.optimize.least_squares(fun, np.tile(ctrl.u_prev, ctrl.Nu), bounds=(lo, hi),
                                       xtol=1e-14, ftol=1e-14, gtol=1e-14, method="trf")
    ref_cost = float(ref.fun @ ref.fun)
    assert res.cost <= ref_cost * (1 + 1e-8)
    np.testing.assert_allclose(res.U, ref.x, atol=1e-3 * np.abs(hi).max())


def test_fd_and_sensitivity_give_the_same_solution(vehicle):
    s = NMPCSettings.preset("E3.1", gtol=1e-10)
    a = NMPC(vehicle, s).solve(X0, np.ones(3), 0.0)
    b = NMPC(vehicle, s.replace(jacobian="fd")).solve(X0, np.ones(3), 0.0)
    np.testing.assert_allclose(a.U, b.U, rtol=1e-5, atol=1e-5)


def _closed_loop(ctrl, p, steps, gamma=np.ones(3)):
    x = X0.copy()
    xs, us, outs = [], [], []
    for k in range(steps):
        out = ctrl.step(x, gamma, 0.2 * k)
        x = dynamics.integrate(p, x, out.tau_cmd, 0.2, gamma=gamma, substeps=4)
        xs.append(x)
        us.append(out.tau_cmd)
        outs.append(out)
    return np.array(xs), np.array(us), outs


def test_e31_closed_loop_reaches_setpoint(vehicle):
    ctrl = NMPC(vehicle, NMPCSettings.preset("E3.1"))
    xs, us, outs = _closed_loop(ctrl, vehicle, 100)
    assert all(o.status == "solved" and not o.fallback for o in outs)
    assert np.hypot(xs[-1, 0] - 2.4, xs[-1, 1] - 2.0) < 1e-3
    assert abs(xs[-1, 2] - math.pi / 4) < 1e-3
    assert max(o.iterations for o in outs) < NMPCSettings().max_iter


def test_input_limits_respected_and_active():
    p = load_vehicle("thesis_code").replace(tau_min=np.array([-20.0, -20.0, -4.0]),
                                            tau_max=np.array([20.0, 20.0, 4.0]))
    ctrl = NMPC(p, NMPCSettings.preset("E4"))
    xs, us, outs = _closed_loop(ctrl, p, 30, G5)
    assert (us <= p.tau_max + 1e-12).all() and (us >= p.tau_min - 1e-12).all()
    assert (np.abs(us) >= p.tau_max - 1e-9).any(axis=1).sum() > 5
    assert all(o.violation == 0.0 and not o.fallback for o in outs)
    # at the returned point the projected gradient vanishes: variables at a bound have
    # a gradient pointing outwards, free ones a zero gradient
    x = xs[-1]
    res = ctrl.solve(x, G5, 30 * 0.2, U0=np.tile(ctrl.u_prev, ctrl.Nu))
    r_bar = ctrl.reference.preview(6.0 + 0.2 * np.arange(1, 21))
    from auvftc.controllers.mpc import align_heading
    align_heading(r_bar, x[2])
    r, J = ctrl._res_jac(x, G5, r_bar, res.U, ctrl.u_prev)
    g = J.T @ r
    at_lo, at_hi = res.U <= ctrl._lo, res.U >= ctrl._hi
    assert (g[at_lo] >= 0).all() and (g[at_hi] <= 0).all()
    free = ~(at_lo | at_hi)
    scale = np.linalg.norm(J, axis=0) * np.linalg.norm(r)
    assert (np.abs(g[free]) <= 1e-5 * scale[free]).all()


def test_uses_gamma_hat(vehicle):
    # The prediction depends on gamma * tau only; with a negligible input weight the
    # optimal inputs for gamma_hat = 0.5 are twice those for gamma_hat = 1 (unsaturated).
    s = NMPCSettings.preset("E3.1", R=1e-8, u0=[0.0, 0.0, 0.0], gtol=1e-12)
    x = np.array([2.3, 1.9, 0.7, 0.0, 0.0, 0.0])
    a = NMPC(vehicle, s).solve(x, np.ones(3), 0.0)
    b = NMPC(vehicle, s).solve(x, np.full(3, 0.5), 0.0)
    assert np.abs(b.U).max() < 0.9 * vehicle.tau_max[2]
    np.testing.assert_allclose(b.U, 2 * a.U, rtol=1e-5, atol=1e-6)


def test_unconverged_policy(vehicle):
    s = NMPCSettings.preset("E4", max_iter=1, gtol=0.0, xtol=0.0, ftol=0.0)
    out = NMPC(vehicle, s).step(X0, np.ones(3), 0.0)
    assert out.status == "max_iter" and not out.fallback and out.iterations == 1
    strict = NMPC(vehicle, s.replace(accept_unconverged=False))
    out = strict.step(X0, np.ones(3), 0.0)
    assert out.fallback and out.status == "fallback:lm_max_iter"
    np.testing.assert_array_equal(out.tau_cmd, [4.0, 4.0, 0.0])
