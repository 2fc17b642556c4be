"""Open-loop demo: the AUVPlant and ActuatorFaults FMUs wired through fmpy.

A constant command [4, 4, 0] (SPEC §7's u(0)) drives the plant for 20 s; an LOE fault
G5 = diag(0.25, 0.5, 0.75) starts at t = 10 s. Writes ``DIR/demo.csv`` and prints the
final state. It exercises the real FMUs before the closed-loop master exists.
"""

from __future__ import annotations

import csv
import math
from pathlib import Path

from ..fmi.build import ensure_built
from ..model.dynamics import INPUT_NAMES, STATE_NAMES
from ..errors import ConfigError
from ..fmi.host import OK, FMUInstance
from .results import prepare_output_dir

TS = 0.2
T_END = 20.0
U0 = (4.0, 4.0, 0.0)
G5 = (0.25, 0.5, 0.75)


def run_demo(out: Path, force: bool = False) -> Path:
    """Run the demo into ``out`` (refuses an existing non-empty folder unless force)."""
    fmus = ensure_built(["AUVPlant", "ActuatorFaults"])
    plant = FMUInstance(fmus["AUVPlant"], "plant")
    faults = FMUInstance(fmus["ActuatorFaults"], "faults")
    fault_params = {}
    for i, g in enumerate(G5, start=1):
        fault_params.update({f"fault[{i}].type": "loe", f"fault[{i}].gamma": g,
                             f"fault[{i}].onset": 10.0})
    plant.initialize({"seed": 1})
    faults.initialize(fault_params)
    true_names = [f"eta.{n}" for n in STATE_NAMES[:3]] + [f"nu.{n}" for n in STATE_NAMES[3:]]
    meas_names = [f"y.{n}" for n in STATE_NAMES]
    rows = []
    steps = round(T_END / TS)
    for k in range(steps + 1):
        t = k * TS
        row = {"t": t, **dict(zip(true_names, plant.get(true_names))),
               **dict(zip(meas_names, plant.get(meas_names)))}
        if k == steps:
            rows.append(row)
            break
        faults.set({f"tau_cmd.{n}": u for n, u in zip(INPUT_NAMES, U0)})
        if faults.do_step(TS, t) != OK:
            raise ConfigError("ActuatorFaults FMU: " + "; ".join(faults.messages()))
        applied = faults.get([f"tau.{n}" for n in INPUT_NAMES])
        row.update({f"tau.{n}": a for n, a in zip(INPUT_NAMES, applied)})
        plant.set({f"tau.{n}": a for n, a in zip(INPUT_NAMES, applied)})
        if plant.do_step(TS, t) != OK:
            raise ConfigError("AUVPlant FMU: " + "; ".join(plant.messages()))
        rows.append(row)
    plant.terminate()
    faults.terminate()
    with prepare_output_dir(out, force) as tmp:
        fields = list(rows[0].keys() | set().union(*rows))
        fields = ["t"] + sorted(f for f in fields if f != "t")
        with (tmp / "demo.csv").open("w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=fields, restval=math.nan)
            writer.writeheader()
            writer.writerows(rows)
    final = rows[-1]
    print(f"open-loop demo: {steps} steps of {TS} s through fmpy (AUVPlant + ActuatorFaults, "
          "LOE G5 from t = 10 s)")
    print("final true state: " + ", ".join(f"{n} = {final[n]:+.4f}" for n in true_names))
    print(f"wrote {out / 'demo.csv'}")
    return out / "demo.csv"
