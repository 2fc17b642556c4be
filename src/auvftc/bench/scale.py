"""Throughput of ``auvftc run`` (``scale`` in bench.json, docs/scale.md): runs per second with
1 and 2 workers for each executor (worker processes; a Dask LocalCluster), the CPU time
beside the wall time, and the per-run overhead.

Executors: ``inline`` (``auvftc run --jobs 1``: the runs in this process), ``processes``
(spawned worker processes, ``--jobs N``; 1 and 2 here), ``dask`` (a LocalCluster of 1 and
2 single-threaded workers). The runs: ``scale_runs`` runs (seeds 1, 2, ...) of E4.2's AFT MPC-RNN + dual EKF under G5
(4 FMUs), ``scale_steps`` steps each, through :mod:`auvftc.experiments.executors` exactly
as ``auvftc run`` does (FMUs shipped once per worker as bytes, every result returned to
this process). Per executor and worker count:

* ``startup_s``: starting the workers (spawn, imports), shipping the FMUs and one
  one-step warm-up run per worker;
* ``wall_s``, ``runs_per_s``: from the first task sent to the last result received;
* ``cpu_s``: CPU time of the runs in the workers (``time.process_time`` around each
  run, summed); ``client_cpu_s``: this process's CPU time meanwhile;
* ``speedup``: runs/s over the same executor's 1-worker runs/s.

The per-run overhead (``overhead_s_per_run``): the wall time per run of ``scale_runs``
one-step runs through the executor with one worker (FMU instantiation from the cached
extraction, initialisation, the one step, teardown, metrics, the result's return and the
scheduling), i.e. everything a run costs besides its steps; ``startup_s / runs`` adds
the spawn, amortised. Dask is skipped (``skipped`` says why) when it is not installed.
"""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Callable, Mapping

__all__ = ["bench_scale", "scale_lines", "SCALE_TARGETS"]

#: the issue's targets (reported, never asserted)
SCALE_TARGETS = {"overhead_s_per_run": 0.1, "speedup_2_workers": 1.8}


def _scenario(runs: int, steps: int):
    from ..experiments.scenario import load_scenario
    from .common import E42_CASE, E42_VARIANT, scenario_variant
    scn = load_scenario("e4_2")
    v = scenario_variant(scn, E42_VARIANT, "MPCRNN", "DualEKF")
    return dataclasses.replace(scn, T=steps * scn.Ts, runs=runs, variants=(v,),
                               cases={E42_CASE: scn.cases[E42_CASE]}, drift=(0.0,))


def _executor(executor: str, workers: int, blobs):
    """``processes`` always as worker processes here (``auvftc run --jobs 1`` runs in
    its own process instead: the ``inline`` rows)."""
    from ..experiments.executors import InlineExecutor, ProcessExecutor, make_executor
    if executor == "inline":
        return InlineExecutor(blobs, "fmu")
    if executor == "processes":
        return ProcessExecutor(workers, blobs, "fmu")
    return make_executor(executor, workers, None, blobs, "fmu")


def _batch(executor: str, workers: int, scn, blobs) -> dict:
    """Start the executor and warm it up (one one-step run per worker: imports, FMU
    extraction) -- the startup -- then time the scenario's runs."""
    from ..experiments.executors import Task
    from ..experiments.experiment import run_specs
    specs = run_specs(scn)
    warm = run_specs(dataclasses.replace(scn, T=scn.Ts, runs=workers, seed=10_000))
    t0 = time.perf_counter()
    ex = _executor(executor, workers, blobs)
    try:
        for _ in ex.run(Task(i, scn, s) for i, s in enumerate(warm)):
            pass
        t1 = time.perf_counter()
        c1 = time.process_time()
        results = [r for _, r in ex.run(Task(i, scn, s) for i, s in enumerate(specs))]
        t2 = time.perf_counter()
        c2 = time.process_time()
    finally:
        ex.close()
    wall = t2 - t1
    return {"executor": executor, "workers": workers, "runs": len(specs),
            "steps": scn.steps, "startup_s": t1 - t0, "wall_s": wall,
            "runs_per_s": len(specs) / wall, "cpu_s": sum(r["cpu"] for r in results),
            "client_cpu_s": c2 - c1, "run_wall_s_mean": sum(r["wall"] for r in results)
            / len(results), "worker_pids": len({r["pid"] for r in results})}


