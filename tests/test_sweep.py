"""A [sweep] (docs/scale.md, "Sweeps") varies any scenario key, as a grid or as seeded
Latin-hypercube samples; scenarios/sweep_loe.toml; the heat map."""

from __future__ import annotations

import json

import numpy as np
import pytest

from auvftc.errors import ConfigError
from auvftc.experiments.experiment import controller_settings, observer_settings, run_specs
from auvftc.experiments.results import read_runs
from auvftc.experiments.runner import run_scenario
from auvftc.experiments.scenario import load_scenario
from auvftc.experiments.sweep import scenario_for
from scale_common import DUAL, EKF, write_scenario


def _load(tmp_path, sweep: str, **kw):
    return load_scenario(write_scenario(tmp_path, extra="[sweep]\n" + sweep, **kw))


def test_grid_over_gamma_onset_drift_settings(tmp_path):
    scn = _load(tmp_path, '"faults.cases.G[2]" = {from = 0.2, to = 0.6, steps = 3}\n'
                          '"faults.onset" = [0.0, 0.4]\n"drift" = [0.0, 1.5]\n'
                          '"observer_settings.Q" = [1e-3]\n'
                          '"variants[2].controller_settings.Q" = [1e4]\n', runs=1)
    specs = run_specs(scn)
    assert len(specs) == 3 * 2 * 2 * 2          # points x variants (x 1 run)
    seen = set()
    for s in specs:
        p = dict(s.point)
        pscn = scenario_for(scn, s)
        assert s.gamma == (0.5, p["faults.cases.G[2]"], 1.0)
        assert pscn.onset == p["faults.onset"] and s.drift == p["drift"]
        assert observer_settings(pscn, s.variant)["Q"] == 1e-3
        q = controller_settings(pscn, s.variant).get("Q")
        assert q == (1e4 if s.variant.observer == "DualEKF" else None)
        seen.add((p["faults.cases.G[2]"], p["faults.onset"], p["drift"]))
        assert "faults.cases.G[2]=" in s.group and "faults.onset=" in s.group
    assert {g for g, _, _ in seen} == {0.2, 0.4, 0.6}
    assert len({s.group for s in specs}) == 24


def test_horizon_grid_leaves_out_nu_above_n_and_plant_keys(tmp_path):
    scn = _load(tmp_path, '"controller_settings.N" = [4, 8]\n"controller_settings.Nu" = [2, 6]\n'
                          '"plant.meas_std.x" = [0.01]\n', runs=1, variants=EKF)
    pts = sorted(dict(s.point)["controller_settings.N"] * 10 + dict(s.point)[
        "controller_settings.Nu"] for s in run_specs(scn))
    assert pts == [42, 82, 86]
    s = run_specs(scn)[0]
    assert scenario_for(scn, s).plant["meas_std.x"] == 0.01
    assert controller_settings(scenario_for(scn, s), s.variant)["N"] == 4


def test_legacy_horizon_grid_still_names_variants(tmp_path):
    scn = _load(tmp_path, "N = [8, 9]\nNu = [1, 9]\n", runs=1, variants=EKF)
    assert [v.name for v in scn.variants] == ["N=8 Nu=1 MPC-RNN + EKF", "N=9 Nu=1 MPC-RNN + EKF",
                                              "N=9 Nu=9 MPC-RNN + EKF"]
    assert scn.sweep is None


def test_latin_hypercube_is_seeded_stratified_and_bounded(tmp_path):
    sweep = ('samples = 8\nseed = 3\n"faults.cases.G[1]" = {from = 0.2, to = 1.0}\n'
             '"controller_settings.N" = {from = 10, to = 17}\n"drift" = [0.0, 1.0]\n')
    a = _load(tmp_path, sweep, runs=1, variants=EKF)
    b = _load(tmp_path, sweep, runs=1, variants=EKF)
    pa, pb = a.sweep.points(), b.sweep.points()
    assert pa == pb and len(pa) == 8
    g = np.array([dict(p)["faults.cases.G[1]"] for p in pa])
    N = [dict(p)["controller_settings.N"] for p in pa]
    assert ((g >= 0.2) & (g <= 1.0)).all()
    # one sample in each eighth of the range (Latin hypercube)
    assert sorted(np.floor((g - 0.2) / 0.1 + 1e-9).astype(int)) == list(range(8))
    assert sorted(N) == list(range(10, 18)) and all(isinstance(n, int) for n in N)
    assert sorted(dict(p)["drift"] for p in pa) == [0.0] * 4 + [1.0] * 4
    other = _load(tmp_path, sweep.replace("seed = 3", "seed = 4"), runs=1, variants=EKF)
    assert other.sweep.points() != pa
    assert len(run_specs(a)) == 8


