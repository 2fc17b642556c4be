"""``auvftc run``: a scenario end to end — runs, metrics.json, CSVs, figures, report.

Runs are spread over ``jobs`` worker processes (spawned, each loading its own FMUs);
each run's seed fixes its result, so the output does not depend on ``jobs``. Results
are written into a temporary folder that replaces ``--out`` only when everything has
succeeded (:mod:`auvftc.experiments.results`).
"""

from __future__ import annotations

import csv
import json
import multiprocessing
import platform
import re
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from pathlib import Path
from typing import Mapping

import numpy as np

from .. import __version__
from ..errors import ConfigError
from .experiment import MODES, RunSpec, fmu_names, run_one, run_specs
from .metrics import aggregate, run_metrics
from .results import prepare_output_dir
from .scenario import OBSERVER_FMUS, Scenario


def variant_dir(group: str) -> str:
    """A folder name for a variant NAME ("G5 | MPC-RNN + dual EKF" -> "G5__MPC-RNN_+_dual_EKF")."""
    name = group.replace(" | ", "__").replace(" ", "_")
    return re.sub(r"[^A-Za-z0-9._+=-]", "", name)


def write_csv(path: Path, cols: Mapping[str, np.ndarray]) -> None:
    """A tidy table: one row per sample, one column per signal, full precision."""
    first = [c for c in ("t", "ref.x", "ref.y", "ref.psi") if c in cols]
    names = first + sorted(c for c in cols if c not in first)
    data = np.column_stack([np.asarray(cols[c], dtype=float) for c in names])
    with path.open("w", newline="") as fh:
        writer = csv.writer(fh)
        writer.writerow(names)
        writer.writerows([[repr(float(v)) for v in row] for row in data])


def read_csv(path: Path) -> dict[str, np.ndarray]:
    with path.open() as fh:
        rows = list(csv.reader(fh))
    data = np.array(rows[1:], dtype=float)
    return {name: data[:, j] for j, name in enumerate(rows[0])}


def _u0(scn: Scenario, spec: RunSpec):
    from ..controllers import CONTROLLERS
    from .experiment import controller_settings
    from .scenario import CONTROLLER_FMUS
    cls = CONTROLLERS[CONTROLLER_FMUS[spec.variant.controller]][1]
    return cls.from_dict(controller_settings(scn, spec.variant)).u0


def _job(scn: Scenario, spec: RunSpec, fmus, mode: str, out_dir: str) -> dict:
    """Worker: one run -> CSV on disk, metrics and timing arrays back."""
    cols, wall = run_one(scn, spec, fmus, mode)
    folder = Path(out_dir) / variant_dir(spec.group)
    folder.mkdir(parents=True, exist_ok=True)
    write_csv(folder / f"run{spec.seed}.csv", cols)
    metrics = run_metrics(cols, scn.Ts, _u0(scn, spec), scn.onset,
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


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float) and (v == 0 or 1e-3 <= abs(v) < 1e4):
        return f"{v:.4g}"
    return f"{v:.2e}" if isinstance(v, float) else str(v)


def _thesis(entry: dict, key: str, sub: str | None = None):
    th = entry.get("thesis") or {}
    v = th.get(key)
    if isinstance(v, Mapping) and sub is not None:
        return v.get(sub)
    return None if isinstance(v, Mapping) else v


def table(doc: dict) -> str:
    """The compact end-of-run table: ours, with the thesis's value in brackets."""
    head = ["variant", "MSE x", "MSE y", "MSE psi", "MSE_est x", "SSE x", "SSE y",
            "SSE psi", "ctrl cost", "max|gamma err|", "ctrl ms (med)", "obs ms"]
    rows = [head]
    for name, e in doc["variants"].items():
        def pair(value, thesis):
            return _fmt(value) + (f" [{_fmt(thesis)}]" if thesis is not None else "")
        ge = e["gamma_error"]
        ge_max = max(ge.values()) if ge else None
        th_ge = _thesis(e, "gamma_error", None)
        th_ge_tab = (e.get("thesis") or {}).get("gamma_error")
        if isinstance(th_ge_tab, Mapping):
            th_ge = max(th_ge_tab.values())
        rows.append([
            name,
            pair(e["mse"]["x"], _thesis(e, "mse", "x")),
            pair(e["mse"]["y"], _thesis(e, "mse", "y")),
            pair(e["mse"]["psi"], _thesis(e, "mse", "psi")),
            # the thesis's "MSE" matches the estimation error's magnitude (SPEC §8)
            pair(e["mse_est"]["x"], _thesis(e, "mse_est", "x") or _thesis(e, "mse", "x")),
            pair(e["sse"]["x"], _thesis(e, "sse", "x")),
            pair(e["sse"]["y"], _thesis(e, "sse", "y")),
            pair(e["sse"]["psi"], _thesis(e, "sse", "psi")),
            pair(e["control_cost"]["total"], _thesis(e, "control_cost_total")),
            pair(ge_max, th_ge),
            pair(e["controller_ms"]["median"], _thesis(e, "controller_ms")),
            _fmt(e["observer_ms"]["median"]),
        ])
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def sweep_table(doc: dict) -> str | None:
    """Table 3.7 layout (rows: controller and Nu, columns: N): our median controller
    time per step [ms] with the thesis's in brackets; None if the scenario has no sweep."""
    from .thesis import TABLE_3_7_MS
    cells: dict[tuple[str, int], dict[int, float]] = {}
    for name, e in doc["variants"].items():
        m = re.match(r".*\| N=(\d+) Nu=(\d+) (.*)$", name)
        if not m:
            return None
        N, Nu, method = int(m.group(1)), int(m.group(2)), m.group(3)
        ctrl = "NMPC" if "NMPC" in method else "MPC-RNN"
        cells.setdefault((ctrl, Nu), {})[N] = e["controller_ms"]["median"]
    Ns = sorted({N for row in cells.values() for N in row})
    head = ["Nu", "controller"] + [f"N = {N}" for N in Ns]
    rows = [head]
    for (ctrl, Nu) in sorted(cells, key=lambda k: (k[1], k[0] != "MPC-RNN")):
        thesis = TABLE_3_7_MS.get((ctrl, Nu))
        row = [str(Nu), ctrl]
        for N in Ns:
            ours = cells[(ctrl, Nu)].get(N)
            th = thesis[N - 8] if thesis and 8 <= N <= 11 else None
            row.append(("-" if ours is None else f"{ours:.3g}")
                       + ("" if th is None else f" [{th:g}]"))
        rows.append(row)
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "median controller time per step [ms], thesis (Table 3.7) in brackets\n" + \
        "\n".join(lines)
