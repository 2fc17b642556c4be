"""Result folders: written whole or not at all.

A run writes into a temporary sibling folder and renames it into place only when it
has finished, so a failing run never overwrites (or half-writes) earlier results, and
an existing results folder is replaced only with ``force``.
"""

from __future__ import annotations

import contextlib
import shutil
import tempfile
from pathlib import Path
from typing import Iterator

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
