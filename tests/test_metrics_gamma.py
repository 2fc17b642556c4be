"""The gamma-estimation metrics of a run (experiments/metrics.py) on a small
synthetic run: an open-loop trajectory with G5 from 10 s and hand-made estimates."""

import numpy as np
import pytest

from auvftc.experiments.metrics import aggregate, gamma_metrics, run_metrics
from auvftc.model.plant import PlantConfig
from auvftc.model.vehicle import load_vehicle
from auvftc.observers import DualEKFSettings
from auvftc.observers.accuracy import FAULT_SETS, simulate
from auvftc.observers.crlb import gamma_crlb

P = load_vehicle()
TS = 0.2
ONSET = 10.0
TAU = (4.0, 2.0, 6.0)           # error decay time constants per channel [s]
KEYS = ("gamma_error_max_after40", "gamma_settle_time_s", "gamma_crlb",
        "gamma_calibration", "change_detections", "change_false_detections")


def synthetic_run(fault=True):
    """80 s (400 samples); error e_i(t) = 0.5 exp(-(t - onset)/tau_i) after onset (0
    before), plus a 0.05 spike on channel 3 at t = 60 s; Pw_diag so that the 2-sigma band
    holds the error before t = 45 s and not after; adapting: initial fast phase of 5 s,
    then rising edges at t = 7 s (before onset), 12 s and 60 s."""
    gamma = FAULT_SETS["G5"] if fault else (1.0, 1.0, 1.0)
    data = simulate(P, 399, gamma=gamma, onset=ONSET, config=PlantConfig(seed=1))
    t = data.t
    g_true = np.where((t >= ONSET)[:, None], np.array(gamma), 1.0)
    err = np.where((t >= ONSET)[:, None],
                   0.5 * np.exp(-np.maximum(t - ONSET, 0.0)[:, None] / np.array(TAU)), 0.0)
    spike = np.isclose(t, 60.0)
    err_all = err.copy()
    err_all[spike, 2] = 0.05
    g_hat = g_true - err_all
    pw = np.where((t < 45.0)[:, None], (err / 1.5) ** 2, (err / 3.0) ** 2)
    adapting = np.zeros(len(t))
    adapting[:25] = 1
    adapting[35:45] = 1
    adapting[60:100] = 1
    adapting[300:310] = 1
    cols = {"t": t}
    for j, a in enumerate(("x", "y", "psi")):
        cols[f"plant.eta.{a}"] = data.x[:, j]
        cols[f"ref.{a}"] = data.x[:, j]
        cols[f"observer.x_hat.{a}"] = data.x[:, j]
    for j, a in enumerate(("u", "v", "r")):
        cols[f"plant.nu.{a}"] = data.x[:, 3 + j]
    for j, n in enumerate(("X", "Y", "N")):
        cols[f"controller.tau_cmd.{n}"] = data.u[:, j]
    for i in (1, 2, 3):
        cols[f"faults.gamma_true[{i}]"] = g_true[:, i - 1]
        cols[f"observer.gamma_hat[{i}]"] = g_hat[:, i - 1]
        cols[f"observer.Pw_diag[{i}]"] = pw[:, i - 1]
    cols["observer.adapting"] = adapting
    cols["observer.change_stat"] = np.zeros(len(t))
    cols["controller.solve_time"] = np.full(len(t), 1e-3)
    cols["observer.step_time"] = np.full(len(t), 1e-4)
    return cols, data


