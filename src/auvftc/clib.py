"""Compiled kernels: build a C source into a shared library once, find it, load it.

The hot kernels of the controllers and the QP layer (docs/performance.md, "The compiled
fast path") are small C11 files next to the Python code that calls them through ctypes.
A library is named ``<stem>-<key>.so``, ``key`` a hash of the C source and of the files
it includes with ``#include "..."`` (the kernels share the model header
``model/kernel/auv_dynamics.h``), the compiler flags and the machine
(:func:`library_key`), and is looked for, in this order:

1. ``<source folder>/_lib/`` -- where ``auvftc build`` puts it inside an FMU's bundled
   package, so an FMU in a foreign host never needs a compiler;
2. the cache folder ``$AUVFTC_CACHE_DIR``, else ``$XDG_CACHE_HOME/auvftc/native``, else
   ``~/.cache/auvftc/native``;
3. compiled into the cache folder with the system C compiler (``$CC``, cc, gcc, clang),
   written to a temporary file and renamed, so concurrent processes never load half a
   library.

Without a compiler (or if it fails) :func:`load` returns None and the reason; callers
fall back to their numpy reference path and say so (:func:`warn_fallback`).
:func:`load_function` is what the kernel wrappers call: one C function of the library,
its argument and result types set, cached per process.

Inside FMUs the package may be imported from another FMU's unpacked folder (equal
bundles share one private module name in a process, :mod:`auvftc.fmi.native`) which the
host may already have deleted. Each FMU therefore registers its own bundled package with
:func:`add_package_root`; a source missing at the module's path is then looked for, with
its ``_lib/``, under those roots, at the same place relative to the package (a copy
is taken with the headers the source includes, which travel with it in the bundle).
"""

from __future__ import annotations

import ctypes
import hashlib
import os
import platform
import re
import shutil
import subprocess
import warnings
from pathlib import Path

__all__ = ["CFLAGS", "KERNELS", "KernelFallbackWarning", "address", "add_package_root", "compiler", "library_key", "library_name",
           "cache_dir", "find_or_build", "includes", "KernelObject", "load", "load_function",
           "warn_fallback", "SHIPPED_DIR"]

#: position-independent, optimised, strict ISO C (so no floating-point contraction: the
#: results match the Python reference's operation order), portable x86-64 code (no
#: -march=native: the library travels inside FMUs)
CFLAGS = ("-std=c11", "-O2", "-fPIC", "-shared", "-Wall", "-Wextra", "-fno-math-errno")
LDFLAGS = ("-lm",)
#: the folder (next to the C source) a shipped library is looked for in first
SHIPPED_DIR = "_lib"
#: the ``kernel`` setting of the units with a compiled fast path (the MPC, the dual EKF,
#: the plant): "reference" (the numpy/Python code, the oracle) or "fast" (compiled C)
KERNELS = ("reference", "fast")


#: a local include (``#include "file"``, resolved relative to the including file); system
#: includes (``<...>``) are the compiler's and not hashed
_INCLUDE_RE = re.compile(rb'^[ \t]*#[ \t]*include[ \t]*"([^"]+)"', re.MULTILINE)

#: this package's folder (the module paths of the C sources are relative to it)
_PACKAGE_DIR = Path(__file__).resolve().parent
#: other copies of the package (FMUs' bundled ones) to find sources and libraries in
_ROOTS: list[Path] = []


def add_package_root(root: Path) -> None:
    """Also look for the C sources and their shipped libraries under ``root`` (a copy of
    this package's folder, e.g. an FMU's ``resources/auvftc``), newest first."""
    root = Path(root)
    if root in _ROOTS:
        _ROOTS.remove(root)
    _ROOTS.insert(0, root)


def includes(source: Path) -> list[tuple[str, Path]]:
    """The files ``source`` includes with ``#include "..."``, recursively (each resolved
    relative to the file that includes it), in first-seen order, once each: (the name as
    written, the path). Raises OSError if one cannot be read."""
    out: list[tuple[str, Path]] = []
    seen: set[Path] = set()

    def visit(path: Path) -> None:
        for match in _INCLUDE_RE.finditer(path.read_bytes()):
            name = match.group(1).decode()
            inc = (path.parent / name).resolve()
            if inc in seen:
                continue
            seen.add(inc)
            if not inc.is_file():
                raise FileNotFoundError(f"{path} includes {name!r}, which is missing ({inc})")
            out.append((name, inc))
            visit(inc)

    visit(Path(source))
    return out


def _complete(source: Path) -> bool:
    """Whether ``source`` and every file it includes exist."""
    try:
        includes(source)
    except OSError:
        return False
    return True


def _existing_source(source: Path) -> Path | None:
    """``source``, or the same file under a registered package root; None if none exists.
    A copy with all the headers it includes is preferred to one that misses some."""
    candidates = [source]
    # the path inside the package: after the last folder named like the package (the
    # module may come from another copy of the package than this one)
    parts = source.parts
    names = [i for i, part in enumerate(parts) if part == _PACKAGE_DIR.name]
    if names:
        rel = Path(*parts[names[-1] + 1:])
        candidates += [root / rel for root in _ROOTS]
    found = [c for c in candidates if c.is_file()]
    for candidate in found:
        if _complete(candidate):
            return candidate
    return found[0] if found else None


class KernelFallbackWarning(UserWarning):
    """A compiled kernel is not available; the numpy reference path is used instead."""


def compiler() -> str | None:
    """The C compiler: ``$CC``, else cc/gcc/clang on PATH; None if there is none."""
    for candidate in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if candidate and shutil.which(candidate.split()[0]):
            return candidate
    return None


