"""The standalone C FMUs (auvftc build --standalone) in the hosts a user without Python has:

1. the win64 DLL, stepped by the plain C host (tests/c/fmi2_host.c) cross-compiled for
   Windows with zig cc and run under wine, gives the linux64 .so's outputs (the same host
   source compiled with gcc, the same inputs, the same rollback through a serialised
   state) to 1e-12 relative (1e-12 absolute for outputs that are zero up to rounding):
   the two C runtimes' libm differ in the last bit for some arguments;
2. a host on another platform compiles the FMU from its sources/: fmpy's own builder
   (cmake over <SourceFiles>) on the unzipped FMU without binaries/ gives the shipped
   binary's results;
3. fmpy's validation and the FMU Manipulation Toolbox's ``fmutool -check`` find nothing,
   each archive stays small, holds no Python and its binaries need only the C runtime
   (libc and libm; KERNEL32 and the Universal CRT);
4. the interface is the Python FMU's: the same model name, variables, units, defaults and
   model structure, so a standalone FMU replaces its Python FMU in any model;
5. ``fmpy.simulate_fmu(path)`` with no arguments runs the DefaultExperiment, and several
   standalone and Python FMUs in one process step as each does alone.

Every unit of auvftc.standalone.STANDALONE_UNITS is covered (the parametrisation reads
the registry).
"""

from __future__ import annotations

import importlib.util
import json
import math
import os
import re
import shutil
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
import zipfile
from pathlib import Path

import numpy as np
import pytest

from auvftc.standalone import STANDALONE_UNITS
from system_tools import require_tool

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="the standalone host tests need Linux "
                                       "(binaries/linux64, wine for win64)")

UNITS = list(STANDALONE_UNITS)
HERE = Path(__file__).resolve().parent
HOST_SOURCE = HERE / "c" / "fmi2_host.c"
TS = 0.2
STEPS = 30
ROLLBACK = 10
#: the largest relative difference allowed between two builds of the same C sources
#: (another compiler, another C runtime's libm: the Windows sin, cos, exp, pow differ
#: from glibc's in the last bit for some arguments, and an iterative solver carries that)
REL = 1e-12
#: below this magnitude (SI units) an output is zero up to rounding (e.g. the constraint
#: violation of a feasible plan, ~1e-13) and has no relative accuracy to compare
ATOL = 1e-12
MAX_FMU_BYTES = 1_000_000
WINE_TIMEOUT = 300          # s; the first start in a fresh prefix creates it (~5 s)


def value(name: str, k: int, i: int) -> float:
    """The deterministic, unit-appropriate input sequence of tests/test_c_host.py."""
    if name.startswith(("tau", "u.")):
        return 80.0 * math.sin(0.3 * k + i)
    if name.startswith("gamma"):
        return 0.8 + 0.2 * math.cos(0.2 * k + i)
    if name.startswith("Pw_diag"):                  # variances of gamma_hat: >= 0
        return 1e-4 * (1.0 + math.sin(0.2 * k + i))
    return 0.5 * math.sin(0.1 * k + i)


def compared_outputs(md) -> list:
    """The Real outputs a rerun must reproduce: all but the wall-clock measurements
    (solve_time, step_time), which differ between runs by nature."""
    return [v for v in md.modelVariables if v.causality == "output" and v.type == "Real"
            and not v.name.endswith(("solve_time", "step_time"))]


def real_inputs(md) -> list:
    return [v for v in md.modelVariables if v.causality == "input" and v.type == "Real"]


def max_rel_diff(a: np.ndarray, b: np.ndarray) -> float:
    """max |a - b| / max(|a|, |b|) over the elements (0 where they are equal)."""
    scale = np.maximum(np.abs(a), np.abs(b))
    diff = np.abs(a - b)
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.where(diff == 0.0, 0.0, diff / scale)
    return float(rel.max()) if rel.size else 0.0


def differences(got: np.ndarray, reference: np.ndarray, outs: list) -> str:
    """The outputs that differ: name, largest absolute and relative difference."""
    lines = []
    for j, v in enumerate(outs):
        a, b = got[:, j], reference[:, j]
        if not np.array_equal(a, b):
            lines.append(f"{v.name}: abs {np.abs(a - b).max():.3g}, "
                         f"rel {max_rel_diff(a, b):.3g}")
    return "; ".join(lines)


