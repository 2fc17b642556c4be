"""Export to OSP and SSP (issue 6): the files, and the exported systems run in libcosim.

libcosim's fixed-step algorithm gives every connection one step of delay; it must match
``auvftc.experiments.export.run_fixed_step`` (the same algorithm over fmpy) exactly, and the loop must
still track with it (docs/interop.md has the measured metric changes).
"""

import dataclasses
import math
import zipfile
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from auvftc.cli import main
from auvftc.errors import ConfigError
from auvftc.experiments.export import (OSP_NS, SSD_NS, SSV_NS, compare, export, run_fixed_step,
                                       run_libcosim, select_run)
from auvftc.experiments.scenario import load_scenario

AFT = "AFT MPC-RNN + dual EKF"
TIMING = ("solve_time", "step_time")


@pytest.fixture(scope="module")
def fmus(fmu_dir):
    return {p.stem: p for p in fmu_dir.glob("*.fmu")}


def short(name="default", T=12.0):
    return dataclasses.replace(load_scenario(name), T=T)


def _max_diff(a, b):
    common = sorted(k for k in set(a) & set(b) if k != "t" and not k.endswith(TIMING))
    assert len(common) > 40, common
    return max(float(np.max(np.abs(a[k] - b[k]))) for k in common)


def test_osp_file_lists_units_parameters_and_connections(tmp_path, fmus):
    scn = short()
    system = export(scn, "osp", tmp_path / "osp", variant=AFT, fmus=fmus)
    assert system.path == tmp_path / "osp" / "OspSystemStructure.xml"
    ns = {"o": OSP_NS}
    root = ET.parse(system.path).getroot()
    assert root.tag == f"{{{OSP_NS}}}OspSystemStructure" and root.get("version") == "0.1"
    assert float(root.find("o:BaseStepSize", ns).text) == scn.Ts
    assert root.find("o:Algorithm", ns).text == "fixedStep"
    sims = {s.get("name"): s for s in root.iterfind("o:Simulators/o:Simulator", ns)}
    assert {n: s.get("source") for n, s in sims.items()} == {
        "plant": "AUVPlant.fmu", "faults": "ActuatorFaults.fmu", "observer": "DualEKF.fmu",
        "controller": "MPCRNN.fmu"}
    for name in sims:
        assert (tmp_path / "osp" / sims[name].get("source")).is_file()
    faults = {iv.get("variable"): iv[0] for iv in sims["faults"].iter(f"{{{OSP_NS}}}InitialValue")}
    assert faults["fault[1].type"].tag.endswith("String") and \
        faults["fault[1].type"].get("value") == "loe"
    assert float(faults["fault[2].gamma"].get("value")) == 0.5
    ctrl = {iv.get("variable"): iv[0] for iv in sims["controller"].iter(f"{{{OSP_NS}}}InitialValue")}
    assert "\n" in ctrl["settings"].get("value")            # multi-line TOML survives XML
    pairs = {(v[0].get("simulator") + "." + v[0].get("name"),
              v[1].get("simulator") + "." + v[1].get("name"))
             for v in root.iterfind("o:Connections/o:VariableConnection", ns)}
    assert ("plant.y.psi", "observer.y.psi") in pairs
    assert ("controller.tau_cmd.X", "observer.u.X") in pairs
    assert ("faults.tau.N", "plant.tau.N") in pairs
    assert len(pairs) == len(system.connections) == 26   # 6 y, 3 u, 6 x_hat, 3 gamma_hat, 2 d_hat, 3 tau_cmd, 3 tau


def test_ssp_archive_is_self_contained(tmp_path, fmus):
    system = export(short(), "ssp", tmp_path / "ssp", variant=AFT, fmus=fmus)
    assert system.path.name == "default.ssp"
    with zipfile.ZipFile(system.path) as zf:
        names = set(zf.namelist())
        assert names == {"SystemStructure.ssd", "resources/AUVPlant.fmu",
                         "resources/ActuatorFaults.fmu", "resources/DualEKF.fmu",
                         "resources/MPCRNN.fmu"}
        root = ET.fromstring(zf.read("SystemStructure.ssd"))
    assert root.tag == f"{{{SSD_NS}}}SystemStructureDescription" and root.get("version") == "1.0"
    comps = {c.get("name"): c for c in root.iter(f"{{{SSD_NS}}}Component")}
    assert comps["observer"].get("source") == "resources/DualEKF.fmu"
    params = {p.get("name"): p[0] for p in comps["plant"].iter(f"{{{SSV_NS}}}Parameter")}
    assert params["seed"].tag == f"{{{SSV_NS}}}Integer" and params["seed"].get("value") == "1"
    assert math.isclose(float(params["x0.psi"].get("value")), math.pi / 15)
    # every connection end is a declared connector of its component
    for c in root.iter(f"{{{SSD_NS}}}Connection"):
        for el, con in (("startElement", "startConnector"), ("endElement", "endConnector")):
            declared = {x.get("name") for x in comps[c.get(el)].iter(f"{{{SSD_NS}}}Connector")}
            assert c.get(con) in declared


