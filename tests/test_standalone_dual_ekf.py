"""The standalone DualEKF core (src/auvftc/standalone/c/dual_ekf_core.{h,c}) against the
Python DualEKF (docs/spec.md §3; docs/observers.md): the core, the sensor FDI core and
the compiled sample (observers/kernel/dual_ekf_step.c) built into one shared library here
from the unity source the Python fast path loads (dual_ekf_core_lib.c, with -Wall -Wextra
and no warning), driven through its ctypes entry points (dekf_lib_*), replayed on
recorded E4.2 closed-loop streams (y(k), u(k-1)) beside the Python filter on both its
paths (kernel "reference", the numpy oracle, and "fast", which runs this same core).
Every output must agree to 1e-9 relative (1e-12 absolute near zero); the discrete outputs
(status, flags, detection times, adapting, drift_selected) exactly. Also: the field table
against the settings classes, the defaults and presets, the validation messages, the
refused settings, reject-and-hold, and the state as a plain copy."""

from __future__ import annotations

import ctypes
import dataclasses
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from auvftc.errors import ConfigError
from auvftc.model.dynamics import INPUT_NAMES, STATE_NAMES
from auvftc.model.vehicle import load_vehicle
from auvftc.observers import DualEKF, DualEKFSettings
from auvftc.observers import kernel as obs_kernel
from auvftc.observers.aiding import AidingSettings
from auvftc.observers.fdi import FDISettings
from auvftc.observers.sensor_fdi import SensorFDISettings

ROOT = Path(__file__).resolve().parents[1]
CORE_DIR = ROOT / "src" / "auvftc" / "standalone" / "c"
SOURCES = [CORE_DIR / "dual_ekf_core_lib.c"]
CFLAGS = ["-std=c11", "-O2", "-fPIC", "-shared", "-Wall", "-Wextra", "-fno-math-errno"]

#: the criterion: relative, and absolute near zero
RTOL, ATOL = 1e-9, 1e-12
#: the streams: 450 samples (90 s at Ts = 0.2 s), LOE G5 from t = 30 s (after the
#: initial 20 s fast phase of change-triggered forgetting), drift sigma 1 N/sqrt(s)
STEPS = 450
ONSET = 30.0
DRIFT = 1.0
STATE_MAX = 9 + 81 + 3 + 9 + 27 + 243 + 3 + 9    # n <= 9: drift and gyro-bias states
NOUT = 47
ERR_LEN = 1024
TYPES = {0: "real", 1: "int", 2: "bool", 3: "choice"}

#: the shipped E4.2 variants whose observer is the DualEKF (scenarios/e4_2.toml)
AFD = "AFT MPC-RNN + active fault diagnosis"
SHIPPED = ("FT-NMPC + dual EKF", "AFT MPC-RNN + dual EKF",
           "AFT MPC-RNN + drift-aware dual EKF (feedforward + DMC)", AFD)

#: the other settings, replayed on the AFD variant's stream (name -> settings table)
OPTIONS = {
    "thesis": {"preset": "thesis"},
    "static": {"derivative": "static"},
    "uniform": {"forgetting": "uniform", "lambda_w": 0.95},
    "change_triggered": {"forgetting": "change_triggered"},
    "change_triggered_drift_aware": {"forgetting": "change_triggered", "drift_aware": True,
                                     "change_hold_s": 5.0, "lambda_fast": 0.95,
                                     "change_rho": 0.9, "change_reset_sd": 0.2,
                                     "change_threshold": 12.0, "lambda_slow": 0.999},
    "weight_noise_Re": {"weight_noise": "Re"},
    "euler_substeps_3": {"method": "euler", "substeps": 3},
    "rk4_substeps_2_no_wrap": {"substeps": 2, "wrap_heading": False},
    "clamps": {"gamma_min": 0.3, "gamma_max": 1.0, "pw_max": 0.02, "pw_min": 1e-6},
    "lambda_x": {"lambda_x": 0.999, "excitation_ref": 1e-2},
    "fdi_unlatched": {"fdi": {"latch": False, "hold_time": 0.5, "threshold": 0.2,
                              "k_sigma": 2.0}},
    "fdi_off": {"fdi": {"enabled": False}},
    "full_matrices": {"P0": (np.eye(6) + 0.1 * np.ones((6, 6))).tolist(),
                      "Pw0": [[1.0, 0.2, 0.0], [0.2, 0.5, 0.1], [0.0, 0.1, 0.8]],
                      "drift_aware": True, "drift_q": 0.5, "drift0": [1.0, -1.0],
                      "drift_P0": 5.0, "kernel": "reference"},
    "exact": {"sensitivity": "exact"},
    "exact_drift_aware_euler_change": {"sensitivity": "exact", "drift_aware": True,
                                       "method": "euler", "substeps": 2,
                                       "forgetting": "change_triggered"},
    "drift_select_static": {"preset": "static", "drift_aware": True,
                            "forgetting": "change_triggered", "drift_select": True,
                            "change_hold_s": 4.0, "change_threshold": 10.0,
                            "drift_select_min_s": 2.0, "drift_select_threshold": 2.0,
                            "drift_select_rho": 0.98},
}


# ---- the library -------------------------------------------------------------------------

