"""Export one closed-loop run of a scenario for other co-simulation tools (docs/interop.md).

``auvftc export SCENARIO --format osp|ssp DIR`` writes the system of one run (one
variant, fault case, drift level and seed of the scenario) with its four built FMUs:

* ``osp``: ``DIR/OspSystemStructure.xml`` (Open Simulation Platform system structure,
  version 0.1, fixed-step algorithm with the scenario's ``Ts``) beside copies of the
  FMUs, parameters as ``InitialValues``;
* ``ssp``: ``DIR/<scenario>.ssp``, an SSP 1.0 archive: ``SystemStructure.ssd`` (the
  components with their connectors: every connected input, every Real, Integer and
  Boolean output, every parameter; the inline parameter sets, all named
  :data:`PARAMETER_SET`, so that the run's parameters are one named set over all
  components; the connections; the step size as the OSP ``FixedStepAlgorithm``
  annotation) and the FMUs in ``resources/``.

Both load in libcosim (``libcosimpy``, :func:`run_libcosim`); the SSP archive also in
ecos (``ecospy``, :func:`run_ecos`, and its ``ecos simulate`` CLI with
``--parameterSet run``: :func:`ecos_command`). ``fmpy.ssp.simulate_ssp`` runs the
archive but applies none of its parameters (docs/interop.md says why and what would be
needed). libcosim's fixed-step algorithm is a Jacobi scheme:
every unit steps from the outputs of the previous communication point, so every
connection carries one step of delay. Our master's ``jacobi`` algorithm does the same and
reproduces libcosim exactly; against the ``gauss-seidel`` default (no artificial delay)
the loop plant -> observer -> controller -> faults -> plant has three extra steps of
delay (the observer's delayed input u(k-1) is the same in both). :func:`compare` measures
what that changes.

The FMU state of our units also supports libcosim's rollback features
(``canGetAndSetFMUstate``).
"""

from __future__ import annotations

import ctypes
import dataclasses
import importlib.metadata
import math
import os
import re
import shutil
import sys
import tempfile
import zipfile
from dataclasses import dataclass
from pathlib import Path
from typing import Mapping, Sequence
from xml.etree.ElementTree import Element, SubElement, indent, tostring
from xml.sax.saxutils import escape as xml_escape

import numpy as np

from ..fmi.master import Connection
from ..errors import ConfigError
from .scenario import Scenario, load_scenario

FORMATS = ("osp", "ssp")
OSP_NS = "http://opensimulationplatform.com/MSMI/OSPSystemStructure"
SSD_NS = "http://ssp-standard.org/SSP1/SystemStructureDescription"
SSC_NS = "http://ssp-standard.org/SSP1/SystemStructureCommon"
SSV_NS = "http://ssp-standard.org/SSP1/SystemStructureParameterValues"
OSP_ANNOTATION_NS = "http://opensimulationplatform.com/SSP/OSPAnnotations"
#: unit name -> the FMU file it uses, in this order in every export
UNIT_ORDER = ("plant", "faults", "observer", "controller")
#: the name of every component's inline ssv:ParameterSet in an SSP export: tools that
#: group parameter sets by name over the components (ecos: ``--parameterSet run``) apply
#: the whole run as one set
PARAMETER_SET = "run"
#: output types declared as SSP connectors (every type fmpy.ssp can read)
CONNECTOR_TYPES = ("Real", "Integer", "Boolean")


@dataclass(frozen=True)
class ExportedUnit:
    """One component of an exported system."""

    name: str
    fmu: Path                     # the FMU copied into the export
    parameters: Mapping[str, object]
    types: Mapping[str, str]      # variable -> Real | Integer | Boolean | String
    outputs: tuple = ()           # the FMU's output variables, in model order


@dataclass(frozen=True)
class ExportedSystem:
    """What :func:`export` wrote: the file a tool loads, the run it describes."""

    path: Path                    # OspSystemStructure.xml or the .ssp archive
    format: str
    scenario: Scenario
    spec: object                  # auvftc.experiments.experiment.RunSpec
    units: tuple                  # ExportedUnit, in UNIT_ORDER
    connections: tuple            # auvftc.fmi.master.Connection

    @property
    def steps(self) -> int:
        return self.scenario.steps


