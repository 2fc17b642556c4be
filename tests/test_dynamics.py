"""Dynamics (SPEC §1): analytic Jacobians against central finite differences, structure."""

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.linalg import expm
from thesis_reference import appendix_A_B

from auvftc.model import dynamics as dyn
from auvftc.model.vehicle import load_vehicle


def random_state(rng):
    return np.concatenate([rng.uniform(-5, 5, 2), rng.uniform(-math.pi, math.pi, 1),
                           rng.uniform(-1.5, 1.5, 2), rng.uniform(-0.5, 0.5, 1)])


def central_diff(fun, x0, eps):
    cols = []
    for j in range(len(x0)):
        e = np.zeros_like(x0)
        e[j] = eps
        cols.append((fun(x0 + e) - fun(x0 - e)) / (2 * eps))
    return np.stack(cols, axis=-1)


def rel_err(a, b):
    return np.max(np.abs(a - b)) / max(1.0, np.max(np.abs(b)))


@pytest.mark.parametrize("model", ["thesis_code", "thesis_text"])
@pytest.mark.parametrize("quad", [False, True])
def test_jacobians_match_central_differences(model, quad, rng):
    p = load_vehicle(model)
    if quad:
        p = p.replace(D_quad=np.array([30.0, 60.0, 10.0]))
    for _ in range(20):
        x = random_state(rng)
        tau = rng.uniform(-300, 300, 3)
        gamma = rng.uniform(0.1, 1.0, 3)
        d_c = np.array([*rng.uniform(-40, 40, 2), 0.0])
        A, B, Bg = dyn.jacobians(p, x, tau, gamma, d_c)
        eps = 1e-6
        A_fd = central_diff(lambda z: dyn.f(p, z, tau, gamma, d_c), x, eps)
        B_fd = central_diff(lambda z: dyn.f(p, x, z, gamma, d_c), tau, 1e-3)
        G_fd = central_diff(lambda z: dyn.f(p, x, tau, z, d_c), gamma, eps)
        assert rel_err(A, A_fd) <= 1e-6
        assert rel_err(B, B_fd) <= 1e-6
        assert rel_err(Bg, G_fd) <= 1e-6


@pytest.mark.parametrize("model", ["thesis_code", "thesis_text"])
def test_second_derivatives_match_differences_of_jacobian(model, rng):
    p = load_vehicle(model).replace(D_quad=np.array([30.0, 60.0, 10.0]))
    for _ in range(20):
        x = random_state(rng)
        d_c = np.array([*rng.uniform(-40, 40, 2), 0.0])
        tau = rng.uniform(-300, 300, 3)
        T = dyn.hessian_x(p, x, d_c)
        T_fd = central_diff(lambda z: dyn.jacobians(p, z, tau, None, d_c)[0], x, 1e-6)
        assert rel_err(T, T_fd) <= 1e-6
        # symmetric in the two differentiation indices
        assert np.allclose(T, np.swapaxes(T, 1, 2), atol=1e-14)


@pytest.mark.parametrize("model", ["thesis_code", "thesis_text"])
@pytest.mark.parametrize("quad", [False, True])
def test_f_is_the_spec_equation_of_motion(model, quad, rng):
    """f is SPEC §1 (eq. 2.10 with the current of eq. 2.19–2.20), term by term:

        eta_dot = J(psi) nu
        nu_dot  = M^-1 (Gamma tau + J(psi)^T d_c + w - C(nu) nu - D(nu) nu)

    Gamma = diag(gamma), d_c the NED drift force (3,), w the body-frame process force
    (3,), J(psi) = [[c, -s, 0], [s, c, 0], [0, 0, 1]]. The reference is built here from
    ``coriolis``, ``damping``, the vehicle's M (solved, not M_inv) and J written out;
    ``coriolis`` and ``damping`` are themselves checked against the matrices of SPEC §1
    first. 250 random states, inputs, gammas, drift forces and process forces per case;
    relative tolerance 1e-12 on the max-norm of x_dot. The shipped models have no
    quadratic damping, so ``quad`` adds some to exercise D(nu)'s |nu| terms."""
    p = load_vehicle(model)
    if quad:
        p = p.replace(D_quad=np.array([30.0, 60.0, 10.0]))
    m11, m22, m23 = p.M[0, 0], p.M[1, 1], p.M[1, 2]
    for _ in range(250):
        x = np.concatenate([rng.uniform(-50, 50, 2), rng.uniform(-2 * math.pi, 2 * math.pi, 1),
                            rng.uniform(-3, 3, 2), rng.uniform(-1, 1, 1)])
        tau = rng.uniform(p.tau_min, p.tau_max)
        gamma = rng.uniform(0.0, 1.2, 3)
        d_c = rng.uniform(-50, 50, 3)
        w = rng.normal(scale=20.0, size=3)
        psi, nu = x[2], x[3:]
        u, v, r = nu
        c, s = math.cos(psi), math.sin(psi)
        J = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        C = dyn.coriolis(p, nu)
        D = dyn.damping(p, nu)
        a = m22 * v + m23 * r
        np.testing.assert_array_equal(C, [[0, 0, -a], [0, 0, m11 * u], [a, -m11 * u, 0]])
        np.testing.assert_array_equal(D, p.D_lin + np.diag(p.D_quad * np.abs(nu)))
        force = np.diag(gamma) @ tau + J.T @ d_c + w - C @ nu - D @ nu
        ref = np.concatenate([J @ nu, np.linalg.solve(p.M, force)])
        got = dyn.f(p, x, tau, gamma, d_c, w)
        scale = np.abs(ref).max()
        assert np.abs(got - ref).max() <= 1e-12 * scale, (x, tau, gamma, d_c, w)


