"""Result folders: written whole or not at all.

A run writes into a temporary sibling folder and renames it into place only when it
has finished, so a failing run never overwrites (or half-writes) earlier results, and
an existing results folder is replaced only with ``force``.
"""

from __future__ import annotations

import contextlib
import csv
import re
import shutil
import tempfile
from pathlib import Path
from typing import Iterator, Mapping

import numpy as np

from ..errors import ConfigError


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
    """Refuse an existing non-empty folder unless force (ConfigError saying what to do)."""
    if out.exists() and (not out.is_dir() or any(out.iterdir())) and not force:
        raise ConfigError(f"results folder '{out}' exists and is not empty; "
                          "choose another --out or pass --force to replace it")


@contextlib.contextmanager
def prepare_output_dir(out: Path, force: bool) -> Iterator[Path]:
    """Yield a temporary folder; on success it replaces ``out`` atomically (same parent)."""
    out = Path(out)
    check_output_dir(out, force)
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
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
    """A table written by :func:`write_csv`: column name -> values."""
    with path.open() as fh:
        rows = list(csv.reader(fh))
    data = np.array(rows[1:], dtype=float)
    return {name: data[:, j] for j, name in enumerate(rows[0])}
