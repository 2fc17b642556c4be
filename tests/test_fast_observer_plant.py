"""The compiled fast paths of the dual EKF (the standalone C core, through ctypes) and of
the plant's RK4 (docs/observers.md, docs/performance.md): equal to the numpy / Python
reference paths (the oracles), the settings the core refuses, reject-and-hold, the
fallback without a compiler, the FMU parameters and the E4.2 bench's one flag.

The observer stream is closed-loop: the in-process E4.2 loop (AFT MPC-RNN + dual EKF,
case G5) with the fault onset moved to t = 60 s, after the initial fast phase of
change-triggered forgetting, so that a change is detected in it; both paths are replayed
on its (y(k), u(k-1))."""

from __future__ import annotations

import dataclasses
import io
import math
import subprocess
import sys
import warnings

import numpy as np
import pytest
from kernel_common import unpack_without_compiler

from auvftc import clib
from auvftc.errors import ConfigError
from auvftc.model.kernel import core as plant_core_mod
from auvftc.model.dynamics import INPUT_NAMES, STATE_NAMES
from auvftc.model.plant import Plant, PlantConfig
from auvftc.model.vehicle import load_vehicle
from auvftc.observers import DualEKF, DualEKFSettings
from auvftc.observers import kernel as obs_kernel_mod

#: the accuracy the fast paths must meet against the references (the issue's criterion)
OBSERVER_TOL = 1e-9
PLANT_TOL = 1e-10
#: the stream: 1000 samples (200 s at Ts = 0.2 s), LOE G5 from t = 60 s
STEPS = 1000
ONSET = 60.0
#: the internal state compared sample by sample
STATE_KEYS = ("x", "P", "gamma", "P_gamma", "dx_dgamma", "dP_dgamma", "change_stat")

#: the configurations the compiled sample covers (name -> settings table)
CONFIGS = {
    "default": {},
    "thesis": {"preset": "thesis"},
    "static": {"derivative": "static"},
    "drift_aware": {"drift_aware": True},
    "change_triggered": {"forgetting": "change_triggered"},
    "weight_noise_Re": {"weight_noise": "Re"},
    "uniform": {"forgetting": "uniform"},
    "euler_substeps_2": {"method": "euler", "substeps": 2},
    "exact": {"sensitivity": "exact"},
    "exact_drift_aware_euler": {"sensitivity": "exact", "drift_aware": True,
                                "method": "euler", "substeps": 3},
    "sensor_fdi": {"drift_aware": True, "forgetting": "change_triggered",
                   "sensor_fdi": {"enabled": True}},
}


@pytest.fixture(scope="module")
def stream():
    """(vehicle, x0, ys (K, 6), us (K, 3)): us[k] = u(k-1), the controller's u0 first."""
    from auvftc.bench.common import E42_VARIANT, scenario_variant
    from auvftc.experiments.experiment import RunSpec, initial_input, run_in_process
    from auvftc.experiments.scenario import load_scenario
    scn = load_scenario("e4_2")
    scn = dataclasses.replace(scn, T=STEPS * scn.Ts, onset=ONSET)
    v = scenario_variant(scn, E42_VARIANT, "MPCRNN", "DualEKF")
    spec = RunSpec("G5", scn.cases["G5"], 0.0, v, scn.seed)
    cols = run_in_process(scn, spec)
    ys = np.column_stack([cols[f"plant.y.{n}"] for n in STATE_NAMES])
    tau = np.column_stack([cols[f"controller.tau_cmd.{n}"] for n in INPUT_NAMES])
    us = np.vstack([initial_input(scn, spec), tau[:-1]])
    assert ys.shape == (STEPS, 6) and us.shape == (STEPS, 3)
    return load_vehicle(scn.model), scn.x0, ys, us


def pair(params, table: dict):
    """The fast and the reference filter of one settings table."""
    obs = {k: DualEKF(params, DualEKFSettings.from_dict({**table, "kernel": k}))
           for k in ("fast", "reference")}
    return obs["fast"], obs["reference"]


