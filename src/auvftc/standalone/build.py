"""``auvftc build --standalone``: the self-contained C FMUs (docs/interop.md,
"Standalone FMUs").

For each unit with a C core (:data:`STANDALONE_UNITS`):

1. the Python FMU is built (or taken from ``fmus/build/`` when current) and its
   ``modelDescription.xml`` is the template: the same model name, variables, value
   references, units, start values and parameters; only ``needsExecutionTool`` becomes
   ``false``, ``generationTool`` says what built it, ``<SourceFiles>`` lists the C files
   and the GUID is a hash of everything in the archive but the binaries;
2. the variable table ``<Unit>_vars.c`` is generated from that description (names,
   value references, types, start values), so the C layer serves exactly the Python
   FMU's interface;
3. the C sources (the generic FMI layer, the unit's adapter and core, the kernels they
   build on, in the package's folder layout so their relative includes resolve) go to
   ``sources/``; compiled with gcc to ``binaries/linux64/<id>.so`` (libc and libm only)
   and, where the ``ziglang`` package is installed (the ``standalone`` extra), with
   ``zig cc -target x86_64-windows-gnu`` to ``binaries/win64/<id>.dll``;
4. the bundled vehicle models go to ``resources/models/``; no Python file is packed.
"""

from __future__ import annotations

import hashlib
import math
import importlib.util
import os
import shutil
import subprocess
import sys
import tempfile
import uuid
from concurrent.futures import ThreadPoolExecutor
import zipfile
import xml.etree.ElementTree as ET
from dataclasses import dataclass
from pathlib import Path

from .. import __version__, clib
from ..errors import ModelFileError, NumericalError
from ..paths import BUILD_DIR, MODELS_DIR, PACKAGE_DIR
from ..fmi import archive

#: where ``auvftc build --standalone`` writes by default
STANDALONE_DIR = BUILD_DIR / "standalone"
C_DIR = Path(__file__).resolve().parent / "c"

#: the files of the generic layer every standalone FMU carries (package-relative)
LAYER_FILES = ("standalone/c/auvftc_core.h", "standalone/c/auvftc_core.c",
               "standalone/c/auvftc_pyfmt.h", "standalone/c/auvftc_pyfmt.c",
               "standalone/c/auvftc_fmi2.h",
               "standalone/c/auvftc_fmi2.c", "standalone/c/auvftc_toml.h",
               "standalone/c/auvftc_toml.c", "standalone/c/auvftc_vehicle.h",
               "standalone/c/auvftc_vehicle.c", "standalone/c/auvftc_random.h",
               "standalone/c/auvftc_random.c", "standalone/c/auvftc_ziggurat.h",
               "standalone/c/auvftc_settings.h", "standalone/c/auvftc_settings.c")


@dataclass(frozen=True)
class StandaloneUnit:
    """A unit with a C core: its adapter and the core's files (package-relative)."""

    adapter: str
    files: tuple[str, ...]


#: the units that have a standalone form, and the C files each needs besides the layer
STANDALONE_UNITS: dict[str, StandaloneUnit] = {
    "AUVPlant": StandaloneUnit("standalone/c/plant_unit.c", (
        "standalone/c/plant_core.h", "standalone/c/plant_core.c",
        "model/kernel/plant_rk4.c", "model/kernel/auv_dynamics.h")),
    "ActuatorFaults": StandaloneUnit("standalone/c/actuator_faults_unit.c", (
        "standalone/c/actuator_faults_core.h", "standalone/c/actuator_faults_core.c")),
    "SensorFaults": StandaloneUnit("standalone/c/sensor_faults_unit.c", (
        "standalone/c/sensor_faults_core.h", "standalone/c/sensor_faults_core.c")),
    "DualEKF": StandaloneUnit("standalone/c/dual_ekf_unit.c", (
        "standalone/c/dual_ekf_core.h", "standalone/c/dual_ekf_core.c",
        "standalone/c/sensor_fdi_core.h", "standalone/c/sensor_fdi_core.c",
        "observers/kernel/dual_ekf_step.c", "observers/kernel/dekf_common.h",
        "model/kernel/auv_dynamics.h")),
    "MPCRNN": StandaloneUnit("standalone/c/mpcrnn_unit.c", (
        "standalone/c/mpcrnn_core.h", "standalone/c/mpcrnn_core.c",
        "controllers/kernel/mpc_build.c", "qp/rnn_fast.c", "model/kernel/auv_dynamics.h",
        "model/kernel/auv_sensitivity.h", "standalone/c/auvftc_qp_dense.h",
        "standalone/c/auvftc_qp_dense.c")),
}

