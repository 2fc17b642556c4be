"""Observer settings (SPEC §3, §7): defaults, presets, strict validation, files, factory."""

import dataclasses
import math

import numpy as np
import pytest

from auvftc.errors import ConfigError
from auvftc.observers import (EKF, KF, DriftAwareDualEKF, DualEKF, DualEKFSettings, EKFSettings,
                              FDISettings, KFSettings, OBSERVER_KINDS, make_observer)
from auvftc.observers.settings import OBSERVER_SETTINGS_DIR
from auvftc.model.vehicle import load_vehicle

RN = np.diag([5e-2] * 3 + [1e-2] * 3) ** 2
Q3 = np.diag([5e-5] * 3 + [1e-5] * 3) ** 2
Q4 = np.diag([5e-2] * 3 + [1e-2] * 3) ** 2
X0 = np.array([0, 0, math.pi / 15, 0, 0, 0])


def test_ekf_kf_defaults_are_chapter3():
    for st in (EKFSettings(), KFSettings()):
        assert st.Ts == 0.2
        np.testing.assert_array_equal(st.x0, X0)
        np.testing.assert_array_equal(st.P0, np.eye(6))
        np.testing.assert_allclose(st.R, RN, rtol=1e-15)
        np.testing.assert_allclose(st.Q, Q3, rtol=1e-15)
    np.testing.assert_array_equal(KFSettings().u0, [4, 4, 0])


def test_dual_thesis_preset_is_chapter4():
    st = DualEKFSettings.preset("thesis")
    np.testing.assert_array_equal(st.P0, np.eye(6))
    np.testing.assert_array_equal(st.Pw0, np.eye(3))
    np.testing.assert_allclose(st.Re, RN, rtol=1e-15)
    np.testing.assert_allclose(st.R, RN, rtol=1e-15)
    np.testing.assert_allclose(st.Q, Q4, rtol=1e-15)
    assert st.lambda_w == st.lambda_x == 0.999
    assert st.forgetting == "uniform" and st.derivative == "recurrent"
    np.testing.assert_array_equal(st.gamma0, [1, 1, 1])


def test_dual_defaults():
    st = DualEKFSettings()
    assert st.Ts == 0.2 and (st.gamma_min, st.gamma_max) == (0.01, 1.2)
    assert st.lambda_w == 0.97 and st.forgetting == "directional" and st.pw_max == 1.0
    assert not st.drift_aware and DualEKFSettings.preset("drift_aware").drift_aware
    assert isinstance(st.fdi, FDISettings)


def test_covariance_forms_agree():
    a = EKFSettings(Q=[1e-4] * 6)
    b = EKFSettings(Q=1e-4)
    c = EKFSettings(Q=(np.eye(6) * 1e-4).tolist())
    np.testing.assert_array_equal(a.Q, b.Q)
    np.testing.assert_array_equal(a.Q, c.Q)
    assert not a.Q.flags.writeable


def test_unknown_key_names_it_and_lists_allowed():
    with pytest.raises(ConfigError) as exc:
        EKFSettings.from_dict({"Ts": 0.2, "Qc": 1.0})
    assert "'Qc'" in str(exc.value) and "Ts" in str(exc.value) and "wrap_heading" in str(exc.value)
    with pytest.raises(ConfigError, match="'lamda_w'"):
        DualEKFSettings.from_dict({"lamda_w": 0.9})
    with pytest.raises(ConfigError, match="'thresh'.*allowed keys: .*threshold"):
        DualEKFSettings.from_dict({"fdi": {"thresh": 0.2}})


