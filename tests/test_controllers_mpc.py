"""MPC-NPL (MPC-RNN): closed form, constraints, warm start, closed loop with both QP backends."""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from auvftc.model import dynamics
from auvftc.controllers import MPCNPL, ControllerOutput, MPCSettings
from auvftc.model.vehicle import load_vehicle

BACKENDS = ("rnn", "osqp")
X0 = np.array([0.0, 0.0, math.pi / 15, 0.0, 0.0, 0.0])
G5 = np.array([0.25, 0.5, 0.75])


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle("thesis_code")


def closed_loop(ctrl, p, steps, gamma_at=lambda k: np.ones(3), x0=X0, substeps=4):
    """True-state feedback; plant = RK4 with substeps, gamma in plant = gamma_hat."""
    x = np.array(x0, dtype=float)
    xs, us, outs = [], [], []
    for k in range(steps):
        g = gamma_at(k)
        out = ctrl.step(x, g, k * ctrl.Ts)
        x = dynamics.integrate(p, x, out.tau_cmd, ctrl.Ts, gamma=g, substeps=substeps)
        xs.append(x)
        us.append(out.tau_cmd)
        outs.append(out)
    return np.array(xs), np.array(us), outs


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("preset", ["E3.1", "E4"])
def test_unconstrained_equals_closed_form(vehicle, backend, preset):
    s = MPCSettings.preset(preset, qp_backend=backend, output_constraints=True)
    ctrl = MPCNPL(vehicle, s)
    Qbar = np.kron(np.eye(s.N), s.Q)
    Rbar = np.kron(np.eye(s.Nu), s.R)
    x = np.array([2.3, 1.9, 0.7, 0.01, 0.0, 0.0])   # near the setpoint: nothing active
    for k in range(3):                              # also warm-started solves
        out = ctrl.step(x, np.ones(3), 0.2 * k)
        prob = ctrl.last_info["problem"]
        G, e = prob.G, (prob.r_bar - prob.y0).ravel()
        du_cf = np.linalg.solve(G.T @ Qbar @ G + Rbar, G.T @ Qbar @ e)
        assert prob.violation(du_cf) == 0.0            # really unconstrained here
        Ex = prob.E @ du_cf
        assert (Ex > prob.lower + 1e-6).all() and (Ex < prob.upper - 1e-6).all()
        du = ctrl.last_info["du"]
        assert np.linalg.norm(du - du_cf) <= 1e-8 * np.linalg.norm(du_cf)
        assert out.status == "solved" and not out.fallback
        np.testing.assert_allclose(out.tau_cmd, ctrl.u_prev)
        x = dynamics.integrate(vehicle, x, out.tau_cmd, 0.2, substeps=4)


def test_problem_matrices(vehicle):
    s = MPCSettings.preset("E4", Q=[1, 2, 3, 4, 5, 6], R=[1, 2, 3])
    ctrl = MPCNPL(vehicle, s)
    x = np.array([0.5, 0.3, 0.4, 0.1, 0.02, 0.01])
    prob = ctrl.build_problem(x, G5, 3.0)
    Qbar, Rbar = np.kron(np.eye(20), s.Q), np.kron(np.eye(5), s.R)
    G, e = prob.G, (prob.r_bar - prob.y0).ravel()
    np.testing.assert_allclose(prob.H, 2 * (G.T @ Qbar @ G + Rbar), rtol=1e-12)
    np.testing.assert_allclose(prob.f, -2 * G.T @ Qbar @ e, rtol=1e-10, atol=1e-12)
    # free trajectory with gamma_hat, B with diag(gamma_hat)
    np.testing.assert_array_equal(prob.y0, dynamics.simulate_held(vehicle, x, ctrl.u_prev,
                                                                   0.2, 20, G5))
    A, B, _ = dynamics.jacobians(vehicle, x, ctrl.u_prev, G5)
    np.testing.assert_allclose(B[3:], vehicle.M_inv * G5)
    Ad, Bd = dynamics.zoh(A, B, 0.2)
    np.testing.assert_allclose(prob.Bd, Bd)
    # reference preview r(t + Ts) ... r(t + N Ts)
    np.testing.assert_allclose(prob.r_bar[:, 0], ctrl.reference.preview(3.0 + 0.2 * np.arange(
        1, 21))[:, 0])
    # input rows: u_min - u_prev <= Itil du <= u_max - u_prev; no du rows, no y rows
    assert prob.E.shape == (15, 15) and prob.n_du == 0 and prob.n_y == 0
    np.testing.assert_allclose(prob.lower, np.tile(vehicle.tau_min - ctrl.u_prev, 5))
    # constraint rows for du limits (finite ones only) and outputs psi, r
    s2 = s.replace(du_min=[-10, -math.inf, -1], du_max=[10, math.inf, 1],
                   output_constraints=True)
    prob2 = MPCNPL(vehicle, s2).build_problem(x, G5, 3.0)
    assert prob2.n_du == 10 and prob2.n_y == 40 and prob2.E.shape == (15 + 10 + 40, 15)
    y_rows = prob2.E[25:]
    np.testing.assert_allclose(y_rows[0], prob2.G[2])
    np.testing.assert_allclose(y_rows[1], prob2.G[5])
    assert prob2.upper[25 + 1] == pytest.approx(vehicle.r_max - prob2.y0[0, 5])
    assert prob2.lower[25] == pytest.approx(-vehicle.psi_max - prob2.y0[0, 2])


