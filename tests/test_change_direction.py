"""The change test's direction (docs/observers.md, "Change-triggered forgetting";
docs/sensor_faults.md §3): the one-sided statistic of a loss of effectiveness,
``T_loss = max_{delta <= 0} (2 delta' Z - delta' V delta)`` (sensor_fdi.loss_statistic),
its chi-bar-square threshold, ``change_direction = "loss"`` in the dual EKF on both of its
paths (the numpy reference and the compiled core) and in the standalone DualEKF FMU.

The observer stream is tests/test_fast_observer_plant.py's: the in-process E4.2 loop
(AFT MPC-RNN + dual EKF, G5) with the onset moved to t = 60 s, replayed on both paths."""

from __future__ import annotations

import dataclasses
import math
import tomllib

import numpy as np
import pytest
from scipy.optimize import minimize
from scipy.stats import chi2

from auvftc.errors import ConfigError, InputError
from auvftc.observers import DualEKF, DualEKFSettings
from auvftc.observers.sensor_fdi import (LOSS_FACES, chi_bar_square_threshold,
                                         loss_statistic, score_statistic)

#: the accuracy the fast path must meet against the reference (test_fast_observer_plant)
OBSERVER_TOL = 1e-9
STEPS = 1000
ONSET = 60.0
STATE_KEYS = ("x", "P", "gamma", "P_gamma", "dx_dgamma", "dP_dgamma", "change_Z",
              "change_V", "change_stat")


# ---- the statistic --------------------------------------------------------------------

def brute_force(Z: np.ndarray, V: np.ndarray) -> tuple[float, np.ndarray]:
    """max over delta <= 0 of 2 delta' Z - delta' V delta by L-BFGS-B from several
    starts (a concave quadratic: every local maximum is global)."""
    def neg(d):
        return -(2.0 * d @ Z - d @ V @ d), -(2.0 * Z - 2.0 * V @ d)
    best, arg = 0.0, np.zeros(3)
    for x0 in (np.zeros(3), -np.ones(3), np.array([-1.0, 0.0, 0.0]),
               np.array([0.0, -1.0, -1.0]), -10.0 * np.ones(3)):
        r = minimize(neg, x0, jac=True, method="L-BFGS-B", bounds=[(None, 0.0)] * 3,
                     options={"ftol": 1e-15, "gtol": 1e-12, "maxiter": 10000})
        if -r.fun > best:
            best, arg = -r.fun, r.x
    return best, arg


def random_case(rng, rank: int) -> tuple[np.ndarray, np.ndarray]:
    """V = C' W C of rank ``rank`` (a window sum of the scores' information, mixed
    scales) and Z = C' W e in its range (as the window sums of the filter are)."""
    C = rng.standard_normal((6, rank)) @ rng.standard_normal((rank, 3))
    C *= rng.uniform(0.2, 5.0, size=3)
    W = np.diag(rng.uniform(0.5, 2.0, size=6))
    e = rng.standard_normal(6) * rng.uniform(0.5, 3.0)
    return C.T @ W @ e, C.T @ W @ C


@pytest.mark.parametrize("rank", [3, 2, 1])
def test_loss_statistic_is_the_maximum_over_losses(rank):
    """On 60 random (Z, V) with V of full rank and singular (Z in V's range): equal to the
    numerical maximisation to 1e-6 relative, 0 <= T_loss <= T, and the cases cover
    maxima on every kind of face (delta = 0; with full rank also the interior and the
    faces between)."""
    rng = np.random.default_rng(20 + rank)
    zero = interior = face = 0
    for _ in range(60):
        Z, V = random_case(rng, rank)
        T_loss, T = loss_statistic(Z, V), score_statistic(Z, V)
        want, arg = brute_force(Z, V)
        assert T_loss == pytest.approx(want, rel=1e-6, abs=1e-9), (Z, V, arg)
        assert 0.0 <= T_loss <= T * (1 + 1e-12)
        active = np.sum(arg < -1e-6 * max(1.0, np.abs(arg).max()))
        zero += T_loss == 0.0
        interior += active == 3 and T_loss == pytest.approx(T, rel=1e-9)
        face += 0 < active < 3
    assert zero >= 3, zero
    if rank == 3:       # (a singular V's maximiser is not unique: no face to count)
        assert interior >= 3 and face >= 10, (zero, interior, face)


