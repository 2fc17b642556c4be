"""The standalone C FMUs' cost (``standalone`` in bench.json): what one communication
step costs when the unit is the self-contained C FMU (``auvftc build --standalone``)
instead of the Python FMU, for every unit of
:data:`auvftc.standalone.STANDALONE_UNITS`.

``standalone.step_us`` -- one row per unit: the median wall time and the median CPU
time of one ``fmi2DoStep`` of the standalone FMU and of the Python FMU of the same unit,
both loaded with fmpy's ``FMU2Slave`` in this process and fed the same realistic input
stream (:func:`unit_inputs`: the plant's forces vary, the actuator block has a loss of
effectiveness from 1 s on, the sensor block a bias, the observer and the controller get
a moving state), and their ratios (Python over standalone). Each doStep is timed alone
(``perf_counter`` beside ``process_time``), after an untimed warm-up, with the garbage
collector off.

``standalone.instructions_per_step`` -- one row per unit: the instructions one step
executes inside the FMU, counted by ``valgrind --tool=callgrind`` (noise-free, the same
on a loaded machine): the C host tests/c/fmi2_host.c runs the standalone FMU for N
steps and for 0 steps, collection toggled on inside the FMU's ``fmi2*`` functions only
(so the host's own reading and printing is not counted), and the difference is divided
by N (instantiation and termination cancel). Without valgrind, gcc or the host's
source (an installed package has no tests/) the rows are absent and ``note`` says why.

``standalone.controller_e4_2`` -- MPCRNN's doStep on the E4.2 stream: the inputs the
controller of an E4.2 run (G5, AFT MPC-RNN + dual EKF, in process) received at each
sample, replayed into the standalone and the Python MPCRNN FMU with that variant's
parameters (its ``settings`` text), each doStep timed alone as above.

``standalone.e4_2_wall_ratio`` / ``e4_2_cpu_ratio`` -- the same E4.2 run through the
master (:func:`auvftc.bench.e4_2.bench_e4_2`) on the standalone FMUs over the Python
FMUs: both warmed up, then :data:`E42_REPEATS` runs of each, alternating, the median
run of each (wall and CPU time of the whole run, the master's Python included).
"""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import tempfile
import time
import zipfile
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from ..errors import ConfigError
from ..paths import ROOT
from .common import TS, BenchConfig, median, no_gc

__all__ = ["bench_standalone", "unit_inputs", "UNIT_PARAMETERS", "HOST_SOURCE"]

#: the plain C FMI host the instruction counts run (the tests' host)
HOST_SOURCE = ROOT / "tests" / "c" / "fmi2_host.c"

#: parameters that make each unit's stream realistic (both FMUs get the same): the
#: thruster X at 40 % effectiveness from 1 s on, a bias on the measured x from 1 s on
UNIT_PARAMETERS: dict[str, dict[str, object]] = {
    "ActuatorFaults": {"fault[1].type": "loe", "fault[1].gamma": 0.4,
                       "fault[1].onset": 1.0},
    "SensorFaults": {"fault.x.type": "bias", "fault.x.magnitude": 0.5,
                     "fault.x.onset": 1.0},
}

#: outputs that are wall-clock measurements (left out of the instruction host's output)
_TIMING_OUTPUTS = ("solve_time", "step_time")


def unit_inputs(name: str, k: int, i: int) -> float:
    """Input i of step k by the variable's name: forces (tau.*, u.*) swing +-80 N,
    effectiveness estimates stay near 1, variances >= 0, states move slowly."""
    if name.startswith(("tau", "u.")):
        return 80.0 * math.sin(0.3 * k + i)
    if name.startswith("gamma"):
        return 0.8 + 0.2 * math.cos(0.2 * k + i)
    if name.startswith("Pw_diag"):
        return 1e-4 * (1.0 + math.sin(0.2 * k + i))
    if name == "adapting":
        return 0.0
    return 0.5 * math.sin(0.1 * k + i)


