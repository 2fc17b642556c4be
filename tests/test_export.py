"""Export to OSP and SSP (docs/interop.md): the files, and the exported systems run in
libcosim, ecos and fmpy.ssp.

libcosim's fixed-step algorithm gives every connection one step of delay; it must match
``auvftc.experiments.export.run_fixed_step`` (the same algorithm over fmpy) exactly, and the loop must
still track with it (docs/interop.md has the measured metric changes). ecos runs the same
algorithm with another clock (a sum of doubles instead of integer nanoseconds): it must
match ``run_fixed_step(..., clock_kind="ecos")`` exactly, and libcosim to 1e-9 where the
two clocks agree (a step size that is a binary fraction). fmpy.ssp applies no parameter
of the archive (docs/interop.md says why).
"""

import csv
import dataclasses
import io
import math
import os
import shutil
import stat
import subprocess
import tempfile
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import numpy as np
import pytest

from auvftc.cli import main
from auvftc.errors import ConfigError
from auvftc.fmi import archive
from auvftc.experiments.export import (OSP_NS, PARAMETER_SET, SSD_NS, SSV_NS, clock, compare,
                                       ecos_command, ecos_environment, export, load_ecospy,
                                       run_ecos, run_fixed_step, run_libcosim, select_run,
                                       tbb_library_dir)
from auvftc.experiments.scenario import load_scenario

AFT = "AFT MPC-RNN + dual EKF"
TIMING = ("solve_time", "step_time")
G5 = [0.25, 0.5, 0.75]


def _fault_happens(cols, onset_row):
    """gamma_true is 1 up to the onset and G5 from the row after it (the fault block
    computes gamma_true in the step from the onset: one row later)."""
    gamma = np.column_stack([cols[f"faults.gamma_true[{i}]"] for i in (1, 2, 3)])
    assert (gamma[:onset_row + 1] == 1.0).all(), gamma[:onset_row + 1]
    assert (gamma[onset_row + 1:] == G5).all(), gamma[onset_row + 1:]


@pytest.fixture(scope="module")
def ecospy():
    """ecospy imported as auvftc imports it (:func:`load_ecospy`: libtbb.so.12 from the
    ``tbb`` wheel preloaded)."""
    try:
        return load_ecospy()
    except ImportError:
        pytest.skip("ecospy is not installed (it is in the test extra)")
    except OSError as exc:       # installed, but its library does not load
        pytest.fail(f"ecospy cannot load libecosc.so ({exc}): it needs libtbb.so.12, which "
                    f"the tbb wheel of the test extra brings (found: {tbb_library_dir()})")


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
        assert names == {"SystemStructure.ssd", "resources/plant-AUVPlant.fmu",
                         "resources/faults-ActuatorFaults.fmu", "resources/observer-DualEKF.fmu",
                         "resources/controller-MPCRNN.fmu"}
        root = ET.fromstring(zf.read("SystemStructure.ssd"))
        copies = {n: zf.read(n) for n in names - {"SystemStructure.ssd"}}
    assert root.tag == f"{{{SSD_NS}}}SystemStructureDescription" and root.get("version") == "1.0"
    comps = {c.get("name"): c for c in root.iter(f"{{{SSD_NS}}}Component")}
    assert comps["observer"].get("source") == "resources/observer-DualEKF.fmu"
    # each copy is the built FMU but for its model description, which declares the
    # component's parameters of this run as start values, under a GUID for the new content
    for name, data in copies.items():
        unit, built = Path(name).stem.split("-")
        copy = archive.read_entries(io.BytesIO(data))
        orig = archive.read_entries(fmus[built])
        assert copy.keys() == orig.keys()
        assert all(copy[k] == orig[k] for k in copy if k != "modelDescription.xml"), name
        md = ET.fromstring(copy["modelDescription.xml"])
        assert md.get("guid") == archive.content_guid(copy) != ET.fromstring(
            orig["modelDescription.xml"]).get("guid")
        starts = {sv.get("name"): sv[0].get("start") for sv in md.iter("ScalarVariable")}
        for p in comps[unit].iter(f"{{{SSV_NS}}}Parameter"):
            assert starts[p.get("name")] == p[0].get("value"), (name, p.get("name"))
    params = {p.get("name"): p[0] for p in comps["plant"].iter(f"{{{SSV_NS}}}Parameter")}
    assert params["seed"].tag == f"{{{SSV_NS}}}Integer" and params["seed"].get("value") == "1"
    assert math.isclose(float(params["x0.psi"].get("value")), math.pi / 15)
    # one parameter set over all components: every component's set has the same name
    sets = {c: [s.get("name") for s in comps[c].iter(f"{{{SSV_NS}}}ParameterSet")]
            for c in comps}
    assert sets == {c: [PARAMETER_SET] for c in comps}
    # every output is a connector, connected or not (tools record connectors)
    kinds = {x.get("name"): x.get("kind") for x in comps["faults"].iter(f"{{{SSD_NS}}}Connector")}
    assert kinds["gamma_true[1]"] == "output" and kinds["tau.X"] == "output"
    assert kinds["tau_cmd.X"] == "input" and kinds["fault[1].type"] == "parameter"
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
    _fault_happens(cols, onset_row=50)                        # parameters applied: G5 at 10 s
    # one step of delay per connection: the plant's first applied force is the
    # controller's u0 = [4, 4, 0] propagated through the fault block at initialisation,
    # and the observer's first estimate comes one step after the plant's output
    assert cols["faults.tau.X"][0] == 4.0
    assert cols["observer.x_hat.x"][0] == 0.0


