"""``auvftc bench``: runtime and scaling of the controllers, the QP solvers, the
observers, the FMI layer and a full E4.2 run, in one run on one machine (issue 7).

What is measured (docs/performance.md has the latest figures):

* **QP solvers** on the same MPC QPs: an in-process MPC-RNN closed loop of E3.1
  (setpoint, N = 9, Nu = 1, EKF) and of E4.2 (cosine, N = 20, Nu = 5, dual EKF, LOE G5
  from t = 10 s), both from the scenario files, records every QP the controller passes
  to its solver (``MPCNPL.last_info["problem"]``). The list is then solved by a fresh
  ``rnn`` and a fresh ``osqp`` solver, interleaved QP by QP, each backend with its own
  warm-start chain exactly as in the controller (the previous result shifted by one
  sample, ``MPCNPL.shifted_warm_start``; dropped after an unsolved QP). Per-solve
  medians [ms] and the ratio of the medians. Nearly all of these QPs have no active
  constraint, so a stress stream (E4.2 with increment limits ``STRESS_DU``, most QPs
  constrained) is replayed the same way and reported apart (``qp_stress``).
* **Controller step time** (``ControllerOutput.solve_time``, measured inside the
  component) over a grid of horizons N x Nu (Nu <= N) for MPC-RNN with each backend,
  NMPC and linear MPC: closed loop with true-state feedback (plant RK4 with 4 substeps,
  no noise) in the E3.2 setting (E3.1 setpoint, Q = 1e4 I6, healthy), ``warmup`` steps
  then ``steps`` timed steps, ``repeats`` times. The same four controllers are timed at
  N = 20, Nu = 5 in the E4.2 setting (cosine, Q = 5e4 I6, LOE G5 from k = 50 in the
  plant and as gamma_hat), the timed window spanning the fault onset.
* **Observer step time** (``ObserverOutput.step_time``): KF, EKF, dual EKF (recurrent
  and static derivative) replayed on the measurements and inputs of the E4.2 stream.
* **FMU call overhead**: setReal (3 values) / doStep / getReal (3 values) rounds on the
  trivial ActuatorFaults unit through :class:`auvftc.fmi.host.FMUInstance` (fmpy).
* **E4.2 wall time**: one run (case G5, no drift, AFT MPC-RNN + dual EKF, 4 FMUs)
  through the fmpy master, :func:`auvftc.experiments.experiment.run_fmu` (FMUs from
  :func:`auvftc.fmi.build.ensure_built`; the build is not part of the wall time).

Timing hygiene: BLAS threads limited to 1 (the ``auvftc bench`` command sets
``OPENBLAS_NUM_THREADS``/``OMP_NUM_THREADS``/``MKL_NUM_THREADS`` before numpy is
imported; :func:`run_bench` also limits a loaded OpenBLAS at run time), the garbage
collector is off inside timed loops, medians are quoted, and the machine block records
the CPU, the library versions, the BLAS threads and the load average (a load above 0.5
means the machine was shared with other jobs). The OSQP C library's unconditional
"Polishing not needed" line is sent to /dev/null while OSQP runs.

Output (``bench.json``; the key names are a contract)::

    {"machine": {...}, "settings": {...},
     "qp": {"rnn_ms_median", "osqp_ms_median", "ratio_rnn_osqp", "rnn_iterations_median",
            ... "streams": {"e3_1": {...}, "e4_2": {...}}},
     "qp_stress": {... the constrained stress stream, same keys ...},
     "controller": [{"controller", "backend", "N", "Nu", "median_ms", "p95_ms", ...}],
     "controller_e4_2": [... same rows, E4.2 setting ...],
     "profile": {...}, "observer": [{"observer", "median_ms", ...}],
     "fmu_overhead_us_per_call": ..., "fmu_overhead": {...},
     "e4_2_wall_s": ..., "e4_2_steps": ..., "e4_2": {...},
     "targets": [...], "thesis": {...}, "total_s": ...}

plus ``growth.png`` (controller median vs N per Nu), ``qp_times.png``,
``rnn_convergence.png`` (the network converging in neural time, the thesis's Figure 3.2) and
``table.txt`` (the thesis's Tables 3.5, 3.7 and 4.11 beside ours, also printed).
No timing is ever asserted in the tests; the targets are reported.
"""

from __future__ import annotations

import contextlib
import ctypes
import dataclasses
import gc
import json
import math
import os
import platform
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterator, Mapping, Sequence

import numpy as np

from .. import __version__
from ..errors import ConfigError

__all__ = ["BenchConfig", "run_bench", "measure", "format_tables", "machine_info",
           "limit_blas_threads", "BLAS_ENV", "TARGETS", "CONTROLLER_CASES"]

#: environment variables that fix the BLAS/OpenMP thread count (set to 1 by the CLI)
BLAS_ENV = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")

#: (controller, backend) pairs of the grid: MPC-RNN with each QP backend, NMPC, LMPC
CONTROLLER_CASES = (("mpc-rnn", "rnn"), ("mpc-rnn", "osqp"), ("nmpc", "lm"),
                    ("lmpc", "closed_form"))

#: the issue's targets (reported, never asserted)
TARGETS = {
    "mpc_rnn_step_ms_N20_Nu5": 1.0,
    "ratio_rnn_osqp": 1.0,
    "e4_2_wall_s": 5.0,
    "growth_N8_Nu1_to_N11_Nu5": 1.6,
}