#: gcc flags of the linux64 binary: strict ISO C11 (no floating-point contraction, as
#: the fast-path kernels are compiled: the same results as the Python reference's
#: operation order), only the fmi2* functions exported, libm linked
CFLAGS = ("-std=c11", "-O2", "-ffp-contract=off", "-fPIC", "-shared", "-fvisibility=hidden",
          "-Wall", "-Wextra", "-fno-math-errno")
#: zig's target for win64 (the same flags; clang contracts a*b+c into an FMA unless told
#: not to, which changes results in the last bits): the DLL imports only Windows system
#: DLLs (KERNEL32 and the Universal C Runtime's api-ms-win-crt-*)
ZIG_TARGET = "x86_64-windows-gnu"


def _check_names(names: list[str] | None) -> list[str]:
    if not names:
        return list(STANDALONE_UNITS)
    unknown = sorted(set(names) - set(STANDALONE_UNITS))
    if unknown:
        raise ModelFileError(
            f"no standalone form for {', '.join(unknown)}; units with one: "
            f"{', '.join(STANDALONE_UNITS)} (the others run as Python FMUs)")
    return names


def _c_literal(text: str) -> str:
    out = ['"']
    for byte in text.encode("utf-8"):
        ch = chr(byte)
        if ch in '"\\':
            out.append("\\" + ch)
        elif 32 <= byte < 127:
            out.append(ch)
        else:
            out.append(f"\\{byte:03o}")
    out.append('"')
    return "".join(out)


_TYPES = {"Real": "AUVFTC_REAL", "Integer": "AUVFTC_INTEGER", "Boolean": "AUVFTC_BOOLEAN",
          "String": "AUVFTC_STRING"}
_CAUSALITIES = {"parameter": "AUVFTC_PARAMETER", "input": "AUVFTC_INPUT",
                "output": "AUVFTC_OUTPUT"}


def _start_literal(kind: str, start: str | None) -> str:
    """A C double for a Real/Integer/Boolean start value (xs:double spells inf INF)."""
    if start is None:
        return "0.0"
    if kind == "Boolean":
        return "1.0" if start in ("true", "1") else "0.0"
    if start in ("INF", "inf"):
        return "HUGE_VAL"
    if start in ("-INF", "-inf"):
        return "-HUGE_VAL"
    value = float(start)
    return repr(value) if kind == "Real" else f"{int(start)}.0"


def initial_outputs(python_fmu: Path) -> dict[str, float]:
    """The outputs of the Python FMU in initialisation mode (what its slave holds before
    the parameters are applied): the standalone FMU starts from the same values, so a
    host reads the same outputs from both before and after initialisation."""
    import fmpy
    from fmpy.fmi2 import FMU2Slave

    md = fmpy.read_model_description(str(python_fmu))
    with tempfile.TemporaryDirectory() as tmp:
        fmpy.extract(str(python_fmu), tmp)
        slave = FMU2Slave(guid=md.guid, unzipDirectory=tmp,
                          modelIdentifier=md.coSimulation.modelIdentifier,
                          instanceName="initial_outputs")
        slave.instantiate(loggingOn=False)
        try:
            slave.setupExperiment(startTime=0.0)
            slave.enterInitializationMode()
            out = {}
            for v in md.modelVariables:
                if v.causality != "output":
                    continue
                ref = [v.valueReference]
                if v.type == "Real":
                    out[v.name] = float(slave.getReal(ref)[0])
                elif v.type == "Integer":
                    out[v.name] = float(slave.getInteger(ref)[0])
                elif v.type == "Boolean":
                    out[v.name] = float(bool(slave.getBoolean(ref)[0]))
        finally:
            slave.freeInstance()
    return out


def _number_literal(value: float) -> str:
    if math.isnan(value):
        return "NAN"
    if math.isinf(value):
        return "HUGE_VAL" if value > 0 else "-HUGE_VAL"
    return repr(float(value))