class Lib:
    """The core's shared library and its ctypes entry points."""

    def __init__(self, path: Path) -> None:
        L = self.L = ctypes.CDLL(str(path))
        vp, cp, ip, dp = ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int, ctypes.c_double
        for name, res, args in (
                ("dekf_lib_core_size", ctypes.c_size_t, []),
                ("dekf_lib_config_size", ctypes.c_size_t, []),
                ("dekf_lib_n_fields", ctypes.c_size_t, []),
                ("dekf_lib_field", cp, [ctypes.c_size_t] + [vp] * 5 + [vp, ctypes.c_size_t]),
                ("dekf_lib_init", ip, [vp, vp, vp, vp]),
                ("dekf_lib_step", ip, [vp, vp, vp, vp, vp]),
                ("dekf_lib_outputs", None, [vp, vp, vp]),
                ("dekf_lib_filter", ip, [vp, ip, vp, vp]),
                ("dekf_lib_set_filter", None, [vp, ip, vp]),
                ("dual_ekf_config_defaults", None, [vp]),
                ("dual_ekf_config_preset", ip, [vp, cp, vp]),
                ("dual_ekf_config_set_real", ip, [vp, cp, vp, ip, vp]),
                ("dual_ekf_config_set_diag", ip, [vp, cp, ip, dp, vp]),
                ("dual_ekf_config_set_int", ip, [vp, cp, ip, vp]),
                ("dual_ekf_config_set_choice", ip, [vp, cp, cp, vp])):
            fn = getattr(L, name)
            fn.restype, fn.argtypes = res, args
        self.core_size = L.dekf_lib_core_size()
        self.config_size = L.dekf_lib_config_size()
        self.fields = []
        for i in range(L.dekf_lib_n_fields()):
            t, c, r, f = (ctypes.c_int(), ctypes.c_int(), ctypes.c_int(), ctypes.c_int())
            off = ctypes.c_size_t()
            ch = ctypes.create_string_buffer(256)
            key = L.dekf_lib_field(i, *(ctypes.byref(v) for v in (t, c, r, off, f)), ch, 256)
            self.fields.append({"key": key.decode(), "type": TYPES[t.value],
                                "count": c.value, "rows": r.value, "offset": off.value,
                                "fmu": bool(f.value),
                                "choices": ch.value.decode().split(",") if ch.value else []})

    @staticmethod
    def err():
        return ctypes.create_string_buffer(ERR_LEN)

    def defaults(self, preset: str | None = None):
        cfg = ctypes.create_string_buffer(self.config_size)
        if preset is None:
            self.L.dual_ekf_config_defaults(cfg)
        else:
            e = self.err()
            assert self.L.dual_ekf_config_preset(cfg, preset.encode(), e) == 0, e.value
        return cfg

    def config(self, st: DualEKFSettings):
        """A C config set field by field (through the table) from validated settings."""
        cfg, e = self.defaults(), self.err()
        for f in self.fields:
            v = python_value(st, f["key"])
            key = f["key"].encode()
            if f["type"] == "real":
                a = np.ascontiguousarray(np.asarray(v, dtype=float).ravel())
                rc = self.L.dual_ekf_config_set_real(cfg, key, a.ctypes.data, a.size, e)
            elif f["type"] == "choice":
                rc = self.L.dual_ekf_config_set_choice(cfg, key, str(v).encode(), e)
            else:
                rc = self.L.dual_ekf_config_set_int(cfg, key, int(v), e)
            assert rc == 0, e.value
        return cfg

    def read(self, cfg, f):
        """The value of field f in a config buffer (a float array, an int, a string)."""
        if f["type"] == "real":
            return np.frombuffer(cfg, dtype=np.float64, count=f["count"], offset=f["offset"])
        v = int(np.frombuffer(cfg, dtype=np.intc, count=1, offset=f["offset"])[0])
        return f["choices"][v] if f["type"] == "choice" else v

    def core(self, cfg, params):
        core, msg = ctypes.create_string_buffer(self.core_size), self.err()
        rc = self.L.dekf_lib_init(core, cfg, vehicle29(params).ctypes.data, msg)
        return (core if rc == 0 else None), msg.value.decode()

    def step(self, core, y, u):
        y = np.ascontiguousarray(y, dtype=float)
        u = np.ascontiguousarray(u, dtype=float)
        out, msg = np.zeros(NOUT), self.err()
        assert self.L.dekf_lib_step(core, y.ctypes.data, u.ctypes.data, out.ctypes.data,
                                     msg) == 0, msg.value
        return unpack_outputs(out, msg.value.decode())

    def filter(self, core, which: int):
        s, extra = np.zeros(STATE_MAX), np.zeros(obs_kernel.NEXTRA)
        n = self.L.dekf_lib_filter(core, which, s.ctypes.data, extra.ctypes.data)
        self.last_state = s
        o = 0
        out = {}
        for key, shape in (("x", (n,)), ("P", (n, n)), ("gamma", (3,)), ("P_gamma", (3, 3)),
                           ("dx_dgamma", (n, 3)), ("dP_dgamma", (3, n, n)),
                           ("change_Z", (3,)), ("change_V", (3, 3))):
            size = int(np.prod(shape))
            out[key] = s[o:o + size].reshape(shape)
            o += size
        out.update(change_stat=extra[0], fast_end=int(extra[1]), adapting=bool(extra[2]),
                   drift_llr=extra[4], drift_evidence=int(extra[5]),
                   drift_selected=bool(extra[6]), k=int(extra[7]))
        return out


def python_value(st: DualEKFSettings, key: str):
    head, _, rest = key.partition(".")
    v = getattr(st, head)
    return getattr(v, rest) if rest else v


def vehicle29(p) -> np.ndarray:
    return np.concatenate([np.ravel(p.M), np.ravel(p.D_lin), np.ravel(p.D_quad),
                           p.tau_min, p.tau_max, [p.r_max, p.psi_max]]).astype(float)


