"""The standalone MPCRNN core (src/auvftc/standalone/c/mpcrnn_core.c) against the Python
orchestration of the compiled kernels (auvftc.controllers.mpc.MPCNPL with qp_backend =
"rnn", kernel = "fast" and ``core=False``, driven as the MPCRNN FMU's ControllerSlave
drives it): the unity library mpcrnn_core_lib.c (the core, mpc_build.c, rnn_fast.c)
compiled here with warnings checked, driven through its flat ctypes entry points, on
closed-loop E4.2 streams with the LOE fault G5 (the shipped MPC-RNN variants of
scenarios/e4_2.toml and default.toml in their own loops; the other scalar settings
replayed on those streams). The default fast MPCNPL runs this same core
(controllers/kernel/core.py): it is checked against the numpy reference path (the
oracle) to the network's tolerance.

Agreement: every output (tau_cmd, excitation levels, violation) to 1e-9 relative
(1e-12 absolute near zero), iterations, status and fallback exactly. The C core's median
time per sample is printed (``-s``) and recorded as a property; it is not asserted.
"""

from __future__ import annotations

import ctypes
import dataclasses
import math
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from auvftc.bench.common import scenario_variant
from auvftc.bench.qp import STRESS_DU
from auvftc.controllers import MPCNPL, MPCSettings
from auvftc.controllers.kernel.core import setting_value as python_value
from auvftc.experiments.experiment import (controller_settings, observer_settings,
                                           plant_config_extra)
from auvftc.experiments.scenario import OBSERVER_FMUS, load_scenario
from auvftc.model.faults import apply_faults, loe_faults
from auvftc.model.plant import Plant, PlantConfig
from auvftc.model.vehicle import load_vehicle
from auvftc.observers import make_observer
from auvftc.qp.rnn import RNNSolver

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src" / "auvftc"
#: the unity source: the core and everything it links (test_the_unity_source_...)
SOURCES = [SRC / "standalone" / "c" / "mpcrnn_core_lib.c"]
FLAGS = ["-std=c11", "-O2", "-fPIC", "-shared", "-Wall", "-Wextra", "-fno-math-errno"]
#: the agreement asked for: 1e-9 relative, 1e-12 absolute near zero
REL, ABS = 1e-9, 1e-12
#: samples per stream (the fault G5 starts at k = 50)
STEPS = 320
REAL, INT, BOOL, CHOICE = range(4)


# ---- the library ---------------------------------------------------------------------------