def select_run(scn: Scenario, variant: str | None = None, case: str | None = None,
               drift: float | None = None, seed: int | None = None):
    """The RunSpec of one run: the named variant (default: the first), fault case
    (default: the first), drift level (default: the first) and seed (default: the
    scenario's first seed). Raises ConfigError naming what does not exist."""
    from .experiment import RunSpec
    names = [v.name for v in scn.variants]
    if variant is None:
        chosen = scn.variants[0]
    else:
        matches = [v for v in scn.variants if v.name == variant]
        if not matches:
            raise ConfigError(f"scenario '{scn.name}' has no variant {variant!r}; "
                              f"variants: {', '.join(repr(n) for n in names)}")
        chosen = matches[0]
    if case is None:
        case = next(iter(scn.cases))
    elif case not in scn.cases:
        raise ConfigError(f"scenario '{scn.name}' has no fault case {case!r}; cases: "
                          f"{', '.join(scn.cases)}")
    if drift is None:
        drift = scn.drift[0]
    elif not any(math.isclose(drift, d) for d in scn.drift):
        raise ConfigError(f"scenario '{scn.name}' has no drift level {drift}; levels: "
                          f"{', '.join(f'{d:g}' for d in scn.drift)}")
    if seed is None:
        seed = scn.seed
    from ..config import as_seed
    seed = as_seed(seed, "--seed")        # unsigned 32-bit, never wrapped
    return RunSpec(case, scn.cases[case], float(drift), chosen, int(seed))


def _system(scn: Scenario, spec, fmus: Mapping[str, Path]):
    """Units with parameters and types, and the expanded connections of one run."""
    from fmpy import read_model_description

    from .experiment import loop_connections, model_io, unit_specs
    outs, ins = model_io(fmus, spec)
    connections: list[Connection] = loop_connections(scn, spec, (outs, ins))
    units = []
    for u in unit_specs(scn, spec, fmus):
        md = read_model_description(str(u.fmu))
        types = {v.name: v.type for v in md.modelVariables}
        unknown = [p for p in u.parameters if p not in types]
        if unknown:
            raise ConfigError(f"unit '{u.name}': unknown parameter(s) {', '.join(unknown)} "
                              f"of {Path(u.fmu).name}")
        outputs = tuple(v.name for v in md.modelVariables if v.causality == "output")
        units.append(ExportedUnit(u.name, Path(u.fmu), dict(u.parameters), types, outputs))
    return units, connections


def _text(value: object, kind: str) -> str:
    if kind == "Boolean":
        return "true" if value else "false"
    if kind == "Integer":
        return str(int(value))
    if kind == "Real":
        value = float(value)
        if not math.isfinite(value):
            raise ConfigError(f"a non-finite Real parameter ({value}) cannot be exported")
        return repr(value)
    return str(value)


def _pretty(root: Element) -> bytes:
    """Indented UTF-8 XML; ElementTree writes a newline in an attribute value as &#10;
    (a literal newline would be normalised to a space by every XML parser, and the
    ``settings`` parameters are multi-line TOML)."""
    indent(root, "  ")
    return tostring(root, encoding="utf-8", xml_declaration=True) + b"\n"


def osp_system_structure(scn: Scenario, units: Sequence[ExportedUnit],
                         connections: Sequence[Connection], sources: Mapping[str, str],
                         description: str = "") -> bytes:
    """OspSystemStructure.xml (version 0.1) for the units and connections."""
    root = Element("OspSystemStructure", {"xmlns": OSP_NS, "version": "0.1"})
    SubElement(root, "StartTime").text = "0.0"
    SubElement(root, "EndTime").text = repr(float(scn.T))
    SubElement(root, "BaseStepSize").text = repr(float(scn.Ts))
    SubElement(root, "Algorithm").text = "fixedStep"
    sims = SubElement(root, "Simulators")
    for u in units:
        sim = SubElement(sims, "Simulator", {"name": u.name, "source": sources[u.name],
                                             "stepSize": repr(float(scn.Ts))})
        if u.parameters:
            init = SubElement(sim, "InitialValues")
            for name, value in u.parameters.items():
                kind = u.types[name]
                iv = SubElement(init, "InitialValue", {"variable": name})
                SubElement(iv, kind, {"value": _text(value, kind)})
    conns = SubElement(root, "Connections")
    for c in connections:
        vc = SubElement(conns, "VariableConnection")
        SubElement(vc, "Variable", {"simulator": c.src_unit, "name": c.src_var})
        SubElement(vc, "Variable", {"simulator": c.dst_unit, "name": c.dst_var})
    out = _pretty(root)
    if description:
        comment = f"<!-- {description.replace('--', '- -')} -->\n".encode()
        head, _, rest = out.partition(b"\n")
        out = head + b"\n" + comment + rest
    return out


