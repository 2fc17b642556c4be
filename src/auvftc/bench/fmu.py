"""The FMI layer's cost (``fmu_overhead`` in bench.json) and the in-process plant step
the E4.2 run's time split uses.

FMU call overhead: setReal (3 values) / doStep / getReal (3 values) rounds on the
trivial ActuatorFaults unit through :class:`auvftc.fmi.host.FMUInstance` (fmpy).
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from ..errors import ConfigError
from .common import TS, median, no_gc, p95, to_ms

__all__ = ["bench_fmu_calls", "plant_step_ms"]


def bench_fmu_calls(fmu: Path, rounds: int) -> dict:
    """setReal(3) / doStep / getReal(3) rounds on ActuatorFaults through fmpy [us]."""
    from ..fmi.host import OK, FMUInstance
    inst = FMUInstance(fmu, "bench", logging_on=False)
    try:
        inst.initialize({})
        ins = [inst.vr(f"tau_cmd.{n}") for n in ("X", "Y", "N")]
        outs = [inst.vr(f"tau.{n}") for n in ("X", "Y", "N")]
        st, dt, gt = [], [], []
        pc = time.perf_counter
        values = [10.0, -20.0, 3.0]
        with no_gc():
            for k in range(rounds):
                t0 = pc()
                inst.set_reals(ins, values)
                t1 = pc()
                status = inst.do_step(TS, k * TS)
                t2 = pc()
                inst.get_reals(outs)
                t3 = pc()
                if status != OK:
                    raise ConfigError(f"{fmu.name} answered status {status} to doStep")
                st.append(t1 - t0)
                dt.append(t2 - t1)
                gt.append(t3 - t2)
    finally:
        inst.terminate()
    rnd = np.add(np.add(st, dt), gt) * 1e6
    return {"unit": fmu.stem, "rounds": int(rounds), "calls_per_round": 3,
            "set_real_us": median(np.asarray(st) * 1e6),
            "do_step_us": median(np.asarray(dt) * 1e6),
            "get_real_us": median(np.asarray(gt) * 1e6), "round_us": median(rnd),
            "round_p95_us": p95(rnd), "per_call_us": median(rnd) / 3.0}


def plant_step_ms(scn, steps: int, kernel: str | None = None) -> float:
    """Median in-process Plant.step [ms] (RK4, 0.01 s substeps, noise; ``kernel`` the
    plant's, None its default), for the split of the master's time."""
    from ..model.plant import Plant, PlantConfig
    from ..model.vehicle import load_vehicle
    extra = {} if kernel is None else {"kernel": kernel}
    plant = Plant(load_vehicle(scn.plant_model),
                  PlantConfig(x0=scn.x0, seed=scn.seed, drift_bound=scn.drift_bound, **extra))
    tau = np.array([10.0, 5.0, 1.0])
    times = []
    pc = time.perf_counter
    with no_gc():
        for _ in range(max(1, steps)):
            t0 = pc()
            plant.step(tau, scn.Ts)
            times.append(pc() - t0)
    return median(to_ms(times))
