"""A step a unit cannot take ends the simulation: fmi2Error, never a retried fmi2Discard.

fmpy's ``simulate_fmu`` retries a doStep that answered fmi2Discard for as long as
fmi2GetBooleanStatus(fmi2Terminated) is false (the same step again, without shortening
it), and raises on fmi2Error. So every step a unit refuses -- a step size that is not
positive and finite, a step past its bound on work ``max_substeps``, a step with bad
inputs or invalid parameters -- must answer fmi2Error with a log line naming the reason
(SPEC §10). Checked here for every FMU the project builds:

* ``fmpy.simulate_fmu`` with fmpy's defaults and ``output_interval`` 0, -0.2 and 1e6
  (stop time 2e6 s, so that the step really is 1e6 s: 10^8 RK4 steps of the plant,
  5 10^6 samples of a discrete unit, both past ``max_substeps`` = 10^6; the fault blocks
  are static maps with no bound and take it), a non-finite input and an invalid
  parameter: each call returns within 5 s, with an exception naming fmi2Error where the
  unit refuses. Each call runs in a child process under a 5-s watchdog
  (``faulthandler.dump_traceback_later``), so a regression fails instead of hanging;
* the same refusals at the FMI level through fmpy's ``FMU2Slave``: ``FMICallException``
  with status fmi2Error, the reason logged once, fmi2Terminated false, the unit unchanged
  and able to go on with a valid step;
* our master (:class:`auvftc.fmi.master.Master`) stops with a SolverError naming the
  status and the reason;
* pythonfmu's own binary (win64, ``auvftc build --binary pythonfmu``), which answers
  fmi2Discard and then fmi2Terminated = true: fmpy stops at once, without an exception
  (docs/interop.md, "The native layer").
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
import time
from pathlib import Path

import pytest
from fmpy import extract, read_model_description
from fmpy.fmi1 import FMICallException
from fmpy.fmi2 import (FMU2Slave, fmi2CallbackAllocateMemoryTYPE, fmi2CallbackFreeMemoryTYPE,
                       fmi2CallbackFunctions, fmi2CallbackLoggerTYPE, fmi2DoStepStatus,
                       fmi2LastSuccessfulTime, fmi2Terminated)

from auvftc.errors import SolverError
from auvftc.fmi.build import build_all, fmu_scripts
from auvftc.fmi.host import DISCARD, ERROR, OK, FMUInstance
from auvftc.fmi.master import Master, UnitSpec
from auvftc.model.plant import MAX_SUBSTEPS
from test_conformance import BAD_PARAMETERS

try:
    from fmpy import calloc, free
except ImportError:  # older fmpy
    from fmpy.fmi1 import calloc, free

NAMES = [s.stem for s in fmu_scripts()]
#: the units with a bound on the work of one doStep (parameter max_substeps)
BOUNDED = {"AUVPlant", "KalmanFilter", "ExtendedKalmanFilter", "DualEKF", "MPCRNN", "NMPC",
           "LinearMPC"}
TS = 0.2
LIMIT = 5.0          # [s] every call must return within this
HUGE = 1e6           # [s] a step past max_substeps for every bounded unit
CASES = ("interval_0", "interval_-0.2", "interval_1e6", "nan_input", "bad_parameter")

# The child: runs simulate_fmu (or a few direct FMI calls) once per case, each under a
# watchdog that kills the process after LIMIT s; writes one JSON line when a case starts
# and one with its outcome; fmpy's default logger prints to stdout, where a marker line
# separates the cases.
CHILD = r"""
import faulthandler, json, math, sys, time
import numpy, scipy.linalg, scipy.integrate            # imported before the watchdog runs
from fmpy import simulate_fmu
from fmpy.fmi1 import FMICallException
cases, limit, result_path = json.loads(sys.argv[1]), float(sys.argv[2]), sys.argv[3]

def decode(kw):
    if "start_values" in kw:
        kw["start_values"] = {k: (math.nan if v == "nan" else v)
                              for k, v in kw["start_values"].items()}
    return kw

