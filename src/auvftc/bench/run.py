"""The orchestration: :func:`measure` runs every benchmark family in a fixed order and
assembles the bench.json document; :func:`run_bench` writes it with the table and the
figures into a results folder."""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from ..errors import ConfigError
from .common import BenchConfig, limit_blas_threads, machine_info
from .controllers import bench_controllers, bench_controllers_e4, bench_nplt
from .e4_2 import bench_e4_2, e4_2_fmus
from .standalone import bench_standalone
from .figures import write_figures
from .fmu import bench_fmu_calls
from .kernel import GROWTH_N, GROWTH_NU, bench_kernel, fast_growth
from .observers import bench_observers
from .peers import bench_peers
from .qp import Stream, bench_qp, bench_qp_stress
from .scale import bench_scale
from .tables import format_tables, targets, thesis_block

__all__ = ["measure", "run_bench"]

#: CPU-seconds per wall second below which the machine counts as loaded
LOADED_BELOW = 0.9

#: the "settings" entries that describe the setting (the rest is BenchConfig.to_dict())
SETTING_NOTES = {
    "grid_setting": "E3.2: E3.1 setpoint [2.4, 2, pi/4], Q = 1e4 I6, R = I3, healthy, "
                    "true-state feedback, plant RK4 (4 substeps), no noise",
    "e4_setting": "E4.2: cosine reference, Q = 5e4 I6, N = 20, Nu = 5, LOE G5 from "
                  "k = 50 in plant and gamma_hat, true-state feedback",
    "timing": "solve_time / step_time measured inside each component; gc disabled in "
              "timed loops; medians",
}


def _stderr(msg: str) -> None:
    sys.stderr.write(f"[bench] {msg}\n")
    sys.stderr.flush()


def measure(cfg: BenchConfig | None = None, *, fmus: Mapping[str, Path] | None = None,
            standalone_fmus: Mapping[str, Path] | None = None,
            log: Callable[[str], None] | None = None) -> tuple[dict, dict]:
    """Run every measurement; returns (the bench.json document, the QP replays for the
    figures). ``fmus``: name -> FMU path (default: :func:`auvftc.fmi.build.ensure_built`);
    ``standalone_fmus``: unit -> standalone FMU path (default: built for the run)."""
    cfg = cfg or BenchConfig.preset()
    log = log or _stderr
    before = limit_blas_threads(None)
    try:
        return _measure(cfg, fmus, standalone_fmus, log)
    finally:
        limit_blas_threads(before)      # leave the process as it was (e.g. under pytest)


def _available_fmus(fmus: Mapping[str, Path] | None) -> tuple[Mapping[str, Path], float]:
    """The E4.2 FMUs (built if none are given) and the build time [s] (0 if given)."""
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
    return fmus, build_s


def _convergence(cfg: BenchConfig, stream: Stream, reps: dict,
                 log: Callable[[str], None]) -> dict | None:
    """The thesis's Figure 3.2: the network converging on the first E4.2 QP (input
    limits active), integrated as the literal constant-step network from z(0) = 0.
    Stores (QP, trajectory) as ``reps["convergence"]`` for the figure."""
    if not (cfg.figures and stream.qps):
        return None
    from ..experiments.report import network_trajectory
    tr = network_trajectory(stream.qps[0])
    reps["convergence"] = (stream.qps[0], tr)
    log(f"network convergence (Figure 3.2): {tr['iterations']} Euler steps, "
        f"{tr['converged_t'] * 1e3:.3g} ms neural time")
    return {"qp": "first QP of the E4.2 stream", "euler_iterations": tr["iterations"],
            "neural_time_s": tr["converged_t"], "sample_time_s": 0.2,
            "max_abs_diff_osqp": float(np.max(np.abs(tr["x_rnn"] - tr["x_osqp"])))}


