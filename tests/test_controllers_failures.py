"""Failure paths: bad input raises InputError; failed solves and overflowing predictions
fall back to the last input (never NaN), with a status that says why."""

from __future__ import annotations

import math

import numpy as np
import pytest

from auvftc.model import dynamics
from auvftc.controllers import MPCNPL, NMPC, LinearMPC, LMPCSettings, MPCSettings, NMPCSettings
from auvftc.errors import ConfigError, InputError
from auvftc.qp import QPResult
from auvftc.model.vehicle import load_vehicle

X0 = np.array([0.0, 0.0, math.pi / 15, 0.0, 0.0, 0.0])
KINDS = [(MPCNPL, MPCSettings), (NMPC, NMPCSettings), (LinearMPC, LMPCSettings)]


@pytest.fixture(scope="module")
def vehicle():
    return load_vehicle("thesis_code")


@pytest.mark.parametrize("cls, scls", KINDS)
@pytest.mark.parametrize("x_hat, gamma_hat, t, name", [
    (np.r_[X0[:5], math.nan], np.ones(3), 0.0, "x_hat"),
    (np.r_[X0[:5], math.inf], np.ones(3), 0.0, "x_hat"),
    (X0[:5], np.ones(3), 0.0, "x_hat"),
    ("abc", np.ones(3), 0.0, "x_hat"),
    (X0, [1.0, math.nan, 1.0], 0.0, "gamma_hat"),
    (X0, np.ones(4), 0.0, "gamma_hat"),
    (X0, np.ones(3), math.nan, "t"),
    (X0, np.ones(3), "0", "t"),
])
def test_bad_input_raises_input_error(vehicle, cls, scls, x_hat, gamma_hat, t, name):
    ctrl = cls(vehicle, scls.preset("E3.1"))
    ctrl.step(X0, np.ones(3), 0.0)
    before = ctrl.u_prev
    with pytest.raises(InputError, match=name):
        ctrl.step(x_hat, gamma_hat, t)
    np.testing.assert_array_equal(ctrl.u_prev, before)     # state unchanged
    out = ctrl.step(X0, np.ones(3), 0.2)                    # and still usable
    assert np.isfinite(out.tau_cmd).all()


@pytest.mark.parametrize("cls, scls", KINDS)
def test_construction_and_reset_errors(vehicle, cls, scls):
    with pytest.raises(ConfigError, match="params"):
        cls("thesis_code", scls())
    with pytest.raises(ConfigError, match="settings"):
        cls(vehicle, {"N": 3})
    with pytest.raises(ConfigError, match="u0"):
        cls(vehicle, scls(u0=[500.0, 0.0, 0.0]))
    ctrl = cls(vehicle, scls.preset("E3.1"))
    with pytest.raises(InputError, match="u0"):
        ctrl.reset(u0=[0.0, 0.0, 101.0])
    with pytest.raises(InputError, match="u0"):
        ctrl.reset(u0=[0.0, math.nan, 0.0])


def test_unknown_qp_setting_is_a_config_error(vehicle):
    with pytest.raises(ConfigError, match="bogus"):
        MPCNPL(vehicle, MPCSettings(qp_backend="rnn", qp_settings={"bogus": 1}))
    with pytest.raises(ConfigError, match="bogus"):
        MPCNPL(vehicle, MPCSettings(qp_backend="osqp", qp_settings={"bogus": 1}))


def _fake_result(status, n=15, m=15, x=None):
    return QPResult(x=np.zeros(n) if x is None else x, status=status, iterations=123,
                    residual=1.0, solve_time=0.0, z=np.zeros(m))


# The tests that replace the QP solver run the Python orchestration (core=False): the
# default fast MPCNPL solves inside the C core, whose fallbacks are checked against this
# orchestration in tests/test_standalone_mpcrnn.py (qp_max_iter, qp_infeasible,
# qp_invalid, prediction_nonfinite) and below (test_core_fallbacks_...).
@pytest.mark.parametrize("status", ["max_iter", "infeasible", "numerical_error"])
def test_failed_qp_falls_back_to_last_input(vehicle, status, monkeypatch):
    ctrl = MPCNPL(vehicle, MPCSettings.preset("E4"), core=False)
    ctrl.step(X0, np.ones(3), 0.0)
    u_last = ctrl.u_prev
    assert ctrl._warm is not None
    monkeypatch.setattr(ctrl._solver, "solve",
                        lambda qp, warm_start=None: _fake_result(status, x=np.full(15, 50.0)))
    out = ctrl.step(X0, np.ones(3), 0.2)
    assert out.fallback and out.status == f"fallback:qp_{status}"
    assert out.iterations == 123
    np.testing.assert_array_equal(out.tau_cmd, u_last)
    assert ctrl._warm is None                       # the warm start is dropped