def direct(unzipdir, h):
    from fmpy import read_model_description
    from fmpy.fmi2 import FMU2Slave, fmi2Terminated, fmi2LastSuccessfulTime
    md = read_model_description(unzipdir)
    s = FMU2Slave(guid=md.guid, unzipDirectory=unzipdir,
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="direct")
    s.instantiate(loggingOn=True)
    s.setupExperiment(startTime=0.0)
    s.enterInitializationMode()
    s.exitInitializationMode()
    s.doStep(0.0, 0.2)
    try:
        s.doStep(0.2, h)
        status = 0
    except FMICallException as exc:
        status = exc.status
    return {"status": status, "terminated": bool(s.getBooleanStatus(fmi2Terminated)),
            "last_successful_time": s.getRealStatus(fmi2LastSuccessfulTime)}

with open(result_path, "a") as out:
    for case in cases:
        print("=== case " + case["id"], flush=True)
        out.write(json.dumps({"id": case["id"], "started": True}) + "\n")
        out.flush()
        faulthandler.dump_traceback_later(limit, exit=True)
        t0 = time.perf_counter()
        try:
            if "direct" in case:
                res = {"outcome": "direct", **direct(case["fmu"], case["direct"])}
            else:
                r = simulate_fmu(case["fmu"], **decode(case["kwargs"]))
                res = {"outcome": "returned", "rows": len(r),
                       "t_end": float(r["time"][-1])}
        except FMICallException as exc:
            res = {"outcome": "raised", "function": getattr(exc, "function", None),
                   "status": getattr(exc, "status", None), "text": str(exc)}
        except Exception as exc:
            res = {"outcome": "raised", "function": None, "status": None,
                   "text": f"{type(exc).__name__}: {exc}"}
        res["elapsed"] = time.perf_counter() - t0
        faulthandler.cancel_dump_traceback_later()
        sys.stdout.flush()
        out.write(json.dumps({"id": case["id"], **res}) + "\n")
        out.flush()