def test_heading_is_wrapped(vehicle):
    s = MPCSettings.preset("E3.1", qp_backend="osqp")      # reference psi = pi/4
    wrapped, plain = MPCNPL(vehicle, s), MPCNPL(vehicle, s.replace(wrap_heading=False))

    def yaw(ctrl, psi):
        ctrl.reset(u0=np.zeros(3))
        return ctrl.step(np.array([2.4, 2.0, psi, 0, 0, 0]), np.ones(3), 0.0).tau_cmd

    # one full turn more than the reference: nothing to do (unwrapped: turn back 2 pi)
    assert np.abs(yaw(wrapped, math.pi / 4 + 2 * math.pi)).max() < 1e-6
    np.testing.assert_allclose(wrapped.last_info["problem"].r_bar[:, 2],
                               math.pi / 4 + 2 * math.pi)
    assert yaw(plain, math.pi / 4 + 2 * math.pi)[2] < -1.0
    # 3 rad ahead of the reference: turn back (both)
    assert yaw(wrapped, math.pi / 4 + 3.0)[2] < 0
    assert yaw(plain, math.pi / 4 + 3.0)[2] < 0
    # 4 rad ahead = 2.28 rad behind: go on turning, the short way (unwrapped: 4 rad back)
    assert yaw(wrapped, math.pi / 4 + 4.0)[2] > 0
    assert yaw(plain, math.pi / 4 + 4.0)[2] < 0
    # the reference preview is unwrapped along the horizon and shifted as one piece
    from auvftc.controllers.mpc import align_heading
    r = np.zeros((4, 6))
    r[:, 2] = [3.1, -3.1, -3.0, 3.05]
    align_heading(r, 3.0 - 4 * math.pi)
    np.testing.assert_allclose(np.diff(r[:, 2]), [2 * math.pi - 6.2, 0.1, 6.05 - 2 * math.pi])
    assert abs(r[0, 2] - (3.0 - 4 * math.pi)) <= math.pi


@pytest.mark.parametrize("backend, qp_settings, plan_tol", [
    ("osqp", {}, 1e-8),
    # (a generous iteration budget: this test is about feasibility, not speed; with
    # increment limits the network needed up to ~18000 steps, near its default cap)
    ("rnn", {"tol": 1e-11, "max_iter": 200_000}, 1e-8),
    # at the network's default tol = 1e-9 its plan is accurate to ~2e-8 N on later moves
    ("rnn", {"max_iter": 200_000}, 1e-7),
])
def test_active_constraints_respected(backend, qp_settings, plan_tol):
    p = load_vehicle("thesis_code").replace(tau_min=np.array([-30.0, -30.0, -5.0]),
                                            tau_max=np.array([30.0, 30.0, 5.0]))
    dmax = np.array([8.0, 8.0, 2.0])
    s = MPCSettings.preset("E4", qp_backend=backend, du_min=-dmax, du_max=dmax,
                           output_constraints=True, qp_settings=qp_settings)
    ctrl = MPCNPL(p, s)
    x = X0.copy()
    u_prev = ctrl.u_prev
    hits_u = hits_du = 0
    iters = []
    for k in range(40):
        out = ctrl.step(x, np.ones(3), 0.2 * k)
        assert out.status == "solved" and not out.fallback, out.status
        u = out.tau_cmd
        iters.append(out.iterations)
        # the applied input: input limits and increment limits
        assert (u <= p.tau_max + 1e-8).all() and (u >= p.tau_min - 1e-8).all()
        assert (np.abs(u - u_prev) <= dmax + 1e-8).all()
        # ... and the output constraints of the first predicted sample
        prob = ctrl.last_info["problem"]
        y1 = prob.y0[0] + prob.G[:6, :3] @ (u - u_prev)
        assert abs(y1[5]) <= p.r_max + 1e-8 and abs(y1[2]) <= p.psi_max + 1e-8
        # the applied plan (first move as applied, later moves as planned)
        assert out.violation <= plan_tol
        hits_u += int(np.any(np.abs(u) >= p.tau_max - 1e-9))
        hits_du += int(np.any(np.abs(u - u_prev) >= dmax - 1e-9))
        u_prev = u
        x = dynamics.integrate(p, x, u, 0.2, substeps=4)
    assert hits_u > 10 and hits_du > 3     # the constraints really were active
    print(f"{backend} {dict(qp_settings)}: iterations median {np.median(iters):.0f}, "
          f"max {max(iters)}")


