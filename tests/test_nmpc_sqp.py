"""NMPC by Gauss–Newton SQP (``NMPCSettings.solver = "sqp"``, SPEC §6.1).

The SQP minimises the same cost (eq. 3.2) over the same box as the Levenberg–Marquardt
NMPC, so the LM is its oracle: same optimum (cost to 1e-6 relative; measured ~1e-12),
the KKT residual of the module docstring below ``kkt_tol`` at the answer, a
non-increasing cost, every iterate inside the input limits, one step per sample with
``rti``, the network QP solver giving the same optimum, and a closed loop on E3.1
whose positions agree with the LM's to 1e-6 m.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
import pytest

from auvftc.clib import KernelFallbackWarning
from auvftc.controllers import NMPC, NMPCSettings
from auvftc.controllers.mpc import align_heading
from auvftc.controllers.reference import Setpoint
from auvftc.model import dynamics
from auvftc.model.vehicle import load_vehicle

X0 = np.array([0.0, 0.0, math.pi / 15, 0.0, 0.0, 0.0])
G5 = np.array([0.25, 0.5, 0.75])
ONES = np.ones(3)
#: the LM as a tight oracle: its default ftol/xtol stop it a little short of the optimum
#: (positions of an E3.1 closed loop 2.4e-6 m away from the tight LM's)
TIGHT_LM = dict(gtol=1e-12, xtol=1e-15, ftol=1e-15, max_iter=300)


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle("thesis_code")


@pytest.fixture(scope="module")
def tight_vehicle(vehicle):
    """Input limits that bind in E4 (|X|, |Y| <= 20 N, |N| <= 4 N·m)."""
    return vehicle.replace(tau_min=np.array([-20.0, -20.0, -4.0]),
                           tau_max=np.array([20.0, 20.0, 4.0]))


def _r_bar(ctrl, x, t):
    r_bar = ctrl.reference.preview(t + ctrl.Ts * np.arange(1, ctrl.N + 1))
    align_heading(r_bar, float(x[2]))
    return r_bar


def _kkt(ctrl, x, g, t, U, u_prev):
    """The stopping measure of nmpc.py, computed here from scratch (independently of
    the SQP's buffers): max_j |J_j| |U_j - clip(U_j - J_j'r / |J_j|^2)| / |r|."""
    r, J = ctrl._res_jac(x, g, _r_bar(ctrl, x, t), U, u_prev)
    c = np.linalg.norm(J, axis=0)
    step = (J.T @ r) / c**2
    d = U - np.clip(U - step, ctrl._lo, ctrl._hi)
    return float(np.max(c * np.abs(d)) / np.linalg.norm(r)), r, J


def _cost(ctrl, x, g, t, U, u_prev):
    r = ctrl.residual(x, g, _r_bar(ctrl, x, t), U, u_prev)
    return float(r @ r)


def _states(seed, n):
    """States around the E3.1 / E4 operating region (position, heading, velocities)."""
    rng = np.random.default_rng(seed)
    out = [X0]
    for _ in range(n - 1):
        out.append(np.array([rng.uniform(-1, 3), rng.uniform(-1, 3), rng.uniform(-3, 3),
                             rng.uniform(-0.4, 0.4), rng.uniform(-0.2, 0.2),
                             rng.uniform(-0.3, 0.3)]))
    return out


# (preset, overrides, gamma, limits): E3.1 and E4, the long horizon N = 40 / Nu = 5,
# and E4 with binding input limits
CASES = [
    ("E3.1", {}, ONES, False),
    ("E3.1", {"N": 40, "Nu": 5}, ONES, False),
    ("E4", {}, G5, False),
    ("E4", {"N": 40, "Nu": 5}, ONES, False),
    ("E4", {}, G5, True),
    ("E3.1", {"N": 40, "Nu": 5}, ONES, True),
]


@pytest.mark.parametrize("preset, over, gamma, limits", CASES)
def test_sqp_reaches_the_lm_optimum(vehicle, tight_vehicle, preset, over, gamma, limits):
    p = tight_vehicle if limits else vehicle
    sqp = NMPC(p, NMPCSettings.preset(preset, solver="sqp", **over))
    lm = NMPC(p, NMPCSettings.preset(preset, **over))
    lm_tight = NMPC(p, NMPCSettings.preset(preset, **over, **TIGHT_LM))
    active = 0
    for i, x in enumerate(_states(7, 4)):
        t = 0.2 * i * 17
        a = lm.solve(x, gamma, t)
        b = sqp.solve(x, gamma, t)
        c = lm_tight.solve(x, gamma, t)
        assert b.status == "solved" and b.stop in ("kkt", "rounding")
        assert a.status == "solved" and c.status == "solved"
        # same optimum as the (default) LM to 1e-6 relative in the cost ...
        assert abs(b.cost - a.cost) <= 1e-6 * a.cost
        # ... and as good as the tight LM to 1e-9 (measured: ~1e-12)
        assert b.cost <= c.cost * (1 + 1e-9)
        # the reported cost is eq. 3.2 at the returned plan, which is feasible
        assert b.cost == pytest.approx(_cost(sqp, x, gamma, t, b.U, sqp.u_prev), rel=1e-12)
        assert (b.U >= sqp._lo).all() and (b.U <= sqp._hi).all()
        active += int((b.U == sqp._lo).any() or (b.U == sqp._hi).any())
    if limits:
        assert active >= 2          # the bounds really bind in these cases


@pytest.mark.parametrize("preset, over, gamma, limits", CASES[:1] + CASES[4:5])
def test_kkt_residual_below_tol_at_the_answer(vehicle, tight_vehicle, preset, over, gamma,
                                              limits):
    p = tight_vehicle if limits else vehicle
    ctrl = NMPC(p, NMPCSettings.preset(preset, solver="sqp", **over))
    x, u_prev = X0, ctrl.u_prev
    U0 = np.tile(u_prev, ctrl.Nu)
    kkt0, _, _ = _kkt(ctrl, x, gamma, 0.0, U0, u_prev)
    assert kkt0 > 1e3 * ctrl.settings.kkt_tol          # the warm start is far from it
    res = ctrl.solve(x, gamma, 0.0)
    kkt, r, J = _kkt(ctrl, x, gamma, 0.0, res.U, u_prev)
    assert res.stop == "kkt" and res.kkt <= ctrl.settings.kkt_tol
    assert kkt == pytest.approx(res.kkt, rel=1e-6, abs=1e-12)
    assert kkt <= ctrl.settings.kkt_tol
    # first-order conditions in the usual form: a variable at a bound has a gradient
    # pointing outwards, a free one a (scaled) zero gradient
    g = J.T @ r
    at_lo, at_hi = res.U <= ctrl._lo, res.U >= ctrl._hi
    assert (g[at_lo] >= 0).all() and (g[at_hi] <= 0).all()
    free = ~(at_lo | at_hi)
    scale = np.linalg.norm(J, axis=0) * np.linalg.norm(r)
    assert (np.abs(g[free]) <= 1e-6 * scale[free]).all()
    if limits:
        assert not free.all()


@pytest.mark.parametrize("preset, over, gamma, limits", CASES)
def test_cost_decreases_monotonically(vehicle, tight_vehicle, preset, over, gamma, limits):
    p = tight_vehicle if limits else vehicle
    ctrl = NMPC(p, NMPCSettings.preset(preset, solver="sqp", **over))
    for i, x in enumerate(_states(11, 3)):
        res = ctrl.solve(x, gamma, 0.2 * i)
        costs = np.array(res.costs)
        assert costs[0] == res.cost0 and costs[-1] == res.cost
        assert len(costs) == res.iterations + 1 or res.stop == "rounding"
        assert (np.diff(costs) < 0).all()
        assert res.cost < res.cost0 or res.iterations == 0


def test_every_iterate_within_the_bounds_property(vehicle):
    """Property test (fixed seed): random states, effectiveness, previous inputs,
    setpoints and input limits, many of them saturating. Every point the SQP evaluates
    is inside the box exactly, the plan and the command never exceed the limits."""
    rng = np.random.default_rng(20240611)
    saturated = 0
    for trial in range(40):
        lim = rng.uniform([5, 5, 1], [400, 400, 100])
        p = vehicle.replace(tau_min=-lim, tau_max=lim)
        ref = Setpoint((rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-4, 4)))
        preset = ("E3.1", "E4")[trial % 2]
        over = {"N": int(rng.integers(3, 25)), "Nu": int(rng.integers(1, 4))}
        ctrl = NMPC(p, NMPCSettings.preset(preset, solver="sqp", reference=ref,
                                           u0=rng.uniform(-lim, lim), **over))
        lo, hi = ctrl._lo, ctrl._hi
        seen = []
        point = ctrl._sqp_point

        def spy(x, g, rf, rb, U, u_prev, bR, seen=seen, point=point):
            seen.append(U.copy())
            return point(x, g, rf, rb, U, u_prev, bR)

        ctrl._sqp_point = spy
        x = np.concatenate((rng.uniform(-3, 3, 3), rng.uniform(-0.5, 0.5, 3)))
        g = rng.uniform(0.1, 1.0, 3)
        for k in range(4):
            out = ctrl.step(x, g, 0.2 * k)
            assert not out.fallback, out.status
            assert (out.tau_cmd >= p.tau_min).all() and (out.tau_cmd <= p.tau_max).all()
            U = ctrl.last_info["U"]
            assert (U >= lo).all() and (U <= hi).all() and out.violation == 0.0
            saturated += int((U == lo).any() or (U == hi).any())
            x = dynamics.integrate(p, x, out.tau_cmd, 0.2, gamma=g, substeps=2)
        assert seen and all((V >= lo).all() and (V <= hi).all() for V in seen)
    assert saturated >= 40          # the limits bind in a good share of the samples


def test_rti_takes_one_step_per_sample(vehicle):
    s = NMPCSettings.preset("E3.1", solver="sqp", rti=True)
    ctrl = NMPC(vehicle, s)
    full = NMPC(vehicle, s.replace(rti=False))
    res = ctrl.solve(X0, ONES, 0.0)
    ref = full.solve(X0, ONES, 0.0)
    assert res.status == "solved" and res.stop == "rti" and res.iterations == 1
    assert len(res.costs) == 2 and res.cost < res.cost0
    assert ref.iterations > 3 and res.cost > ref.cost * (1 + 1e-6)   # one step only
    assert res.kkt > s.kkt_tol
    x = X0.copy()
    for k in range(100):
        out = ctrl.step(x, ONES, 0.2 * k)
        assert out.status == "solved" and out.iterations == 1
        assert ctrl.last_info["sqp_iterations"] == 1
        x = dynamics.integrate(vehicle, x, out.tau_cmd, 0.2, substeps=4)
    # one Gauss–Newton step per sample from the shifted plan still settles the loop
    assert np.hypot(x[0] - 2.4, x[1] - 2.0) < 1e-3 and abs(x[2] - math.pi / 4) < 1e-3


@pytest.mark.parametrize("limits", [False, True])
def test_rnn_qp_solver_gives_the_same_optimum(vehicle, tight_vehicle, limits):
    """The network QP (tol 1e-9) inside the SQP: the cost of the daqp answer to 1e-9
    relative, the plan to 1e-6 of the input range."""
    p = tight_vehicle if limits else vehicle
    s = NMPCSettings.preset("E4", solver="sqp")
    a, b = NMPC(p, s), NMPC(p, s.replace(qp_solver="rnn"))
    for i, x in enumerate(_states(3, 3)):
        ra, rb = a.solve(x, G5, 0.2 * i), b.solve(x, G5, 0.2 * i)
        assert rb.status == "solved"
        assert abs(rb.cost - ra.cost) <= 1e-9 * ra.cost
        np.testing.assert_allclose(rb.U, ra.U, atol=1e-6 * float(np.max(p.tau_max)))
        assert (rb.U >= b._lo).all() and (rb.U <= b._hi).all()


def _loop(ctrl, p, steps, gamma=ONES):
    x = X0.copy()
    xs, outs = [], []
    for k in range(steps):
        out = ctrl.step(x, gamma, 0.2 * k)
        x = dynamics.integrate(p, x, out.tau_cmd, 0.2, gamma=gamma, substeps=4)
        xs.append(x)
        outs.append(out)
    return np.array(xs), outs


def test_e31_closed_loop_agrees_with_lm(vehicle):
    xs_s, outs = _loop(NMPC(vehicle, NMPCSettings.preset("E3.1", solver="sqp")), vehicle, 50)
    xs_l, _ = _loop(NMPC(vehicle, NMPCSettings.preset("E3.1", **TIGHT_LM)), vehicle, 50)
    assert all(o.status == "solved" and not o.fallback for o in outs)
    # measured: 3.8e-7 m and 1.1e-6 rad (kkt_tol = 1e-6; 2.7e-7 m with kkt_tol = 1e-7,
    # the floor where the cost no longer resolves the plan); the default LM is 2.4e-6 m
    # away from the tight one
    assert np.abs(xs_s[:, :2] - xs_l[:, :2]).max() < 1e-6
    assert np.abs(xs_s[:, 2] - xs_l[:, 2]).max() < 3e-6


def test_fd_jacobian_and_numpy_sensitivity_give_the_same_optimum(vehicle, no_compiler):
    """jacobian = "fd" and the numpy sensitivity (no C compiler: a warning) reach the
    optimum of the compiled kernel's SQP (computed first, from a process that had one)."""
    s = NMPCSettings.preset("E4", solver="sqp")
    with warnings.catch_warnings():
        warnings.simplefilter("error", KernelFallbackWarning)
        fd = NMPC(vehicle, s.replace(jacobian="fd"))        # needs no kernel: no warning
    with pytest.warns(KernelFallbackWarning, match="NMPC SQP sensitivity"):
        ref = NMPC(vehicle, s)
    assert ref._sens is None and "unavailable" in ref.kernel_note
    lm = NMPC(vehicle, NMPCSettings.preset("E4"))
    for ctrl in (fd, ref):
        res = ctrl.solve(X0, G5, 0.0)
        a = lm.solve(X0, G5, 0.0)
        assert res.status == "solved"
        assert abs(res.cost - a.cost) <= 1e-6 * a.cost