def _cpu_s() -> float:
    """CPU time [s] of this process and of its finished children: the scale family's
    worker processes do its work while this process waits for them, and counting only
    our own CPU would call the machine loaded for that waiting."""
    t = os.times()
    return time.process_time() + t.children_user + t.children_system


def _finish_machine(mach: dict, t_start: float, cpu_start: float) -> None:
    """Add the end load and the CPU-seconds per wall second to the machine block."""
    load_end = [round(v, 2) for v in os.getloadavg()]
    mach["loadavg_end"] = load_end
    # the end value counts the benchmark's own busy process (about 1)
    mach["shared_with_other_jobs"] = bool(mach["loadavg"][0] > 0.5
                                          or load_end[0] - 1.0 > 0.5)
    mach["cpu_time_over_wall"] = (_cpu_s() - cpu_start) / max(
        1e-9, time.perf_counter() - t_start)
    # the benchmark is one busy thread: less than 0.9 CPU-seconds per wall second means
    # it was waiting for the CPU (other jobs), so every figure is inflated
    mach["loaded"] = bool(mach["cpu_time_over_wall"] < LOADED_BELOW)


#: timed E4.2 runs per kernel (alternating fast, reference), after an untimed warm-up
E42_REPEATS = 3
#: steps of each kernel's untimed warm-up run (imports, FMU extraction, kernel loading)
E42_WARMUP_STEPS = 10