def test_thesis_code_jacobian_is_appendix_matrix(rng):
    """With diagonal M the analytic A is the appendix A matrix (lines 64–69)."""
    p = load_vehicle("thesis_code")
    x = random_state(rng)
    A_code, B_code = appendix_A_B(x)
    A, B, _ = dyn.jacobians(p, x, np.zeros(3))
    assert np.allclose(A, A_code, rtol=1e-13, atol=1e-13)
    assert np.allclose(B, B_code)


def test_coriolis_does_no_work(vehicle, rng):
    """nu^T C(nu) nu = 0 (C skew-symmetric in its action), the physical check of SPEC §1."""
    for _ in range(10):
        nu = rng.normal(size=3)
        assert abs(nu @ dyn.coriolis(vehicle, nu) @ nu) < 1e-9 * (1 + np.abs(nu).max() ** 3)


def test_zoh_matches_matrix_exponential_and_integral(rng):
    A = rng.normal(size=(4, 4)) - 2 * np.eye(4)
    B = rng.normal(size=(4, 2))
    Ad, Bd = dyn.zoh(A, B, 0.2)
    assert np.allclose(Ad, expm(0.2 * A), rtol=1e-12)
    # Bd = int_0^Ts e^{As} ds B by quadrature
    s = np.linspace(0, 0.2, 2001)
    vals = np.stack([expm(A * si) @ B for si in s])
    quad = np.trapezoid(vals, s, axis=0)
    assert np.allclose(Bd, quad, atol=1e-7)


@pytest.mark.parametrize("model", ["thesis_code", "thesis_text"])
def test_rk4_plant_integration_against_solve_ivp(model, rng):
    p = load_vehicle(model)
    x = np.array([0, 0, math.pi / 15, 0.2, -0.1, 0.05])
    tau = np.array([40.0, -20.0, 5.0])
    ref = solve_ivp(lambda t, z: dyn.f(p, z, tau), (0, 0.2), x, method="DOP853",
                    rtol=1e-12, atol=1e-13).y[:, -1]
    approx = dyn.integrate(p, x, tau, 0.2, substeps=20)
    assert np.max(np.abs(approx - ref)) < 1e-9
    # one-step F (RK4) is a fourth-order method: halving the step cuts the error ~16x
    e1 = np.max(np.abs(dyn.F(p, x, tau, 0.2, substeps=1) - ref))
    e2 = np.max(np.abs(dyn.F(p, x, tau, 0.2, substeps=2) - ref))
    assert 8 < e1 / e2 < 40


def test_current_form_reduces_and_drifts_with_water():
    p = load_vehicle("thesis_code")
    x = np.array([1.0, 2.0, 0.3, 0.4, 0.1, 0.02])
    tau = np.array([10.0, 5.0, 1.0])
    assert np.allclose(dyn.f_current(p, x, tau, V_c=np.zeros(2)), dyn.f(p, x, tau))
    # a vehicle at rest relative to the water, no thrust, moves with the current
    V = np.array([0.3, -0.2])
    psi = 0.7
    c, s = math.cos(psi), math.sin(psi)
    nu = np.array([c * V[0] + s * V[1], -s * V[0] + c * V[1], 0.0])
    xs = np.array([0.0, 0.0, psi, *nu])
    xdot = dyn.f_current(p, xs, np.zeros(3), V_c=V)
    assert np.allclose(xdot[:2], V, atol=1e-12) and np.allclose(xdot[2:], 0, atol=1e-12)


def test_simulate_helpers_agree_with_F():
    p = load_vehicle("thesis_code")
    x0 = np.array([0, 0, 0.2, 0.1, 0, 0])
    tau = np.array([4.0, 4.0, 0.0])
    held = dyn.simulate_held(p, x0, tau, 0.2, 5, gamma=np.array([0.5, 1, 1]))
    x = x0
    for k in range(5):
        x = dyn.F(p, x, tau, 0.2, gamma=np.array([0.5, 1, 1]))
        assert np.allclose(held[k], x, rtol=0, atol=1e-15)
    seq = dyn.simulate_inputs(p, x0, np.tile(tau, (5, 1)), 0.2, gamma=np.array([0.5, 1, 1]))
    assert np.array_equal(seq, held)


def test_wrap_angle():
    assert dyn.wrap_angle(math.pi) == math.pi
    assert dyn.wrap_angle(-math.pi) == math.pi
    assert abs(dyn.wrap_angle(3 * math.pi / 2) + math.pi / 2) < 1e-12
    assert np.allclose(dyn.wrap_angle(np.array([0.1, 2 * math.pi + 0.1])), [0.1, 0.1])