@pytest.mark.parametrize("sweep, needle", [
    ('samples = 4\n"faults.onset" = {from = 0.0, to = 1.0, steps = 3}\n', "'steps' is for a grid"),
    ('"faults.onset" = {from = 0.0, to = 1.0}\n', "missing required key 'steps'"),
    ('"faults.onset" = []\n', "non-empty list"),
    ('"faults.onset" = 3.0\n', "must be a list of values or a range"),
    ('"name" = ["a", "b"]\n', "cannot be swept"),
    ('"faults.cases.G[4]" = [0.5]\n', "index 4 is beyond the 3 entries"),
    ('"x0[1]" = [0.5]\n', "'x0' is not a list in the scenario"),
    ('"faults.colour" = [1]\n', "unknown key 'colour'"),
    ('samples = 3\n', "names no key to vary"),
    ('N = [8]\n', "'sweep.N' and 'sweep.Nu' go together"),
    ('"T" = {from = 1.0, to = 2.0, steps = 20000}\n', "MAX_POINTS"),
])
def test_sweep_errors_name_the_key(tmp_path, sweep, needle):
    with pytest.raises(ConfigError) as exc:
        _load(tmp_path, sweep, runs=1, variants=EKF)
    assert needle in str(exc.value)


def test_overrides_of_the_loaded_scenario_reach_the_points(tmp_path):
    scn = _load(tmp_path, '"faults.onset" = [0.0, 0.4]\n', runs=1, variants=EKF)
    more = scn.with_runs(3)
    assert len(run_specs(more)) == 2 * 3
    assert all(scenario_for(more, s).runs == 3 for s in run_specs(more))


def test_sweep_loe_is_400_runs_over_gamma_and_drift():
    scn = load_scenario("sweep_loe")
    specs = run_specs(scn)
    assert len(specs) == 400
    assert {s.variant.name for s in specs} == {"AFT MPC-RNN + dual EKF"}
    assert sorted({s.gamma[0] for s in specs}) == pytest.approx(np.linspace(0.1, 1.0, 10))
    assert {s.gamma[1:] for s in specs} == {(1.0, 1.0)}
    assert sorted({s.drift for s in specs}) == [0.0, 0.5, 1.0, 2.0]
    assert len({s.seed for s in specs}) == 10 and len({s.group for s in specs}) == 40


def test_sweep_run_writes_swept_columns_and_the_heat_map(tmp_path):
    path = write_scenario(tmp_path, extra='[sweep]\n"faults.cases.L[1]" = [0.3, 0.8]\n',
                          cases="L = [1.0, 1.0, 1.0]", drift="[0.0, 1.0]", runs=1, T=0.6,
                          variants=DUAL)
    doc = run_scenario(load_scenario(path), tmp_path / "res", mode="in-process", quiet=True)
    out = tmp_path / "res"
    rows = read_runs(out).to_pylist()
    assert len(rows) == 4
    assert sorted((r["faults.cases.L[1]"], r["drift"]) for r in rows) == [
        (0.3, 0.0), (0.3, 1.0), (0.8, 0.0), (0.8, 1.0)]
    assert all(r["gamma.1"] == r["faults.cases.L[1]"] for r in rows)
    fig = out / "fig_sweep_AFT_MPC-RNN_+_dual_EKF.png"
    assert fig.is_file() and fig.stat().st_size > 1000
    assert "## Sweep" in (out / "report.md").read_text() and fig.name in (
        out / "report.md").read_text()
    entry = doc["variants"]["L | AFT MPC-RNN + dual EKF | drift 1 | faults.cases.L[1]=0.8"]
    assert entry["point"] == {"faults.cases.L[1]": 0.8} and entry["drift"] == 1.0
    on_disk = json.loads((out / "metrics.json").read_text())
    assert set(on_disk["variants"]) == set(doc["variants"]) and "folder" not in on_disk