def system_structure_description(scn: Scenario, units: Sequence[ExportedUnit],
                                 connections: Sequence[Connection],
                                 sources: Mapping[str, str], name: str,
                                 description: str = "") -> bytes:
    """SystemStructure.ssd (SSP 1.0) for the units and connections."""
    root = Element("ssd:SystemStructureDescription", {
        "xmlns:ssd": SSD_NS, "xmlns:ssc": SSC_NS, "xmlns:ssv": SSV_NS,
        "xmlns:osp": OSP_ANNOTATION_NS, "version": "1.0", "name": name})
    system = SubElement(root, "ssd:System", {"name": name, "description": description}
                        if description else {"name": name})
    elements = SubElement(system, "ssd:Elements")
    used: dict[str, dict[str, str]] = {u.name: {} for u in units}
    for c in connections:
        used[c.src_unit][c.src_var] = "output"
        used[c.dst_unit][c.dst_var] = "input"
    for u in units:                     # unconnected outputs too: tools record connectors
        for var in u.outputs:
            if u.types[var] in CONNECTOR_TYPES:
                used[u.name].setdefault(var, "output")
    for u in units:
        comp = SubElement(elements, "ssd:Component", {
            "name": u.name, "type": "application/x-fmu-sharedlibrary",
            "source": sources[u.name]})
        connectors = SubElement(comp, "ssd:Connectors")
        for var, kind in used[u.name].items():
            con = SubElement(connectors, "ssd:Connector", {"name": var, "kind": kind})
            SubElement(con, f"ssc:{u.types[var]}")
        for var in u.parameters:
            con = SubElement(connectors, "ssd:Connector", {"name": var, "kind": "parameter"})
            SubElement(con, f"ssc:{u.types[var]}")
        if u.parameters:
            bindings = SubElement(comp, "ssd:ParameterBindings")
            binding = SubElement(bindings, "ssd:ParameterBinding")
            values = SubElement(binding, "ssd:ParameterValues")
            pset = SubElement(values, "ssv:ParameterSet", {"version": "1.0",
                                                           "name": PARAMETER_SET})
            params = SubElement(pset, "ssv:Parameters")
            for var, value in u.parameters.items():
                kind = u.types[var]
                p = SubElement(params, "ssv:Parameter", {"name": var})
                SubElement(p, f"ssv:{kind}", {"value": _text(value, kind)})
    conns = SubElement(system, "ssd:Connections")
    for c in connections:
        SubElement(conns, "ssd:Connection", {
            "startElement": c.src_unit, "startConnector": c.src_var,
            "endElement": c.dst_unit, "endConnector": c.dst_var})
    experiment = SubElement(root, "ssd:DefaultExperiment",
                            {"startTime": "0.0", "stopTime": repr(float(scn.T))})
    annotations = SubElement(experiment, "ssd:Annotations")
    annotation = SubElement(annotations, "ssc:Annotation", {"type": "com.opensimulationplatform"})
    algorithm = SubElement(annotation, "osp:Algorithm")
    SubElement(algorithm, "osp:FixedStepAlgorithm", {"baseStepSize": repr(float(scn.Ts))})
    return _pretty(root)


#: characters an XML attribute value must not hold literally (newlines would be read back
#: as spaces: attribute-value normalisation)
_ATTRIBUTE_ENTITIES = {'"': "&quot;", "\n": "&#10;", "\r": "&#13;", "\t": "&#9;"}