TS = 0.2
G5 = (0.25, 0.5, 0.75)
E4_ONSET_STEP = 50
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
    figures: write the PNGs.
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
    figures: bool = True

    def __post_init__(self) -> None:
        for name in ("warmup", "e4_warmup"):
            if int(getattr(self, name)) < 0:
                raise ConfigError(f"bench '{name}' must be >= 0")
        for name in ("steps", "repeats", "e4_steps", "fmu_rounds", "stress_qp_steps"):
            if int(getattr(self, name)) < 1:
                raise ConfigError(f"bench '{name}' must be >= 1")
        for name in ("e3_1_qp_steps", "e4_2_qp_steps", "e4_2_steps"):
            v = getattr(self, name)
            if v is not None and int(v) < 2:
                raise ConfigError(f"bench '{name}' must be >= 2 or None")
        if not self.grid_N or not self.grid_Nu:
            raise ConfigError("bench 'grid_N' and 'grid_Nu' must not be empty")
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
        steps. Both run the E4.2 master run over its full 1000 steps."""
        if not quick:
            return cls()
        return cls(quick=True, grid_N=(8, 9, 11, 20), grid_Nu=(1, 5), warmup=3, steps=20,
                   repeats=1, e4_warmup=45, e4_steps=20, e4_2_qp_steps=300,
                   stress_qp_steps=100, fmu_rounds=3000)

    def grid(self) -> list[tuple[int, int]]:
        return [(int(N), int(Nu)) for N in self.grid_N for Nu in self.grid_Nu if Nu <= N]

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["controllers"] = ["/".join(c) for c in self.controllers]
        d["grid_N"], d["grid_Nu"] = list(self.grid_N), list(self.grid_Nu)
        return d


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
def _no_gc() -> Iterator[None]:
    was = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        yield
    finally:
        if was:
            gc.enable()


@contextlib.contextmanager
def _quiet_c_stdout() -> Iterator[None]:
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

def _ms(values: Sequence[float]) -> np.ndarray:
    return np.asarray(values, dtype=float) * 1e3


def _med(a) -> float:
    return float(np.median(a))


def _p95(a) -> float:
    return float(np.percentile(a, 95))


# ----------------------------------------------------------------------------------
# Controllers
# ----------------------------------------------------------------------------------

def _make_controller(case: tuple[str, str], preset: str, N: int, Nu: int, params):
    from ..controllers import MPCNPL, NMPC, LinearMPC, LMPCSettings, MPCSettings, NMPCSettings
    name, backend = case
    if name == "mpc-rnn":
        return MPCNPL(params, MPCSettings.preset(preset, N=N, Nu=Nu, qp_backend=backend))
    if name == "nmpc":
        return NMPC(params, NMPCSettings.preset(preset, N=N, Nu=Nu))
    return LinearMPC(params, LMPCSettings.preset(preset, N=N, Nu=Nu))


def _gamma_schedule(fault: Sequence[float] | None) -> Callable[[int], np.ndarray]:
    ones = np.ones(3)
    if fault is None:
        return lambda k: ones
    g = np.array(fault, dtype=float)
    return lambda k: ones if k < E4_ONSET_STEP else g


def _closed_loop(ctrl, params, warmup: int, steps: int,
                 gamma_at: Callable[[int], np.ndarray],
                 keep: list | None = None) -> tuple[list[float], list[int], dict]:
    """True-state feedback loop; returns the timed solve_time [s], iterations, statuses.
    ``keep`` collects (x, gamma, t, u_prev) of the timed steps (for the profile)."""
    from ..model import dynamics
    from ..model.plant import X0_THESIS
    x = np.array(X0_THESIS, dtype=float)
    times, iters, statuses = [], [], {}
    for k in range(warmup + steps):
        g = gamma_at(k)
        t = TS * k
        if keep is not None and k >= warmup:
            keep.append((x.copy(), g.copy(), t, ctrl.u_prev))
        out = ctrl.step(x, g, t)
        if k >= warmup:
            times.append(out.solve_time)
            iters.append(out.iterations)
            key = out.status.split(":")[0]
            statuses[key] = statuses.get(key, 0) + 1
        x = dynamics.integrate(params, x, out.tau_cmd, TS, gamma=g, substeps=4)
    return times, iters, statuses


def _controller_row(case, N, Nu, times, iters, statuses, steps) -> dict:
    t = _ms(times)
    return {"controller": case[0], "backend": case[1], "N": int(N), "Nu": int(Nu),
            "median_ms": _med(t), "p95_ms": _p95(t), "max_ms": float(t.max()),
            "iterations_median": _med(iters), "iterations_max": int(max(iters)),
            "steps": int(steps),
            "statuses": statuses}


def bench_controllers(cfg: BenchConfig, log: Callable[[str], None]) -> list[dict]:
    """The grid in the E3.2 setting (E3.1 preset with N, Nu overridden). The repeats
    are the outer loop, so that a burst of load from other jobs hits one repeat of
    many points rather than every sample of one point."""
    from ..model.vehicle import load_vehicle
    params = load_vehicle("thesis_code")
    gamma_at = _gamma_schedule(None)
    points = [(tuple(case), N, Nu) for case in cfg.controllers for N, Nu in cfg.grid()]
    acc: dict[tuple, tuple[list, list, dict]] = {p: ([], [], {}) for p in points}
    for rep in range(cfg.repeats):
        for case, N, Nu in points:
            times, iters, statuses = acc[(case, N, Nu)]
            with _quiet_c_stdout(), _no_gc():
                ctrl = _make_controller(case, "E3.1", N, Nu, params)
                t, it, st = _closed_loop(ctrl, params, cfg.warmup, cfg.steps, gamma_at)
            times += t
            iters += it
            for k, v in st.items():
                statuses[k] = statuses.get(k, 0) + v
        log(f"controller grid: repeat {rep + 1}/{cfg.repeats} done ({len(points)} points)")
    rows = []
    for (case, N, Nu), (times, iters, statuses) in acc.items():
        rows.append(_controller_row(case, N, Nu, times, iters, statuses, len(times)))
        log(f"controller {case[0]}/{case[1]} N={N} Nu={Nu}: median "
            f"{rows[-1]['median_ms']:.3f} ms, p95 {rows[-1]['p95_ms']:.3f} ms")
    return rows


def bench_controllers_e4(cfg: BenchConfig, log: Callable[[str], None]
                         ) -> tuple[list[dict], dict]:
    """The four controllers at N = 20, Nu = 5 in the E4.2 setting, and a profile of the
    MPC-RNN step (where the time goes)."""
    from ..model.vehicle import load_vehicle
    params = load_vehicle("thesis_code")
    gamma_at = _gamma_schedule(G5)
    rows, states = [], []
    for case in cfg.controllers:
        keep = states if tuple(case) == ("mpc-rnn", "rnn") else None
        with _quiet_c_stdout(), _no_gc():
            ctrl = _make_controller(tuple(case), "E4", 20, 5, params)
            times, iters, statuses = _closed_loop(ctrl, params, cfg.e4_warmup, cfg.e4_steps,
                                                  gamma_at, keep)
        row = _controller_row(case, 20, 5, times, iters, statuses, len(times))
        rows.append(row)
        log(f"controller (E4.2 setting) {case[0]}/{case[1]} N=20 Nu=5: "
            f"median {row['median_ms']:.3f} ms")
    profile = _profile_mpc(params, states, rows) if states else {}
    return rows, profile


def _profile_mpc(params, states: list, rows: list[dict]) -> dict:
    """Medians of the parts of an MPC-RNN step (E4.2 setting, N = 20, Nu = 5), each
    timed alone on the states of the timed closed loop."""
    from ..model import dynamics
    from .. import qp as qpmod
    from ..controllers import MPCNPL, MPCSettings
    from ..controllers.mpc import free_trajectory, step_response_G, zoh_small
    s = MPCSettings.preset("E4", qp_backend="rnn")
    ctrl = MPCNPL(params, s)
    solver = qpmod.make_solver("rnn")
    parts: dict[str, list[float]] = {k: [] for k in (
        "free_trajectory", "linearisation_zoh", "dynamic_matrix_G", "build_problem",
        "qp_validation", "qp_solve", "qp_solve_cached")}
    pc = time.perf_counter
    warm = None
    with _no_gc():
        for x, g, t, u_prev in states:
            t0 = pc()
            free_trajectory(params, x, u_prev, s.Ts, s.N, g, s.model_substeps)
            t1 = pc()
            A, B, _ = dynamics.jacobians(params, x, u_prev, g)
            Ad, Bd = zoh_small(A, B, s.Ts)
            t2 = pc()
            step_response_G(Ad, Bd, s.N, s.Nu)
            t3 = pc()
            prob = ctrl.build_problem(x, g, t, u_prev)
            t4 = pc()
            qp = qpmod.QP(prob.H, prob.f, prob.E, prob.lower, prob.upper)
            t5 = pc()
            res = solver.solve(qp, warm_start=warm)
            t6 = pc()
            solver.solve(qp, warm_start=warm)      # (H, E) cached: no preprocessing
            t7 = pc()
            warm = ctrl.shifted_warm_start(res) if res.status == "solved" else None
            for key, dt in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4,
                                       t6 - t5, t7 - t6)):
                parts[key].append(dt)
    med = {k: _med(_ms(v)) for k, v in parts.items()}
    step = next((r["median_ms"] for r in rows
                 if (r["controller"], r["backend"]) == ("mpc-rnn", "rnn")), None)
    nmpc = next((r for r in rows if r["controller"] == "nmpc"), None)
    out = {
        "setting": "E4.2 (N = 20, Nu = 5, cosine, G5 from k = 50), MPC-RNN rnn",
        "step_ms_median": step,
        "free_trajectory_ms": med["free_trajectory"],
        "linearisation_zoh_ms": med["linearisation_zoh"],
        "dynamic_matrix_G_ms": med["dynamic_matrix_G"],
        "build_problem_ms": med["build_problem"],
        "cost_constraints_ms": max(0.0, med["build_problem"] - med["free_trajectory"]
                                   - med["linearisation_zoh"] - med["dynamic_matrix_G"]),
        "qp_validation_ms": med["qp_validation"],
        "qp_solve_ms": med["qp_solve"],
        "rnn_preprocessing_ms": max(0.0, med["qp_solve"] - med["qp_solve_cached"]),
        "rnn_integration_ms": med["qp_solve_cached"],
    }
    if step is not None:
        out["other_ms"] = max(0.0, step - med["build_problem"] - med["qp_validation"]
                              - med["qp_solve"])
    if nmpc is not None and nmpc["iterations_median"] > 0:
        out["nmpc_ms_per_lm_iteration"] = nmpc["median_ms"] / nmpc["iterations_median"]
        out["nmpc_lm_iterations_median"] = nmpc["iterations_median"]
    return out


# ----------------------------------------------------------------------------------
# QP streams (record, replay)
# ----------------------------------------------------------------------------------

@dataclass
class Stream:
    """A recorded MPC-RNN closed loop: its QPs, the controller (for the warm-start
    shift), the observer's inputs (y, u(k-1)) and the scenario's observer settings."""

    name: str
    N: int
    Nu: int
    qps: list
    ctrl: Any
    ys: list
    us: list
    observer_table: dict
    controller_ms: list


def _variant(scn, name: str, controller: str, observer: str):
    for v in scn.variants:
        if v.name == name:
            return v
    for v in scn.variants:
        if v.controller == controller and v.observer == observer and \
                not v.observer_settings and not v.controller_settings.get("dmc_offset"):
            return v
    raise ConfigError(f"scenario '{scn.path}': no variant '{name}' ({controller} with "
                      f"{observer}) to benchmark")


def record_stream(name: str, scenario: str, variant: str, observer: str, case: str,
                  steps: int | None, overrides: Mapping[str, Any] | None = None) -> Stream:
    """Run the scenario's MPC-RNN variant in process (plant with noise, observer,
    faults, Gauss-Seidel data flow as the master) and record every QP the controller
    passes to its solver; ``overrides`` change the controller's settings."""
    from .. import qp as qpmod
    from ..controllers import MPCNPL, MPCSettings
    from ..experiments.experiment import (_plant_config_extra, controller_settings,
                                          observer_settings)
    from ..model.faults import apply_faults, loe_faults
    from ..observers import make_observer
    from ..model.plant import Plant, PlantConfig
    from ..experiments.scenario import OBSERVER_FMUS, load_scenario
    from ..model.vehicle import load_vehicle
    scn = load_scenario(scenario)
    v = _variant(scn, variant, "MPCRNN", observer)
    gamma = scn.cases[case]
    plant_p, model_p = load_vehicle(scn.plant_model), load_vehicle(scn.model)
    cfg = {"x0": list(scn.x0), "seed": scn.seed, "drift_sigma": 0.0,
           "drift_bound": scn.drift_bound, **_plant_config_extra(dict(scn.plant))}
    plant = Plant(plant_p, PlantConfig.from_dict(cfg))
    faults = loe_faults(gamma, onset=scn.onset, ramp=scn.ramp)
    obs_table = observer_settings(scn, v)
    obs = make_observer(OBSERVER_FMUS[v.observer], model_p, obs_table)
    ctrl = MPCNPL(model_p, MPCSettings.from_dict({**controller_settings(scn, v),
                                                  **dict(overrides or {})}))
    u = np.array(ctrl.settings.u0, dtype=float)
    qps, ys, us, ctrl_times = [], [], [], []
    n = scn.steps if steps is None else min(int(steps), scn.steps)
    for k in range(n):
        t = k * scn.Ts
        ys.append(np.array(plant.y))
        us.append(u.copy())
        est = obs.step(plant.y, u)
        out = ctrl.step(est.x_hat, est.gamma_hat, t)
        ctrl_times.append(out.solve_time)
        prob = ctrl.last_info.get("problem")
        if prob is not None:
            qps.append(qpmod.QP(prob.H, prob.f, prob.E, prob.lower, prob.upper))
        u = np.array(out.tau_cmd, dtype=float)
        plant.step(apply_faults(u, t, faults, plant_p.tau_min, plant_p.tau_max), scn.Ts)
    return Stream(name, ctrl.N, ctrl.Nu, qps, ctrl, ys, us,
                  {"kind": OBSERVER_FMUS[v.observer], "table": obs_table}, ctrl_times)


