"""Controller settings (strict keys, validation, presets) and references."""

from __future__ import annotations

import math

import numpy as np
import pytest

from auvftc.controllers import (CH4_COSINE, E31_SETPOINT, Cosine, LMPCSettings, MPCSettings,
                                NMPCSettings, Setpoint, Waypoints, reference_from_dict)
from auvftc.errors import ConfigError, InputError

ALL = (MPCSettings, NMPCSettings, LMPCSettings)


@pytest.mark.parametrize("cls", ALL)
def test_defaults_are_chapter4(cls):
    s = cls()
    assert (s.Ts, s.N, s.Nu) == (0.2, 20, 5)
    np.testing.assert_array_equal(s.Q, 5e4 * np.eye(6))
    np.testing.assert_array_equal(s.R, np.eye(3))
    np.testing.assert_array_equal(s.u0, [4.0, 4.0, 0.0])
    assert s.reference == CH4_COSINE


@pytest.mark.parametrize("cls", ALL)
def test_presets(cls):
    e31 = cls.preset("E3.1")
    assert (e31.N, e31.Nu) == (9, 1)
    np.testing.assert_array_equal(e31.Q, 1e4 * np.eye(6))
    assert e31.reference == E31_SETPOINT
    e4 = cls.from_dict({"preset": "E4"})
    assert (e4.N, e4.Nu) == (20, 5)
    np.testing.assert_array_equal(e4.Q, 5e4 * np.eye(6))
    # a preset with an override, from a table
    s = cls.from_dict({"preset": "E3.1", "N": 11, "R": [1, 2, 3]})
    assert (s.N, s.Nu) == (11, 1)
    np.testing.assert_array_equal(s.R, np.diag([1.0, 2.0, 3.0]))


@pytest.mark.parametrize("cls", ALL)
def test_round_trip(cls):
    s = cls.preset("E3.1", Q=[1, 2, 3, 4, 5, 6])
    assert cls.from_dict(s.to_dict()) == s
    assert cls.from_dict(s.to_dict()) != cls()


@pytest.mark.parametrize("cls", ALL)
def test_unknown_key_named_with_allowed_list(cls):
    with pytest.raises(ConfigError) as exc:
        cls.from_dict({"N": 10, "horizon": 3})
    msg = str(exc.value)
    assert "'horizon'" in msg and "allowed keys" in msg and "Nu" in msg and "Ts" in msg


@pytest.mark.parametrize("cls", ALL)
@pytest.mark.parametrize("key, value", [
    ("N", 2.5), ("N", "9"), ("Nu", True), ("Ts", "0.2"), ("Q", "big"), ("u0", [1, 2]),
    ("wrap_heading", 1), ("model_substeps", 1.0), ("preset", "E9"),
])
def test_wrong_type_names_key(cls, key, value):
    with pytest.raises(ConfigError, match=key):
        cls.from_dict({key: value})


@pytest.mark.parametrize("cls", ALL)
@pytest.mark.parametrize("key, value", [
    ("N", 0), ("Nu", 21), ("Ts", 0.0), ("Ts", -1), ("Ts", math.nan), ("Q", -1.0),
    ("Q", [1, 1, 1, 1, 1, -1]), ("R", 0.0), ("R", [[1, 2, 0], [0, 1, 0], [0, 0, 1]]),
    ("u0", [1, math.inf, 0]), ("model_substeps", 0),
])
def test_bad_value_names_key(cls, key, value):
    with pytest.raises(ConfigError, match=key):
        cls.from_dict({key: value})


@pytest.mark.parametrize("key, value", [
    ("qp_backend", "quadprog"), ("du_min", [1, -1, -1]), ("du_max", [-1, 1, 1]),
    ("du_max", [1, 1]), ("dmc_offset", "yes"), ("output_constraints", 0),
    ("qp_settings", 3), ("qp_settings", {"tol": [1, 2]}),
])
def test_mpc_specific_bad_values(key, value):
    with pytest.raises(ConfigError, match=key):
        MPCSettings.from_dict({key: value})


@pytest.mark.parametrize("key, value", [
    ("max_iter", 0), ("gtol", -1e-3), ("mu0", 0.0), ("jacobian", "exact"),
    ("accept_unconverged", "no"),
])
def test_nmpc_specific_bad_values(key, value):
    with pytest.raises(ConfigError, match=key):
        NMPCSettings.from_dict({key: value})


def test_lmpc_x0():
    assert LMPCSettings().x0.tolist() == [0.0, 0.0, math.pi / 15, 0.0, 0.0, 0.0]
    with pytest.raises(ConfigError, match="x0"):
        LMPCSettings.from_dict({"x0": [0, 0, 0]})


def test_mpc_fields_and_inf_limits():
    s = MPCSettings.from_dict({"qp_backend": "osqp", "qp_settings": {"eps_abs": 1e-9},
                               "du_min": [-10, -math.inf, -5], "du_max": [10, math.inf, 5],
                               "output_constraints": True, "dmc_offset": True})
    assert s.qp_backend == "osqp" and s.qp_settings["eps_abs"] == 1e-9
    assert np.isinf(s.du_min[1]) and s.output_constraints and s.dmc_offset
    with pytest.raises(TypeError):
        s.qp_settings["eps_abs"] = 1.0  # read-only
    with pytest.raises(Exception):
        s.N = 3  # frozen


