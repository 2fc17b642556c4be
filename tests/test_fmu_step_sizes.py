"""Any communication step (SPEC §10): the discrete FMUs keep their own sample
clock, every FMU declares the same DefaultExperiment, and a doStep does bounded work.

The discrete units (observers, controllers) sample at t0 + k Ts whatever the host's
steps. A doStep over [t, t + h) takes every sample instant inside it, in order, with the
inputs set before that doStep held, and publishes the outputs of the last one; a step
without a sample instant holds the outputs. So, after any step, the outputs are those of
the last sample taken, ``sample_count`` - 1, and must be bit for bit the outputs of the
reference run (h = Ts, one sample per step) after that many samples, provided every
sample saw the same inputs in both runs.

Which samples see which inputs: a sample sees the inputs the host set before the doStep
that holds it, i.e. the input signal at that step's start. With h = Ts / 10 and h = Ts
that is the signal at the sample instant itself; with h = 3 Ts all three samples of a
step see the signal at the first one; in the irregular sequence, the signal at the start
of whichever step holds the sample. In :func:`test_outputs_do_not_depend_on_the_step_size`
the signal changes only every third sample instant (t = 0, 3 Ts, 6 Ts, ...) and the
irregular sequence starts a step exactly at each of those instants, so every sample sees
the same inputs in all four runs and all of them are compared with one reference run;
:func:`test_samples_of_one_step_use_the_inputs_held_over_it` lifts that restriction
(the signal changes at every sample instant, steps straddle them) by driving the
reference with the inputs each sample of the irregular run actually saw.

With h > Ts only the last sample of each step is visible; the comparison is then, per
step, of that sample's outputs (``sample_count`` tells which sample it is; that count is
itself checked against the number of sample instants in [t0, t + h), counted in exact
rational arithmetic).
"""

from __future__ import annotations

import math
import time
import tomllib
from fractions import Fraction

import numpy as np
import pytest

from auvftc.controllers import CONTROLLERS
from auvftc.fmi.build import fmu_scripts
from auvftc.fmi.host import ERROR, OK, FMUInstance
from auvftc.fmi.slave import DEFAULT_EXPERIMENT, DEFAULT_STEP_SIZE, DEFAULT_STOP_TIME
from auvftc.model.plant import MAX_SUBSTEPS
from auvftc.model.vehicle import load_vehicle
from auvftc.observers import OBSERVER_KINDS
from auvftc.paths import SCENARIOS_DIR

DISCRETE = ["KalmanFilter", "ExtendedKalmanFilter", "DualEKF", "MPCRNN", "NMPC", "LinearMPC"]
NAMES = [s.stem for s in fmu_scripts()]
TIMING = ("solve_time", "step_time")                  # wall-clock times: never comparable
TS = 0.2                                               # every unit's default Ts
TS_EXACT = Fraction("0.2")
#: one block of the irregular sequence: 9 Ts long, starting a step at 0, 3 Ts and 6 Ts
#: (where the block inputs change) and nowhere else on a sample instant except 2 Ts;
#: [1.1, 1.2) holds no sample instant; [0.6, 1.1) holds three, [1.33, 1.8) two
IRREGULAR_BLOCK = ("0.07", "0.33", "0.2", "0.5", "0.1", "0.13", "0.47")
#: steps that straddle sample instants and change length all the time (sums to 27 Ts)
STRADDLING = ("0.07", "0.33", "0.25", "0.5", "0.13", "0.57", "0.05", "0.9", "0.11", "0.39",
              "0.6", "0.03", "0.37", "1.1")
SEQUENCES = {
    "Ts/10": [TS / 10] * 270,
    "Ts": [TS] * 27,
    "3Ts": [3 * TS] * 9,
    "irregular": [float(h) for h in IRREGULAR_BLOCK * 3],
}
EXACT = {"Ts/10": [Fraction(1, 50)] * 270, "Ts": [TS_EXACT] * 27,
         "3Ts": [3 * TS_EXACT] * 9,
         "irregular": [Fraction(h) for h in IRREGULAR_BLOCK * 3]}


def io(inst):
    md = inst.model_description
    ins = [v.name for v in md.modelVariables if v.causality == "input"]
    outs = [v.name for v in md.modelVariables if v.causality == "output"
            and not v.name.endswith(TIMING)]
    return ins, outs


def signal(names, j):
    """Finite, unit-appropriate input values number j (deterministic)."""
    out = {}
    for i, n in enumerate(names):
        if n.startswith(("tau", "u.")):
            out[n] = 60.0 * math.sin(0.7 * j + i)
        elif n.startswith("gamma"):
            out[n] = 0.9 + 0.1 * math.cos(0.5 * j + i)
        elif n.startswith("Pw_diag"):              # variances of gamma_hat: >= 0
            out[n] = 1e-4 * (1.0 + math.sin(0.5 * j + i))
        else:
            out[n] = 0.4 * math.sin(0.3 * j + i)
    return out


