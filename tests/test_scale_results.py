"""One row per run (runs.parquet), the time series in Parquet,
metrics.json's stats and the report's confidence intervals; output folders claimed
atomically, never shared or overwritten; a stopped run keeps what finished and
--resume completes it exactly."""

from __future__ import annotations

import json
import math
import threading

import numpy as np
import pytest
from scipy import stats as sps

from auvftc.errors import ConfigError
from auvftc.experiments import runner as runner_mod
from auvftc.experiments.experiment import run_specs
from auvftc.experiments.report import table
from auvftc.experiments.results import (RUNS_COLUMNS, ResultsFolder, read_runs, read_series,
                                        series_file)
from auvftc.experiments.runner import Interrupted, fingerprint, run_scenario
from auvftc.experiments.scenario import load_scenario
from auvftc.experiments.statistics import STAT_KEYS, summary
from scale_common import comparable_rows, write_scenario


@pytest.fixture(scope="module")
def scn(tmp_path_factory):
    return load_scenario(write_scenario(tmp_path_factory.mktemp("scn"), runs=3, T=0.6))


@pytest.fixture(scope="module")
def done(scn, tmp_path_factory):
    out = tmp_path_factory.mktemp("done") / "res"
    doc = run_scenario(scn, out, mode="in-process", quiet=True)
    return scn, out, doc


def test_runs_parquet_has_one_row_per_run(done):
    scn, out, _ = done
    specs = run_specs(scn)
    t = read_runs(out)
    assert t.num_rows == len(specs) == 6
    assert t.column_names[:len(RUNS_COLUMNS)] == list(RUNS_COLUMNS)
    for col in ("mse.x", "mse.psi", "sse_final10.y", "control_cost.total", "gamma_error.1",
                "controller_ms.median", "fallbacks", "wall_s", "cpu_s", "series", "metrics"):
        assert col in t.column_names, col
    rows = t.to_pylist()
    assert [r["run"] for r in rows] == list(range(6))
    for r, s in zip(rows, specs):
        assert (r["group"], r["variant"], r["case"], r["seed"]) == (
            s.group, s.variant.name, s.case, s.seed)
        assert (r["gamma.1"], r["gamma.2"]) == (0.5, 1.0) and r["scenario"] == "tiny"
        assert r["series"] == series_file(s.group)
    ekf = [r for r in rows if "dual" not in r["variant"]]
    assert all(r["gamma_error.1"] is None for r in ekf)


def test_series_in_parquet_one_file_per_variant(done):
    scn, out, _ = done
    assert not list(out.rglob("*.csv"))
    files = sorted(p.name for p in (out / "series").glob("*.parquet"))
    assert files == ["G__AFT_MPC-RNN_+_dual_EKF.parquet", "G__MPC-RNN_+_EKF.parquet"]
    for s in run_specs(scn):
        cols = read_series(out, s.group, s.seed)
        assert len(cols["t"]) == scn.steps and (cols["seed"] == s.seed).all()
        assert "plant.eta.x" in cols and "controller.tau_cmd.X" in cols
    everything = read_series(out, run_specs(scn)[0].group)
    assert sorted(set(everything["seed"])) == [1, 2, 3] and len(everything["t"]) == 3 * 3


def test_metrics_json_keeps_means_and_adds_stats(done):
    scn, out, doc = done
    on_disk = json.loads((out / "metrics.json").read_text())
    rows = read_runs(out).to_pylist()
    for group, entry in on_disk["variants"].items():
        mine = [r for r in rows if r["group"] == group]
        x = np.array([r["mse.x"] for r in mine])
        assert entry["mse"]["x"] == pytest.approx(x.mean(), rel=1e-12)   # where it was
        st = entry["stats"]["mse"]["x"]
        assert set(st) == set(STAT_KEYS) and st["n"] == 3
        half = sps.t.ppf(0.975, 2) * x.std(ddof=1) / math.sqrt(3)
        assert st["ci95_low"] == pytest.approx(x.mean() - half, rel=1e-9)
        assert st["ci95_high"] == pytest.approx(x.mean() + half, rel=1e-9)
        assert st["p50"] == pytest.approx(np.median(x))
        assert entry["stats"]["control_cost"]["total"]["n"] == 3
    assert on_disk["variants"]["G | MPC-RNN + EKF"]["stats"]["gamma_error"] is None
    text = table(doc)
    assert "±" in text


def test_summary_edge_cases():
    assert summary([]) is None and summary([None, None]) is None
    one = summary([2.0, None])
    assert one["n"] == 1 and one["mean"] == 2.0 and one["ci95_low"] is None


