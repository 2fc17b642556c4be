"""Linear MPC baseline: one-time linearisation, thesis free response, closed form."""

from __future__ import annotations

import math

import numpy as np
import pytest

from auvftc.model import dynamics
from auvftc.controllers import LinearMPC, LMPCSettings
from auvftc.controllers.mpc import step_response_G
from auvftc.model.vehicle import load_vehicle

X0 = np.array([0.0, 0.0, math.pi / 15, 0.0, 0.0, 0.0])


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle("thesis_code")


@pytest.mark.parametrize("preset", ["E3.1", "E4"])
def test_closed_form_and_free_response(vehicle, preset):
    s = LMPCSettings.preset(preset)
    ctrl = LinearMPC(vehicle, s)
    # linearised once at (x0, u0), nominal gamma, ZOH
    A, B, _ = dynamics.jacobians(vehicle, s.x0, s.u0)
    Ad, Bd = dynamics.zoh(A, B, s.Ts)
    np.testing.assert_allclose(ctrl.Ad, Ad)
    G = step_response_G(Ad, Bd, s.N, s.Nu)
    x = np.array([0.4, 0.2, 0.5, 0.1, -0.05, 0.02])
    u_prev = np.array([50.0, -20.0, 4.0])
    ctrl.reset(u0=u_prev)
    # the thesis's recursion (appendix A lines 134-139), written out
    Xf = [Ad @ (x - s.x0) + Bd @ (u_prev - s.u0)]
    for _ in range(s.N - 1):
        Xf.append(Ad @ Xf[-1] + Bd @ (u_prev - s.u0))
    y_free = np.array(Xf) + s.x0
    np.testing.assert_allclose(ctrl.free_response(x), y_free, rtol=1e-12, atol=1e-12)
    t = 1.0
    out = ctrl.step(x, np.ones(3), t)
    r_bar = s.reference.preview(t + s.Ts * np.arange(1, s.N + 1))
    Qbar, Rbar = np.kron(np.eye(s.N), s.Q), np.kron(np.eye(s.Nu), s.R)
    du = np.linalg.solve(G.T @ Qbar @ G + Rbar, G.T @ Qbar @ (r_bar - y_free).ravel())
    np.testing.assert_allclose(ctrl.last_info["du"], du, rtol=1e-8,
                               atol=1e-8 * np.abs(du).max())
    np.testing.assert_allclose(out.tau_cmd, np.clip(u_prev + du[:3], vehicle.tau_min,
                                                    vehicle.tau_max), rtol=1e-8)
    assert out.status == "solved" and out.iterations == 0


def test_saturates_and_ignores_gamma(vehicle):
    ctrl = LinearMPC(vehicle, LMPCSettings.preset("E4"))
    far = np.array([-20.0, 30.0, 0.0, 0.0, 0.0, 0.0])
    out = ctrl.step(far, np.ones(3), 0.0)
    assert (np.abs(out.tau_cmd) <= vehicle.tau_max).all()
    assert (np.abs(out.tau_cmd) == vehicle.tau_max).any()
    ctrl.reset()
    out2 = ctrl.step(far, np.full(3, 0.3), 0.0)
    np.testing.assert_array_equal(out.tau_cmd, out2.tau_cmd)


@pytest.mark.parametrize("preset, gamma", [("E3.1", np.ones(3)), ("E4", np.array([1, 0.5, 0.75]))])
def test_closed_loop_bounded(vehicle, preset, gamma):
    ctrl = LinearMPC(vehicle, LMPCSettings.preset(preset))
    x = X0.copy()
    xs, us = [], []
    for k in range(100):
        out = ctrl.step(x, gamma, 0.2 * k)
        assert not out.fallback
        x = dynamics.integrate(vehicle, x, out.tau_cmd, 0.2, gamma=gamma, substeps=4)
        xs.append(x)
        us.append(out.tau_cmd)
    xs, us = np.array(xs), np.array(us)
    assert np.isfinite(xs).all()
    assert np.abs(xs[:, :2]).max() < 5.0 and np.abs(xs[:, 3:]).max() < 2.0
    assert (np.abs(us) <= vehicle.tau_max).all()
    ref = ctrl.reference(100 * 0.2)[:3]
    # the linear model is wrong away from (x0, u0): an offset remains, but it is small.
    # Measured at t = 20 s: E3.1 (0.026, 0.038, 0.000), E4 (-0.005, -0.060, 0.000);
    # a zero command leaves (-2.4, -2.0, -0.58) / (-1.24, -2.5, -0.84), holding u0
    # (-2.1, -1.2, -0.59) / (-0.88, -2.07, -0.85)
    assert np.abs(xs[-1, :3] - ref).max() < 0.2