def _active(qp, x: np.ndarray) -> bool:
    if qp.m == 0:
        return False
    s = qp.E @ x
    tol = 1e-7 * (1.0 + np.abs(s))
    return bool(np.any((s - qp.lower <= tol) | (qp.upper - s <= tol)))


def replay_stream(stream: Stream) -> dict:
    """Solve the recorded QPs with a fresh rnn and a fresh osqp solver, interleaved,
    each with its own warm-start chain as in the controller."""
    from ..controllers.mpc import make_qp_solver
    s = stream.ctrl.settings
    solvers = {"rnn": make_qp_solver("rnn", s.qp_settings if s.qp_backend == "rnn" else {}),
               "osqp": make_qp_solver("osqp", s.qp_settings if s.qp_backend == "osqp" else {})}
    warm: dict[str, Any] = {"rnn": None, "osqp": None}
    times: dict[str, list[float]] = {"rnn": [], "osqp": []}
    iters: dict[str, list[int]] = {"rnn": [], "osqp": []}
    unsolved = {"rnn": 0, "osqp": 0}
    active, rel = [], []
    pc = time.perf_counter
    with _quiet_c_stdout(), _no_gc():
        for qp in stream.qps:
            xs = {}
            for b, solver in solvers.items():
                t0 = pc()
                res = solver.solve(qp, warm_start=warm[b])
                times[b].append(pc() - t0)
                iters[b].append(int(res.iterations))
                ok = res.status == "solved"
                unsolved[b] += not ok
                warm[b] = stream.ctrl.shifted_warm_start(res) if ok else None
                xs[b] = np.asarray(res.x)
            active.append(_active(qp, xs["osqp"]))
            rel.append(float(np.max(np.abs(xs["rnn"] - xs["osqp"]))
                             / (1.0 + np.max(np.abs(xs["osqp"])))))
    return {"times": times, "iters": iters, "unsolved": unsolved,
            "active": np.array(active, dtype=bool), "rel": np.array(rel)}


