"""A thin host for one FMU instance over fmpy's FMI 2.0 API (used by tests and the master).

Wraps :class:`fmpy.fmi2.FMU2Slave`: variables by name, a logger that keeps every message
the FMU sends (status, category, text), and FMI statuses returned instead of raised, so
a caller can tell fmi2OK from fmi2Discard or fmi2Error.
"""

from __future__ import annotations

import itertools
import os
import shutil
import tempfile
from ctypes import byref
from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Mapping

from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2Boolean, fmi2CallbackAllocateMemoryTYPE,
                       fmi2CallbackFreeMemoryTYPE, fmi2Integer, fmi2Real, fmi2ValueReference,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE)

try:  # fmpy >= 0.3.x exposes calloc/free at the package level
    from fmpy import calloc, free
except ImportError:  # pragma: no cover
    from fmpy.fmi1 import calloc, free

OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4
STATUS_NAMES = ("ok", "warning", "discard", "error", "fatal", "pending")


@dataclass(frozen=True)
class LogRecord:
    """One message from the FMU: FMI status, category and text."""

    status: int
    category: str
    message: str


#: FMU file (resolved path) -> folder it is already extracted in: instances of these FMUs
#: reuse the folder instead of extracting their own (:func:`register_extracted`)
_EXTRACTED: dict[str, str] = {}
#: (path, mtime, size) -> model description, read once per FMU file
_DESCRIPTIONS: dict[tuple, object] = {}


def register_extracted(fmu: str | Path, folder: str | Path) -> None:
    """Declare that ``fmu`` is extracted in ``folder`` (which the caller keeps and
    removes): every later :class:`FMUInstance` of that file loads from there (a
    per-process FMU cache, :mod:`auvftc.experiments.fmustore`)."""
    _EXTRACTED[str(Path(fmu).resolve())] = str(folder)


def unregister_extracted(fmu: str | Path) -> None:
    _EXTRACTED.pop(str(Path(fmu).resolve()), None)


def cached_model_description(fmu: str | Path):
    """fmpy's ``read_model_description``, read once per FMU file (keyed by path,
    modification time and size; treat the result as read-only)."""
    path = Path(fmu)
    st = path.stat()
    key = (str(path.resolve()), st.st_mtime_ns, st.st_size)
    md = _DESCRIPTIONS.get(key)
    if md is None:
        if len(_DESCRIPTIONS) > 256:
            _DESCRIPTIONS.clear()
        md = _DESCRIPTIONS[key] = read_model_description(str(path))
    return md


#: componentEnvironment -> the log of that instance. fmpy's logger proxy (which formats
#: the message's printf arguments) keeps one logger for the whole process, the one last
#: registered, so every instance registers the same dispatching logger and is told
#: apart by its componentEnvironment: each message lands in its own instance's log.
_LOGS: dict[int, list] = {}
_LOG_IDS = itertools.count(1)


def _dispatch_log(env, _name, status, category, message):
    log = _LOGS.get(env or 0)
    if log is not None:
        log.append(LogRecord(int(status), (category or b"").decode(errors="replace"),
                             (message or b"").decode(errors="replace")))


_DISPATCH_LOGGER = fmi2CallbackLoggerTYPE(_dispatch_log)


