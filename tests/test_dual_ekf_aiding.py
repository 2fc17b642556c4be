"""The aiding sensors' fusion on the dual EKF's compiled fast path (docs/sensor_faults.md §4,
observers.aiding): the C core (standalone/c/dual_ekf_core.c with sensor_fdi_core.c and
observers/kernel/dual_ekf_step.c, through observers/kernel/core.py) against the numpy
reference path, and the standalone DualEKF FMU against the Python one.

The runs are closed-loop-like: the plant with its aiding suite on (PlantConfig(aiding=True):
the delayed acoustic fix and the gyro heading), a heading / surge controller on the
reference path's estimate, both paths fed the same y, u and aiding sample. Faults from
60 s: a frozen x channel, a compass bias, a gyro heading drift of 0.02 rad/s, fix outliers
and a 30 s fix dropout; the filter with and without sensor FDI, drift-aware and not, and
the drift hypothesis with its drift-free twin. Every sample: the real outputs (x_hat,
P_diag, gamma_hat, Pw_diag, d_hat, innovation_norm, change_stat, heading2_bias_hat) to
1e-9 relative (1e-12 absolute near zero), the flags and detection times (actuator,
sensor, aiding), adapting, drift_selected and the status exactly; at the end the filters'
states (the gyro heading's bias state included) and the aiding states.
"""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest

from auvftc.config import toml_dumps
from auvftc.errors import ConfigError
from auvftc.fmi.host import OK, FMUInstance, cached_model_description
from auvftc.model.plant import Plant, PlantConfig
from auvftc.model.vehicle import load_vehicle
from auvftc.observers import DualEKFSettings
from auvftc.observers.aiding import AidingFilter
from auvftc.observers.dual_ekf import DualEKF
from auvftc.observers.kernel import core as core_mod

TS = 0.2
ONSET = 60.0
STEPS = 500                       # 100 s: 40 s of each fault
RTOL, ATOL = 1e-9, 1e-12
#: E5's state noise (scenarios/e5_sensor.toml)
Q_E5 = [2.5e-5, 2.5e-5, 2.5e-6, 1e-6, 1e-6, 1e-6]
STATES = ["x", "y", "psi", "u", "v", "r"]
INPUTS = ["X", "Y", "N"]

#: the filter settings (beside Q and the fusion on) and the plant's drift [N/sqrt(s)]
CONFIGS = {
    "plain": ({"forgetting": "change_triggered"}, 0.0),
    "drift_aware": ({"forgetting": "change_triggered", "drift_aware": True}, 0.5),
    "sensor_fdi": ({"forgetting": "change_triggered", "sensor_fdi": {"enabled": True}}, 0.5),
    # scenarios/e5_sensor.toml's aiding variant
    "e5": ({"forgetting": "change_triggered", "drift_aware": True, "change_direction": "loss",
            "change_threshold": 21.11, "change_loss_threshold": 19.60,
            "sensor_fdi": {"enabled": True}}, 0.5),
    # without drift the selection goes to the twin, whose aiding outputs are then published
    "drift_select": ({"forgetting": "change_triggered", "drift_aware": True,
                      "drift_select": True, "drift_select_min_s": 5.0}, 0.0),
}
SCENARIOS = ("x_freeze", "compass_bias", "gyro_drift", "fix_outliers", "fix_dropout")

REAL = ("x_hat", "P_diag", "gamma_hat", "Pw_diag", "d_hat", "innovation_norm", "change_stat",
        "heading2_bias_hat")
EXACT = ("status", "fault_detected", "detection_time", "adapting", "drift_selected",
         "sensor_fault", "sensor_detection_time", "aiding_fault", "aiding_detection_time")