"""


def run_cases(cases: list[dict], workdir: Path) -> dict[str, dict]:
    """Run the cases in child processes; case id -> outcome, with ``log`` (what fmpy's
    default logger printed during the case). A case whose call did not return within
    LIMIT s is ``{"outcome": "hung"}``; the child is then started again for the rest."""
    results: dict[str, dict] = {}
    pending = list(cases)
    attempt = 0
    while pending:
        attempt += 1
        result_file = workdir / f"results-{attempt}.jsonl"
        log_file = workdir / f"stdout-{attempt}.txt"
        env = dict(os.environ, TMPDIR=str(workdir))
        with open(log_file, "w") as log, open(workdir / f"stderr-{attempt}.txt", "w") as err:
            try:
                subprocess.run([sys.executable, "-c", CHILD, json.dumps(pending), str(LIMIT),
                                str(result_file)], stdout=log, stderr=err, env=env,
                               timeout=60 + LIMIT * len(pending), check=False)
            except subprocess.TimeoutExpired:
                pass
        lines = [json.loads(x) for x in result_file.read_text().splitlines()] \
            if result_file.exists() else []
        logs: dict[str, list[str]] = {}
        current = None
        with open(log_file, errors="replace") as fh:
            for line in fh:
                if line.startswith("=== case "):
                    current = line[len("=== case "):].strip()
                    logs[current] = []
                elif current is not None and len(logs[current]) < 1000:
                    logs[current].append(line.rstrip("\n"))
        started = None
        for entry in lines:
            if entry.get("started"):
                started = entry["id"]
            else:
                results[entry["id"]] = dict(entry, log=logs.get(entry["id"], []))
                started = None
        if started is not None:                  # killed by the watchdog (or crashed)
            results[started] = {"outcome": "hung", "log": logs.get(started, [])[:20]}
        done = set(results)
        rest = [c for c in pending if c["id"] not in done]
        if len(rest) == len(pending):            # the child did not start at all
            err = (workdir / f"stderr-{attempt}.txt").read_text()[-2000:]
            for c in rest:
                results[c["id"]] = {"outcome": "no result", "log": [err]}
            break
        pending = rest
    return results


def first_input(md) -> str:
    return next(v.name for v in md.modelVariables
                if v.causality == "input" and v.type == "Real")


def simulate_cases(name: str, unzipdir: str, md) -> list[dict]:
    bad_params, _ = BAD_PARAMETERS[name][0]
    kwargs = {
        "interval_0": {"output_interval": 0.0},
        "interval_-0.2": {"output_interval": -0.2},
        "interval_1e6": {"output_interval": HUGE, "stop_time": 2 * HUGE},
        "nan_input": {"start_values": {first_input(md): "nan"}},
        "bad_parameter": {"start_values": dict(bad_params)},
    }
    return [{"id": f"{name}/{case}", "fmu": unzipdir, "kwargs": kwargs[case]}
            for case in CASES]


@pytest.fixture(scope="module")
def unzipped(fmu_dir, tmp_path_factory):
    root = tmp_path_factory.mktemp("step_errors")
    return {n: str(extract(str(fmu_dir / f"{n}.fmu"), str(root / n))) for n in NAMES}


@pytest.fixture(scope="module")
def simulated(unzipped, tmp_path_factory):
    """Every simulate_fmu case of every FMU, run once (in child processes)."""
    cases = []
    for name in NAMES:
        cases += simulate_cases(name, unzipped[name], read_model_description(unzipped[name]))
    return run_cases(cases, tmp_path_factory.mktemp("step_errors_runs"))


def test_the_bounded_units_are_those_with_max_substeps(unzipped):
    for name in NAMES:
        md = read_model_description(unzipped[name])
        has = any(v.name == "max_substeps" for v in md.modelVariables)
        assert has == (name in BOUNDED), name
    assert HUGE / 0.01 > MAX_SUBSTEPS and HUGE / TS > MAX_SUBSTEPS


@pytest.mark.parametrize("h, reason", [
    (0.0, "communication step size 0.0 must be positive and finite"),
    (-0.2, "communication step size -0.2 must be positive and finite"),
])
@pytest.mark.parametrize("name", NAMES)
def test_simulate_fmu_with_a_non_positive_output_interval_raises_at_once(
        simulated, name, h, reason):
    res = simulated[f"{name}/interval_{h:g}"]
    assert res["outcome"] == "raised", res
    assert res["function"] == "fmi2DoStep" and res["status"] == ERROR, res
    assert res["elapsed"] < LIMIT, res
    refusals = [line for line in res["log"] if "refused" in line]
    assert len(refusals) == 1 and reason in refusals[0], res["log"][:5]


@pytest.mark.parametrize("name", NAMES)
def test_simulate_fmu_with_a_step_past_max_substeps_raises_at_once(simulated, name):
    res = simulated[f"{name}/interval_1e6"]
    assert res["outcome"] != "hung", res
    assert res["elapsed"] < LIMIT, res
    if name in BOUNDED:
        assert res["outcome"] == "raised", res
        assert res["function"] == "fmi2DoStep" and res["status"] == ERROR, res
        refusals = [line for line in res["log"] if "refused" in line]
        assert len(refusals) == 1, res["log"][:5]
        assert "over 1000000.0 s" in refusals[0] and "'max_substeps' = 1000000" in refusals[0]
    else:                                  # a static map: any step is valid, and cheap
        assert res["outcome"] == "returned", res
        assert res["rows"] == 3 and res["t_end"] == 2 * HUGE, res
        assert not [line for line in res["log"] if "ERROR" in line], res["log"][:5]


@pytest.mark.parametrize("name", NAMES)
def test_simulate_fmu_with_a_non_finite_input_raises_at_once(simulated, unzipped, name):
    """The setter refuses the value (fmi2Error): fmpy never reaches a doStep."""
    res = simulated[f"{name}/nan_input"]
    var = first_input(read_model_description(unzipped[name]))
    assert res["outcome"] == "raised", res
    assert res["function"] == "fmi2SetReal" and res["status"] == ERROR, res
    assert res["elapsed"] < LIMIT, res
    assert any(f"input '{var}' = nan is not finite" in line for line in res["log"]), res


@pytest.mark.parametrize("name", NAMES)
def test_simulate_fmu_with_an_invalid_parameter_raises_at_once(simulated, name):
    """Initialisation fails (fmi2Error): fmpy never reaches a doStep."""
    _, needle = BAD_PARAMETERS[name][0]
    res = simulated[f"{name}/bad_parameter"]
    assert res["outcome"] == "raised", res
    assert res["function"] == "fmi2ExitInitializationMode" and res["status"] == ERROR, res
    assert res["elapsed"] < LIMIT, res
    assert any(needle in line for line in res["log"]), res


# ---- at the FMI level ----------------------------------------------------------------
class Slave:
    """One instance through fmpy's FMU2Slave, with its own log."""

    def __init__(self, unzipdir: str, name: str, logging_on: bool = False) -> None:
        self.md = read_model_description(unzipdir)
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.log: list[tuple[int, str, str]] = []

        def logger(_env, _instance, status, category, message):
            self.log.append((int(status), (category or b"").decode(),
                             (message or b"").decode()))
        self._callbacks = fmi2CallbackFunctions()
        self._callbacks.logger = fmi2CallbackLoggerTYPE(logger)
        self._callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        self._callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self.slave = FMU2Slave(guid=self.md.guid, unzipDirectory=unzipdir,
                               modelIdentifier=self.md.coSimulation.modelIdentifier,
                               instanceName=name)
        self.slave.instantiate(callbacks=self._callbacks, loggingOn=logging_on)
        self.slave.setupExperiment(startTime=0.0)
        self.slave.enterInitializationMode()
        self.slave.exitInitializationMode()

    def outputs(self) -> list[float]:
        refs = [v.valueReference for v in self.md.modelVariables
                if v.causality == "output" and v.type == "Real"
                and not v.name.endswith(("solve_time", "step_time"))]
        return list(self.slave.getReal(refs))

    def free(self) -> None:
        self.slave.terminate()
        self.slave.freeInstance()


