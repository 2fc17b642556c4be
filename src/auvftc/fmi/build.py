"""Build every FMU in ``fmus/`` with pythonfmu, and validate the built FMUs with fmpy.

Each FMU is self-contained: the ``auvftc`` package and the ``models/`` folder travel in
its ``resources/``, so a host needs only a Python 3.11+ with numpy, scipy and osqp
(pythonfmu's runtime is bundled by pythonfmu itself). pythonfmu writes the archive;
:func:`auvftc.fmi.archive.finish` then puts in our native binary for Linux
(:mod:`auvftc.fmi.native`, compiled once per build with the system C compiler; without
one the FMU keeps pythonfmu's binary and the build says so), the Python location file,
the documentation page, and makes the archive reproducible (GUID = content hash).

Every FMU declares ``canGetAndSetFMUstate`` and ``canSerializeFMUstate``: the state is the
slave's whole internal state (:class:`auvftc.fmi.state.FMUState`).
"""

from __future__ import annotations

import contextlib
import io
import os
import sys
import tempfile
from pathlib import Path

from .. import clib
from ..controllers.kernel import SOURCE as MPC_KERNEL_SOURCE
from ..controllers.kernel.sensitivity import SOURCE as SENS_SOURCE
from ..controllers.kernel.core import SOURCE as MPC_CORE_SOURCE
from ..errors import ModelFileError
from ..model.kernel.core import SOURCE as PLANT_CORE_SOURCE
from ..model.kernel.faults_core import SOURCE as FAULTS_CORE_SOURCE
from ..observers.kernel import CORE_SOURCE as DUAL_EKF_CORE_SOURCE
from ..paths import BUILD_DIR, FMU_SOURCES, MODELS_DIR, PACKAGE_DIR
from ..qp.rnn_fast import SOURCE as RNN_KERNEL_SOURCE
from . import archive, native

#: pythonfmu model options (CoSimulation attributes) every FMU is built with. Every unit
#: honours any communication step (SPEC §10: the discrete units keep their own sample
#: clock), so canHandleVariableCommunicationStepSize is declared, not left to a default.
BUILD_OPTIONS = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True,
                 "canHandleVariableCommunicationStepSize": True}
#: the Linux binary an FMU carries: ours (``native``) or pythonfmu 0.7's
BINARIES = ("native", "pythonfmu")


def fmu_scripts(source_dir: Path = FMU_SOURCES) -> list[Path]:
    """The slave scripts: every ``fmus/<Unit>.py``, sorted by name."""
    if not source_dir.is_dir():
        raise ModelFileError(f"FMU source folder not found: '{source_dir}'")
    return sorted(p for p in source_dir.glob("*.py") if not p.name.startswith("_"))


def native_library(dest: Path, binary: str = "native") -> tuple[Path | None, str]:
    """Our compiled FMI binary (cached in ``dest/.native``), or None and why not."""
    if binary not in BINARIES:
        raise ModelFileError(f"'binary' must be one of {', '.join(BINARIES)}; got {binary!r}")
    if binary == "pythonfmu":
        return None, "pythonfmu's binary (asked for)"
    lib, message = native.compile_library(dest / ".native")
    if lib is None:
        return None, f"pythonfmu's binary: {message}"
    return lib, f"auvftc's native binary ({message})"


#: the C kernels of the fast path (docs/performance.md) every FMU carries compiled
KERNEL_SOURCES = (MPC_KERNEL_SOURCE, RNN_KERNEL_SOURCE, DUAL_EKF_CORE_SOURCE, SENS_SOURCE,
                  PLANT_CORE_SOURCE, MPC_CORE_SOURCE, FAULTS_CORE_SOURCE)


def kernel_libraries() -> tuple[dict[str, Path], str]:
    """The compiled fast-path kernels by their path inside the package
    (``<folder>/_lib/<stem>-<key>.so``), compiled now if not cached, and a note; a
    kernel that cannot be compiled is left out (its FMU then compiles it in the host or
    runs the reference path, with a warning) and the note says why."""
    out: dict[str, Path] = {}
    notes = []
    for source in KERNEL_SOURCES:
        lib, why = clib.find_or_build(source)
        if lib is None:
            notes.append(f"{source.name}: not shipped ({why})")
            continue
        rel = source.parent.relative_to(PACKAGE_DIR) / clib.SHIPPED_DIR / lib.name
        out[rel.as_posix()] = lib
        notes.append(f"{source.name}: {lib.name}")
    return out, "; ".join(notes)


