"""Where things are: the one place that knows the repository's layout.

In a checkout, ``ROOT`` is the repository root (``src/auvftc/paths.py`` is two levels
below it). Inside a built FMU the package travels as ``resources/auvftc`` and
``ROOT`` then points at the unpacked FMU's folder, where ``models/`` and the rest do not
exist; FMU code looks in its own ``resources/`` first (:meth:`auvftc.fmi.slave.AuvftcSlave.model_path`).
"""

from __future__ import annotations

from pathlib import Path

#: the ``auvftc`` package folder
PACKAGE_DIR = Path(__file__).resolve().parent
#: the repository root (a checkout installed with ``pip install -e .``)
ROOT = PACKAGE_DIR.parents[1]
#: vehicle and observer-settings files (``models/*.toml``)
MODELS_DIR = ROOT / "models"
#: experiment files (``scenarios/*.toml``)
SCENARIOS_DIR = ROOT / "scenarios"
#: the FMUs' slave scripts (``fmus/<Unit>.py``)
FMU_SOURCES = ROOT / "fmus"
#: where ``auvftc build`` writes the FMUs
BUILD_DIR = FMU_SOURCES / "build"
#: the project's documentation
DOCS_DIR = ROOT / "docs"
#: the FMU guide whose catalogue ``auvftc catalogue --write`` regenerates
CATALOGUE_DOC = DOCS_DIR / "fmus.md"
