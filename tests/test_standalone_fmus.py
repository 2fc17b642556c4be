"""The standalone C FMUs against their Python FMUs (docs/interop.md, "Standalone FMUs").

The shadow master runs a scenario's closed loop on the Python FMUs, as ``auvftc run``
does, and steps each unit's standalone twin beside it with exactly the inputs its Python
FMU got: every output of every step is compared, bit for bit for the plant and the
fault blocks, to 1e-9 relative for the dual EKF and MPC-RNN (the wall-clock outputs
step_time and solve_time excepted). Then the FMI behaviour a host relies on: the state
machine, errors that are logged and name the variable, FMU states and their
serialisation, many instances, and the master's ``--fmus standalone``.
"""

from __future__ import annotations

import math
import zipfile
from pathlib import Path

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from auvftc.experiments.experiment import (loop_connections, model_io, run_specs,
                                           unit_specs)
from auvftc.experiments.scenario import load_scenario
from auvftc.fmi.host import OK, FMUInstance
from auvftc.fmi.master import Master
from auvftc.standalone import STANDALONE_UNITS

#: outputs that measure the wall clock, not the numerics
CLOCK_OUTPUTS = {"step_time", "solve_time"}
#: units whose standalone FMU equals the Python FMU to the last bit
BITWISE = {"AUVPlant", "ActuatorFaults", "SensorFaults"}
RTOL, ATOL = 1e-9, 1e-12


def _close(a: float, b: float, bitwise: bool) -> bool:
    if bitwise:
        return a == b or (math.isnan(a) and math.isnan(b))
    return abs(a - b) <= max(ATOL, RTOL * abs(a))


class ShadowMaster(Master):
    """The master on the Python FMUs; each unit with a standalone form has a twin that
    gets the same inputs before each doStep and whose outputs are compared after it."""

    def __init__(self, units, connections, h, twins: dict[str, Path], **kw):
        super().__init__(units, connections, h, **kw)
        self.twins: dict[str, FMUInstance] = {}
        self.worst: dict[str, float] = {}
        self.compared = 0
        for spec in units:
            fmu = twins.get(Path(spec.fmu).stem)
            if fmu is None:
                continue
            twin = FMUInstance(fmu, spec.name)
            assert twin.initialize(spec.parameters) == OK, twin.messages()
            self.twins[spec.name] = twin
            self._compare(spec.name)

    def _names(self, unit: str, causality: str) -> list[str]:
        return [v.name for v in self.units[unit].model_description.modelVariables
                if v.causality == causality and v.type != "String"]

    def _compare(self, unit: str) -> None:
        names = [n for n in self._names(unit, "output") if n not in CLOCK_OUTPUTS]
        ours = self.units[unit].get(names)
        theirs = self.twins[unit].get(names)
        bitwise = Path(self.units[unit].path).stem in BITWISE
        for name, a, b in zip(names, ours, theirs):
            a, b = float(a), float(b)
            assert _close(a, b, bitwise), \
                f"{unit}.{name} at step {self.k}: Python {a!r}, standalone {b!r}"
            if abs(a - b) > ATOL:                  # below ATOL _close takes it as equal
                rel = abs(a - b) / max(abs(a), 1e-300)
                self.worst[unit] = max(self.worst.get(unit, 0.0), rel)
        self.compared += len(names)

    def _do_step(self, unit: str, t: float) -> None:
        twin = self.twins.get(unit)
        if twin is not None:
            names = self._names(unit, "input")
            twin.set(dict(zip(names, self.units[unit].get(names))))
        super()._do_step(unit, t)
        if twin is not None:
            assert twin.do_step(self.h, t) == OK, twin.messages()
            self._compare(unit)

    def close(self) -> None:
        for twin in getattr(self, "twins", {}).values():
            twin.terminate()
        self.twins = {}
        super().close()