def with_start_values(src: Path, dst: Path, values: Mapping[str, object],
                      types: Mapping[str, str]) -> None:
    """A copy of the FMU ``src`` at ``dst`` whose modelDescription.xml declares
    ``values`` (variable -> value) as start values, with a GUID for the new content.
    Our FMUs apply declared start values when instantiated, so the copy starts there."""
    from ..fmi import archive
    entries = archive.read_entries(src)
    md = entries["modelDescription.xml"].decode()
    for name, value in values.items():
        text = _text(value, types[name])
        pattern = re.compile(r'(<ScalarVariable name="' + re.escape(name) +
                             r'"[^>]*>\s*<\w+[^>]*?\sstart=")[^"]*(")')
        md, n = pattern.subn(lambda m: m.group(1) + xml_escape(text, _ATTRIBUTE_ENTITIES)
                             + m.group(2), md, count=1)
        if n != 1:
            raise ConfigError(f"cannot set the start value of '{name}' in {src.name}: the "
                              "variable has no start attribute")
    entries["modelDescription.xml"] = md.encode()
    guid = archive.content_guid(entries)
    entries["modelDescription.xml"] = archive.GUID_RE.sub(
        f'guid="{guid}"'.encode(), entries["modelDescription.xml"], count=1)
    archive.write_entries(dst, entries)


def _check_out(out: Path, force: bool) -> None:
    if out.exists() and not out.is_dir():
        raise ConfigError(f"export folder '{out}' exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        if not force:
            raise ConfigError(f"export folder '{out}' is not empty: choose another folder "
                              "or pass --force to replace it")


def export(scenario: Scenario | str | Path, fmt: str, out: str | Path, *,
           variant: str | None = None, case: str | None = None, drift: float | None = None,
           seed: int | None = None, fmus: Mapping[str, Path] | None = None,
           force: bool = False) -> ExportedSystem:
    """Write one run of ``scenario`` as an OSP system structure or an SSP archive."""
    if fmt not in FORMATS:
        raise ConfigError(f"export format must be one of {', '.join(FORMATS)}; got {fmt!r}")
    scn = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    spec = select_run(scn, variant, case, drift, seed)
    if fmus is None:
        from ..fmi import build
        from .experiment import fmu_names
        fmus = build.ensure_built(fmu_names(scn))
    units, connections = _system(scn, spec, fmus)
    out = Path(out)
    _check_out(out, force)
    description = (f"auvftc scenario '{scn.name}', variant '{spec.variant.name}', case "
                   f"'{spec.case}', drift {spec.drift:g}, seed {spec.seed}: {scn.steps} steps "
                   f"of {scn.Ts:g} s (fixed step: one step of delay per connection)")
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent
                                  if out.parent.exists() else None))
    try:
        fmu_dir = stage if fmt == "osp" else stage / "resources"
        fmu_dir.mkdir(parents=True, exist_ok=True)
        sources = {}
        for u in units:
            target = fmu_dir / Path(u.fmu).name
            if fmt == "ssp":
                # each component's copy starts from the run's parameters, for tools that
                # apply no parameter set (fmpy.ssp); the inline sets stay for the others
                target = fmu_dir / f"{u.name}-{Path(u.fmu).name}"
                with_start_values(Path(u.fmu), target, u.parameters, u.types)
            elif not target.exists():
                shutil.copy2(u.fmu, target)
            sources[u.name] = target.name if fmt == "osp" else f"resources/{target.name}"
        if fmt == "osp":
            (stage / "OspSystemStructure.xml").write_bytes(
                osp_system_structure(scn, units, connections, sources, description))
            final_name = "OspSystemStructure.xml"
        else:
            ssd = system_structure_description(scn, units, connections, sources,
                                               scn.path.stem, description)
            final_name = f"{scn.path.stem}.ssp"
            archive = stage / final_name
            with zipfile.ZipFile(archive, "w", zipfile.ZIP_DEFLATED) as zf:
                zf.writestr("SystemStructure.ssd", ssd)
                for f in sorted(fmu_dir.iterdir()):
                    zf.write(f, f"resources/{f.name}")
            shutil.rmtree(fmu_dir)
        if out.is_dir() and force:
            shutil.rmtree(out)           # replaced only once the new export is complete
        out.mkdir(parents=True, exist_ok=True)
        for f in stage.iterdir():
            shutil.move(str(f), out / f.name)
    finally:
        shutil.rmtree(stage, ignore_errors=True)
    exported = tuple(dataclasses.replace(u, fmu=(out / Path(u.fmu).name) if fmt == "osp"
                                         else Path(u.fmu)) for u in units)
    return ExportedSystem(out / final_name, fmt, scn, spec, exported, tuple(connections))