def max_diff(a: DualEKF, b: DualEKF) -> dict:
    return {k: float(np.max(np.abs(np.asarray(getattr(a, k), dtype=float)
                                   - np.asarray(getattr(b, k), dtype=float))))
            for k in STATE_KEYS}


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_fast_dual_ekf_equals_the_reference(stream, name):
    params, x0, ys, us = stream
    fast, ref = pair(params, {**CONFIGS[name], "x0": list(x0)})
    assert fast.kernel == "fast" and ref.kernel == "reference", fast.kernel_note
    assert "dual_ekf_core_lib-" in fast.kernel_note    # the standalone core's library
    worst = dict.fromkeys(STATE_KEYS, 0.0)
    adapting, gammas = [], []
    for k in range(len(ys)):
        a, b = fast.step(ys[k], us[k]), ref.step(ys[k], us[k])
        assert a.status == b.status == "ok", (k, a.status, b.status)
        assert fast.adapting == ref.adapting, k
        assert a.fault_detected == b.fault_detected, k
        for key, d in max_diff(fast, ref).items():
            worst[key] = max(worst[key], d)
        assert abs(a.innovation_norm - b.innovation_norm) <= OBSERVER_TOL, k
        adapting.append(fast.adapting)
        gammas.append(a.gamma_hat)
    assert all(d <= OBSERVER_TOL for d in worst.values()), worst
    # the stream has a fault: gamma_hat moves away from the healthy ones
    assert np.min(np.asarray(gammas)[-1]) < 0.9, gammas[-1]
    if name == "change_triggered":
        ad = np.asarray(adapting)
        rising = np.nonzero(ad[1:] & ~ad[:-1])[0] + 1
        assert rising.size >= 1 and rising[0] * 0.2 >= ONSET, rising   # a detection


def test_fast_drift_hypothesis_equals_the_reference(stream):
    """drift_select on the compiled path (the core runs both filters, ln det S from the
    kernel's Cholesky factor) against the reference path: both filters' states, the ratio
    and the selection at every sample. (The detections the drift-aware filter forces on
    the drift-free one: tests/test_standalone_dual_ekf.py
    test_shared_detections_are_forced_on_the_drift_free_filter, on a stream that has
    them.)"""
    params, x0, ys, us = stream
    fast, ref = pair(params, {"drift_aware": True, "forgetting": "change_triggered",
                              "drift_select": True, "x0": list(x0)})
    assert fast.kernel == fast.alt.kernel == "fast" and ref.alt.kernel == "reference"
    worst = dict.fromkeys(STATE_KEYS, 0.0)
    selected = []
    for k in range(len(ys)):
        a, b = fast.step(ys[k], us[k]), ref.step(ys[k], us[k])
        assert a.status == b.status == "ok", (k, a.status, b.status)
        assert a.drift_selected == b.drift_selected, k
        for obs_a, obs_b in ((fast, ref), (fast.alt, ref.alt)):
            for key, d in max_diff(obs_a, obs_b).items():
                worst[key] = max(worst[key], d)
        assert abs(fast.drift_llr - ref.drift_llr) <= OBSERVER_TOL * max(1.0, abs(ref.drift_llr))
        np.testing.assert_allclose(a.gamma_hat, b.gamma_hat, rtol=0, atol=OBSERVER_TOL)
        assert fast.alt.fast_end == ref.alt.fast_end and fast.alt.adapting == ref.alt.adapting
        selected.append(a.drift_selected)
    assert all(d <= OBSERVER_TOL for d in worst.values()), worst
    assert selected[0] and not selected[-1]          # no drift here: the drift-free filter


@pytest.mark.parametrize("table, why", [
    ({"sensor_fdi": {"enabled": True, "window_s": 60.0}}, "'sensor_fdi.window_s'"),
    ({"sensor_fdi": {"enabled": True, "bank_window_s": 52.0}}, "at most 256"),
])
def test_settings_the_core_refuses_run_the_reference(stream, table, why):
    """A sensor FDI window beyond the core's fixed arrays (256 samples): the numpy path,
    kernel_note quoting the core's message, no fallback warning (dual_ekf_core.h)."""
    params, x0, ys, us = stream
    with warnings.catch_warnings():
        warnings.simplefilter("error", clib.KernelFallbackWarning)   # no fallback warning
        fast = DualEKF(params, DualEKFSettings.from_dict({**table, "kernel": "fast"}))
    assert fast.kernel == "reference" and fast._core is None
    assert fast.kernel_note.startswith("reference path: the C core refuses")
    assert why in fast.kernel_note, fast.kernel_note
    ref = DualEKF(params, DualEKFSettings.from_dict({**table, "kernel": "reference"}))
    for k in range(50):
        a, b = fast.step(ys[k], us[k]), ref.step(ys[k], us[k])
        np.testing.assert_array_equal(a.x_hat, b.x_hat)
        np.testing.assert_array_equal(a.gamma_hat, b.gamma_hat)