def shadow_run(scenario: str, case: str, drift: float, seed: int, fmu_path, standalone,
               steps: int | None = None, variant: str | None = None) -> dict[str, float]:
    """One run of the scenario with twins; returns unit -> worst relative difference."""
    scn = load_scenario(scenario)
    specs = [s for s in run_specs(scn) if s.case == case and s.drift == drift
             and s.seed == seed and (variant is None or s.variant.name == variant)]
    assert specs, (scenario, case, drift, seed, variant)
    worst: dict[str, float] = {}
    for spec in specs:
        names = {n for n in (spec.variant.observer, spec.variant.controller, "AUVPlant",
                             "ActuatorFaults", "SensorFaults")}
        fmus = {n: fmu_path(n) for n in names}
        conns = loop_connections(scn, spec, model_io(fmus, spec))
        twins = {n: standalone / f"{n}.fmu" for n in names if n in STANDALONE_UNITS}
        with ShadowMaster(unit_specs(scn, spec, fmus), conns, scn.Ts, twins,
                          algorithm=scn.algorithm, loop_break="plant") as master:
            master.run(steps or scn.steps)
            assert master.compared > 0
            for unit, value in master.worst.items():
                worst[unit] = max(worst.get(unit, 0.0), value)
    return worst


# ---- equality with the Python FMUs -----------------------------------------------------
def test_default_scenario_equals_the_python_fmus(fmu_path, standalone_dir):
    """The default job's three variants (EKF and dual EKF, with and without active fault
    diagnosis), 300 steps: the plant, faults, dual EKF and MPC-RNN twins agree at every
    step; the worst relative difference is reported by the assertion's context."""
    worst = shadow_run("default", "G5", 0.0, 1, fmu_path, standalone_dir)
    assert all(v <= RTOL for v in worst.values()), worst


@pytest.mark.slow
@pytest.mark.parametrize("case", ["G5", "G6"])
@pytest.mark.parametrize("drift", [0.0, 1.0])
def test_e4_2_runs_on_standalone_fmus_equal_the_library(fmu_path, standalone_dir, case,
                                                        drift):
    """E4.2 (G5 and G6, drift 0 and 1, seed 1), every variant whose observer and
    controller have a standalone form, the whole 1000-step run through the master on
    the standalone FMUs against the library's in-process loop (which the Python FMUs
    equal to 1e-12, tests/test_scenarios.py): every column within 1e-9 of its scale.
    The shadow master above checks the FMUs against each other step by step; this is the
    cheap way to cover the long runs (2 s a variant instead of 30)."""
    from auvftc.experiments.experiment import run_fmu, run_in_process
    scn = load_scenario("e4_2")
    fmus = {n: (standalone_dir / f"{n}.fmu" if n in STANDALONE_UNITS else fmu_path(n))
            for n in ("AUVPlant", "ActuatorFaults", "DualEKF", "MPCRNN")}
    specs = [sp for sp in run_specs(scn) if sp.case == case and sp.drift == drift
             and sp.seed == 1 and sp.variant.controller in STANDALONE_UNITS]
    assert len(specs) == 3
    for spec in specs:
        a, b = run_fmu(scn, spec, fmus), run_in_process(scn, spec)
        common = sorted(set(a) & set(b) - {"observer.step_time", "controller.solve_time"})
        assert len(common) > 30 and len(a["t"]) == scn.steps == 1000
        for col in common:
            scale = max(1.0, float(np.max(np.abs(b[col]))))
            assert np.max(np.abs(a[col] - b[col])) <= RTOL * scale, (spec.variant.name, col)


@pytest.mark.slow
def test_sensor_faults_scenario_equals_the_python_fmus(fmu_path, standalone_dir):
    """e5_sensor with a noise fault: the SensorFaults twin draws the same numbers."""
    scn = load_scenario("e5_sensor")
    case = next(c for c, faults in scn.sensor_cases.items()
                if any(f.type == "noise" for f in faults))
    worst = shadow_run("e5_sensor", case, 0.0, 1, fmu_path, standalone_dir, steps=200)
    assert all(v <= RTOL for v in worst.values()), worst