def build_fmu(script: Path, dest: Path = BUILD_DIR, library: Path | None = None,
              binary_note: str = "", kernels: dict[str, Path] | None = None) -> Path:
    """Build one FMU from its slave script into ``dest``; returns the .fmu path.

    ``library``: the native binary for binaries/linux64 (None: pythonfmu's);
    ``binary_note``: which binary it is, for the FMU's documentation page;
    ``kernels``: the compiled fast-path kernels to ship (default:
    :func:`kernel_libraries`).
    """
    if kernels is None:
        kernels = kernel_libraries()[0]
    from pythonfmu.builder import FmuBuilder

    dest.mkdir(parents=True, exist_ok=True)
    project_files = [PACKAGE_DIR, MODELS_DIR]
    # built and finished in a private folder, then moved into place in one step: a
    # process that reads dest/<Unit>.fmu meanwhile (another run building the same unit)
    # never sees a half-written archive
    with tempfile.TemporaryDirectory(prefix=f".{script.stem}.", dir=dest) as tmp:
        with contextlib.redirect_stdout(io.StringIO()):
            built = Path(FmuBuilder.build_FMU(script, dest=Path(tmp),
                                              project_files=project_files, **BUILD_OPTIONS))
        archive.finish(built, library, documentation_page(built, binary_note), kernels)
        path = dest / built.name
        os.replace(built, path)
    return path


def documentation_page(path: Path, binary_note: str) -> str:
    """``documentation/index.html`` of a freshly built FMU (its catalogue page)."""
    from .catalogue import html_page
    return html_page(path, binary_note)


def build_all(dest: Path = BUILD_DIR, names: list[str] | None = None,
              binary: str = "native", report=None) -> list[Path]:
    """Build the FMUs (all, or the named units) into ``dest``; ``report(text)`` is told
    which Linux binary they carry."""
    scripts = fmu_scripts()
    if names:
        known = {s.stem for s in scripts}
        unknown = sorted(set(names) - known)
        if unknown:
            raise ModelFileError(f"unknown FMU(s) {', '.join(unknown)}; "
                                 f"available: {', '.join(sorted(known))}")
        scripts = [s for s in scripts if s.stem in names]
    library, note = native_library(dest, binary)
    kernels, kernel_note = kernel_libraries()
    if report is not None:
        report(f"binaries/linux64: {note}")
        report(f"fast-path kernels: {kernel_note}")
    return [build_fmu(s, dest, library, note, kernels) for s in scripts]


def ensure_built(names: list[str] | None = None, dest: Path = BUILD_DIR) -> dict[str, Path]:
    """Build the named FMUs if missing or older than any source; returns name -> path."""
    scripts = {s.stem: s for s in fmu_scripts()}
    names = names or sorted(scripts)
    sources = [*PACKAGE_DIR.rglob("*.py"), *PACKAGE_DIR.rglob("*.c"),
               *PACKAGE_DIR.rglob("*.h"), *MODELS_DIR.rglob("*.toml"), *scripts.values()]
    newest_src = max(p.stat().st_mtime for p in sources)
    out = {}
    for name in names:
        target = dest / f"{name}.fmu"
        if not target.exists() or target.stat().st_mtime < newest_src:
            build_all(dest, [name], report=lambda text: print(f"building {name}.fmu: {text}",
                                                              file=sys.stderr))
        out[name] = target
    return out


def validate(path: Path) -> list[str]:
    """fmpy's validation problems of one FMU (empty list: valid)."""
    from fmpy.validation import validate_fmu

    try:
        return list(validate_fmu(str(path)))
    except Exception as exc:  # a corrupt archive is a problem to report, not a crash
        return [f"cannot be read as an FMU: {exc}"]


def validate_all(build_dir: Path = BUILD_DIR) -> dict[str, list[str]]:
    """Validate every built FMU; returns name -> problems (missing FMUs are problems)."""
    results = {}
    for script in fmu_scripts():
        fmu = build_dir / f"{script.stem}.fmu"
        results[script.stem] = validate(fmu) if fmu.exists() else [
            f"not built: '{fmu}' is missing (run 'auvftc build')"]
    return results


def main_validate(build_dir: Path = BUILD_DIR, out=None) -> int:
    """CLI helper: print a line per FMU, return 0 only if every FMU is valid."""
    out = out or sys.stdout
    results = validate_all(build_dir)
    for name, problems in results.items():
        print(f"{name:24s} {'ok' if not problems else f'{len(problems)} problem(s)'}", file=out)
        for problem in problems:
            print(f"    {problem}", file=out)
    return 0 if all(not p for p in results.values()) else 1
