"""auvftc's own FMI 2.0 binary for Linux: build-time support.

``fmi2_python.c`` implements the fmi2* co-simulation functions by embedding CPython and
calling the FMU's pythonfmu slave class through ``bridge.py`` (docs/interop.md, "The
native layer"). ``auvftc build`` compiles it with the system C compiler against the
Python headers of the building interpreter (``sysconfig``) and writes
``resources/auvftc-python.txt``, which tells the library where that Python lives:

| key | value | overridden at run time by |
|---|---|---|
| ``libpython`` | the shared libpython to load when the host has no Python | ``AUVFTC_LIBPYTHON`` |
| ``home`` | that Python's prefix (its standard library) | ``AUVFTC_PYTHONHOME`` |
| ``site`` (repeated) | site-packages holding numpy, scipy, osqp (a venv's own) | ``AUVFTC_PYTHONPATH`` (searched first) |
| ``package`` | the private module name of the FMU's ``auvftc`` (``auvftc_<hash>``) | — |

Without a C compiler the FMU keeps pythonfmu's binary, and the build says so.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import site
import subprocess
import sys
import sysconfig
from pathlib import Path

NATIVE_DIR = Path(__file__).resolve().parent
C_SOURCE = NATIVE_DIR / "fmi2_python.c"
CONFIG_FILE = "auvftc-python.txt"
#: flags of the one compiler call: no Python symbol is linked (all are looked up at
#: run time), so ``--no-undefined`` proves the library loads with RTLD_NOW anywhere
CFLAGS = ("-std=c11", "-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-Wall", "-Wextra")
LDFLAGS = ("-ldl", "-lpthread", "-Wl,--no-undefined")


def compiler() -> str | None:
    """The C compiler to use: ``$CC``, else cc/gcc/clang on PATH; None if there is none."""
    for candidate in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if candidate and shutil.which(candidate.split()[0]):
            return candidate
    return None


def python_include() -> Path | None:
    """The building interpreter's headers (Python.h), None if not installed."""
    include = Path(sysconfig.get_paths()["include"])
    return include if (include / "Python.h").is_file() else None


def libpython() -> Path | None:
    """The building interpreter's shared libpython, None for a static-only build."""
    libdir = sysconfig.get_config_var("LIBDIR") or ""
    for name in (sysconfig.get_config_var("INSTSONAME"), sysconfig.get_config_var("LDLIBRARY")):
        if name and ".so" in name and (Path(libdir) / name).is_file():
            return Path(libdir) / name
    return None


def library_key() -> str:
    """Cache key of the compiled library: the C source and the Python headers used."""
    h = hashlib.sha256(C_SOURCE.read_bytes())
    h.update(sysconfig.get_python_version().encode())
    h.update(" ".join(CFLAGS + LDFLAGS).encode())
    return h.hexdigest()[:16]


def compile_library(cache_dir: Path) -> tuple[Path | None, str]:
    """The compiled ``fmi2_python`` library (built once per :func:`library_key` into
    ``cache_dir``), or None and the reason (no compiler, no headers, compile error)."""
    cc, include = compiler(), python_include()
    if cc is None:
        return None, "no C compiler found (install gcc, or set CC)"
    if include is None:
        return None, (f"the Python headers are missing ({sysconfig.get_paths()['include']}"
                      "/Python.h; Debian: apt-get install python3-dev)")
    cache_dir.mkdir(parents=True, exist_ok=True)
    target = cache_dir / f"fmi2_python-{library_key()}.so"
    if target.is_file():
        return target, f"cached {target.name}"
    tmp = target.with_suffix(f".{os.getpid()}.tmp")
    cmd = [*cc.split(), *CFLAGS, f"-I{include}", "-o", str(tmp), str(C_SOURCE), *LDFLAGS]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    if proc.returncode != 0:
        tmp.unlink(missing_ok=True)
        return None, f"the C compiler failed ({' '.join(cmd)}):\n{proc.stderr.strip()}"
    os.replace(tmp, target)
    return target, f"compiled with {cc}"


def site_dirs() -> list[str]:
    """Where the building interpreter finds numpy, scipy and osqp (venv first)."""
    dirs = [sysconfig.get_paths()["purelib"], sysconfig.get_paths()["platlib"]]
    dirs += list(getattr(site, "getsitepackages", lambda: [])())
    out: list[str] = []
    for d in dirs:
        if d and Path(d).is_dir() and d not in out:
            out.append(d)
    return out


def package_alias(files: dict[str, bytes]) -> str:
    """``auvftc_<hash>``: the private module name of a bundled package, from its files
    (relative path -> bytes), so equal content shares one name in a process."""
    h = hashlib.sha256()
    for name in sorted(files):
        h.update(name.encode() + b"\0" + hashlib.sha256(files[name]).digest())
    return "auvftc_" + h.hexdigest()[:16]


def config_text(alias: str) -> str:
    """The contents of ``resources/auvftc-python.txt`` for the building interpreter."""
    lines = [f"# written by 'auvftc build' with Python {sys.version.split()[0]}",
             f"python_version={sysconfig.get_python_version()}"]
    lib = libpython()
    if lib is not None:
        lines.append(f"libpython={lib}")
    lines.append(f"home={sys.base_prefix}")
    lines += [f"site={d}" for d in site_dirs()]
    lines.append(f"package={alias}")
    return "\n".join(lines) + "\n"
