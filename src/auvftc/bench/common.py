"""What every benchmark family shares: the settings (:class:`BenchConfig`), the scenario
constants, timing hygiene and the statistics helpers.

Timing hygiene: BLAS threads limited to 1 (the ``auvftc bench`` command sets
``OPENBLAS_NUM_THREADS``/``OMP_NUM_THREADS``/``MKL_NUM_THREADS`` before numpy is
imported; :func:`auvftc.bench.run_bench` also limits a loaded OpenBLAS at run time with
:func:`limit_blas_threads`), the garbage collector is off inside timed loops
(:func:`no_gc`), medians are quoted, and :func:`machine_info` records the CPU, the
library versions, the BLAS threads and the load average (a load above 0.5 means the
machine was shared with other jobs). The OSQP C library's unconditional "Polishing not
needed" line is sent to /dev/null while OSQP runs (:func:`quiet_c_stdout`).
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import gc
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator, Mapping, Sequence

import numpy as np

from .. import __version__
from ..errors import ConfigError

__all__ = ["BLAS_ENV", "CONTROLLER_CASES", "FAMILIES", "TS", "E31_VARIANT", "E42_VARIANT",
           "E42_CASE", "BenchConfig", "scenario_variant", "limit_blas_threads", "no_gc",
           "quiet_c_stdout", "machine_info", "to_ms", "median", "p95"]

#: environment variables that fix the BLAS/OpenMP thread count (set to 1 by the CLI)
BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")

#: (controller, backend) pairs of the grid: MPC-RNN with each QP backend, NMPC, LMPC
CONTROLLER_CASES = (("mpc-rnn", "rnn"), ("mpc-rnn", "osqp"), ("nmpc", "lm"),
                    ("lmpc", "closed_form"))

#: the benchmark families (``BenchConfig.only``, ``auvftc bench --only``), in run order;
#: "kernel" and "observers" replay the QP family's recorded streams (selecting either
#: runs "qp" too)
FAMILIES = ("qp", "kernel", "controllers", "observers", "fmu", "e4_2", "standalone",
            "scale", "peers")

#: sample time [s] of the closed loops and of the FMU rounds
TS = 0.2
#: the scenario variants and the fault case the QP streams and the E4.2 run use
E31_VARIANT = "MPC-RNN + EKF"
E42_VARIANT = "AFT MPC-RNN + dual EKF"
E42_CASE = "G5"


@dataclass(frozen=True)
class BenchConfig:
    """What the benchmark runs. ``BenchConfig.preset(quick)`` gives the CLI's settings;
    the tests pass tiny ones.

    grid_N, grid_Nu: controller grid (points with Nu > N are skipped); warmup, steps,
    repeats: closed-loop steps per grid point (untimed, timed) and repetitions;
    e4_warmup, e4_steps: the same for the E4.2-setting controllers (N = 20, Nu = 5);
    e3_1_qp_steps, e4_2_qp_steps: length of the recorded QP streams (None: the scenario's
    whole run); stress_qp_steps: length of the constrained stress stream (E4.2 with
    increment limits, reported apart as "qp_stress"); fmu_rounds: setReal/doStep/
    getReal rounds; e4_2_steps: steps of the master run (None: the scenario's 1000);
    scale_runs, scale_steps, scale_executors: the throughput family (:mod:`.scale`:
    runs of scale_steps steps through each executor with 1 and 2 workers);
    kernel_N, kernel_Nu, kernel_steps: the growth table of the compiled fast path
    (empty: :data:`auvftc.bench.kernel.GROWTH_N` x ``GROWTH_NU``; timed steps per point);
    peers_N, peers_Nu, peers_steps: the peers family (:mod:`.peers`: do-mpc and CasADi
    beside our controllers on E3.1, every (N, Nu) with Nu <= N; samples of each
    interleaved closed loop); nplt_steps: samples of the linearisation study
    (:func:`.controllers.bench_nplt`); only: the families to run (empty: all of
    :data:`FAMILIES`); figures: write the PNGs.
    """

    quick: bool = False
    grid_N: tuple = (8, 9, 10, 11, 20, 40)
    grid_Nu: tuple = (1, 3, 5, 10)
    controllers: tuple = CONTROLLER_CASES
    warmup: int = 5
    steps: int = 60
    repeats: int = 3
    e4_warmup: int = 40
    e4_steps: int = 60
    e3_1_qp_steps: int | None = None
    e4_2_qp_steps: int | None = None
    stress_qp_steps: int = 300
    fmu_rounds: int = 10000
    e4_2_steps: int | None = None
    scale_runs: int = 16
    scale_steps: int = 250
    scale_executors: tuple = ("processes", "dask")
    figures: bool = True
    kernel_N: tuple = ()
    kernel_Nu: tuple = ()
    kernel_steps: int = 30
    peers_N: tuple = (9, 20, 40)
    peers_Nu: tuple = (1, 5)
    peers_steps: int = 100
    nplt_steps: int = 150
    only: tuple = ()

    def __post_init__(self) -> None:
        for name in ("warmup", "e4_warmup"):
            if int(getattr(self, name)) < 0:
                raise ConfigError(f"bench '{name}' must be >= 0")
        for name in ("steps", "repeats", "e4_steps", "fmu_rounds", "stress_qp_steps",
                     "scale_runs", "scale_steps", "kernel_steps", "peers_steps",
                     "nplt_steps"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"bench '{name}' must be >= 1")
        for name in ("e3_1_qp_steps", "e4_2_qp_steps", "e4_2_steps"):
            v = getattr(self, name)
            if v is not None and int(v) < 2:
                raise ConfigError(f"bench '{name}' must be >= 2 or None")
        if not self.grid_N or not self.grid_Nu:
            raise ConfigError("bench 'grid_N' and 'grid_Nu' must not be empty")
        for ex in self.scale_executors:
            if ex not in ("processes", "dask"):
                raise ConfigError(f"bench scale executor {ex!r} unknown; allowed: "
                                  "processes, dask")
        if not self.peers_cases():
            raise ConfigError("bench 'peers_N' x 'peers_Nu' has no case with Nu <= N")
        for fam in self.only:
            if fam not in FAMILIES:
                raise ConfigError(f"bench family {fam!r} unknown; allowed: "
                                  f"{', '.join(FAMILIES)}")
        known = set(CONTROLLER_CASES)
        for case in self.controllers:
            if tuple(case) not in known:
                raise ConfigError(f"bench controller {case!r} unknown; allowed: "
                                  f"{', '.join('/'.join(c) for c in CONTROLLER_CASES)}")

    @classmethod
    def preset(cls, quick: bool = False) -> "BenchConfig":
        """The CLI's settings. Full: the whole grid, 60 timed steps after 5, 3 repeats;
        E4.2 controllers 60 timed steps from k = 40; whole QP streams (100 + 1000 QPs).
        ``--quick``: grid N in {8, 9, 11, 20} x Nu in {1, 5}, 20 timed steps after 3,
        one repeat; E4.2 controllers 20 timed steps from k = 45; E4.2 QP stream 300
        steps. Both run the E4.2 master run over its full 1000 steps. The peers: N in
        {9, 20, 40} x Nu in {1, 5} in both, closed loops of 100 samples (full) or 20
        (quick). The linearisation study: 150 samples (full) or 40 (quick)."""
        if not quick:
            return cls()
        return cls(quick=True, grid_N=(8, 9, 11, 20), grid_Nu=(1, 5), warmup=3, steps=20,
                   repeats=1, e4_warmup=45, e4_steps=20, e4_2_qp_steps=300,
                   stress_qp_steps=100, fmu_rounds=3000, scale_steps=50,
                   kernel_N=(5, 20, 50), kernel_Nu=(1, 5, 20), kernel_steps=15,
                   peers_steps=20, nplt_steps=40)

    def runs(self, family: str) -> bool:
        """Whether the family (one of :data:`FAMILIES`) is selected."""
        return not self.only or family in self.only

    def peers_cases(self) -> list[tuple[int, int]]:
        """The peers family's (N, Nu), Nu <= N."""
        return [(int(N), int(Nu)) for N in self.peers_N for Nu in self.peers_Nu
                if Nu <= N]

    def grid(self) -> list[tuple[int, int]]:
        return [(int(N), int(Nu)) for N in self.grid_N for Nu in self.grid_Nu if Nu <= N]

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["controllers"] = ["/".join(c) for c in self.controllers]
        d["grid_N"], d["grid_Nu"] = list(self.grid_N), list(self.grid_Nu)
        d["scale_executors"] = list(self.scale_executors)
        d["kernel_N"], d["kernel_Nu"] = list(self.kernel_N), list(self.kernel_Nu)
        d["peers_N"], d["peers_Nu"] = list(self.peers_N), list(self.peers_Nu)
        d["only"] = list(self.only)
        return d


def scenario_variant(scn, name: str, controller: str, observer: str):
    """The scenario's variant called ``name``, else its plain ``controller`` with
    ``observer`` variant (no observer settings, no DMC offset)."""
    for v in scn.variants:
        if v.name == name:
            return v
    for v in scn.variants:
        if v.controller == controller and v.observer == observer and \
                not v.observer_settings and not v.controller_settings.get("dmc_offset"):
            return v
    raise ConfigError(f"scenario '{scn.path}': no variant '{name}' ({controller} with "
                      f"{observer}) to benchmark")


# ----------------------------------------------------------------------------------
# Hygiene: BLAS threads, garbage collector, the OSQP C library's stdout
# ----------------------------------------------------------------------------------

_BLAS_GET = ("scipy_openblas_get_num_threads64_", "scipy_openblas_get_num_threads",
             "openblas_get_num_threads64_", "openblas_get_num_threads")
_BLAS_SET = ("scipy_openblas_set_num_threads64_", "scipy_openblas_set_num_threads",
             "openblas_set_num_threads64_", "openblas_set_num_threads")


def _openblas_libs() -> list[tuple[str, Any]]:
    """The OpenBLAS libraries loaded in this process (numpy's and scipy's copies)."""
    import scipy.linalg  # noqa: F401  (loads scipy's OpenBLAS too)
    paths = set()
    try:
        with open("/proc/self/maps") as fh:
            for line in fh:
                parts = line.split()
                if len(parts) >= 6 and "openblas" in Path(parts[-1]).name.lower():
                    paths.add(parts[-1])
    except OSError:
        return []
    libs = []
    for path in sorted(paths):
        try:
            libs.append((path, ctypes.CDLL(path)))
        except OSError:
            continue
    return libs


def limit_blas_threads(n: int | Mapping[str, int] | None = 1) -> dict[str, int]:
    """Set (if n is given: one count, or counts by library file name as returned) and
    return the thread count of every loaded OpenBLAS, by library file name (empty if
    none is found, e.g. another BLAS)."""
    out: dict[str, int] = {}
    for path, lib in _openblas_libs():
        want = n.get(Path(path).name) if isinstance(n, Mapping) else n
        if want is not None:
            for name in _BLAS_SET:
                fn = getattr(lib, name, None)
                if fn is not None:
                    fn.argtypes = [ctypes.c_int]
                    fn.restype = None
                    fn(int(want))
                    break
        for name in _BLAS_GET:
            fn = getattr(lib, name, None)
            if fn is not None:
                fn.restype = ctypes.c_int
                out[Path(path).name] = int(fn())
                break
    return out


@contextlib.contextmanager
def no_gc() -> Iterator[None]:
    """Collect once, then keep the garbage collector off for the timed loop."""
    was = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


@contextlib.contextmanager
def quiet_c_stdout() -> Iterator[None]:
    """Send file descriptor 1 to /dev/null (OSQP prints from C even when not verbose)."""
    try:
        sys.stdout.flush()
        fd = sys.stdout.fileno()
    except (AttributeError, OSError, ValueError):  # replaced stdout (e.g. pytest)
        yield
        return
    libc = ctypes.CDLL(None)
    saved = os.dup(fd)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, fd)
        yield
    finally:
        libc.fflush(None)
        os.dup2(saved, fd)
        os.close(saved)
        os.close(devnull)