def _steps(cfg: BenchConfig) -> int:
    """Timed steps per unit: a fifth of the FMU-call rounds (full 2000, --quick 600),
    at least 20."""
    return max(20, min(2000, int(cfg.fmu_rounds) // 5))


class _Stream:
    """One FMU's Real inputs, Real outputs and its input stream over ``steps`` steps."""

    def __init__(self, fmu: Path, steps: int):
        from fmpy import read_model_description
        md = read_model_description(str(fmu))
        self.md = md
        self.model_id = md.coSimulation.modelIdentifier
        self.ins = [v for v in md.modelVariables if v.causality == "input" and v.type == "Real"]
        self.outs = [v for v in md.modelVariables if v.causality == "output"
                     and v.type == "Real" and not v.name.endswith(_TIMING_OUTPUTS)]
        self.values = np.array([[unit_inputs(v.name, k, i) for i, v in enumerate(self.ins)]
                                for k in range(steps)]).reshape(steps, len(self.ins))


def _set_parameters(slave, md, parameters: Mapping[str, object]) -> None:
    by_name = {v.name: v for v in md.modelVariables}
    for name, value in parameters.items():
        var = by_name.get(name)
        if var is None:
            raise ConfigError(f"bench standalone: {md.modelName} has no parameter '{name}'")
        ref = [var.valueReference]
        if var.type == "Real":
            slave.setReal(ref, [float(value)])
        elif var.type == "Integer":
            slave.setInteger(ref, [int(value)])
        elif var.type == "Boolean":
            slave.setBoolean(ref, [bool(value)])
        else:
            slave.setString(ref, [str(value)])


def time_steps(fmu: Path, unit: str, steps: int, warmup: int) -> dict:
    """Median wall and CPU time [us] of one fmi2DoStep of ``fmu`` through fmpy's
    FMU2Slave, over ``steps`` timed steps after ``warmup`` untimed ones (the same
    stream continues: the warm-up is the stream's first steps)."""
    stream = _Stream(fmu, warmup + steps)
    names = [v.name for v in stream.ins]
    inputs = [dict(zip(names, map(float, row))) for row in stream.values]
    return _replay(fmu, UNIT_PARAMETERS.get(unit, {}), inputs, warmup)


# ---- instruction counts --------------------------------------------------------------

_COLLECTED = re.compile(r"Collected\s*:\s*(\d+)")


def _tools() -> tuple[str | None, str | None, str]:
    """(valgrind, gcc, why not) for the instruction counts."""
    valgrind = shutil.which("valgrind")
    gcc = shutil.which(os.environ.get("CC", "gcc")) or shutil.which("cc")
    if valgrind is None:
        return None, None, "valgrind not found on PATH (Debian: apt-get install valgrind)"
    if gcc is None:
        return None, None, "no C compiler (gcc) to build the C host"
    if not HOST_SOURCE.is_file():
        return None, None, f"the C host's source {HOST_SOURCE} is not there (a checkout has it)"
    return valgrind, gcc, ""


def _callgrind_instructions(valgrind: str, host: Path, unit_dir: Path, stream: _Stream,
                            guid: str, steps: int, out: Path) -> int:
    """Instructions executed inside the FMU's fmi2* functions by the host running
    ``steps`` steps (callgrind's "Collected" total)."""
    spec = [str(unit_dir), stream.model_id, guid, str(len(stream.ins)),
            *[str(v.valueReference) for v in stream.ins], str(len(stream.outs)),
            *[str(v.valueReference) for v in stream.outs]]
    stdin = "".join(" ".join(repr(float(x)) for x in stream.values[k]) + "\n"
                    for k in range(steps))
    run = subprocess.run([valgrind, "--tool=callgrind", "--toggle-collect=fmi2*",
                          f"--callgrind-out-file={out}", str(host), repr(TS), str(steps),
                          *spec], input=stdin, capture_output=True, text=True, timeout=1800)
    m = _COLLECTED.search(run.stderr)
    if run.returncode != 0 or m is None:
        raise ConfigError(f"bench standalone: the C host under callgrind failed for "
                          f"{stream.model_id} (exit {run.returncode}):\n{run.stderr[-2000:]}")
    return int(m.group(1))


def count_instructions(fmus: Mapping[str, Path], steps: int,
                       log: Callable[[str], None]) -> tuple[list[dict], str | None]:
    """``instructions_per_step`` rows (one per unit) and a note (None if measured)."""
    valgrind, gcc, why = _tools()
    if valgrind is None:
        log(f"standalone: no instruction counts: {why}")
        return [], why
    rows = []
    with tempfile.TemporaryDirectory(prefix="auvftc_bench_callgrind_") as tmp:
        host = Path(tmp) / "fmi2_host"
        build = subprocess.run([gcc, "-O1", "-o", str(host), str(HOST_SOURCE), "-ldl",
                                "-lpthread"], capture_output=True, text=True)
        if build.returncode != 0:
            raise ConfigError(f"bench standalone: compiling the C host failed:\n"
                              f"{build.stderr.strip()}")
        for unit, fmu in fmus.items():
            stream = _Stream(Path(fmu), steps)
            unit_dir = Path(tmp) / unit
            with zipfile.ZipFile(fmu) as zf:
                zf.extractall(unit_dir)
            # the stream's parameters cannot be passed to the host: its defaults run
            counts = [_callgrind_instructions(valgrind, host, unit_dir, stream, stream.md.guid,
                                              n, Path(tmp) / f"{unit}.{n}.out")
                      for n in (steps, 0)]
            per_step = (counts[0] - counts[1]) / steps
            rows.append({"unit": unit, "instructions_per_step": per_step, "steps": steps,
                         "instructions_n_steps": counts[0], "instructions_0_steps": counts[1],
                         "parameters": "defaults"})
            log(f"standalone {unit}: {per_step:,.0f} instructions per step (callgrind)")
    return rows, None


# ---- the family --------------------------------------------------------------------

def bench_standalone(cfg: BenchConfig, python_fmus: Mapping[str, Path] | None = None,
                     standalone_fmus: Mapping[str, Path] | None = None,
                     log: Callable[[str], None] | None = None) -> dict:
    """The ``standalone`` block of bench.json::

        {"units": [...], "steps": N, "warmup": W,
         "step_us": [{"unit", "standalone_wall_us", "standalone_cpu_us",
                      "python_wall_us", "python_cpu_us", "ratio_wall", "ratio_cpu", ...}],
         "instructions_per_step": [{"unit", "instructions_per_step", "steps", ...}],
         "instructions_note": None or why there are no counts}

    ``python_fmus`` / ``standalone_fmus``: unit -> FMU path; units missing from the
    first are built (:func:`auvftc.fmi.build.ensure_built`), the standalone FMUs missing
    from the second are built into a temporary folder (neither build is timed).

    plus ``"controller_e4_2"`` ({"standalone_wall_us", ..., "ratio_wall"}) and the E4.2
    master run's ``"e4_2"`` ({"python": run, "standalone": run}), ``"e4_2_wall_ratio"``
    and ``"e4_2_cpu_ratio"`` (standalone over Python; see the module docstring).
    """
    from ..standalone import STANDALONE_UNITS, build_standalone
    log = log or (lambda _msg: None)
    units = list(STANDALONE_UNITS)
    python = dict(python_fmus or {})
    missing = [u for u in units if u not in python]
    if missing:
        from ..fmi.build import ensure_built
        python.update({u: Path(p) for u, p in ensure_built(missing).items()})
    steps, warmup = _steps(cfg), max(3, int(cfg.warmup))
    with tempfile.TemporaryDirectory(prefix="auvftc_bench_standalone_") as tmp:
        standalone = dict(standalone_fmus or {})
        todo = [u for u in units if u not in standalone]
        if todo:
            built = build_standalone(todo, Path(tmp), python_fmus={u: python[u] for u in todo})
            standalone.update({p.stem: p for p in built})
        rows = []
        for unit in units:
            c = time_steps(Path(standalone[unit]), unit, steps, warmup)
            p = time_steps(Path(python[unit]), unit, steps, warmup)
            rows.append({"unit": unit, "steps": steps,
                         "standalone_wall_us": c["wall_us"], "standalone_cpu_us": c["cpu_us"],
                         "standalone_wall_p95_us": c["wall_p95_us"],
                         "python_wall_us": p["wall_us"], "python_cpu_us": p["cpu_us"],
                         "python_wall_p95_us": p["wall_p95_us"],
                         "ratio_wall": p["wall_us"] / max(1e-9, c["wall_us"]),
                         "ratio_cpu": p["cpu_us"] / max(1e-9, c["cpu_us"])})
            log(f"standalone {unit}: doStep {c['wall_us']:.1f} us (C) vs "
                f"{p['wall_us']:.1f} us (Python), x{rows[-1]['ratio_wall']:.1f}")
        counts, note = count_instructions({u: standalone[u] for u in units}, steps, log)
        ctrl = controller_e4_2(Path(python["MPCRNN"]), Path(standalone["MPCRNN"]), steps,
                               warmup)
        log(f"standalone MPCRNN on the E4.2 stream: doStep {ctrl['standalone_wall_us']:.1f} "
            f"us (C) vs {ctrl['python_wall_us']:.1f} us (Python)")
        e42 = e4_2_ratio(python, standalone, cfg.e4_2_steps, log)
    return {"units": units, "steps": steps, "warmup": warmup, "step_us": rows,
            "instructions_per_step": counts, "instructions_note": note,
            "controller_e4_2": ctrl, **e42}


#: runs of each kind of FMU in the E4.2 ratio (alternating, after one warm-up each)
E42_REPEATS = 3
#: steps of the untimed warm-up run (imports, FMU extraction)
E42_WARMUP_STEPS = 10


def e4_2_ratio(python: Mapping[str, Path], standalone: Mapping[str, Path],
               steps: int | None, log: Callable[[str], None]) -> dict:
    """The E4.2 master run on the standalone FMUs over the Python FMUs (module
    docstring): median runs and the wall and CPU ratios."""
    from .e4_2 import bench_e4_2, e4_2_fmus
    names = e4_2_fmus()
    kinds = {"python": {n: python[n] for n in names},
             "standalone": {n: standalone[n] for n in names}}
    for fmus in kinds.values():
        bench_e4_2(fmus, E42_WARMUP_STEPS, lambda _msg: None)
    runs: dict[str, list[dict]] = {k: [] for k in kinds}
    for _ in range(E42_REPEATS):
        for kind, fmus in kinds.items():
            runs[kind].append(bench_e4_2(fmus, steps, lambda _msg: None))
    best = {k: sorted(r, key=lambda run: run["wall_s"])[len(r) // 2] for k, r in runs.items()}
    out = {"e4_2": best,
           "e4_2_wall_ratio": best["standalone"]["wall_s"] / best["python"]["wall_s"],
           "e4_2_cpu_ratio": best["standalone"]["cpu_s"] / max(1e-9, best["python"]["cpu_s"])}
    log(f"E4.2 through the master, standalone over Python FMUs: wall "
        f"{out['e4_2_wall_ratio']:.3f} ({best['standalone']['wall_s']:.2f} s / "
        f"{best['python']['wall_s']:.2f} s), CPU {out['e4_2_cpu_ratio']:.3f}")
    return out


def e4_2_controller_stream(steps: int) -> tuple[dict, list[dict[str, float]]]:
    """The E4.2 controller's parameters (the AFT MPC-RNN variant's ``model`` and
    ``settings``) and, per sample, the inputs it received in an in-process E4.2 run (G5,
    no drift; d_hat is 0: this variant's observer has no drift states)."""
    import dataclasses
    from ..experiments.experiment import RunSpec, run_in_process, unit_specs
    from ..experiments.scenario import load_scenario
    from .common import E42_CASE, E42_VARIANT, scenario_variant
    scn = load_scenario("e4_2")
    scn = dataclasses.replace(scn, T=max(steps, 1) * scn.Ts)
    v = scenario_variant(scn, E42_VARIANT, "MPCRNN", "DualEKF")
    spec = RunSpec(E42_CASE, scn.cases[E42_CASE], 0.0, v, scn.seed)
    cols = run_in_process(scn, spec)
    names = [f"x_hat.{n}" for n in ("x", "y", "psi", "u", "v", "r")] + \
        [f"gamma_hat[{i}]" for i in (1, 2, 3)] + [f"Pw_diag[{i}]" for i in (1, 2, 3)]
    inputs = [{n: float(cols[f"observer.{n}"][k]) for n in names}
              | {"adapting": float(cols["observer.adapting"][k])} for k in range(scn.steps)]
    params = next(u.parameters for u in unit_specs(scn, spec, {n: Path(n) for n in
                  ("AUVPlant", "ActuatorFaults", "DualEKF", "MPCRNN")})
                  if u.name == "controller")
    return dict(params), inputs


def controller_e4_2(python_fmu: Path, standalone_fmu: Path, steps: int, warmup: int) -> dict:
    """MPCRNN's doStep on the E4.2 stream, standalone and Python (module docstring)."""
    params, inputs = e4_2_controller_stream(warmup + steps)
    row = {}
    for kind, fmu in (("standalone", standalone_fmu), ("python", python_fmu)):
        t = _replay(fmu, params, inputs, warmup)
        row.update({f"{kind}_wall_us": t["wall_us"], f"{kind}_cpu_us": t["cpu_us"],
                    f"{kind}_wall_p95_us": t["wall_p95_us"]})
    row["steps"] = len(inputs) - warmup
    row["ratio_wall"] = row["python_wall_us"] / max(1e-9, row["standalone_wall_us"])
    row["ratio_cpu"] = row["python_cpu_us"] / max(1e-9, row["standalone_cpu_us"])
    return row


def _replay(fmu: Path, params: Mapping[str, object], inputs: list[dict[str, float]],
            warmup: int) -> dict:
    """Median wall and CPU time [us] of one doStep of ``fmu`` given ``inputs`` per step
    (after ``warmup`` untimed steps)."""
    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave
    md = read_model_description(str(fmu))
    by_name = {v.name: v for v in md.modelVariables}
    reals = [n for n in inputs[0] if by_name[n].type == "Real"]
    bools = [n for n in inputs[0] if by_name[n].type == "Boolean"]
    unzip = extract(str(fmu), tempfile.mkdtemp(prefix="auvftc_bench_e42_"))
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzip,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="e42")
    wall, cpu = [], []
    try:
        slave.instantiate(loggingOn=False)
        slave.setupExperiment(startTime=0.0)
        slave.enterInitializationMode()
        _set_parameters(slave, md, params)
        slave.exitInitializationMode()
        real_refs = [by_name[n].valueReference for n in reals]
        bool_refs = [by_name[n].valueReference for n in bools]
        pc, pt = time.perf_counter, time.process_time
        with no_gc():
            for k, values in enumerate(inputs):
                slave.setReal(real_refs, [values[n] for n in reals])
                if bool_refs:
                    slave.setBoolean(bool_refs, [values[n] > 0.5 for n in bools])
                t0, c0 = pc(), pt()
                slave.doStep(currentCommunicationPoint=k * TS, communicationStepSize=TS)
                t1, c1 = pc(), pt()
                if k >= warmup:
                    wall.append(t1 - t0)
                    cpu.append(c1 - c0)
        outs = [v.valueReference for v in md.modelVariables
                if v.causality == "output" and v.type == "Real"]
        if not all(math.isfinite(v) for v in slave.getReal(outs)):
            raise ConfigError(f"bench standalone: {fmu.name} gave non-finite outputs")
        slave.terminate()
    finally:
        slave.freeInstance()
        shutil.rmtree(unzip, ignore_errors=True)
    return {"wall_us": median(np.asarray(wall) * 1e6), "cpu_us": median(np.asarray(cpu) * 1e6),
            "wall_p95_us": float(np.percentile(np.asarray(wall) * 1e6, 95))}