def test_a_loss_in_every_direction_gives_the_two_sided_statistic():
    """Z = -V d with d > 0: the unconstrained maximiser V^-1 Z = -d is a loss, so T_loss
    equals Z' V^-1 Z = d' V d (score_statistic), to rounding."""
    rng = np.random.default_rng(5)
    for _ in range(50):
        A = rng.standard_normal((3, 3))
        V = A @ A.T + 0.1 * np.eye(3)
        d = rng.uniform(0.01, 2.0, size=3)
        Z = -V @ d
        assert loss_statistic(Z, V) == pytest.approx(score_statistic(Z, V), rel=1e-12)
        assert loss_statistic(Z, V) == pytest.approx(d @ V @ d, rel=1e-9)


def test_a_gain_of_effectiveness_is_no_loss():
    """Z >= 0 ("more effective than estimated", the E5 closed-loop bias): T_loss = 0 for
    any PSD V (2 delta' Z <= 0 and -delta' V delta <= 0 on delta <= 0), however large T
    is; with V diagonal each component counts on its own: T_loss = sum over Z_i < 0 of
    Z_i^2 / V_ii."""
    rng = np.random.default_rng(6)
    for _ in range(50):
        A = rng.standard_normal((3, 3))
        V = A @ A.T
        Z = rng.uniform(0.0, 10.0, size=3)
        assert loss_statistic(Z, V) == 0.0
        Vd = np.diag(rng.uniform(0.1, 3.0, size=3))
        assert loss_statistic(Z, Vd) == 0.0 and score_statistic(Z, Vd) > 0.0
        Zs = rng.standard_normal(3) * 3.0
        want = float(np.sum(np.minimum(Zs, 0.0) ** 2 / np.diag(Vd)))
        assert loss_statistic(Zs, Vd) == pytest.approx(want, rel=1e-12)


def test_directions_without_information_add_nothing():
    """The pseudo-inverse of score_statistic (eigenvalues below 1e-10 of the largest
    dropped): V = 0 gives 0; an actuator without information (a zero row / column)
    contributes no direction, whatever its Z; the faces are the orthant's seven."""
    assert loss_statistic(np.array([-5.0, -1.0, 2.0]), np.zeros((3, 3))) == 0.0
    V = np.diag([2.0, 0.0, 0.5])
    assert loss_statistic(np.array([-2.0, -7.0, -1.0]), V) == pytest.approx(2.0 + 2.0)
    assert loss_statistic(np.array([-2.0, 7.0, 1.0]), V) == pytest.approx(2.0)
    assert sorted(LOSS_FACES, key=lambda f: (len(f), f)) == list(LOSS_FACES)
    assert len(set(LOSS_FACES)) == 7 and all(set(f) <= {0, 1, 2} for f in LOSS_FACES)


# ---- the threshold --------------------------------------------------------------------

def test_the_default_threshold_is_the_chi_bar_square_quantile():
    """19.60 is the chi-bar-square(3) quantile of tail 5e-5 with the orthant weights of
    V = I (binomial(3, k) / 8); at 21.11's chi2(3) tail, 1e-4, it would be 18.19."""
    assert DualEKFSettings().change_loss_threshold == 19.60
    assert chi_bar_square_threshold(5e-5) == pytest.approx(19.60, abs=0.005)
    assert chi_bar_square_threshold(chi2.sf(21.11, 3)) == pytest.approx(18.19, abs=0.005)
    t = chi_bar_square_threshold(1e-3, dof=2)
    assert 0.25 * chi2.sf(t, 2) + 0.5 * chi2.sf(t, 1) == pytest.approx(1e-3, rel=1e-10)
    for bad in (0.0, 1.0 - 0.5 ** 3, 1.5, math.nan):
        with pytest.raises(InputError):
            chi_bar_square_threshold(bad)
    with pytest.raises(InputError):
        chi_bar_square_threshold(0.01, dof=0)