def test_a_sample_needing_scipys_expm_is_held_on_the_fast_path(stream):
    """A block matrix of 1-norm above 64 (expm_small then calls scipy; here through
    large sensitivities dx/dgamma, written into the core, which enter its dA_i blocks):
    the core has no matrix exponential of that range, so on the fast path the sample is
    a numerical failure, the estimate held and the status saying why (the documented
    difference, dual_ekf_core.h; never at Ts = 0.2 s with the bundled models); the
    numpy path takes it."""
    params, x0, ys, us = stream
    fast, ref = pair(params, {"x0": list(x0)})
    for obs in (fast, ref):
        for k in range(10):
            obs.step(ys[k], us[k])
        obs.dx_dgamma = np.full_like(obs.dx_dgamma, 500.0)
    np.testing.assert_array_equal(fast.dx_dgamma, 500.0)          # written into the core
    with pytest.raises(AttributeError, match="read-only"):
        fast.fast_end = 3
    k = fast.k
    held = fast.x.copy()
    a, b = fast.step(ys[k], us[k]), ref.step(ys[k], us[k])
    assert b.ok and not a.ok and a.innovation_norm == -1.0
    assert "1-norm above 64" in a.status and "estimate held" in a.status, a.status
    np.testing.assert_array_equal(fast.x, held)
    assert fast.k == ref.k == k + 1


def test_kernel_setting_is_validated():
    assert DualEKFSettings().kernel == "fast"
    assert DualEKFSettings.from_dict({"kernel": "reference"}).kernel == "reference"
    with pytest.raises(ConfigError, match="kernel"):
        DualEKFSettings.from_dict({"kernel": "numba"})
    assert PlantConfig().kernel == "fast"
    with pytest.raises(ConfigError, match="kernel"):
        PlantConfig(kernel="numba")


def test_scenario_plant_table_and_observer_settings_take_the_kernel(tmp_path):
    """A scenario's [plant] table and a variant's observer_settings accept ``kernel``:
    it reaches the AUVPlant parameters, the DualEKF settings table and the in-process
    plant; a bad value is named at load."""
    from auvftc.config import load_toml
    from auvftc.experiments.experiment import (RunSpec, _plant_parameters,
                                               observer_settings, plant_config_extra)
    from auvftc.experiments.scenario import resolve_scenario_path, scenario_from_dict
    path = resolve_scenario_path("e4_2")
    data = load_toml(path)
    data["plant"] = {**data.get("plant", {}), "kernel": "reference"}
    data["variants"][1]["observer_settings"] = {"kernel": "reference"}
    scn = scenario_from_dict(data, path)
    v = scn.variants[1]
    spec = RunSpec("G5", scn.cases["G5"], 0.0, v, scn.seed)
    assert _plant_parameters(scn, spec)["kernel"] == "reference"
    assert DualEKFSettings.from_dict(observer_settings(scn, v)).kernel == "reference"
    assert PlantConfig.from_dict(plant_config_extra(scn.plant)).kernel == "reference"
    data["plant"]["kernel"] = "numba"
    with pytest.raises(ConfigError, match="plant.kernel"):
        scenario_from_dict(data, path)


@pytest.mark.parametrize("bad", ["nan", "huge"])
def test_rejected_samples_are_held_identically(stream, bad):
    """A non-finite measurement is rejected before the sample; a finite but absurd one
    (1e200) makes the sample non-finite: both paths hold the estimate the same way."""
    params, x0, ys, us = stream
    fast, ref = pair(params, {"x0": list(x0)})
    for k in range(80):
        y = ys[k].copy()
        if k in (30, 31):
            y[1] = math.nan if bad == "nan" else 1e200
        a, b = fast.step(y, us[k]), ref.step(y, us[k])
        assert a.status == b.status, (k, a.status, b.status)
        if k in (30, 31):
            assert not a.ok and "estimate held" in a.status and a.innovation_norm == -1.0
        assert all(d <= OBSERVER_TOL for d in max_diff(fast, ref).values()), k
        np.testing.assert_allclose(a.x_hat, b.x_hat, rtol=0, atol=OBSERVER_TOL)
    assert fast.k == ref.k == 80


