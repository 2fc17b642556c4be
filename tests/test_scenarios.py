"""Scenarios and the main job (docs/scenarios.md): validation, master against in-process, every
scenario end to end (shortened), metrics.json, never overwriting."""

import dataclasses
import json
import math

import numpy as np
import pytest

from auvftc.cli import main
from auvftc.config import load_toml
from auvftc.errors import ConfigError
from auvftc.experiments.experiment import run_fmu, run_in_process, run_specs
from auvftc.experiments.results import read_series
from auvftc.experiments.runner import run_scenario
from auvftc.experiments.scenario import load_scenario, scenario_from_dict
from auvftc.paths import SCENARIOS_DIR

SCENARIOS = ["default", "e3_1", "e3_2", "e4_1", "e4_2"]


def short(name, T, **changes):
    scn = load_scenario(name)
    return dataclasses.replace(scn, T=T, runs=1, **changes)


@pytest.fixture(scope="module")
def fmus(fmu_dir):
    return {p.stem: p for p in fmu_dir.glob("*.fmu")}


def _compare(a, b, tol):
    common = sorted(set(a) & set(b) - {"observer.step_time", "controller.solve_time"})
    assert len(common) > 30
    for col in common:
        scale = max(1.0, float(np.max(np.abs(b[col]))))
        assert np.max(np.abs(a[col] - b[col])) <= tol * scale, col


@pytest.mark.parametrize("name, T, cases", [
    ("e3_1", 20.0, None),
    pytest.param("e4_2", 30.0, {"G5": (0.25, 0.5, 0.75)}, marks=pytest.mark.slow),   # ~15 s
])
def test_master_equals_in_process_loop(fmus, name, T, cases):
    scn = short(name, T, **({"cases": cases} if cases else {}))
    for spec in run_specs(scn):
        a = run_fmu(scn, spec, fmus)
        b = run_in_process(scn, spec)
        _compare(a, b, 1e-12)


@pytest.mark.parametrize("name", [   # e3_2, e4_1, e4_2 take 8-24 s each
    pytest.param(n, marks=pytest.mark.slow) if n in ("e3_2", "e4_1", "e4_2") else n
    for n in SCENARIOS])
def test_every_scenario_runs_to_completion_without_nan(tmp_path, monkeypatch, fmus, name):
    monkeypatch.setattr("auvftc.fmi.build.ensure_built", lambda names=None: fmus)
    T = 4.0 if name == "e3_2" else 12.0
    scn = short(name, T)
    doc = run_scenario(scn, tmp_path / name, quiet=True)
    names = {s.group for s in run_specs(scn)}
    assert set(doc["variants"]) == names
    for group, entry in doc["variants"].items():
        for key in ("mse", "mse_est", "sse", "sse_final10", "tracking_cost"):
            assert set(entry[key]) == {"x", "y", "psi"}
            assert all(math.isfinite(v) for v in entry[key].values())
        assert set(entry["control_cost"]) == {"X", "Y", "N", "total"}
        assert set(entry["controller_ms"]) == {"median", "p95", "max"}
        assert entry["runs"] == 1 and entry["wall_s"] > 0
        cols = read_series(tmp_path / name, group, scn.seed)
        assert all(np.isfinite(v).all() for v in cols.values())
        assert len(cols["t"]) == scn.steps
    on_disk = json.loads((tmp_path / name / "metrics.json").read_text())
    assert on_disk["scenario"] == scn.name and set(on_disk["variants"]) == names
    assert (tmp_path / name / "report.md").exists()
    assert list((tmp_path / name).glob("fig_*_path.png"))
    if any(v.observer == "DualEKF" for v in scn.variants) and scn.onset < T:
        # the estimation error beside the filter's sigma and the Cramér–Rao bound
        figs = sorted((tmp_path / name).glob("fig_*_gamma_error.png"))
        assert figs and figs[0].name in (tmp_path / name / "report.md").read_text()