@pytest.mark.parametrize("cls, data, key", [
    (EKFSettings, {"Ts": -0.2}, "Ts"),
    (EKFSettings, {"Ts": float("nan")}, "Ts"),
    (EKFSettings, {"P0": [1, 1, 1, 1, 1, -1]}, "P0"),
    (EKFSettings, {"R": [[1, 2], [3, 4]]}, "R"),
    (EKFSettings, {"x0": [0, 0, 0]}, "x0"),
    (EKFSettings, {"Q": "big"}, "Q"),
    (EKFSettings, {"method": "rk45"}, "method"),
    (EKFSettings, {"substeps": 0}, "substeps"),
    (KFSettings, {"u0": [1, 2]}, "u0"),
    (KFSettings, {"q_mode": "exact"}, "q_mode"),
    (DualEKFSettings, {"lambda_w": 1.5}, "lambda_w"),
    (DualEKFSettings, {"lambda_x": 0.0}, "lambda_x"),
    (DualEKFSettings, {"derivative": "numeric"}, "derivative"),
    (DualEKFSettings, {"forgetting": "none"}, "forgetting"),
    (DualEKFSettings, {"gamma0": [1, 1, 2]}, "gamma0"),
    (DualEKFSettings, {"gamma_min": 1.0, "gamma_max": 0.5}, "gamma_max"),
    (DualEKFSettings, {"Pw0": [1, 0, 1]}, "Pw0"),
    (DualEKFSettings, {"drift_q": -1}, "drift_q"),
    (DualEKFSettings, {"fdi": {"threshold": 2.0}}, "threshold"),
    (DualEKFSettings, {"fdi": 3}, "fdi"),
    (DualEKFSettings, {"wrap_heading": 1}, "wrap_heading"),
    (DualEKFSettings, {"preset": "fast"}, "preset"),
])
def test_bad_value_names_the_key(cls, data, key):
    with pytest.raises(ConfigError, match=key):
        cls.from_dict(data)


def test_replace_revalidates():
    with pytest.raises(ConfigError, match="lambda_w"):
        dataclasses.replace(DualEKFSettings(), lambda_w=-1.0)


def test_preset_with_override_from_dict():
    st = DualEKFSettings.from_dict({"preset": "thesis", "lambda_w": 0.98,
                                    "fdi": {"hold_time": 2.0}})
    assert st.lambda_w == 0.98 and st.lambda_x == 0.999 and st.forgetting == "uniform"
    assert st.fdi.hold_time == 2.0 and st.fdi.threshold == 0.1


def test_shipped_files_match_presets():
    assert OBSERVER_SETTINGS_DIR.is_dir()
    pairs = [(EKFSettings.from_toml("ekf"), EKFSettings()),
             (DualEKFSettings.from_toml("dual_ekf"), DualEKFSettings()),
             (DualEKFSettings.from_toml("dual_ekf_thesis"), DualEKFSettings.preset("thesis")),
             (DualEKFSettings.from_toml("dual_ekf_drift"),
              DualEKFSettings.preset("drift_aware"))]
    for loaded, ref in pairs:
        for name in ref.field_names():
            a, b = getattr(loaded, name), getattr(ref, name)
            if isinstance(b, np.ndarray):
                np.testing.assert_allclose(a, b, rtol=1e-12, err_msg=name)
            else:
                assert a == b, name


def test_to_dict_roundtrip():
    st = DualEKFSettings.preset("thesis", drift_aware=True)
    again = DualEKFSettings.from_dict(st.to_dict())
    assert again.to_dict() == st.to_dict()


def test_missing_file_is_config_error(tmp_path):
    with pytest.raises(ConfigError, match="not found"):
        EKFSettings.from_toml(tmp_path / "nope.toml")


def test_factory_and_constructor_checks():
    p = load_vehicle()
    kinds = {"kf": KF, "ekf": EKF, "dual_ekf": DualEKF, "dual_ekf_drift": DriftAwareDualEKF}
    assert set(OBSERVER_KINDS) == set(kinds)
    for kind, cls in kinds.items():
        obs = make_observer(kind, p)
        assert type(obs) is cls
    assert make_observer("dual_ekf_drift", p).settings.drift_aware
    assert make_observer("dual_ekf_drift", p, {"lambda_w": 0.95}).settings.drift_aware
    assert make_observer("ekf", p, {"Ts": 0.1}).Ts == 0.1
    with pytest.raises(ConfigError, match="observer"):
        make_observer("ukf", p)
    with pytest.raises(ConfigError, match="settings"):
        EKF(p, DualEKFSettings())
    with pytest.raises(ConfigError, match="params"):
        EKF("thesis_code", EKFSettings())
    with pytest.raises(ConfigError, match=r"'ekf\.R' must be positive definite"):
        EKF(p, {"R": 0.0})
