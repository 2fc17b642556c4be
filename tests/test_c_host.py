"""Native hosts (docs/interop.md): tests/c/fmi2_host.c, compiled with gcc, does what any C/C++
tool does — dlopen each FMU's binaries/linux64/<id>.so, dlsym the fmi2* functions, step,
terminate, free, return from main — started with ``env -i`` (no PYTHONHOME, PYTHONPATH,
LD_PRELOAD, nothing). Our native binary must need nothing else: it finds the Python the
FMU was built with from resources/auvftc-python.txt. Outputs must be bitwise those fmpy
gets, rollback through a serialised state exact, and every exit status 0.
"""

import math
import os
import subprocess
import sys
import sysconfig
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import numpy as np
import pytest

from auvftc.fmi.build import fmu_scripts
from auvftc.fmi.host import OK, FMUInstance
from system_tools import require_tool

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="the C host test needs Linux (binaries/linux64)")

SOURCE = Path(__file__).parent / "c" / "fmi2_host.c"
NAMES = [s.stem for s in fmu_scripts()]
TS = 0.2
STEPS = 15
ROLLBACK = 5
RUNS = 20                   # exit statuses counted per configuration (docs/interop.md)


@pytest.fixture(scope="module", autouse=True)
def gcc():
    """Every test here runs the C host, compiled with gcc (skipped without it; fails
    under CI=true)."""
    return require_tool("gcc", "compiles the C host tests/c/fmi2_host.c")


