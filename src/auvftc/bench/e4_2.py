"""E4.2 wall time (``e4_2``, ``e4_2_wall_s``, ``e4_2_steps`` in bench.json): one run
(case G5, no drift, AFT MPC-RNN + dual EKF, 4 FMUs) through the fmpy master,
:func:`auvftc.experiments.experiment.run_fmu` (FMUs from
:func:`auvftc.fmi.build.ensure_built`; the build is not part of the wall time), its time
split into setup, controller, observer and plant + faults + master, and the FMI calls
the master makes per step.

``kernel`` is one flag for the whole run: the controller's, the dual EKF's and the
plant's ``kernel`` (:data:`KERNEL_UNITS`), each an FMU parameter."""

from __future__ import annotations

import dataclasses
import time
from pathlib import Path
from typing import Callable, Mapping

import numpy as np

from .common import E42_CASE, E42_VARIANT, median, scenario_variant
from .fmu import plant_step_ms

__all__ = ["e4_2_fmus", "bench_e4_2", "KERNEL_UNITS"]

#: the units whose ``kernel`` parameter ``bench_e4_2(kernel=...)`` sets (the fault unit
#: keeps its default: the scenario has no setting for it, and its map is a few µs)
KERNEL_UNITS = ("controller", "observer", "plant")


def e4_2_fmus() -> list[str]:
    """Names of the four FMUs of the E4.2 run (plant, faults, observer, controller)."""
    from ..experiments.scenario import FAULTS_FMU, PLANT_FMU, load_scenario
    v = scenario_variant(load_scenario("e4_2"), E42_VARIANT, "MPCRNN", "DualEKF")
    return sorted({PLANT_FMU, FAULTS_FMU, v.observer, v.controller})


def bench_e4_2(fmus: Mapping[str, Path], steps: int | None,
               log: Callable[[str], None], kernel: str | None = None) -> dict:
    """One E4.2 run (G5, no drift, AFT MPC-RNN + dual EKF) through the fmpy master;
    ``kernel`` ("reference" / "fast") overrides the ``kernel`` of the controller, the
    observer and the plant (:data:`KERNEL_UNITS`; FMU parameters), None keeps their
    defaults. Wall time and the process's CPU time (the FMUs run in it)."""
    from ..experiments.experiment import RunSpec, run_fmu
    from ..experiments.scenario import load_scenario
    scn = load_scenario("e4_2")
    if steps is not None and steps != scn.steps:
        scn = dataclasses.replace(scn, T=steps * scn.Ts)
    v = scenario_variant(scn, E42_VARIANT, "MPCRNN", "DualEKF")
    if kernel is not None:
        v = dataclasses.replace(v, controller_settings={**dict(v.controller_settings),
                                                        "kernel": kernel},
                                observer_settings={**dict(v.observer_settings),
                                                   "kernel": kernel})
        scn = dataclasses.replace(scn, plant={**dict(scn.plant), "kernel": kernel})
    spec = RunSpec(E42_CASE, scn.cases[E42_CASE], 0.0, v, scn.seed)
    # (steps done, time): the master reports progress every few steps (its compiled
    # loop runs them in chunks), so a step's time is a chunk's over its steps
    stamps: list[tuple[int, float]] = []
    pc = time.perf_counter
    c0 = time.process_time()
    t0 = pc()
    cols = run_fmu(scn, spec, fmus, progress=lambda i: stamps.append((i, pc())))
    wall = pc() - t0
    cpu = time.process_time() - c0
    ctrl = np.asarray(cols["controller.solve_time"])
    obs = np.asarray(cols["observer.step_time"])
    done = np.array([i for i, _ in stamps], dtype=float)
    at = np.array([t for _, t in stamps])
    per_step = float(np.median(np.diff(at) / np.diff(done))) if len(stamps) > 1 else wall
    setup = max(0.0, at[0] - t0 - per_step * done[0]) if stamps else 0.0
    stepping = at[-1] - at[0] + per_step * done[0] if stamps else wall
    fallbacks = int(np.sum(np.asarray(cols.get("controller.fallback", [0])) > 0.5))
    calls = _fmi_calls_per_step(fmus, spec, scn)
    plant_ms = plant_step_ms(scn, min(200, scn.steps), kernel)
    out = {"wall_s": wall, "cpu_s": cpu, "kernel": kernel or "default",
           "kernel_units": list(KERNEL_UNITS) if kernel is not None else [],
           "steps": scn.steps,
           "case": E42_CASE, "variant": v.name,
           "fmus": 4, "setup_s": setup, "stepping_s": stepping,
           "teardown_s": max(0.0, wall - setup - stepping),
           "per_step_ms_median": per_step * 1e3,
           "controller_ms_median": median(ctrl * 1e3),
           "observer_ms_median": median(obs * 1e3),
           "controller_s_total": float(ctrl.sum()), "observer_s_total": float(obs.sum()),
           "plant_faults_master_s_total": max(0.0, stepping - float(ctrl.sum())
                                              - float(obs.sum())),
           "controller_fallbacks": fallbacks,
           "fmi_calls_per_step": calls,
           "plant_step_ms_in_process": plant_ms}
    log(f"E4.2 through the master (kernel {kernel or 'default'}): {scn.steps} steps, "
        f"{wall:.2f} s wall, {cpu:.2f} s CPU")
    return out


def _fmi_calls_per_step(fmus: Mapping[str, Path], spec, scn) -> int:
    """FMI calls the master makes per communication step (:class:`auvftc.fmi.master.
    Master`): per unit one doStep, one getReal, one getInteger if it has Integer outputs
    and one getBoolean if it has Boolean outputs (each with all the value references of
    its type), and one setReal / setInteger / setBoolean per type of its connected
    inputs (the connections of :func:`auvftc.experiments.experiment.loop_connections`)."""
    from fmpy import read_model_description
    from ..experiments.experiment import loop_connections, model_io
    from ..experiments.scenario import FAULTS_FMU, PLANT_FMU
    files = {"plant": PLANT_FMU, "faults": FAULTS_FMU, "observer": spec.variant.observer,
             "controller": spec.variant.controller}
    types = {}
    n = 0
    for unit, name in files.items():
        md = read_model_description(str(fmus[name]))
        types[unit] = {v.name: v.type for v in md.modelVariables}
        outs = {v.type for v in md.modelVariables if v.causality == "output"}
        n += 2 + ("Integer" in outs) + ("Boolean" in outs)
    conns = loop_connections(scn, spec, model_io(fmus, spec))
    n += len({(c.dst_unit, types[c.dst_unit][c.dst_var]) for c in conns})
    return n
