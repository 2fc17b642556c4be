"""MPC-NPLT and MPC-NPLPT: MPC-RNN linearised along the predicted trajectory
(docs/spec.md §4, "Linearisation along the trajectory"; docs/controllers.md).

The QP data of one linearisation by the compiled kernel (``mpc_build_traj``) against the
numpy oracle (``dynamics.rollout_sensitivity``), the linearisation's defining properties
(exact at the plan it is taken along, the derivative of the nonlinear prediction), the
closed loop against NMPC's optimum on E3.1 at N = 40, Nu = 5 (where MPC-NPL's single
point linearisation loses most), and the three paths (C core, Python orchestration,
numpy reference) against each other. The C core against the Python orchestration on
the E4.2 streams: tests/test_standalone_mpcrnn.py (its replays).
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from auvftc.controllers import MPCNPL, NMPC, MPCSettings, NMPCSettings
from auvftc.errors import ConfigError
from auvftc.model import dynamics
from auvftc.model.plant import X0_THESIS
from auvftc.model.vehicle import load_vehicle

P = load_vehicle("thesis_code")
E31_R = np.array([2.4, 2.0, math.pi / 4])


def _controller(lin="trajectory", kernel="fast", core=True, **kw):
    s = MPCSettings.preset(kw.pop("preset", "E3.1"), linearisation=lin, kernel=kernel, **kw)
    return MPCNPL(P, s, core=core)


def _rel(a, b):
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b))) /
                 max(1.0, float(np.max(np.abs(b)))))


@pytest.mark.parametrize("N,Nu,substeps,dmc,drift", [(9, 1, 1, False, False),
                                                     (20, 5, 2, True, True),
                                                     (40, 5, 1, False, True)])
def test_fast_build_equals_the_numpy_oracle(N, Nu, substeps, dmc, drift):
    rng = np.random.default_rng(N + Nu)
    c = _controller(N=N, Nu=Nu, model_substeps=substeps, dmc_offset=dmc,
                    drift_feedforward=drift, output_constraints=True)
    for _ in range(5):
        x = np.array([*rng.normal(0, 2, 2), rng.uniform(-3, 3), rng.uniform(0, 1.5),
                      *rng.normal(0, 0.2, 2)])
        g = rng.uniform(0.3, 1.0, 3)
        c.d_hat = rng.normal(0, 5, 3) * np.array([1, 1, 0])
        du_plan = rng.normal(0, 20, 3 * Nu)
        ctx = c.trajectory_context(x, 0.2 * 7, fast=False)
        ref, Y_ref, du_ref = c.build_problem_trajectory(x, g, du_plan, ctx, fast=False)
        fast, Y_fast, du_fast = c.build_problem_trajectory(x, g, du_plan, ctx, fast=True)
        assert np.array_equal(du_ref, du_fast)
        assert _rel(Y_fast, Y_ref) < 1e-13
        for name in ("y0", "G", "H", "f", "E", "lower", "upper"):
            assert _rel(getattr(fast, name), getattr(ref, name)) < 1e-9, name
        assert fast.Ad is None and ref.Ad is None


def test_the_linearisation_is_exact_at_its_plan_and_its_derivative():
    c = _controller(N=20, Nu=5)
    x = np.array([0.3, -0.2, 0.4, 0.8, 0.05, -0.02])
    g = np.array([0.6, 0.8, 0.7])
    du_plan = np.array([30.0, -10, 2, -5, 4, -1, 3, 0, 0.5, -2, 1, 0, 0, 0, 0.2])
    ctx = c.trajectory_context(x, 0.0, fast=False)
    prob, Y, du = c.build_problem_trajectory(x, g, du_plan, ctx, fast=True)
    # at the plan itself the linear model gives the nonlinear prediction
    lin = prob.y0.ravel() + prob.G @ du
    assert np.max(np.abs(lin - Y.ravel())) < 1e-12
    # G is the derivative of the nonlinear prediction with respect to the increments
    h = 1e-4
    for j in (0, 4, 8, 14):
        e = np.zeros_like(du)
        e[j] = h
        _, Yp, _ = c.build_problem_trajectory(x, g, du + e, ctx, fast=True)
        _, Ym, _ = c.build_problem_trajectory(x, g, du - e, ctx, fast=True)
        fd = (Yp - Ym).ravel() / (2 * h)
        assert np.max(np.abs(fd - prob.G[:, j])) < 1e-7 * max(1.0, np.max(np.abs(fd)))
    # a plan beyond the input limits is clipped to them before the rollout
    big = np.full(15, 1e4)
    U, du_big = c.plan_inputs(big, c.u_prev)
    assert np.all(U <= P.tau_max) and np.all(U >= P.tau_min)
    assert np.allclose(np.cumsum(du_big.reshape(5, 3), axis=0) + c.u_prev, U)


def _closed_loop(ctrl, steps):
    x = np.array(X0_THESIS, dtype=float)
    xs, us, lins = [], [], []
    u0 = np.array(ctrl.settings.u0, dtype=float)
    for k in range(steps):
        out = ctrl.step(x, np.ones(3), 0.2 * k)
        assert not out.status.startswith("fallback"), out.status
        lins.append(ctrl.last_info.get("linearisations", 0))
        us.append(out.tau_cmd)
        x = dynamics.integrate(P, x, out.tau_cmd, 0.2, substeps=4)
        xs.append(x)
    xs, us = np.array(xs), np.array(us)
    du = np.diff(np.vstack([u0, us]), axis=0)
    e = E31_R - xs[:, :3]
    return xs, float((du ** 2).mean(0).sum()), (e ** 2).mean(0), lins


@pytest.fixture(scope="module")
def e31_long_horizon():
    """E3.1 at N = 40, Nu = 5 for 60 samples: NMPC (the optimum) and MPC-NPL."""
    nm = NMPC(P, NMPCSettings.preset("E3.1", N=40, Nu=5))
    npl = _controller("point", N=40, Nu=5)
    return _closed_loop(nm, 60), _closed_loop(npl, 60)


@pytest.mark.parametrize("kernel,core", [("fast", True), ("fast", False), ("reference", True)])
def test_repeated_linearisation_reaches_nmpc_quality(e31_long_horizon, kernel, core):
    (xs_n, cost_n, mse_n, _), (_, cost_p, mse_p, _) = e31_long_horizon
    c = _controller("trajectory_repeated", kernel=kernel, core=core, N=40, Nu=5)
    xs, cost, mse, lins = _closed_loop(c, 60)
    # MPC-NPL's one point linearisation costs much more than the optimum here ...
    assert cost_p > 1.5 * cost_n
    # ... MPC-NPLPT is within 5 % of NMPC's control cost and of its MSE on every axis
    assert abs(cost / cost_n - 1) < 0.05
    assert np.all(np.abs(mse / mse_n - 1) < 0.05)
    assert np.max(np.abs(xs[:, :2] - xs_n[:, :2])) < 0.05
    assert 1 <= min(lins) and max(lins) <= 5 and max(lins) > 1


def test_single_trajectory_linearisation_improves_on_the_point():
    c = _controller("trajectory", N=40, Nu=5)
    _, cost, mse, lins = _closed_loop(c, 60)
    _, cost_p, mse_p, _ = _closed_loop(_controller("point", N=40, Nu=5), 60)
    assert cost < 0.7 * cost_p
    assert set(lins) == {1}


@pytest.mark.parametrize("lin", ["trajectory", "trajectory_repeated"])
def test_core_python_and_reference_paths_agree(lin):
    kw = dict(N=20, Nu=5, dmc_offset=True, output_constraints=True, preset="E4")
    runs = [_closed_loop(_controller(lin, kernel=k, core=c, **kw), 80)[0]
            for k, c in (("fast", True), ("fast", False), ("reference", True))]
    assert np.max(np.abs(runs[0] - runs[1])) < 1e-9      # the same compiled arithmetic
    assert np.max(np.abs(runs[0] - runs[2])) < 1e-6      # the network's tolerance


def test_one_linearisation_cap_is_the_trajectory_form():
    a = _closed_loop(_controller("trajectory", N=20, Nu=5), 40)[0]
    b = _closed_loop(_controller("trajectory_repeated", N=20, Nu=5, max_linearisations=1),
                     40)[0]
    assert np.array_equal(a, b)


def test_the_point_form_is_unchanged_and_default():
    assert MPCSettings().linearisation == "point"
    c = _controller("point", N=9, Nu=1)
    c.step(np.array(X0_THESIS, dtype=float), np.ones(3), 0.0)
    assert c.last_info["linearisations"] == 1


@pytest.mark.parametrize("key,value", [("linearisation", "trajectories"),
                                       ("max_linearisations", 0),
                                       ("linearisation_tol", -1.0)])
def test_bad_settings_name_the_key(key, value):
    with pytest.raises(ConfigError, match=f"mpc.{key}"):
        MPCSettings(**{key: value})