def test_replace_validates():
    s = MPCSettings()
    assert s.replace(N=30).N == 30
    with pytest.raises(ConfigError, match="Nu"):
        s.replace(N=3)            # Nu = 5 > N
    with pytest.raises(ConfigError, match="bogus"):
        s.replace(bogus=1)


def test_full_weight_matrix():
    Q = np.diag([1.0, 2, 3, 4, 5, 6])
    Q[0, 1] = Q[1, 0] = 0.5
    s = MPCSettings(Q=Q)
    np.testing.assert_array_equal(s.Q, Q)
    Q[0, 1] = 0.7   # not symmetric
    with pytest.raises(ConfigError, match="symmetric"):
        MPCSettings(Q=Q)


# -- references ----------------------------------------------------------------------
def test_setpoint_and_cosine_values():
    r = E31_SETPOINT(3.0)
    np.testing.assert_allclose(r, [2.4, 2.0, math.pi / 4, 0, 0, 0])
    for t in (0.0, 1.3, 77.0):
        np.testing.assert_allclose(
            CH4_COSINE(t), [0.5 * math.cos(t / (3 * math.pi)) + 1.5, 2.5, math.pi / 3, 0, 0, 0],
            rtol=0, atol=1e-15)
    times = 0.2 * np.arange(1, 21)
    prev = CH4_COSINE.preview(times)
    assert prev.shape == (20, 6)
    np.testing.assert_allclose(prev, np.array([CH4_COSINE(t) for t in times]), atol=1e-15)
    assert E31_SETPOINT.preview(times).shape == (20, 6)


def test_waypoints_interpolation_and_hold():
    w = Waypoints(times=[0.0, 10.0, 20.0], points=[[0, 0, 0], [1, 2, 1], [1, 4, -1]])
    np.testing.assert_allclose(w(5.0)[:3], [0.5, 1.0, 0.5])
    np.testing.assert_allclose(w(15.0)[:3], [1.0, 3.0, 0.0])
    np.testing.assert_allclose(w(-1.0)[:3], [0, 0, 0])
    np.testing.assert_allclose(w(99.0)[:3], [1, 4, -1])
    np.testing.assert_allclose(w.preview([5.0, 15.0])[:, :3], [[0.5, 1, 0.5], [1, 3, 0]])
    assert (w.preview([5.0])[:, 3:] == 0).all()


def test_reference_from_dict_and_errors():
    assert reference_from_dict({"kind": "setpoint", "point": [1, 2, 3]}) == Setpoint((1, 2, 3))
    c = reference_from_dict({"kind": "cosine", "amplitude": [0, 1, 0]})
    assert c.amplitude == (0.0, 1.0, 0.0) and c.offset == Cosine().offset
    w = reference_from_dict({"kind": "waypoints", "times": [0, 1], "points": [[0, 0, 0]] * 2})
    assert isinstance(w, Waypoints)
    s = MPCSettings.from_dict({"reference": {"kind": "setpoint", "point": [1, 1, 0]}})
    assert s.reference == Setpoint((1, 1, 0))
    bad = [
        ({"kind": "spline"}, "kind"),
        ({"point": [1, 2, 3]}, "kind"),
        ({"kind": "setpoint"}, "point"),
        ({"kind": "setpoint", "point": [1, 2]}, "point"),
        ({"kind": "setpoint", "point": [1, 2, 3], "speed": 1}, "speed"),
        ({"kind": "cosine", "omega": [1, 2, "x"]}, "omega"),
        ({"kind": "waypoints", "times": [0, 0], "points": [[0, 0, 0]] * 2}, "times"),
        ({"kind": "waypoints", "times": [0, 1], "points": [[0, 0, 0]]}, "points"),
        ({"kind": "setpoint", "point": "__import__('os')"}, "point"),
    ]
    for table, key in bad:
        with pytest.raises(ConfigError, match=key):
            reference_from_dict(table)
    with pytest.raises(InputError):
        E31_SETPOINT(math.nan)


def test_make_controller():
    from auvftc.controllers import MPCNPL, NMPC, LinearMPC, make_controller
    from auvftc.model.vehicle import load_vehicle
    p = load_vehicle("thesis_code")
    c = make_controller("mpc", p, {"preset": "E3.1", "qp_backend": "osqp"})
    assert isinstance(c, MPCNPL) and c.settings.qp_backend == "osqp" and c.N == 9
    assert isinstance(make_controller("nmpc", p), NMPC)
    assert isinstance(make_controller("lmpc", p, LMPCSettings.preset("E4")), LinearMPC)
    with pytest.raises(ConfigError, match="kind"):
        make_controller("pid", p)
    with pytest.raises(ConfigError, match="horizon"):
        make_controller("mpc", p, {"horizon": 3})
