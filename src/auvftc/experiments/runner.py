"""``auvftc run``: a scenario end to end — runs, runs.parquet, series, metrics.json,
figures, report (docs/scale.md: executors, one row per run, statistics, interrupt/resume).

The runs are spread over an executor (:mod:`auvftc.experiments.executors`: worker
processes on this machine, or a Dask cluster); every run's metrics and time series come
back to this process, which alone writes the results folder
(:class:`auvftc.experiments.results.ResultsFolder`): each finished run at once, the
summary (metrics.json with ``stats``, figures, report.md) when all have finished. Each
run's seed fixes its result, so the output does not depend on the executor or on
``jobs`` (timing columns aside).

SIGINT or SIGTERM stops the run within a few seconds: the workers are stopped, every
finished run stays in ``runs.parquet`` (and its series), ``run.json`` says
"interrupted", no metrics.json is written, and :class:`Interrupted` is raised (the CLI
exits 130 / 143); ``--resume`` then runs only what is missing.
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import platform
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import ConfigError
from .executors import EXECUTORS, MAX_JOBS, Task, make_executor
from .experiment import MODES, RunSpec, fmu_names, run_specs
from .metrics import aggregate
from .results import (ResultsFolder, check_group_names, flatten_metrics, require_pyarrow,
                      series_file, write_json)
from .scenario import Scenario
from .statistics import metric_stats
from .sweep import MAX_RUNS_TOTAL, point_columns, scenario_for

#: which FMUs a run in mode "fmu" loads (``auvftc run --fmus``)
FMU_KINDS = ("python", "standalone")

__all__ = ["run_scenario", "summarise", "Interrupted", "Progress", "machine", "fingerprint"]


class Interrupted(KeyboardInterrupt):
    """SIGINT or SIGTERM stopped ``auvftc run``; the finished runs are kept.

    ``signum``, ``done`` (runs on disk), ``total``, ``folder`` (where they are, or None).
    """

    def __init__(self, signum: int, done: int = 0, total: int = 0,
                 folder: Path | None = None) -> None:
        self.signum, self.done, self.total, self.folder = signum, done, total, folder
        super().__init__(signal.Signals(signum).name)

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


@contextlib.contextmanager
def _signals():
    """SIGINT and SIGTERM raise :class:`Interrupted` once; later ones (while the run is
    being stopped) are ignored. Outside the main thread: nothing is installed."""
    state: dict = {"signum": None}
    if threading.current_thread() is not threading.main_thread():
        yield state
        return

    def handler(signum, _frame):
        if state["signum"] is None:
            state["signum"] = signum
            raise Interrupted(signum)

    old = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield state
    finally:
        for s, h in old.items():
            signal.signal(s, h)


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


def fingerprint(scn: Scenario, mode: str) -> str:
    """What must not change between an interrupted run and its --resume: the scenario
    as validated (runs, seeds, T, variants, sweep, ...) and the mode."""
    fixed = dataclasses.replace(scn, path=Path(Path(scn.path).name))
    # sensor faults (not in the repr, so that other scenarios keep their fingerprints)
    sensors = f"|{sorted(scn.sensor_cases.items())!r}" if scn.has_sensors else ""
    return hashlib.sha256(f"{fixed!r}{sensors}|{mode}".encode()).hexdigest()[:24]


def _row(scn: Scenario, index: int, spec: RunSpec, result: dict, legacy: bool) -> dict:
    row = {"run": index, "scenario": scn.name, "group": spec.group,
           "variant": spec.variant.name, "case": spec.case, "drift": float(spec.drift),
           "seed": int(spec.seed)}
    row.update({f"gamma.{i}": float(g) for i, g in enumerate(spec.gamma, start=1)})
    if legacy:
        row["N"] = spec.variant.controller_settings.get("N")
        row["Nu"] = spec.variant.controller_settings.get("Nu")
    for key, value in spec.point:
        if key != "drift":
            row[key] = value
    row.update(flatten_metrics(result["metrics"]))
    row["wall_s"] = float(result["wall"])
    row["cpu_s"] = float(result.get("cpu", 0.0))
    row["series"] = series_file(spec.group)
    return row


def run_scenario(scn: Scenario, out: Path | None = None, *, jobs: int = 1,
                 force: bool = False, mode: str = "fmu", figures: bool = True,
                 quiet: bool = False, executor: str = "processes",
                 scheduler: str | None = None, resume: bool = False,
                 fmus: str = "python") -> dict:
    """Run every (case, drift, variant, seed) of the scenario (and sweep point); write
    the results folder ``out`` (None: ``results/<scenario>`` or the first free
    ``results/<scenario>-N``). ``fmus`` (mode "fmu"): "python" (the pythonfmu FMUs) or
    "standalone" (the C FMUs of the units that have one, docs/interop.md "Standalone
    FMUs"; the others stay Python, and the run says which).

    Returns the metrics document (also written as ``metrics.json``); its ``"folder"``
    entry (not in the file) is the results folder.
    """
    if mode not in MODES:
        raise ConfigError(f"'mode' must be one of {', '.join(MODES)}; got {mode!r}")
    if fmus not in FMU_KINDS:
        raise ConfigError(f"'--fmus' must be one of {', '.join(FMU_KINDS)}; got {fmus!r}")
    if fmus != "python" and mode != "fmu":
        raise ConfigError(f"'--fmus {fmus}' needs '--mode fmu' (got '--mode {mode}')")
    if executor not in EXECUTORS:
        raise ConfigError(f"'--executor' must be one of {', '.join(EXECUTORS)}; "
                          f"got {executor!r}")
    if isinstance(jobs, bool) or not isinstance(jobs, int) or not 1 <= jobs <= MAX_JOBS:
        raise ConfigError(f"'--jobs' must be in [1, {MAX_JOBS}], got {jobs}")
    specs = run_specs(scn)
    if not specs:
        raise ConfigError(f"scenario '{scn.path}' produces no run")
    if len(specs) > MAX_RUNS_TOTAL:
        raise ConfigError(f"scenario '{scn.path}': {len(specs)} runs, more than the bound "
                          f"of {MAX_RUNS_TOTAL} runs (MAX_RUNS_TOTAL)")
    check_group_names(s.group for s in specs)
    require_pyarrow()
    blobs = {}
    kinds: dict[str, str] = {}
    if mode == "fmu":
        from ..fmi.build import ensure_built
        from .fmustore import read_blobs
        names = fmu_names(scn)
        paths = {n: p for n, p in ensure_built(names).items() if n in names}
        kinds = {n: "python" for n in paths}
        if fmus == "standalone":
            from ..standalone import STANDALONE_UNITS
            from ..standalone.build import ensure_standalone
            native = [n for n in names if n in STANDALONE_UNITS]
            paths.update(ensure_standalone(native) if native else {})
            kinds.update({n: "standalone" for n in native})
            python = sorted(n for n in names if n not in STANDALONE_UNITS)
            if python and not quiet:
                one = len(python) == 1
                print(f"standalone FMUs: {', '.join(sorted(native)) or 'none'}; "
                      f"{', '.join(python)} ha{'s' if one else 've'} no standalone form "
                      f"and run{'s' if one else ''} as Python FMU{'' if one else 's'}",
                      file=sys.stderr)
        blobs = read_blobs(paths)
    legacy = "N" in dict((getattr(scn, "source", None) or {}).get("sweep") or {})
    keys = (["N", "Nu"] if legacy else []) + [k for k in point_columns(specs) if k != "drift"]
    folder = ResultsFolder.open(
        None if out is None else Path(out), Path("results") / Path(scn.path).stem,
        force=force, resume=resume,
        fingerprint=fingerprint(scn, mode if fmus == "python" else f"{mode}|{fmus}"),
        total=len(specs), point_keys=keys,
        meta={"scenario": scn.name, "file": str(scn.path), "mode": mode,
              **({"fmus": kinds} if kinds else {})})
    t0 = time.perf_counter()
    ex = None
    with _signals() as sig:
        try:
            todo = [i for i in range(len(specs)) if i not in folder.rows]
            folder.start()
            workers = jobs
            if todo:
                progress = None if quiet else Progress(len(todo), scn.name)
                ex = make_executor(executor, jobs, scheduler, blobs, mode)
                workers = ex.workers
                tasks = (Task(i, scenario_for(scn, specs[i]), specs[i]) for i in todo)
                for index, result in ex.run(tasks):
                    folder.add(index, _row(scn, index, specs[index], result, legacy),
                               result["columns"], result["metrics"])
                    if progress:
                        progress.advance()
                ex.close()
                ex = None
            folder.flush()
            folder.consolidate()
            total_wall = time.perf_counter() - t0
            doc = summarise(scn, specs, folder, mode, jobs, total_wall,
                            executor=executor, workers=workers)
            if kinds:
                doc["fmus"] = kinds             # which FMU of each unit ran: python|standalone
            work = folder.work
            if figures:
                from .heatmap import write_sweep_figures
                from .report import write_figures, write_report
                write_figures(scn, specs, work)
                write_report(scn, doc, work)
                sweep_figs = write_sweep_figures(scn, [folder.rows[i] for i in
                                                       sorted(folder.rows)], work)
                if sweep_figs:
                    with (work / "report.md").open("a") as fh:
                        fh.write("\n## Sweep\n\n" + "".join(
                            f"![{p.stem}]({p.name})\n" for p in sweep_figs))
            write_json(work / "metrics.json", doc)
            final = folder.complete()
        except BaseException as exc:
            signum = sig["signum"] or (signal.SIGINT if isinstance(exc, KeyboardInterrupt)
                                       else None)
            if isinstance(exc, Interrupted):
                signum = exc.signum
            if ex is not None:
                ex.close(now=True)
            kept = folder.abort("interrupted" if signum else "failed")
            if signum:
                raise Interrupted(signum, len(folder.rows), len(specs),
                                  folder.work if kept else None) from None
            if kept:
                sys.stderr.write(
                    f"auvftc run: {len(folder.rows)} of {len(specs)} runs finished and are "
                    f"kept in '{folder.work}' (run.json: failed); after fixing the cause, "
                    f"finish them with: auvftc run {scn.path} --out {folder.final} --resume"
                    + (" --force" if folder.replacing else "") + "\n")
            raise
    doc["folder"] = str(final)
    return doc


def summarise(scn: Scenario, specs: list[RunSpec], folder: ResultsFolder, mode: str,
              jobs: int, total_wall: float, *, executor: str = "processes",
              workers: int | None = None) -> dict:
    """The metrics.json document: per variant NAME the run-averaged metrics (as before)
    and their spread over the runs (``stats``, :mod:`auvftc.experiments.statistics`)."""
    by_group: dict[str, list[int]] = {}
    first_spec: dict[str, RunSpec] = {}
    for i, s in enumerate(specs):
        by_group.setdefault(s.group, []).append(i)
        first_spec.setdefault(s.group, s)
    variants = {}
    for group, idx in by_group.items():
        idx = sorted(idx, key=lambda i: specs[i].seed)
        per_run = [folder.metrics[i] for i in idx]
        t = folder.timings(group)
        timings = {"controller": t["controller.solve_time"],
                   "observer": t["observer.step_time"]}
        entry = aggregate(per_run, timings, [folder.rows[i]["wall_s"] for i in idx])
        iters = t.get("controller.qp_iterations", np.zeros(1))
        entry["qp_iterations"] = {"median": float(np.median(iters)),
                                  "p95": float(np.percentile(iters, 95)),
                                  "max": float(iters.max())}
        spec = first_spec[group]
        pscn = scenario_for(scn, spec)
        entry["case"] = spec.case
        entry["gamma"] = list(spec.gamma)
        entry["drift"] = spec.drift
        entry["method"] = spec.variant.name
        if spec.point:
            entry["point"] = {k: v for k, v in spec.point}
            entry["onset"] = pscn.onset
        entry["thesis"] = spec.variant.thesis_for(spec.case) or None
        entry["seeds"] = [specs[i].seed for i in idx]
        entry["stats"] = metric_stats(per_run)
        variants[group] = entry
    return {"scenario": scn.name, "description": scn.description, "file": str(scn.path),
            "mode": mode, "algorithm": scn.algorithm, "Ts": scn.Ts, "T": scn.T,
            "steps": scn.steps, "runs": scn.runs, "jobs": jobs, "executor": executor,
            "workers": workers if workers is not None else jobs,
            "runs_total": len(specs), "runs_resumed": folder.resumed,
            "total_wall_s": total_wall, "machine": machine(), "variants": variants}