def _qp_summary(rep: Mapping[str, Any], mask: np.ndarray | None = None) -> dict:
    t = {b: _ms(rep["times"][b]) for b in ("rnn", "osqp")}
    it = {b: np.asarray(rep["iters"][b], dtype=float) for b in ("rnn", "osqp")}
    if mask is not None:
        t = {b: v[mask] for b, v in t.items()}
        it = {b: v[mask] for b, v in it.items()}
    n = int(t["rnn"].size)
    if n == 0:
        return {"qps": 0, "rnn_ms_median": None, "osqp_ms_median": None,
                "ratio_rnn_osqp": None, "rnn_iterations_median": None}
    rnn, osqp_ = _med(t["rnn"]), _med(t["osqp"])
    return {"qps": n, "rnn_ms_median": rnn, "osqp_ms_median": osqp_,
            "ratio_rnn_osqp": rnn / osqp_, "rnn_iterations_median": _med(it["rnn"]),
            "osqp_iterations_median": _med(it["osqp"]), "rnn_ms_p95": _p95(t["rnn"]),
            "osqp_ms_p95": _p95(t["osqp"]), "rnn_ms_max": float(t["rnn"].max()),
            "osqp_ms_max": float(t["osqp"].max()),
            "rnn_iterations_max": float(it["rnn"].max())}


def bench_qp(cfg: BenchConfig, log: Callable[[str], None]
             ) -> tuple[dict, dict[str, Stream], dict]:
    """Record the E3.1 and E4.2 streams, replay them on both backends."""
    streams = {
        "e3_1": record_stream("e3_1", "e3_1", E31_VARIANT, "ExtendedKalmanFilter", "healthy",
                              cfg.e3_1_qp_steps),
        "e4_2": record_stream("e4_2", "e4_2", E42_VARIANT, "DualEKF", E42_CASE,
                              cfg.e4_2_qp_steps),
    }
    reps = {}
    for name, st in streams.items():
        log(f"qp stream {name}: {len(st.qps)} QPs (N={st.N}, Nu={st.Nu}); replaying")
        reps[name] = replay_stream(st)
    merged = {"times": {b: sum((r["times"][b] for r in reps.values()), []) for b in
                        ("rnn", "osqp")},
              "iters": {b: sum((r["iters"][b] for r in reps.values()), []) for b in
                        ("rnn", "osqp")}}
    active = np.concatenate([r["active"] for r in reps.values()])
    rel = np.concatenate([r["rel"] for r in reps.values()])
    doc = _qp_summary(merged)
    doc.update({
        "n_qps": doc.pop("qps"), "n_constrained": int(active.sum()),
        "constrained": _qp_summary(merged, active),
        "max_rel_diff_rnn_osqp": float(rel.max()) if rel.size else None,
        "unsolved": {b: int(sum(r["unsolved"][b] for r in reps.values()))
                     for b in ("rnn", "osqp")},
        "streams": {name: _stream_summary(streams[name], r) for name, r in reps.items()},
    })
    log(f"qp: rnn {doc['rnn_ms_median']:.3f} ms, osqp {doc['osqp_ms_median']:.3f} ms "
        f"(median per solve), ratio {doc['ratio_rnn_osqp']:.2f}")
    return doc, streams, reps


def _stream_summary(st: Stream, r: Mapping[str, Any]) -> dict:
    entry = _qp_summary(r)
    entry.update({"N": st.N, "Nu": st.Nu, "n_constrained": int(r["active"].sum()),
                  "constrained": _qp_summary(r, r["active"]),
                  "max_rel_diff_rnn_osqp": float(r["rel"].max()) if r["rel"].size else None,
                  "controller_ms_median": _med(_ms(st.controller_ms)),
                  "unsolved": r["unsolved"]})
    return entry


#: increment limits of the stress stream [N, N, N·m per sample]
STRESS_DU = (8.0, 8.0, 2.0)


def bench_qp_stress(cfg: BenchConfig, log: Callable[[str], None]) -> tuple[dict, dict]:
    """A constrained stream: E4.2 (G5) with increment limits STRESS_DU, so that most QPs
    have active rows (the thesis streams are nearly all unconstrained)."""
    du = list(STRESS_DU)
    st = record_stream("e4_2_du_limits", "e4_2", E42_VARIANT, "DualEKF", E42_CASE,
                       cfg.stress_qp_steps,
                       overrides={"du_min": [-v for v in du], "du_max": du})
    log(f"qp stress stream: {len(st.qps)} QPs with increment limits {du}; replaying")
    rep = replay_stream(st)
    entry = _stream_summary(st, rep)
    entry["setting"] = (f"E4.2 G5 with increment limits |du| <= {du} per sample "
                        f"({cfg.stress_qp_steps} steps)")
    log(f"qp stress: rnn {entry['rnn_ms_median']:.3f} ms, osqp "
        f"{entry['osqp_ms_median']:.3f} ms, ratio {entry['ratio_rnn_osqp']:.2f}")
    return entry, rep


# ----------------------------------------------------------------------------------
# Observers, FMU calls, E4.2 through the master
# ----------------------------------------------------------------------------------

OBSERVER_CASES = (("kf", "kf", {}), ("ekf", "ekf", {}),
                  ("dual_ekf_recurrent", "dual_ekf", {"derivative": "recurrent"}),
                  ("dual_ekf_static", "dual_ekf", {"derivative": "static"}))