def test_ecos_loads_libtbb_from_the_tbb_wheel(ecospy):
    """With the test extra installed, libecosc.so's libtbb.so.12 is the tbb wheel's
    (preloaded by load_ecospy), not a system package's; the CLI gets the wheel's folder
    first on LD_LIBRARY_PATH."""
    lib = tbb_library_dir()
    if lib is None:
        pytest.skip("the tbb wheel (test extra) is not installed: libtbb.so.12 came from "
                    "the system")
    maps = Path("/proc/self/maps").read_text().split()
    loaded = {Path(m).resolve() for m in maps if Path(m).name == "libtbb.so.12"}
    assert loaded == {lib / "libtbb.so.12"}, loaded
    env = ecos_environment({"LD_LIBRARY_PATH": "/elsewhere", "HOME": "/h"})
    assert env == {"LD_LIBRARY_PATH": f"{lib}{os.pathsep}/elsewhere", "HOME": "/h"}
    assert ecos_environment({})["LD_LIBRARY_PATH"] == str(lib)


def test_ecos_applies_the_parameter_set_and_runs_libcosims_algorithm(tmp_path, fmus, ecospy):
    system = export(short(T=12.0), "ssp", tmp_path / "ssp", variant=AFT, fmus=fmus)
    left = set(Path(tempfile.gettempdir()).glob("ecos_ssp_*"))
    cols = run_ecos(system)
    # ecos's unpacked archive does not stay behind in the temporary folder
    assert set(Path(tempfile.gettempdir()).glob("ecos_ssp_*")) == left
    assert len(cols["t"]) == system.steps == 60
    assert all(np.isfinite(v).all() for v in cols.values())
    _fault_happens(cols, onset_row=50)
    # libcosim's algorithm (initialisation, one step of delay per connection) with ecos's
    # clock: bitwise
    ref = run_fixed_step(system, clock_kind="ecos")
    assert np.array_equal(cols["t"], ref["t"])
    assert _max_diff(cols, ref) == 0.0
    assert cols["faults.tau.X"][0] == 4.0 and cols["observer.x_hat.x"][0] == 0.0
    # the clocks differ: ecos steps h = Ts from t_k = t_{k-1} + Ts, libcosim counts
    # nanoseconds (h = 0.19999999999999996 s for some steps, t_50 = 10.0 where ecos has
    # 9.999999999999996); that alone separates ecos from libcosim at 0.2 s
    # (docs/interop.md: up to 7.5e-9 N in tau_cmd over 60 s)
    (t_l, h_l), (t_e, h_e) = clock(0.2, 60, "libcosim"), clock(0.2, 60, "ecos")
    assert set(h_e) == {0.2} and min(h_l) < 0.2 and t_l[50] == 10.0 > t_e[50]


def test_ecos_equals_libcosim_where_the_clocks_agree(tmp_path, fmus, ecospy):
    """Ts = 0.25 s is a binary fraction: both clocks give the same t_k and h."""
    pytest.importorskip("libcosimpy")
    scn = dataclasses.replace(short(T=12.0), Ts=0.25)
    assert clock(0.25, 48, "libcosim") == clock(0.25, 48, "ecos")
    system = export(scn, "ssp", tmp_path / "ssp", variant=AFT, fmus=fmus)
    ecos, lc = run_ecos(system), run_libcosim(system)
    assert len(ecos["t"]) == len(lc["t"]) == system.steps == 48
    assert np.array_equal(ecos["t"], lc["t"])
    _fault_happens(ecos, onset_row=40)
    _fault_happens(lc, onset_row=40)
    assert _max_diff(ecos, lc) <= 1e-9                       # measured: 0 (bitwise)