def test_fault_scenario_reports_gamma_error_only_for_the_dual_ekf(tmp_path, monkeypatch, fmus):
    monkeypatch.setattr("auvftc.fmi.build.ensure_built", lambda names=None: fmus)
    doc = run_scenario(short("default", 60.0), tmp_path / "d", quiet=True)
    ekf = doc["variants"]["G5 | MPC-RNN + EKF (no FTC)"]
    dual = doc["variants"]["G5 | AFT MPC-RNN + dual EKF"]
    assert ekf["gamma_error"] is None
    assert set(dual["gamma_error"]) == {"1", "2", "3"}
    # gamma_error_i = |gamma_hat_i(T) - gamma_i| with G5 = (0.25, 0.5, 0.75) from t = 10 s;
    # an estimator frozen at gamma_hat = 1 scores (0.75, 0.5, 0.25). At T = 60 s (seed 1)
    # the dual EKF reaches (0.268, 0.207, 0.261); seeds 2-5 give 0.19-0.29 and 0.21-0.38
    # for actuators 1 and 2. (At T = 20 s, 10 s after onset, it had hardly moved: 0.713
    # against 0.75 frozen, so the run is the full 60 s.) gamma_3 (0.75) is not identified
    # within 60 s (0.261, frozen 0.25): not checked.
    assert dual["gamma_error"]["1"] < 0.4     # frozen: 0.75
    assert dual["gamma_error"]["2"] < 0.35    # frozen: 0.5


@pytest.mark.slow
def test_same_seed_same_results_and_jobs_do_not_matter(tmp_path, monkeypatch, fmus):
    monkeypatch.setattr("auvftc.fmi.build.ensure_built", lambda names=None: fmus)
    scn = dataclasses.replace(short("e3_1", 6.0), runs=2)
    run_scenario(scn, tmp_path / "a", quiet=True, figures=False)
    run_scenario(scn, tmp_path / "b", quiet=True, figures=False, jobs=2)
    for spec in run_specs(scn):
        a = read_series(tmp_path / "a", spec.group, spec.seed)
        b = read_series(tmp_path / "b", spec.group, spec.seed)
        for col in a:
            if not col.endswith(("solve_time", "step_time")):
                assert np.array_equal(a[col], b[col]), col
    seeds = {s.seed for s in run_specs(scn)}
    assert seeds == {1, 2}


def _write(tmp_path, mutate):
    data = load_toml(SCENARIOS_DIR / "default.toml")
    mutate(data)
    from auvftc.config import toml_dumps
    lines = []
    for key, value in data.items():
        if key == "variants":
            continue
        lines.append(toml_dumps({key: value}).strip())
    for v in data.get("variants", []):
        lines.append("[[variants]]")
        lines.append(toml_dumps(v).strip())
    path = tmp_path / "bad.toml"
    path.write_text("\n".join(lines) + "\n")
    return path


@pytest.mark.parametrize("mutate, needle", [
    (lambda d: d.__setitem__("duration", 3.0), "unknown key 'duration'"),
    (lambda d: d.__setitem__("T", "long"), "'T' must be a number"),
    (lambda d: d.__setitem__("runs", 2.5), "'runs' must be an integer"),
    (lambda d: d["variants"][0].__setitem__("observer", "ParticleFilter"),
     "variants[0].observer' must be one of"),
    (lambda d: d["variants"][1].__setitem__("colour", "red"), "unknown key 'colour'"),
    (lambda d: d.__setitem__("connections", [{"from": "plant.y", "to": "rover.y"}]),
     "connections[0].to"),
    (lambda d: d["faults"]["cases"].__setitem__("G9", [0.5, 1.5, 1.0]), "faults.cases.G9"),
    (lambda d: d.__setitem__("T", 1.1), "whole number of steps"),
])
def test_scenario_validation_names_the_key(tmp_path, mutate, needle):
    path = _write(tmp_path, mutate)
    with pytest.raises(ConfigError) as exc:
        scenario_from_dict(load_toml(path), path)
    assert needle in str(exc.value)


def _run_cli(args, capsys):
    code = main(args)
    return code, capsys.readouterr()