def same_to_rounding(got: np.ndarray, reference: np.ndarray) -> bool:
    """|got - reference| <= REL * max(|got|, |reference|) + ATOL everywhere."""
    scale = np.maximum(np.abs(got), np.abs(reference))
    return bool((np.abs(got - reference) <= REL * scale + ATOL).all())


class Unzipped:
    """A standalone FMU unzipped; the C host's unit specification and its stdin."""

    def __init__(self, fmu: Path, dest: Path):
        from fmpy import read_model_description
        self.fmu = fmu
        self.md = read_model_description(str(fmu))
        self.model_id, self.guid = self.md.coSimulation.modelIdentifier, self.md.guid
        self.ins = real_inputs(self.md)
        self.outs = compared_outputs(self.md)
        self.inputs = np.array([[value(v.name, k, i) for i, v in enumerate(self.ins)]
                                for k in range(STEPS)]).reshape(STEPS, len(self.ins))
        self.dir = dest / self.model_id
        if not self.dir.exists():
            with zipfile.ZipFile(fmu) as zf:
                zf.extractall(self.dir)

    def spec(self, unzipdir: str, rollback: int | None = ROLLBACK) -> list[str]:
        return ([unzipdir, self.model_id, self.guid, str(len(self.ins)),
                 *[str(v.valueReference) for v in self.ins], str(len(self.outs)),
                 *[str(v.valueReference) for v in self.outs]]
                + ([str(rollback)] if rollback is not None else []))

    @property
    def windows_dir(self) -> str:
        """The unzipped folder as wine's Windows programs see it (drive Z: is /)."""
        return "Z:" + self.dir.as_posix()


def host_arguments(units: list[Unzipped], windows: bool) -> tuple[list[str], str]:
    """``H STEPS UNIT -- UNIT ...`` and the stdin (per step, every unit's inputs)."""
    args = [repr(TS), str(STEPS)]
    for n, unit in enumerate(units):
        args += (["--"] if n else []) + unit.spec(unit.windows_dir if windows
                                                  else str(unit.dir))
    stdin = "".join(" ".join(repr(float(x)) for unit in units for x in unit.inputs[k]) + "\n"
                    for k in range(STEPS))
    return args, stdin


def parse(stdout: str) -> np.ndarray:
    return np.array([[float(x) for x in line.split()] for line in stdout.splitlines()
                     if line.strip()])


@pytest.fixture(scope="module")
def unzipped(standalone_dir, tmp_path_factory):
    dest = tmp_path_factory.mktemp("standalone_hosts")
    return {name: Unzipped(standalone_dir / f"{name}.fmu", dest) for name in UNITS}


# ---- 1. win64 under wine ----------------------------------------------------------------

@pytest.fixture(scope="module")
def linux_host(tmp_path_factory):
    gcc = require_tool("gcc", "compiles the C host tests/c/fmi2_host.c")
    exe = tmp_path_factory.mktemp("linux_host") / "fmi2_host"
    run = subprocess.run([gcc, "-O1", "-Wall", "-Wextra", "-Werror", "-o", str(exe),
                          str(HOST_SOURCE), "-ldl", "-lpthread"], capture_output=True,
                         text=True)
    assert run.returncode == 0, run.stderr
    return exe


def _require_ziglang(why: str) -> None:
    if importlib.util.find_spec("ziglang") is None:
        pytest.skip(f"the 'ziglang' package is not installed (pip install ziglang): {why}")


@pytest.fixture(scope="session")
def windows_host(tmp_path_factory):
    """tests/c/fmi2_host.c cross-compiled for win64 with zig cc, once per session."""
    _require_ziglang("the test cross-compiles the C host for Windows")
    from auvftc import clib
    exe = tmp_path_factory.mktemp("windows_host") / "fmi2_host.exe"
    # the cache the standalone build fills: zig compiles its Windows C runtime there
    # once (about a minute), later compilations take a second
    cache = str(clib.cache_dir() / "zig")
    env = {**os.environ, "ZIG_GLOBAL_CACHE_DIR": cache, "ZIG_LOCAL_CACHE_DIR": cache}
    run = subprocess.run([sys.executable, "-m", "ziglang", "cc", "-target", "x86_64-windows-gnu",
                          "-O2", "-Wall", "-Wextra", "-Werror", "-o", str(exe),
                          str(HOST_SOURCE)], capture_output=True, text=True, env=env,
                         timeout=600)
    assert run.returncode == 0, run.stderr
    return exe