@pytest.fixture(scope="module")
def host(tmp_path_factory, gcc):
    exe = tmp_path_factory.mktemp("chost") / "fmi2_host"
    result = subprocess.run([gcc, "-O1", "-Wall", "-Wextra", "-Werror", "-o", str(exe),
                             str(SOURCE), "-ldl", "-lpthread"], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return exe


def value(name: str, k: int, i: int) -> float:
    """A deterministic, unit-appropriate input sequence."""
    if name.startswith(("tau", "u.")):
        return 80.0 * math.sin(0.3 * k + i)
    if name.startswith("gamma"):
        return 0.8 + 0.2 * math.cos(0.2 * k + i)
    if name.startswith("Pw_diag"):                  # variances of gamma_hat: >= 0
        return 1e-4 * (1.0 + math.sin(0.2 * k + i))
    return 0.5 * math.sin(0.1 * k + i)


class Case:
    """One FMU unzipped, its Real inputs and outputs, and its inputs over STEPS steps."""

    def __init__(self, fmu: Path, tmp: Path):
        from fmpy import read_model_description
        self.fmu = fmu
        md = read_model_description(str(fmu))
        self.model_id, self.guid = md.coSimulation.modelIdentifier, md.guid
        self.ins = [v for v in md.modelVariables if v.causality == "input" and v.type == "Real"]
        self.outs = [v for v in md.modelVariables if v.causality == "output"
                     and v.type == "Real" and not v.name.endswith(("solve_time", "step_time"))]
        self.inputs = np.array([[value(v.name, k, i) for i, v in enumerate(self.ins)]
                                for k in range(STEPS)]).reshape(STEPS, len(self.ins))
        self.dir = tmp / self.model_id
        if not self.dir.exists():
            with zipfile.ZipFile(fmu) as zf:
                zf.extractall(self.dir)

    def spec(self, rollback: int | None = ROLLBACK) -> list[str]:
        return ([str(self.dir), self.model_id, self.guid, str(len(self.ins)),
                 *[str(v.valueReference) for v in self.ins], str(len(self.outs)),
                 *[str(v.valueReference) for v in self.outs]]
                + ([str(rollback)] if rollback is not None else []))

    def fmpy_outputs(self) -> np.ndarray:
        inst = FMUInstance(self.fmu, "reference")
        try:
            assert inst.initialize() == OK
            rows = []
            for k in range(STEPS):
                inst.set_reals([v.valueReference for v in self.ins], list(self.inputs[k]))
                assert inst.do_step(TS, k * TS) == OK
                rows.append(inst.get_reals([v.valueReference for v in self.outs]))
            return np.array(rows)
        finally:
            inst.terminate()


def run_host(exe, cases, *, options=(), env=None, rollback=ROLLBACK):
    """``env -i fmi2_host OPTIONS H STEPS UNIT -- UNIT ...`` with the cases' inputs."""
    args = [*options, repr(TS), str(STEPS)]
    for n, case in enumerate(cases):
        args += (["--"] if n else []) + case.spec(rollback)
    stdin = "\n".join(" ".join(repr(float(x)) for case in cases for x in case.inputs[k])
                      for k in range(STEPS)) + "\n"
    # the machine's OpenBLAS kernel choice (OPENBLAS_CORETYPE, ..., where set) is kept:
    # the reference outputs come from fmpy in this process, with that kernel, and another
    # kernel rounds numpy's linear algebra differently in the last bits (KF, EKF, LinearMPC)
    blas = {k: v for k, v in os.environ.items() if k.startswith("OPENBLAS_")}
    extra = [f"{k}={v}" for k, v in {**blas, **(env or {})}.items()]
    return subprocess.run(["env", "-i", *extra, str(exe), *args], input=stdin,
                          capture_output=True, text=True, timeout=300)


def parse(stdout: str) -> np.ndarray:
    return np.array([[float(x) for x in line.split()] for line in stdout.splitlines()])


@pytest.fixture(scope="module")
def cases(fmu_dir, tmp_path_factory):
    """Every FMU unzipped once, with its fmpy reference outputs."""
    tmp = tmp_path_factory.mktemp("chost_units")
    out = {}
    for name in NAMES:
        case = Case(fmu_dir / f"{name}.fmu", tmp)
        case.reference = case.fmpy_outputs()
        out[name] = case
    return out


@pytest.mark.parametrize("name", NAMES)
def test_env_i_host_steps_every_fmu_like_fmpy_and_rolls_back(host, cases, name):
    case = cases[name]
    result = run_host(host, [case])
    assert result.returncode == 0, result.stderr[-3000:]
    assert f"{case.model_id}: FMI version 2.0" in result.stderr
    assert f"rollback from step {ROLLBACK} identical" in result.stderr
    got = parse(result.stdout)
    assert got.shape == (STEPS, len(case.outs))
    assert np.array_equal(got, case.reference)            # bitwise: %.17g round-trips
    assert np.isfinite(got).all()


def test_all_fmus_in_one_c_process(host, cases):
    """Eight different FMUs (one library each) in one host process, stepped in turn."""
    units = [cases[n] for n in NAMES]
    result = run_host(host, units)
    assert result.returncode == 0, result.stderr[-3000:]
    got = parse(result.stdout)
    assert np.array_equal(got, np.hstack([c.reference for c in units]))


def test_one_instance_per_thread(host, cases):
    """Each FMU stepped in its own thread at the same time (the binary takes the GIL per
    call): the same outputs as alone."""
    units = [cases[n] for n in ("AUVPlant", "DualEKF", "MPCRNN", "NMPC")]
    result = run_host(host, units, options=["--threads"])
    assert result.returncode == 0, result.stderr[-3000:]
    assert np.array_equal(parse(result.stdout), np.hstack([c.reference for c in units]))


def libpython() -> Path:
    from auvftc.fmi import native
    lib = native.libpython()
    if lib is None:
        pytest.skip("this Python has no shared libpython (built without --enable-shared)")
    return lib


def test_host_that_starts_python_itself(host, cases):
    """A host that embeds Python anyway (Py_InitializeEx, PyEval_SaveThread) before
    loading the FMU: the FMU uses that interpreter and the results are the same."""
    case = cases["DualEKF"]
    result = run_host(host, [case], options=["--init-python", str(libpython())],
                      env={"PYTHONHOME": sys.base_prefix,
                           "PYTHONPATH": sysconfig.get_paths()["purelib"]})
    assert result.returncode == 0, result.stderr[-3000:]
    assert np.array_equal(parse(result.stdout), case.reference)


def test_a_missing_python_is_reported_with_what_to_do(host, cases):
    case = cases["ActuatorFaults"]
    result = run_host(host, [case], env={"AUVFTC_LIBPYTHON": "/nonexistent/libpython3.11.so"},
                      rollback=None)
    assert result.returncode == 4                          # fmi2Instantiate returned NULL
    assert "cannot load the Python library '/nonexistent/libpython3.11.so'" in result.stderr
    assert "AUVFTC_LIBPYTHON" in result.stderr and "logStatusError" in result.stderr


def test_a_python_without_numpy_is_reported(host, cases, tmp_path):
    """An interpreter that starts but cannot import numpy, scipy, osqp: said, NULL."""
    case = cases["KalmanFilter"]
    cfg = case.dir / "resources" / "auvftc-python.txt"
    original = cfg.read_text()
    try:
        cfg.write_text("\n".join(line for line in original.splitlines()
                                 if not line.startswith("site=")) + "\n")
        result = run_host(host, [case], rollback=None)
    finally:
        cfg.write_text(original)
    if result.returncode == 0:
        pytest.skip("numpy is importable from the base interpreter itself")
    assert result.returncode == 4
    assert "cannot import" in result.stderr and "AUVFTC_PYTHONPATH" in result.stderr
    assert any(f"cannot import {m}" in result.stderr for m in ("numpy", "scipy", "osqp"))


def test_the_binary_links_no_python_symbol(cases):
    """Every Python C-API function is looked up at run time: the library loads with
    RTLD_NOW in a host that has no libpython (pythonfmu's did not: _Py_NoneStruct)."""
    nm = require_tool("nm", "lists the native binary's dynamic symbols")
    lib = cases["AUVPlant"].dir / "binaries" / "linux64" / "AUVPlant.so"
    undefined = subprocess.run([nm, "-D", "--undefined-only", str(lib)],
                               capture_output=True, text=True, check=True).stdout
    assert "Py" not in undefined and "fmi2Instantiate" not in undefined
    defined = subprocess.run([nm, "-D", "--defined-only", str(lib)],
                             capture_output=True, text=True, check=True).stdout
    assert all(f" {f}\n" in defined for f in ("fmi2Instantiate", "fmi2DoStep",
                                               "fmi2SerializeFMUstate", "fmi2GetRealStatus"))


def _exit_codes(exe, units, runs: int) -> list[int]:
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 2) as pool:
        return list(pool.map(lambda _: run_host(exe, units, rollback=None).returncode,
                             range(runs)))


@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_twenty_of_twenty_exits_are_clean(host, cases, name):
    codes = _exit_codes(host, [cases[name]], RUNS)
    assert codes == [0] * RUNS, f"{name}: exit statuses {codes}"


@pytest.mark.slow
def test_twenty_of_twenty_exits_with_two_fmus_in_one_process(host, cases):
    codes = _exit_codes(host, [cases["AUVPlant"], cases["MPCRNN"]], RUNS)
    assert codes == [0] * RUNS, f"exit statuses {codes}"
