"""Build every FMU in ``fmus/`` with pythonfmu, and validate the built FMUs with fmpy.

Each FMU is self-contained: the ``auvftc`` package and the ``models/`` folder travel in
its ``resources/``, so a host needs only the Python packages auvftc depends on
(numpy, scipy, osqp, pythonfmu's runtime is bundled by pythonfmu itself).

Every FMU declares ``canGetAndSetFMUstate`` and ``canSerializeFMUstate``: the state is the
slave's whole internal state (:class:`auvftc.fmi.state.FMUState`).
"""

from __future__ import annotations

import contextlib
import io
import sys
from pathlib import Path

from ..errors import ModelFileError
from ..paths import BUILD_DIR, FMU_SOURCES, MODELS_DIR, PACKAGE_DIR

#: pythonfmu model options (CoSimulation attributes) every FMU is built with
BUILD_OPTIONS = {"canGetAndSetFMUstate": True, "canSerializeFMUstate": True}


def fmu_scripts(source_dir: Path = FMU_SOURCES) -> list[Path]:
    """The slave scripts: every ``fmus/<Unit>.py``, sorted by name."""
    if not source_dir.is_dir():
        raise ModelFileError(f"FMU source folder not found: '{source_dir}'")
    return sorted(p for p in source_dir.glob("*.py") if not p.name.startswith("_"))


def build_fmu(script: Path, dest: Path = BUILD_DIR) -> Path:
    """Build one FMU from its slave script into ``dest``; returns the .fmu path."""
    from pythonfmu.builder import FmuBuilder

    dest.mkdir(parents=True, exist_ok=True)
    project_files = [PACKAGE_DIR, MODELS_DIR]
    with contextlib.redirect_stdout(io.StringIO()):
        return Path(FmuBuilder.build_FMU(script, dest=dest, project_files=project_files,
                                         **BUILD_OPTIONS))


def build_all(dest: Path = BUILD_DIR, names: list[str] | None = None) -> list[Path]:
    """Build the FMUs (all, or the named units) into ``dest``."""
    scripts = fmu_scripts()
    if names:
        known = {s.stem for s in scripts}
        unknown = sorted(set(names) - known)
        if unknown:
            raise ModelFileError(f"unknown FMU(s) {', '.join(unknown)}; "
                                 f"available: {', '.join(sorted(known))}")
        scripts = [s for s in scripts if s.stem in names]
    return [build_fmu(s, dest) for s in scripts]


def ensure_built(names: list[str] | None = None, dest: Path = BUILD_DIR) -> dict[str, Path]:
    """Build the named FMUs if missing or older than any source; returns name -> path."""
    scripts = {s.stem: s for s in fmu_scripts()}
    names = names or sorted(scripts)
    newest_src = max(p.stat().st_mtime for p in
                     [*PACKAGE_DIR.rglob("*.py"), *MODELS_DIR.rglob("*.toml"),
                      *scripts.values()])
    out = {}
    for name in names:
        target = dest / f"{name}.fmu"
        if not target.exists() or target.stat().st_mtime < newest_src:
            build_all(dest, [name])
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