def test_the_threshold_has_its_tail_probability_by_monte_carlo():
    """Z ~ N(0, I), V = I (2e5 seeded draws): P(T_loss = 0) = 1/8 and the tails at the
    thresholds for 0.05 and 1e-3 within 3 sigma of the binomial count (for V = I, T_loss
    is sum_i min(Z_i, 0)^2: checked against loss_statistic on the first 2000 draws)."""
    n = 200_000
    Z = np.random.default_rng(7).standard_normal((n, 3))
    T = np.sum(np.minimum(Z, 0.0) ** 2, axis=1)
    eye = np.eye(3)
    np.testing.assert_allclose([loss_statistic(z, eye) for z in Z[:2000]], T[:2000],
                               rtol=1e-12, atol=0)
    for p, got in ((0.125, np.mean(T == 0.0)),
                   (0.05, np.mean(T > chi_bar_square_threshold(0.05))),
                   (1e-3, np.mean(T > chi_bar_square_threshold(1e-3)))):
        assert abs(got - p) <= 3.0 * math.sqrt(p * (1 - p) / n), (p, got)
    # the two-sided chi2(3) quantile would be far off the one-sided level
    assert np.mean(T > chi2.isf(0.05, 3)) < 0.03


# ---- the settings ---------------------------------------------------------------------

def test_settings_defaults_and_validation():
    st = DualEKFSettings()
    assert st.change_direction == "two_sided" and st.change_loss_threshold == 19.60
    assert DualEKFSettings.from_dict({"change_direction": "loss"}).change_direction == "loss"
    with pytest.raises(ConfigError, match="change_direction"):
        DualEKFSettings.from_dict({"change_direction": "gain"})
    for bad in (0.0, -1.0, math.inf):
        with pytest.raises(ConfigError, match="change_loss_threshold"):
            DualEKFSettings.from_dict({"change_loss_threshold": bad})


# ---- the dual EKF ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def stream():
    """(vehicle, x0, ys (K, 6), us (K, 3)): us[k] = u(k-1), the controller's u0 first
    (tests/test_fast_observer_plant.py's fixture)."""
    from auvftc.bench.common import E42_VARIANT, scenario_variant
    from auvftc.experiments.experiment import RunSpec, initial_input, run_in_process
    from auvftc.experiments.scenario import load_scenario
    from auvftc.model.dynamics import INPUT_NAMES, STATE_NAMES
    from auvftc.model.vehicle import load_vehicle
    scn = load_scenario("e4_2")
    scn = dataclasses.replace(scn, T=STEPS * scn.Ts, onset=ONSET)
    v = scenario_variant(scn, E42_VARIANT, "MPCRNN", "DualEKF")
    spec = RunSpec("G5", scn.cases["G5"], 0.0, v, scn.seed)
    cols = run_in_process(scn, spec)
    ys = np.column_stack([cols[f"plant.y.{n}"] for n in STATE_NAMES])
    tau = np.column_stack([cols[f"controller.tau_cmd.{n}"] for n in INPUT_NAMES])
    us = np.vstack([initial_input(scn, spec), tau[:-1]])
    return load_vehicle(scn.model), scn.x0, ys, us


def rising_edges(adapting) -> np.ndarray:
    a = np.asarray(adapting, dtype=bool)
    return np.nonzero(a[1:] & ~a[:-1])[0] + 1


LOSS = {"forgetting": "change_triggered", "change_direction": "loss"}
#: the configurations with the loss test on both paths (the sensor FDI's bank and
#: ambiguity rule; the drift hypothesis, whose forced detections pass the threshold)
CONFIGS = {
    "change_triggered": LOSS,
    "sensor_fdi": {**LOSS, "drift_aware": True, "sensor_fdi": {"enabled": True}},
    "drift_select": {**LOSS, "drift_aware": True, "drift_select": True},
}


