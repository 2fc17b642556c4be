"""auvftc build / validate / catalogue / run through the command line."""

import csv
import html
import re
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

from auvftc.fmi import catalogue
from auvftc.fmi.build import fmu_scripts, validate_all
from auvftc.paths import CATALOGUE_DOC, ROOT
from auvftc.cli import main


def test_validate_passes_on_every_fmu(fmu_dir, capsys):
    results = validate_all(fmu_dir)
    assert results and all(problems == [] for problems in results.values()), results
    assert main(["validate", "--dir", str(fmu_dir)]) == 0
    out = capsys.readouterr().out
    assert "AUVPlant" in out and "ActuatorFaults" in out


def test_validate_fails_on_a_missing_or_broken_fmu(tmp_path, fmu_dir, capsys):
    assert main(["validate", "--dir", str(tmp_path)]) == 1   # nothing built there
    assert "not built" in capsys.readouterr().out
    broken = tmp_path / "AUVPlant.fmu"
    broken.write_bytes(b"not a zip")
    assert validate_all(tmp_path)["AUVPlant"]


def test_docs_catalogue_matches_built_model_descriptions(fmu_dir):
    doc = CATALOGUE_DOC.read_text()
    assert catalogue.embedded(doc) == catalogue.catalogue(fmu_dir).strip("\n") + "\n", (
        "docs/fmus.md catalogue is stale: run 'auvftc catalogue --write'")


def test_fmu_is_self_contained(fmu_dir, tmp_path):
    """The FMU runs in a process where no ``auvftc`` is importable at all: it loads the
    copy in its own resources, under its private name (never as ``auvftc``)."""
    script = textwrap.dedent(f"""
        import sys, importlib.abc
        class Block(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path, target=None):
                if name == 'auvftc' or name.startswith('auvftc.'):
                    raise ImportError('no auvftc in this process')
                return None
        sys.path = [p for p in sys.path if p.rstrip('/') not in ('{ROOT}', '{ROOT / "src"}')]
        sys.meta_path = [f for f in sys.meta_path if 'editable' not in repr(f).lower()]
        sys.meta_path.insert(0, Block())
        import fmpy
        from fmpy import extract, read_model_description
        from fmpy.fmi2 import FMU2Slave
        fmu = '{fmu_dir / "AUVPlant.fmu"}'
        d = extract(fmu, '{tmp_path / "x"}')
        md = read_model_description(fmu)
        s = FMU2Slave(guid=md.guid, unzipDirectory=d,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName='p')
        s.instantiate(); s.setupExperiment(startTime=0)
        s.enterInitializationMode(); s.exitInitializationMode()
        vr = {{v.name: v.valueReference for v in md.modelVariables}}
        s.setReal([vr['tau.X']], [100.0]); s.doStep(0.0, 0.2)
        loaded = sorted(n for n in sys.modules if n.split('.')[0].startswith('auvftc'))
        root = sys.modules[loaded[0].split('.')[0]]
        print(root.__name__, root.__file__)
        print(s.getReal([vr['nu.u']])[0])
        s.terminate(); s.freeInstance()
    """)
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stderr
    alias, origin, speed = proc.stdout.split()
    assert alias.startswith("auvftc_") and len(alias) == len("auvftc_") + 16
    assert origin == str(tmp_path / "x" / "resources" / "auvftc" / "__init__.py")
    # the bundled copy computes what the source tree does: one 0.2 s step from rest
    # under X = 100 N (0.0920 m/s; printed with repr, so compared exactly)
    from auvftc.model.plant import Plant, PlantConfig
    from auvftc.model.vehicle import load_vehicle
    plant = Plant(load_vehicle(), PlantConfig())
    plant.step([100.0, 0.0, 0.0], 0.2)
    assert float(speed) == plant.x[3]