# ---- FMI behaviour -----------------------------------------------------------------------
@pytest.fixture(params=sorted(STANDALONE_UNITS))
def unit(request, standalone_dir):
    return request.param, standalone_dir / f"{request.param}.fmu"


def test_the_archive_has_no_python_and_needs_no_tool(unit):
    name, path = unit
    with zipfile.ZipFile(path) as z:
        names = z.namelist()
        md = z.read("modelDescription.xml").decode()
    assert not [n for n in names if n.endswith((".py", ".pyc", ".pyd"))]
    assert 'needsExecutionTool="false"' in md
    assert f"binaries/linux64/{name}.so" in names
    assert any(n.startswith("sources/") for n in names)
    assert path.stat().st_size <= 1_000_000


def test_invalid_parameters_fail_initialisation_naming_them(standalone_dir):
    inst = FMUInstance(standalone_dir / "ActuatorFaults.fmu")
    try:
        status = inst.initialize({"fault[2].type": "loss", "fault[2].gamma": 0.5})
        assert status >= 3            # fmi2Error from fmi2ExitInitializationMode
        text = " ".join(inst.messages())
        assert "'fault[2].type'" in text and "loe" in text, text
        with pytest.raises(FMICallException):
            inst.slave.doStep(0.0, 0.2)
    finally:
        inst.terminate()


def test_a_non_finite_input_is_refused_and_the_last_value_kept(standalone_dir):
    inst = FMUInstance(standalone_dir / "AUVPlant.fmu")
    try:
        assert inst.initialize({"meas_noise": False}) == OK
        assert inst.set({"tau.X": 50.0}) == OK
        assert inst.set({"tau.X": float("nan")}) >= 3
        assert "'tau.X'" in " ".join(inst.messages())
        assert inst.get(["tau.X"]) == [50.0]
        assert inst.do_step(0.2, 0.0) >= 3            # refused while the NaN is pending
        assert inst.set({"tau.X": 60.0}) == OK
        assert inst.do_step(0.2, 0.0) == OK
        assert inst.get(["nu.u"])[0] > 0
    finally:
        inst.terminate()


@pytest.mark.parametrize("h", [0.0, -0.2, float("nan"), float("inf"), 1e9])
def test_a_step_it_cannot_take_is_an_error_not_a_discard(standalone_dir, h):
    """h <= 0, not finite, or past max_substeps (1e9 s needs 1e11 RK4 steps): fmi2Error
    with a log line, and nothing done."""
    inst = FMUInstance(standalone_dir / "AUVPlant.fmu")
    try:
        assert inst.initialize() == OK
        before = inst.get(["eta.x", "nu.u", "y.x"])
        assert inst.do_step(h, 0.0) == 3
        assert inst.messages(), "the refusal must be logged"
        assert inst.get(["eta.x", "nu.u", "y.x"]) == before
        assert inst.do_step(0.2, 0.0) == OK            # nothing was taken
    finally:
        inst.terminate()


def test_the_state_machine_is_enforced(standalone_dir):
    inst = FMUInstance(standalone_dir / "AUVPlant.fmu")
    try:
        with pytest.raises(FMICallException):
            inst.slave.doStep(0.0, 0.2)              # before initialisation
        assert "not allowed in state 'instantiated'" in " ".join(inst.messages())
        assert inst.initialize() == OK
        assert inst.set({"max_step": 0.02}) >= 3     # a parameter after initialisation
        assert "fixed after initialisation" in inst.messages()[-1]
        assert inst.set({"eta.x": 1.0}) >= 3         # an output
    finally:
        inst.terminate()


def _run(inst: FMUInstance, steps: int, k0: int = 0) -> list[list[float]]:
    names = [v.name for v in inst.model_description.modelVariables
             if v.causality == "output" and v.type == "Real"
             and v.name not in CLOCK_OUTPUTS]
    out = []
    for k in range(k0, k0 + steps):
        inputs = {v.name: 10.0 * math.sin(0.1 * k + v.valueReference)
                  for v in inst.model_description.modelVariables
                  if v.causality == "input" and v.type == "Real"}
        if "gamma_hat[1]" in inputs:
            inputs.update({f"gamma_hat[{i}]": 1.0 for i in (1, 2, 3)})
        if "Pw_diag[1]" in inputs:
            inputs.update({f"Pw_diag[{i}]": 0.01 for i in (1, 2, 3)})
        assert inst.set(inputs) == OK
        assert inst.do_step(0.2, 0.2 * k) == OK, inst.messages()
        out.append(inst.get(names))
    return out