# ---- running an export in libcosim ---------------------------------------------------

def run_libcosim(system: ExportedSystem, steps: int | None = None
                 ) -> dict[str, np.ndarray]:
    """Run an exported system in libcosim (``pip install libcosimpy``) with its fixed-step
    algorithm; returns ``t`` and the columns ``unit.variable`` of every Real and Integer
    output, recorded like our master's Jacobi algorithm: row k holds the outputs at t_k,
    before the step from t_k (row 0: after initialisation)."""
    import ctypes

    from libcosimpy._internal import get_last_error_message, libcosimc
    from libcosimpy.CosimEnums import CosimVariableCausality, CosimVariableType
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimObserver import CosimObserver

    log_output_level(CosimLogLevel.ERROR)
    steps = system.steps if steps is None else int(steps)
    if system.format == "osp":
        execution = CosimExecution.from_osp_config_file(str(system.path.parent))
    else:
        execution = CosimExecution.from_ssp_file(str(system.path))
    observer = CosimObserver.create_time_series(steps + 1)
    execution.add_observer(observer)
    kinds = {CosimVariableType.REAL.value: (CosimVariableType.REAL, ctypes.c_double,
                                            "cosim_observer_slave_get_real_samples"),
             CosimVariableType.INTEGER.value: (CosimVariableType.INTEGER, ctypes.c_int,
                                               "cosim_observer_slave_get_integer_samples")}
    observed = []
    for u in system.units:
        index = execution.slave_index_from_instance_name(u.name)
        if index is None:
            raise ConfigError(f"libcosim did not load unit '{u.name}' from {system.path}")
        for v in execution.slave_variables(index):
            if v.causality == CosimVariableCausality.OUTPUT.value and v.type in kinds:
                kind, ctype, func = kinds[v.type]
                observer.start_time_series(index, v.reference, kind)
                observed.append((f"{u.name}.{v.name.decode()}", index, v.reference, ctype,
                                 func))
    if not execution.step(steps):
        raise ConfigError(f"libcosim failed to run {system.path}: {get_last_error_message()}")
    n = steps + 1
    cols: dict[str, np.ndarray] = {}
    ptr = observer.ptr()
    for name, index, ref, ctype, func in observed:
        fn = getattr(libcosimc(), func)
        fn.restype = ctypes.c_int64
        values, step_numbers, times = (ctype * n)(), (ctypes.c_int64 * n)(), \
            (ctypes.c_int64 * n)()
        fn.argtypes = [type(ptr), ctypes.c_int, ctypes.c_uint32, ctypes.c_int64,
                       ctypes.c_size_t, type(values), type(step_numbers), type(times)]
        got = fn(ptr, index, ref, 0, n, values, step_numbers, times)
        if got < steps or list(step_numbers[:steps]) != list(range(steps)):
            raise ConfigError(f"libcosim returned {got} samples of {name} for {steps} steps")
        cols.setdefault("t", np.array(times[:steps], dtype=float) / 1e9)
        cols[name] = np.array(values[:steps], dtype=float)
    return cols


#: the oneTBB library that ecos's ``libecosc.so`` and its ``ecos`` CLI link against
TBB_LIBRARY = "libtbb.so.12"


def tbb_library_dir() -> Path | None:
    """The folder holding :data:`TBB_LIBRARY` from the ``tbb`` wheel (PyPI, in the test
    extra; the wheel installs it into ``<prefix>/lib``), found through the installed
    distribution's files; None where that distribution is not installed or has no such
    file."""
    try:
        files = importlib.metadata.files("tbb")
    except importlib.metadata.PackageNotFoundError:
        return None
    for file in files or ():
        if file.name == TBB_LIBRARY:
            path = Path(file.locate())
            if path.is_file():
                return path.resolve().parent
    return None


