"""The master's compiled loop (auvftc.fmi.loop, master_loop.c) against the Python loop of
Master.step, its oracle: the same closed loop of real FMUs (Python and standalone) recorded
by both must be equal bit for bit, for Gauss-Seidel and Jacobi, with Real, Integer and
Boolean connections; a unit that refuses a step stops both with the same error."""

from __future__ import annotations

import numpy as np
import pytest

from auvftc.errors import SolverError
from auvftc.fmi.master import Master, UnitSpec, expand_connection

from test_cosim import connections, io_tables, loop_units


def loop_connections(fmu_path):
    outs, ins = io_tables(fmu_path)
    # the Boolean 'adapting' of the dual EKF into the controller: a Boolean connection
    return connections(outs, ins) + expand_connection(
        "observer.adapting", "controller.adapting", outs, ins)


def adapting_units(fmu_path):
    """loop_units with change-triggered forgetting in the dual EKF: its Boolean
    'adapting' is true in the initial fast phase, so the Boolean connection carries 1."""
    units = loop_units(fmu_path)
    units[2] = UnitSpec("observer", units[2].fmu, {"settings": 'forgetting = "change_triggered"'})
    return units


def record(units, conns, kernel, steps, algorithm="gauss-seidel", progress=None):
    with Master(units, conns, 0.2, algorithm=algorithm, kernel=kernel) as master:
        note = master.loop_note
        rec = master.run(steps, progress)
        # a single Python step after the run continues from where the run left off
        after = {unit: dict(zip(master.outputs[unit], values))
                 for unit, values in master.step().items()}
    return rec, after, note


#: outputs that are wall-clock readings (the units' own step timers), not results
CLOCKS = ("step_time", "solve_time")


def assert_same_records(a, b):
    assert a.keys() == b.keys()
    for unit in a:
        assert a[unit].keys() == b[unit].keys(), unit
        for var in a[unit]:
            if var in CLOCKS:
                continue
            np.testing.assert_array_equal(a[unit][var], b[unit][var], err_msg=f"{unit}.{var}")


@pytest.mark.parametrize("algorithm", ["gauss-seidel", "jacobi"])
def test_compiled_loop_records_what_the_python_loop_records(fmu_path, algorithm):
    units, conns = adapting_units(fmu_path), loop_connections(fmu_path)
    fast, fast_after, note = record(units, conns, "fast", 40, algorithm)
    ref, ref_after, ref_note = record(units, conns, "reference", 40, algorithm)
    assert "master_loop" in note and ref_note == "kernel = 'reference'"
    assert_same_records(fast, ref)
    assert_same_after(fast_after, ref_after)
    # the loop moved: the plant left its start, the Integer and Boolean outputs were
    # recorded as they are (the sample counter, the adapting flag on)
    assert np.ptp(fast["plant"]["eta.x"]) > 0.1
    first = int(algorithm != "jacobi")     # Jacobi records the values before the step
    np.testing.assert_array_equal(fast["controller"]["sample_count"],
                                  np.arange(first, first + 40))
    assert fast["observer"]["adapting"][1 - first:].min() == 1.0


def test_compiled_loop_on_the_standalone_fmus_equals_the_python_loop(fmu_path, standalone_dir):
    units = [UnitSpec(u.name, standalone_dir / u.fmu.name, u.parameters)
             for u in loop_units(fmu_path)[:3]]
    units.append(UnitSpec("controller", standalone_dir / "MPCRNN.fmu",
                          {"settings": 'preset = "E3.1"'}))
    conns = loop_connections(fmu_path)
    fast, fast_after, _ = record(units, conns, "fast", 60)
    ref, ref_after, _ = record(units, conns, "reference", 60)
    assert_same_records(fast, ref)
    assert_same_after(fast_after, ref_after)


def assert_same_after(a, b):
    """Master.step's records after the runs: equal but for the clocks."""
    assert a.keys() == b.keys()
    for unit in a:
        assert {k: v for k, v in a[unit].items() if k not in CLOCKS} == \
            {k: v for k, v in b[unit].items() if k not in CLOCKS}, unit


def test_progress_is_reported_in_chunks_and_the_records_do_not_change(fmu_path):
    units, conns = loop_units(fmu_path), loop_connections(fmu_path)
    seen: list[int] = []
    chunked, _, _ = record(units, conns, "fast", 2 * Master.PROGRESS_CHUNK + 7,
                           progress=seen.append)
    whole, _, _ = record(units, conns, "fast", 2 * Master.PROGRESS_CHUNK + 7)
    assert seen == [Master.PROGRESS_CHUNK, 2 * Master.PROGRESS_CHUNK,
                    2 * Master.PROGRESS_CHUNK + 7]
    assert_same_records(chunked, whole)


def test_a_refused_step_stops_both_loops_with_the_same_error(fmu_path):
    # the plant needs 200 RK4 steps of 1 ms for h = 0.2 s but may take 10: fmi2Error
    units = loop_units(fmu_path)
    units[0] = UnitSpec("plant", units[0].fmu, {**units[0].parameters,
                                                "max_step": 0.001, "max_substeps": 10})
    conns = loop_connections(fmu_path)
    messages = {}
    for kernel in ("fast", "reference"):
        with Master(units, conns, 0.2, kernel=kernel) as master:
            with pytest.raises(SolverError) as info:
                master.run(5)
            messages[kernel] = str(info.value)
            assert master.k == 0
    assert messages["fast"] == messages["reference"]
    assert "unit 'plant' answered error to doStep at t = 0 s" in messages["fast"]
    assert "max_substeps" in messages["fast"]
