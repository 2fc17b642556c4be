"""The Plant class (SPEC §1): determinism, disturbances, integrators."""

import math

import numpy as np
import pytest

from auvftc.errors import ConfigError, InputError
from auvftc.model.plant import Plant, PlantConfig
from auvftc.model.vehicle import load_vehicle


def run(cfg, steps=50, tau=(40.0, 20.0, 5.0)):
    plant = Plant(load_vehicle(), cfg)
    ys, xs, ds = [plant.y.copy()], [plant.x.copy()], [plant.d_c.copy()]
    for _ in range(steps):
        plant.step(np.array(tau), 0.2)
        ys.append(plant.y.copy()); xs.append(plant.x.copy()); ds.append(plant.d_c.copy())
    return np.array(xs), np.array(ys), np.array(ds)


def test_same_seed_same_realisation_and_other_seed_differs():
    cfg = PlantConfig(drift_sigma=1.0, process_std=np.array([1.0, 1.0, 0.1]), seed=7)
    a, b = run(cfg), run(cfg)
    for u, v in zip(a, b):
        assert np.array_equal(u, v)
    c = run(PlantConfig(drift_sigma=1.0, process_std=np.array([1.0, 1.0, 0.1]), seed=8))
    assert not np.array_equal(a[1], c[1])


def test_reset_restarts_the_random_streams():
    plant = Plant(load_vehicle(), PlantConfig(drift_sigma=1.0, seed=3))
    first = [plant.step(np.ones(3), 0.2).copy() for _ in range(5)]
    plant.reset()
    again = [plant.step(np.ones(3), 0.2).copy() for _ in range(5)]
    assert np.array_equal(np.array(first), np.array(again))


def test_streams_are_independent():
    """Turning drift on does not change the measurement noise realisation."""
    x0, y0, _ = run(PlantConfig(seed=5), steps=10)
    x1, y1, _ = run(PlantConfig(seed=5, drift_sigma=2.0), steps=10)
    assert np.allclose(y0 - x0, y1 - x1, atol=1e-15)


def test_measurement_noise_statistics():
    xs, ys, _ = run(PlantConfig(seed=1), steps=4000, tau=(0, 0, 0))
    std = (ys - xs).std(axis=0)
    assert np.allclose(std, [0.05] * 3 + [0.01] * 3, rtol=0.05)


def test_drift_is_bounded_random_walk():
    _, _, ds = run(PlantConfig(drift_sigma=5.0, drift_bound=10.0, seed=2), steps=2000)
    mags = np.hypot(ds[:, 0], ds[:, 1])
    assert mags.max() <= 10.0 + 1e-12
    assert mags.max() > 9.0          # it does reach the bound with this intensity
    assert np.all(ds[:, 2] == 0)
    inc = np.diff(ds[:50, :2], axis=0)   # far from the bound early on
    assert 0.5 < inc.std() / (5.0 * math.sqrt(0.2)) < 1.5


def test_rk4_and_solve_ivp_plant_agree():
    common = dict(meas_noise=False)
    xa, _, _ = run(PlantConfig(**common), steps=30)
    xb, _, _ = run(PlantConfig(integrator="solve_ivp", **common), steps=30)
    assert np.max(np.abs(xa - xb)) < 1e-7


def test_constant_current_moves_the_vehicle():
    xs, _, _ = run(PlantConfig(meas_noise=False, current=np.array([0.2, 0.0])),
                   steps=100, tau=(0, 0, 0))
    assert xs[-1, 0] > 1.0  # drifted downstream in x (would stay at 0 without current)


def test_bad_config_and_input():
    with pytest.raises(ConfigError, match="integrator"):
        PlantConfig(integrator="euler-maruyama")
    with pytest.raises(ConfigError, match="x0"):
        PlantConfig(x0=np.array([0, 0, math.nan, 0, 0, 0]))
    with pytest.raises(ConfigError, match="unknown key 'x_0'"):
        PlantConfig.from_dict({"x_0": [0] * 6})
    plant = Plant(load_vehicle())
    with pytest.raises(InputError, match="tau"):
        plant.step(np.array([math.inf, 0, 0]), 0.2)
    assert np.isfinite(plant.x).all() and plant.t == 0.0