def test_compiled_and_numpy_sensitivity_take_the_same_steps(vehicle):
    s = NMPCSettings.preset("E4", solver="sqp")
    a = NMPC(vehicle, s)
    assert a._sens is not None, a.kernel_note
    b = NMPC(vehicle, s)
    b._sens = None                                  # the numpy oracle
    ra, rb = a.solve(X0, G5, 0.0), b.solve(X0, G5, 0.0)
    assert ra.iterations == rb.iterations
    np.testing.assert_allclose(ra.costs, rb.costs, rtol=1e-12)
    np.testing.assert_allclose(ra.U, rb.U, rtol=1e-9, atol=1e-9)


def test_unconverged_policy(vehicle):
    s = NMPCSettings.preset("E4", solver="sqp", max_iter=1)
    ctrl = NMPC(vehicle, s)
    out = ctrl.step(X0, ONES, 0.0)
    assert out.status == "max_iter" and not out.fallback and out.iterations == 1
    assert ctrl.last_info["sqp_stop"] == "max_iter"
    assert ctrl.last_info["kkt"] > s.kkt_tol
    assert ctrl.last_info["cost"] < ctrl.last_info["cost0"]
    strict = NMPC(vehicle, s.replace(accept_unconverged=False))
    out = strict.step(X0, ONES, 0.0)
    assert out.fallback and out.status == "fallback:sqp_max_iter"
    np.testing.assert_array_equal(out.tau_cmd, [4.0, 4.0, 0.0])