def rel_diff(a, b) -> float:
    """max |a - b| / max(|b|, ATOL / RTOL): <= RTOL is |a - b| <= max(RTOL |b|, ATOL)."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(b), ATOL / RTOL), initial=0.0))


def faults(name: str, seed: int = 7):
    """(y_fault(t, y) -> y, aid_fault(t, aid) -> aid) of a scenario, from ONSET."""
    rng = np.random.default_rng(seed)
    memo = {}

    def y_fault(t, y):
        if name == "x_freeze" and t >= ONSET - 1e-9:
            y[0] = memo.setdefault("x", y[0])
        if name == "compass_bias" and t >= ONSET - 1e-9:
            y[2] += 0.1
        return y

    def aid_fault(t, aid):
        if name == "gyro_drift" and t >= ONSET - 1e-9:
            aid = aid._replace(heading2=aid.heading2 + 0.02 * (t - ONSET))
        if name == "fix_outliers" and aid.fix_valid and aid.fix_t >= ONSET - 1e-9:
            hit, sx, sy = rng.random(3)                 # 3 m = 10 fix sigmas per axis
            if hit < 0.2:
                aid = aid._replace(fix_x=aid.fix_x + (3.0 if sx < 0.5 else -3.0),
                                   fix_y=aid.fix_y + (3.0 if sy < 0.5 else -3.0))
        if name == "fix_dropout" and ONSET - 1e-9 <= t < ONSET + 30.0:
            aid = aid._replace(fix_valid=False)
        return aid
    return y_fault, aid_fault


def controller(params, t, x_hat):
    """Surge 0.5 m/s and a slow heading sinusoid on the estimate (a closed loop through
    the observer; clipped to the actuator limits) [N, N, N m]."""
    psi_ref = math.pi / 15 + 0.4 * math.sin(0.03 * t)
    e = (psi_ref - x_hat[2] + math.pi) % (2 * math.pi) - math.pi
    tau = np.array([170.0 * 0.5 + 60.0 * (0.5 - x_hat[3]), -60.0 * x_hat[4],
                    40.0 * e - 60.0 * x_hat[5]])
    return np.clip(tau, params.tau_min, params.tau_max)


def table_of(config: str, **aiding) -> dict:
    table, _ = CONFIGS[config]
    return {"Q": Q_E5, **table, "aiding": {"enabled": True, **aiding}}


def closed_run(table: dict, scenario: str, steps: int = STEPS, drift: float = 0.0,
               seed: int = 4, every=None):
    """Both paths over one run (the reference path closes the loop); asserts the
    criterion at every sample. ``every(k, obs)``: called after each sample. Returns the
    two observers and the reference path's outputs."""
    p = load_vehicle()
    obs = {k: DualEKF(p, {**table, "kernel": k}) for k in ("reference", "fast")}
    assert obs["fast"].kernel == "fast", obs["fast"].kernel_note
    y_fault, aid_fault = faults(scenario)
    plant = Plant(p, PlantConfig(seed=seed, aiding=True, drift_sigma=drift))
    x_hat, outs = np.array(table.get("x0", DualEKFSettings().x0)), []
    for k in range(steps):
        t = k * TS
        tau = controller(p, t, x_hat)
        y, aid = y_fault(t, plant.y.copy()), aid_fault(t, plant.aid)
        ref, fast = obs["reference"].step(y, tau, aid), obs["fast"].step(y, tau, aid)
        for key in EXACT:
            assert getattr(fast, key) == getattr(ref, key), \
                (scenario, k, key, getattr(fast, key), getattr(ref, key))
        for key in REAL:
            d = rel_diff(getattr(fast, key), getattr(ref, key))
            assert d <= RTOL, (scenario, k, key, getattr(fast, key), getattr(ref, key), d)
        if every is not None:
            every(k, obs)
        outs.append(ref)
        x_hat = ref.x_hat
        plant.step(tau, TS)
    return obs, outs