# ----------------------------------------------------------------------------------
# The machine block
# ----------------------------------------------------------------------------------

def _cpu_model() -> tuple[str, float | None]:
    """CPU model name and clock [MHz] of the first processor in /proc/cpuinfo."""
    model, mhz = None, None
    try:
        with open("/proc/cpuinfo") as fh:
            for line in fh:
                key, _, value = line.partition(":")
                key = key.strip()
                if key == "model name" and model is None:
                    model = value.strip()
                elif key == "cpu MHz" and mhz is None:
                    mhz = float(value)
    except (OSError, ValueError):
        pass
    return model or platform.processor() or platform.machine(), mhz


def _version(module: str) -> str | None:
    try:
        from importlib.metadata import version
        return version(module)
    except Exception:
        return None


def machine_info() -> dict:
    """CPU, cores, Python and library versions, BLAS and its threads, load average."""
    model, mhz = _cpu_model()
    try:
        affinity = len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        affinity = os.cpu_count()
    blas = None
    try:
        cfg = np.show_config(mode="dicts")["Build Dependencies"]["blas"]
        blas = f"{cfg.get('name')} {cfg.get('version')}".strip()
    except Exception:
        pass
    load = os.getloadavg()
    return {
        "cpu_model": model, "cpu_mhz": mhz, "cores": os.cpu_count(),
        "cores_available": affinity, "platform": platform.platform(),
        "python": platform.python_version(), "numpy": np.__version__,
        "scipy": _version("scipy"), "osqp": _version("osqp"), "fmpy": _version("fmpy"),
        "pythonfmu": _version("pythonfmu"), "auvftc": __version__, "blas": blas,
        "blas_threads_env": {k: os.environ.get(k) for k in BLAS_ENV},
        "blas_threads": limit_blas_threads(None),
        "loadavg": [round(v, 2) for v in load],
        "time_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }


# ----------------------------------------------------------------------------------
# Statistics helpers
# ----------------------------------------------------------------------------------

def to_ms(values: Sequence[float]) -> np.ndarray:
    """Durations [s] as an array [ms]."""
    return np.asarray(values, dtype=float) * 1e3


def median(a) -> float:
    return float(np.median(a))


def p95(a) -> float:
    """95th percentile."""
    return float(np.percentile(a, 95))