def test_ecos_cli_runs_the_archive_with_its_parameter_set(tmp_path, fmus, ecospy):
    system = export(short(T=12.0), "ssp", tmp_path / "ssp", variant=AFT, fmus=fmus)
    # the wheel installs binaries/ecos without the executable bit: run a copy
    ecos = tmp_path / "ecos"
    shutil.copy(Path(ecospy.__file__).parent / "binaries" / "ecos", ecos)
    ecos.chmod(ecos.stat().st_mode | stat.S_IXUSR)
    logged = [("faults", f"gamma_true[{i}]") for i in (1, 2, 3)] + [("plant", "eta.x"),
                                                                      ("plant", "eta.psi")]
    config = tmp_path / "CsvConfig.xml"
    config.write_text(
        '<?xml version="1.0" encoding="UTF-8"?>\n<ecos:CsvConfig xmlns:ecos='
        '"http://github.com/Ecos-platform/libecos/resources/schema/CsvConfig.xsd">'
        "<ecos:components>" + "".join(
            f'<ecos:component name="{u}"><ecos:variable name="{v}"/></ecos:component>'
            for u, v in logged) + "</ecos:components></ecos:CsvConfig>\n")
    run = tmp_path / "run"
    run.mkdir()
    cmd = ecos_command(system, ecos, csv=True) + ["--csvConfig", str(config)]
    # the executable finds libtbb.so.12 of the tbb wheel through LD_LIBRARY_PATH
    env = ecos_environment({k: v for k, v in os.environ.items() if not k.startswith("PYTHON")})
    env["TMPDIR"] = str(tmp_path)        # the CLI leaves its unpacked archive in $TMPDIR
    done = subprocess.run(cmd, cwd=run, env=env, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    with open(run / "default.csv", newline="") as fh:
        rows = [{k.strip(): v.strip() for k, v in r.items()}
                for r in csv.DictReader(fh, skipinitialspace=True)]
    assert len(rows) == system.steps + 1                      # after init, then every step
    cli = {f"{u}.{v}": np.array([float(r[f"{u}::{v}[REAL]"]) for r in rows[:-1]])
           for u, v in logged}
    _fault_happens(cli, onset_row=50)
    api = run_ecos(system)
    for name, values in cli.items():                          # the CSV has 6 decimals
        assert np.max(np.abs(values - api[name])) <= 5e-7, name


def test_fmpy_ssp_reads_the_inline_parameter_sets(tmp_path, fmus):
    from fmpy.ssp.ssd import read_ssd

    system = export(short(T=12.0), "ssp", tmp_path / "ssp", variant=AFT, fmus=fmus)
    # fmpy reads the inline parameter sets...
    comps = {c.name: c for c in read_ssd(str(system.path)).system.elements}
    values = {p.name: p.value for p in
              comps["faults"].parameterBindings[0].parameterValues[0].parameters}
    assert values["fault[1].type"] == "loe" and float(values["fault[1].gamma"]) == 0.25


def test_fault_happens_in_fmpy_ssp(tmp_path, fmus):
    """fmpy.ssp applies no parameter set of the archive, but each component's FMU copy
    declares the run's parameters as its start values, which our FMUs start from."""
    from fmpy.ssp.simulation import simulate_ssp

    system = export(short(T=12.0), "ssp", tmp_path / "ssp", variant=AFT, fmus=fmus)
    Ts = system.scenario.Ts
    result = simulate_ssp(str(system.path), stop_time=(system.steps - 0.5) * Ts, step_size=Ts)
    gamma = np.column_stack([result[f"faults.gamma_true[{i}]"] for i in (1, 2, 3)])
    # fmpy's row k holds the outputs after the step from t_k: the step from 10 s (row 50)
    assert (gamma[:50] == 1.0).all() and (gamma[50:] == G5).all()
    assert np.isfinite(result["plant.eta.x"]).all()
    # fmpy's own algorithm: no propagation during initialisation (every input is 0 in
    # the first step), so the plant's first force is 0, not u0 = 4 N as in libcosim
    assert result["faults.tau.X"][0] == 0.0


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