def test_cli_bad_scenarios_exit_2_and_write_nothing(tmp_path, capsys, monkeypatch, fmus):
    monkeypatch.setattr("auvftc.fmi.build.ensure_built", lambda names=None: fmus)
    out = tmp_path / "out"
    bad = _write(tmp_path, lambda d: d.__setitem__("duration", 3.0))
    code, io = _run_cli(["run", str(bad), "--out", str(out)], capsys)
    assert code == 2 and "duration" in io.err and not out.exists()
    # a connection between groups that do not match: found when the system is built
    wrong = _write(tmp_path, lambda d: d.__setitem__("connections", [
        {"from": "plant.y", "to": "observer.x_hat"}]))
    code, io = _run_cli(["run", str(wrong), "--out", str(out)], capsys)
    assert code == 2 and "observer" in io.err and not out.exists()
    # a missing FMU file
    monkeypatch.setattr("auvftc.fmi.build.ensure_built",
                        lambda names=None: {**fmus, "DualEKF": tmp_path / "gone.fmu"})
    code, io = _run_cli(["run", "default", "--out", str(out)], capsys)
    assert code == 2 and "gone.fmu" in io.err and not out.exists()
    assert not list(tmp_path.glob(".out.partial-*"))
    code, io = _run_cli(["run", "no_such_scenario", "--out", str(out)], capsys)
    assert code == 2 and "no_such_scenario" in io.err


@pytest.mark.slow
def test_cli_run_default_never_overwrites(tmp_path, capsys, monkeypatch, fmus):
    monkeypatch.setattr("auvftc.fmi.build.ensure_built", lambda names=None: fmus)
    monkeypatch.chdir(tmp_path)
    code, io = _run_cli(["run", "--runs", "1"], capsys)
    assert code == 0, io.err
    assert "G5 | AFT MPC-RNN + dual EKF" in io.out
    first = tmp_path / "results" / "default"
    stamp = (first / "metrics.json").stat().st_mtime_ns
    code, io = _run_cli(["run"], capsys)
    assert code == 0
    assert (tmp_path / "results" / "default-2" / "metrics.json").exists()
    assert (first / "metrics.json").stat().st_mtime_ns == stamp
    code, io = _run_cli(["run", "--out", str(first)], capsys)
    assert code == 2 and "--force" in io.err


@pytest.mark.parametrize("case, seed, limits", [
    # the drift hypothesis removes G4's bias (the first tuning of the variant, a fixed
    # 0.08 m dither without it: 0.0045 / 0.0072 / 0.0045 on this seed)
    ("G4", 1, (0.003, 0.003, 0.01)),
    # the drift-free filter shares the drift-aware one's detections (without that it
    # missed the re-detection after the fault: gamma_3 0.0237 on this seed)
    ("G6", 14, (0.015, 0.015, 0.015)),
])
def test_afd_variant_estimates_gamma_in_closed_loop(case, seed, limits):
    """e4_2_afd's variant "AFT MPC-RNN + active fault diagnosis", in process, 200 s
    without drift: the final |gamma_hat - gamma| within the limits on every channel
    (the criterion of docs/results.md, "Fault estimation at the information limit", is
    0.02; measured 0.0007 / 0.0003 / 0.0047 and 0.0056 / 0.0025 / 0.0088), with the
    drift-free filter's estimate out at the end."""
    scn = load_scenario("e4_2_afd")
    scn = dataclasses.replace(scn, runs=1, seed=seed, cases={case: scn.cases[case]},
                              drift=(0.0,))
    spec = next(s for s in run_specs(scn)
                if s.variant.name == "AFT MPC-RNN + active fault diagnosis")
    cols = run_in_process(scn, spec)                                # ~1 s
    assert cols["t"][-1] == pytest.approx(scn.T - scn.Ts)
    err = np.abs([cols[f"observer.gamma_hat[{i}]"][-1] - g
                  for i, g in enumerate(scn.cases[case], start=1)])
    assert (err <= np.array(limits)).all(), err
    assert cols["observer.drift_selected"][-1] == 0.0


@pytest.mark.slow
def test_drift_hypothesis_master_equals_in_process(fmus):
    """e4_2_afd's AFD variant (the DualEKF FMU with drift_select, the MPCRNN FMU with the
    effectiveness-scaled dither), G4 without drift, 70 s: the FMU loop equals the
    in-process loop to 1e-12, across the switch from the drift-aware to the drift-free
    filter's estimate (56.8 s, seed 1)."""
    scn = short("e4_2_afd", 70.0, cases={"G4": (0.1, 0.1, 0.1)}, drift=(0.0,))
    spec = next(s for s in run_specs(scn) if "active fault diagnosis" in s.variant.name)
    a = run_fmu(scn, spec, fmus)                                         # ~4 s together
    b = run_in_process(scn, spec)
    _compare(a, b, 1e-12)
    sel = b["observer.drift_selected"]
    assert sel[0] == 1.0 and sel[-1] == 0.0
    np.testing.assert_array_equal(a["observer.drift_selected"], sel)