def bench_observers(stream: Stream, log: Callable[[str], None]) -> list[dict]:
    """Each observer replayed on the stream's (y, u(k-1)); step_time medians."""
    from ..observers import make_observer
    from ..model.vehicle import load_vehicle
    params = load_vehicle("thesis_code")
    base = {k: v for k, v in stream.observer_table["table"].items() if k in ("Ts", "x0")}
    rows = []
    for name, kind, extra in OBSERVER_CASES:
        obs = make_observer(kind, params, {**base, **extra})
        times, bad = [], 0
        with _no_gc():
            for y, u in zip(stream.ys, stream.us):
                out = obs.step(y, u)
                times.append(out.step_time)
                bad += out.status != "ok"
        t = _ms(times[1:] if len(times) > 1 else times)   # sample 0: update only
        rows.append({"observer": name, "median_ms": _med(t), "p95_ms": _p95(t),
                     "steps": int(t.size), "not_ok": int(bad)})
        log(f"observer {name}: median {rows[-1]['median_ms']:.3f} ms")
    return rows


def bench_fmu_calls(fmu: Path, rounds: int) -> dict:
    """setReal(3) / doStep / getReal(3) rounds on ActuatorFaults through fmpy [us]."""
    from ..fmi.host import OK, FMUInstance
    inst = FMUInstance(fmu, "bench", logging_on=False)
    try:
        inst.initialize({})
        ins = [inst.vr(f"tau_cmd.{n}") for n in ("X", "Y", "N")]
        outs = [inst.vr(f"tau.{n}") for n in ("X", "Y", "N")]
        st, dt, gt = [], [], []
        pc = time.perf_counter
        values = [10.0, -20.0, 3.0]
        with _no_gc():
            for k in range(rounds):
                t0 = pc()
                inst.set_reals(ins, values)
                t1 = pc()
                status = inst.do_step(TS, k * TS)
                t2 = pc()
                inst.get_reals(outs)
                t3 = pc()
                if status != OK:
                    raise ConfigError(f"{fmu.name} answered status {status} to doStep")
                st.append(t1 - t0)
                dt.append(t2 - t1)
                gt.append(t3 - t2)
    finally:
        inst.terminate()
    rnd = np.add(np.add(st, dt), gt) * 1e6
    return {"unit": fmu.stem, "rounds": int(rounds), "calls_per_round": 3,
            "set_real_us": _med(np.asarray(st) * 1e6), "do_step_us": _med(np.asarray(dt) * 1e6),
            "get_real_us": _med(np.asarray(gt) * 1e6), "round_us": _med(rnd),
            "round_p95_us": _p95(rnd), "per_call_us": _med(rnd) / 3.0}


def e4_2_fmus() -> list[str]:
    from ..experiments.scenario import FAULTS_FMU, PLANT_FMU, load_scenario
    v = _variant(load_scenario("e4_2"), E42_VARIANT, "MPCRNN", "DualEKF")
    return sorted({PLANT_FMU, FAULTS_FMU, v.observer, v.controller})


def bench_e4_2(fmus: Mapping[str, Path], steps: int | None,
               log: Callable[[str], None]) -> dict:
    """One E4.2 run (G5, no drift, AFT MPC-RNN + dual EKF) through the fmpy master."""
    from ..experiments.experiment import RunSpec, run_fmu
    from ..experiments.scenario import load_scenario
    scn = load_scenario("e4_2")
    if steps is not None and steps != scn.steps:
        scn = dataclasses.replace(scn, T=steps * scn.Ts)
    v = _variant(scn, E42_VARIANT, "MPCRNN", "DualEKF")
    spec = RunSpec(E42_CASE, scn.cases[E42_CASE], 0.0, v, scn.seed)
    stamps: list[float] = []
    pc = time.perf_counter
    t0 = pc()
    cols = run_fmu(scn, spec, fmus, progress=lambda i: stamps.append(pc()))
    wall = pc() - t0
    ctrl = np.asarray(cols["controller.solve_time"])
    obs = np.asarray(cols["observer.step_time"])
    per_step = float(np.median(np.diff(stamps))) if len(stamps) > 1 else wall
    setup = max(0.0, stamps[0] - t0 - per_step) if stamps else 0.0
    stepping = stamps[-1] - stamps[0] + per_step if stamps else wall
    fallbacks = int(np.sum(np.asarray(cols.get("controller.fallback", [0])) > 0.5))
    calls = _fmi_calls_per_step(fmus, spec)
    plant_ms = _plant_step_ms(scn, min(200, scn.steps))
    out = {"wall_s": wall, "steps": scn.steps, "case": E42_CASE, "variant": v.name,
           "fmus": 4, "setup_s": setup, "stepping_s": stepping,
           "teardown_s": max(0.0, wall - setup - stepping),
           "per_step_ms_median": per_step * 1e3,
           "controller_ms_median": _med(ctrl * 1e3), "observer_ms_median": _med(obs * 1e3),
           "controller_s_total": float(ctrl.sum()), "observer_s_total": float(obs.sum()),
           "plant_faults_master_s_total": max(0.0, stepping - float(ctrl.sum())
                                              - float(obs.sum())),
           "controller_fallbacks": fallbacks,
           "fmi_calls_per_step": calls,
           "plant_step_ms_in_process": plant_ms}
    log(f"E4.2 through the master: {scn.steps} steps, {wall:.2f} s wall")
    return out


def _fmi_calls_per_step(fmus: Mapping[str, Path], spec) -> int:
    """FMI calls the master makes per communication step: per unit one setReal (if it
    has inputs), one doStep, one getReal, one getInteger/getBoolean per such output."""
    from fmpy import read_model_description
    from ..experiments.scenario import FAULTS_FMU, PLANT_FMU
    n = 0
    for name in (PLANT_FMU, FAULTS_FMU, spec.variant.observer, spec.variant.controller):
        md = read_model_description(str(fmus[name]))
        ins = [v for v in md.modelVariables if v.causality == "input"]
        outs = [v for v in md.modelVariables if v.causality == "output"]
        n += (1 if ins else 0) + 2 + sum(v.type in ("Integer", "Boolean") for v in outs)
    return n


def _plant_step_ms(scn, steps: int) -> float:
    """Median in-process Plant.step [ms] (RK4, 0.01 s substeps, noise), for the split of
    the master's time."""
    from ..model.plant import Plant, PlantConfig
    from ..model.vehicle import load_vehicle
    plant = Plant(load_vehicle(scn.plant_model),
                  PlantConfig(x0=scn.x0, seed=scn.seed, drift_bound=scn.drift_bound))
    tau = np.array([10.0, 5.0, 1.0])
    times = []
    pc = time.perf_counter
    with _no_gc():
        for _ in range(max(1, steps)):
            t0 = pc()
            plant.step(tau, scn.Ts)
            times.append(pc() - t0)
    return _med(_ms(times))