@pytest.mark.parametrize("name", sorted(CONFIGS))
def test_fast_path_equals_the_reference_with_loss(stream, name):
    """Every sample: the filters' states (change_Z, change_V, the published change_stat)
    to 1e-9, the fast phases and detections exactly; change_stat is T_loss of the window
    sums outside fast phases; the G5 loss from 60 s is detected."""
    params, x0, ys, us = stream
    obs = {k: DualEKF(params, DualEKFSettings.from_dict({**CONFIGS[name], "x0": list(x0),
                                                         "kernel": k}))
           for k in ("fast", "reference")}
    fast, ref = obs["fast"], obs["reference"]
    assert fast.kernel == "fast" and ref.kernel == "reference", fast.kernel_note
    worst = dict.fromkeys(STATE_KEYS, 0.0)
    adapting, checked = [], 0
    for k in range(len(ys)):
        a, b = fast.step(ys[k], us[k]), ref.step(ys[k], us[k])
        assert a.status == b.status == "ok", (k, a.status, b.status)
        assert fast.adapting == ref.adapting and fast.fast_end == ref.fast_end, k
        assert a.fault_detected == b.fault_detected, k
        for key in STATE_KEYS:
            d = np.max(np.abs(np.asarray(getattr(fast, key), dtype=float)
                              - np.asarray(getattr(ref, key), dtype=float)))
            worst[key] = max(worst[key], float(d))
        if not ref.adapting and ref.change_stat > 0.0:
            assert ref.change_stat == pytest.approx(
                loss_statistic(ref.change_Z, ref.change_V), rel=1e-12)
            checked += 1
        adapting.append(fast.adapting)
    assert all(d <= OBSERVER_TOL for d in worst.values()), worst
    assert checked > 100
    edges = rising_edges(adapting)
    assert edges.size >= 1 and ONSET <= edges[0] * 0.2 <= ONSET + 15.0, edges * 0.2


def test_loss_detects_the_g5_loss_about_when_the_two_sided_test_does(stream):
    """On the E4.2 G5 stream (reference path): the first detection after onset with
    "loss" within 1 s of the two-sided one, none before onset; the loss statistic never
    exceeds the two-sided one."""
    params, x0, ys, us = stream
    first, stats = {}, {}
    for direction in ("two_sided", "loss"):
        obs = DualEKF(params, DualEKFSettings.from_dict(
            {"forgetting": "change_triggered", "change_direction": direction,
             "x0": list(x0), "kernel": "reference"}))
        ad, st = [], []
        for k in range(len(ys)):
            obs.step(ys[k], us[k])
            ad.append(obs.adapting)
            st.append(obs.change_stat)
        edges = rising_edges(ad) * 0.2
        assert edges.size and edges[0] >= ONSET, edges
        first[direction], stats[direction] = edges[0], np.asarray(st)
    assert abs(first["loss"] - first["two_sided"]) <= 1.0, first
    before = slice(int(ONSET / 0.2))         # the same filter up to the first detection
    assert np.all(stats["loss"][before] <= stats["two_sided"][before] * (1 + 1e-12))


E5_FTC = "AFT MPC-RNN + sensor FTC"


def e5_run(direction: str, case: str, seed: int, drift: float, T: float) -> dict:
    """scenarios/e5_sensor.toml's sensor-FTC variant in closed loop (in-process, T [s])
    with change_direction set: its run metrics."""
    from auvftc.experiments.experiment import run_one, run_specs
    from auvftc.experiments.metrics import run_metrics
    from auvftc.experiments.scenario import scenario_from_dict
    from auvftc.paths import SCENARIOS_DIR
    path = SCENARIOS_DIR / "e5_sensor.toml"
    data = tomllib.loads(path.read_text())
    v = next(v for v in data["variants"] if v["name"] == E5_FTC)
    v["observer_settings"]["change_direction"] = direction
    scn = dataclasses.replace(scenario_from_dict(data, path), T=T)
    spec = next(s for s in run_specs(scn) if s.case == case and s.variant.name == E5_FTC
                and s.seed == seed and s.drift == drift)
    cols, _ = run_one(scn, spec, None, "in-process")
    m = run_metrics(cols, scn.Ts, [4.0, 4.0, 0.0], scn.onset, estimates_gamma=True,
                    sensor_fdi=True)
    edges = rising_edges(np.asarray(cols["observer.adapting"]) > 0.5)
    m["detections_s"] = np.asarray(cols["t"])[edges]
    return m