def test_gamma_metrics_on_a_synthetic_run():
    cols, data = synthetic_run()
    m = gamma_metrics(cols, TS, ONSET)
    # largest error from onset + 40 s on: the decayed error at t = 50 s, and the spike
    mx = m["gamma_error_max_after40"]
    assert mx["1"] == pytest.approx(0.5 * np.exp(-40.0 / 4.0), rel=1e-9)
    assert mx["2"] == pytest.approx(0.5 * np.exp(-20.0), rel=1e-9)
    assert mx["3"] == pytest.approx(0.05, rel=1e-12)
    # settle: first sample with 0.5 exp(-s/tau) <= 0.02, s on the 0.2 s grid; the spike
    # at 60 s (> 0.02) moves channel 3's to the sample after it
    st = m["gamma_settle_time_s"]
    for i, tau in ((1, 4.0), (2, 2.0)):
        s = np.arange(0, 70.001, TS)
        expected = s[np.argmax(0.5 * np.exp(-s / tau) <= 0.02)]
        assert st[str(i)] == pytest.approx(expected, abs=1e-9)
    assert st["1"] == pytest.approx(13.0, abs=1e-9)
    assert st["3"] == pytest.approx(60.2 - ONSET, abs=1e-9)
    # calibration: inside the band on 10 <= t < 45 s (175 of the 350 samples after onset)
    cal = m["gamma_calibration"]
    assert cal["1"] == pytest.approx(175 / 350) and cal["2"] == pytest.approx(175 / 350)
    assert cal["3"] == pytest.approx(175 / 350)       # the spike is outside anyway
    # detections: edges at 7 s (before onset: false), 12 s, 60 s
    assert m["change_detections"] == 3 and m["change_false_detections"] == 1
    # the CRLB from the run's own trajectory over the 40 s after onset (samples 50..250)
    ref = gamma_crlb(P, data.x, data.u, TS, DualEKFSettings().R, DualEKFSettings().Q,
                     (50, 250), gamma=np.column_stack([cols[f"faults.gamma_true[{i}]"]
                                                       for i in (1, 2, 3)]),
                     P0=DualEKFSettings().P0)
    assert [m["gamma_crlb"][str(i)] for i in (1, 2, 3)] == ref.tolist()
    assert all(1e-3 < v < 1e-2 for v in m["gamma_crlb"].values())
    # over the whole run after onset (samples 50..399): more data, a smaller bound
    ref_final = gamma_crlb(P, data.x, data.u, TS, DualEKFSettings().R, DualEKFSettings().Q,
                           (50, 399), gamma=np.column_stack(
                               [cols[f"faults.gamma_true[{i}]"] for i in (1, 2, 3)]),
                           P0=DualEKFSettings().P0)
    assert [m["gamma_crlb_final"][str(i)] for i in (1, 2, 3)] == ref_final.tolist()
    assert all(m["gamma_crlb_final"][k] < 0.9 * m["gamma_crlb"][k] for k in ("1", "2", "3"))
    # no effective-gain reference recorded: no error against it
    assert m["gamma_eff_error"] is None
    # the observer's settings (a table) set the noise model: larger R, larger bound
    m2 = gamma_metrics(cols, TS, ONSET, P, {"R": (np.diag(DualEKFSettings().R) * 4).tolist()})
    assert all(m2["gamma_crlb"][k] > m["gamma_crlb"][k] for k in ("1", "2", "3"))


def test_error_against_the_effective_gain():
    """A plant k times the model records ref.gamma_eff = gamma / k; the metric is the
    final |gamma_hat - gamma_eff| (docs/observers.md, identifiability)."""
    cols, _ = synthetic_run()
    k = 1.3
    for i in (1, 2, 3):
        cols[f"ref.gamma_eff[{i}]"] = cols[f"faults.gamma_true[{i}]"] / k
    m = gamma_metrics(cols, TS, ONSET)
    for i in (1, 2, 3):
        g_hat = cols[f"observer.gamma_hat[{i}]"][-1]
        expected = abs(g_hat - cols[f"faults.gamma_true[{i}]"][-1] / k)
        assert m["gamma_eff_error"][str(i)] == pytest.approx(expected, rel=1e-12)
        assert expected > 0.05    # G5 x (1 - 1/1.3): far from the error against gamma (~0)


def test_fault_free_run_every_detection_is_false():
    cols, _ = synthetic_run(fault=False)
    m = gamma_metrics(cols, TS, ONSET)
    assert m["change_detections"] == 3 and m["change_false_detections"] == 3


def test_run_metrics_keys_none_without_dual_ekf_and_aggregate():
    cols, _ = synthetic_run()
    with_dual = run_metrics(cols, TS, (0.0, 0.0, 0.0), ONSET, estimates_gamma=True)
    without = run_metrics(cols, TS, (0.0, 0.0, 0.0), ONSET, estimates_gamma=False)
    for key in KEYS:
        assert with_dual[key] is not None and without[key] is None
    assert without["gamma_error"] is None
    assert with_dual["gamma_error"]["3"] == pytest.approx(0.5 * np.exp(-69.8 / 6.0))
    agg = aggregate([with_dual, with_dual], {"controller": cols["controller.solve_time"],
                                             "observer": cols["observer.step_time"]},
                    [1.0, 1.0])
    assert agg["change_detections"] == 3.0
    assert agg["gamma_crlb"] == with_dual["gamma_crlb"]
    assert agg["gamma_settle_time_s"]["3"] == pytest.approx(50.2)
    # a run recorded without the dual-EKF columns: those metrics are None
    bare = {k: v for k, v in cols.items()
            if not k.startswith(("observer.Pw_diag", "observer.adapting", "plant.nu"))}
    m = gamma_metrics(bare, TS, ONSET)
    assert m["gamma_calibration"] is None and m["change_detections"] is None
    assert m["gamma_crlb"] is None and m["gamma_settle_time_s"]["1"] == pytest.approx(13.0)
