"""Result folders: claimed atomically, filled run by run, complete or resumable.

``auvftc run`` (docs/scale.md) writes a folder that only its client process writes (workers
send every run's metrics and time series back)::

    run.json                  state: running | interrupted | failed | complete, the
                              scenario's fingerprint, runs done / total
    runs.parquet              one row per finished run (RUNS_COLUMNS, the swept keys, every
                              metric flattened as "metric.channel", wall and CPU time)
    series/<variant>.parquet  the time series of every run of one variant NAME (one row
                              per sample, a "run" and a "seed" column, one column per
                              signal), sorted by run
    series/.parts/            while running: one file per finished run (its time series,
                              its runs.parquet row in the file's metadata)
    metrics.json, report.md, fig_*.png   written last, when every run has finished

* A new folder is claimed with an exclusive ``mkdir`` and a lock file created with
  ``O_EXCL``, so two concurrent runs never share one (without --out, the second takes
  the next free ``NAME-N``).
* A finished run is on disk at once (its part file); ``runs.parquet`` is rewritten at most
  every :data:`FLUSH_S` seconds and whenever the run stops. An interrupted or failed run
  leaves a folder with ``run.json`` saying so and no ``metrics.json``;
  ``--resume`` runs only the missing runs (same scenario: same fingerprint) and then
  writes everything.
* ``--force`` replaces a complete folder only at the end: the new one is written in
  ``.NAME.replacing`` beside it (``--force --resume`` continues an interrupted one) and
  swapped in when complete. ``--out`` naming a file is refused, even with ``--force``.

:func:`prepare_output_dir` (a temporary sibling renamed into place) remains for the
benchmark and the demo, which write their folder in one go.
"""

from __future__ import annotations

import contextlib
import csv
import hashlib
import json
import math
import os
import re
import shutil
import socket
import tempfile
import time
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping

import numpy as np

from ..errors import ConfigError

RUNS_FILE = "runs.parquet"
STATE_FILE = "run.json"
LOCK_FILE = ".lock"
SERIES_DIR = "series"
PARTS_DIR = ".parts"
#: runs.parquet is rewritten at most this often while runs finish [s]
FLUSH_S = 2.0
#: the identifying columns of runs.parquet, first
RUNS_COLUMNS = ("run", "scenario", "group", "variant", "case", "drift", "seed",
                "gamma.1", "gamma.2", "gamma.3")
#: variant folder / file names longer than this are cut and get a hash suffix
MAX_NAME = 120


def require_pyarrow():
    """pyarrow.parquet, or a ConfigError saying how to install it."""
    try:
        import pyarrow  # noqa: F401
        import pyarrow.parquet as pq
    except ImportError:  # pragma: no cover - a dependency
        raise ConfigError("writing results needs pyarrow (a dependency of auvftc): "
                          "pip install pyarrow") from None
    return pq


# ---------------------------------------------------------------------------------
# Names
# ---------------------------------------------------------------------------------

def variant_dir(group: str) -> str:
    """A file name for a variant NAME ("G5 | MPC-RNN + dual EKF" -> "G5__MPC-RNN_+_dual_EKF");
    names longer than :data:`MAX_NAME` are cut and end in a hash of the whole NAME."""
    name = group.replace(" | ", "__").replace(" ", "_").replace("[", "_")
    name = re.sub(r"[^A-Za-z0-9._+=-]", "", name).lstrip(".")
    if len(name) > MAX_NAME:
        digest = hashlib.sha256(group.encode()).hexdigest()[:10]
        name = f"{name[:MAX_NAME - 11]}-{digest}"
    return name


def check_group_names(groups: Iterable[str]) -> None:
    """Distinct variant NAMEs must give distinct file names (compared ignoring case, for
    case-insensitive file systems): a ConfigError naming the colliding variants."""
    seen: dict[str, str] = {}
    for group in dict.fromkeys(groups):
        name = variant_dir(group)
        if not name:
            raise ConfigError(f"variant '{group}': its name gives an empty file name; use "
                              "letters or digits in variant and case names")
        other = seen.get(name.lower())
        if other is not None:
            raise ConfigError(f"variants '{other}' and '{group}' give the same results file "
                              f"name '{name}' (names are reduced to letters, digits and "
                              "._+=-): rename one of them")
        seen[name.lower()] = group


def series_file(group: str) -> str:
    """The time-series file of a variant NAME, relative to the results folder."""
    return f"{SERIES_DIR}/{variant_dir(group)}.parquet"


