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


@pytest.fixture(params=["thesis_code", "thesis_text"])
def vehicle(request):
    return load_vehicle(request.param)


@pytest.fixture
def rng():
    return np.random.default_rng(12345)