def test_serialised_states_roll_back_bit_for_bit(unit):
    name, path = unit
    inst = FMUInstance(path)
    try:
        assert inst.initialize({"seed": 7} if name in ("AUVPlant", "SensorFaults")
                               else {}) == OK
        _run(inst, 5)
        state = inst.slave.getFMUstate()
        data = inst.slave.serializeFMUstate(state)
        inst.slave.freeFMUstate(state)
        first = _run(inst, 10, 5)
        restored = inst.slave.deSerializeFMUstate(data)
        inst.slave.setFMUstate(restored)
        inst.slave.freeFMUstate(restored)
        assert _run(inst, 10, 5) == first
    finally:
        inst.terminate()


def test_a_state_of_another_unit_or_of_the_python_fmu_is_refused(standalone_dir, fmu_path):
    plant = FMUInstance(standalone_dir / "AUVPlant.fmu")
    faults = FMUInstance(standalone_dir / "ActuatorFaults.fmu")
    python = FMUInstance(fmu_path("AUVPlant"))
    try:
        for inst in (plant, faults, python):
            assert inst.initialize() == OK
        state = faults.slave.getFMUstate()
        other = faults.slave.serializeFMUstate(state)
        faults.slave.freeFMUstate(state)
        with pytest.raises(FMICallException):
            plant.slave.deSerializeFMUstate(other)
        assert "another unit" in plant.messages()[-1]
        state = python.slave.getFMUstate()
        pickled = python.slave.serializeFMUstate(state)
        python.slave.freeFMUstate(state)
        with pytest.raises(FMICallException):
            plant.slave.deSerializeFMUstate(pickled)
        assert "Python FMU" in plant.messages()[-1]
        state = plant.slave.getFMUstate()
        ours = plant.slave.serializeFMUstate(state)
        plant.slave.freeFMUstate(state)
        # our native binary refuses it in fmi2DeSerializeFMUstate; pythonfmu's own
        # binary cannot, and refuses every doStep after fmi2SetFMUstate instead
        try:
            restored = python.slave.deSerializeFMUstate(ours)
        except FMICallException:
            refused = True
        else:
            python.slave.setFMUstate(restored)
            refused = python.do_step(0.2, 0.0) != OK
        assert refused
        assert "standalone" in " ".join(python.messages()), python.messages()
    finally:
        for inst in (plant, faults, python):
            inst.terminate()


def test_many_instances_are_independent(standalone_dir):
    """Ten plant instances with different seeds in one process: each equals the same
    seed run alone (no shared state)."""
    alone = {}
    for seed in (1, 2):
        inst = FMUInstance(standalone_dir / "AUVPlant.fmu")
        assert inst.initialize({"seed": seed}) == OK
        alone[seed] = _run(inst, 20)
        inst.terminate()
    many = [FMUInstance(standalone_dir / "AUVPlant.fmu", f"p{i}") for i in range(10)]
    try:
        for i, inst in enumerate(many):
            assert inst.initialize({"seed": 1 + i % 2}) == OK
        runs = [_run(inst, 20) for inst in many]
        for i, run in enumerate(runs):
            assert run == alone[1 + i % 2]
    finally:
        for inst in many:
            inst.terminate()


def test_settings_text_it_cannot_read_is_refused_naming_the_key(standalone_dir):
    inst = FMUInstance(standalone_dir / "DualEKF.fmu")
    try:
        status = inst.initialize({"settings": 'lambda_w = 0.9\nwhen = 1979-05-27\n'})
        assert status >= 3
        assert "'when'" in " ".join(inst.messages()), inst.messages()
    finally:
        inst.terminate()
    inst = FMUInstance(standalone_dir / "DualEKF.fmu")
    try:
        status = inst.initialize({"settings": 'lambda_w = 0.9\nno_such_key = 1\n'})
        assert status >= 3
        assert "unknown key 'no_such_key'" in " ".join(inst.messages()), inst.messages()
    finally:
        inst.terminate()