def test_select_run_and_bad_requests(fmus, tmp_path):
    scn = load_scenario("default")
    spec = select_run(scn)
    assert spec.variant.name == scn.variants[0].name and spec.case == "G5" and spec.seed == 1
    for kwargs, needle in [({"variant": "nope"}, "no variant 'nope'"),
                           ({"case": "G9"}, "no fault case 'G9'"),
                           ({"drift": 3.0}, "no drift level 3")]:
        with pytest.raises(ConfigError, match=needle):
            export(scn, "osp", tmp_path / "x", fmus=fmus, **kwargs)
    with pytest.raises(ConfigError, match="format"):
        export(scn, "fmi3", tmp_path / "x", fmus=fmus)
    assert not (tmp_path / "x").exists()


def test_cli_export_never_overwrites(tmp_path, capsys, monkeypatch, fmus):
    monkeypatch.setattr("auvftc.fmi.build.ensure_built", lambda names=None: fmus)
    out = tmp_path / "e"
    assert main(["export", "default", str(out), "--format", "osp", "--variant", AFT]) == 0
    assert "OspSystemStructure.xml" in capsys.readouterr().out
    stamp = (out / "OspSystemStructure.xml").stat().st_mtime_ns
    assert main(["export", "default", str(out), "--format", "ssp"]) == 2
    assert "--force" in capsys.readouterr().err
    assert (out / "OspSystemStructure.xml").stat().st_mtime_ns == stamp
    assert main(["export", "default", str(out), "--format", "ssp", "--force"]) == 0
    assert sorted(p.name for p in out.iterdir()) == ["default.ssp"]
    assert main(["export", "no_such_scenario", str(tmp_path / "f"), "--format", "osp"]) == 2


@pytest.mark.parametrize("fmt", ["osp", "ssp"])
def test_libcosim_runs_the_export_like_its_algorithm_over_fmpy(tmp_path, fmus, fmt):
    pytest.importorskip("libcosimpy")
    system = export(short(T=12.0), fmt, tmp_path / fmt, variant=AFT, fmus=fmus)
    cols = run_libcosim(system)
    ref = run_fixed_step(system)
    assert len(cols["t"]) == system.steps == 60
    assert np.array_equal(cols["t"], ref["t"])
    assert _max_diff(cols, ref) == 0.0                       # bitwise
    assert all(np.isfinite(v).all() for v in cols.values())
    # one step of delay per connection: the plant's first applied force is the
    # controller's u0 = [4, 4, 0] propagated through the fault block at initialisation,
    # and the observer's first estimate comes one step after the plant's output
    assert cols["faults.tau.X"][0] == 4.0
    assert cols["observer.x_hat.x"][0] == 0.0


@pytest.mark.slow
def test_fixed_step_delay_changes_the_metrics_but_the_loop_tracks(fmus):
    pytest.importorskip("libcosimpy")
    result = compare("default", variant=AFT, T=60.0, fmus=fmus)
    assert result["libcosim_vs_reference"] == 0.0
    gs, lc = result["metrics"]["gauss-seidel"], result["metrics"]["libcosim"]
    # the delay costs tracking accuracy and control effort...
    assert lc["mse"]["x"] > gs["mse"]["x"] and lc["mse"]["psi"] > gs["mse"]["psi"]
    assert lc["control_cost"]["total"] > gs["control_cost"]["total"]
    # ...but the loop still converges onto the reference: small errors over the last 10 %
    for axis in ("x", "y"):
        assert lc["sse_final10"][axis] < 0.05, lc["sse_final10"]
    assert lc["sse_final10"]["psi"] < 0.05
    assert lc["fallbacks"] == 0
    # and the fault is still estimated (all three gamma_hat within 0.3 of gamma at T)
    assert max(lc["gamma_error"].values()) < 0.3
