"""Shared fixtures. FMU tests build the FMUs themselves (CI starts with nothing built)."""

from __future__ import annotations

import numpy as np
import pytest

from auvftc.fmi.build import build_all, fmu_scripts
from auvftc.model.vehicle import load_vehicle


@pytest.fixture(scope="session")
def fmu_dir(tmp_path_factory):
    """A folder with every FMU in fmus/ freshly built by pythonfmu (once per session)."""
    out = tmp_path_factory.mktemp("fmus")
    build_all(out)
    return out


@pytest.fixture(scope="session")
def fmu_path(fmu_dir):
    """name -> path of a freshly built FMU."""
    def get(name: str):
        path = fmu_dir / f"{name}.fmu"
        assert path.exists(), f"{name}.fmu was not built; scripts: {fmu_scripts()}"
        return path
    return get


@pytest.fixture(scope="session")
def standalone_dir(tmp_path_factory, fmu_path):
    """A folder with every standalone FMU, built from this session's Python FMUs."""
    from auvftc.standalone import STANDALONE_UNITS, build_standalone
    out = tmp_path_factory.mktemp("standalone")
    build_standalone(list(STANDALONE_UNITS), out,
                     python_fmus={name: fmu_path(name) for name in STANDALONE_UNITS})
    return out


@pytest.fixture
def no_compiler(tmp_path, monkeypatch):
    """This process without a C compiler (an empty PATH, no $CC), with an empty kernel
    cache (returned: ``tmp_path/cache``, not created), no compiled kernel loaded yet
    (auvftc.clib) and no fallback warned yet."""
    from auvftc import clib
    empty = tmp_path / "bin"
    empty.mkdir()
    monkeypatch.setenv("PATH", str(empty))
    monkeypatch.delenv("CC", raising=False)
    monkeypatch.setenv("AUVFTC_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(clib, "_FUNCTIONS", {})
    monkeypatch.setattr(clib, "_WARNED", set())
    return tmp_path / "cache"


@pytest.fixture(params=["thesis_code", "thesis_text"])
def vehicle(request):
    return load_vehicle(request.param)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