#: metrics that time the run (wall clock), not its numerics
CLOCK_METRICS = {"controller_ms", "observer_ms", "wall_s"}


def _numbers(doc, prefix=""):
    """path -> number of every numeric leaf of a metrics document but the clock's."""
    out = {}
    if isinstance(doc, dict):
        for key, value in doc.items():
            if key not in CLOCK_METRICS:
                out.update(_numbers(value, f"{prefix}.{key}"))
    elif isinstance(doc, list):
        for i, value in enumerate(doc):
            out.update(_numbers(value, f"{prefix}[{i}]"))
    elif isinstance(doc, (int, float)) and not isinstance(doc, bool):
        out[prefix] = float(doc)
    return out


def test_master_runs_a_scenario_on_the_standalone_fmus(tmp_path, monkeypatch, capsys,
                                                     fmu_dir, standalone_dir):
    """``auvftc run --fmus standalone``: the same metrics as the Python FMUs to 1e-9;
    the document records which FMU of each unit ran, and the run says which units have
    no standalone form (the default job's EKF). The session's FMUs stand in for the
    repository's fmus/build/ (which the command would build)."""
    import dataclasses
    from auvftc.experiments.runner import run_scenario
    python = {p.stem: p for p in fmu_dir.glob("*.fmu")}
    monkeypatch.setattr("auvftc.fmi.build.ensure_built", lambda names=None: python)
    monkeypatch.setattr("auvftc.standalone.build.ensure_standalone",
                        lambda names: {n: standalone_dir / f"{n}.fmu" for n in names})
    monkeypatch.chdir(tmp_path)
    scn = load_scenario("default").with_runs(1)
    scn = dataclasses.replace(scn, T=100 * scn.Ts)        # past the fault at 10 s
    py = run_scenario(scn, tmp_path / "python", figures=False, quiet=True)
    sa = run_scenario(scn, tmp_path / "standalone", fmus="standalone", figures=False)
    assert "ExtendedKalmanFilter has no standalone form" in capsys.readouterr().err
    assert sa["fmus"] == {"AUVPlant": "standalone", "ActuatorFaults": "standalone",
                          "DualEKF": "standalone", "ExtendedKalmanFilter": "python",
                          "MPCRNN": "standalone"}
    a, b = _numbers(py["variants"]), _numbers(sa["variants"])
    assert a.keys() == b.keys() and len(a) > 100
    for key, value in a.items():
        assert b[key] == pytest.approx(value, rel=1e-9, abs=1e-12, nan_ok=True), key


# ---- a C host without Python ----------------------------------------------------------
@pytest.fixture(scope="module")
def c_host(tmp_path_factory):
    from system_tools import require_tool
    gcc = require_tool("gcc", "compiles the C host tests/c/fmi2_host.c")
    from test_c_host import SOURCE
    exe = tmp_path_factory.mktemp("sa_host") / "fmi2_host"
    import subprocess
    result = subprocess.run([gcc, "-O1", "-Wall", "-Wextra", "-Werror", "-o", str(exe),
                             str(SOURCE), "-ldl", "-lpthread"], capture_output=True, text=True)
    assert result.returncode == 0, result.stderr
    return exe


@pytest.fixture(scope="module")
def c_cases(standalone_dir, tmp_path_factory):
    from test_c_host import Case
    tmp = tmp_path_factory.mktemp("sa_units")
    out = {}
    for name in sorted(STANDALONE_UNITS):
        case = Case(standalone_dir / f"{name}.fmu", tmp)
        case.reference = case.fmpy_outputs()
        out[name] = case
    return out


