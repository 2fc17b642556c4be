"""Many FMUs in one process (docs/interop.md, "The native layer").

Each test runs a fresh Python (``sys.executable``) so that ``sys.modules`` starts clean,
and drives the FMUs through ``fmpy.simulate_fmu`` with fmpy's default settings: no stop
time, no step size, no output interval (the FMUs' DefaultExperiment decides). fmpy
extracts every FMU to a new temporary folder, loads its library, simulates, frees the
instance (which unloads the library) and deletes the folder.

* Every FMU, in sorted order, then reversed, then sorted again, in one process: each
  result is bitwise the same FMU's result of the first pass (FMUs that share the
  bundled package, loaded earlier or later, do not change one another). Outputs that
  report wall-clock time (``step_time``, ``solve_time``: described as "wall-clock
  time ...") are the one exception, and are left out of every comparison.
* A host that has imported the project's own ``auvftc`` (pytest has; the child does it
  explicitly): the FMUs still run their bundled copy, loaded as ``auvftc_<16 hex>`` from
  a ``resources/auvftc`` folder; the host's modules stay the host's, no ``auvftc.*``
  module is added, and the results are bitwise those of the clean process.
* After fmpy has deleted the folder of the FMU that first loaded the bundled package, a
  different FMU with the same package (same alias) still works: the bridge re-points the
  package's search path, for subpackages too (``model.faults`` is a new module of the
  already-loaded subpackage ``model``; ``fmi.units`` of ``fmi``).
"""

from __future__ import annotations

import json
import re
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import numpy as np
import pytest

import auvftc
from auvftc.fmi.build import fmu_scripts

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux"),
    reason="runs auvftc's native binary (binaries/linux64)")

NAMES = sorted(s.stem for s in fmu_scripts())
PASSES = (("sorted", NAMES), ("reversed", NAMES[::-1]), ("sorted-again", NAMES))
ALIAS = re.compile(r"auvftc_[0-9a-f]{16}")
TIMEOUT = 600

#: the child's common part: simulate with fmpy's defaults, save the result (.npy)
_COMMON = """
import json, os, sys
from pathlib import Path
import numpy as np
from fmpy import simulate_fmu

fmu_dir, out_dir = Path(sys.argv[1]), Path(sys.argv[2])

def simulate(name, label):
    result = simulate_fmu(str(fmu_dir / f"{name}.fmu"))     # fmpy's defaults
    np.save(out_dir / f"{label}-{name}.npy", result, allow_pickle=False)
    return result

def aliases():
    return sorted(n for n in sys.modules if n.startswith("auvftc_") and "." not in n)
"""

PASSES_CHILD = _COMMON + """
passes = json.loads(sys.argv[3])
for label, names in passes:
    for name in names:
        simulate(name, label)
print(json.dumps({"aliases": aliases(), "plain_auvftc": "auvftc" in sys.modules}))
"""

HOST_CHILD = _COMMON + """
import auvftc                                   # the host's own package, first
import auvftc.fmi.slave
import auvftc.model.dynamics
host = {n: m for n, m in sys.modules.items() if n == "auvftc" or n.startswith("auvftc.")}
for name in json.loads(sys.argv[3]):
    simulate(name, "host")
after = {n: m for n, m in sys.modules.items() if n == "auvftc" or n.startswith("auvftc.")}
found = aliases()
print(json.dumps({
    "host_file": auvftc.__file__,
    "added": sorted(set(after) - set(host)),
    "replaced": sorted(n for n in host if after.get(n) is not host[n]),
    "aliases": {a: sys.modules[a].__file__ for a in found},
    "shares_host_modules": [a for a in found for sub in ("fmi.slave", "model.dynamics")
                            if sys.modules.get(f"{a}.{sub}") is host[f"auvftc.{sub}"]],
}))
"""

REUSE_CHILD = _COMMON + """
def snapshot():
    (alias,) = aliases()
    root = sys.modules[alias].__path__[0]
    subs = {n[len(alias) + 1:]: m for n, m in sys.modules.items() if n.startswith(alias + ".")}
    return {"alias": alias, "root": root, "root_exists": os.path.isdir(root),
            "modules": sorted(subs),
            "files": {k: getattr(m, "__file__", None) for k, m in subs.items()},
            "paths": {k: list(m.__path__) for k, m in subs.items()
                      if getattr(m, "__path__", None) is not None}}

out = []
for name in json.loads(sys.argv[3]):
    result = simulate(name, "reuse")
    out.append(dict(snapshot(), name=name, rows=len(result)))
print(json.dumps(out))
"""


# three passes over every FMU with fmpy's default experiment take 20-45 s
pytestmark = pytest.mark.slow