@pytest.mark.parametrize("accept", [False, True])
def test_core_fallbacks_and_unconverged_qps(vehicle, accept):
    """The core-backed controller (the default fast path): a QP capped at 2 iterations
    with binding increment limits falls back to the last input (status, iterations, the
    error text) or, accepted, applies the unconverged plan; a surge speed whose
    prediction overflows falls back with prediction_nonfinite."""
    s = MPCSettings.preset("E4", du_min=[-0.5] * 3, du_max=[0.5] * 3,
                           accept_unconverged=accept,
                           qp_settings={"max_iter": 2, "polish": False})
    ctrl = MPCNPL(vehicle, s)
    assert ctrl._core is not None, ctrl.kernel_note
    out = ctrl.step(X0, np.ones(3), 0.0)
    if accept:
        assert out.status == "max_iter" and not out.fallback and out.iterations == 2
        assert ctrl.last_info["qp_status"] == "max_iter"
        np.testing.assert_array_equal(out.tau_cmd, np.clip(
            np.array([4.0, 4.0, 0.0]) + np.clip(ctrl.last_info["du"][:3], -0.5, 0.5),
            vehicle.tau_min, vehicle.tau_max))
    else:
        assert out.fallback and out.status == "fallback:qp_max_iter"
        assert out.iterations == 2 and "max_iter" in ctrl.last_info["error"]
        np.testing.assert_array_equal(out.tau_cmd, [4.0, 4.0, 0.0])
        assert out.violation == 0.0
    bad = X0.copy()
    bad[3] = 1e160
    out = ctrl.step(bad, np.ones(3), 0.2)
    assert out.status == "fallback:prediction_nonfinite" and "problem" not in ctrl.last_info
    assert np.isfinite(out.tau_cmd).all()


def test_unconverged_qp_can_be_accepted(vehicle, monkeypatch):
    ctrl = MPCNPL(vehicle, MPCSettings.preset("E4", accept_unconverged=True), core=False)
    monkeypatch.setattr(ctrl._solver, "solve",
                        lambda qp, warm_start=None: _fake_result("max_iter",
                                                                 x=np.full(15, 500.0)))
    out = ctrl.step(X0, np.ones(3), 0.0)
    assert out.status == "max_iter" and not out.fallback
    np.testing.assert_array_equal(out.tau_cmd, vehicle.tau_max)   # saturated
    assert out.violation > 0                                      # the plan is infeasible
    # ...but a non-finite solution or an infeasible status always falls back
    monkeypatch.setattr(ctrl._solver, "solve",
                        lambda qp, warm_start=None: _fake_result("infeasible"))
    assert ctrl.step(X0, np.ones(3), 0.2).status == "fallback:qp_infeasible"


def test_solver_exception_falls_back(vehicle, monkeypatch):
    from auvftc.errors import SolverError
    ctrl = MPCNPL(vehicle, MPCSettings.preset("E3.1"), core=False)

    def boom(qp, warm_start=None):
        raise SolverError("internal failure")
    monkeypatch.setattr(ctrl._solver, "solve", boom)
    out = ctrl.step(X0, np.ones(3), 0.0)
    assert out.fallback and out.status == "fallback:qp_solver_error"
    np.testing.assert_array_equal(out.tau_cmd, [4.0, 4.0, 0.0])
    assert "internal failure" in ctrl.last_info["error"]


@pytest.mark.parametrize("cls, scls, backend", [
    (MPCNPL, MPCSettings, "rnn"), (MPCNPL, MPCSettings, "osqp"),
    (NMPC, NMPCSettings, None), (LinearMPC, LMPCSettings, None),
])
def test_thesis_text_vehicle_with_e4_tuning_never_nan(cls, scls, backend):
    # SPEC §1: with the thesis_text parameters and Q = 5e4 I the vehicle is driven to
    # several m/s within a second and the held-input prediction overflows.
    p = load_vehicle("thesis_text")
    kw = {"qp_backend": backend} if backend else {}
    ctrl = cls(p, scls.preset("E4", **kw))
    x = X0.copy()
    outs = []
    for k in range(30):
        out = ctrl.step(x, np.ones(3), 0.2 * k)
        assert np.isfinite(out.tau_cmd).all()
        assert (out.tau_cmd <= p.tau_max).all() and (out.tau_cmd >= p.tau_min).all()
        assert math.isfinite(out.violation) and math.isfinite(out.solve_time)
        assert out.status == "solved" or out.status.startswith(("fallback:", "max_iter"))
        assert out.fallback == out.status.startswith("fallback:")
        outs.append(out)
        x = dynamics.integrate(p, x, out.tau_cmd, 0.2, substeps=8)
        assert np.isfinite(x).all()
    if cls is MPCNPL:
        reasons = {o.status for o in outs if o.fallback}
        assert "fallback:prediction_nonfinite" in reasons
        fb = next(o for o in outs if o.fallback)
        # the fallback holds the last applied input
        i = outs.index(fb)
        np.testing.assert_array_equal(fb.tau_cmd, outs[i - 1].tau_cmd)


@pytest.mark.parametrize("cls, scls", KINDS[:2])
@pytest.mark.parametrize("x_hat", [[0.0, 0.0, 0.0, 5.0, 20.0, 5.0],
                                   [0.0, 0.0, 0.0, 500.0, -2000.0, 50.0]])
def test_prediction_overflow_is_reported_not_raised(cls, scls, x_hat):
    p = load_vehicle("thesis_text")
    ctrl = cls(p, scls.preset("E4"))
    ctrl.reset(u0=p.tau_max)
    with np.errstate(all="raise"):        # no floating-point warning escapes either
        out = ctrl.step(np.array(x_hat), np.ones(3), 0.0)
    assert out.status == "fallback:prediction_nonfinite" and out.fallback
    np.testing.assert_array_equal(out.tau_cmd, p.tau_max)