def library_key(source: Path) -> str:
    """16 hex digits: the C source, the files it includes (:func:`includes`: each one's
    name as written and content, so an edited header rebuilds every library that
    includes it; the key does not depend on where the package is), the flags and the
    machine architecture. Raises OSError if the source or an included file is missing."""
    h = hashlib.sha256(Path(source).read_bytes())
    for name, path in includes(source):
        h.update(b"\0#include " + name.encode() + b"\0")
        h.update(hashlib.sha256(path.read_bytes()).digest())
    h.update(" ".join(CFLAGS + LDFLAGS).encode())
    h.update(platform.machine().encode())
    return h.hexdigest()[:16]


def library_name(source: Path) -> str:
    """``<stem>-<key>.so`` of the library compiled from ``source``."""
    return f"{Path(source).stem}-{library_key(source)}.so"


def cache_dir() -> Path:
    """Where compiled libraries are cached (see the module docstring)."""
    env = os.environ.get("AUVFTC_CACHE_DIR")
    if env:
        return Path(env)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "auvftc" / "native"


def find_or_build(source: Path) -> tuple[Path | None, str]:
    """The library of ``source`` (shipped, cached or freshly compiled), or None and why."""
    found = _existing_source(Path(source))
    if found is None:
        where = ", ".join(str(r) for r in _ROOTS) or "no other package copy registered"
        return None, f"the kernel source {source} is missing (also under: {where})"
    source = found
    try:
        name = library_name(source)
    except OSError as exc:
        return None, f"cannot read the kernel source {source} or a file it includes: {exc}"
    shipped = source.parent / SHIPPED_DIR / name
    if shipped.is_file():
        return shipped, f"shipped {name}"
    target = cache_dir() / name
    if target.is_file():
        return target, f"cached {target}"
    cc = compiler()
    if cc is None:
        return None, "no C compiler found (install gcc, or set CC)"
    try:
        target.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        return None, f"cannot create the kernel cache folder {target.parent}: {exc}"
    tmp = target.with_name(f".{name}.{os.getpid()}.tmp")
    cmd = [*cc.split(), *CFLAGS, "-o", str(tmp), str(source), *LDFLAGS]
    try:
        proc = subprocess.run(cmd, capture_output=True, text=True)
    except OSError as exc:
        return None, f"the C compiler could not be run ({cc}): {exc}"
    if proc.returncode != 0:
        tmp.unlink(missing_ok=True)
        return None, f"the C compiler failed ({' '.join(cmd)}):\n{proc.stderr.strip()}"
    os.replace(tmp, target)
    return target, f"compiled {target} with {cc}"


def load(source: Path) -> tuple[ctypes.CDLL | None, str]:
    """The loaded library of ``source``, or None and the reason it is not available."""
    path, why = find_or_build(source)
    if path is None:
        return None, why
    try:
        return ctypes.CDLL(str(path)), why
    except OSError as exc:
        return None, f"cannot load {path}: {exc}"


#: (source, function name) -> (the ctypes function, its library's reason) once loaded
_FUNCTIONS: dict[tuple[Path, str], tuple[ctypes._CFuncPtr, str]] = {}


def load_function(source: Path, name: str, argtypes, restype=ctypes.c_int
                  ) -> tuple[ctypes._CFuncPtr | None, str]:
    """The C function ``name`` of the library of ``source`` (:func:`load`) with its
    argument and result types set, and the reason (e.g. "shipped ..."); or None and why
    it is not available. Loaded once per process and (source, name); a failure is not
    kept, so the next call tries again (a compiler installed meanwhile, a package root
    registered later)."""
    key = (source, name)
    hit = _FUNCTIONS.get(key)
    if hit is not None:
        return hit
    lib, why = load(source)
    if lib is None:
        return None, why
    fn = getattr(lib, name)
    fn.restype = restype
    fn.argtypes = list(argtypes)
    _FUNCTIONS[key] = (fn, why)
    return fn, why


def address(arr) -> int:
    """The data address of a C-contiguous numpy array, for a ctypes ``c_void_p``.

    A writable array goes through the buffer protocol (about 0.5 µs), a read-only one
    through ``arr.ctypes.data`` (about 1.7 µs: numpy builds a helper object each time).
    The address is valid while ``arr`` lives; never keep it in pickled state.
    """
    if arr.flags.writeable:
        return ctypes.addressof(ctypes.c_char.from_buffer(arr))
    return arr.ctypes.data


class KernelObject:
    """Base of the kernel wrappers (``__slots__`` classes) that keep the addresses of their
    constant buffers in ``_ptrs`` (:func:`address`; None until first use). They are part
    of FMU states (pickled, auvftc.fmi.state): pickled without ``_ptrs`` (an address is
    only valid in its process), which is taken again on first use after unpickling."""

    __slots__ = ()

    def __getstate__(self):
        return {k: getattr(self, k) for k in self.__slots__ if k != "_ptrs"}

    def __setstate__(self, state):
        for k, v in state.items():
            object.__setattr__(self, k, v)
        self._ptrs = None


_WARNED: set[str] = set()


def warn_fallback(what: str, reason: str) -> None:
    """Warn once per process and kernel that ``what`` runs on the reference path."""
    if what in _WARNED:
        return
    _WARNED.add(what)
    warnings.warn(f"{what}: compiled kernel unavailable, using the numpy reference path "
                  f"({reason})", KernelFallbackWarning, stacklevel=3)