@pytest.mark.parametrize("case", ["E3.1", "E4.2-G4", "E4.2-G5"])
def test_backends_agree_in_closed_loop(vehicle, case):
    if case == "E3.1":
        preset, gamma_at = "E3.1", (lambda k: np.ones(3))
    else:
        fault = {"G4": np.full(3, 0.1), "G5": G5}[case.split("-")[1]]
        preset, gamma_at = "E4", (lambda k: np.ones(3) if k < 50 else fault)
    runs = {}
    for backend in BACKENDS:
        ctrl = MPCNPL(vehicle, MPCSettings.preset(preset, qp_backend=backend))
        runs[backend] = closed_loop(ctrl, vehicle, 100, gamma_at)
        assert all(o.status == "solved" for o in runs[backend][2])
    (xr, ur, _), (xo, uo, _) = runs["rnn"], runs["osqp"]
    assert np.abs(xr - xo).max() <= 1e-6
    assert np.abs(ur - uo).max() <= 1e-6 * np.abs(uo).max()
    if case == "E3.1":   # reaches the setpoint [2.4, 2, pi/4] within 20 s
        assert np.hypot(xr[-1, 0] - 2.4, xr[-1, 1] - 2.0) < 1e-3
        assert abs(xr[-1, 2] - math.pi / 4) < 1e-3
        assert np.abs(xr[-1, 3:]).max() < 1e-3
    else:                # tracks the Chapter 4 cosine after the fault
        t = 100 * 0.2
        ref = np.array([0.5 * math.cos(t / (3 * math.pi)) + 1.5, 2.5, math.pi / 3])
        assert np.abs(xr[-1, :3] - ref).max() < 0.05


def test_output_and_state(vehicle):
    ctrl = MPCNPL(vehicle, MPCSettings.preset("E3.1"))
    start = time.perf_counter()
    out = ctrl.step(X0, np.ones(3), 0.0)
    wall = time.perf_counter() - start
    assert isinstance(out, ControllerOutput)
    assert out.tau_cmd.shape == (3,) and not out.tau_cmd.flags.writeable
    assert 0 < out.solve_time <= wall     # timed inside the call
    assert out.iterations >= 0 and out.violation >= 0
    # the command is the first move of the plan, u0 + du(0), and the same as with the
    # other QP solver (OSQP; the two agree to ~1e-10 N here)
    u0 = np.array([4.0, 4.0, 0.0])
    np.testing.assert_array_equal(out.tau_cmd, u0 + ctrl.last_info["du"][:3])
    ref = MPCNPL(vehicle, MPCSettings.preset("E3.1", qp_backend="osqp")).step(
        X0, np.ones(3), 0.0)
    np.testing.assert_allclose(out.tau_cmd, ref.tau_cmd, rtol=0, atol=1e-6)
    np.testing.assert_array_equal(ctrl.u_prev, out.tau_cmd)
    ctrl.reset()
    np.testing.assert_array_equal(ctrl.u_prev, [4.0, 4.0, 0.0])
    ctrl.reset(u0=[1.0, 2.0, 3.0])
    np.testing.assert_array_equal(ctrl.u_prev, [1.0, 2.0, 3.0])
    # after reset the same step gives the same result (no hidden state left)
    ctrl.reset()
    out2 = ctrl.step(X0, np.ones(3), 0.0)
    np.testing.assert_allclose(out2.tau_cmd, out.tau_cmd, rtol=1e-12)


def test_warm_start_is_shifted_solution(vehicle):
    ctrl = MPCNPL(vehicle, MPCSettings.preset("E4", qp_backend="osqp"))
    ctrl.step(X0, np.ones(3), 0.0)
    du = np.array(ctrl.last_info["du"])
    warm = ctrl._warm
    np.testing.assert_array_equal(warm.x[:12], du[3:])
    np.testing.assert_array_equal(warm.x[12:], 0.0)


def test_dmc_offset(vehicle):
    # model mismatch: the plant is 30 % heavier in surge; with the DMC offset the
    # free response is corrected by d(k) = y(k) - y(k|k-1)
    s = MPCSettings.preset("E3.1", qp_backend="osqp", dmc_offset=True)
    ctrl = MPCNPL(vehicle, s)
    out = ctrl.step(X0, np.ones(3), 0.0)
    pred = dynamics.F(vehicle, X0, out.tau_cmd, 0.2)
    x1 = pred + np.array([0.01, -0.02, 0.03, 0.0, 0.0, 0.0])
    ctrl.step(x1, np.ones(3), 0.2)
    prob = ctrl.last_info["problem"]
    y0_plain = dynamics.simulate_held(vehicle, x1, out.tau_cmd, 0.2, 9, np.ones(3))
    np.testing.assert_allclose(prob.y0 - y0_plain,
                               np.tile([0.01, -0.02, 0.03, 0, 0, 0], (9, 1)), atol=1e-12)
    # without the option no offset
    ctrl2 = MPCNPL(vehicle, s.replace(dmc_offset=False))
    ctrl2.step(X0, np.ones(3), 0.0)
    ctrl2.step(x1, np.ones(3), 0.2)
    np.testing.assert_array_equal(ctrl2.last_info["problem"].y0, y0_plain)