@pytest.fixture(scope="session")
def wine(tmp_path_factory, windows_host):
    """``(wine, env)``: wine with a prefix of its own in a session folder, created by a
    first start of the host (its usage message, exit status 1)."""
    wine = require_tool("wine", "runs the win64 C host and the standalone FMUs' DLLs")
    prefix = tmp_path_factory.mktemp("wineprefix")
    env = {**os.environ, "WINEPREFIX": str(prefix), "WINEDEBUG": "-all"}
    start = time.perf_counter()
    first = subprocess.run([wine, str(windows_host)], capture_output=True, text=True,
                           env=env, timeout=WINE_TIMEOUT)
    elapsed = time.perf_counter() - start
    assert first.returncode == 1 and "usage:" in first.stderr, (
        f"wine could not start the host (exit {first.returncode}):\n{first.stderr[-3000:]}")
    print(f"wine: prefix created and the host started in {elapsed:.1f} s")
    return wine, env


def run_linux(host: Path, units: list[Unzipped]) -> subprocess.CompletedProcess:
    args, stdin = host_arguments(units, windows=False)
    return subprocess.run([str(host), *args], input=stdin, capture_output=True, text=True,
                          timeout=300)


def run_wine(wine, host: Path, units: list[Unzipped]) -> subprocess.CompletedProcess:
    program, env = wine
    args, stdin = host_arguments(units, windows=True)
    return subprocess.run([program, str(host), *args], input=stdin, capture_output=True,
                          text=True, env=env, timeout=WINE_TIMEOUT)


def _require_win64(unit: Unzipped) -> None:
    if not (unit.dir / "binaries" / "win64" / f"{unit.model_id}.dll").exists():
        _require_ziglang("the standalone FMUs were built without a win64 binary")
        pytest.fail(f"{unit.fmu.name} has no binaries/win64/{unit.model_id}.dll although "
                    "ziglang is installed")


def _check_host_run(result, units: list[Unzipped]) -> np.ndarray:
    assert result.returncode == 0, result.stderr[-3000:]
    for unit in units:
        assert f"{unit.model_id}: FMI version 2.0" in result.stderr
        assert f"{unit.model_id}: rollback from step {ROLLBACK} identical" in result.stderr
    assert "all units terminated and freed" in result.stderr
    got = parse(result.stdout)
    assert got.shape == (STEPS, sum(len(u.outs) for u in units)), result.stdout[-2000:]
    assert np.isfinite(got).all()
    return got


@pytest.mark.slow
@pytest.mark.parametrize("name", UNITS)
def test_win64_binary_under_wine_steps_like_linux64(linux_host, windows_host, wine,
                                                    unzipped, name):
    unit = unzipped[name]
    _require_win64(unit)
    reference = _check_host_run(run_linux(linux_host, [unit]), [unit])
    start = time.perf_counter()
    result = run_wine(wine, windows_host, [unit])
    elapsed = time.perf_counter() - start
    got = _check_host_run(result, [unit])
    print(f"{name}: win64 vs linux64 bitwise {np.array_equal(got, reference)}, "
          f"{differences(got, reference, unit.outs) or 'no output differs'}; "
          f"wine run {elapsed:.2f} s")
    assert same_to_rounding(got, reference), (
        f"{name}: win64 and linux64 differ: {differences(got, reference, unit.outs)}")


@pytest.mark.slow
def test_every_win64_binary_in_one_windows_process(linux_host, windows_host, wine, unzipped):
    """All standalone DLLs loaded into one Windows process and stepped in turn: each gives
    what it gives alone on linux64."""
    units = [unzipped[n] for n in UNITS]
    for unit in units:
        _require_win64(unit)
    reference = _check_host_run(run_linux(linux_host, units), units)
    got = _check_host_run(run_wine(wine, windows_host, units), units)
    outs = [v for unit in units for v in unit.outs]
    assert same_to_rounding(got, reference), differences(got, reference, outs)


# ---- 2. rebuilt from sources/ by fmpy's builder -----------------------------------------

def _cmake_on_path(monkeypatch) -> None:
    """fmpy's builder runs ``cmake`` from PATH; the pip package installs it next to this
    Python, which is not on PATH when the tests run without an activated venv."""
    if shutil.which("cmake") is None and (Path(sys.executable).parent / "cmake").exists():
        monkeypatch.setenv("PATH", f"{Path(sys.executable).parent}{os.pathsep}"
                                   f"{os.environ.get('PATH', '')}")
    require_tool("cmake", "builds the FMU's sources/ with fmpy's builder (pip install cmake)")


