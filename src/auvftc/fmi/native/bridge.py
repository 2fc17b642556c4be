"""The Python side of auvftc's FMI 2.0 binary (``fmi2_python.c``): one :class:`Instance`
per fmi2Instantiate, with the FMI 2.0 co-simulation state machine, logging that reaches
the right instance, and the FMU's own ``auvftc`` loaded under a private name.

The C library runs this file with ``runpy.run_path`` (it is not imported as part of the
package: it only uses the standard library until the FMU's package is loaded) and calls
:func:`instantiate`; every other FMI call is a method of the returned instance taking raw
addresses (C arrays) as integers, read and written with ctypes, and returning an
fmi2Status. Nothing here raises into C: every failure is logged and answered with a
status (fmi2Fatal only for a broken instance).

**One package per FMU content.** ``resources/auvftc-python.txt`` (written by
``auvftc build``) names the package's private module name, ``auvftc_<hash>`` with the
hash of the bundled package. The FMU's ``resources/auvftc`` is imported under that name
(its modules import each other relatively), and the slave script's ``auvftc`` imports are
redirected to it. So any number of our FMUs, of the same or different builds, live in one
process beside a host's own ``auvftc``; and FMUs with the same content share the modules,
whose search path is moved to a live copy when the FMU that first loaded them has been
deleted (fmpy deletes each FMU's temporary folder when it is done).
"""

from __future__ import annotations

import ast
import ctypes
import importlib.util
import math
import os
import site
import sys
import traceback

OK, WARNING, DISCARD, ERROR, FATAL, PENDING = range(6)
STATUS_NAMES = ("fmi2OK", "fmi2Warning", "fmi2Discard", "fmi2Error", "fmi2Fatal",
                "fmi2Pending")
CATEGORY = {WARNING: "logStatusWarning", DISCARD: "logStatusDiscard",
            ERROR: "logStatusError", FATAL: "logStatusFatal"}
CONFIG_FILE = "auvftc-python.txt"
NEEDED = ("numpy", "scipy", "osqp")

# FMI 2.0 co-simulation states (the standard's figure 7)
INSTANTIATED, INITIALIZATION, STEP_COMPLETE, TERMINATED, ERROR_STATE, FATAL_STATE = (
    "instantiated", "initializationMode", "stepComplete", "terminated", "error", "fatal")
#: the states in which each FMI function may be called (FMI 2.0, section 4.2.4)
ALLOWED = {
    "setup_experiment": {INSTANTIATED},
    "enter_initialization_mode": {INSTANTIATED},
    "exit_initialization_mode": {INITIALIZATION},
    "do_step": {STEP_COMPLETE},
    "terminate": {STEP_COMPLETE, ERROR_STATE},
    "get": {INITIALIZATION, STEP_COMPLETE, TERMINATED, ERROR_STATE},
    "set": {INSTANTIATED, INITIALIZATION, STEP_COMPLETE},
    "state": {INSTANTIATED, INITIALIZATION, STEP_COMPLETE, TERMINATED, ERROR_STATE},
    "get_status": {STEP_COMPLETE, TERMINATED, ERROR_STATE},
}
LOG_FN = ctypes.CFUNCTYPE(None, ctypes.c_void_p, ctypes.c_int, ctypes.c_char_p,
                          ctypes.c_char_p)


def _state_registry() -> dict:
    """fmi2FMUstate handle -> state object, one table for the whole process (this file
    runs anew per instance), so a state handed to the wrong instance is recognised and
    refused with a reason instead of being mistaken for one of its own."""
    holder = sys.modules.get("_auvftc_fmu_states")
    if holder is None:
        import types
        holder = sys.modules.setdefault("_auvftc_fmu_states", types.ModuleType(
            "_auvftc_fmu_states", "FMU states of auvftc FMUs in this process"))
        holder.table = {}
        holder.next = 1
    return holder


def read_config(resources: str) -> dict[str, list[str]]:
    """``key=value`` lines of ``resources/auvftc-python.txt`` (a key may repeat)."""
    out: dict[str, list[str]] = {}
    try:
        with open(os.path.join(resources, CONFIG_FILE), encoding="utf-8") as fh:
            for line in fh:
                key, sep, value = line.rstrip("\r\n").partition("=")
                if sep:
                    out.setdefault(key, []).append(value)
    except OSError:
        pass
    return out