def test_e5_closed_loop_loss_keeps_the_actuator_detection_and_drops_a_false_one():
    """E5, sensor-FTC variant, closed loop: the G5 loss (seed 1, drift 1) is detected
    within 5 s of onset with "loss" as with "two_sided"; the healthy seed 6 without
    drift, whose two-sided test fires at 75 s on the closed-loop bias towards "more
    effective" (docs/sensor_faults.md §3), has no detection with "loss"."""
    for direction in ("two_sided", "loss"):
        g5 = e5_run(direction, "actuator_G5", 1, 1.0, 70.0)
        after = g5["detections_s"][g5["detections_s"] >= ONSET]
        assert g5["change_false_detections"] == 0 and after.size >= 1, g5["detections_s"]
        assert after[0] - ONSET <= 5.0, after
    assert e5_run("two_sided", "healthy", 6, 0.0, 80.0)["change_false_detections"] == 1
    assert e5_run("loss", "healthy", 6, 0.0, 80.0)["change_false_detections"] == 0


# ---- the FMUs -------------------------------------------------------------------------

def fmu_rows(path, params: dict, ys, us, steps: int) -> np.ndarray:
    """change_stat, gamma_hat[1..3], adapting of a DualEKF FMU on the stream."""
    from auvftc.fmi.host import OK, FMUInstance
    from auvftc.model.dynamics import INPUT_NAMES, STATE_NAMES
    inst = FMUInstance(path)
    names = ["change_stat", "gamma_hat[1]", "gamma_hat[2]", "gamma_hat[3]", "adapting"]
    rows = []
    try:
        assert inst.initialize(params) == OK, inst.messages()
        for k in range(steps):
            inputs = {f"y.{n}": float(ys[k, i]) for i, n in enumerate(STATE_NAMES)}
            inputs.update({f"u.{n}": float(us[k, i]) for i, n in enumerate(INPUT_NAMES)})
            assert inst.set(inputs) == OK
            assert inst.do_step(0.2, 0.2 * k) == OK, inst.messages()
            rows.append([float(x) for x in inst.get(names)])
    finally:
        inst.terminate()
    return np.asarray(rows)


def test_standalone_and_python_fmus_take_the_loss_parameters(fmu_path, standalone_dir,
                                                             stream):
    """The two parameters on the Python and the standalone DualEKF FMU (the variables of
    the standalone one are the Python one's): 400 samples (the G5 onset at 60 s inside,
    a lower loss threshold) equal to 1e-9 relative to each other and to the library's
    fast path; invalid values fail initialisation naming the parameter."""
    from auvftc.fmi.host import FMUInstance
    params_, x0, ys, us = stream
    steps = 400
    params = {"forgetting": "change_triggered", "change_direction": "loss",
              "change_loss_threshold": 15.0}
    params.update({f"x0[{i + 1}]": float(v) for i, v in enumerate(x0)})
    py = fmu_rows(fmu_path("DualEKF"), params, ys, us, steps)
    sa = fmu_rows(standalone_dir / "DualEKF.fmu", params, ys, us, steps)
    np.testing.assert_allclose(sa, py, rtol=1e-9, atol=1e-12)
    obs = DualEKF(params_, DualEKFSettings.from_dict(
        {"forgetting": "change_triggered", "change_direction": "loss",
         "change_loss_threshold": 15.0, "x0": list(x0)}))
    lib = []
    for k in range(steps):
        out = obs.step(ys[k], us[k])
        lib.append([out.change_stat, *out.gamma_hat, float(out.adapting)])
    np.testing.assert_allclose(py, np.asarray(lib), rtol=1e-9, atol=1e-12)
    assert rising_edges(py[:, 4] > 0.5).size >= 1          # the loss is detected
    for bad, name in (({"change_direction": "gain"}, "'change_direction'"),
                      ({"change_loss_threshold": 0.0}, "'change_loss_threshold'")):
        inst = FMUInstance(standalone_dir / "DualEKF.fmu")
        try:
            assert inst.initialize(bad) >= 3
            assert name in " ".join(inst.messages()), inst.messages()
        finally:
            inst.terminate()
