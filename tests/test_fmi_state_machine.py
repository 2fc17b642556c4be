"""The FMI 2.0 state machine and error reporting of every FMU, as a host sees them through
fmpy's FMI API (SPEC §10): calls the standard forbids in the current state
return fmi2Error with a message; every non-OK status comes with a message through the
logger of the instance that produced it, in the category of its status, whether or not
logging is on; debug detail only when it is."""

from __future__ import annotations


import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2Terminated)

from auvftc.fmi.build import fmu_scripts
from auvftc.fmi.host import DISCARD, ERROR, OK

try:
    from fmpy import calloc, free
except ImportError:  # older fmpy
    from fmpy.fmi1 import calloc, free

NAMES = [s.stem for s in fmu_scripts()]
CATEGORY = {1: "logStatusWarning", 2: "logStatusDiscard", 3: "logStatusError",
            4: "logStatusFatal"}


class Unit:
    """One instance through fmpy's low-level FMI 2.0 API, with its own log."""

    def __init__(self, fmu, unzip_dir, name: str, logging_on: bool):
        self.md = read_model_description(str(fmu))
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.log: list[tuple[str, int, str, str]] = []

        def logger(_env, instance, status, category, message):
            self.log.append(((instance or b"").decode(), int(status),
                             (category or b"").decode(), (message or b"").decode()))
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.name = name
        self.slave = FMU2Slave(guid=self.md.guid, unzipDirectory=unzip_dir,
                               modelIdentifier=self.md.coSimulation.modelIdentifier,
                               instanceName=name)
        self.slave.instantiate(callbacks=self._callbacks, loggingOn=logging_on)

    def status(self, call, *args) -> int:
        try:
            call(*args)
        except FMICallException as exc:
            return exc.status
        return OK

    def init(self) -> int:
        s = self.status(self.slave.setupExperiment, None, 0.0)
        s = max(s, self.status(self.slave.enterInitializationMode))
        return max(s, self.status(self.slave.exitInitializationMode))

    def step(self, t: float = 0.0, h: float = 0.2) -> int:
        return self.status(self.slave.doStep, t, h)

    def free(self) -> None:
        self.slave.freeInstance()


@pytest.fixture(scope="module")
def unzipped(fmu_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("fsm")
    return {n: extract(str(fmu_dir / f"{n}.fmu"), str(root / n)) for n in NAMES}


def _fixed_parameter(unit: Unit):
    for v in unit.md.modelVariables:
        if v.causality == "parameter" and v.variability == "fixed" and v.type == "Real":
            return v
    raise AssertionError("no fixed Real parameter")


def _errors(unit: Unit, status: int) -> list[str]:
    """Messages logged with ``status`` in its category, by this instance."""
    return [m for inst, s, cat, m in unit.log
            if s == status and cat == CATEGORY[status] and inst == unit.name]


@pytest.mark.parametrize("logging_on", [False, True])
@pytest.mark.parametrize("name", NAMES)
def test_forbidden_calls_return_error_with_a_message(fmu_dir, unzipped, name, logging_on):
    u = Unit(fmu_dir / f"{name}.fmu", unzipped[name], f"{name}-fsm", logging_on)
    try:
        # doStep before initialisation
        assert u.step() == ERROR
        assert any("fmi2DoStep may not be called in state 'instantiated'" in m
                   for m in _errors(u, ERROR))
        # getReal before initialisation mode
        vr = next(v.valueReference for v in u.md.modelVariables if v.type == "Real")
        assert u.status(u.slave.getReal, [vr]) == ERROR
        assert u.init() == OK
        # a fixed parameter after initialisation
        p = _fixed_parameter(u)
        n_before = len(u.log)
        assert u.status(u.slave.setReal, [p.valueReference], [1.0]) == ERROR
        assert any(p.name in m and "after initialisation" in m for m in _errors(u, ERROR)[-1:])
        assert len(u.log) > n_before
        assert u.step() == OK
        # setupExperiment / initialisation again, while stepping
        assert u.status(u.slave.setupExperiment, None, 0.0) == ERROR
        assert u.status(u.slave.enterInitializationMode) == ERROR
        # after terminate: no step, no set
        assert u.status(u.slave.terminate) == OK
        assert u.step(0.2) == ERROR
        assert any("state 'terminated'" in m for m in _errors(u, ERROR))
        inp = next((v for v in u.md.modelVariables if v.causality == "input"), None)
        if inp is not None and inp.type == "Real":
            assert u.status(u.slave.setReal, [inp.valueReference], [0.0]) == ERROR
        # a wrong value reference
        assert u.status(u.slave.getReal, [999999]) == ERROR
        assert any("999999" in m for m in _errors(u, ERROR))
        # with logging off, no OK-level message at all
        if not logging_on:
            assert all(s != OK for _, s, _, _ in u.log)
    finally:
        u.free()


@pytest.mark.parametrize("logging_on", [False, True])
def test_every_non_ok_status_is_explained_by_the_instance_that_produced_it(
        fmu_dir, unzipped, logging_on):
    """Three instances of one FMU and one of another in one process: each refusal is
    logged once by the instance that refused, never by the others."""
    units = [Unit(fmu_dir / "MPCRNN.fmu", unzipped["MPCRNN"], f"mpc{i}", logging_on)
             for i in range(3)]
    plant = Unit(fmu_dir / "AUVPlant.fmu", unzipped["AUVPlant"], "plant", logging_on)
    try:
        for u in units + [plant]:
            assert u.init() == OK
        # a non-finite input to the second controller only
        bad = units[1]
        vr = bad.vars["x_hat.x"].valueReference
        assert bad.status(bad.slave.setReal, [vr], [float("nan")]) == ERROR
        assert bad.step() == ERROR                      # the step is refused: fmi2Error
        assert any("x_hat.x" in m for m in _errors(bad, ERROR))
        assert any("refused" in m and "x_hat.x" in m for m in _errors(bad, ERROR))
        assert bad.slave.getBooleanStatus(fmi2Terminated) is False  # never a discard
        for other in (units[0], units[2], plant):
            assert other.step() == OK
            assert not [e for e in other.log if e[1] >= DISCARD], other.log
            assert all(inst == other.name for inst, *_ in other.log)
        # a plant step of a non-positive size: refused (fmi2Error) and said by the plant
        assert plant.step(0.2, -1.0) == ERROR
        assert any("step size -1.0 must be positive" in m for m in _errors(plant, ERROR))
        assert not [e for e in units[0].log if e[1] >= DISCARD]
    finally:
        for u in units + [plant]:
            u.free()


def test_invalid_parameters_fail_initialisation_with_the_variable_named(fmu_dir, unzipped):
    u = Unit(fmu_dir / "AUVPlant.fmu", unzipped["AUVPlant"], "bad-plant", False)
    try:
        assert u.status(u.slave.setupExperiment, None, 0.0) == OK
        assert u.status(u.slave.enterInitializationMode) == OK
        assert u.status(u.slave.setBoolean, [u.vars["inline_model"].valueReference],
                        [True]) == OK
        vr = u.vars["vehicle.M[1,1]"].valueReference
        assert u.status(u.slave.setReal, [vr], [-5.0]) == OK          # a negative mass
        assert u.status(u.slave.exitInitializationMode) == ERROR
        assert any("M[1,1]" in m for m in _errors(u, ERROR))
        assert u.step() == ERROR                           # never OK with bad parameters
        assert any("refused" in m and "M[1,1]" in m for m in _errors(u, ERROR))
    finally:
        u.free()