def test_warm_start_is_the_shifted_plan(vehicle):
    ctrl = NMPC(vehicle, NMPCSettings.preset("E4", solver="sqp"))
    seen = []
    solve = ctrl.solve

    def spy(x, g, t, U0=None, u_prev=None):
        seen.append(None if U0 is None else np.array(U0))
        return solve(x, g, t, U0, u_prev)

    ctrl.solve = spy
    ctrl.step(X0, G5, 0.0)
    U1 = ctrl.last_info["U"].copy()
    out = ctrl.step(X0, G5, 0.2)
    np.testing.assert_array_equal(seen[1], np.concatenate((U1[3:], U1[-3:])))
    assert ctrl.last_info["cost0"] == pytest.approx(
        _cost(ctrl, X0, G5, 0.2, seen[1], U1[:3]), rel=1e-12)
    assert not out.fallback and ctrl.last_info["cost"] < ctrl.last_info["cost0"]
    ctrl.reset()
    ctrl.step(X0, G5, 0.0)
    np.testing.assert_array_equal(seen[2], np.tile(ctrl.settings.u0, ctrl.Nu))


def test_nonfinite_prediction_falls_back(vehicle):
    ctrl = NMPC(vehicle, NMPCSettings.preset("E4", solver="sqp"))
    x = np.array([0.0, 0.0, 0.0, 1e200, 1e200, 1e200])
    out = ctrl.step(x, ONES, 0.0)
    assert out.fallback and out.status == "fallback:prediction_nonfinite"
    assert np.isfinite(out.tau_cmd).all()


