"""``auvftc run``: a scenario end to end — runs, metrics.json, CSVs, figures, report.

Runs are spread over ``jobs`` worker processes (spawned, each loading its own FMUs);
each run's seed fixes its result, so the output does not depend on ``jobs``. Results
are written into a temporary folder that replaces ``--out`` only when everything has
succeeded (:mod:`auvftc.experiments.results`).
"""

from __future__ import annotations

import json
import multiprocessing
import platform
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import ConfigError
from .experiment import MODES, RunSpec, fmu_names, initial_input, run_one, run_specs
from .metrics import aggregate, run_metrics
from .results import prepare_output_dir, variant_dir, write_csv
from .scenario import OBSERVER_FMUS, Scenario


def _job(scn: Scenario, spec: RunSpec, fmus, mode: str, out_dir: str) -> dict:
    """Worker: one run -> CSV on disk, metrics and timing arrays back."""
    cols, wall = run_one(scn, spec, fmus, mode)
    folder = Path(out_dir) / variant_dir(spec.group)
    folder.mkdir(parents=True, exist_ok=True)
    write_csv(folder / f"run{spec.seed}.csv", cols)
    metrics = run_metrics(cols, scn.Ts, initial_input(scn, spec), scn.onset,
                          estimates_gamma=OBSERVER_FMUS[spec.variant.observer] == "dual_ekf")
    return {"group": spec.group, "seed": spec.seed, "metrics": metrics, "wall": wall,
            "controller": cols["controller.solve_time"], "observer": cols["observer.step_time"],
            "iterations": cols.get("controller.qp_iterations", np.zeros(1))}


class Progress:
    """A progress bar on stderr: redrawn in place on a terminal; in a log (not a
    terminal), one line per tenth of the runs."""

    def __init__(self, total: int, label: str) -> None:
        self.total, self.label, self.done = total, label, 0
        self.t0 = time.perf_counter()
        self.tty = sys.stderr.isatty()
        self._last_tenth = -1
        self._draw()

    def _draw(self) -> None:
        width = 30
        filled = int(width * self.done / max(1, self.total))
        elapsed = time.perf_counter() - self.t0
        bar = (f"{self.label} [{'#' * filled}{'.' * (width - filled)}] "
               f"{self.done}/{self.total} runs, {elapsed:.0f} s")
        end = self.done == self.total
        if self.tty:
            sys.stderr.write("\r" + bar + ("\n" if end else ""))
        else:
            tenth = 10 * self.done // max(1, self.total)
            if tenth == self._last_tenth:
                return
            self._last_tenth = tenth
            sys.stderr.write(bar + "\n")
        sys.stderr.flush()

    def advance(self) -> None:
        self.done += 1
        self._draw()


def machine() -> dict:
    """What the figures were measured on."""
    import os
    return {"platform": platform.platform(), "processor": platform.processor(),
            "python": platform.python_version(), "cpus": os.cpu_count(),
            "auvftc": __version__}


def run_scenario(scn: Scenario, out: Path, *, jobs: int = 1, force: bool = False,
                 mode: str = "fmu", figures: bool = True, quiet: bool = False) -> dict:
    """Run every (case, drift, variant, seed) of the scenario; write the results folder.

    Returns the metrics document (also written as ``out/metrics.json``).
    """
    if mode not in MODES:
        raise ConfigError(f"'mode' must be one of {', '.join(MODES)}; got {mode!r}")
    if jobs < 1:
        raise ConfigError(f"'--jobs' must be at least 1, got {jobs}")
    specs = run_specs(scn)
    with prepare_output_dir(out, force) as tmp:
        fmus = None
        if mode == "fmu":
            from ..fmi.build import ensure_built
            fmus = ensure_built(fmu_names(scn))
        progress = Progress(len(specs), f"{scn.name}") if not quiet else None
        results = []
        t0 = time.perf_counter()
        if jobs == 1:
            for spec in specs:
                results.append(_job(scn, spec, fmus, mode, str(tmp)))
                if progress:
                    progress.advance()
        else:
            ctx = multiprocessing.get_context("spawn")
            with ProcessPoolExecutor(max_workers=jobs, mp_context=ctx) as pool:
                futures = [pool.submit(_job, scn, s, fmus, mode, str(tmp)) for s in specs]
                for fut in as_completed(futures):
                    results.append(fut.result())
                    if progress:
                        progress.advance()
        total_wall = time.perf_counter() - t0
        doc = summarise(scn, specs, results, mode, jobs, total_wall)
        (tmp / "metrics.json").write_text(json.dumps(doc, indent=2, allow_nan=False))
        if figures:
            from .report import write_figures, write_report
            write_figures(scn, specs, tmp)
            write_report(scn, doc, tmp)
    return doc


def summarise(scn: Scenario, specs: list[RunSpec], results: list[dict], mode: str, jobs: int,
              total_wall: float) -> dict:
    """The metrics.json document: per variant NAME the run-averaged metrics."""
    by_group: dict[str, list[dict]] = {}
    for r in results:
        by_group.setdefault(r["group"], []).append(r)
    first_spec = {s.group: s for s in specs}
    variants = {}
    for group in dict.fromkeys(s.group for s in specs):
        rs = sorted(by_group[group], key=lambda r: r["seed"])
        timings = {"controller": np.concatenate([r["controller"] for r in rs]),
                   "observer": np.concatenate([r["observer"] for r in rs])}
        entry = aggregate([r["metrics"] for r in rs], timings, [r["wall"] for r in rs])
        iters = np.concatenate([r["iterations"] for r in rs])
        entry["qp_iterations"] = {"median": float(np.median(iters)),
                                  "p95": float(np.percentile(iters, 95)),
                                  "max": float(iters.max())}
        spec = first_spec[group]
        entry["case"] = spec.case
        entry["gamma"] = list(spec.gamma)
        entry["drift"] = spec.drift
        entry["method"] = spec.variant.name
        entry["thesis"] = spec.variant.thesis_for(spec.case) or None
        entry["seeds"] = [r["seed"] for r in rs]
        variants[group] = entry
    return {"scenario": scn.name, "description": scn.description, "file": str(scn.path),
            "mode": mode, "algorithm": scn.algorithm, "Ts": scn.Ts, "T": scn.T,
            "steps": scn.steps, "runs": scn.runs, "jobs": jobs,
            "total_wall_s": total_wall, "machine": machine(), "variants": variants}