def assert_same_state(fast, ref):
    """The filters' states (both with drift_select) and their aiding states."""
    pairs = [(fast, ref)] + ([(fast.alt, ref.alt)] if ref.alt is not None else [])
    for f, r in pairs:
        assert f.n == r.n == r.x.size
        for key in ("x", "P", "gamma", "P_gamma", "dx_dgamma", "dP_dgamma"):
            a, b = getattr(f, key), getattr(r, key)
            scale = max(float(np.max(np.abs(b))), 1e-3)
            assert np.max(np.abs(a - b)) <= RTOL * scale, key
        assert f.fast_end == r.fast_end
        fa, ra = f.aiding_state, r.aiding_state
        for key in ("pos", "seen", "d_pos", "d_seen", "flags", "fix_rejected", "flag_time"):
            assert getattr(fa, key) == getattr(ra, key), key
        for key in ("last_fix_t", "outlier_until", "rate_alarm_t"):
            a, b = getattr(fa, key), getattr(ra, key)
            assert a == b or (math.isnan(a) and math.isnan(b)), key
        for key in ("b_hat", "P_b", "h2_window", "r_window", "d_window"):
            assert rel_diff(getattr(fa, key), getattr(ra, key)) <= RTOL, key


# ---- the fast path against the reference path ---------------------------------------------

@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("config", sorted(CONFIGS))
def test_fast_path_equals_the_reference(config, scenario):
    table = table_of(config)
    obs, outs = closed_run(table, scenario, drift=CONFIGS[config][1])
    assert_same_state(obs["fast"], obs["reference"])
    last, state = outs[-1], obs["reference"].aiding_state
    # the runs reach what they are about (the comparison covers those paths)
    if scenario == "gyro_drift":
        assert last.aiding_fault[1] and ONSET < last.aiding_detection_time[1] < ONSET + 5.0
    if scenario == "fix_outliers":
        assert state.fix_rejected >= 5 and last.aiding_detection_time[0] > ONSET
    if scenario == "fix_dropout":   # the last fix at 59.6 s, lost 3 s later, then back
        assert ONSET + 2.6 < last.aiding_detection_time[0] < ONSET + 3.2
        assert not last.aiding_fault[0]
    if scenario == "x_freeze" and table.get("sensor_fdi"):
        assert last.sensor_fault[0]
    if scenario == "compass_bias" and table.get("sensor_fdi"):
        assert last.sensor_fault[2] and not last.aiding_fault[1]
    if config == "drift_select":     # the twin's outputs (its aiding's too) published
        assert sum(not o.drift_selected for o in outs) > 50


#: other settings around the fusion (name -> (filter settings, aiding settings))
OPTIONS = {
    "no_wrap_window_1": ({"wrap_heading": False}, {"heading2_window_s": 0.1}),
    "window_512_short_holds": ({"sensor_fdi": {"enabled": True, "isolation": "own"}},
                               {"heading2_window_s": 512 * TS, "outlier_hold_s": 0.5,
                                "fix_timeout_s": 0.5, "fix_max_age_s": 0.55}),
    "thesis": ({"preset": "thesis"}, {"fix_std": 0.5, "heading2_std": 0.004}),
    "exact_drift_aware": ({"sensitivity": "exact", "drift_aware": True},
                          {"heading2_rw": 1e-3, "heading2_bias_sd0": 0.05}),
}


@pytest.mark.parametrize("scenario", ["gyro_drift", "fix_outliers"])
@pytest.mark.parametrize("name", sorted(OPTIONS))
def test_options_around_the_fusion(name, scenario):
    """The wrap off and the shortest window (L = 1), the longest window the core keeps
    with short holds and a fix age limit at the latency, the thesis preset, the exact
    sensitivity with the drift states (n = 9): the paths agree."""
    table, aiding = OPTIONS[name]
    table = {**table_of("plain", **aiding), **table}
    obs, outs = closed_run(table, scenario, steps=400, drift=0.3)
    assert_same_state(obs["fast"], obs["reference"])


