"""The compiled fast path of the dual EKF (SPEC §3, §12, thesis Algorithm 2;
docs/observers.md, docs/performance.md).

With ``kernel = "fast"`` :class:`auvftc.observers.dual_ekf.DualEKF` runs the standalone
DualEKF core (``standalone/c/dual_ekf_core.{h,c}``, with ``sensor_fdi_core.c`` and the
compiled sample ``dual_ekf_step.c``) through ctypes, one call per sample
(:mod:`.core`): the numerics exist once, in the C the standalone DualEKF FMU runs too;
the numpy code of DualEKF stays as the reference path (the oracle). ``dual_ekf_step.c``
(:data:`SOURCE`) is the filter sample inside the core (and the standalone FMU); the
library the Python fast path loads is the unity build :data:`CORE_SOURCE`, compiled once
per source hash (:mod:`auvftc.clib`) and shipped in every Python FMU (fmi/build.py
KERNEL_SOURCES).
"""

from __future__ import annotations

from pathlib import Path

from .core import (CORE_SOURCE, NEXTRA, NOUT, STATE_MAX, DualEKFCore, Layout, core_library,
                   dual_ekf_core, settings_value, unpack_outputs, vehicle29)

__all__ = ["SOURCE", "CORE_SOURCE", "DualEKFCore", "Layout", "core_library",
           "dual_ekf_core", "settings_value", "unpack_outputs", "vehicle29", "NOUT",
           "NEXTRA", "STATE_MAX"]

#: the compiled filter sample (linked into the core; its own translation unit in the
#: standalone DualEKF FMU)
SOURCE = Path(__file__).resolve().parent / "dual_ekf_step.c"