def bench_scale(runs: int, steps: int, executors: tuple, fmus: Mapping[str, Path],
                log: Callable[[str], None]) -> dict:
    """The ``scale`` block of bench.json (module docstring)."""
    from ..experiments.experiment import fmu_names
    from ..experiments.fmustore import read_blobs
    scn = _scenario(runs, steps)
    blobs = read_blobs({n: fmus[n] for n in fmu_names(scn)})
    rows, overhead, skipped = [], {}, {}
    for executor in ("inline", *executors):
        if executor == "dask":
            try:
                import distributed  # noqa: F401
            except ImportError:
                skipped["dask"] = "dask[distributed] is not installed (pip install " \
                                  "'auvftc[dask]')"
                continue
        one = _batch(executor, 1, _scenario(runs, 1), blobs)
        overhead[executor] = {"overhead_s_per_run": one["wall_s"] / one["runs"],
                              "startup_s": one["startup_s"],
                              "with_startup_s_per_run": (one["wall_s"] + one["startup_s"])
                              / one["runs"]}
        log(f"scale: {executor}, one-step runs: {overhead[executor]['overhead_s_per_run']:.3f}"
            f" s per run, startup {one['startup_s']:.2f} s")
        base = None
        for workers in ((1,) if executor == "inline" else (1, 2)):
            row = _batch(executor, workers, scn, blobs)
            base = base or row["runs_per_s"]
            row["speedup"] = row["runs_per_s"] / base
            rows.append(row)
            log(f"scale: {executor}, {workers} worker(s): {row['runs_per_s']:.2f} runs/s "
                f"({row['runs']} runs of {row['steps']} steps, {row['wall_s']:.1f} s wall, "
                f"{row['cpu_s']:.1f} s CPU in runs), startup {row['startup_s']:.2f} s")
    return {"runs": runs, "steps": steps, "case": "G5", "variant": scn.variants[0].name,
            "rows": rows, "overhead": overhead, "skipped": skipped,
            "targets": dict(SCALE_TARGETS)}


def _table(rows: list[list[str]]) -> str:
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def scale_lines(doc: dict) -> list[str]:
    """The throughput table of table.txt."""
    s = doc.get("scale")
    if not s:
        return []
    t = [["executor", "workers", "runs", "startup s", "wall s", "runs/s", "speedup",
          "CPU s (runs)", "CPU s (client)", "overhead s/run"]]
    for r in s["rows"]:
        o = s["overhead"].get(r["executor"], {})
        t.append([r["executor"], str(r["workers"]), str(r["runs"]), f"{r['startup_s']:.2f}",
                  f"{r['wall_s']:.2f}", f"{r['runs_per_s']:.2f}", f"{r['speedup']:.2f}",
                  f"{r['cpu_s']:.2f}", f"{r['client_cpu_s']:.2f}",
                  f"{o.get('overhead_s_per_run', float('nan')):.3f}"
                  if r["workers"] == 1 else ""])
    out = [f"\nThroughput of auvftc run ({s['runs']} runs of {s['steps']} steps, "
           f"{s['variant']}, {s['case']}; overhead: one-step runs, 1 worker; targets "
           f"overhead <= {s['targets']['overhead_s_per_run']:g} s, 2-worker speedup >= "
           f"{s['targets']['speedup_2_workers']:g})", _table(t)]
    for name, why in s["skipped"].items():
        out.append(f"({name} skipped: {why})")
    return out