def rebuild_from_sources(fmu: Path, work: Path) -> Path:
    """The FMU unzipped, its binaries/ deleted and compiled again from sources/ by fmpy:
    returns what fmpy then simulates (the folder, or with an older fmpy the FMU file)."""
    unzipdir = work / fmu.stem
    with zipfile.ZipFile(fmu) as zf:
        zf.extractall(unzipdir)
    shutil.rmtree(unzipdir / "binaries")
    try:
        from fmpy.build import build_platform_binary
    except ImportError:                           # fmpy before build_platform_binary
        from fmpy.util import compile_platform_binary
        stripped = work / fmu.name
        with zipfile.ZipFile(stripped, "w", zipfile.ZIP_DEFLATED) as zf:
            for path in sorted(unzipdir.rglob("*")):
                if path.is_file():
                    zf.write(path, path.relative_to(unzipdir).as_posix())
        compile_platform_binary(str(stripped))
        return stripped
    build_dir = work / "cmake"
    build_dir.mkdir()
    build_platform_binary(unzipdir.resolve(), build_dir=build_dir)   # cmake: absolute paths
    return unzipdir


def fmpy_run(target, md, stop_time: float = STEPS * TS) -> np.ndarray:
    """fmpy.simulate_fmu over STEPS steps of TS with the inputs of value(); the compared
    outputs as a (steps + 1) x n array."""
    from fmpy import simulate_fmu
    ins = real_inputs(md)
    outs = [v.name for v in compared_outputs(md)]
    times = np.arange(STEPS + 1) * TS
    signals = np.array([tuple([t] + [value(v.name, k, i) for i, v in enumerate(ins)])
                        for k, t in enumerate(times)],
                       dtype=[("time", np.float64)] + [(v.name, np.float64) for v in ins])
    result = simulate_fmu(str(target), stop_time=stop_time, output_interval=TS,
                          input=signals if ins else None, output=outs,
                          model_description=md)
    return np.column_stack([result[name] for name in outs])


@pytest.mark.slow
@pytest.mark.parametrize("name", UNITS)
def test_rebuilt_from_sources_by_fmpy_gives_the_shipped_results(standalone_dir, tmp_path,
                                                                 monkeypatch, name):
    from fmpy import read_model_description
    require_tool("gcc", "compiles the FMU's sources/ (cmake's C compiler)")
    _cmake_on_path(monkeypatch)
    fmu = standalone_dir / f"{name}.fmu"
    md = read_model_description(str(fmu))
    rebuilt = rebuild_from_sources(fmu, tmp_path)
    if rebuilt.is_dir():
        from fmpy import platform
        assert (rebuilt / "binaries" / platform / f"{name}.so").exists()
    shipped = fmpy_run(fmu, md)
    again = fmpy_run(rebuilt, md)
    assert shipped.shape == again.shape and np.isfinite(again).all()
    bitwise = np.array_equal(again, shipped)
    outs = compared_outputs(md)
    print(f"{name}: rebuilt from sources vs shipped: bitwise {bitwise} "
          f"{differences(again, shipped, outs)}")
    # the same libm, but another compiler's flags (cmake's Release -O3, the default
    # floating-point contraction) may round differently where the CPU has fused
    # multiply-add: equal to rounding, not necessarily bit for bit
    assert same_to_rounding(again, shipped), (
        f"{name}: the rebuilt binary differs: {differences(again, shipped, outs)}")


# ---- 3. validators, size, what the archive holds and needs ------------------------------

@pytest.mark.parametrize("name", UNITS)
def test_fmpy_validation_finds_no_problem(standalone_dir, name):
    from fmpy.validation import validate_fmu
    assert validate_fmu(str(standalone_dir / f"{name}.fmu")) == []


@pytest.mark.parametrize("name", UNITS)
def test_fmutool_check_reports_nothing(standalone_dir, name):
    """``fmutool -input X.fmu -check`` (schema and FMI-2 semantic checks), as
    tests/test_fmu_metadata.py runs it on the Python FMUs."""
    pytest.importorskip("fmu_manipulation_toolbox")
    run = "from fmu_manipulation_toolbox.cli.fmutool import fmutool; fmutool()"
    proc = subprocess.run([sys.executable, "-c", run, "-input",
                           str(standalone_dir / f"{name}.fmu"), "-check"],
                          capture_output=True, text=True, timeout=120, check=False)
    report = proc.stdout + proc.stderr
    assert proc.returncode == 0, f"{name}: fmutool -check failed:\n{report}"
    assert "compliant with FMI-2.0" in report, report
    assert "No semantic error" in report, report
    assert not re.search(r"^(ERROR|WARNING|CRITICAL)", report, re.MULTILINE), report