# ---------------------------------------------------------------------------------
# Folders written in one go (bench, demo)
# ---------------------------------------------------------------------------------

def _refuse_file(out: Path, flag: str = "--out") -> None:
    if out.exists() and not out.is_dir():
        raise ConfigError(f"'{flag}' '{out}' is a file, not a folder: give a folder "
                          "(a file is never replaced, even with --force)")
    for parent in out.parents:
        if parent.exists():
            if not parent.is_dir():
                raise ConfigError(f"'{flag}' '{out}': '{parent}' is a file, not a folder")
            break


def fresh_output_dir(base: Path) -> Path:
    """``base`` if it is free, else the first free ``base-2``, ``base-3``, ...

    Used when the user gave no --out: the command always runs and never overwrites.
    """
    base = Path(base)
    candidate, n = base, 1
    while candidate.exists() and (not candidate.is_dir() or any(candidate.iterdir())):
        n += 1
        candidate = base.with_name(f"{base.name}-{n}")
    return candidate


def check_output_dir(out: Path, force: bool) -> None:
    """Refuse a file, and an existing non-empty folder unless force (ConfigError saying
    what to do)."""
    out = Path(out)
    _refuse_file(out)
    if out.exists() and any(out.iterdir()) and not force:
        raise ConfigError(f"results folder '{out}' exists and is not empty; "
                          "choose another --out or pass --force to replace it")


@contextlib.contextmanager
def prepare_output_dir(out: Path, force: bool) -> Iterator[Path]:
    """Yield a temporary folder; on success it replaces ``out`` atomically (same parent)."""
    out = Path(out)
    check_output_dir(out, force)
    try:
        out.parent.mkdir(parents=True, exist_ok=True)
        tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    except OSError as exc:
        raise ConfigError(f"'--out' '{out}': cannot create the results folder: "
                          f"{exc.strerror or exc}") from None
    try:
        yield tmp
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    backup = None
    if out.exists():
        backup = out.with_name(f".{out.name}.old-{tmp.name.rsplit('-', 1)[-1]}")
        out.rename(backup)
    tmp.rename(out)
    if backup is not None:
        shutil.rmtree(backup, ignore_errors=True)


# ---------------------------------------------------------------------------------
# Atomic small writes
# ---------------------------------------------------------------------------------

def _write_atomic(path: Path, data: bytes) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    with open(tmp, "wb") as fh:
        fh.write(data)
    os.replace(tmp, path)


def write_json(path: Path, doc: Any) -> None:
    _write_atomic(path, (json.dumps(doc, indent=2, allow_nan=False) + "\n").encode())


def _write_table(path: Path, table, pq) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    pq.write_table(table, tmp)
    os.replace(tmp, path)


# ---------------------------------------------------------------------------------
# Rows and series
# ---------------------------------------------------------------------------------