def load_ecospy():
    """Import ``ecospy`` (which loads its ``libecosc.so`` on import) and return it.

    ``libecosc.so`` needs :data:`TBB_LIBRARY`, which no Python package of ecospy's
    brings: where the ``tbb`` wheel is installed (:func:`tbb_library_dir`), its copy is
    loaded first (``RTLD_GLOBAL``), so that the dependency resolves to it with no system
    package (Debian ``libtbb12``) and no ``LD_LIBRARY_PATH``. Without the wheel the
    dynamic loader searches as usual. Raises ImportError when ecospy is not installed
    and OSError when its library does not load. Every use of ecospy in auvftc goes
    through here."""
    if "ecospy" not in sys.modules and sys.platform.startswith("linux"):
        lib = tbb_library_dir()
        if lib is not None:
            ctypes.CDLL(str(lib / TBB_LIBRARY), mode=ctypes.RTLD_GLOBAL)
    import ecospy
    return ecospy


def run_ecos(system: ExportedSystem, steps: int | None = None) -> dict[str, np.ndarray]:
    """Run an exported SSP archive in ecos (``pip install ecospy tbb``; its library needs
    ``libtbb.so.12``: :func:`load_ecospy`) with the parameter set :data:`PARAMETER_SET`;
    columns as :func:`run_libcosim` (row k: the outputs at t_k, before the step from t_k;
    row 0: after initialisation), ``t`` as ecos keeps it.

    ecos's algorithm is libcosim's: parameters are applied in initialisation mode, the
    connections are propagated once per unit before fmi2ExitInitializationMode and once
    after it, and every step from t_k steps all units (in parallel) from the inputs set
    after the previous step, so every connection carries one step of delay. It keeps time
    as a sum of doubles (t_k = t_{k-1} + Ts, h = Ts exactly) where libcosim counts
    integer nanoseconds; our units tolerate both (|h - Ts| <= 1e-9 s, a step that starts
    within 1e-9 s of a fault onset counts as at the onset)."""
    if system.format != "ssp":
        raise ConfigError("ecos runs the SSP export (export with --format ssp)")
    load_ecospy()
    from ecospy import EcosLib, EcosSimulation

    EcosLib.set_log_level("warn")
    steps = system.steps if steps is None else int(steps)
    # ecos unpacks the archive into $TMPDIR/ecos_ssp_* and never removes it: give it a
    # folder of its own for the run and remove that afterwards
    scratch = Path(tempfile.mkdtemp(prefix="auvftc-ecos-"))
    saved = os.environ.get("TMPDIR")
    os.environ["TMPDIR"] = str(scratch)
    try:
        sim = EcosSimulation(step_size=float(system.scenario.Ts), ssp_path=str(system.path))
    finally:
        if saved is None:
            os.environ.pop("TMPDIR", None)
        else:
            os.environ["TMPDIR"] = saved
    try:
        if not sim.init(0.0, parameter_set=PARAMETER_SET):
            raise ConfigError(f"ecos failed to initialise {system.path}: "
                              f"{EcosLib.get_last_error()}")
        recorded = []
        for u in system.units:
            for var in u.outputs:
                kind = u.types[var]
                if kind in ("Real", "Integer"):
                    get = sim.get_real if kind == "Real" else sim.get_integer
                    recorded.append((f"{u.name}.{var}", f"{u.name}::{var}", get))
        rows: dict[str, list[float]] = {name: [] for name, _, _ in recorded}
        times = []
        for _ in range(steps):
            times.append(sim.get_time())
            for name, ident, get in recorded:
                rows[name].append(float(get(ident)))
            sim.step(1)
        sim.terminate()
    finally:
        sim.free()
        shutil.rmtree(scratch, ignore_errors=True)
    cols = {"t": np.array(times)}
    cols.update({name: np.array(values) for name, values in rows.items()})
    return cols


def ecos_command(system: ExportedSystem, ecos: str | Path = "ecos",
                 steps: int | None = None, csv: bool = False) -> list[str]:
    """The ``ecos simulate`` command line that runs ``steps`` steps of an SSP export with
    its parameters (``ecos``: the CLI, ``ecospy/binaries/ecos`` in the ecospy wheel), to
    run in :func:`ecos_environment`.

    The CLI steps while t + h <= stopTime with t a sum of doubles: a stop time of
    steps·h can lose the last step (60.0 s of 0.2 s: t_299 = 59.80000000000031, 299
    steps), so the stop time is (steps + 1/2)·h."""
    steps = system.steps if steps is None else int(steps)
    h = float(system.scenario.Ts)
    cmd = [str(ecos), "simulate", "--path", str(system.path), "--stepSize", repr(h),
           "--stopTime", repr((steps + 0.5) * h), "--parameterSet", PARAMETER_SET]
    return cmd if csv else cmd + ["--noCsv"]