def add_site_dirs(config: dict[str, list[str]]) -> None:
    """The Python environment the FMU was built with (a venv's site-packages is not seen
    by an embedded interpreter), after AUVFTC_PYTHONPATH, after the host's own paths."""
    extra = [p for p in os.environ.get("AUVFTC_PYTHONPATH", "").split(os.pathsep) if p]
    for path in extra + config.get("site", []):
        if path and os.path.isdir(path) and path not in sys.path:
            site.addsitedir(path)


def missing_packages() -> list[str]:
    return [name for name in NEEDED if importlib.util.find_spec(name) is None]


def load_package(alias: str, package_dir: str):
    """The FMU's ``auvftc`` as module ``alias``; reuses a loaded one with that name (the
    same content). Every live copy's folder is on the search paths of the package and its
    subpackages, and deleted ones are dropped, so a module first imported lazily after
    the copy that loaded the package has gone is found in another copy."""
    loaded = sys.modules.get(alias)
    if loaded is not None:
        _add_search_root(alias, package_dir)
        return loaded
    spec = importlib.util.spec_from_file_location(
        alias, os.path.join(package_dir, "__init__.py"),
        submodule_search_locations=[package_dir])
    module = importlib.util.module_from_spec(spec)
    sys.modules[alias] = module
    try:
        spec.loader.exec_module(module)
    except BaseException:
        del sys.modules[alias]
        raise
    return module


def _add_search_root(alias: str, package_dir: str) -> None:
    """``package_dir`` (a copy of the package) on the ``__path__`` of ``alias`` and of
    each of its loaded subpackages; folders that no longer exist are removed."""
    for name, mod in list(sys.modules.items()):
        if not (name == alias or name.startswith(alias + ".")):
            continue
        paths = getattr(mod, "__path__", None)
        if paths is None:
            continue
        sub = os.path.join(package_dir, *name.split(".")[1:])
        live = [p for p in paths if os.path.isdir(p)]
        if sub not in live and os.path.isdir(sub):
            live.append(sub)
        paths[:] = live


class _Redirect(ast.NodeTransformer):
    """``import auvftc...`` / ``from auvftc... import`` -> the private package name."""

    def __init__(self, alias: str) -> None:
        self.alias = alias

    def _name(self, name: str | None) -> str | None:
        if name == "auvftc" or (name or "").startswith("auvftc."):
            return self.alias + name[len("auvftc"):]
        return name

    def visit_ImportFrom(self, node):
        if node.level == 0:
            node.module = self._name(node.module)
        return node

    def visit_Import(self, node):
        for a in node.names:
            if a.name == "auvftc" or a.name.startswith("auvftc."):
                a.asname = a.asname or "auvftc"   # keeps the name the script uses
                a.name = self._name(a.name)
        return node


def load_slave_module(alias: str, resources: str):
    """The slave script (``resources/<module>.py``) with its auvftc imports redirected;
    loaded once per process for each script content."""
    import hashlib
    with open(os.path.join(resources, "slavemodule.txt"), encoding="utf-8") as fh:
        module_name = fh.readline().strip()
    path = os.path.join(resources, module_name + ".py")
    with open(path, encoding="utf-8") as fh:
        source = fh.read()
    digest = hashlib.sha256(source.encode()).hexdigest()[:12]
    full = f"{alias}._fmus.{module_name}_{digest}"
    if full in sys.modules:
        return sys.modules[full]
    tree = ast.fix_missing_locations(_Redirect(alias).visit(ast.parse(source, filename=path)))
    spec = importlib.util.spec_from_loader(full, loader=None, origin=path)
    module = importlib.util.module_from_spec(spec)
    module.__file__ = path
    exec(compile(tree, path, "exec"), module.__dict__)      # our own slave script
    sys.modules[full] = module
    return module


def slave_class(module, base):
    """The one class of the script that derives from pythonfmu's Fmi2Slave."""
    found = [v for v in vars(module).values() if isinstance(v, type) and
             issubclass(v, base) and v.__module__ == module.__name__]
    if len(found) != 1:
        raise ImportError(f"{module.__file__} must define exactly one Fmi2Slave class, "
                          f"found {len(found)}")
    return found[0]