def test_two_claims_of_the_default_folder_never_share(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    got, errors = [], []

    def claim():
        try:
            got.append(ResultsFolder.open(None, tmp_path / "results" / "x", force=False,
                                          resume=False, fingerprint="f", total=1,
                                          point_keys=[], meta={}).work)
        except Exception as exc:  # pragma: no cover
            errors.append(exc)
    threads = [threading.Thread(target=claim) for _ in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert not errors and len(set(got)) == 6
    assert {p.name for p in got} == {"x", "x-2", "x-3", "x-4", "x-5", "x-6"}


def test_a_folder_in_use_is_refused(tmp_path):
    kw = dict(force=False, resume=False, fingerprint="f", total=1, point_keys=[], meta={})
    first = ResultsFolder.open(tmp_path / "r", tmp_path / "r", **kw)
    with pytest.raises(ConfigError, match="being written by another"):
        ResultsFolder.open(tmp_path / "r", tmp_path / "r", **kw)
    first.abort("failed")
    assert not (tmp_path / "r").exists()


def _stop_after(monkeypatch, n):
    """Interrupt (as SIGINT would) once n runs are on disk."""
    real = ResultsFolder.add
    count = {"n": 0}

    def add(self, *a, **k):
        real(self, *a, **k)
        count["n"] += 1
        if count["n"] == n:
            raise Interrupted(2)
    monkeypatch.setattr(runner_mod.ResultsFolder, "add", add)


def test_interrupted_run_keeps_finished_runs_and_resume_completes_it_exactly(
        scn, tmp_path, monkeypatch, done):
    _, straight, _ = done
    out = tmp_path / "stopped"
    with monkeypatch.context() as m:
        _stop_after(m, 2)
        with pytest.raises(Interrupted) as exc:
            run_scenario(scn, out, mode="in-process", quiet=True)
    assert exc.value.done == 2 and exc.value.total == 6 and exc.value.folder == out
    assert read_runs(out).num_rows == 2
    assert not (out / "metrics.json").exists()
    assert json.loads((out / "run.json").read_text())["status"] == "interrupted"
    with pytest.raises(ConfigError, match="--resume"):
        run_scenario(scn, out, mode="in-process", quiet=True)
    doc = run_scenario(scn, out, mode="in-process", quiet=True, resume=True,
                       figures=False)
    assert doc["runs_resumed"] == 2 and doc["runs_total"] == 6
    assert json.loads((out / "run.json").read_text())["status"] == "complete"
    assert comparable_rows(read_runs(out)) == comparable_rows(read_runs(straight))
    for s in run_specs(scn):
        a, b = read_series(out, s.group, s.seed), read_series(straight, s.group, s.seed)
        for col in a:
            if not col.endswith(("solve_time", "step_time")):
                assert np.array_equal(a[col], b[col]), col
    # a complete folder resumed: nothing to run, everything rewritten
    again = run_scenario(scn, out, mode="in-process", quiet=True, resume=True,
                         figures=False)
    assert again["runs_resumed"] == 6


def test_resume_refuses_another_scenario(scn, tmp_path, monkeypatch):
    out = tmp_path / "stopped"
    with monkeypatch.context() as m:
        _stop_after(m, 1)
        with pytest.raises(Interrupted):
            run_scenario(scn, out, mode="in-process", quiet=True)
    with pytest.raises(ConfigError, match="different scenario"):
        run_scenario(scn.with_runs(4), out, mode="in-process", quiet=True, resume=True)
    assert fingerprint(scn, "fmu") != fingerprint(scn, "in-process")


def test_force_replaces_only_when_complete(scn, tmp_path, monkeypatch):
    out = tmp_path / "res"
    run_scenario(scn, out, mode="in-process", quiet=True, figures=False)
    stamp = (out / "metrics.json").read_bytes()
    with monkeypatch.context() as m:
        _stop_after(m, 3)
        with pytest.raises(Interrupted) as exc:
            run_scenario(scn, out, mode="in-process", quiet=True, force=True)
    staging = out.with_name(".res.replacing")
    assert exc.value.folder == staging and staging.is_dir()
    assert (out / "metrics.json").read_bytes() == stamp        # the old results stand
    with pytest.raises(ConfigError, match="replacing"):
        run_scenario(scn, out, mode="in-process", quiet=True, force=True)
    run_scenario(scn, out, mode="in-process", quiet=True, force=True, resume=True,
                 figures=False)
    assert not staging.exists() and (out / "metrics.json").is_file()
    assert json.loads((out / "metrics.json").read_text())["runs_resumed"] == 3


def test_failing_run_without_finished_runs_leaves_nothing(scn, tmp_path, monkeypatch):
    def boom(*a, **k):
        raise ConfigError("unit 'plant' rejected its parameters: test")
    monkeypatch.setattr("auvftc.experiments.executors.execute", boom)
    out = tmp_path / "never"
    with pytest.raises(ConfigError, match="unit 'plant'"):
        run_scenario(scn, out, mode="in-process", quiet=True)
    assert not out.exists() and not list(tmp_path.glob(".never*"))