def bad_steps(name: str) -> list[tuple[float, str]]:
    steps = [(0.0, "communication step size 0.0 must be positive and finite"),
             (-0.2, "communication step size -0.2 must be positive and finite"),
             (math.nan, "communication step size nan must be positive and finite"),
             (math.inf, "communication step size inf must be positive and finite")]
    if name in BOUNDED:
        for huge in (HUGE, 1e300, 1e307):        # 1e307 / max_step overflows to inf
            steps.append((huge, f"more than 'max_substeps' = {MAX_SUBSTEPS}"))
    return steps


@pytest.mark.parametrize("logging_on", [False, True])
@pytest.mark.parametrize("name", NAMES)
def test_do_step_answers_fmi2error_naming_the_reason(unzipped, name, logging_on):
    u = Slave(unzipped[name], f"{name}-direct", logging_on)
    try:
        u.slave.doStep(0.0, TS)
        before = u.outputs()
        for h, reason in bad_steps(name):
            n = len(u.log)
            started = time.perf_counter()
            with pytest.raises(FMICallException) as exc:
                u.slave.doStep(TS, h)
            assert time.perf_counter() - started < 1.0, h
            assert exc.value.status == ERROR, (h, exc.value)
            new = [m for m in u.log[n:] if m[0] >= DISCARD]
            assert len(new) == 1, (h, new)                  # one line, naming the reason
            status, category, message = new[0]
            assert status == ERROR and category == "logStatusError", new
            assert f"doStep from t = {TS} s over {h} s refused" in message, message
            assert reason in message, (h, message)
            # no discard: fmpy must not retry, and the FMU does not ask to terminate
            assert u.slave.getBooleanStatus(fmi2Terminated) is False
            assert u.slave.getStatus(fmi2DoStepStatus) == ERROR
            assert u.slave.getRealStatus(fmi2LastSuccessfulTime) == TS
            assert u.outputs() == before, h                  # the unit is unchanged
        u.slave.doStep(TS, TS)                               # and goes on with a valid step
        assert u.slave.getStatus(fmi2DoStepStatus) == OK
        assert u.slave.getRealStatus(fmi2LastSuccessfulTime) == 2 * TS
    finally:
        u.free()


@pytest.mark.parametrize("name", NAMES)
def test_steps_with_a_rejected_input_answer_fmi2error(unzipped, name):
    u = Slave(unzipped[name], f"{name}-nan")
    try:
        var = first_input(u.md)
        with pytest.raises(FMICallException) as exc:
            u.slave.setReal([u.vars[var].valueReference], [math.nan])
        assert exc.value.status == ERROR
        with pytest.raises(FMICallException) as exc:
            u.slave.doStep(0.0, TS)
        assert exc.value.status == ERROR
        assert u.slave.getBooleanStatus(fmi2Terminated) is False
        refusal = u.log[-1][2]
        assert "refused" in refusal and f"input '{var}' = nan is not finite" in refusal
        u.slave.setReal([u.vars[var].valueReference], [0.0])   # a finite value: goes on
        u.slave.doStep(0.0, TS)
    finally:
        u.free()