def test_last_info_and_settings(vehicle):
    ctrl = NMPC(vehicle, NMPCSettings.preset("E3.1", solver="sqp"))
    ctrl.step(X0, ONES, 0.0)
    info = ctrl.last_info
    for key in ("cost", "cost0", "lm_status", "lm_iterations", "evaluations", "U",
                "sqp_iterations", "kkt", "sqp_stop", "qp_iterations"):
        assert key in info
    assert info["solver"] == "sqp" and info["sqp_iterations"] == info["lm_iterations"]
    s = NMPCSettings.from_dict({"preset": "E3.1", "solver": "sqp", "qp_solver": "rnn",
                                "kkt_tol": 1e-8, "rti": True})
    assert (s.solver, s.qp_solver, s.kkt_tol, s.rti) == ("sqp", "rnn", 1e-8, True)


@pytest.mark.parametrize("qp_solver", ["daqp", "rnn"])
def test_pickled_controller_continues_identically(vehicle, qp_solver):
    """A controller is part of an FMU state (pickled): the copy, with its QP solver,
    warm starts and compiled kernel, takes the same steps as the original."""
    import pickle

    ctrl = NMPC(vehicle, NMPCSettings.preset("E4", solver="sqp", qp_solver=qp_solver))
    x = X0.copy()
    for k in range(3):
        out = ctrl.step(x, G5, 0.2 * k)
        x = dynamics.integrate(vehicle, x, out.tau_cmd, 0.2, gamma=G5, substeps=4)
    clone = pickle.loads(pickle.dumps(ctrl))
    for k in range(3, 6):
        a, b = ctrl.step(x, G5, 0.2 * k), clone.step(x, G5, 0.2 * k)
        np.testing.assert_array_equal(a.tau_cmd, b.tau_cmd)
        assert a.iterations == b.iterations and a.status == b.status == "solved"
        x = dynamics.integrate(vehicle, x, a.tau_cmd, 0.2, gamma=G5, substeps=4)