# ----------------------------------------------------------------------------------
# Targets, thesis tables, figures
# ----------------------------------------------------------------------------------

def _row(rows: list[dict], controller: str, backend: str | None, N: int, Nu: int):
    for r in rows:
        if r["controller"] == controller and r["N"] == N and r["Nu"] == Nu and \
                (backend is None or r["backend"] == backend):
            return r
    return None


def _target(name: str, value: float | None, limit: float, unit: str, note: str = "",
            evaluable: bool = True) -> dict:
    met = None if value is None or not evaluable else bool(value <= limit)
    return {"name": name, "target": f"<= {limit:g} {unit}".strip(), "value": value,
            "met": met, "note": note}


def targets(doc: dict) -> list[dict]:
    rows, e4 = doc["controller"], doc.get("controller_e4_2", [])
    g = _row(rows, "mpc-rnn", "rnn", 20, 5)
    e = _row(e4, "mpc-rnn", "rnn", 20, 5)
    a, b = _row(rows, "mpc-rnn", "rnn", 8, 1), _row(rows, "mpc-rnn", "rnn", 11, 5)
    steps = doc.get("e4_2_steps")
    out = [
        _target("MPC-RNN step median, N=20 Nu=5 (grid, E3.2 setting)",
                g["median_ms"] if g else None, TARGETS["mpc_rnn_step_ms_N20_Nu5"], "ms"),
        _target("MPC-RNN step median, N=20 Nu=5 (E4.2 setting)",
                e["median_ms"] if e else None, TARGETS["mpc_rnn_step_ms_N20_Nu5"], "ms"),
        _target("RNN/OSQP per-solve time ratio (medians)", doc["qp"]["ratio_rnn_osqp"],
                TARGETS["ratio_rnn_osqp"], ""),
        _target("E4.2 run wall time (1000 steps, 4 FMUs)", doc.get("e4_2_wall_s"),
                TARGETS["e4_2_wall_s"], "s",
                "" if steps == 1000 else f"not evaluated: the run had {steps} steps",
                evaluable=steps == 1000),
        _target("MPC-RNN growth (N=8,Nu=1) -> (N=11,Nu=5)",
                b["median_ms"] / a["median_ms"] if a and b else None,
                TARGETS["growth_N8_Nu1_to_N11_Nu5"], "x"),
    ]
    return out


def thesis_block() -> dict:
    from ..experiments.thesis import TABLE_3_5_MS, TABLE_3_7_MS, TABLE_3_7_N, TABLE_4_11_MS
    return {"table_3_5_ms": dict(TABLE_3_5_MS),
            "table_3_7_N": list(TABLE_3_7_N),
            "table_3_7_ms": {f"{c} Nu={nu}": list(v) for (c, nu), v in TABLE_3_7_MS.items()},
            "table_4_11_ms": {k: list(v) for k, v in TABLE_4_11_MS.items()},
            "machine": "2.67 GHz quad-core, MATLAB (thesis; its MPC-RNN used quadprog)"}


def _fmt_ms(v: float | None) -> str:
    if v is None:
        return "-"
    return f"{v:.3g}" if v < 100 else f"{v:.0f}"