def test_the_change_test_rules_of_the_aiding_are_covered(monkeypatch):
    """The compass-gyro disagreement explains samples (no detection taken) and the gyro
    flag restarts the window sums: both happen on these runs of the reference path, and
    the fast path follows it through them."""
    calls = {"explained": 0, "restart": 0}
    real_dis, real_new = AidingFilter.disagreeing, AidingFilter.newly_flagged

    def disagreeing(self, *args):
        out = real_dis(self, *args)
        calls["explained"] += out
        return out

    def newly_flagged(state, t):
        out = real_new(state, t)
        calls["restart"] += out
        return out
    monkeypatch.setattr(AidingFilter, "disagreeing", disagreeing)
    monkeypatch.setattr(AidingFilter, "newly_flagged", staticmethod(newly_flagged))
    closed_run(table_of("e5"), "compass_bias", drift=0.5)
    assert calls["explained"] >= 3, calls
    closed_run(table_of("e5"), "gyro_drift", drift=0.5)
    assert calls["restart"] >= 1, calls


def test_a_missing_aid_skips_the_fusion_as_the_reference_does():
    """aid None ("no aiding data this sample") on some samples: neither path fuses or
    advances then (the aiding state is the same before and after), and the two agree."""
    p = load_vehicle()
    plant = Plant(p, PlantConfig(seed=2, aiding=True))
    table = table_of("e5")
    obs = {k: DualEKF(p, {**table, "kernel": k}) for k in ("reference", "fast")}
    fused = DualEKF(p, table)
    x_hat = np.array(DualEKFSettings().x0)
    for k in range(200):
        tau = controller(p, k * TS, x_hat)
        aid = None if k % 5 == 3 else plant.aid
        before = obs["fast"].aiding_state
        outs = {name: o.step(plant.y, tau, aid) for name, o in obs.items()}
        other = fused.step(plant.y, tau, plant.aid)
        after = obs["fast"].aiding_state
        for key in EXACT:
            assert getattr(outs["fast"], key) == getattr(outs["reference"], key), (k, key)
        for key in REAL:
            assert rel_diff(getattr(outs["fast"], key),
                            getattr(outs["reference"], key)) <= RTOL, (k, key)
        if aid is None:
            assert after.seen == before.seen and after.d_seen == before.d_seen
            assert after.b_hat == before.b_hat and after.P_b == before.P_b
            if k > 10:
                assert not np.array_equal(outs["fast"].x_hat, other.x_hat)
        x_hat = outs["reference"].x_hat
        plant.step(tau, TS)
    assert_same_state(obs["fast"], obs["reference"])


def test_a_pickled_observer_continues_identically():
    """The core's state (a plain struct, pickled as its bytes) holds the aiding states:
    a copy pickled mid-run continues bit for bit; the aiding state reads back."""
    p = load_vehicle()
    plant = Plant(p, PlantConfig(seed=3, aiding=True, drift_sigma=0.5))
    obs = DualEKF(p, table_of("e5"))
    y_fault, aid_fault = faults("gyro_drift")
    for k in range(350):
        t = k * TS
        tau = controller(p, t, obs.last.x_hat)
        obs.step(y_fault(t, plant.y.copy()), tau, aid_fault(t, plant.aid))
        plant.step(tau, TS)
    copy = pickle.loads(pickle.dumps(obs))
    assert copy.aiding_state.flag_time == obs.aiding_state.flag_time != (-1.0, -1.0)
    for k in range(350, 450):
        t = k * TS
        tau = controller(p, t, obs.last.x_hat)
        y, aid = y_fault(t, plant.y.copy()), aid_fault(t, plant.aid)
        a, b = obs.step(y, tau, aid), copy.step(y, tau, aid)
        for key in REAL + EXACT:
            assert np.array_equal(np.asarray(getattr(a, key)), np.asarray(getattr(b, key))), key
        plant.step(tau, TS)
    assert np.array_equal(obs.aiding_state.d_window, copy.aiding_state.d_window)