def run_child(code: str, fmu_dir: Path, out_dir: Path, arg) -> object:
    """Run ``code`` in a fresh Python; its last stdout line is JSON."""
    out_dir.mkdir(parents=True, exist_ok=True)
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(code), str(fmu_dir),
                           str(out_dir), json.dumps(arg)],
                          capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 0, (
        f"child exited with {proc.returncode}\nstdout:\n{proc.stdout[-4000:]}\n"
        f"stderr:\n{proc.stderr[-4000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def load(out_dir: Path, label: str, name: str) -> np.ndarray:
    return np.load(out_dir / f"{label}-{name}.npy", allow_pickle=False)


def wall_clock(fmu: Path) -> set[str]:
    """Outputs that report wall-clock time (solver and step timings): they differ from
    run to run by nature, so they are left out of the bitwise comparisons."""
    from fmpy import read_model_description
    return {v.name for v in read_model_description(str(fmu)).modelVariables
            if (v.description or "").startswith("wall-clock time")}


def same_bits(a: np.ndarray, b: np.ndarray, skip: set[str]) -> bool:
    """Same columns, and bitwise the same values in every column not in ``skip``."""
    return (a.dtype == b.dtype and a.shape == b.shape and
            all(a[c].tobytes() == b[c].tobytes() for c in a.dtype.names if c not in skip))


def bundled_alias(fmu: Path) -> str:
    """The ``package=`` line of the FMU's resources/auvftc-python.txt."""
    with zipfile.ZipFile(fmu) as z:
        text = z.read("resources/auvftc-python.txt").decode()
    return next(line.split("=", 1)[1] for line in text.splitlines()
                if line.startswith("package="))


@pytest.fixture(scope="module")
def passes(fmu_dir, tmp_path_factory):
    """Three passes over every FMU in one clean process: (report, folder of results)."""
    from fmpy import read_model_description
    for name in NAMES:
        # the premise of "fmpy's defaults": without a DefaultExperiment fmpy would
        # simulate 1 s with 500 output points instead of the units' own experiment
        md = read_model_description(str(fmu_dir / f"{name}.fmu"))
        assert md.defaultExperiment is not None and md.defaultExperiment.stopTime, name
    out = tmp_path_factory.mktemp("passes")
    report = run_child(PASSES_CHILD, fmu_dir, out, [[label, names] for label, names in PASSES])
    return report, out


def test_every_fmu_sorted_reversed_sorted_in_one_process(passes, fmu_dir):
    report, out = passes
    from fmpy import read_model_description
    for name in NAMES:
        first = load(out, "sorted", name)
        de = read_model_description(str(fmu_dir / f"{name}.fmu")).defaultExperiment
        # the DefaultExperiment's grid, and outputs that moved (not an idle FMU)
        assert first["time"][-1] == pytest.approx(float(de.stopTime)), name
        assert len(first) == round(float(de.stopTime) / float(de.stepSize)) + 1, name
        assert all(np.isfinite(first[c]).all() for c in first.dtype.names), name
        skip = wall_clock(fmu_dir / f"{name}.fmu")
        assert skip <= set(first.dtype.names) and len(skip) < len(first.dtype.names) - 1
        for label in ("reversed", "sorted-again"):
            assert same_bits(load(out, label, name), first, skip), (
                f"{name}: {label} pass differs")
    # one bundled package for all, and it never registered itself as plain 'auvftc'
    assert len(report["aliases"]) == 1 and ALIAS.fullmatch(report["aliases"][0])
    assert not report["plain_auvftc"]


def test_host_with_its_own_auvftc_gets_bundled_copies(passes, fmu_dir, tmp_path):
    _, first_pass = passes
    report = run_child(HOST_CHILD, fmu_dir, tmp_path / "out", NAMES)
    # the host's package is the project's own, untouched, and nothing joined it
    assert Path(report["host_file"]) == Path(auvftc.__file__)
    assert report["added"] == [] and report["replaced"] == []
    # the FMUs ran their bundled package under its private name, from resources/
    expected = {bundled_alias(fmu_dir / f"{name}.fmu") for name in NAMES}
    assert set(report["aliases"]) == expected and len(expected) == 1
    (alias, init), = report["aliases"].items()
    assert ALIAS.fullmatch(alias)
    init = Path(init)
    assert (init.name, init.parent.name, init.parent.parent.name) == (
        "__init__.py", "auvftc", "resources")
    assert not str(init).startswith(str(Path(auvftc.__file__).parent))
    assert report["shares_host_modules"] == []
    # and they compute what they compute in a process without the host's auvftc
    for name in NAMES:
        assert same_bits(load(tmp_path / "out", "host", name),
                         load(first_pass, "sorted", name),
                         wall_clock(fmu_dir / f"{name}.fmu")), name


def test_same_package_after_first_fmu_folder_is_deleted(passes, fmu_dir, tmp_path):
    _, first_pass = passes
    order = ["AUVPlant", "ActuatorFaults", "KalmanFilter"]
    first, second, third = run_child(REUSE_CHILD, fmu_dir, tmp_path / "out", order)
    # one package (same content, same alias) for the three FMUs
    assert first["alias"] == second["alias"] == third["alias"]
    assert first["alias"] == bundled_alias(fmu_dir / "ActuatorFaults.fmu")
    # fmpy deleted the folder each simulation loaded from; the next FMU re-pointed it
    assert not first["root_exists"] and first["root"] != second["root"] != third["root"]
    # the premise: the later FMUs need modules the first did not load, inside
    # subpackages it did load (their __path__ pointed at the deleted folder)
    assert {"model", "fmi"} <= set(first["modules"])
    assert "model.faults" not in first["modules"] and "model.faults" in second["modules"]
    assert "fmi.units" not in second["modules"] and "fmi.units" in third["modules"]
    assert second["files"]["model.faults"].startswith(second["root"])
    assert third["files"]["fmi.units"].startswith(third["root"])
    # every package's search path moved with the top-level one
    for snap in (second, third):
        for sub, paths in snap["paths"].items():
            assert paths and all(p.startswith(snap["root"]) for p in paths), (sub, paths)
    # and each computed what it computes in a fresh process
    for name in order:
        assert same_bits(load(tmp_path / "out", "reuse", name),
                         load(first_pass, "sorted", name),
                         wall_clock(fmu_dir / f"{name}.fmu")), name
