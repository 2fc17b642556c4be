"""Vehicle model files (SPEC §1): both sets load, bad files give clear errors."""

import math

import numpy as np
import pytest

from auvftc.config import load_toml
from auvftc.errors import ConfigError, ModelFileError
from auvftc.model.vehicle import load_vehicle, vehicle_from_dict
from auvftc.paths import MODELS_DIR


def test_both_model_sets_load_with_spec_values():
    code = load_vehicle("thesis_code")
    assert np.array_equal(np.diag(code.M), [200, 250, 80])
    assert np.array_equal(np.diag(code.D_lin), [170, 100, 50])
    text = load_vehicle("thesis_text")
    assert text.M[1, 2] == text.M[2, 1] == 1.0115
    assert text.D_lin[1, 2] == text.D_lin[2, 1] == 0.1
    for p in (code, text):
        assert np.array_equal(p.tau_max, [400, 400, 100])
        assert math.isclose(p.r_max, math.pi / 6)
        assert np.allclose(p.M @ p.M_inv, np.eye(3))
        assert not p.M.flags.writeable


def _data():
    return load_toml(MODELS_DIR / "thesis_code.toml")


@pytest.mark.parametrize("mutate, needle", [
    (lambda d: d["mass"].__setitem__("M", [[-200, 0, 0], [0, 250, 0], [0, 0, 80]]), "positive"),
    (lambda d: d["mass"].__setitem__("M", [[200, 0, 0], [0, 1, 5], [0, 5, 1]]), "positive definite"),
    (lambda d: d["mass"].__setitem__("M", [[200, 0, 0], [0, 250, 1], [0, 2, 80]]), "symmetric"),
    (lambda d: d["mass"].__setitem__("M", [[200, 0], [0, 250]]), "mass.M"),
    (lambda d: d["damping"].__setitem__("D_quad", [0, -1, 0]), "D_quad"),
    (lambda d: d["limits"].__setitem__("tau_min", [500, -400, -100]), "tau_min"),
    (lambda d: d.__setitem__("colour", "red"), "unknown key 'colour'"),
    (lambda d: d["mass"].__setitem__("m", 3), "unknown key 'm'"),
    (lambda d: d.pop("damping"), "missing required key 'damping'"),
    (lambda d: d["limits"].__setitem__("r_max", "fast"), "limits.r_max"),
])
def test_invalid_model_values_are_rejected_by_name(mutate, needle):
    data = _data()
    mutate(data)
    with pytest.raises(ConfigError, match=needle):
        vehicle_from_dict(data)


def test_missing_model_file_names_the_file(tmp_path):
    with pytest.raises(ModelFileError, match="no_such_model"):
        load_vehicle("no_such_model")
    with pytest.raises(FileNotFoundError):
        load_vehicle(tmp_path / "absent.toml")


def test_not_toml_is_a_config_error(tmp_path):
    bad = tmp_path / "bad.toml"
    bad.write_text("mass = [1, 2\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_vehicle(bad)