def unpack_outputs(o: np.ndarray, message: str) -> dict:
    return {"x_hat": o[0:6], "gamma_hat": o[6:9], "P_diag": o[9:15],
            "innovation_norm": o[15], "step_time": o[16], "status": int(o[17]),
            "d_hat": o[18:20], "Pw_diag": o[20:23], "detection_time": tuple(o[23:26]),
            "fault_detected": tuple(bool(b) for b in o[26:29]), "adapting": bool(o[29]),
            "change_stat": o[30], "drift_selected": bool(o[31]),
            "sensor_fault": tuple(bool(b) for b in o[32:38]), "sensor_bias_hat": o[38:44],
            "sensor_detection_time": o[44], "t": o[45], "k": int(o[46]), "message": message}


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    cc = shutil.which("gcc")
    if cc is None:
        pytest.skip("gcc is not available: the standalone core cannot be compiled")
    out = tmp_path_factory.mktemp("dual_ekf_core") / "libdual_ekf_core.so"
    res = subprocess.run([cc, *CFLAGS, "-I", str(CORE_DIR), *map(str, SOURCES), "-o",
                          str(out), "-lm"], capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "warning" not in res.stderr, res.stderr
    return Lib(out)


# ---- the streams ---------------------------------------------------------------------------

def record(variant: str, case: str = "G5", drift: float = DRIFT):
    """(vehicle, settings table, ys (K, 6), us (K, 3)) of one E4.2 closed loop: us[k] =
    u(k-1), the controller's u0 first (tests/test_fast_observer_plant.py's stream)."""
    from auvftc.experiments.experiment import (RunSpec, initial_input, observer_settings,
                                               run_in_process)
    from auvftc.experiments.scenario import load_scenario
    scn = load_scenario("e4_2")
    scn = dataclasses.replace(scn, T=STEPS * scn.Ts, onset=ONSET)
    v = next(v for v in scn.variants if v.name == variant)
    assert v.observer == "DualEKF"
    spec = RunSpec(case, scn.cases[case], drift, v, scn.seed)
    cols = run_in_process(scn, spec)
    ys = np.column_stack([cols[f"plant.y.{n}"] for n in STATE_NAMES])
    tau = np.column_stack([cols[f"controller.tau_cmd.{n}"] for n in INPUT_NAMES])
    us = np.vstack([initial_input(scn, spec), tau[:-1]])
    assert ys.shape == (STEPS, 6) and us.shape == (STEPS, 3)
    return load_vehicle(scn.model), observer_settings(scn, v), ys, us


@pytest.fixture(scope="module")
def streams():
    return {}


def stream_of(streams, variant, case="G5", drift=DRIFT):
    key = (variant, case, drift)
    if key not in streams:
        streams[key] = record(variant, case, drift)
    return streams[key]


# ---- the comparison ------------------------------------------------------------------------

REAL_OUTPUTS = ("x_hat", "gamma_hat", "P_diag", "Pw_diag", "d_hat", "innovation_norm",
                "change_stat")
#: the largest relative differences measured, per configuration (printed with -s)
MEASURED: dict[str, dict[str, float]] = {}


def rel_diff(a, b) -> float:
    """max |a - b| / max(|b|, ATOL / RTOL): relative, absolute below 1e-3 (so that
    <= RTOL is the criterion |a - b| <= max(RTOL |b|, ATOL))."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.max(np.abs(a - b) / np.maximum(np.abs(b), ATOL / RTOL), initial=0.0))


def python_outputs(out) -> dict:
    return {"x_hat": out.x_hat, "gamma_hat": out.gamma_hat, "P_diag": out.P_diag,
            "Pw_diag": out.Pw_diag, "d_hat": out.d_hat[:2],
            "innovation_norm": out.innovation_norm, "change_stat": out.change_stat,
            "status": 0 if out.ok else 1, "fault_detected": tuple(out.fault_detected),
            "detection_time": tuple(out.detection_time), "adapting": out.adapting,
            "drift_selected": out.drift_selected}


def compare_run(lib, name, params, table, ys, us, inject=None):
    """Replay (ys, us) through the C core and the Python filter on both paths; assert
    the criterion at every sample; returns the worst relative difference per output and
    the Python reference filter's outputs."""
    st = DualEKFSettings.from_dict({**table, "kernel": "reference"})
    obs = {k: DualEKF(params, DualEKFSettings.from_dict({**table, "kernel": k}))
           for k in ("reference", "fast")}
    assert obs["fast"].kernel == "fast", obs["fast"].kernel_note
    core, msg = lib.core(lib.config(st), params)
    assert core is not None, msg
    worst = {f"{path}:{key}": 0.0 for path in obs for key in REAL_OUTPUTS}
    history = []
    for k in range(len(ys)):
        y, u = ys[k], us[k]
        if inject is not None:
            y, u = inject(k, y, u)
        c = lib.step(core, y, u)
        assert c["k"] == k and math.isclose(c["t"], k * st.Ts, rel_tol=0, abs_tol=0)
        assert c["step_time"] == 0.0
        assert not any(c["sensor_fault"]) and c["sensor_detection_time"] == -1.0
        for path, ob in obs.items():
            p = python_outputs(ob.step(y, u))
            for key in ("status", "fault_detected", "detection_time", "adapting",
                        "drift_selected"):
                assert c[key] == p[key], (name, path, k, key, c[key], p[key])
            for key in REAL_OUTPUTS:
                d = rel_diff(c[key], p[key])
                worst[f"{path}:{key}"] = max(worst[f"{path}:{key}"], d)
                assert d <= RTOL, (name, path, k, key, c[key], p[key], d)
            if path == "reference":
                history.append(p)
    # the internal states at the end (both filters with drift_select)
    for which, attr in ((0, None), (1, "alt")):
        ref = obs["fast"] if attr is None else obs["fast"].alt
        if ref is None:
            continue
        got = lib.filter(core, which)
        for key in ("x", "P", "gamma", "P_gamma", "dx_dgamma", "dP_dgamma"):
            scale = max(float(np.max(np.abs(getattr(ref, key)))), 1e-3)
            assert np.max(np.abs(got[key] - getattr(ref, key))) <= RTOL * scale, (name, key)
        assert got["fast_end"] == ref.fast_end
    MEASURED[name] = worst
    return worst, history


#: the FT-NMPC variant's observer settings are the AFT MPC-RNN one's (its NMPC loop takes
#: ~30 s to record): that stream replays it
SAME_OBSERVER = {"FT-NMPC + dual EKF": "AFT MPC-RNN + dual EKF"}


@pytest.mark.parametrize("variant", SHIPPED)
def test_shipped_e4_2_variants(lib, streams, variant):
    """Each DualEKF variant of scenarios/e4_2.toml on its own closed loop (G5, drift)."""
    from auvftc.experiments.experiment import observer_settings
    from auvftc.experiments.scenario import load_scenario
    scn = load_scenario("e4_2")
    v = next(v for v in scn.variants if v.name == variant)
    params, table, ys, us = stream_of(streams, SAME_OBSERVER.get(variant, variant))
    assert observer_settings(scn, v) == table
    _, hist = compare_run(lib, variant, params, table, ys, us)
    gam = np.array([h["gamma_hat"] for h in hist])
    assert np.min(gam[-1]) < 0.9                      # the fault is seen
    assert any(any(h["fault_detected"]) for h in hist)
    if variant == AFD:
        ad = np.array([h["adapting"] for h in hist])
        rising = np.nonzero(ad[1:] & ~ad[:-1])[0] + 1
        assert rising.size >= 1 and rising[0] * 0.2 >= ONSET, rising  # a detection


def test_drift_hypothesis_switches_without_drift(lib, streams):
    """The AFD variant without drift (G6): the selection goes to the drift-free filter,
    whose outputs are then published (d_hat 0, its own FDI)."""
    params, table, ys, us = stream_of(streams, AFD, "G6", 0.0)
    _, hist = compare_run(lib, f"{AFD} | G6 no drift", params, table, ys, us)
    sel = [h["drift_selected"] for h in hist]
    assert sel[0] and not sel[-1]
    assert np.all(np.array([h["d_hat"] for h in hist if not h["drift_selected"]]) == 0.0)


def test_shared_detections_are_forced_on_the_drift_free_filter(lib, streams):
    """A detection of the drift-aware filter that the drift-free one did not take itself
    starts its fast phase too (DualEKF._compute's forced_change): such samples occur on
    this stream, and the core follows the Python filter through them."""
    params, table, ys, us = stream_of(streams, AFD, "G4", 0.0)
    table = {**OPTIONS["drift_select_static"], "x0": table["x0"], "Ts": table["Ts"]}
    forced = []
    # the numpy path shows where it forces one (the fast path is this core)
    probe = DualEKF(params, DualEKFSettings.from_dict({**table, "kernel": "reference"}))
    real = probe.alt._compute_filter

    def spy(y, u, first, aid=None):
        forced.append(probe.alt.forced_change)
        return real(y, u, first, aid)
    probe.alt._compute_filter = spy
    for k in range(len(ys)):
        probe.step(ys[k], us[k])
    assert sum(forced) >= 1
    compare_run(lib, "drift_select_static | G4 no drift", params, table, ys, us)


@pytest.mark.parametrize("name", sorted(k for k in OPTIONS if k != "drift_select_static"))
def test_options(lib, streams, name):
    params, table, ys, us = stream_of(streams, AFD)
    compare_run(lib, name, params, {"x0": table["x0"], "Ts": table["Ts"], **OPTIONS[name]},
                ys, us)


@pytest.mark.parametrize("name, table", [
    ("thesis_text default", {}),
    ("thesis_text drift_select", {"drift_aware": True, "forgetting": "change_triggered",
                                  "drift_select": True}),
])
def test_another_vehicle(lib, streams, name, table):
    """The observer's model thesis_text (M with the m23 coupling: M^-1 computed by the
    core) on the thesis_code plant's stream."""
    params, base, ys, us = stream_of(streams, AFD)
    compare_run(lib, name, load_vehicle("thesis_text"),
                {"x0": base["x0"], "Ts": base["Ts"], **table}, ys, us)


def test_a_sample_needing_scipys_expm_is_a_numerical_failure(lib, streams):
    """Where dual_ekf_step declines (block matrix of 1-norm above 64; Python then takes
    scipy's expm for that sample, never at Ts = 0.2 s in the shipped runs), the core has
    no matrix exponential of its own: status 1, the estimate held (a documented
    difference from the Python filter, whose sample succeeds)."""
    params, table, ys, us = stream_of(streams, AFD)
    core, _ = lib.core(lib.config(DualEKFSettings.from_dict(table)), params)
    for k in range(10):
        prev = lib.step(core, ys[k], us[k])
    got = lib.filter(core, 0)
    s = lib.last_state.copy()
    n = got["x"].size
    start = n + n * n + 3 + 9
    s[start:start + 3 * n] = 500.0                         # dx/dgamma
    lib.L.dekf_lib_set_filter(core, 0, s.ctypes.data)
    out = lib.step(core, ys[10], us[10])
    assert out["status"] == 1 and "1-norm above 64" in out["message"], out["message"]
    assert "numerical failure at t = 2 s" in out["message"]
    np.testing.assert_array_equal(out["x_hat"], prev["x_hat"])
    assert out["innovation_norm"] == -1.0


def test_reject_and_hold(lib, streams):
    """A non-finite y or u (Observer.step): status 1 with the message, the estimate held,
    innovation_norm -1, the sample counter advancing; the same afterwards as Python."""
    params, table, ys, us = stream_of(streams, AFD)
    bad = {100: ("y", 2, math.nan), 101: ("u", 0, math.inf), 250: ("y", 4, -math.inf)}

    def inject(k, y, u):
        if k in bad:
            which, i, v = bad[k]
            y, u = np.array(y), np.array(u)
            (y if which == "y" else u)[i] = v
        return y, u
    compare_run(lib, "reject_and_hold", params, table, ys[:300], us[:300], inject)
    st = DualEKFSettings.from_dict(table)
    core, _ = lib.core(lib.config(st), params)
    for k in range(100):
        prev = lib.step(core, ys[k], us[k])
    y = np.array(ys[100])
    y[2] = math.nan
    out = lib.step(core, y, us[100])
    assert out["status"] == 1 and out["innovation_norm"] == -1.0 and out["k"] == 100
    assert "y[2] = nan" in out["message"] and "estimate held" in out["message"]
    np.testing.assert_array_equal(out["x_hat"], prev["x_hat"])
    np.testing.assert_array_equal(out["gamma_hat"], prev["gamma_hat"])
    assert lib.step(core, ys[101], us[101])["status"] == 0


def test_the_state_is_a_plain_copy(lib, streams):
    """fmi2GetFMUstate / SetFMUstate are a copy of the struct: a copy taken mid-run and
    continued gives the same bits as the original."""
    params, table, ys, us = stream_of(streams, AFD)
    core, _ = lib.core(lib.config(DualEKFSettings.from_dict(table)), params)
    for k in range(200):
        lib.step(core, ys[k], us[k])
    copy = ctypes.create_string_buffer(lib.core_size)
    ctypes.memmove(copy, core, lib.core_size)
    for k in range(200, 260):
        a, b = lib.step(core, ys[k], us[k]), lib.step(copy, ys[k], us[k])
        for key in ("x_hat", "gamma_hat", "P_diag", "Pw_diag", "change_stat"):
            np.testing.assert_array_equal(a[key], b[key])


# ---- the configuration: table, defaults, presets, validation ------------------------------

def test_the_fast_path_maps_the_settings_as_this_test_does(lib):
    """The Python fast path's config (observers/kernel/core.py config, through the same
    field table) is this test's, byte for byte, on every option set above; its buffer
    sizes and state layout are the core's."""
    from auvftc.observers.kernel import core as core_mod
    prod, why = core_mod.core_library()
    assert prod is not None, why
    assert (prod.core_size, prod.config_size) == (lib.core_size, lib.config_size)
    assert obs_kernel.Layout(9).size == obs_kernel.STATE_MAX == STATE_MAX
    assert (obs_kernel.NOUT, core_mod.ERR_LEN) == (NOUT, ERR_LEN)
    tables = [{}, *OPTIONS.values(), {"sensor_fdi": {"enabled": True, "isolation": "own",
                                                     "response": "detect"}}]
    for table in tables:
        st = DualEKFSettings.from_dict(table)
        got = core_mod.config(prod, st).tobytes()[:lib.config_size]
        assert got == lib.config(st).raw, table


def test_field_table_covers_the_settings(lib):
    keys = [f["key"] for f in lib.fields]
    assert len(keys) == len(set(keys))
    top = [n for n in DualEKFSettings.field_names()
           if n not in ("fdi", "sensor_fdi", "aiding")]
    assert [k for k in keys if "." not in k] == top
    assert [k for k in keys if k.startswith("fdi.")] == \
        [f"fdi.{n}" for n in FDISettings.field_names()]
    assert [k for k in keys if k.startswith("sensor_fdi.")] == \
        [f"sensor_fdi.{n}" for n in SensorFDISettings.field_names()]
    # the aiding table after the existing keys, in AidingSettings' field order
    assert keys[-len(AidingSettings.field_names()):] == \
        [f"aiding.{n}" for n in AidingSettings.field_names()]
    st = DualEKFSettings()
    offsets = set()
    for f in lib.fields:
        v = python_value(st, f["key"])
        offsets.add(f["offset"])
        assert f["fmu"] == ("." not in f["key"]), f
        if isinstance(v, bool):
            assert f["type"] == "bool" and f["count"] == 1
        elif isinstance(v, int):
            assert f["type"] == "int"
        elif isinstance(v, str):
            assert f["type"] == "choice" and v in f["choices"]
        else:
            a = np.asarray(v)
            assert f["type"] == "real" and f["count"] == a.size
            assert f["rows"] == (a.shape[0] if a.ndim == 2 else 0)
    assert len(offsets) == len(keys)
    choices = {f["key"]: f["choices"] for f in lib.fields if f["type"] == "choice"}
    assert choices["forgetting"] == ["uniform", "directional", "change_triggered"]
    assert choices["method"] == ["rk4", "euler"] and choices["weight_noise"] == ["Re", "full"]
    assert choices["kernel"] == ["fast", "reference"]
    assert choices["sensor_fdi.isolation"] == ["bank", "own"]


@pytest.mark.parametrize("preset", [None, *DualEKFSettings.presets()])
def test_defaults_and_presets(lib, preset):
    st = DualEKFSettings() if preset is None else DualEKFSettings.preset(preset)
    cfg = lib.defaults(preset)
    for f in lib.fields:
        got, want = lib.read(cfg, f), python_value(st, f["key"])
        if f["type"] == "real":
            np.testing.assert_array_equal(got, np.asarray(want, dtype=float).ravel(),
                                          err_msg=f["key"])
        else:
            assert got == (int(want) if f["type"] != "choice" else want), f["key"]
    e = lib.err()
    assert lib.L.dual_ekf_config_preset(cfg, b"fancy", e) != 0
    assert "'preset'" in e.value.decode()


def test_setters(lib):
    cfg, e = lib.defaults(), lib.err()
    R = next(f for f in lib.fields if f["key"] == "R")
    assert lib.L.dual_ekf_config_set_diag(cfg, b"R", 1, 7.0, e) == 0
    assert lib.read(cfg, R)[7] == 7.0
    two = np.array([2.0])
    assert lib.L.dual_ekf_config_set_real(cfg, b"R", two.ctypes.data, 1, e) == 0
    np.testing.assert_array_equal(lib.read(cfg, R), (2.0 * np.eye(6)).ravel())
    assert lib.L.dual_ekf_config_set_real(cfg, b"x0", two.ctypes.data, 1, e) != 0
    assert "'x0'" in e.value.decode()
    assert lib.L.dual_ekf_config_set_choice(cfg, b"forgetting", b"sometimes", e) != 0
    assert "uniform, directional, change_triggered" in e.value.decode()
    assert lib.L.dual_ekf_config_set_int(cfg, b"drift_aware", 2, e) != 0
    assert lib.L.dual_ekf_config_set_int(cfg, b"no_such_key", 1, e) != 0
    assert "'no_such_key'" in e.value.decode()


#: settings Python refuses, and the FMU variable the core's message must name
INVALID = [
    ({"Ts": 0.0}, "'Ts'"),
    ({"x0": [0, 0, math.nan, 0, 0, 0]}, "'x0[3]'"),
    ({"P0": [1, 1, 1, 1, 1, 0]}, "'P0[1]'..'P0[6]'"),
    ({"R": [[1, 0.5, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0]] + np.eye(6)[2:].tolist()},
     "'R[1]'..'R[6]'"),
    ({"Q": [1, 1, -1, 1, 1, 1]}, "'Q[1]'..'Q[6]'"),
    ({"substeps": 0}, "'substeps'"),
    ({"lambda_x": 1.5}, "'lambda_x'"),
    ({"Pw0": [1, 0, 1]}, "'Pw0[1]'..'Pw0[3]'"),
    ({"lambda_w": 0.0}, "'lambda_w'"),
    ({"change_rho": 1.0}, "'change_rho'"),
    ({"change_threshold": -1.0}, "'change_threshold'"),
    ({"pw_min": 1e-3, "pw_max": 1e-4}, "'pw_max'"),
    ({"gamma_min": 1.0, "gamma_max": 1.0}, "'gamma_max'"),
    ({"gamma0": [1.0, 1.3, 1.0]}, "'gamma0[2]'"),
    ({"drift_P0": 0.0}, "'drift_P0'"),
    ({"drift_select_rho": 1.0}, "'drift_select_rho'"),
    ({"drift_select": True}, "'drift_aware'"),
    ({"drift_select": True, "drift_aware": True}, "'forgetting'"),
    ({"fdi": {"threshold": 0.0}}, "'fdi.threshold' (in parameter 'settings')"),
    ({"fdi": {"hold_time": -1.0}}, "'fdi.hold_time' (in parameter 'settings')"),
    ({"sensor_fdi": {"alpha": 1.0}}, "'sensor_fdi.alpha' (in parameter 'settings')"),
    ({"sensor_fdi": {"exclusion_scale": 0.5}},
     "'sensor_fdi.exclusion_scale' (in parameter 'settings')"),
]


@pytest.mark.parametrize("table, name", INVALID)
def test_validation_names_the_fmu_variable(lib, table, name):
    with pytest.raises(ConfigError):
        DualEKFSettings.from_dict(table)
    cfg, e = lib.defaults(), lib.err()
    for key, v in table.items():
        sub = v if isinstance(v, dict) else {key: v}
        for k2, v2 in sub.items():
            full = f"{key}.{k2}" if isinstance(v, dict) else key
            if isinstance(v2, (bool, int)) and not isinstance(v2, float) and \
                    next(f for f in lib.fields if f["key"] == full)["type"] != "real":
                assert lib.L.dual_ekf_config_set_int(cfg, full.encode(), int(v2), e) == 0
            else:
                a = np.ascontiguousarray(np.asarray(v2, dtype=float).ravel())
                assert lib.L.dual_ekf_config_set_real(cfg, full.encode(), a.ctypes.data,
                                                      a.size, e) == 0, e.value
    core, msg = lib.core(cfg, load_vehicle("thesis_code"))
    assert core is None and name in msg, msg


@pytest.mark.parametrize("table", [{"sensitivity": "exact"}, {"sensor_fdi": {"enabled": True}},
                                   {"sensitivity": "exact", "drift_aware": True,
                                    "sensor_fdi": {"enabled": True, "isolation": "own"}}])
def test_every_setting_has_a_standalone_form(lib, table):
    """sensitivity = "exact" and sensor FDI, once refused, initialise."""
    st = DualEKFSettings.from_dict(table)
    core, msg = lib.core(lib.config(st), load_vehicle("thesis_code"))
    assert core is not None, msg


@pytest.mark.parametrize("key, seconds", [("window_s", 60.0), ("bank_window_s", 52.0)])
def test_a_window_beyond_the_fixed_arrays_is_refused(lib, key, seconds):
    """The tests' and the bank's windows are fixed arrays of SFDI_WINDOW_MAX = 256 samples
    in the core's state (a plain struct): a longer one is refused, naming the key."""
    st = DualEKFSettings.from_dict({"sensor_fdi": {"enabled": True, key: seconds}})
    core, msg = lib.core(lib.config(st), load_vehicle("thesis_code"))
    assert core is None and f"'sensor_fdi.{key}' (in parameter 'settings')" in msg, msg
    assert "256" in msg
    ok = DualEKFSettings.from_dict({"sensor_fdi": {"enabled": True, key: 256 * 0.2}})
    assert lib.core(lib.config(ok), load_vehicle("thesis_code"))[0] is not None


# ---- sensor FDI (docs/spec.md §12; sensor_fdi_core.c) -------------------------------------

def test_chi2_isf_equals_scipy(lib):
    """sfdi_chi2_isf (the thresholds SensorFDI takes from scipy.stats.chi2.isf) to 1e-12
    relative, over the tails and the degrees of freedom the tests use (1, 3, and 1 .. L-1
    of the variance test up to the longest window, 256 samples)."""
    from scipy.stats import chi2
    fn = lib.L.sfdi_chi2_isf
    fn.restype, fn.argtypes = ctypes.c_double, [ctypes.c_double, ctypes.c_int]
    alphas = [1e-290, 1e-50, 1e-12, 1e-9, 1e-8, 2e-8, 1e-7, 1e-6, 1e-5, 1e-3, 0.01, 0.05,
              0.1, 0.3, 0.5, 0.5000001, 0.7, 0.9, 0.99, 0.999999]
    worst = 0.0
    for a in alphas:
        for dof in [*range(1, 40), 50, 63, 100, 127, 128, 200, 255, 256]:
            got, want = fn(a, dof), float(chi2.isf(a, dof))
            worst = max(worst, abs(got - want) / want)
    assert worst <= 1e-12, worst
    assert math.isnan(fn(0.0, 1)) and math.isnan(fn(1.0, 1)) and math.isnan(fn(0.5, 0))
    MEASURED["chi2_isf against scipy"] = {"reference:chi2_isf": worst}


#: the sensor-fault streams: scenarios/e5_sensor.toml's sensor FTC variant (drift-aware
#: dual EKF, change-triggered forgetting, sensor FDI) in its closed loop with the
#: SensorFaults model, 450 samples (90 s), the faults from its onset 60 s
E5_FTC = "AFT MPC-RNN + sensor FTC"
E5_STEPS = 450


def record_e5(case: str, drift: float = 0.0):
    """(vehicle, settings table, ys (K, 6), us (K, 3)) of one E5 closed loop: ys the
    SensorFaults unit's output (what the observer measures), us[k] = u(k-1)."""
    from auvftc.experiments.experiment import (initial_input, observer_settings,
                                               run_in_process, run_specs)
    from auvftc.experiments.scenario import load_scenario
    scn = load_scenario("e5_sensor")
    scn = dataclasses.replace(scn, T=E5_STEPS * scn.Ts)
    spec = next(s for s in run_specs(scn) if s.case == case and s.variant.name == E5_FTC
                and s.seed == 1 and s.drift == drift)
    cols = run_in_process(scn, spec)
    ys = np.column_stack([cols[f"sensors.y.{n}"] for n in STATE_NAMES])
    tau = np.column_stack([cols[f"controller.tau_cmd.{n}"] for n in INPUT_NAMES])
    us = np.vstack([initial_input(scn, spec), tau[:-1]])
    assert ys.shape == (E5_STEPS, 6) and us.shape == (E5_STEPS, 3)
    # the loop's own observer is the filter replayed here
    inloop = np.column_stack([cols[f"observer.sensor_fault[{i}]"] for i in range(1, 7)])
    return load_vehicle(scn.model), observer_settings(scn, spec.variant), ys, us, inloop


def e5_stream_of(streams, case, drift=0.0):
    key = ("e5", case, drift)
    if key not in streams:
        streams[key] = record_e5(case, drift)
    return streams[key]


def compare_sensor_run(lib, name, params, table, ys, us, inject=None):
    """Replay (ys, us) through the C core and the Python filter's numpy path (its fast
    path is this core: checked to run it); the criterion at every sample, sensor_fault
    and sensor_detection_time exactly; returns the Python outputs."""
    st = DualEKFSettings.from_dict({**table, "kernel": "reference"})
    assert st.sensor_fdi.enabled
    ref = DualEKF(params, st)
    fast = DualEKF(params, dataclasses.replace(st, kernel="fast"))
    assert fast.kernel == "fast" and "dual_ekf_core_lib-" in fast.kernel_note
    core, msg = lib.core(lib.config(st), params)
    assert core is not None, msg
    keys = REAL_OUTPUTS + ("sensor_bias_hat",)
    worst = {f"reference:{key}": 0.0 for key in keys}
    history = []
    for k in range(len(ys)):
        y, u = ys[k], us[k]
        if inject is not None:
            y, u = inject(k, y, u)
        c, out = lib.step(core, y, u), ref.step(y, u)
        f = fast.step(y, u)                 # the same core, set up by the production code
        np.testing.assert_array_equal(f.x_hat, c["x_hat"])
        assert f.sensor_fault == c["sensor_fault"] and f.status == (out.status if
                                                                     c["status"] else "ok")
        p = python_outputs(out)
        p.update(sensor_fault=tuple(out.sensor_fault), sensor_bias_hat=out.sensor_bias_hat,
                 sensor_detection_time=out.sensor_detection_time)
        for key in ("status", "fault_detected", "detection_time", "adapting",
                    "sensor_fault", "sensor_detection_time"):
            assert c[key] == p[key], (name, k, key, c[key], p[key])
        for key in keys:
            d = rel_diff(c[key], p[key])
            worst[f"reference:{key}"] = max(worst[f"reference:{key}"], d)
            assert d <= RTOL, (name, k, key, c[key], p[key], d)
        history.append(out)
    got = lib.filter(core, 0)
    for key in ("x", "P", "gamma", "P_gamma", "dx_dgamma", "dP_dgamma"):
        scale = max(float(np.max(np.abs(getattr(ref, key)))), 1e-3)
        assert np.max(np.abs(got[key] - getattr(ref, key))) <= RTOL * scale, (name, key)
    assert got["fast_end"] == ref.fast_end
    MEASURED[name] = worst
    return history


#: case -> the channels the filter flags (the fault's; none for the actuator case)
E5_CASES = {"heading_bias": {2}, "x_freeze": {0}, "position_outliers": {0, 1},
            "yaw_rate_noise": {5}, "surge_drift": {3}, "actuator_G5": set()}


@pytest.mark.parametrize("case", sorted(E5_CASES))
def test_e5_sensor_cases(lib, streams, case):
    """Each E5 case on its closed loop: bias, freeze, outliers, noise, drift (the bank's
    isolation, exclusion, hand-over, bias estimate, recovery windows) and an actuator
    fault (no sensor flagged)."""
    params, table, ys, us, inloop = e5_stream_of(streams, case)
    hist = compare_sensor_run(lib, f"e5 {case}", params, table, ys, us)
    flags = np.array([h.sensor_fault for h in hist])
    np.testing.assert_array_equal(flags, inloop.astype(bool))
    assert set(np.flatnonzero(flags.any(axis=0))) <= E5_CASES[case]
    if E5_CASES[case]:
        assert flags.any() and hist[-1].sensor_detection_time >= 60.0 - 1e-9
        ch = int(np.flatnonzero(flags.any(axis=0))[0])
        assert any(h.sensor_bias_hat[ch] != 0.0 for h in hist)
    else:
        assert not flags.any()


@pytest.mark.parametrize("drift_aware", [True, False])
def test_sensor_fdi_beside_an_actuator_fault(lib, streams, drift_aware):
    """The E5 sensor-FTC filter on the E4.2 AFD stream (LOE G5 from 30 s, drift 1 N/sqrt(s)):
    drift-aware, the change test detects the LOE and no sensor is flagged (the bank's
    candidates show the actuator change; the ambiguity rule); without the drift states the
    drift shows as sensor faults and as changes (flags and exclusions amid detections)."""
    params, base, ys, us = stream_of(streams, AFD)
    _, table, *_ = e5_stream_of(streams, "heading_bias")
    hist = compare_sensor_run(lib, f"sensor beside LOE G5 | drift_aware {drift_aware}", params,
                              {**table, "x0": base["x0"], "drift_aware": drift_aware}, ys, us)
    ad = np.array([h.adapting for h in hist])
    rising = np.flatnonzero(ad[1:] & ~ad[:-1]) + 1
    flags = np.array([h.sensor_fault for h in hist])
    assert rising.size >= 1 and flags.any() != drift_aware
    if drift_aware:
        assert rising[0] * 0.2 >= ONSET            # the LOE's, not the drift's


#: other sensor FDI settings, on the heading-bias and surge-drift streams
SENSOR_OPTIONS = {
    "own": {"sensor_fdi": {"isolation": "own"}},
    "detect": {"sensor_fdi": {"response": "detect"}},
    "directional_no_drift": {"forgetting": "directional", "drift_aware": False},
    "static_exact": {"derivative": "static", "sensitivity": "exact"},
    "short_windows": {"sensor_fdi": {"window_s": 3.0, "bank_window_s": 6.0, "confirm_s": 0.4,
                                     "confirm_ambiguous_s": 1.0, "recovery_s": 6.0,
                                     "bias_window_s": 4.0, "start_s": 2.0, "stuck_s": 0.6,
                                     "exclusion_scale": 1e6, "alpha": 1e-5,
                                     "gate_alpha": 1e-6}},
}


def sensor_table(base: dict, option: dict) -> dict:
    sub = {**base.get("sensor_fdi", {}), **option.get("sensor_fdi", {})}
    return {**base, **option, "sensor_fdi": sub}


@pytest.mark.parametrize("name", sorted(SENSOR_OPTIONS))
def test_sensor_fdi_options(lib, streams, name):
    params, table, ys, us, _ = e5_stream_of(streams, "heading_bias")
    compare_sensor_run(lib, f"sensor {name}", params,
                       sensor_table(table, SENSOR_OPTIONS[name]), ys, us)


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(SENSOR_OPTIONS))
@pytest.mark.parametrize("case, drift", [("surge_drift", 1.0), ("position_outliers", 0.0),
                                         ("actuator_G5", 1.0)])