def test_with_the_fusion_off_the_aid_and_its_settings_change_nothing():
    """aiding.enabled = false: the fast path ignores the aid and the other aiding.* keys,
    bit for bit (the core's state has no bias state then)."""
    p = load_vehicle()
    plant = Plant(p, PlantConfig(seed=5, aiding=True, drift_sigma=0.5))
    base = {k: v for k, v in table_of("e5").items() if k != "aiding"}
    a = DualEKF(p, base)
    b = DualEKF(p, {**base, "aiding": {"enabled": False, "fix_std": 2.0,
                                       "heading2_window_s": 500.0}})
    assert a.kernel == b.kernel == "fast" and a.n == b.n == 8 and b.aiding_state is None
    for k in range(150):
        tau = controller(p, k * TS, a.last.x_hat)
        oa, ob = a.step(plant.y, tau), b.step(plant.y, tau, plant.aid)
        for key in REAL + EXACT:
            assert np.array_equal(np.asarray(getattr(oa, key)), np.asarray(getattr(ob, key)))
        assert ob.aiding_fault == (False, False) and ob.heading2_bias_hat == 0.0
        plant.step(tau, TS)


# ---- the core's settings ---------------------------------------------------------------------

def _core_init_message(**aiding) -> str:
    """dekf_lib_init's message for the default settings with these aiding.* values set
    through the field table (bypassing Python's validation), "" when it initialises."""
    lib, why = core_mod.core_library()
    assert lib is not None, why
    cfg = core_mod.config(lib, DualEKFSettings())
    err = np.zeros(core_mod.ERR_LEN, dtype=np.uint8)
    for key, v in aiding.items():
        k = f"aiding.{key}".encode()
        if isinstance(v, bool):
            rc = lib.dual_ekf_config_set_int(core_mod.address(cfg), k, int(v),
                                             core_mod.address(err))
        else:
            a = np.array([float(v)])
            rc = lib.dual_ekf_config_set_real(core_mod.address(cfg), k, core_mod.address(a),
                                              1, core_mod.address(err))
        assert rc == 0
    core = core_mod._buffer(lib.core_size)
    veh = core_mod.vehicle29(load_vehicle())
    rc = lib.dekf_lib_init(core_mod.address(core), core_mod.address(cfg), core_mod.address(veh),
                           core_mod.address(err))
    raw = err.tobytes()
    return raw[:raw.find(b"\0")].decode() if rc else ""


@pytest.mark.parametrize("aiding, key", [
    ({"enabled": True, "fix_std": 0.0}, "fix_std"),
    ({"fix_std": -1.0}, "fix_std"),
    ({"fix_gate_alpha": 1.0}, "fix_gate_alpha"),
    ({"heading2_window_s": 0.0}, "heading2_window_s"),
    ({"disagreement_alpha": 0.0}, "disagreement_alpha"),
    ({"heading2_confirm_s": -0.5}, "heading2_confirm_s"),
])
def test_the_core_validates_the_aiding_settings_as_python(aiding, key):
    with pytest.raises(ConfigError, match=f"aiding.{key}"):
        DualEKFSettings.from_dict({"aiding": aiding})
    msg = _core_init_message(**aiding)
    assert f"'aiding.{key}' (in parameter 'settings')" in msg, msg


def test_a_rate_test_window_beyond_the_fixed_arrays_runs_the_reference_path():
    """heading2_window_s / Ts above DEKF_AID_WINDOW_MAX = 512 samples: the core refuses it
    (naming the key), the observer runs the numpy code and says why; 512 samples run."""
    assert "'aiding.heading2_window_s' (in parameter 'settings')" in _core_init_message(
        enabled=True, heading2_window_s=110.0)
    assert _core_init_message(enabled=False, heading2_window_s=110.0) == ""
    p = load_vehicle()
    obs = DualEKF(p, {"aiding": {"enabled": True, "heading2_window_s": 110.0}})
    assert obs.kernel == "reference" and "512" in obs.kernel_note, obs.kernel_note
    ok = DualEKF(p, {"aiding": {"enabled": True, "heading2_window_s": 512 * TS}})
    assert ok.kernel == "fast" and ok.aiding.L == 512