class FMUInstance:
    """One instance of an FMU: ``set``/``get`` by name, ``do_step`` returns the status."""

    def __init__(self, fmu: str | Path, instance_name: str = "instance",
                 unzip_dir: str | Path | None = None, logging_on: bool = True) -> None:
        self.path = Path(fmu)
        self.model_description = cached_model_description(self.path)
        if unzip_dir is None:
            unzip_dir = _EXTRACTED.get(str(self.path.resolve()))
            if unzip_dir is not None and not os.path.isdir(unzip_dir):
                unzip_dir = None
            self._own_dir = unzip_dir is None
        else:
            self._own_dir = False
        self.unzip_dir = str(unzip_dir) if unzip_dir else extract(
            str(self.path), tempfile.mkdtemp(prefix=f"auvftc_{self.path.stem}_"))
        self.variables = {v.name: v for v in self.model_description.modelVariables}
        self.log: list[LogRecord] = []
        self._log_id = next(_LOG_IDS)
        _LOGS[self._log_id] = self.log
        self._callbacks = self._make_callbacks()
        md = self.model_description
        try:
            self.slave = FMU2Slave(guid=md.guid, unzipDirectory=self.unzip_dir,
                                   modelIdentifier=md.coSimulation.modelIdentifier,
                                   instanceName=instance_name)
            self.slave.instantiate(callbacks=self._callbacks, loggingOn=logging_on)
        except BaseException:
            _LOGS.pop(self._log_id, None)
            raise
        self.time = 0.0
        #: value-reference arrays and value buffers of the fast paths, per reference list
        self._arrays: dict[tuple, tuple] = {}

    def _make_callbacks(self):
        callbacks = fmi2CallbackFunctions()
        callbacks.logger = _DISPATCH_LOGGER
        callbacks.componentEnvironment = self._log_id
        callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        try:
            from fmpy.logging import addLoggerProxy
            addLoggerProxy(byref(callbacks))
        except Exception:  # pragma: no cover - optional fmpy feature
            pass
        return callbacks

    # ---- life cycle --------------------------------------------------------------
    def initialize(self, parameters: Mapping[str, object] | None = None,
                   start_time: float = 0.0) -> int:
        """setupExperiment, parameters, enter/exit initialisation; returns the worst
        status (the FMU has logged why)."""
        status = OK
        try:
            self.slave.setupExperiment(startTime=start_time)
            self.slave.enterInitializationMode()
            status = self.set(parameters or {})
            self.slave.exitInitializationMode()
        except FMICallException as exc:           # e.g. invalid parameters: fmi2Error
            status = max(status, exc.status)
        self.time = start_time
        return status

    def do_step(self, h: float, t: float | None = None) -> int:
        """fmi2DoStep from t (default: the current time) over h; returns the status."""
        t = self.time if t is None else t
        try:
            self.slave.doStep(currentCommunicationPoint=t, communicationStepSize=h)
        except FMICallException as exc:
            return exc.status
        self.time = t + h
        return OK

    def reset(self) -> int:
        try:
            self.slave.reset()
        except FMICallException as exc:
            return exc.status
        self.time = 0.0
        return OK

    def terminate(self) -> None:
        try:
            self.slave.terminate()
        finally:
            self.slave.freeInstance()
            _LOGS.pop(self._log_id, None)
            if self._own_dir:
                shutil.rmtree(self.unzip_dir, ignore_errors=True)

    # ---- variables ---------------------------------------------------------------
    def vr(self, name: str) -> int:
        try:
            return self.variables[name].valueReference
        except KeyError:
            raise KeyError(f"{self.path.name} has no variable '{name}'") from None

    def set(self, values: Mapping[str, object]) -> int:
        """Set variables by name (type from the model description); returns the status."""
        worst = OK
        for name, value in values.items():
            var = self.variables.get(name)
            if var is None:
                raise KeyError(f"{self.path.name} has no variable '{name}'")
            try:
                if var.type == "Real":
                    self.slave.setReal([var.valueReference], [float(value)])
                elif var.type == "Integer":
                    self.slave.setInteger([var.valueReference], [int(value)])
                elif var.type == "Boolean":
                    self.slave.setBoolean([var.valueReference], [bool(value)])
                else:
                    self.slave.setString([var.valueReference], [str(value)])
            except FMICallException as exc:
                worst = max(worst, exc.status)
        return worst

    def get(self, names: Iterable[str]) -> list:
        """Values of the named variables, in order."""
        out = []
        for name in names:
            var = self.variables[name]
            ref = [var.valueReference]
            if var.type == "Real":
                out.append(self.slave.getReal(ref)[0])
            elif var.type == "Integer":
                out.append(self.slave.getInteger(ref)[0])
            elif var.type == "Boolean":
                out.append(self.slave.getBoolean(ref)[0])
            else:
                out.append(self.slave.getString(ref)[0].decode())
        return out

    def _buffers(self, kind: str, refs: list[int]) -> tuple:
        """The ctypes value-reference array and value buffer of ``refs`` for the fmi2
        function ``kind`` ("Real", "Integer", "Boolean"), made once: fmpy's getReal and
        friends build both on every call, a third of a call's cost for a C FMU."""
        key = (kind, tuple(refs))
        arrays = self._arrays.get(key)
        if arrays is None:
            n = len(refs)
            ctype = {"Real": fmi2Real, "Integer": fmi2Integer, "Boolean": fmi2Boolean}[kind]
            arrays = ((fmi2ValueReference * n)(*refs), n, (ctype * n)())
            self._arrays[key] = arrays
        return arrays

    def get_reals(self, refs: list[int]) -> list[float]:
        """Fast path: getReal by value references (raises FMICallException as fmpy's)."""
        vr, n, buf = self._buffers("Real", refs)
        self.slave.fmi2GetReal(self.slave.component, vr, n, buf)
        return list(buf)

    def set_reals(self, refs: list[int], values: list[float]) -> None:
        """Fast path: setReal by value references."""
        vr, n, buf = self._buffers("Real", refs)
        buf[:] = values
        self.slave.fmi2SetReal(self.slave.component, vr, n, buf)

    def get_integers(self, refs: list[int]) -> list[int]:
        """Fast path: getInteger by value references."""
        vr, n, buf = self._buffers("Integer", refs)
        self.slave.fmi2GetInteger(self.slave.component, vr, n, buf)
        return list(buf)

    def get_booleans(self, refs: list[int]) -> list[bool]:
        """Fast path: getBoolean by value references."""
        vr, n, buf = self._buffers("Boolean", refs)
        self.slave.fmi2GetBoolean(self.slave.component, vr, n, buf)
        return [v != 0 for v in buf]

    def set_integers(self, refs: list[int], values: list[int]) -> None:
        """Fast path: setInteger by value references."""
        vr, n, buf = self._buffers("Integer", refs)
        buf[:] = [int(v) for v in values]
        self.slave.fmi2SetInteger(self.slave.component, vr, n, buf)

    def set_booleans(self, refs: list[int], values: list[bool]) -> None:
        """Fast path: setBoolean by value references."""
        vr, n, buf = self._buffers("Boolean", refs)
        buf[:] = [1 if v else 0 for v in values]
        self.slave.fmi2SetBoolean(self.slave.component, vr, n, buf)

    def messages(self, min_status: int = ERROR) -> list[str]:
        """Texts of the logged messages with at least the given status."""
        return [r.message for r in self.log if r.status >= min_status]