class Instance:
    """One FMU instance: the FMI 2.0 functions over a pythonfmu slave object."""

    def __init__(self, component: int, log_addr: int, name: str, guid: str,
                 resources: str, visible: int, logging_on: int) -> None:
        self._component = ctypes.c_void_p(component)
        self._log_fn = LOG_FN(log_addr)
        self.name, self.guid, self.resources = name, guid, resources
        self.visible, self.logging_on = bool(visible), bool(logging_on)
        self.categories: set[str] | None = None           # None: every category
        self.state = FATAL_STATE
        self.slave = None
        self._strings: list = []                           # keeps fmi2GetString results
        self._registry = _state_registry()                 # fmi2FMUstate handles
        self._own_states: set[int] = set()
        self._last_status = OK
        self._stop_time: float | None = None
        try:
            self._start()
        except Exception as exc:                            # says why, then alive() = 0
            self.log(ERROR, f"fmi2Instantiate failed: {exc}\n{traceback.format_exc()}"
                     if not isinstance(exc, _StartError) else f"fmi2Instantiate failed: {exc}")

    # ---- start-up ---------------------------------------------------------------------
    def _start(self) -> None:
        config = read_config(self.resources)
        add_site_dirs(config)
        missing = missing_packages()
        if missing:
            raise _StartError(
                f"the Python at '{sys.prefix}' (Python {sys.version.split()[0]}) cannot "
                f"import {', '.join(missing)}: install them there (pip install "
                f"{' '.join(missing)}), or set AUVFTC_PYTHONPATH to a site-packages that "
                "has them")
        alias = (config.get("package") or ["auvftc"])[0]
        self.package = load_package(alias, os.path.join(self.resources, "auvftc"))
        try:
            import pythonfmu
        except ImportError:                                 # the copy inside the FMU
            sys.path.append(self.resources)
            import pythonfmu
        self.module = load_slave_module(alias, self.resources)
        self.cls = slave_class(self.module, pythonfmu.Fmi2Slave)
        self._new_slave()

    def _new_slave(self) -> None:
        self.slave = self.cls(instance_name=self.name, resources=self.resources,
                              visible=self.visible)
        self.vars = dict(self.slave.vars)
        self._apply_declared_starts()
        self.state = INSTANTIATED
        self._flush()

    def _apply_declared_starts(self) -> None:
        """Start values of this FMU's modelDescription.xml that differ from the slave
        script's defaults are applied: an FMU starts from the values it declares, so a
        tool that edits the start values of a copy (the SSP export does, for hosts that
        cannot apply parameter sets) gets what it wrote."""
        for vr, value in _declared_starts(self.resources).items():
            var = self.vars.get(vr)
            if var is None or getattr(var.causality, "name", "") not in ("parameter", "input"):
                continue
            kind = type(var).__name__
            current = getattr(self.slave, f"get_{kind.lower()}")([vr])[0]
            wanted = _parse_start(kind, value)
            if wanted is not None and wanted != current:
                getattr(self.slave, f"set_{kind.lower()}")([vr], [wanted])

    def alive(self) -> int:
        return int(self.slave is not None)

    # ---- logging ------------------------------------------------------------------------
    def log(self, status: int, message: str, category: str | None = None) -> None:
        """To the host's logger of this instance: warnings and worse always (the
        Reference-FMUs' rule), OK-level detail only with debug logging on."""
        category = category or CATEGORY.get(status, "logAll")
        if status == OK and not self.logging_on:
            return
        if status == OK and self.categories is not None and category not in self.categories:
            return
        self._log_fn(self._component, int(status), category.encode(),
                     message.encode("utf-8", "replace"))

    def _flush(self) -> None:
        """Messages the slave queued (``Fmi2Slave.log``) go out through :meth:`log`."""
        queue = getattr(self.slave, "log_queue", None)
        while queue:
            msg = queue.pop(0)
            self.log(int(msg.status), str(msg.msg), msg.category)

    def _refuse(self, function: str, kind: str) -> int:
        self.log(ERROR, f"{function} may not be called in state '{self.state}' (FMI 2.0 "
                 f"allows it in: {', '.join(sorted(ALLOWED[kind]))})")
        return ERROR

    def _guarded(self, function: str, kind: str, body) -> int:
        if self.state not in ALLOWED[kind]:
            return self._refuse(function, kind)
        try:
            status = body()
        except Exception as exc:
            self.log(ERROR, f"{function} failed: {exc!r}\n{traceback.format_exc()}")
            status = ERROR
        self._flush()
        return status

    # ---- life cycle ---------------------------------------------------------------------
    def set_debug_logging(self, on: int, n: int, addr: int) -> int:
        if self.state == FATAL_STATE:
            return ERROR
        self.logging_on = bool(on)
        names = (ctypes.c_char_p * n).from_address(addr) if n and addr else []
        wanted = {s.decode() for s in names if s}
        unknown = wanted - set(getattr(self.cls, "log_categories", {}))
        if unknown:
            self.log(ERROR, f"fmi2SetDebugLogging: unknown categories {sorted(unknown)}; "
                     f"this FMU has {sorted(getattr(self.cls, 'log_categories', {}))}")
            return ERROR
        self.categories = wanted or None
        return OK

    def setup_experiment(self, tol_defined, tol, start, stop_defined, stop) -> int:
        def body():
            if not math.isfinite(start) or (stop_defined and not stop >= start):
                self.log(ERROR, f"fmi2SetupExperiment: startTime {start} and stopTime "
                         f"{stop} must be finite with stopTime >= startTime")
                return ERROR
            self._stop_time = stop if stop_defined else None
            self.slave.setup_experiment(start, self._stop_time, tol if tol_defined else None)
            return OK
        return self._guarded("fmi2SetupExperiment", "setup_experiment", body)

    def enter_initialization_mode(self) -> int:
        def body():
            self.slave.enter_initialization_mode()
            self.state = INITIALIZATION
            return OK
        return self._guarded("fmi2EnterInitializationMode", "enter_initialization_mode", body)

    def exit_initialization_mode(self) -> int:
        def body():
            self.slave.exit_initialization_mode()
            self.state = STEP_COMPLETE
            if getattr(self.slave, "_config_error", None):
                return ERROR                       # logged by the slave, naming the variable
            return OK
        return self._guarded("fmi2ExitInitializationMode", "exit_initialization_mode", body)

    def do_step(self, t: float, h: float, _no_set_prior: int) -> int:
        """fmi2DoStep. A refused step (the slave's ``do_step`` returns False, having
        logged why) is fmi2Error: the FMI 2.0 answer to "the simulation cannot go on",
        on which a master stops (fmpy's simulate_fmu raises) or rolls back with
        fmi2SetFMUstate, where an fmi2Discard would be retried for ever by a master that
        cannot shorten the step (fmpy). The instance stays in stepComplete: a host that
        removes the cause may step on."""
        def body():
            ok = self.slave.do_step(t, h)
            status = OK if ok else ERROR
            if not ok and not self._refusal_logged():
                self.log(status, f"fmi2DoStep from t = {t} over {h} s was refused")
            self._last_status = status
            return status
        return self._guarded("fmi2DoStep", "do_step", body)

    def _refusal_logged(self) -> bool:
        queue = getattr(self.slave, "log_queue", None) or []
        return any(int(m.status) >= DISCARD for m in queue)

    def terminate(self) -> int:
        def body():
            self.slave.terminate()
            self.state = TERMINATED
            return OK
        return self._guarded("fmi2Terminate", "terminate", body)

    def reset(self) -> int:
        if self.state == FATAL_STATE:
            return self._refuse("fmi2Reset", "state")
        try:
            self._new_slave()
            self._last_status = OK
        except Exception as exc:
            self.log(FATAL, f"fmi2Reset failed: {exc!r}")
            self.state = FATAL_STATE
            return FATAL
        return OK

    def free_instance(self) -> int:
        for handle in self._own_states:            # states die with their instance
            self._registry.table.pop(handle, None)
        self._own_states.clear()
        self.slave = None
        return OK

    def unsupported(self, function: str) -> int:
        self.log(ERROR, f"{function} is not supported by this FMU (see its "
                 "modelDescription.xml capability flags)")
        return ERROR

    # ---- variables ----------------------------------------------------------------------
    def _refs(self, vr_addr: int, n: int) -> list[int]:
        return list((ctypes.c_uint * n).from_address(vr_addr)) if n else []

    def _check_refs(self, function: str, refs: list[int], kind: str) -> bool:
        bad = [r for r in refs if r not in self.vars or type(self.vars[r]).__name__ != kind]
        if bad:
            self.log(ERROR, f"{function}: no {kind} variable with value reference(s) {bad}")
        return not bad

    def _get(self, function, kind, ctype, method, convert, vr_addr, n, value_addr) -> int:
        def body():
            refs = self._refs(vr_addr, n)
            if not self._check_refs(function, refs, kind):
                return ERROR
            values = getattr(self.slave, method)(refs)
            out = (ctype * n).from_address(value_addr) if n else []
            for i, v in enumerate(values):
                out[i] = convert(v)
            return OK
        return self._guarded(function, "get", body)

    def get_real(self, vr, n, value) -> int:
        return self._get("fmi2GetReal", "Real", ctypes.c_double, "get_real", float,
                         vr, n, value)

    def get_integer(self, vr, n, value) -> int:
        return self._get("fmi2GetInteger", "Integer", ctypes.c_int, "get_integer", int,
                         vr, n, value)

    def get_boolean(self, vr, n, value) -> int:
        return self._get("fmi2GetBoolean", "Boolean", ctypes.c_int, "get_boolean",
                         lambda v: int(bool(v)), vr, n, value)

    def get_string(self, vr, n, value) -> int:
        def convert(v):
            buf = ctypes.create_string_buffer(str(v).encode("utf-8"))
            self._strings.append(buf)           # valid until the next fmi2GetString
            return ctypes.addressof(buf)
        self._strings = []
        return self._get("fmi2GetString", "String", ctypes.c_void_p, "get_string",
                         convert, vr, n, value)

    def _settable(self, function: str, refs: list[int]) -> bool:
        """After initialisation only inputs and tunable parameters may be set."""
        if self.state != STEP_COMPLETE:
            return True
        fixed = [self.vars[r].name for r in refs
                 if getattr(self.vars[r].causality, "name", "") != "input" and
                 getattr(self.vars[r].variability, "name", "") != "tunable"]
        if fixed:
            self.log(ERROR, f"{function}: {', '.join(fixed)} cannot be changed after "
                     "initialisation (fixed parameters; only inputs and tunable "
                     "parameters can); reset the instance to change them")
        return not fixed

    def _set(self, function, kind, ctype, method, convert, vr_addr, n, value_addr) -> int:
        def body():
            refs = self._refs(vr_addr, n)
            if not self._check_refs(function, refs, kind) or not self._settable(function, refs):
                return ERROR
            raw = (ctype * n).from_address(value_addr) if n else []
            before = dict(getattr(self.slave, "_bad_inputs", {}) or {})
            getattr(self.slave, method)(refs, [convert(v) for v in raw])
            after = getattr(self.slave, "_bad_inputs", {}) or {}
            return ERROR if set(after) - set(before) else OK
        return self._guarded(function, "set", body)

    def set_real(self, vr, n, value) -> int:
        return self._set("fmi2SetReal", "Real", ctypes.c_double, "set_real", float,
                         vr, n, value)

    def set_integer(self, vr, n, value) -> int:
        return self._set("fmi2SetInteger", "Integer", ctypes.c_int, "set_integer", int,
                         vr, n, value)

    def set_boolean(self, vr, n, value) -> int:
        return self._set("fmi2SetBoolean", "Boolean", ctypes.c_int, "set_boolean", bool,
                         vr, n, value)

    def set_string(self, vr, n, value) -> int:
        return self._set("fmi2SetString", "String", ctypes.c_char_p, "set_string",
                         lambda b: (b or b"").decode("utf-8", "replace"), vr, n, value)

    # ---- FMU state ----------------------------------------------------------------------
    def _handle(self, function: str, state: int):
        obj = self._registry.table.get(int(state or 0))
        if obj is None:
            self.log(ERROR, f"{function}: {int(state or 0):#x} is not an FMU state (never "
                     "returned by fmi2GetFMUstate/fmi2DeSerializeFMUstate, or freed)")
        return obj

    def _store(self, obj, state_addr: int) -> None:
        handle = self._registry.next
        self._registry.next += 1
        self._registry.table[handle] = obj
        self._own_states.add(handle)
        ctypes.c_void_p.from_address(state_addr).value = handle

    def get_fmu_state(self, state_addr: int) -> int:
        def body():
            old = ctypes.c_void_p.from_address(state_addr).value
            obj = self.slave._get_fmu_state()
            if old and old in self._own_states:    # fmi2GetFMUstate may overwrite a state
                self._registry.table[old] = obj
            else:
                self._store(obj, state_addr)
            return ERROR if getattr(obj, "error", None) else OK
        return self._guarded("fmi2GetFMUstate", "state", body)

    def set_fmu_state(self, state: int) -> int:
        def body():
            obj = self._handle("fmi2SetFMUstate", state)
            if obj is None:
                return ERROR
            self.slave._set_fmu_state(obj)
            return ERROR if getattr(self.slave, "_state_error", None) else OK
        return self._guarded("fmi2SetFMUstate", "state", body)

    def free_fmu_state(self, state_addr: int) -> int:
        ptr = ctypes.c_void_p.from_address(state_addr)
        handle = int(ptr.value or 0)
        self._registry.table.pop(handle, None)
        self._own_states.discard(handle)
        ptr.value = None
        return OK

    def serialized_fmu_state_size(self, state: int, size_addr: int) -> int:
        def body():
            obj = self._handle("fmi2SerializedFMUstateSize", state)
            if obj is None:
                return ERROR
            ctypes.c_size_t.from_address(size_addr).value = len(self.cls._fmu_state_to_bytes(obj))
            return OK
        return self._guarded("fmi2SerializedFMUstateSize", "state", body)

    def serialize_fmu_state(self, state: int, buf_addr: int, size: int) -> int:
        def body():
            obj = self._handle("fmi2SerializeFMUstate", state)
            if obj is None:
                return ERROR
            data = self.cls._fmu_state_to_bytes(obj)
            if len(data) > size:
                self.log(ERROR, f"fmi2SerializeFMUstate: the buffer has {size} bytes, the "
                         f"state needs {len(data)} (ask fmi2SerializedFMUstateSize)")
                return ERROR
            ctypes.memmove(buf_addr, data, len(data))
            return OK
        return self._guarded("fmi2SerializeFMUstate", "state", body)

    def deserialize_fmu_state(self, buf_addr: int, size: int, state_addr: int) -> int:
        def body():
            obj = self.cls._fmu_state_from_bytes(ctypes.string_at(buf_addr, size))
            self._store(obj, state_addr)
            if getattr(obj, "error", None):
                self.log(ERROR, f"fmi2DeSerializeFMUstate: {obj.error}")
                return ERROR
            return OK
        return self._guarded("fmi2DeSerializeFMUstate", "state", body)

    def get_status(self, kind: int, value_addr: int, type_code: int) -> int:
        def body():
            if kind == 2 and type_code == 1:                      # fmi2LastSuccessfulTime
                ctypes.c_double.from_address(value_addr).value = float(
                    getattr(self.slave, "time", 0.0))
                return OK
            if kind == 0 and type_code == 0:                      # fmi2DoStepStatus
                ctypes.c_int.from_address(value_addr).value = self._last_status
                return OK
            if kind == 3 and type_code == 3:                      # fmi2Terminated
                # never: a step the unit cannot take is an fmi2Error (see do_step)
                ctypes.c_int.from_address(value_addr).value = 0
                return OK
            self.log(DISCARD, f"fmi2Get*Status: status kind {kind} is not available "
                     "(this FMU never returns fmi2Pending)")
            return DISCARD
        return self._guarded("fmi2GetStatus", "get_status", body)