def test_run_demo_writes_and_never_overwrites(tmp_path, capsys):
    out = tmp_path / "demo"
    assert main(["demo", "--out", str(out)]) == 0
    rows = list(csv.DictReader((out / "demo.csv").open()))
    assert len(rows) == 101 and float(rows[-1]["t"]) == pytest.approx(20.0)
    stamp = (out / "demo.csv").stat().st_mtime_ns
    assert main(["demo", "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert (out / "demo.csv").stat().st_mtime_ns == stamp
    assert main(["demo", "--out", str(out), "--force"]) == 0


def test_build_unknown_unit_is_a_usage_error(capsys):
    assert main(["build", "NoSuchUnit", "--out", "/tmp/never"]) == 2
    assert "NoSuchUnit" in capsys.readouterr().err
    assert not Path("/tmp/never/NoSuchUnit.fmu").exists()


def test_two_builds_of_the_same_tree_are_byte_identical(tmp_path):
    """Reproducible FMUs (SPEC §10): fixed timestamps, sorted entries, no generation
    time, and a GUID that is a hash of the content."""
    from auvftc.fmi.build import build_all
    a = build_all(tmp_path / "a", ["ActuatorFaults"])[0]
    b = build_all(tmp_path / "b", ["ActuatorFaults"])[0]
    assert a.read_bytes() == b.read_bytes()
    md = zipfile.ZipFile(a).read("modelDescription.xml").decode()
    assert "generationDateAndTime" not in md
    from auvftc.fmi import archive
    entries = archive.read_entries(a)
    guid = re.search(r'guid="([^"]+)"', md).group(1)
    assert guid == archive.content_guid(entries)
    entries["resources/models/thesis_code.toml"] += b"\n# changed\n"
    assert archive.content_guid(entries) != guid               # new content, new GUID


def test_every_fmu_documents_itself(fmu_dir):
    for script in fmu_scripts():
        with zipfile.ZipFile(fmu_dir / f"{script.stem}.fmu") as z:
            page = z.read("documentation/index.html").decode()
            md = z.read("modelDescription.xml").decode()
        assert f"<h1>{script.stem}</h1>" in page
        assert html.escape("auvftc's native binary") in page   # which Linux binary
        for name in re.findall(r'<ScalarVariable name="([^"]+)"', md)[:50]:
            assert f"<code>{html.escape(name)}</code>" in page


def test_without_a_compiler_the_fmu_keeps_pythonfmu_binary(tmp_path, monkeypatch):
    import pythonfmu
    from auvftc.fmi import native
    from auvftc.fmi.build import build_all
    monkeypatch.setattr(native, "compiler", lambda: None)
    said: list[str] = []
    fmu = build_all(tmp_path, ["ActuatorFaults"], report=said.append)[0]
    assert said[0] == ("binaries/linux64: pythonfmu's binary: no C compiler found "
                       "(install gcc, or set CC)")
    # the fast-path kernels have their own compiler lookup (auvftc.clib)
    assert len(said) == 2 and said[1].startswith("fast-path kernels: ")
    original = (Path(pythonfmu.__file__).parent / "resources" / "binaries" / "linux64"
                / "libpythonfmu-export.so").read_bytes()
    with zipfile.ZipFile(fmu) as z:
        assert z.read("binaries/linux64/ActuatorFaults.so") == original
        assert html.escape("pythonfmu's binary: no C compiler found") in \
            z.read("documentation/index.html").decode()


def test_concurrent_builds_of_one_unit_never_leave_a_broken_archive(tmp_path):
    """Two processes building the same FMU into one folder (two runs starting at once):
    each archive is finished elsewhere and moved into place whole."""
    cmd = [sys.executable, "-m", "auvftc.cli", "build", "ActuatorFaults", "--out", str(tmp_path)]
    procs = [subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for _ in range(2)]
    for p in procs:
        _, err = p.communicate(timeout=300)
        assert p.returncode == 0, err
    fmu = tmp_path / "ActuatorFaults.fmu"
    assert zipfile.ZipFile(fmu).testzip() is None
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".ActuatorFaults")]
    from auvftc.fmi.build import build_all
    alone = build_all(tmp_path / "alone", ["ActuatorFaults"])[0]
    assert fmu.read_bytes() == alone.read_bytes()