@pytest.mark.parametrize("name", sorted(BOUNDED))
def test_steps_after_invalid_parameters_answer_fmi2error(unzipped, name):
    md = read_model_description(unzipped[name])
    vars_ = {v.name: v for v in md.modelVariables}
    log: list[str] = []

    def logger(_env, _instance, _status, _category, message):
        log.append((message or b"").decode())
    callbacks = fmi2CallbackFunctions()
    callbacks.logger = fmi2CallbackLoggerTYPE(logger)
    callbacks.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
    callbacks.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
    s = FMU2Slave(guid=md.guid, unzipDirectory=unzipped[name],
                  modelIdentifier=md.coSimulation.modelIdentifier, instanceName="bad")
    s.instantiate(callbacks=callbacks)
    try:
        s.setupExperiment(startTime=0.0)
        s.enterInitializationMode()
        s.setInteger([vars_["max_substeps"].valueReference], [0])
        with pytest.raises(FMICallException) as exc:
            s.exitInitializationMode()
        assert exc.value.status == ERROR
        with pytest.raises(FMICallException) as exc:
            s.doStep(0.0, TS)
        assert exc.value.status == ERROR
        assert s.getBooleanStatus(fmi2Terminated) is False
        assert "refused" in log[-1] and "'max_substeps' must be an integer >= 1" in log[-1]
    finally:
        s.terminate()
        s.freeInstance()


# ---- our master ----------------------------------------------------------------------
@pytest.mark.parametrize("name", ["AUVPlant", "MPCRNN", "KalmanFilter"])
def test_the_master_stops_with_the_status_and_the_reason(fmu_path, name):
    started = time.perf_counter()
    with Master([UnitSpec(name, fmu_path(name))], [], step_size=HUGE,
                loop_break=name) as master:
        with pytest.raises(SolverError) as exc:
            master.step()
    assert time.perf_counter() - started < LIMIT
    text = str(exc.value)
    assert f"unit '{name}' answered error to doStep at t = 0 s" in text, text
    assert "refused" in text and "'max_substeps' = 1000000" in text, text


def test_the_host_returns_fmi2error_and_keeps_the_unit(fmu_path):
    inst = FMUInstance(fmu_path("AUVPlant"), "host")
    try:
        assert inst.initialize() == OK
        assert inst.do_step(HUGE) == ERROR and inst.time == 0.0
        assert any("max_substeps" in m for m in inst.messages())
        assert inst.do_step(TS) == OK
    finally:
        inst.terminate()


# ---- pythonfmu's own binary ----------------------------------------------------------
@pytest.fixture(scope="module")
def pythonfmu_unzipped(tmp_path_factory):
    out = tmp_path_factory.mktemp("pythonfmu_binary")
    names = ["AUVPlant", "MPCRNN"]
    build_all(out, names, binary="pythonfmu")
    return {n: str(extract(str(out / f"{n}.fmu"), str(out / n))) for n in names}


@pytest.mark.parametrize("name", ["AUVPlant", "MPCRNN"])
def test_pythonfmu_binary_discards_with_terminated_true_and_fmpy_stops(
        pythonfmu_unzipped, tmp_path, name):
    """pythonfmu 0.7's binary answers a refused step (False) with fmi2Discard and then
    says fmi2Terminated = true: fmpy's simulate_fmu stops at the start of that step and
    returns what it has, without an exception (run in a child: that library may crash
    the process at exit)."""
    d = pythonfmu_unzipped[name]
    cases = [{"id": "interval_0", "fmu": d, "kwargs": {"output_interval": 0.0}},
             {"id": "interval_1e6", "fmu": d,
              "kwargs": {"output_interval": HUGE, "stop_time": 2 * HUGE}},
             {"id": "direct_0", "fmu": d, "direct": 0.0},
             {"id": "direct_1e6", "fmu": d, "direct": HUGE}]
    res = run_cases(cases, tmp_path)
    for case in ("interval_0", "interval_1e6"):
        r = res[case]
        assert r["outcome"] == "returned" and r["t_end"] == 0.0, r
        assert r["elapsed"] < LIMIT, r
    for case in ("direct_0", "direct_1e6"):
        r = res[case]
        assert r["outcome"] == "direct", r
        assert r["status"] == DISCARD and r["terminated"] is True, r
        assert r["last_successful_time"] == TS, r