@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc is not available: the standalone MPCRNN core cannot be compiled")
    out = tmp_path_factory.mktemp("mpcrnn") / "libmpcrnn_test.so"
    res = subprocess.run([gcc, *FLAGS, "-o", str(out), *map(str, SOURCES), "-lm"],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "warning" not in res.stderr, res.stderr
    so = ctypes.CDLL(str(out))
    P, D, I, S = ctypes.c_void_p, ctypes.c_double, ctypes.c_int, ctypes.c_size_t
    sig = {"mpcrnn_lib_sizeof": (S, [I]), "mpcrnn_lib_n_fields": (S, []),
           "mpcrnn_lib_field": (ctypes.c_char_p, [I, P, P]),
           "mpcrnn_lib_field_choice": (ctypes.c_char_p, [I, I]),
           "mpcrnn_config_defaults": (None, [P]),
           "mpcrnn_config_preset": (I, [P, ctypes.c_char_p, P]),
           "mpcrnn_config_set_real": (I, [P, ctypes.c_char_p, P, I, P]),
           "mpcrnn_config_set_diag": (I, [P, ctypes.c_char_p, I, D, P]),
           "mpcrnn_config_set_int": (I, [P, ctypes.c_char_p, I, P]),
           "mpcrnn_config_set_choice": (I, [P, ctypes.c_char_p, ctypes.c_char_p, P]),
           "mpcrnn_lib_init": (I, [P, P, P, P]),
           "mpcrnn_lib_sample": (I, [P, D, P, P, P, P]),
           "mpcrnn_lib_run": (I, [P, I, P, P, P, P, P])}
    for name, (res_t, args) in sig.items():
        fn = getattr(so, name)
        fn.restype, fn.argtypes = res_t, args
    return so


def _addr(a: np.ndarray) -> int:
    return a.ctypes.data


def fields(lib) -> dict:
    """The C field table: key -> (type, count, rows, fmu_parameter, list, width, choices)."""
    out = {}
    for i in range(lib.mpcrnn_lib_n_fields()):
        ints = (ctypes.c_int * 7)()
        offs = (ctypes.c_size_t * 2)()
        key = lib.mpcrnn_lib_field(i, ints, offs).decode()
        choices = tuple(lib.mpcrnn_lib_field_choice(i, j).decode() for j in range(ints[6]))
        out[key] = (*ints[:6], choices, offs[0])
    return out


class Err:
    def __init__(self, lib):
        self.buf = ctypes.create_string_buffer(lib.mpcrnn_lib_sizeof(2))

    @property
    def text(self) -> str:
        return self.buf.value.decode()


def vehicle_flat(p) -> np.ndarray:
    return np.concatenate([np.ravel(p.M), np.ravel(p.D_lin), np.ravel(p.D_quad),
                           p.tau_min, p.tau_max, [p.r_max, p.psi_max]]).astype(float)


def c_config(lib, s: MPCSettings):
    """A C mpcrnn_config of the Python settings, set field by field through the table and
    the generic setters (as the FMI layer does)."""
    cfg = ctypes.create_string_buffer(lib.mpcrnn_lib_sizeof(0))
    lib.mpcrnn_config_defaults(cfg)
    err = Err(lib)
    for key, (typ, count, rows, fmu, is_list, width, choices, _) in fields(lib).items():
        value = python_value(s, key)
        if value is None:
            continue
        k = key.encode()
        if typ == REAL:
            arr = np.ascontiguousarray(np.asarray(value, dtype=float).ravel())
            rc = lib.mpcrnn_config_set_real(cfg, k, _addr(arr), arr.size, err.buf)
        elif typ in (INT, BOOL):
            rc = lib.mpcrnn_config_set_int(cfg, k, int(value), err.buf)
        else:
            rc = lib.mpcrnn_config_set_choice(cfg, k, str(value).encode(), err.buf)
        assert rc == 0, (key, err.text)
    return cfg


class CCore:
    def __init__(self, lib, params, settings: MPCSettings):
        self.lib = lib
        self.core = ctypes.create_string_buffer(lib.mpcrnn_lib_sizeof(1))
        self.cfg = c_config(lib, settings)
        self.veh = vehicle_flat(params)
        self.err = Err(lib)
        rc = lib.mpcrnn_lib_init(self.core, self.cfg, _addr(self.veh), self.err.buf)
        assert rc == 0, self.err.text

    def run(self, times: np.ndarray, ins: np.ndarray):
        n = len(times)
        outs, secs = np.zeros((n, 10)), np.zeros(n)
        t = np.ascontiguousarray(times, dtype=float)
        x = np.ascontiguousarray(ins, dtype=float)
        rc = self.lib.mpcrnn_lib_run(self.core, n, _addr(t), _addr(x), _addr(outs),
                                      _addr(secs), self.err.buf)
        assert rc == 0, (rc, self.err.text)
        return outs, secs

    def sample(self, t: float, row: np.ndarray):
        out = np.zeros(10)
        status = ctypes.create_string_buffer(64)
        row = np.ascontiguousarray(row, dtype=float)
        rc = self.lib.mpcrnn_lib_sample(self.core, t, _addr(row), _addr(out), status,
                                         self.err.buf)
        return rc, out, status.value.decode()


# ---- the Python side: closed-loop streams and replays ------------------------------------------

def _inputs_row(est) -> np.ndarray:
    """The controller FMU's inputs from an observer output (ControllerSlave.sample)."""
    return np.concatenate([est.x_hat, est.gamma_hat, np.asarray(est.d_hat)[:2],
                           est.Pw_diag, [float(bool(est.adapting))]])


def _step(ctrl, t, row):
    out = ctrl.step(row[:6], row[6:9], t, d_hat=(row[9], row[10], 0.0),
                    Pw_diag=row[11:14], adapting=bool(row[14]))
    lev = ctrl.excitation_level
    status = 2 if out.fallback else (0 if out.status == "solved" else 1)
    return np.array([*out.tau_cmd, *lev, out.violation, out.iterations, status,
                     float(out.fallback), 0.0]), out.status


def closed_loop(scenario: str, variant: str, case: str = "G5", drift: float = 0.0,
                steps: int = STEPS, t0: float = 0.0):
    """The scenario's MPCRNN variant in process (plant with noise, observer, LOE faults,
    the Gauss-Seidel data flow of the master; as auvftc.bench.qp.record_stream, with the
    drift and the gate inputs passed on as ControllerSlave does); returns the controller
    (fresh copy of its settings), the sample times, the inputs and the Python outputs."""
    scn = load_scenario(scenario)
    v = scenario_variant(scn, variant, "MPCRNN", "DualEKF")
    plant_p, model_p = load_vehicle(scn.plant_model), load_vehicle(scn.model)
    cfg = {"x0": list(scn.x0), "seed": scn.seed, "drift_sigma": drift,
           "drift_bound": scn.drift_bound, **plant_config_extra(dict(scn.plant))}
    plant = Plant(plant_p, PlantConfig.from_dict(cfg))
    faults = loe_faults(scn.cases[case], onset=scn.onset, ramp=scn.ramp)
    obs = make_observer(OBSERVER_FMUS[v.observer], model_p, observer_settings(scn, v))
    settings = MPCSettings.from_dict(controller_settings(scn, v))
    ctrl = MPCNPL(model_p, settings, core=False)
    assert ctrl.kernel == "fast" and ctrl._core is None, ctrl.kernel_note
    u = np.array(settings.u0, dtype=float)
    times, ins, outs, texts = [], [], [], []
    for k in range(steps):
        t = t0 + k * scn.Ts
        est = obs.step(plant.y, u)
        row = _inputs_row(est)
        out, text = _step(ctrl, t, row)
        times.append(t)
        ins.append(row)
        outs.append(out)
        texts.append(text)
        u = out[:3].copy()
        plant.step(apply_faults(u, k * scn.Ts, faults, plant_p.tau_min, plant_p.tau_max),
                   scn.Ts)
    return model_p, settings, np.array(times), np.array(ins), np.array(outs), texts


def replay(params, settings: MPCSettings, times, ins):
    """The recorded inputs through a fresh Python controller of other settings (the
    Python orchestration of the compiled kernels, not the core)."""
    ctrl = MPCNPL(params, settings, core=False)
    assert ctrl.kernel == "fast" and ctrl._core is None, ctrl.kernel_note
    rows = [_step(ctrl, t, row) for t, row in zip(times, ins)]
    return np.array([r[0] for r in rows]), [r[1] for r in rows]


def compare(py: np.ndarray, c: np.ndarray, what: str) -> float:
    """Assert the agreement; returns the largest relative difference of the real outputs
    (tau_cmd, levels, violation; relative to max(|python|, 1e-3): 1e-12 absolute below)."""
    reals = [0, 1, 2, 3, 4, 5]
    diff = np.abs(c[:, reals] - py[:, reals])
    rel = diff / np.maximum(np.abs(py[:, reals]), ABS / REL)
    worst = float(rel.max())
    k, j = np.unravel_index(int(rel.argmax()), rel.shape)
    assert worst <= REL, f"{what}: sample {k}, output {j}: C {c[k, j]!r}, Python {py[k, j]!r}"
    for j, name in ((6, "qp_iterations"), (7, "status"), (8, "fallback")):
        bad = np.flatnonzero(c[:, j] != py[:, j])
        assert bad.size == 0, (f"{what}: {name} differs at samples {bad[:10].tolist()}: "
                               f"C {c[bad[:5], j].tolist()}, Python {py[bad[:5], j].tolist()}")
    return worst


# ---- streams (module-scoped: each closed loop runs once) -----------------------------------------

@pytest.fixture(scope="module")
def e4_2():
    """E4.2, "AFT MPC-RNN + dual EKF" (also default.toml's): G5, no drift."""
    return closed_loop("e4_2", "AFT MPC-RNN + dual EKF")


@pytest.fixture(scope="module")
def e4_2_afd():
    """E4.2, "AFT MPC-RNN + active fault diagnosis": drift feedforward, DMC offset and the
    gated excitation, G5 with the drift sigma = 1 N/sqrt(s)."""
    return closed_loop("e4_2", "AFT MPC-RNN + active fault diagnosis", drift=1.0)


RESULTS: dict[str, float] = {}


def _check_stream(lib, stream, what, record_property=None):
    params, settings, times, ins, py, texts = stream
    c, secs = CCore(lib, params, settings).run(times, ins)
    worst = compare(py, c, what)
    RESULTS[what] = worst
    med = float(np.median(secs))
    print(f"\n{what}: {len(times)} samples, largest relative difference {worst:.3g}, "
          f"C median {med * 1e6:.1f} us/sample, fallbacks {int(py[:, 8].sum())}, "
          f"statuses {sorted(set(texts))}")
    if record_property is not None:
        record_property(f"{what}_median_us", med * 1e6)
        record_property(f"{what}_max_rel", worst)
    return c, secs


# ---- the shipped variants in their own closed loops -------------------------------------------

def test_e4_2_aft_mpc_rnn_closed_loop(lib, e4_2, record_property):
    c, secs = _check_stream(lib, e4_2, "e4_2 AFT MPC-RNN", record_property)
    assert len(secs) >= 300


def test_e4_2_drift_feedforward_dmc_closed_loop(lib, record_property):
    stream = closed_loop("e4_2", "AFT MPC-RNN + drift-aware dual EKF (feedforward + DMC)",
                         drift=1.0)
    assert stream[1].drift_feedforward and stream[1].dmc_offset
    _check_stream(lib, stream, "e4_2 drift feedforward + DMC", record_property)


def test_e4_2_active_fault_diagnosis_closed_loop(lib, e4_2_afd, record_property):
    params, settings, times, ins, py, texts = e4_2_afd
    assert settings.excitation.enabled
    assert py[:, 3].max() > 0 and py[:, 4].max() > 0, "the excitation never switched on"
    _check_stream(lib, e4_2_afd, "e4_2 active fault diagnosis", record_property)


def test_default_scenario_ekf_variant_closed_loop(lib, record_property):
    stream = closed_loop("default", "MPC-RNN + EKF (no FTC)")
    _check_stream(lib, stream, "default MPC-RNN + EKF", record_property)


def test_off_grid_sample_times_closed_loop(lib):
    """startTime = 0.05 s: t_k = t0 + k Ts is off the grid k Ts (the full preview path)."""
    stream = closed_loop("e4_2", "AFT MPC-RNN + dual EKF", steps=300, t0=0.05)
    _check_stream(lib, stream, "e4_2 off-grid t_k")


# ---- the other scalar settings, replayed on the recorded streams ---------------------------------

REPLAYS = {
    "output_constraints": ("e4_2", {"output_constraints": True}),
    "du limits (stress)": ("e4_2", {"du_min": [-v for v in STRESS_DU], "du_max": list(STRESS_DU)}),
    "du_max only": ("e4_2", {"du_max": [5.0, math.inf, 1.0]}),
    "max_iter accepted": ("e4_2", {"du_min": [-v for v in STRESS_DU], "du_max": list(STRESS_DU),
                                   "accept_unconverged": True,
                                   "qp_settings": {"max_iter": 3, "polish": False}}),
    "max_iter fallback": ("e4_2", {"du_min": [-v for v in STRESS_DU], "du_max": list(STRESS_DU),
                                   "qp_settings": {"max_iter": 3, "polish": False}}),
    "no wrap_heading": ("e4_2", {"wrap_heading": False}),
    "model_substeps 3, Ts 0.25": ("e4_2", {"model_substeps": 3, "Ts": 0.25}),
    "horizons, weights, u0": ("e4_2", {"N": 12, "Nu": 3, "Q": [1e4, 2e4, 3e4, 10.0, 0.0, 5.0],
                                      "R": [2.0, 0.5, 4.0], "u0": [0.0, -3.0, 1.0]}),
    "E3.1 setpoint": ("e4_2", {"preset": "E3.1"}),
    "full Q (settings text)": ("e4_2", {"Q": (np.diag([5e4, 4e4, 3e4, 10.0, 10.0, 10.0])
                                              + 50.0 * np.ones((6, 6))).tolist()}),
    "waypoints with a heading jump": ("e4_2", {"reference": {
        "kind": "waypoints", "times": [0.0, 20.0, 20.1, 50.0],
        "points": [[1.0, 2.0, 0.5], [2.0, 2.5, 3.0], [2.1, 2.5, -3.0], [3.0, 3.0, -2.0]]}}),
    "output constraints binding (heading step)": ("e4_2", {
        "output_constraints": True,
        "reference": {"kind": "setpoint", "point": [1.5, 2.5, 2.2]}}),
    # mpc_build's EXPM_LARGE_NORM (||[A B] Ts||_1 > 64): Python's reference build_problem
    # with scipy's expm; replayed on the stream's poses at rest (a linearisation with
    # growing modes over 40 s makes H numerically indefinite, in both implementations)
    "large-norm linearisation (Ts 40 s)": ("e4_2", {
        "Ts": 40.0, "N": 3, "Nu": 2, "model_substeps": 40,
        "excitation": {"psi_omegas": [0.01], "xy_omegas": [0.01], "psi_phases": [],
                       "xy_phases": []}}),
    "qp settings (tol, check_every, lam, no shortcut)": (
        "e4_2", {"output_constraints": True,
                 "qp_settings": {"tol": 1e-7, "check_every": 3, "lam": 50.0, "shortcut": False}}),
    "dmc offset alone": ("e4_2", {"dmc_offset": True}),
    # MPC-NPLT / MPC-NPLPT (docs/spec.md §4, "Linearisation along the trajectory")
    "linearised along the trajectory": ("e4_2", {"linearisation": "trajectory"}),
    "re-linearised, output constraints, dmc offset": ("e4_2", {
        "linearisation": "trajectory_repeated", "output_constraints": True,
        "dmc_offset": True}),
    "re-linearised, drift feedforward, 2 substeps, tol 0": ("afd", {
        "linearisation": "trajectory_repeated", "model_substeps": 2,
        "linearisation_tol": 0.0, "max_linearisations": 4}),
    # H numerically indefinite (Cholesky fails in the network): fallback:qp_invalid
    "rank-one Q, tiny R (qp_invalid)": ("e4_2", {"N": 1, "Nu": 1, "Q": [1.0, 0, 0, 0, 0, 0],
                                                "R": 1e-300}),
    "excitation off the grid (Ts 0.25)": ("afd", {"Ts": 0.25}),
    "excitation per_channel, fixed, no ramp": ("afd", {"excitation": {
        "enabled": True, "gating": "per_channel", "xy_scale": "fixed", "ramp_s": 0.0,
        "psi_phases": [0.1, 0.2]}}),
    "excitation defaults, drift feedforward only": ("afd", {"dmc_offset": False,
                                                            "excitation": {"enabled": True}}),
}


@pytest.mark.parametrize("name", sorted(REPLAYS))
def test_replayed_settings(lib, e4_2, e4_2_afd, name):
    base, overrides = REPLAYS[name]
    params, settings, times, ins, _, _ = e4_2 if base == "e4_2" else e4_2_afd
    if name.startswith("large-norm"):
        times, ins = times[:100], ins[:100].copy()
        ins[:, 3:6] = 0.0
    table = {**settings.to_dict(), **overrides}
    if "preset" in overrides:
        table = {"Ts": settings.Ts, **overrides}
    if "excitation" in overrides:
        table["excitation"] = {**settings.excitation.to_dict(), **overrides["excitation"]}
    s = MPCSettings.from_dict(table)
    py, texts = replay(params, s, times, ins)
    c, _ = CCore(lib, params, s).run(times, ins)
    worst = compare(py, c, name)
    RESULTS[name] = worst
    print(f"\n{name}: largest relative difference {worst:.3g}, statuses "
          f"{ {t: texts.count(t) for t in sorted(set(texts))} }")


@pytest.mark.parametrize("preset", ["E3.1", "E4"])
def test_thesis_text_vehicle(lib, e4_2, preset):
    """The other bundled model (non-diagonal M: M^-1 as numpy's inv; with the Chapter 4
    tuning its held-input prediction overflows, SPEC §1: prediction_nonfinite fallbacks)."""
    _, settings, times, ins, _, _ = e4_2
    params = load_vehicle("thesis_text")
    s = MPCSettings.from_dict({"Ts": settings.Ts, "preset": preset})
    py, texts = replay(params, s, times, ins)
    c, _ = CCore(lib, params, s).run(times, ins)
    RESULTS[f"thesis_text {preset}"] = compare(py, c, f"thesis_text {preset}")
    print(f"\nthesis_text {preset}: largest relative difference "
          f"{RESULTS[f'thesis_text {preset}']:.3g}, statuses "
          f"{ {t: texts.count(t) for t in sorted(set(texts))} }")


def test_fallbacks_on_extreme_inputs(lib, e4_2):
    """Samples the QP cannot take, injected into the E4.2 stream: a yaw rate the output
    constraints cannot bring within r_max in one sample (qp_infeasible) and a surge speed
    whose held-input prediction overflows (prediction_nonfinite); each fallback drops the
    warm start and the DMC memory, in both implementations alike."""
    params, settings, times, ins, _, _ = e4_2
    ins = ins.copy()
    ins[100:103, 5] = 3.0
    ins[200:202, 3] = 500.0
    s = MPCSettings.from_dict({**settings.to_dict(), "output_constraints": True,
                               "dmc_offset": True})
    py, texts = replay(params, s, times, ins)
    assert {"fallback:qp_infeasible", "fallback:prediction_nonfinite"} <= set(texts), \
        sorted(set(texts))
    c, _ = CCore(lib, params, s).run(times, ins)
    RESULTS["extreme inputs"] = compare(py, c, "extreme inputs")


def test_the_replays_reach_the_paths_they_are_for(lib, e4_2):
    """The max_iter replays do hit the iteration cap; the constrained ones bind."""
    params, settings, times, ins, _, _ = e4_2
    for name, status in (("max_iter accepted", "max_iter"),
                         ("max_iter fallback", "fallback:qp_max_iter"),
                         ("rank-one Q, tiny R (qp_invalid)", "fallback:qp_invalid")):
        s = MPCSettings.from_dict({**settings.to_dict(), **REPLAYS[name][1]})
        _, texts = replay(params, s, times, ins)
        assert status in texts, (name, sorted(set(texts)))
    # the large-norm ZOH (mpc_build's EXPM_LARGE_NORM, Python's reference build_problem)
    import auvftc.controllers.mpc as mpc_mod
    s = MPCSettings.from_dict({**settings.to_dict(),
                               **REPLAYS["large-norm linearisation (Ts 40 s)"][1]})
    ctrl = MPCNPL(params, s, core=False)
    calls = []
    orig = mpc_mod.MPCNPL.build_problem
    ctrl.build_problem = lambda *a, **k: calls.append(1) or orig(ctrl, *a, **k)
    for t, row in zip(times[:5], ins[:5]):
        row = row.copy()
        row[3:6] = 0.0
        _step(ctrl, t, row)
    assert calls, "the large-norm path was not taken"


# ---- state, errors, refusals --------------------------------------------------------------------

def test_core_state_is_a_plain_copy(lib, e4_2):
    """fmi2GetFMUstate / SetFMUstate as a copy of the struct: a restored copy continues
    exactly as the original did."""
    params, settings, times, ins, _, _ = e4_2
    core = CCore(lib, params, settings)
    core.run(times[:120], ins[:120])
    saved = core.core.raw
    a, _ = core.run(times[120:200], ins[120:200])
    ctypes.memmove(core.core, saved, len(saved))
    b, _ = core.run(times[120:200], ins[120:200])
    assert np.array_equal(a[:, :9], b[:, :9])


@pytest.mark.parametrize("index, name", [(2, "x_hat.psi"), (7, "gamma_hat[2]"),
                                         (10, "d_hat.y"), (13, "Pw_diag[3]")])
def test_a_bad_input_is_an_error_naming_it_and_changes_nothing(lib, e4_2, index, name):
    params, settings, times, ins, _, _ = e4_2
    core = CCore(lib, params, settings)
    core.run(times[:60], ins[:60])
    before = core.core.raw
    row = ins[60].copy()
    row[index] = -1.0 if name.startswith("Pw_diag") else math.nan
    rc, _, _ = core.sample(times[60], row)
    assert rc != 0 and f"'{name}'" in core.err.text, core.err.text
    assert core.core.raw == before


def _init_message(lib, settings_edit) -> str:
    """init's message for a C config edited by settings_edit(cfg, err) (empty: accepted)."""
    params = load_vehicle("thesis_code")
    cfg = ctypes.create_string_buffer(lib.mpcrnn_lib_sizeof(0))
    lib.mpcrnn_config_defaults(cfg)
    err = Err(lib)
    settings_edit(cfg, err)
    core = ctypes.create_string_buffer(lib.mpcrnn_lib_sizeof(1))
    veh = vehicle_flat(params)
    rc = lib.mpcrnn_lib_init(core, cfg, _addr(veh), err.buf)
    return err.text if rc else ""


def _set(lib, key, value):
    def edit(cfg, err):
        k = key.encode()
        if isinstance(value, str):
            assert lib.mpcrnn_config_set_choice(cfg, k, value.encode(), err.buf) == 0, err.text
        elif isinstance(value, (bool, int)):
            assert lib.mpcrnn_config_set_int(cfg, k, int(value), err.buf) == 0, err.text
        else:
            arr = np.ascontiguousarray(np.atleast_1d(np.asarray(value, dtype=float)))
            assert lib.mpcrnn_config_set_real(cfg, k, _addr(arr), arr.size, err.buf) == 0, \
                err.text
    return edit


@pytest.mark.parametrize("key, value, named", [
    ("qp_settings.rho", 0.2, "'qp_settings.rho'"),     # an osqp key with qp_backend "rnn"
    ("N", 101, "'N'"),
    ("N", 0, "'N'"),
    ("Nu", 21, "'Nu'"),
    ("Ts", 0.0, "'Ts'"),
    ("model_substeps", 1001, "'model_substeps'"),
    ("R", [1.0, 0.0, 1.0], "'R[1]'..'R[3]'"),
    ("Q", [1.0, 1.0, -1.0, 1.0, 1.0, 1.0], "'Q[1]'..'Q[6]'"),
    ("u0", [500.0, 0.0, 0.0], "'u0[1]'"),
    ("du_min", [0.0, 1.0, 0.0], "'du_min[2]'"),
    ("du_max", [0.0, 0.0, -math.inf], "'du_max[3]'"),
    ("excitation.sd_on", 0.001, "'excitation.sd_on'"),
    ("excitation.psi_omegas", [0.9, 20.0], "'excitation.psi_omegas[1]'"),
    ("excitation.xy_scale_min", 1.5, "'excitation.xy_scale_min'"),
    ("qp_settings.step", 2.0, "'qp_settings.step'"),
    ("qp_settings.max_iter", 0, "'qp_settings.max_iter'"),
])
def test_init_refuses_naming_the_variable(lib, key, value, named):
    msg = _init_message(lib, _set(lib, key, value))
    assert named in msg, msg


@pytest.mark.parametrize("key", ["kernel", "qp_settings.kernel"])
def test_the_reference_kernel_runs_the_compiled_path(lib, key):
    """kernel = "reference" names the Python FMU's numpy oracle; the standalone FMU has one
    compiled path and takes the setting instead of refusing it."""
    assert _init_message(lib, _set(lib, key, "reference")) == ""


def test_init_refuses_waypoints_that_are_not_increasing(lib):
    def edit(cfg, err):
        _set(lib, "reference.kind", "waypoints")(cfg, err)
        _set(lib, "reference.times", [0.0, 1.0, 1.0])(cfg, err)
        _set(lib, "reference.points", [0.0] * 9)(cfg, err)
    assert "'reference.waypoints'" in _init_message(lib, edit)

    def rows(cfg, err):     # 3 times, 2 points
        _set(lib, "reference.kind", "waypoints")(cfg, err)
        _set(lib, "reference.times", [0.0, 1.0, 2.0])(cfg, err)
        _set(lib, "reference.points", [0.0] * 6)(cfg, err)
    assert "'reference.waypoints'" in _init_message(lib, rows)


def test_field_table_covers_the_settings(lib):
    """One field per MPCSettings key (nested tables by their keys); the FMU parameters
    flagged as the binder registers them; the choices as Python allows them."""
    table = fields(lib)
    s = MPCSettings()
    top = {k.split(".")[0] for k in table}
    assert top == set(MPCSettings.field_names())
    for name in s.excitation.field_names():
        assert f"excitation.{name}" in table
    for name in RNNSolver.DEFAULTS:
        assert f"qp_settings.{name}" in table
    for key in ("kind", "point", "amplitude", "omega", "phase", "offset", "times", "points"):
        assert f"reference.{key}" in table
    assert table["qp_backend"][6] == ("rnn", "osqp", "daqp")
    assert table["reference.kind"][6] == ("setpoint", "cosine", "waypoints")
    assert table["kernel"][6] == ("reference", "fast")
    assert table["excitation.gating"][6] == ("max", "per_channel")
    assert table["Q"][1:3] == (36, 6) and table["R"][1:3] == (9, 3)
    fmu = {k for k, v in table.items() if v[3]}
    assert fmu == {"Ts", "N", "Nu", "Q", "R", "u0", "wrap_heading", "model_substeps",
                   "du_min", "du_max", "output_constraints", "dmc_offset",
                   "drift_feedforward", "qp_backend", "accept_unconverged", "kernel",
                   "linearisation", "max_linearisations", "linearisation_tol"}
    # the setters follow the table: a diagonal entry, a preset
    cfg = ctypes.create_string_buffer(lib.mpcrnn_lib_sizeof(0))
    err = Err(lib)
    lib.mpcrnn_config_defaults(cfg)
    assert lib.mpcrnn_config_set_diag(cfg, b"Q", 2, 7.0, err.buf) == 0
    off = table["Q"][7]
    q = np.frombuffer(cfg.raw[off:off + 36 * 8], dtype=float).reshape(6, 6)
    assert q[2, 2] == 7.0 and q[1, 1] == 5e4
    assert lib.mpcrnn_config_preset(cfg, b"E3.1", err.buf) == 0
    assert lib.mpcrnn_config_preset(cfg, b"E5", err.buf) != 0 and "'preset'" in err.text


# ---- the Python controller's fast path is this core ------------------------------------------

def test_the_unity_source_includes_every_file_the_core_links():
    """mpcrnn_core_lib.c compiles every file the standalone MPCRNN unit links (besides its
    FMI adapter) and the layer's auvftc_core.c (the library fixture compiles it with
    warnings checked)."""
    from auvftc import clib
    from auvftc.standalone.build import STANDALONE_UNITS
    included = {path for _, path in clib.includes(SOURCES[0]) if path.suffix == ".c"}
    linked = {(SRC / f).resolve() for f in STANDALONE_UNITS["MPCRNN"].files
              if f.endswith(".c")} | {(SRC / "standalone" / "c" / "auvftc_core.c").resolve()}
    assert linked <= included, sorted(map(str, linked - included))


def _oracle(params, settings):
    qps = dict(settings.qp_settings)
    return MPCNPL(params, dataclasses.replace(settings, kernel="reference",
                                              qp_settings={**qps, "tol": 1e-13}))


@pytest.mark.parametrize("which", ["e4_2", "afd"])
def test_fast_controller_runs_the_core_and_follows_the_reference(lib, e4_2, e4_2_afd, which):
    """The default MPCNPL (kernel = "fast", qp_backend = "rnn") runs the C core: its
    outputs equal the core driven directly bit for bit, and follow the numpy reference
    path (network run to 1e-13: the oracle) to 1e-9 in tau_cmd and in the plan du, with
    the same statuses, on the recorded E4.2 streams (the excitation, DMC and drift
    feedforward in "afd")."""
    params, settings, times, ins, _, _ = e4_2 if which == "e4_2" else e4_2_afd
    fast, oracle = MPCNPL(params, settings), _oracle(params, settings)
    assert fast.kernel == "fast" and "mpcrnn_core_lib" in fast.kernel_note, fast.kernel_note
    assert oracle.kernel == "reference"
    py, worst_du, worst_u = [], 0.0, 0.0
    for t, row in zip(times, ins):
        a, _ = _step(fast, t, row)
        b, _ = _step(oracle, t, row)
        py.append(a)
        assert a[7] == b[7] and a[8] == b[8], (t, a, b)
        worst_u = max(worst_u, float(np.max(np.abs(a[:5] - b[:5]))))
        if "du" in fast.last_info:
            worst_du = max(worst_du, float(np.max(np.abs(fast.last_info["du"]
                                                         - oracle.last_info["du"]))))
        prob = fast.last_info["problem"]
        assert prob.H.shape == (fast._nd, fast._nd) and prob.y0.shape == (fast.N, 6)
    c, _ = CCore(lib, params, settings).run(times, ins)
    assert np.array_equal(np.array(py)[:, :9], c[:, :9])
    assert worst_du <= 1e-9 and worst_u <= 1e-9, (worst_du, worst_u)
    print(f"\n{which}: fast (core) vs reference oracle: max |du| {worst_du:.2g}, "
          f"max |tau_cmd, levels| {worst_u:.2g}")


def test_fast_controller_reports_the_cores_qp_data(e4_2):
    """last_info of the core-backed controller: the QP the core solved equals the Python
    orchestration's (problem, du, iterations, residual), sample by sample."""
    params, settings, times, ins, _, _ = e4_2
    fast, py = MPCNPL(params, settings), MPCNPL(params, settings, core=False)
    for t, row in zip(times[:120], ins[:120]):
        _step(fast, t, row)
        _step(py, t, row)
        a, b = fast.last_info, py.last_info
        for key in ("qp_status", "qp_iterations"):
            assert a[key] == b[key], key
        assert a["qp_residual"] == pytest.approx(b["qp_residual"], rel=1e-6, abs=1e-15)
        np.testing.assert_allclose(a["du"], b["du"], rtol=0, atol=1e-12)
        for key in ("y0", "r_bar", "G", "Ad", "Bd", "H", "f", "E", "lower", "upper"):
            np.testing.assert_allclose(getattr(a["problem"], key), getattr(b["problem"], key),
                                       rtol=1e-12, atol=1e-12, err_msg=key)


def test_fast_controller_falls_back_to_python_where_the_core_refuses():
    """Settings the core refuses run the Python orchestration, and kernel_note says why;
    "osqp"/"daqp" and the reference network stay Python (the independent references)."""
    p = load_vehicle("thesis_code")
    cases = {"N": ({"N": 101, "Nu": 5}, "'N'"),
             "osqp": ({"qp_backend": "osqp"}, "qp_backend"),
             "daqp": ({"qp_backend": "daqp"}, "qp_backend"),
             "reference network": ({"qp_settings": {"kernel": "reference"}}, "numpy network")}
    x = np.array([0.0, 0.0, math.pi / 15, 0.0, 0.0, 0.0])
    for name, (over, needle) in cases.items():
        ctrl = MPCNPL(p, MPCSettings.preset("E4", **over))
        assert ctrl.kernel == "fast" and ctrl._core is None, name
        assert "Python orchestration" in ctrl.kernel_note and needle in ctrl.kernel_note, \
            (name, ctrl.kernel_note)
        assert not ctrl.step(x, np.ones(3), 0.0).fallback


def test_core_backed_controller_state_pickles_and_resets(e4_2):
    """Through the FMU state's own (safe) pickler: the core is its struct's bytes; a
    restored copy continues bit for bit; reset(u0) starts the core at u0."""
    import io
    from auvftc.fmi.state import _StatePickler, _StateUnpickler
    params, settings, times, ins, _, _ = e4_2
    ctrl = MPCNPL(params, settings)
    for t, row in zip(times[:100], ins[:100]):
        _step(ctrl, t, row)
    buf = io.BytesIO()
    _StatePickler(buf, None).dump(ctrl)
    copy = _StateUnpickler(io.BytesIO(buf.getvalue()), None).load()
    a = np.array([_step(ctrl, t, row)[0] for t, row in zip(times[100:160], ins[100:160])])
    b = np.array([_step(copy, t, row)[0] for t, row in zip(times[100:160], ins[100:160])])
    assert np.array_equal(a, b)
    u0 = np.array([1.0, -2.0, 0.5])
    fresh = MPCNPL(params, settings, core=False)
    ctrl.reset(u0)
    fresh.reset(u0)
    assert ctrl.excitation_level.tolist() == [0.0, 0.0]
    a = np.array([_step(ctrl, t, row)[0] for t, row in zip(times[:40], ins[:40])])
    b = np.array([_step(fresh, t, row)[0] for t, row in zip(times[:40], ins[:40])])
    np.testing.assert_allclose(a[:, :6], b[:, :6], rtol=1e-9, atol=1e-12)