def _table(rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def format_tables(doc: dict) -> str:
    """The printed report: the thesis's Tables 3.5, 3.7, 4.11 beside ours, QP, observers,
    FMU overhead, E4.2 wall, targets."""
    from ..experiments.thesis import TABLE_3_5_MS, TABLE_3_7_MS, TABLE_3_7_N, TABLE_4_11_MS
    rows, e4 = doc["controller"], doc.get("controller_e4_2", [])
    m = doc["machine"]
    out = [f"machine: {m['cpu_model']}, {m['cores']} cores, python {m['python']}, numpy "
           f"{m['numpy']}, BLAS threads {m['blas_threads'] or m['blas_threads_env']}, "
           f"load average {m['loadavg']} at start, {m.get('loadavg_end')} at end"
           + ("; shared with other jobs" if m.get("shared_with_other_jobs") else "")
           + (" (quick)" if doc["settings"]["quick"] else "")]

    def cell(ctrl, backend, N, Nu, src=rows):
        r = _row(src, ctrl, backend, N, Nu)
        return _fmt_ms(r["median_ms"]) if r else "-"

    out.append("\nTable 3.5 (E3.1, N = 9, Nu = 1): controller time per step [ms], "
               "median; thesis in brackets")
    t = [["controller", "ours", "thesis"],
         ["LMPC", cell("lmpc", None, 9, 1), f"[{TABLE_3_5_MS['LMPC']:g}]"],
         ["NMPC", cell("nmpc", None, 9, 1), f"[{TABLE_3_5_MS['NMPC']:g}]"],
         ["MPC-RNN (rnn)", cell("mpc-rnn", "rnn", 9, 1), f"[{TABLE_3_5_MS['MPC-RNN']:g}]"],
         ["MPC-RNN (osqp)", cell("mpc-rnn", "osqp", 9, 1), "-"]]
    out.append(_table(t))

    out.append("\nTable 3.7 (E3.2): median controller time per step [ms], thesis in "
               "brackets")
    t = [["Nu", "controller"] + [f"N = {N}" for N in TABLE_3_7_N]]
    for Nu in (1, 3, 5):
        for label, ctrl, backend in (("MPC-RNN", "mpc-rnn", "rnn"), ("NMPC", "nmpc", None)):
            th = TABLE_3_7_MS[(label, Nu)]
            t.append([str(Nu), label] + [f"{cell(ctrl, backend, N, Nu)} [{v:g}]"
                                         for N, v in zip(TABLE_3_7_N, th)])
    out.append(_table(t))

    Ns = sorted({r["N"] for r in rows})
    Nus = sorted({r["Nu"] for r in rows})
    out.append("\nWhole grid (E3.2 setting): median [p95] controller time per step [ms]")
    t = [["controller", "Nu"] + [f"N = {N}" for N in Ns]]
    for case in dict.fromkeys((r["controller"], r["backend"]) for r in rows):
        for Nu in Nus:
            cells = []
            for N in Ns:
                r = _row(rows, case[0], case[1], N, Nu)
                cells.append(f"{_fmt_ms(r['median_ms'])} [{_fmt_ms(r['p95_ms'])}]" if r
                             else "-")
            if any(c != "-" for c in cells):
                t.append([f"{case[0]} ({case[1]})", str(Nu)] + cells)
    out.append(_table(t))

    out.append("\nTable 4.11 (E4.2, N = 20, Nu = 5): controller time per step [ms], "
               "median; thesis range in brackets")
    ft, aft = TABLE_4_11_MS["FT-NMPC"], TABLE_4_11_MS["AFT MPC-RNN"]
    e = doc.get("e4_2") or {}
    t = [["controller", "ours (E4.2 setting)", "ours (grid)", "ours (FMU, E4.2 run)",
          "thesis"],
         ["FT-NMPC", cell("nmpc", None, 20, 5, e4), cell("nmpc", None, 20, 5), "-",
          f"[{ft[0]:g}-{ft[1]:g}]"],
         ["AFT MPC-RNN (rnn)", cell("mpc-rnn", "rnn", 20, 5, e4),
          cell("mpc-rnn", "rnn", 20, 5), _fmt_ms(e.get("controller_ms_median")),
          f"[{aft[0]:g}-{aft[1]:g}]"],
         ["AFT MPC-RNN (osqp)", cell("mpc-rnn", "osqp", 20, 5, e4),
          cell("mpc-rnn", "osqp", 20, 5), "-", "-"],
         ["LMPC", cell("lmpc", None, 20, 5, e4), cell("lmpc", None, 20, 5), "-", "-"]]
    out.append(_table(t))

    q = doc["qp"]
    out.append("\nQP solvers on the recorded MPC QPs (per solve, median [ms]; "
               "iterations median)")
    t = [["stream", "QPs", "constrained", "rnn ms", "osqp ms", "rnn/osqp", "rnn it",
          "osqp it", "constrained: rnn ms", "osqp ms"]]
    qs = doc.get("qp_stress")
    extra = [("stress: du limits", qs)] if qs else []
    for name, s in list(q["streams"].items()) + [("all", q)] + extra:
        c = s["constrained"]
        t.append([name, str(s.get("qps", s.get("n_qps"))), str(s["n_constrained"]),
                  _fmt_ms(s["rnn_ms_median"]), _fmt_ms(s["osqp_ms_median"]),
                  f"{s['ratio_rnn_osqp']:.2f}", f"{s['rnn_iterations_median']:g}",
                  f"{s['osqp_iterations_median']:g}", _fmt_ms(c["rnn_ms_median"]),
                  _fmt_ms(c["osqp_ms_median"])])
    out.append(_table(t))
    if qs:
        out.append(f"(stress stream, not in 'all': {qs['setting']}; p95 rnn "
                   f"{_fmt_ms(qs['rnn_ms_p95'])} ms, osqp {_fmt_ms(qs['osqp_ms_p95'])} ms; "
                   f"max rnn iterations {qs['rnn_iterations_max']:g})")

    out.append("\nObservers (E4.2 stream replayed): step time, median [ms]")
    out.append(_table([["observer", "median ms", "p95 ms"]] +
                      [[r["observer"], _fmt_ms(r["median_ms"]), _fmt_ms(r["p95_ms"])]
                       for r in doc["observer"]]))
    f = doc["fmu_overhead"]
    out.append(f"\nFMU call overhead (ActuatorFaults via fmpy): "
               f"{doc['fmu_overhead_us_per_call']:.1f} us per call (setReal "
               f"{f['set_real_us']:.1f}, doStep {f['do_step_us']:.1f}, getReal "
               f"{f['get_real_us']:.1f} us)")
    plant_s = e["plant_step_ms_in_process"] * e["steps"] / 1e3
    fmi_s = e["fmi_calls_per_step"] * doc["fmu_overhead_us_per_call"] * e["steps"] / 1e6
    out.append(f"E4.2 through the master ({doc['e4_2_steps']} steps, 4 FMUs): "
               f"{doc['e4_2_wall_s']:.2f} s wall (setup {e['setup_s']:.2f} s; controller "
               f"{e['controller_s_total']:.2f} s, observer {e['observer_s_total']:.2f} s, "
               f"plant + faults + master {e['plant_faults_master_s_total']:.2f} s, of "
               f"which plant ~{plant_s:.2f} s and {e['fmi_calls_per_step']} FMI calls per "
               f"step ~{fmi_s:.2f} s)")

    out.append("\nTargets (reported, not asserted)")
    t = [["target", "limit", "ours", "met"]]
    for tg in doc["targets"]:
        v = tg["value"]
        t.append([tg["name"], tg["target"], "-" if v is None else f"{v:.3g}",
                  {True: "yes", False: "NO", None: "n/a"}[tg["met"]]
                  + (f" ({tg['note']})" if tg["note"] else "")])
    out.append(_table(t))
    return "\n".join(out)


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def write_figures(doc: dict, reps: Mapping[str, dict], out: Path) -> list[Path]:
    """growth.png (median controller time vs N, one line per Nu, per controller) and
    qp_times.png (per-solve time distributions of both backends)."""
    from ..experiments.thesis import TABLE_3_7_MS, TABLE_3_7_N
    plt = _plt()
    from matplotlib.ticker import NullFormatter
    paths = []
    cases = list(dict.fromkeys((r["controller"], r["backend"]) for r in doc["controller"]))
    nus = sorted({r["Nu"] for r in doc["controller"]} | {1, 3, 5})

    def color(Nu: int) -> str:
        return f"C{nus.index(Nu) % 10}"

    ncol = 2
    nrow = max(1, math.ceil(len(cases) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(11, 4 * nrow), squeeze=False)
    for ax, case in zip(axes.ravel(), cases):
        sel = [r for r in doc["controller"] if (r["controller"], r["backend"]) == case]
        for Nu in sorted({r["Nu"] for r in sel}):
            pts = sorted((r["N"], r["median_ms"]) for r in sel if r["Nu"] == Nu)
            ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", color=color(Nu),
                    label=f"Nu = {Nu}")
        thesis_key = {"mpc-rnn": "MPC-RNN", "nmpc": "NMPC"}.get(case[0])
        if thesis_key and case[1] in ("rnn", "lm"):
            for Nu in (1, 3, 5):
                ax.plot(TABLE_3_7_N, TABLE_3_7_MS[(thesis_key, Nu)], "x:", color=color(Nu),
                        alpha=0.7, label=f"thesis Table 3.7, Nu = {Nu}")
        ax.set_yscale("log")
        ax.set_xlabel("prediction horizon N")
        ax.set_ylabel("median step time [ms]")
        ax.set_title(f"{case[0]} ({case[1]})")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    for ax in axes.ravel()[len(cases):]:
        ax.set_visible(False)
    fig.suptitle("Controller step time vs horizon (E3.2 setting, true-state feedback)")
    fig.tight_layout()
    paths.append(out / "growth.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, max(1, len(reps)), figsize=(5.5 * max(1, len(reps)), 4),
                             squeeze=False)
    for ax, (name, r) in zip(axes.ravel(), reps.items()):
        allt = np.concatenate([_ms(r["times"][b]) for b in ("rnn", "osqp")])
        lo, hi = max(1e-3, float(allt.min())), max(2e-3, float(allt.max()))
        bins = np.logspace(np.log10(lo), np.log10(hi), 40)
        for b in ("rnn", "osqp"):
            ax.hist(_ms(r["times"][b]), bins=bins, alpha=0.6,
                    label=f"{b} (median {_med(_ms(r['times'][b])):.3f} ms)")
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("solve time [ms]")
        ax.set_ylabel("QPs")
        ax.set_title(f"{name} QP stream")
        ax.legend(fontsize=8)
    fig.tight_layout()
    paths.append(out / "qp_times.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


# ----------------------------------------------------------------------------------
# Entry points
# ----------------------------------------------------------------------------------

def _stderr(msg: str) -> None:
    sys.stderr.write(f"[bench] {msg}\n")
    sys.stderr.flush()


def measure(cfg: BenchConfig | None = None, *, fmus: Mapping[str, Path] | None = None,
            log: Callable[[str], None] | None = None) -> tuple[dict, dict]:
    """Run every measurement; returns (the bench.json document, the QP replays for the
    figures). ``fmus``: name -> FMU path (default: :func:`auvftc.fmi.build.ensure_built`)."""
    cfg = cfg or BenchConfig.preset()
    log = log or _stderr
    before = limit_blas_threads(None)
    try:
        return _measure(cfg, fmus, log)
    finally:
        limit_blas_threads(before)      # leave the process as it was (e.g. under pytest)


def _measure(cfg: BenchConfig, fmus: Mapping[str, Path] | None,
             log: Callable[[str], None]) -> tuple[dict, dict]:
    t_start = time.perf_counter()
    cpu_start = time.process_time()
    threads = limit_blas_threads(1)
    mach = machine_info()
    mach["blas_threads"] = threads
    log(f"machine: {mach['cpu_model']}, {mach['cores']} cores, load {mach['loadavg']}, "
        f"BLAS threads {threads or mach['blas_threads_env']}")
    build_s = 0.0
    if fmus is None:
        from ..fmi.build import ensure_built
        t0 = time.perf_counter()
        fmus = ensure_built(e4_2_fmus())
        build_s = time.perf_counter() - t0
    missing = [n for n in e4_2_fmus() if n not in fmus or not Path(fmus[n]).is_file()]
    if missing:
        raise ConfigError(f"bench: FMU(s) {', '.join(missing)} not available "
                          "(run 'auvftc build')")
    qp_doc, streams, reps = bench_qp(cfg, log)
    stress, reps["e4_2_du_limits"] = bench_qp_stress(cfg, log)
    # the thesis's Figure 3.2: the network converging on the first E4.2 QP (input limits
    # active), integrated as the literal constant-step network from z(0) = 0
    conv = None
    if cfg.figures and streams["e4_2"].qps:
        from ..experiments.report import network_trajectory
        tr = network_trajectory(streams["e4_2"].qps[0])
        reps["convergence"] = (streams["e4_2"].qps[0], tr)
        conv = {"qp": "first QP of the E4.2 stream", "euler_iterations": tr["iterations"],
                "neural_time_s": tr["converged_t"], "sample_time_s": 0.2,
                "max_abs_diff_osqp": float(np.max(np.abs(tr["x_rnn"] - tr["x_osqp"])))}
        log(f"network convergence (Figure 3.2): {tr['iterations']} Euler steps, "
            f"{tr['converged_t'] * 1e3:.3g} ms neural time")
    controller = bench_controllers(cfg, log)
    controller_e4, profile = bench_controllers_e4(cfg, log)
    observers = bench_observers(streams["e4_2"], log)
    fmu = bench_fmu_calls(Path(fmus["ActuatorFaults"]), cfg.fmu_rounds)
    log(f"FMU call overhead: {fmu['per_call_us']:.1f} us per call")
    e42 = bench_e4_2(fmus, cfg.e4_2_steps, log)
    load_end = [round(v, 2) for v in os.getloadavg()]
    mach["loadavg_end"] = load_end
    # the end value counts the benchmark's own busy process (about 1)
    mach["shared_with_other_jobs"] = bool(mach["loadavg"][0] > 0.5
                                          or load_end[0] - 1.0 > 0.5)
    mach["cpu_time_over_wall"] = (time.process_time() - cpu_start) / max(
        1e-9, time.perf_counter() - t_start)
    doc = {
        "machine": mach,
        "settings": {**cfg.to_dict(),
                     "grid_setting": "E3.2: E3.1 setpoint [2.4, 2, pi/4], Q = 1e4 I6, "
                                     "R = I3, healthy, true-state feedback, plant RK4 "
                                     "(4 substeps), no noise",
                     "e4_setting": "E4.2: cosine reference, Q = 5e4 I6, N = 20, Nu = 5, "
                                   "LOE G5 from k = 50 in plant and gamma_hat, true-state "
                                   "feedback",
                     "timing": "solve_time / step_time measured inside each component; "
                               "gc disabled in timed loops; medians"},
        "qp": qp_doc,
        "qp_stress": stress,
        "rnn_convergence": conv,
        "controller": controller,
        "controller_e4_2": controller_e4,
        "profile": profile,
        "observer": observers,
        "fmu_overhead_us_per_call": fmu["per_call_us"],
        "fmu_overhead": fmu,
        "e4_2_wall_s": e42["wall_s"],
        "e4_2_steps": e42["steps"],
        "e4_2": e42,
        "fmu_build_s": build_s,
        "thesis": thesis_block(),
    }
    doc["targets"] = targets(doc)
    doc["total_s"] = time.perf_counter() - t_start
    return doc, reps


def run_bench(out: Path, *, quick: bool = False, force: bool = False,
              config: BenchConfig | None = None, fmus: Mapping[str, Path] | None = None,
              log: Callable[[str], None] | None = None) -> dict:
    """Measure and write ``out`` (bench.json, growth.png, qp_times.png, table.txt);
    never overwrites a non-empty ``out`` unless ``force``. Returns the document."""
    from ..experiments.results import check_output_dir, prepare_output_dir
    cfg = config or BenchConfig.preset(quick)
    out = Path(out)
    check_output_dir(out, force)
    with prepare_output_dir(out, force) as tmp:
        doc, reps = measure(cfg, fmus=fmus, log=log)
        text = json.dumps(doc, indent=2, allow_nan=False)
        (tmp / "bench.json").write_text(text + "\n")
        (tmp / "table.txt").write_text(format_tables(doc) + "\n")
        convergence = reps.pop("convergence", None)
        if cfg.figures:
            write_figures(doc, reps, tmp)
            if convergence is not None:
                from ..experiments.report import network_convergence_figure
                network_convergence_figure(convergence[0], tmp / "rnn_convergence.png",
                                           Ts=0.2, title="E4.2, first sample: projection "
                                           "network (Figure 3.2)")
    return doc