def variable_table(model_description: bytes, unit: str, guid: str,
                   initial: dict[str, float] | None = None) -> str:
    """``<Unit>_vars.c``: the variable table of the standalone layer (auvftc_fmi2.h);
    ``initial``: the outputs' values before initialisation (:func:`initial_outputs`)."""
    initial = initial or {}
    root = ET.fromstring(model_description)
    rows = []
    for sv in root.iter("ScalarVariable"):
        kind_node = next(iter(sv))
        kind = kind_node.tag
        causality = sv.get("causality", "local")
        if kind not in _TYPES or causality not in _CAUSALITIES:
            raise ModelFileError(f"{unit}: variable {sv.get('name')!r} ({kind}, {causality}) "
                                 "has no standalone form")
        start = kind_node.get("start")
        string = _c_literal(start if start is not None else "") if kind == "String" else "NULL"
        number = "0.0" if kind == "String" else _start_literal(kind, start)
        if causality == "output" and sv.get("name") in initial:
            number = _number_literal(initial[sv.get("name")])
        rows.append((int(sv.get("valueReference")), sv.get("name"), kind, causality,
                     number, string))
    rows.sort(key=lambda r: r[0])
    if len({r[0] for r in rows}) != len(rows):
        raise ModelFileError(f"{unit}: duplicate value references in modelDescription.xml")
    lines = [f"/* generated by auvftc build --standalone from the Python {unit} FMU's",
             " * modelDescription.xml: do not edit */",
             "#include <math.h>", "#include <stddef.h>", "", '#include "auvftc_fmi2.h"', "",
             "const auvftc_var auvftc_vars[] = {"]
    for vr, name, kind, causality, number, string in rows:
        lines.append(f"    {{{_c_literal(name)}, {vr}u, {_TYPES[kind]}, "
                     f"{_CAUSALITIES[causality]}, {number}, {string}}},")
    lines += ["};", f"const size_t auvftc_n_vars = {len(rows)};",
              f"const char auvftc_guid[] = {_c_literal(guid)};",
              f"extern const auvftc_unit auvftc_unit_{unit};",
              f"const auvftc_unit *const auvftc_this_unit = &auvftc_unit_{unit};", ""]
    return "\n".join(lines)


def standalone_description(python_md: bytes, sources: list[str]) -> bytes:
    """The Python FMU's model description made standalone (GUID left empty)."""
    root = ET.fromstring(python_md)
    root.set("generationTool", f"auvftc {__version__} (standalone C FMU)")
    root.set("guid", "")
    root.attrib.pop("generationDateAndTime", None)
    cs = root.find("CoSimulation")
    cs.set("needsExecutionTool", "false")
    cs.set("canBeInstantiatedOnlyOncePerProcess", "false")
    cs.set("canNotUseMemoryManagementFunctions", "true")
    for old in cs.findall("SourceFiles"):
        cs.remove(old)
    files = ET.SubElement(cs, "SourceFiles")
    for name in sources:
        ET.SubElement(files, "File", name=name)
    ET.indent(root, space="\t")
    return b'<?xml version="1.0" encoding="UTF-8"?>\n' + ET.tostring(root, encoding="utf-8")


def _zig() -> list[str] | None:
    """The zig compiler of the ``ziglang`` package, or None if it is not installed."""
    if importlib.util.find_spec("ziglang") is None:
        return None
    return [sys.executable, "-m", "ziglang"]


def _compile(cmd: list[str], what: str) -> None:
    run = subprocess.run(cmd, capture_output=True, text=True)
    if run.returncode != 0:
        raise NumericalError(f"compiling the {what} failed ({' '.join(cmd[:3])} ...):\n"
                             f"{run.stderr.strip()}")


def compile_linux64(source_dir: Path, sources: list[str], out: Path) -> None:
    cc = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")
    if cc is None:
        raise ModelFileError("no C compiler (gcc or cc) found: the linux64 binary of a "
                             "standalone FMU is compiled at build time")
    _compile([cc, *CFLAGS, "-I", str(source_dir), "-o", str(out),
              *[str(source_dir / s) for s in sources], "-lm"], "linux64 binary")


def compile_win64(source_dir: Path, sources: list[str], out: Path) -> bool:
    """The win64 DLL with zig cc; False (nothing written) without the ziglang package."""
    zig = _zig()
    if zig is None:
        return False
    # zig compiles its Windows C runtime once (about a minute) into this cache
    cache = str(clib.cache_dir() / "zig")
    env_cache = {"ZIG_GLOBAL_CACHE_DIR": cache, "ZIG_LOCAL_CACHE_DIR": cache}
    cmd = [*zig, "cc", "-target", ZIG_TARGET, "-std=c11", "-O2", "-ffp-contract=off", "-shared",
           "-fno-math-errno", "-Wall", "-Wextra", "-I", str(source_dir), "-o", str(out),
           *[str(source_dir / s) for s in sources]]
    run = subprocess.run(cmd, capture_output=True, text=True, env={**os.environ, **env_cache})
    if run.returncode != 0:
        raise NumericalError(f"compiling the win64 binary failed:\n{run.stderr.strip()}")
    for extra in out.parent.glob(out.stem + ".*"):       # zig also writes .lib / .pdb
        if extra != out:
            extra.unlink()
    return out.exists()


def _guid(entries: dict[str, bytes]) -> str:
    h = hashlib.sha256()
    for name in sorted(entries):
        h.update(name.encode() + b"\0" + hashlib.sha256(entries[name]).digest())
    return "{" + str(uuid.UUID(bytes=h.digest()[:16], version=5)) + "}"