def instants_before(end: Fraction, t0: Fraction = Fraction(0)) -> int:
    """Number of sample instants t0 + k Ts (k >= 0) in [t0, end), exactly."""
    return max(0, math.ceil((end - t0) / TS_EXACT))


def run(inst, steps, inputs_for):
    """Steps ``inst`` from t = 0; before each step sets ``inputs_for(i, t)`` (i: step
    number, t: its start). Returns one (sample_count, outputs) row per step, after it."""
    _, outs = io(inst)
    rows = []
    for i, h in enumerate(steps):
        inst.set(inputs_for(i, inst.time))
        assert inst.do_step(h) == OK, inst.messages()
        values = inst.get(outs)
        rows.append((values[outs.index("sample_count")], values))
    return rows


@pytest.fixture
def make(fmu_path):
    made = []

    def new(name, params=None, start_time=0.0):
        inst = FMUInstance(fmu_path(name), f"{name}_{len(made)}")
        made.append(inst)
        assert inst.initialize(params or {}, start_time=start_time) == OK, inst.messages()
        return inst
    yield new
    for inst in made:
        inst.terminate()


def test_default_experiment_and_variable_step_flag_in_every_fmu(fmu_path):
    from fmpy import read_model_description
    # one step size for all: the default Ts of every observer and controller settings type
    settings_types = [OBSERVER_KINDS[k][1] for k in OBSERVER_KINDS] + \
        [CONTROLLERS[k][1] for k in CONTROLLERS]
    assert {t().Ts for t in settings_types} == {DEFAULT_STEP_SIZE} == {TS}
    # stopTime: the default scenario's length
    default = tomllib.loads((SCENARIOS_DIR / "default.toml").read_text())
    assert default["T"] == DEFAULT_STOP_TIME == 60.0
    assert DEFAULT_EXPERIMENT.start_time == 0.0
    assert set(DISCRETE) < set(NAMES) and len(NAMES) == 9
    for name in NAMES:
        md = read_model_description(str(fmu_path(name)))
        ex = md.defaultExperiment
        assert ex is not None, name
        assert (float(ex.startTime), float(ex.stopTime), float(ex.stepSize)) == (
            0.0, 60.0, TS), name
        assert md.coSimulation.canHandleVariableCommunicationStepSize, name


@pytest.mark.parametrize("name", DISCRETE)
def test_outputs_do_not_depend_on_the_step_size(make, name):
    """Bitwise the same outputs for h = Ts/10, Ts, 3 Ts and an irregular sequence, and
    as many samples as sample instants passed."""
    ins = io(make(name))[0]

    def block_inputs(_i, t):           # changes only at t = 3 j Ts (j = 0, 1, ...)
        return signal(ins, math.floor(t / (3 * TS) + 1e-6))

    runs = {label: run(make(name), steps, block_inputs) for label, steps in SEQUENCES.items()}
    ref = [None] + [values for _, values in runs["Ts"]]   # ref[c]: after c samples
    assert [c for c, _ in runs["Ts"]] == list(range(1, 28))
    for label, rows in runs.items():
        ends = [sum(EXACT[label][:i + 1]) for i in range(len(rows))]
        assert ends[-1] == 27 * TS_EXACT
        counts = [c for c, _ in rows]
        # the number of samples taken = the number of sample instants in [0, t + h)
        assert counts == [instants_before(e) for e in ends], label
        for i, (c, values) in enumerate(rows):
            # the outputs after a step are those of its last sample, c - 1 (held when the
            # step holds no sample instant), bit for bit those of the reference run
            assert values == ref[c], (label, i, c)
        visible = sorted(set(counts))
        if label in ("Ts/10", "Ts"):
            assert visible == list(range(1, 28))         # every sample seen
        elif label == "3Ts":
            assert visible == list(range(3, 28, 3))      # the last of each step
    # the irregular run has steps with no sample instant (outputs held) and with several
    irregular = [c for c, _ in runs["irregular"]]
    steps_taken = [b - a for a, b in zip([0] + irregular, irregular)]
    assert 0 in steps_taken and max(steps_taken) == 3


@pytest.mark.parametrize("name", DISCRETE)
def test_samples_of_one_step_use_the_inputs_held_over_it(make, name):
    """Inputs that change at every sample instant, steps that straddle instants: each
    sample of a step uses the inputs set before that step. The reference (h = Ts) is fed,
    for sample k, the inputs sample k saw in the straddling run."""
    ins = io(make(name))[0]
    steps = [Fraction(h) for h in STRADDLING]
    assert sum(steps) == 27 * TS_EXACT

    def per_sample(_i, t):             # the signal changes at every sample instant
        return signal(ins, math.floor(t / TS + 1e-6))

    rows = run(make(name), [float(h) for h in steps], per_sample)
    # the inputs sample k saw: the signal at the start of the step holding t_k
    seen, start = {}, Fraction(0)
    for h in steps:
        for k in range(instants_before(start), instants_before(start + h)):
            seen[k] = math.floor(start / TS_EXACT)
        start += h
    assert sorted(seen) == list(range(27))
    assert any(seen[k] != k for k in seen)               # some samples saw older inputs
    ref = [None] + [v for _, v in run(make(name), [TS] * 27,
                                      lambda i, _t: signal(ins, seen[i]))]
    ends = [sum(steps[:i + 1]) for i in range(len(steps))]
    assert [c for c, _ in rows] == [instants_before(e) for e in ends]
    for i, (c, values) in enumerate(rows):
        assert values == ref[c], (i, c)


