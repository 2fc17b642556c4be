"""Standalone FMUs: the units as self-contained C FMUs that need no Python
(docs/interop.md, "Standalone FMUs").

Each standalone FMU has the model description of its Python FMU (the same model name,
variables, value references, units, start values and parameters) with
``needsExecutionTool="false"``; its binary is the generic FMI layer (``c/auvftc_fmi2.c``)
over the unit's C core, compiled for linux64 (gcc) and win64 (zig cc), and its
``sources/`` let a host on any other platform compile it. :func:`build_standalone`
writes them; ``auvftc build --standalone`` is its command.
"""

from .build import STANDALONE_UNITS, build_standalone

__all__ = ["STANDALONE_UNITS", "build_standalone"]