def _json_safe(value: Any) -> Any:
    if isinstance(value, dict):
        return {k: _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if isinstance(value, (np.floating, float)):
        v = float(value)
        return v if math.isfinite(v) else None
    if isinstance(value, np.integer):
        return int(value)
    if isinstance(value, np.bool_):
        return bool(value)
    return value


def flatten_metrics(metrics: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """{"mse": {"x": 1.0}} -> {"mse.x": 1.0}; a metric that is None stays one None column."""
    out: dict[str, Any] = {}
    for key, value in metrics.items():
        name = f"{prefix}{key}"
        if isinstance(value, Mapping):
            out.update(flatten_metrics(value, name + "."))
        elif isinstance(value, bool):
            out[name] = float(value)
        elif isinstance(value, (int, float, np.integer, np.floating)):
            v = float(value)
            out[name] = v if math.isfinite(v) else None
        else:
            out[name] = None if value is None else str(value)
    return out


def _series_table(index: int, seed: int, cols: Mapping[str, np.ndarray], row: dict,
                  metrics: dict):
    import pyarrow as pa
    first = [c for c in ("t", "ref.x", "ref.y", "ref.psi") if c in cols]
    names = first + sorted(c for c in cols if c not in first)
    n = len(cols["t"]) if "t" in cols else len(next(iter(cols.values())))
    arrays = [pa.array(np.full(n, index, dtype=np.int32)),
              pa.array(np.full(n, seed, dtype=np.int64))]
    arrays += [pa.array(np.asarray(cols[c], dtype=float)) for c in names]
    meta = {b"auvftc.row": json.dumps(_json_safe(row)).encode(),
            b"auvftc.metrics": json.dumps(_json_safe(metrics)).encode()}
    return pa.Table.from_arrays(arrays, names=["run", "seed", *names]).replace_schema_metadata(
        meta)


def _runs_table(rows: list[dict], point_keys: list[str]):
    import pyarrow as pa
    rows = sorted(rows, key=lambda r: r["run"])
    names: dict[str, None] = {}
    for c in RUNS_COLUMNS:
        names[c] = None
    for k in point_keys:
        names[k] = None
    metric_names: dict[str, None] = {}
    for r in rows:
        for k in r:
            if k not in names and k not in ("wall_s", "cpu_s", "series", "metrics"):
                metric_names[k] = None
    # a metric that is None in some runs and a table in others: keep the table's columns
    for k in list(metric_names):
        if any(m.startswith(k + ".") for m in metric_names):
            del metric_names[k]
    names.update(metric_names)
    for k in ("wall_s", "cpu_s", "series", "metrics"):
        names[k] = None
    types = {"run": pa.int64(), "seed": pa.int64(), "scenario": pa.string(),
             "group": pa.string(), "variant": pa.string(), "case": pa.string(),
             "series": pa.string(), "metrics": pa.string()}
    arrays = []
    for name in names:
        values = [r.get(name) for r in rows]
        typ = types.get(name)
        if typ is None:
            if all(v is None or (isinstance(v, (int, float)) and not isinstance(v, bool))
                   for v in values):
                typ = pa.float64()
                values = [None if v is None else float(v) for v in values]
            else:
                typ = pa.string()
                values = [None if v is None else str(v) for v in values]
        arrays.append(pa.array(values, type=typ))
    return pa.Table.from_arrays(arrays, names=list(names))


def read_runs(out: Path):
    """runs.parquet of a results folder as a pyarrow Table (``.to_pandas()`` for a
    DataFrame)."""
    pq = require_pyarrow()
    return pq.read_table(Path(out) / RUNS_FILE)


def read_series(out: Path, group: str, seed: int | None = None,
                columns: list[str] | None = None) -> dict[str, np.ndarray]:
    """The time series of one run (``seed``; None: every run of the variant, stacked) of
    variant NAME ``group`` from a results folder: column name -> values, as the
    per-run CSVs had them (``t``, ``ref.*``, ``unit.variable``; plus ``run``, ``seed``)."""
    pq = require_pyarrow()
    path = Path(out) / series_file(group)
    filters = [("seed", "=", int(seed))] if seed is not None else None
    if columns is not None:
        columns = ["run", "seed", *[c for c in columns if c not in ("run", "seed")]]
    if not path.is_file():          # a folder still running: the parts
        tables = []
        parts = Path(out) / SERIES_DIR / PARTS_DIR
        for p in sorted(parts.glob("run-*.parquet")):
            row = _part_row(p, pq)
            if row is not None and row["group"] == group and (seed is None or
                                                              row["seed"] == seed):
                tables.append(pq.read_table(p, columns=columns))
        if not tables:
            raise FileNotFoundError(f"no time series of '{group}'"
                                    + (f" seed {seed}" if seed is not None else "")
                                    + f" in '{out}'")
        import pyarrow as pa
        table = pa.concat_tables(tables, promote_options="default")
    else:
        table = pq.read_table(path, columns=columns, filters=filters)
    if table.num_rows == 0:
        raise FileNotFoundError(f"no time series of '{group}' seed {seed} in '{out}'")
    return {name: table.column(name).to_numpy() for name in table.column_names}


def _part_row(path: Path, pq) -> dict | None:
    try:
        meta = pq.read_schema(path).metadata or {}
        return json.loads(meta[b"auvftc.row"])
    except Exception:           # a part cut short (killed while writing): not done
        return None


def _part_metrics(path: Path, pq) -> dict | None:
    try:
        return json.loads((pq.read_schema(path).metadata or {})[b"auvftc.metrics"])
    except Exception:
        return None


# ---------------------------------------------------------------------------------
# The folder of one `auvftc run`
# ---------------------------------------------------------------------------------

def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _oserror(out: Path, exc: OSError) -> ConfigError:
    return ConfigError(f"'--out' '{out}': cannot create the results folder: "
                       f"{exc.strerror or exc}")


class ResultsFolder:
    """The folder one ``auvftc run`` fills (module docstring). Use :meth:`open`."""

    def __init__(self, final: Path, work: Path, *, created: bool, replacing: bool,
                 fingerprint: str, total: int, point_keys: list[str], meta: dict) -> None:
        self.final, self.work = final, work
        self.created, self.replacing = created, replacing
        self.fingerprint, self.total = fingerprint, total
        self.point_keys = point_keys
        self.meta = meta
        self.rows: dict[int, dict] = {}
        self.metrics: dict[int, dict] = {}
        self.resumed = 0
        self._last_flush = 0.0
        self._dirty = False
        self._locked = False
        self.pq = require_pyarrow()

    # ---- claiming ------------------------------------------------------------------
    @classmethod
    def open(cls, out: Path | None, default: Path, *, force: bool, resume: bool,
             fingerprint: str, total: int, point_keys: list[str],
             meta: dict) -> "ResultsFolder":
        kw = dict(fingerprint=fingerprint, total=total, point_keys=point_keys, meta=meta)
        if out is None and not resume:
            return cls._claim_fresh(Path(default), kw)
        out = Path(out if out is not None else default)
        _refuse_file(out)
        staging = out.with_name(f".{out.name}.replacing")
        try:
            if resume:
                if force and staging.is_dir():
                    return cls._resume(out, staging, True, kw)
                if out.is_dir() and (out / STATE_FILE).is_file():
                    return cls._resume(out, out, False, kw)
                if out.is_dir() and any(out.iterdir()):
                    raise ConfigError(f"'--resume': '{out}' holds no resumable run (no "
                                      f"{STATE_FILE}); choose another --out")
            holder = _live_lock(out)
            if holder:
                raise ConfigError(f"results folder '{out}' is being written by another "
                                  f"auvftc run ({holder}); if it is not, remove "
                                  f"'{out / LOCK_FILE}'")
            if out.is_dir() and any(out.iterdir()):
                if not force:
                    hint = ""
                    state = _read_state(out)
                    if state and state.get("status") != "complete":
                        hint = (f" (it holds an {state.get('status')} run: pass --resume to "
                                "finish it)")
                    raise ConfigError(f"results folder '{out}' exists and is not empty"
                                      f"{hint}; choose another --out or pass --force to "
                                      "replace it")
                try:
                    os.mkdir(staging)
                except FileExistsError:
                    raise ConfigError(f"'{staging}' exists: another 'auvftc run --force' is "
                                      f"replacing '{out}', or one was interrupted (pass "
                                      "--force --resume to finish it, or remove it)") from None
                folder = cls(out, staging, created=True, replacing=True, **kw)
                folder._lock()
                return folder
            created = False
            if not out.exists():
                out.parent.mkdir(parents=True, exist_ok=True)
                try:
                    os.mkdir(out)
                    created = True
                except FileExistsError:
                    pass
            folder = cls(out, out, created=created, replacing=False, **kw)
            folder._lock()
            if any(p.name != LOCK_FILE for p in out.iterdir()):
                folder._unlock()
                raise ConfigError(f"results folder '{out}' is being written by another run")
            return folder
        except OSError as exc:
            raise _oserror(out, exc) from None

    @classmethod
    def _claim_fresh(cls, base: Path, kw: dict) -> "ResultsFolder":
        _refuse_file(base.parent / "x", "--out")
        try:
            base.parent.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise _oserror(base, exc) from None
        for n in range(1, 100_000):
            cand = base if n == 1 else base.with_name(f"{base.name}-{n}")
            try:
                os.mkdir(cand)
                created = True
            except FileExistsError:
                if not cand.is_dir() or any(cand.iterdir()):
                    continue
                created = False
            except OSError as exc:
                raise _oserror(cand, exc) from None
            folder = cls(cand, cand, created=created, replacing=False, **kw)
            try:
                folder._lock()
            except ConfigError:
                continue
            if any(p.name != LOCK_FILE for p in cand.iterdir()):
                folder._unlock()
                continue
            return folder
        raise ConfigError(f"no free results folder '{base}-N'")  # pragma: no cover

    @classmethod
    def _resume(cls, out: Path, work: Path, replacing: bool, kw: dict) -> "ResultsFolder":
        state = _read_state(work)
        if state is None:
            raise ConfigError(f"'--resume': '{work}' has no readable {STATE_FILE}")
        if state.get("fingerprint") != kw["fingerprint"]:
            raise ConfigError(f"'--resume': '{work}' holds runs of a different scenario "
                              f"or settings ('{state.get('file')}', {state.get('runs_total')} "
                              "runs): resume with the same scenario file, --runs and --mode, "
                              "or choose another --out")
        folder = cls(out, work, created=False, replacing=replacing, **kw)
        folder._lock()
        folder._load_done()
        return folder

    def _lock(self) -> None:
        path = self.work / LOCK_FILE
        me = f"{os.getpid()}@{socket.gethostname()}"
        for _ in range(2):
            try:
                fd = os.open(path, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o644)
            except FileExistsError:
                try:
                    pid, _, host = path.read_text().strip().partition("@")
                    stale = host == socket.gethostname() and not _pid_alive(int(pid))
                except (OSError, ValueError):
                    stale = False
                if not stale:
                    raise ConfigError(f"results folder '{self.work}' is being written by "
                                      f"another auvftc run ({path.read_text().strip()}); "
                                      f"if it is not, remove '{path}'") from None
                path.unlink(missing_ok=True)
                continue
            with os.fdopen(fd, "w") as fh:
                fh.write(me)
            self._locked = True
            return

    def _unlock(self) -> None:
        if self._locked:
            (self.work / LOCK_FILE).unlink(missing_ok=True)
            self._locked = False

    # ---- state ---------------------------------------------------------------------
    @property
    def parts(self) -> Path:
        return self.work / SERIES_DIR / PARTS_DIR

    def write_state(self, status: str, **extra) -> None:
        doc = {"status": status, **self.meta, "fingerprint": self.fingerprint,
               "runs_total": self.total, "runs_done": len(self.rows),
               "updated_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()), **extra}
        write_json(self.work / STATE_FILE, doc)

    def start(self) -> None:
        """Mark the folder as running (a metrics.json of an earlier completion goes: the
        folder is complete again only when this run finishes)."""
        self.parts.mkdir(parents=True, exist_ok=True)
        if self.work == self.final and self.resumed < self.total:
            (self.work / "metrics.json").unlink(missing_ok=True)
        self.write_state("running")

    def _load_done(self) -> None:
        pq = self.pq
        in_files: set[int] = set()
        series = self.work / SERIES_DIR
        for f in sorted(series.glob("*.parquet")) if series.is_dir() else []:
            try:
                in_files.update(int(v) for v in
                                pq.read_table(f, columns=["run"]).column("run").unique()
                                .to_pylist())
            except Exception:
                continue
        runs = self.work / RUNS_FILE
        if runs.is_file():
            try:
                for row in pq.read_table(runs).to_pylist():
                    if row["run"] in in_files and row.get("metrics"):
                        self.metrics[row["run"]] = json.loads(row.pop("metrics"))
                        self.rows[row["run"]] = {k: v for k, v in row.items()
                                                 if v is not None or k in RUNS_COLUMNS}
            except Exception:
                pass
        for p in sorted(self.parts.glob("run-*.parquet")) if self.parts.is_dir() else []:
            row, metrics = _part_row(p, pq), _part_metrics(p, pq)
            if row is None or metrics is None:
                p.unlink(missing_ok=True)
                continue
            self.rows[row["run"]] = row
            self.metrics[row["run"]] = metrics
        self.rows = {i: r for i, r in self.rows.items() if i < self.total}
        self.resumed = len(self.rows)

    # ---- runs ----------------------------------------------------------------------
    def add(self, index: int, row: dict, columns: Mapping[str, np.ndarray],
            metrics: dict) -> None:
        """One finished run: its part file at once, its row in runs.parquet soon."""
        table = _series_table(index, row["seed"], columns, row, metrics)
        _write_table(self.parts / f"run-{index:06d}.parquet", table, self.pq)
        self.rows[index] = row
        self.metrics[index] = _json_safe(metrics)
        self._dirty = True
        if time.monotonic() - self._last_flush >= FLUSH_S:
            self.flush()

    def flush(self) -> None:
        """Write runs.parquet (every finished run) if anything changed."""
        if not self._dirty and (self.work / RUNS_FILE).exists():
            return
        rows = [{**r, "metrics": json.dumps(self.metrics[i])} for i, r in self.rows.items()]
        if rows:
            _write_table(self.work / RUNS_FILE, _runs_table(rows, self.point_keys), self.pq)
        self._dirty = False
        self._last_flush = time.monotonic()

    def consolidate(self) -> None:
        """Parts -> one series file per variant NAME, sorted by run (then parts go)."""
        import pyarrow as pa
        import pyarrow.compute as pc
        pq = self.pq
        by_group: dict[str, list[Path]] = {}
        for p in sorted(self.parts.glob("run-*.parquet")) if self.parts.is_dir() else []:
            row = _part_row(p, pq)
            if row is not None:
                by_group.setdefault(row["group"], []).append(p)
        for group, paths in by_group.items():
            target = self.work / series_file(group)
            tables = [pq.read_table(p) for p in paths]
            fresh = {int(t.column("run")[0].as_py()) for t in tables}
            if target.is_file():
                old = pq.read_table(target)
                keep = [i for i, r in enumerate(old.column("run").to_pylist())
                        if r not in fresh]
                if keep:
                    tables.append(old.take(pa.array(keep)))
            tables = [t.replace_schema_metadata(None) for t in tables]
            tables.sort(key=lambda t: int(t.column("run")[0].as_py()))
            # one row group per run: reading one run reads one group
            tmp = target.with_name(f".{target.name}.{os.getpid()}.tmp")
            schema = pa.unify_schemas([t.schema for t in tables]).with_metadata(
                {b"auvftc.group": group.encode()})
            with pq.ParquetWriter(tmp, schema) as writer:
                for t in tables:
                    for run in sorted(set(t.column("run").to_pylist())):
                        part = t.filter(pc.equal(t.column("run"), run))
                        writer.write_table(part.cast(schema) if part.schema != schema
                                           else part)
            os.replace(tmp, target)
        for paths in by_group.values():
            for p in paths:
                p.unlink(missing_ok=True)
        if self.parts.is_dir() and not any(self.parts.iterdir()):
            self.parts.rmdir()

    def timings(self, group: str) -> dict[str, np.ndarray]:
        """The per-step times and QP iterations of every run of a variant NAME."""
        cols = ["controller.solve_time", "observer.step_time", "controller.qp_iterations"]
        path = self.work / series_file(group)
        present = set(self.pq.read_schema(path).names)
        table = self.pq.read_table(path, columns=[c for c in cols if c in present])
        return {c: table.column(c).to_numpy() for c in table.column_names}

    # ---- the end -------------------------------------------------------------------
    def complete(self) -> Path:
        """The folder is complete: run.json says so, the lock goes, and a --force
        replacement is swapped in. Returns the final path."""
        self.write_state("complete")
        self._unlock()
        if self.replacing:
            backup = self.final.with_name(f".{self.final.name}.old-{os.getpid()}")
            if self.final.exists():
                self.final.rename(backup)
            self.work.rename(self.final)
            shutil.rmtree(backup, ignore_errors=True)
            self.work = self.final
        return self.final

    def abort(self, status: str) -> bool:
        """The run stopped (``interrupted`` or ``failed``): keep every finished run
        (runs.parquet, the parts) and say so in run.json; a folder this run created and
        filled with nothing goes. Returns whether anything was kept."""
        try:
            if not self.rows:
                if self.created:
                    shutil.rmtree(self.work, ignore_errors=True)
                else:
                    for name in (STATE_FILE, RUNS_FILE):
                        (self.work / name).unlink(missing_ok=True)
                    shutil.rmtree(self.work / SERIES_DIR, ignore_errors=True)
                    self._unlock()
                self._locked = False
                return False
            self._dirty = True
            self.flush()
            self.write_state(status)
            return True
        finally:
            self._unlock()


def _live_lock(folder: Path) -> str | None:
    """The holder ("pid@host") of a lock on ``folder`` that is not stale, else None."""
    try:
        text = (Path(folder) / LOCK_FILE).read_text().strip()
    except OSError:
        return None
    pid, _, host = text.partition("@")
    try:
        if host == socket.gethostname() and not _pid_alive(int(pid)):
            return None
    except ValueError:
        return None
    return text


def _read_state(folder: Path) -> dict | None:
    try:
        return json.loads((Path(folder) / STATE_FILE).read_text())
    except (OSError, ValueError):
        return None


# ---------------------------------------------------------------------------------
# CSV (the demo; older results folders)
# ---------------------------------------------------------------------------------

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
    """A table written by :func:`write_csv`: column name -> values."""
    with path.open() as fh:
        rows = list(csv.reader(fh))
    data = np.array(rows[1:], dtype=float)
    return {name: data[:, j] for j, name in enumerate(rows[0])}