@pytest.mark.parametrize("name", UNITS)
def test_archive_is_small_and_holds_no_python(standalone_dir, name):
    fmu = standalone_dir / f"{name}.fmu"
    size = fmu.stat().st_size
    print(f"{name}.fmu: {size} bytes")
    assert size <= MAX_FMU_BYTES, f"{name}.fmu is {size} bytes"
    with zipfile.ZipFile(fmu) as zf:
        names = zf.namelist()
        root = ET.fromstring(zf.read("modelDescription.xml"))
    python_files = [n for n in names if n.lower().endswith((".py", ".pyc", ".pyo", ".pyd"))
                    or "site-packages" in n or "__pycache__" in n]
    assert not python_files, python_files
    assert f"binaries/linux64/{name}.so" in names
    assert root.find("CoSimulation").get("needsExecutionTool") == "false"


def _needed(readelf: str, so: Path) -> list[str]:
    out = subprocess.run([readelf, "-d", str(so)], capture_output=True, text=True,
                         check=True).stdout
    return re.findall(r"\(NEEDED\)\s+Shared library: \[([^\]]+)\]", out)


def _dll_imports(objdump: str, dll: Path) -> list[str]:
    out = subprocess.run([objdump, "-p", str(dll)], capture_output=True, text=True,
                         check=True).stdout
    return re.findall(r"DLL Name: (\S+)", out)


@pytest.mark.parametrize("name", UNITS)
def test_linux64_binary_needs_only_libc_and_libm(unzipped, name):
    readelf = require_tool("readelf", "lists the linux64 binary's NEEDED libraries")
    needed = _needed(readelf, unzipped[name].dir / "binaries" / "linux64" / f"{name}.so")
    assert "libc.so.6" in needed
    assert set(needed) <= {"libc.so.6", "libm.so.6"}, needed
    assert not any("python" in lib.lower() for lib in needed), needed


@pytest.mark.parametrize("name", UNITS)
def test_win64_binary_imports_only_kernel32_and_the_universal_crt(unzipped, name):
    unit = unzipped[name]
    _require_win64(unit)
    objdump = require_tool("objdump", "lists the win64 binary's imported DLLs")
    imports = _dll_imports(objdump, unit.dir / "binaries" / "win64" / f"{name}.dll")
    assert imports, "objdump found no import table"
    unexpected = [d for d in imports if d.upper() != "KERNEL32.DLL"
                  and not re.fullmatch(r"api-ms-win-crt-[a-z]+-l\d+-\d+-\d+\.dll", d.lower())]
    assert not unexpected, f"{name}.dll imports {unexpected} (all: {imports})"
    assert not any("python" in d.lower() for d in imports), imports


# ---- 4. the Python FMU's interface ------------------------------------------------------

def _description(fmu: Path) -> ET.Element:
    with zipfile.ZipFile(fmu) as zf:
        return ET.fromstring(zf.read("modelDescription.xml"))


def _variables(root: ET.Element) -> list[tuple]:
    """Per ScalarVariable: its attributes, its type and the type element's attributes
    (unit, start, ...), in document order (the order fixes the ModelStructure indices)."""
    rows = []
    for sv in root.iter("ScalarVariable"):
        kind = next(iter(sv))
        rows.append((sv.get("name"), dict(sv.attrib), kind.tag, dict(kind.attrib)))
    return rows


def _canonical(node: ET.Element | None) -> str | None:
    """An element as text, independent of indentation."""
    if node is None:
        return None
    node = ET.fromstring(ET.tostring(node))
    for element in node.iter():
        element.text = (element.text or "").strip() or None
        element.tail = None
    return ET.tostring(node, encoding="unicode")


@pytest.mark.parametrize("name", UNITS)
def test_standalone_interface_is_the_python_fmus(standalone_dir, fmu_path, name):
    standalone = _description(standalone_dir / f"{name}.fmu")
    python = _description(fmu_path(name))
    for key in ("modelName", "fmiVersion", "variableNamingConvention", "description"):
        assert standalone.get(key) == python.get(key), key
    assert (standalone.find("CoSimulation").get("modelIdentifier")
            == python.find("CoSimulation").get("modelIdentifier"))
    ours, theirs = _variables(standalone), _variables(python)
    assert [r[0] for r in ours] == [r[0] for r in theirs]
    for mine, reference in zip(ours, theirs):
        assert mine == reference, f"{name}.{mine[0]}: {mine[1:]} != {reference[1:]}"
    for section in ("DefaultExperiment", "UnitDefinitions", "TypeDefinitions",
                    "ModelStructure"):
        assert _canonical(standalone.find(section)) == _canonical(python.find(section)), section