def build_unit(unit: str, python_fmu: Path, dest: Path,
               outputs: dict[str, float] | None = None) -> tuple[Path, list[str]]:
    """One standalone FMU from its Python FMU; returns its path and notes. ``outputs``:
    :func:`initial_outputs` of the Python FMU (taken now if not given)."""
    spec = STANDALONE_UNITS[unit]
    with zipfile.ZipFile(python_fmu) as z:
        python_md = z.read("modelDescription.xml")
    files = [*LAYER_FILES, spec.adapter, *spec.files]
    vars_name = f"standalone/c/{unit}_vars.c"
    c_files = [f for f in files if f.endswith(".c")] + [vars_name]
    entries: dict[str, bytes] = {}
    for rel in files:
        entries[f"sources/{rel}"] = (PACKAGE_DIR / rel).read_bytes()
    for model in sorted(MODELS_DIR.glob("*.toml")):
        entries[f"resources/models/{model.name}"] = model.read_bytes()
    md = standalone_description(python_md, c_files)
    entries["modelDescription.xml"] = md
    # the GUID hashes the description and the sources (with an empty variable table),
    # then goes into both: the binary refuses a description of another build
    entries[f"sources/{vars_name}"] = b""
    guid = _guid(entries)
    entries["modelDescription.xml"] = md.replace(b'guid=""', f'guid="{guid}"'.encode(), 1)
    if outputs is None:
        outputs = initial_outputs(python_fmu)
    entries[f"sources/{vars_name}"] = variable_table(md, unit, guid, outputs).encode()
    notes = []
    with tempfile.TemporaryDirectory() as tmp:
        src = Path(tmp) / "sources"
        for name, data in entries.items():
            if name.startswith("sources/"):
                path = Path(tmp) / name
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_bytes(data)
        so = Path(tmp) / f"{unit}.so"
        compile_linux64(src, c_files, so)
        entries[f"binaries/linux64/{unit}.so"] = so.read_bytes()
        dll = Path(tmp) / "win" / f"{unit}.dll"
        dll.parent.mkdir()
        if compile_win64(src, c_files, dll):
            entries[f"binaries/win64/{unit}.dll"] = dll.read_bytes()
        else:
            notes.append("no win64 binary: the 'ziglang' package is not installed "
                         "(pip install -e \".[standalone]\")")
    dest.mkdir(parents=True, exist_ok=True)
    path = dest / f"{unit}.fmu"
    archive.write_entries(path, entries)
    return path, notes


def ensure_standalone(names: list[str], dest: Path = STANDALONE_DIR) -> dict[str, Path]:
    """The standalone FMUs of ``names`` (units with a standalone form), built if missing
    or older than any source; returns name -> path."""
    from ..fmi.build import ensure_built

    names = _check_names(names)
    python_fmus = ensure_built(names)
    sources = [*C_DIR.glob("*.[ch]"), *(PACKAGE_DIR / f for u in names
                                        for f in STANDALONE_UNITS[u].files),
               *MODELS_DIR.glob("*.toml"), Path(__file__)]
    newest = max(p.stat().st_mtime for p in [*sources, *python_fmus.values()])
    out = {}
    for name in names:
        target = dest / f"{name}.fmu"
        if not target.exists() or target.stat().st_mtime < newest:
            print(f"building the standalone {name}.fmu", file=sys.stderr)
            build_unit(name, python_fmus[name], dest)
        out[name] = target
    return out


#: units built at the same time by :func:`build_standalone`
BUILD_WORKERS = 2


def build_standalone(names: list[str] | None = None, dest: Path = STANDALONE_DIR,
                     report=None, python_fmus: dict[str, Path] | None = None) -> list[Path]:
    """Build the standalone FMUs (all, or the named units) into ``dest``.

    ``python_fmus``: unit -> the built Python FMU whose model description is the
    template (default: ``fmus/build/``, built now if missing or stale)."""
    from ..fmi.build import ensure_built

    names = _check_names(names)
    if python_fmus is None:
        python_fmus = ensure_built(names)
    # the Python FMUs run in this process one after the other: instances of FMUs that
    # share one package copy must not see another's unzipped folder deleted while they
    # import from it (fmi/native/bridge.py load_package), which threads would allow
    outputs = {unit: initial_outputs(python_fmus[unit]) for unit in names}
    # the units are built side by side: each build waits on its compilers (gcc, zig cc),
    # external processes, so two at a time use both cores of a 2-core machine
    with ThreadPoolExecutor(max_workers=BUILD_WORKERS) as pool:
        built = list(pool.map(
            lambda unit: build_unit(unit, python_fmus[unit], dest, outputs[unit]), names))
    out = []
    for unit, (path, notes) in zip(names, built):
        for note in notes:
            if report is not None:
                report(f"{unit}: {note}")
        out.append(path)
    return out