# ---- the standalone FMU -----------------------------------------------------------------------

def test_standalone_fmu_with_aiding_equals_the_python_fmu(fmu_path, standalone_dir):
    """The DualEKF FMU with the fusion on (sensor FDI, drift-aware), the Python FMU and
    its standalone twin driven with the same inputs from a start time of 5 s (fix.t on
    the host's axis): every output but step_time within 1e-9 at every step, and the
    library's observer (fix.t on its own axis) equal to them, detection times shifted."""
    table = table_of("e5")
    start = 5.0
    fmus = {"python": fmu_path("DualEKF"), "standalone": standalone_dir / "DualEKF.fmu"}
    md = cached_model_description(fmus["python"])
    outputs = [v.name for v in md.modelVariables
               if v.causality == "output" and v.type != "String" and v.name != "step_time"]
    assert {"aiding_fault[1]", "aiding_fault[2]", "aiding_detection_time[1]",
            "aiding_detection_time[2]", "heading2_bias_hat"} <= set(outputs)
    inst = {k: FMUInstance(path, f"dekf_{k}") for k, path in fmus.items()}
    p = load_vehicle()
    lib_obs = DualEKF(p, table)
    plant = Plant(p, PlantConfig(seed=6, aiding=True, drift_sigma=0.5))
    y_fault, aid_fault = faults("gyro_drift")
    out_fault = faults("fix_outliers")[1]
    try:
        for name, fmu in inst.items():
            assert fmu.initialize({"settings": toml_dumps(table)}, start_time=start) == OK, \
                (name, fmu.messages())
        u = np.zeros(3)
        for k in range(400):
            t = k * TS
            y = y_fault(t, plant.y.copy())
            aid = out_fault(t, aid_fault(t, plant.aid))
            inputs = {**{f"y.{s}": v for s, v in zip(STATES, y)},
                      **{f"u.{n}": v for n, v in zip(INPUTS, u)},
                      "fix.x": aid.fix_x, "fix.y": aid.fix_y, "fix.t": aid.fix_t + start,
                      "fix.valid": aid.fix_valid, "heading2": aid.heading2}
            got = {}
            for name, fmu in inst.items():
                assert fmu.set(inputs) == OK
                assert fmu.do_step(TS, start + t) == OK, (name, k, fmu.messages())
                got[name] = [float(v) for v in fmu.get(outputs)]
            for name, a, b in zip(outputs, got["standalone"], got["python"]):
                assert abs(a - b) <= max(ATOL, RTOL * abs(b)), (k, name, a, b)
            out = lib_obs.step(y, u, aid)
            values = dict(zip(outputs, got["standalone"]))
            assert values["heading2_bias_hat"] == pytest.approx(out.heading2_bias_hat,
                                                                rel=RTOL, abs=ATOL)
            for i in range(2):
                assert values[f"aiding_fault[{i + 1}]"] == float(out.aiding_fault[i])
                ta = out.aiding_detection_time[i]
                assert values[f"aiding_detection_time[{i + 1}]"] == pytest.approx(
                    ta + start if ta >= 0 else ta, rel=1e-12)
            for i, s in enumerate(STATES):
                assert values[f"x_hat.{s}"] == pytest.approx(out.x_hat[i], rel=RTOL,
                                                             abs=ATOL)
            u = controller(p, t, out.x_hat)
            plant.step(u, TS)
        assert out.aiding_fault[1] and out.aiding_detection_time[0] > ONSET
    finally:
        for fmu in inst.values():
            fmu.terminate()