# ---- 5. fmpy's defaults; several FMUs in one process ------------------------------------

@pytest.mark.parametrize("name", UNITS)
def test_simulate_fmu_without_arguments_runs_the_default_experiment(standalone_dir, name):
    from fmpy import read_model_description, simulate_fmu
    fmu = str(standalone_dir / f"{name}.fmu")
    experiment = read_model_description(fmu).defaultExperiment
    start, stop, step = (float(experiment.startTime), float(experiment.stopTime),
                         float(experiment.stepSize))
    assert (start, stop, step) == (0.0, 60.0, 0.2)      # the Python FMUs' experiment
    result = simulate_fmu(fmu)
    assert len(result) == round((stop - start) / step) + 1
    assert result["time"][0] == start and result["time"][-1] == pytest.approx(stop, abs=1e-9)
    assert np.allclose(np.diff(result["time"]), step, rtol=0, atol=1e-9)
    # the same run as with the experiment spelt out: nothing else was defaulted
    explicit = simulate_fmu(fmu, start_time=start, stop_time=stop, output_interval=step)
    assert result.dtype.names == explicit.dtype.names
    for field in result.dtype.names:
        if not field.endswith(("solve_time", "step_time")):     # wall-clock times
            assert np.array_equal(result[field], explicit[field]), field
    assert all(np.isfinite(result[f]).all() for f in result.dtype.names
               if result.dtype[f].kind == "f")


def step_together(paths: list[str], steps: int = STEPS) -> list[list[list[float]]]:
    """Every FMU of ``paths`` instantiated in this process at once and stepped in turn
    (fmpy, through auvftc.fmi.host), with the inputs of value(); per FMU its compared
    outputs after each step."""
    from auvftc.fmi.host import OK, FMUInstance
    instances = []
    try:
        for n, path in enumerate(paths):
            inst = FMUInstance(path, f"unit{n}")
            instances.append(inst)
            assert inst.initialize() == OK, inst.messages()
        plan = [(inst, [v.valueReference for v in real_inputs(inst.model_description)],
                 [v.name for v in real_inputs(inst.model_description)],
                 [v.valueReference for v in compared_outputs(inst.model_description)])
                for inst in instances]
        rows: list[list[list[float]]] = [[] for _ in paths]
        for k in range(steps):
            for n, (inst, vin, names, vout) in enumerate(plan):
                if vin:
                    inst.set_reals(vin, [value(v, k, i) for i, v in enumerate(names)])
                assert inst.do_step(TS, k * TS) == OK, inst.messages()
                rows[n].append(list(inst.get_reals(vout)))
        return rows
    finally:
        for inst in instances:
            inst.terminate()


_ALONE = ("import json, sys; sys.path.insert(0, sys.argv[1]); "
          "from test_standalone_hosts import step_together; "
          "print(json.dumps(step_together([sys.argv[2]])))")


def run_alone(path: Path) -> np.ndarray:
    """step_together of one FMU in a fresh Python process (nothing else loaded)."""
    proc = subprocess.run([sys.executable, "-c", _ALONE, str(HERE), str(path)],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr[-3000:]
    return np.array(json.loads(proc.stdout.splitlines()[-1])[0])


@pytest.mark.slow
def test_standalone_and_python_fmus_in_one_process_step_as_alone(standalone_dir, fmu_path):
    """Each standalone FMU together with the Python FMU of the same unit (the same model
    identifier, so the same library name and the same exported fmi2* names) in this
    process: the outputs of each are bitwise those it gives alone in a fresh process."""
    paths = [standalone_dir / f"{n}.fmu" for n in UNITS] + [fmu_path(n) for n in UNITS]
    together = step_together([str(p) for p in paths])
    for path, rows in zip(paths, together):
        alone = run_alone(path)
        got = np.array(rows)
        assert got.shape == alone.shape, path
        assert np.array_equal(got, alone), (
            f"{path}: max relative difference {max_rel_diff(got, alone):.3g} with the "
            "other FMUs in the process")
