"""A non-Python host (issue 6): tests/c/fmi2_host.c, compiled with gcc, loads each FMU's
shared library through the FMI 2.0 C API (dlopen/dlsym) and steps it. It must produce
exactly the outputs fmpy gets, and roll back through a serialised FMU state.

What such a host needs (README "Using an FMU in another tool"): libpython loaded with
RTLD_GLOBAL (or LD_PRELOAD) before the FMU, PYTHONHOME = the prefix of that Python,
PYTHONPATH = the site-packages holding numpy, scipy and osqp, and (pythonfmu 0.7) a way
out of the process that does not run the FMU library's exit-time destructors (_exit).
"""

import math
import os
import shutil
import signal
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import numpy as np
import pytest

from auvftc.fmi.build import fmu_scripts
from auvftc.fmi.host import OK, FMUInstance

pytestmark = pytest.mark.skipif(
    not sys.platform.startswith("linux") or shutil.which("gcc") is None,
    reason="the C host test needs Linux (binaries/linux64) and gcc")

SOURCE = Path(__file__).parent / "c" / "fmi2_host.c"
NAMES = [s.stem for s in fmu_scripts()]
TS = 0.2
STEPS = 15
ROLLBACK = 5


def libpython() -> Path:
    libdir = Path(sysconfig.get_config_var("LIBDIR"))
    for name in (sysconfig.get_config_var("LDLIBRARY"), sysconfig.get_config_var("INSTSONAME")):
        if name and (libdir / name).is_file() and name.endswith((".so", ".so.1.0")):
            return libdir / name
    pytest.skip("this Python has no shared libpython (built without --enable-shared)")


def host_env() -> dict:
    """A clean environment with exactly what the README says a host needs."""
    paths = dict.fromkeys([sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]])
    return {"PATH": "/usr/bin:/bin", "PYTHONHOME": sys.base_prefix,
            "PYTHONPATH": os.pathsep.join(paths), "OPENBLAS_NUM_THREADS": "1"}


@pytest.fixture(scope="module")
def host(tmp_path_factory):
    exe = tmp_path_factory.mktemp("chost") / "fmi2_host"
    result = subprocess.run(["gcc", "-O1", "-Wall", "-Wextra", "-Werror", "-o", str(exe),
                             str(SOURCE), "-ldl"], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return exe


def value(name: str, k: int, i: int) -> float:
    """A deterministic, unit-appropriate input sequence."""
    if name.startswith(("tau", "u.")):
        return 80.0 * math.sin(0.3 * k + i)
    if name.startswith("gamma"):
        return 0.8 + 0.2 * math.cos(0.2 * k + i)
    return 0.5 * math.sin(0.1 * k + i)


class Case:
    def __init__(self, fmu: Path, tmp: Path):
        from fmpy import read_model_description
        self.fmu = fmu
        md = read_model_description(str(fmu))
        self.model_id, self.guid = md.coSimulation.modelIdentifier, md.guid
        self.ins = [v for v in md.modelVariables if v.causality == "input" and v.type == "Real"]
        self.outs = [v for v in md.modelVariables if v.causality == "output"
                     and v.type == "Real" and not v.name.endswith(("solve_time", "step_time"))]
        self.inputs = np.array([[value(v.name, k, i) for i, v in enumerate(self.ins)]
                                for k in range(STEPS)])
        self.dir = tmp / self.model_id
        with zipfile.ZipFile(fmu) as zf:
            zf.extractall(self.dir)

    def args(self, *, init_python=False, normal_exit=False, lib="default", rollback=ROLLBACK):
        lib = str(libpython()) if lib == "default" else lib
        return ([*(["--init-python"] if init_python else []),
                 *(["--normal-exit"] if normal_exit else []), lib, str(self.dir),
                 self.model_id, self.guid, repr(TS), str(STEPS), str(len(self.ins)),
                 *[str(v.valueReference) for v in self.ins], str(len(self.outs)),
                 *[str(v.valueReference) for v in self.outs]]
                + ([str(rollback)] if rollback is not None else []))

    def run(self, exe, env=None, **kw):
        stdin = "\n".join(" ".join(repr(float(x)) for x in row) for row in self.inputs) + "\n"
        return subprocess.run([str(exe), *self.args(**kw)], input=stdin, capture_output=True,
                              text=True, env=env or host_env(), timeout=120)

    def fmpy_outputs(self):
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


def parse(stdout: str) -> np.ndarray:
    return np.array([[float(x) for x in line.split()] for line in stdout.splitlines()])


@pytest.mark.parametrize("name", NAMES)
def test_c_host_steps_every_fmu_like_fmpy_and_rolls_back(host, fmu_path, tmp_path, name):
    case = Case(fmu_path(name), tmp_path)
    result = case.run(host)
    assert result.returncode == 0, result.stderr[-3000:]
    assert "FMI version 2.0" in result.stderr
    assert f"rollback from step {ROLLBACK}: identical" in result.stderr
    got = parse(result.stdout)
    assert got.shape == (STEPS, len(case.outs))
    assert np.array_equal(got, case.fmpy_outputs())      # bitwise: %.17g round-trips
    assert np.isfinite(got).all()


def test_host_that_starts_python_itself(host, fmu_path, tmp_path):
    """A host that embeds Python anyway starts the interpreter before loading the FMU
    (Py_InitializeEx, PyEval_SaveThread); pythonfmu then uses that interpreter."""
    case = Case(fmu_path("DualEKF"), tmp_path)
    result = case.run(host, init_python=True)
    assert result.returncode == 0, result.stderr[-3000:]
    assert np.array_equal(parse(result.stdout), case.fmpy_outputs())


def test_libpython_by_ld_preload(host, fmu_path, tmp_path):
    case = Case(fmu_path("AUVPlant"), tmp_path)
    env = {**host_env(), "LD_PRELOAD": str(libpython())}
    result = case.run(host, env=env, lib="-")
    assert result.returncode == 0, result.stderr[-3000:]
    assert np.array_equal(parse(result.stdout), case.fmpy_outputs())


def test_without_libpython_the_fmu_library_does_not_load(host, fmu_path, tmp_path):
    case = Case(fmu_path("ActuatorFaults"), tmp_path)
    result = case.run(host, lib="-", init_python=False, rollback=None)
    assert result.returncode == 2
    assert "undefined symbol" in result.stderr and "ActuatorFaults.so" in result.stderr


def test_exit_time_destructors_of_pythonfmu_0_7(host, fmu_path, tmp_path):
    """Known upstream problem (docs/interop.md): when the process leaves through exit()
    with the FMU library still loaded (pythonfmu's library cannot be unloaded), the
    library's destructor resets a std::shared_ptr that the C++ static destructors have
    already destroyed, which corrupts the heap or crashes in Py_Finalize. Every FMI call
    has completed by then and the outputs are right; only the exit status is lost. The
    host above therefore leaves with _exit. This test pins the behaviour: if a pythonfmu
    release fixes it, the returncode is simply 0."""
    case = Case(fmu_path("DualEKF"), tmp_path)
    result = case.run(host, normal_exit=True, rollback=None)
    assert "terminated and freed" in result.stderr, result.stderr[-3000:]
    assert np.array_equal(parse(result.stdout), case.fmpy_outputs())
    assert result.returncode in (0, -signal.SIGSEGV, -signal.SIGABRT), result.returncode