@pytest.mark.parametrize("start_time", [0.0, 0.3])
def test_samples_follow_the_start_time_and_controllers_see_their_instants(make, start_time):
    """Sample k is at startTime + k Ts: the count follows it, and a controller evaluates
    its reference at the sample instants, not at the communication points."""
    t0 = Fraction(str(start_time))
    steps = [Fraction(h) for h in STRADDLING[:8]]
    fmu = make("MPCRNN", {"qp_backend": "osqp"}, start_time=start_time)
    cls, settings_cls = CONTROLLERS["mpc"]
    ctrl = cls(load_vehicle(), settings_cls.from_dict({"qp_backend": "osqp"}))
    expected, end = [], t0
    for h in steps:
        assert fmu.do_step(float(h)) == OK, fmu.messages()
        end += h
        c = instants_before(end, t0)
        while len(expected) < c:                # the library controller, sample by sample
            k = len(expected)
            out = ctrl.step(np.zeros(6), np.ones(3), start_time + k * TS,
                            d_hat=(0.0, 0.0, 0.0))
            expected.append(out.tau_cmd.tolist())
        assert fmu.get(["sample_count"]) == [c]
        assert fmu.get(["tau_cmd.X", "tau_cmd.Y", "tau_cmd.N"]) == expected[c - 1]


@pytest.mark.parametrize("name", DISCRETE)
def test_huge_step_is_refused_quickly_naming_max_substeps(make, name):
    inst = make(name)
    ins, outs = io(inst)
    inst.set(signal(ins, 0))
    assert inst.do_step(TS) == OK
    before = inst.get(outs)
    started = time.perf_counter()
    status = inst.do_step(1e9)
    elapsed = time.perf_counter() - started
    assert status == ERROR and elapsed < 1.0, (status, elapsed)   # fmi2Error, not Discard
    assert any("max_substeps" in m and str(MAX_SUBSTEPS) in m for m in inst.messages())
    assert inst.get(outs) == before                      # nothing taken
    assert inst.do_step(TS) == OK and inst.get(["sample_count"]) == [2]


def test_max_substeps_parameter_bounds_the_samples_of_one_step(make, fmu_path):
    inst = make("ExtendedKalmanFilter", {"max_substeps": 2})
    assert inst.get(["max_substeps"]) == [2]
    assert inst.do_step(3 * TS) == ERROR                   # 3 samples > 2
    assert any("'max_substeps' = 2" in m for m in inst.messages())
    assert inst.get(["sample_count"]) == [0]
    assert inst.do_step(2 * TS) == OK and inst.get(["sample_count"]) == [2]
    for bad in (0, -5):
        bad_inst = FMUInstance(fmu_path("NMPC"), "bad")
        try:
            bad_inst.initialize({"max_substeps": bad})
            assert any("max_substeps" in m for m in bad_inst.messages()), bad
            assert bad_inst.do_step(TS) == ERROR
        finally:
            bad_inst.terminate()


def test_a_host_out_of_step_is_warned_and_no_sample_is_repeated_or_skipped(make):
    inst = make("KalmanFilter")
    ins, outs = io(inst)
    inst.set(signal(ins, 0))
    assert inst.do_step(TS, 0.0) == OK
    held = inst.get(outs)
    assert inst.do_step(TS, 0.0) == OK                   # the same interval again
    assert inst.get(outs) == held                        # sample 0 is not taken twice
    assert inst.do_step(TS, 1.0) == OK                   # a jump ahead: 1 ... 5 caught up
    assert inst.get(["sample_count"]) == [6]
    warnings = [r.message for r in inst.log
                if r.status == 1 and "currentCommunicationPoint" in r.message]
    assert len(warnings) == 2


def test_fmpy_simulate_fmu_uses_the_default_experiment_and_any_step(fmu_path):
    from fmpy import simulate_fmu
    path = str(fmu_path("KalmanFilter"))
    result = simulate_fmu(path, output=["sample_count"])       # the DefaultExperiment
    assert len(result) == 301 and result["time"][-1] == pytest.approx(60.0)
    assert result["sample_count"][-1] == 300
    # fmpy's communication step for co-simulation is the output interval: here Ts / 4;
    # outputs change at the first communication point after each sample instant
    fine = simulate_fmu(path, stop_time=3.0, output_interval=0.05, output=["sample_count"])
    assert fine["sample_count"].tolist() == [0] + [math.ceil(n / 4) for n in range(1, 61)]