def _e4_2_fast_and_reference(fmus: Mapping[str, Path], steps: int | None,
                             log: Callable[[str], None]) -> tuple[dict, dict]:
    """The E4.2 master run with the fast and with the reference kernels (controller,
    observer and plant, :data:`auvftc.bench.e4_2.KERNEL_UNITS`):
    both warmed up first (the first run of a process pays the imports and the FMU
    extraction), then E42_REPEATS runs of each, alternating; of each kernel the run of
    median wall time."""
    for kernel in ("fast", "reference"):
        bench_e4_2(fmus, E42_WARMUP_STEPS, lambda _msg: None, kernel=kernel)
    runs: dict[str, list[dict]] = {"fast": [], "reference": []}
    for _ in range(E42_REPEATS):
        for kernel in runs:
            runs[kernel].append(bench_e4_2(fmus, steps, log, kernel=kernel))

    def median_run(rs: list[dict]) -> dict:
        return sorted(rs, key=lambda r: r["wall_s"])[len(rs) // 2]
    return median_run(runs["fast"]), median_run(runs["reference"])


def _measure(cfg: BenchConfig, fmus: Mapping[str, Path] | None,
             standalone_fmus: Mapping[str, Path] | None,
             log: Callable[[str], None]) -> tuple[dict, dict]:
    """Every selected family (``cfg.only``; all by default) in a fixed order. A family
    not selected leaves its keys out of the document."""
    t_start = time.perf_counter()
    cpu_start = _cpu_s()
    threads = limit_blas_threads(1)
    mach = machine_info()
    mach["blas_threads"] = threads
    log(f"machine: {mach['cpu_model']}, {mach['cores']} cores, load {mach['loadavg']}, "
        f"BLAS threads {threads or mach['blas_threads_env']}")
    runs = cfg.runs
    doc: dict = {"machine": mach, "settings": {**cfg.to_dict(), **SETTING_NOTES}}
    reps: dict = {}
    build_s = 0.0
    if any(runs(f) for f in ("fmu", "e4_2", "standalone", "scale")):
        fmus, build_s = _available_fmus(fmus)
    if any(runs(f) for f in ("qp", "kernel", "observers")):
        # kernel and observers replay the QP family's recorded streams
        qp_doc, streams, reps = bench_qp(cfg, log)
        stress, reps["e4_2_du_limits"] = bench_qp_stress(cfg, log)
        doc.update(qp=qp_doc, qp_stress=stress,
                   rnn_convergence=_convergence(cfg, streams["e4_2"], reps, log))
    if runs("kernel"):
        kernel = bench_kernel(streams["e4_2"], log)
        kernel["growth"] = fast_growth(cfg.kernel_N or GROWTH_N,
                                       cfg.kernel_Nu or GROWTH_NU, cfg.warmup,
                                       cfg.kernel_steps, log)
        doc["kernel"] = kernel
    if runs("controllers"):
        doc["controller"] = bench_controllers(cfg, log)
        doc["controller_e4_2"], doc["profile"] = bench_controllers_e4(cfg, log)
        doc["controllers"] = bench_nplt(cfg.nplt_steps, log)
    if runs("observers"):
        doc["observer"] = bench_observers(streams["e4_2"], log)
    if runs("fmu"):
        fmu = bench_fmu_calls(Path(fmus["ActuatorFaults"]), cfg.fmu_rounds)
        log(f"FMU call overhead: {fmu['per_call_us']:.1f} us per call")
        doc.update(fmu_overhead_us_per_call=fmu["per_call_us"], fmu_overhead=fmu)
    if runs("e4_2"):
        e42, e42_ref = _e4_2_fast_and_reference(fmus, cfg.e4_2_steps, log)
        e42["reference"] = {k: e42_ref[k] for k in (
            "wall_s", "cpu_s", "controller_ms_median", "per_step_ms_median",
            "controller_fallbacks", "observer_ms_median", "controller_s_total",
            "observer_s_total", "plant_faults_master_s_total", "plant_step_ms_in_process")}
        e42["wall_ratio_fast_reference"] = e42["wall_s"] / e42_ref["wall_s"]
        e42["cpu_ratio_fast_reference"] = e42["cpu_s"] / max(1e-9, e42_ref["cpu_s"])
        doc.update(e4_2_wall_s=e42["wall_s"], e4_2_steps=e42["steps"], e4_2=e42)
    if runs("standalone"):
        doc["standalone"] = bench_standalone(cfg, python_fmus=fmus,
                                             standalone_fmus=standalone_fmus, log=log)
    if runs("scale"):
        doc["scale"] = bench_scale(cfg.scale_runs, cfg.scale_steps,
                                   tuple(cfg.scale_executors), fmus, log)
    if runs("peers"):
        doc["peers"] = bench_peers(cfg, log)
    _finish_machine(mach, t_start, cpu_start)
    doc["fmu_build_s"] = build_s
    doc["thesis"] = thesis_block()
    doc["targets"] = targets(doc)
    doc["total_s"] = time.perf_counter() - t_start
    return doc, reps


def run_bench(out: Path, *, quick: bool = False, force: bool = False,
              config: BenchConfig | None = None, fmus: Mapping[str, Path] | None = None,
              standalone_fmus: Mapping[str, Path] | None = None,
              log: Callable[[str], None] | None = None) -> dict:
    """Measure and write ``out`` (bench.json, growth.png, qp_times.png, table.txt;
    the PNGs only when the controller and QP families ran); never overwrites a
    non-empty ``out`` unless ``force``. Returns the document."""
    from ..experiments.results import check_output_dir, prepare_output_dir
    cfg = config or BenchConfig.preset(quick)
    out = Path(out)
    check_output_dir(out, force)
    with prepare_output_dir(out, force) as tmp:
        doc, reps = measure(cfg, fmus=fmus, standalone_fmus=standalone_fmus, log=log)
        text = json.dumps(doc, indent=2, allow_nan=False)
        (tmp / "bench.json").write_text(text + "\n")
        (tmp / "table.txt").write_text(format_tables(doc) + "\n")
        convergence = reps.pop("convergence", None)
        # the figures draw the controller grid and the QP streams
        if cfg.figures and "controller" in doc and "qp" in doc:
            write_figures(doc, reps, tmp)
            if convergence is not None:
                from ..experiments.report import network_convergence_figure
                network_convergence_figure(convergence[0], tmp / "rnn_convergence.png",
                                           Ts=0.2, title="E4.2, first sample: projection "
                                           "network (Figure 3.2)")
    return doc