def ecos_environment(base: Mapping[str, str] | None = None) -> dict[str, str]:
    """The environment to run :func:`ecos_command` in: ``base`` (default: this process's)
    with :func:`tbb_library_dir` put first on ``LD_LIBRARY_PATH``, since the ``ecos``
    executable needs :data:`TBB_LIBRARY` too and a preload in this process does not
    reach a child process (unchanged where the ``tbb`` wheel is not installed)."""
    env = dict(os.environ if base is None else base)
    lib = tbb_library_dir()
    if lib is not None:
        env["LD_LIBRARY_PATH"] = os.pathsep.join(
            [str(lib)] + [p for p in env.get("LD_LIBRARY_PATH", "").split(os.pathsep) if p])
    return env


#: how a fixed-step master keeps time: libcosim counts integer nanoseconds
#: (t_k = k·Ts[ns]/1e9, h = t_{k+1} - t_k), ecos adds doubles (t_{k+1} = t_k + Ts, h = Ts)
CLOCKS = ("libcosim", "ecos")


def clock(h: float, steps: int, kind: str = "libcosim") -> tuple[list[float], list[float]]:
    """The communication points t_0..t_{steps-1} and step sizes of ``steps`` fixed steps
    of ``h`` as the master ``kind`` (:data:`CLOCKS`) computes them."""
    if kind == "libcosim":
        step_ns = round(h * 1e9)
        points = [k * step_ns / 1e9 for k in range(steps + 1)]
        return points[:-1], [b - a for a, b in zip(points, points[1:])]
    if kind == "ecos":
        points, t = [], 0.0
        for _ in range(steps):
            points.append(t)
            t += h
        return points, [h] * steps
    raise ConfigError(f"clock must be one of {', '.join(CLOCKS)}; got {kind!r}")


def run_fixed_step(system: ExportedSystem, steps: int | None = None,
                   clock_kind: str = "libcosim") -> dict[str, np.ndarray]:
    """libcosim's fixed-step algorithm re-implemented over fmpy, as the reference that
    libcosim must reproduce exactly. Like libcosim: parameters are set in the
    instantiated state; in initialisation mode the connections are propagated (outputs
    read, inputs set) once per unit; after fmi2ExitInitializationMode every step from t_k
    feeds each input the source's output at t_k (the outputs of the previous step: one
    step of delay per connection) and then steps every unit. Our own master's ``jacobi``
    algorithm differs only in that it sets no input during initialisation. Columns as
    :func:`run_libcosim`. ``clock_kind="ecos"``: the same with ecos's time keeping
    (:func:`clock`), the reference that ecos must reproduce exactly."""
    from ..fmi.host import OK, STATUS_NAMES, FMUInstance

    steps = system.steps if steps is None else int(steps)
    h = system.scenario.Ts
    times, sizes = clock(h, steps, clock_kind)
    insts: dict[str, FMUInstance] = {}
    try:
        for u in system.units:
            insts[u.name] = FMUInstance(u.fmu, u.name)
        links = [(insts[c.src_unit], c.src_var, insts[c.dst_unit], c.dst_var)
                 for c in system.connections]

        def transfer() -> None:
            # by name: Real, or Boolean/Integer (the excitation gate's adapting flag)
            values = [src.get([var])[0] for src, var, _, _ in links]
            for (_, _, dst, var), value in zip(links, values):
                dst.set({var: value})

        for u in system.units:
            insts[u.name].set(u.parameters)
        for inst in insts.values():
            inst.slave.setupExperiment(startTime=0.0)
            inst.slave.enterInitializationMode()
        for _ in insts:
            transfer()
        for inst in insts.values():
            inst.slave.exitInitializationMode()
        recorded = []
        for inst in insts.values():
            for v in inst.model_description.modelVariables:
                if v.causality == "output" and v.type in ("Real", "Integer"):
                    recorded.append((f"{inst.slave.instanceName}.{v.name}", inst, v))
        rows: dict[str, list[float]] = {name: [] for name, _, _ in recorded}
        for k in range(steps):
            for name, inst, v in recorded:
                get = inst.slave.getReal if v.type == "Real" else inst.slave.getInteger
                rows[name].append(float(get([v.valueReference])[0]))
            transfer()
            for name, inst in insts.items():
                status = inst.do_step(sizes[k], times[k])
                if status != OK:
                    raise ConfigError(f"unit '{name}' answered {STATUS_NAMES[status]} at "
                                      f"t = {k * h:g} s: " + "; ".join(inst.messages()[-3:]))
    finally:
        for inst in insts.values():
            inst.terminate()
    cols = {"t": np.array(times)}
    cols.update({name: np.array(values) for name, values in rows.items()})
    return cols