class _StartError(Exception):
    """A start-up failure whose message says what to do (no traceback needed)."""


def instantiate(component: int, log_addr: int, name: str, guid: str, resources: str,
                visible: int, logging_on: int) -> Instance:
    """fmi2Instantiate: an :class:`Instance`; ``alive()`` is 0 when it could not start
    (the reason has been logged through the host's logger)."""
    inst = Instance(component, log_addr, name, guid, resources, visible, logging_on)
    if inst.slave is not None:
        expected = _declared_guid(resources)
        if expected and guid and guid != expected:
            inst.log(ERROR, f"fmi2Instantiate: GUID {guid!r} does not match this FMU's "
                     f"{expected!r} (the modelDescription.xml belongs to another build)")
            inst.slave = None
    return inst


def _declared_starts(resources: str) -> dict[int, str]:
    """value reference -> the ``start`` attribute text, from modelDescription.xml."""
    import xml.etree.ElementTree as ET
    path = os.path.join(os.path.dirname(resources.rstrip("/")), "modelDescription.xml")
    try:
        root = ET.parse(path).getroot()
    except (OSError, ET.ParseError):
        return {}
    out = {}
    for sv in root.iter("ScalarVariable"):
        for child in sv:
            if child.get("start") is not None:
                out[int(sv.get("valueReference"))] = child.get("start")
    return out


def _parse_start(kind: str, text: str):
    """A start attribute as the slave's value type (None if it cannot be read)."""
    try:
        if kind == "Real":
            return float(text)
        if kind == "Integer":
            return int(text)
        if kind == "Boolean":
            return text.strip().lower() in ("true", "1")
        return text
    except ValueError:
        return None


def _declared_guid(resources: str) -> str | None:
    """The GUID of the FMU's modelDescription.xml (beside resources/)."""
    path = os.path.join(os.path.dirname(resources.rstrip("/")), "modelDescription.xml")
    try:
        import xml.etree.ElementTree as ET
        return ET.parse(path).getroot().get("guid")
    except (OSError, ET.ParseError):
        return None
