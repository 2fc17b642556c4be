"""Helpers of the compiled-kernel tests (tests/test_kernel.py, test_fast_observer_plant.py):
an FMU's bundled package run in a host without a C compiler."""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

from auvftc import clib


def unpack_without_compiler(fmu: Path, sources, tmp_path: Path) -> tuple[Path, dict]:
    """Check that ``fmu`` ships the compiled library of every C source in ``sources``
    (``<folder>/_lib/<stem>-<key>.so``), unpack it into ``tmp_path/unpacked``; returns
    (its ``resources`` folder, an environment with no C compiler on PATH, the kernel
    cache ``tmp_path/cache`` (not created) and the bundled package first on PYTHONPATH).
    """
    with zipfile.ZipFile(fmu) as z:
        names = z.namelist()
        for source in sources:
            lib = clib.library_name(source)
            assert any(n.endswith(f"/{clib.SHIPPED_DIR}/{lib}") for n in names), lib
        z.extractall(tmp_path / "unpacked")
    resources = tmp_path / "unpacked" / "resources"
    empty = tmp_path / "bin"
    empty.mkdir()
    env = {**os.environ, "PATH": str(empty), "AUVFTC_CACHE_DIR": str(tmp_path / "cache"),
           "PYTHONPATH": str(resources)}
    env.pop("CC", None)
    return resources, env