def compare(scenario: Scenario | str | Path = "default", *,
            variant: str | None = "AFT MPC-RNN + dual EKF", case: str | None = None,
            seed: int | None = None, T: float | None = None,
            fmus: Mapping[str, Path] | None = None, fmt: str = "osp") -> dict:
    """One run four ways: our master (Gauss-Seidel, no artificial delay), our master
    with the Jacobi algorithm, the exported system in libcosim, and
    :func:`run_fixed_step` (libcosim's algorithm over fmpy). Returns the columns, the
    SPEC §8 metrics of each and the largest difference libcosim - reference."""
    from .experiment import fmu_names, initial_input, run_fmu
    from .metrics import run_metrics
    from .scenario import OBSERVER_FMUS

    scn = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
    if T is not None:
        scn = dataclasses.replace(scn, T=float(T))
    spec = select_run(scn, variant, case, None, seed)
    if fmus is None:
        from ..fmi import build
        fmus = build.ensure_built(fmu_names(scn))
    runs = {"gauss-seidel": run_fmu(dataclasses.replace(scn, algorithm="gauss-seidel"),
                                    spec, fmus),
            "jacobi": run_fmu(dataclasses.replace(scn, algorithm="jacobi"), spec, fmus)}
    with tempfile.TemporaryDirectory(prefix="auvftc_export_") as tmp:
        system = export(scn, fmt, Path(tmp) / "system", variant=spec.variant.name,
                        case=spec.case, seed=spec.seed, fmus=fmus)
        cols = run_libcosim(system)
        reference = run_fixed_step(system)
    refs = {k: v for k, v in runs["jacobi"].items() if k.startswith("ref.")}
    cols.update(refs)
    reference.update(refs)
    runs["libcosim"] = cols
    runs["reference"] = reference
    dual = OBSERVER_FMUS[spec.variant.observer] == "dual_ekf"
    metrics = {name: run_metrics(run, scn.Ts, initial_input(scn, spec), scn.onset, dual)
               for name, run in runs.items()}
    timing = ("solve_time", "step_time")
    common = sorted(k for k in set(reference) & set(cols) if not k.endswith(timing))
    diff = max(float(np.max(np.abs(reference[k] - cols[k]))) for k in common)
    return {"scenario": scn.name, "variant": spec.variant.name, "case": spec.case,
            "seed": spec.seed, "T": scn.T, "runs": runs, "metrics": metrics,
            "libcosim_vs_reference": diff, "compared_columns": len(common)}


def compare_table(result: dict) -> str:
    """A markdown table of the metrics of :func:`compare` (docs/interop.md)."""
    rows = [("mse x [m2]", "mse", "x"), ("mse y [m2]", "mse", "y"),
            ("mse psi [rad2]", "mse", "psi"), ("mse_est x [m2]", "mse_est", "x"),
            ("sse_final10 x [m]", "sse_final10", "x"), ("sse_final10 y [m]", "sse_final10", "y"),
            ("control cost total", "control_cost", "total")]
    if result["metrics"]["jacobi"]["gamma_error"] is not None:
        rows += [(f"gamma_error {i}", "gamma_error", str(i)) for i in (1, 2, 3)]
    m = result["metrics"]
    lines = ["| metric | our master (Gauss-Seidel) | our master (Jacobi) | libcosim "
             "(fixed step) | libcosim / Gauss-Seidel |", "|---|---|---|---|---|"]
    for label, key, sub in rows:
        g, j, c = (m[a][key][sub] for a in ("gauss-seidel", "jacobi", "libcosim"))
        ratio = f"{c / g:.3g}" if g else "-"
        lines.append(f"| {label} | {g:.4g} | {j:.4g} | {c:.4g} | {ratio} |")
    return "\n".join(lines)