def test_fast_dual_ekf_state_pickles_and_continues(stream):
    """The filter is part of the DualEKF FMU's state (auvftc.fmi.state): the compiled
    path's wrapper pickles without its addresses and continues identically."""
    from auvftc.fmi.state import _StatePickler, _StateUnpickler
    params, x0, ys, us = stream
    obs = DualEKF(params, DualEKFSettings(x0=x0))
    for k in range(20):
        obs.step(ys[k], us[k])
    buf = io.BytesIO()
    _StatePickler(buf, None).dump(obs)
    copy = _StateUnpickler(io.BytesIO(buf.getvalue()), None).load()
    assert copy.kernel == "fast"
    for k in range(20, 40):
        a, b = obs.step(ys[k], us[k]), copy.step(ys[k], us[k])
        np.testing.assert_array_equal(a.x_hat, b.x_hat)
        np.testing.assert_array_equal(a.gamma_hat, b.gamma_hat)


@pytest.mark.parametrize("current", [(0.0, 0.0), (0.3, -0.2)])
def test_fast_plant_equals_the_reference(current):
    """1000 steps of 0.2 s (20 RK4 substeps each) with drift, process noise and (or
    without) a current: the same state to PLANT_TOL (in fact to the last bit)."""
    p = load_vehicle()
    cfg = PlantConfig(drift_sigma=1.0, process_std=(5.0, 5.0, 1.0), current=current, seed=3)
    fast = Plant(p, cfg)
    ref = Plant(p, dataclasses.replace(cfg, kernel="reference"))
    assert fast.kernel == "fast" and ref.kernel == "reference", fast.kernel_note
    rng = np.random.default_rng(7)
    worst = 0.0
    for _ in range(1000):
        tau = rng.normal(0.0, [150.0, 150.0, 30.0])
        np.testing.assert_array_equal(fast.step(tau, 0.2), ref.step(tau, 0.2))
        worst = max(worst, float(np.max(np.abs(fast.x - ref.x))))
    assert worst <= PLANT_TOL
    assert np.abs(fast.x[3:5]).max() > 0.1            # the vehicle did move


def test_plant_solve_ivp_has_no_compiled_path():
    p = load_vehicle()
    plant = Plant(p, PlantConfig(integrator="solve_ivp"))
    assert plant.kernel == "reference" and plant._core is None


def test_no_compiler_falls_back_to_the_reference_with_a_warning(stream, no_compiler):
    params, x0, ys, us = stream
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        obs = DualEKF(params, DualEKFSettings(kernel="fast"))
        plant = Plant(params, PlantConfig(kernel="fast"))
    assert obs.kernel == "reference" and "no C compiler" in obs.kernel_note
    assert plant.kernel == "reference" and "no C compiler" in plant.kernel_note
    fallbacks = [str(w.message) for w in caught
                 if issubclass(w.category, clib.KernelFallbackWarning)]
    assert any("dual EKF" in m for m in fallbacks) and any("plant" in m for m in fallbacks)
    ref = DualEKF(params, DualEKFSettings(kernel="reference"))
    for k in range(10):
        np.testing.assert_array_equal(obs.step(ys[k], us[k]).x_hat,
                                      ref.step(ys[k], us[k]).x_hat)
    assert np.isfinite(plant.step(np.array([10.0, 5.0, 1.0]), 0.2)).all()
    assert not no_compiler.exists()                 # nothing was compiled


# -- the FMUs ---------------------------------------------------------------------------

def _kernel_variable(fmu):
    from fmpy import read_model_description
    md = read_model_description(str(fmu))
    (var,) = [v for v in md.modelVariables if v.name == "kernel"]
    return var


@pytest.mark.parametrize("unit", ["AUVPlant", "DualEKF"])
def test_fmus_have_the_kernel_parameter(fmu_path, unit):
    var = _kernel_variable(fmu_path(unit))
    assert var.causality == "parameter" and var.type == "String" and var.start == "fast"


@pytest.mark.parametrize("unit", ["AUVPlant", "DualEKF"])
def test_fmu_kernel_parameter_is_validated(fmu_path, unit):
    from auvftc.fmi.host import ERROR, FMUInstance
    fmu = FMUInstance(fmu_path(unit), "bad", logging_on=False)
    try:
        assert fmu.initialize({"kernel": "numba"}) == ERROR
        messages = fmu.messages()
    finally:
        fmu.terminate()
    assert any(m.startswith("invalid parameters") and "'kernel'" in m and "numba" in m
               for m in messages), messages