@pytest.mark.skipif(not Path("/proc/self/maps").exists(), reason="needs Linux /proc")
@pytest.mark.parametrize("name", sorted(STANDALONE_UNITS))
def test_env_i_c_host_without_python_steps_like_fmpy(c_host, c_cases, name):
    """``env -i`` (no PYTHONHOME, no PATH) and --no-python (the host fails if any
    libpython is mapped into it): the standalone FMU steps, rolls back bit for bit, and
    gives fmpy's outputs."""
    from test_c_host import ROLLBACK, STEPS, parse, run_host
    case = c_cases[name]
    result = run_host(c_host, [case], options=["--no-python"])
    assert result.returncode == 0, result.stderr[-3000:]
    assert "no libpython mapped" in result.stderr
    assert f"rollback from step {ROLLBACK} identical" in result.stderr
    got = parse(result.stdout)
    assert got.shape == (STEPS, len(case.outs))
    assert np.array_equal(got, case.reference)


def test_every_standalone_fmu_in_one_c_process_and_in_threads(c_host, c_cases):
    from test_c_host import parse, run_host
    units = [c_cases[n] for n in sorted(STANDALONE_UNITS)]
    for options in (["--no-python"], ["--no-python", "--threads"]):
        result = run_host(c_host, units, options=options)
        assert result.returncode == 0, result.stderr[-3000:]
        assert np.array_equal(parse(result.stdout), np.hstack([c.reference for c in units]))


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(STANDALONE_UNITS))
def test_twenty_of_twenty_clean_exits_without_python(c_host, c_cases, name):
    from concurrent.futures import ThreadPoolExecutor
    from test_c_host import run_host
    with ThreadPoolExecutor(max_workers=2) as pool:
        codes = list(pool.map(lambda _: run_host(c_host, [c_cases[name]],
                                                 options=["--no-python"]).returncode,
                              range(20)))
    assert codes == [0] * 20, f"{name}: exit statuses {codes}"


# ---- fmpy's simulate_fmu with steps the units cannot take ------------------------------
@pytest.fixture(scope="module")
def simulated_standalone(standalone_dir, tmp_path_factory):
    """simulate_fmu with output_interval 0, -0.2 and 1e6 (stop 2e6 s) on every standalone
    FMU, each call in a child process under a 5-s watchdog (tests/test_fmu_step_errors.py)."""
    from fmpy import extract
    from test_fmu_step_errors import HUGE, run_cases
    root = tmp_path_factory.mktemp("sa_step_errors")
    cases = []
    for name in sorted(STANDALONE_UNITS):
        unzipdir = str(extract(str(standalone_dir / f"{name}.fmu"), str(root / name)))
        for case, kwargs in (("0", {"output_interval": 0.0}),
                             ("-0.2", {"output_interval": -0.2}),
                             ("1e6", {"output_interval": HUGE, "stop_time": 2 * HUGE})):
            cases.append({"id": f"{name}/{case}", "fmu": unzipdir, "kwargs": kwargs})
    return run_cases(cases, tmp_path_factory.mktemp("sa_step_errors_runs"))


@pytest.mark.parametrize("interval", ["0", "-0.2", "1e6"])
@pytest.mark.parametrize("name", sorted(STANDALONE_UNITS))
def test_simulate_fmu_returns_at_once_with_an_error(simulated_standalone, name, interval):
    """fmpy's defaults otherwise: the call returns within 5 s, with fmi2Error from
    doStep where the unit refuses the step (every bounded unit; the fault blocks are
    static maps that take any step)."""
    from test_fmu_step_errors import ERROR, LIMIT
    res = simulated_standalone[f"{name}/{interval}"]
    assert res["outcome"] != "hung", res
    assert res["elapsed"] < LIMIT, res
    if interval == "1e6" and name in ("ActuatorFaults", "SensorFaults"):
        assert res["outcome"] == "returned" and res["rows"] == 3, res
        return
    assert res["outcome"] == "raised", res
    assert res["function"] == "fmi2DoStep" and res["status"] == ERROR, res
    assert [line for line in res["log"] if "refused" in line], res["log"][:5]