def test_sensor_fdi_options_more_streams(lib, streams, name, case, drift):
    params, table, ys, us, _ = e5_stream_of(streams, case, drift)
    compare_sensor_run(lib, f"sensor {name} | {case} drift {drift}", params,
                       sensor_table(table, SENSOR_OPTIONS[name]), ys, us)


def test_the_state_with_sensor_fdi_is_a_plain_copy(lib, streams):
    """The tests' and the bank's state are in the core struct: a copy taken after the
    fault's onset continues with the same bits."""
    params, table, ys, us, _ = e5_stream_of(streams, "x_freeze")
    core, _ = lib.core(lib.config(DualEKFSettings.from_dict(table)), params)
    for k in range(302):
        lib.step(core, ys[k], us[k])
    copy = ctypes.create_string_buffer(lib.core_size)
    ctypes.memmove(copy, core, lib.core_size)
    for k in range(302, 360):
        a, b = lib.step(core, ys[k], us[k]), lib.step(copy, ys[k], us[k])
        for key in ("x_hat", "gamma_hat", "P_diag", "sensor_bias_hat", "change_stat"):
            np.testing.assert_array_equal(a[key], b[key])
        assert a["sensor_fault"] == b["sensor_fault"]
    assert any(a["sensor_fault"])


def test_sensor_fdi_reject_and_hold(lib, streams):
    """A non-finite measurement with sensor FDI: the tests' and the bank's state are held
    with the estimate (the sample after it the same as Python's)."""
    params, table, ys, us, _ = e5_stream_of(streams, "x_freeze")
    bad = {305: 0, 306: 3, 340: 5}

    def inject(k, y, u):
        if k in bad:
            y = np.array(y)
            y[bad[k]] = math.nan
        return y, u
    compare_sensor_run(lib, "sensor reject_and_hold", params, table, ys, us, inject)


def test_report_measured_differences(lib):
    """Prints the largest relative differences measured by the tests above (-s)."""
    for name, worst in sorted(MEASURED.items()):
        top = max(worst, key=worst.get)
        paths = {path: [v for k, v in worst.items() if k.startswith(path)]
                 for path in ("reference", "fast")}
        print(f"{name}: max rel diff {worst[top]:.3g} ({top}); " + ", ".join(
            f"{path} {max(v):.3g}" if v else f"{path} -" for path, v in paths.items()))