@pytest.mark.parametrize("unit", ["AUVPlant", "DualEKF"])
def test_fmus_ship_the_new_kernels_and_need_no_compiler(fmu_path, tmp_path, unit):
    """The FMU carries the compiled dual EKF and plant libraries (auvftc.fmi.build
    kernel_libraries): its bundled package runs both fast paths in a host without a C
    compiler, and compiles nothing."""
    resources, env = unpack_without_compiler(
        fmu_path(unit), (obs_kernel_mod.CORE_SOURCE, plant_core_mod.SOURCE), tmp_path)
    code = ("import auvftc, sys; assert auvftc.__file__.startswith(sys.argv[1]); "
            "from auvftc.model.vehicle import load_vehicle; "
            "from auvftc.model.plant import Plant; from auvftc.observers import DualEKF; "
            "p = load_vehicle(sys.argv[2]); print(DualEKF(p).kernel_note); "
            "print(Plant(p).kernel_note)")
    model = resources / "models" / "thesis_code.toml"
    out = subprocess.run([sys.executable, "-W", "error", "-c", code, str(resources),
                          str(model)], env=env, capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.split("\n")
    assert lines[0].startswith("shipped dual_ekf_core_lib-"), out.stdout
    assert lines[1].startswith("shipped plant_core_lib-"), out.stdout
    assert not (tmp_path / "cache").exists()       # nothing was compiled in the host


def test_fmu_kernels_give_the_same_outputs(fmu_path, stream):
    """AUVPlant and DualEKF through fmpy, kernel = fast and reference: the plant's
    outputs under the stream's inputs, the filter's on the stream, equal to 1e-9."""
    from auvftc.fmi.host import OK, FMUInstance
    params, x0, ys, us = stream
    steps = 100
    plant_out = ([f"eta.{n}" for n in STATE_NAMES[:3]] + [f"nu.{n}" for n in STATE_NAMES[3:]]
                 + [f"y.{n}" for n in STATE_NAMES] + ["d_c.x", "d_c.y"])
    obs_out = ([f"x_hat.{n}" for n in STATE_NAMES] + [f"gamma_hat[{i}]" for i in (1, 2, 3)]
               + [f"P_diag[{i}]" for i in range(1, 7)] + [f"Pw_diag[{i}]" for i in (1, 2, 3)]
               + ["innovation_norm"])
    rows: dict[str, list] = {}
    for kernel in ("fast", "reference"):
        plant = FMUInstance(fmu_path("AUVPlant"), f"plant_{kernel}")
        obs = FMUInstance(fmu_path("DualEKF"), f"obs_{kernel}")
        try:
            assert plant.initialize({"kernel": kernel, "drift_sigma": 1.0,
                                     "current.x": 0.2}) == OK
            assert obs.initialize({"kernel": kernel}) == OK
            got = []
            for k in range(steps):
                plant.set({f"tau.{n}": float(v) for n, v in zip(INPUT_NAMES, us[k + 1])})
                assert plant.do_step(0.2, k * 0.2) == OK
                obs.set({**{f"y.{n}": float(v) for n, v in zip(STATE_NAMES, ys[k])},
                         **{f"u.{n}": float(v) for n, v in zip(INPUT_NAMES, us[k])}})
                assert obs.do_step(0.2, k * 0.2) == OK
                got.append(plant.get(plant_out) + obs.get(obs_out))
            rows[kernel] = got
        finally:
            plant.terminate()
            obs.terminate()
    np.testing.assert_allclose(np.array(rows["fast"]), np.array(rows["reference"]),
                               rtol=0, atol=OBSERVER_TOL)


def test_bench_e4_2_sets_the_kernel_of_every_unit(fmu_path):
    from auvftc.bench.e4_2 import KERNEL_UNITS, bench_e4_2, e4_2_fmus
    fmus = {n: fmu_path(n) for n in e4_2_fmus()}
    out = bench_e4_2(fmus, 5, lambda _msg: None, kernel="reference")
    assert out["kernel"] == "reference" and out["steps"] == 5
    assert out["kernel_units"] == list(KERNEL_UNITS) == ["controller", "observer", "plant"]
