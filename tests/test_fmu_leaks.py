"""No per-instance growth: create / step / free an FMU many times in
one process and the process must not grow.

Each FMU runs in a fresh Python (``sys.executable``) on one extracted copy, through
fmpy's ``FMU2Slave``: per cycle a new FMU2Slave (fmpy loads the library; its
``freeInstance`` unloads it again), fmi2Instantiate, fmi2SetupExperiment, enter and exit
initialisation, a few fmi2DoStep, fmi2Terminate, fmi2FreeInstance. Measured after a
warm-up (imports, first-use caches, allocator arenas) and again at the end:

* RSS, read from ``/proc/self/statm`` (resident pages x page size) after
  ``gc.collect()`` and glibc's ``malloc_trim(0)``. statm gives the *current* resident
  size; ``resource.getrusage().ru_maxrss`` is the peak, which only ever rises, so a
  transient peak during the warm-up would hide later growth up to that peak, and
  memory given back would never show. ``malloc_trim`` returns freed heap pages to the
  system, so that what is counted is memory in use rather than free memory glibc keeps.
  RSS still moves in steps from fragmentation (leak-free runs: +0.3..+2.3 MB over 1000
  cycles). The bound is the issue's: under 5 MB per 1000 cycles.
* The interpreter's allocated blocks (``sys.getallocatedblocks()``) and the number of
  gc-tracked objects: deterministic, so a leak of a few small Python objects per cycle
  shows long before it moves RSS. (The leak this issue fixed, dynamics' ``_CONSTS``
  keeping every instance's VehicleParams, was 3 objects, ~47 blocks and 3.5-5 kB per
  cycle in every FMU that integrates the model (AUVPlant, the EKFs, MPCRNN, NMPC):
  3.3-5.0 MB per 1000 cycles, at or just under the RSS bound on its own.)
* The per-process tables that could hold instances: dynamics' ``_CONSTS`` of the bundled
  package and the bridge's FMU-state table (``_auvftc_fmu_states``) end empty.

The 1000-cycle run of every FMU takes minutes (NMPC alone ~75 ms per cycle), so it is
marked ``slow``; the fast loop keeps 200 cycles of AUVPlant and MPCRNN with the bounds
scaled by 200/1000 (the RSS bound not below :data:`RSS_FLOOR`).
"""

from __future__ import annotations

import gc
import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from auvftc.fmi.build import fmu_scripts
from auvftc.model import dynamics
from auvftc.model.vehicle import load_vehicle

NAMES = sorted(s.stem for s in fmu_scripts())
MB = 2 ** 20
#: the issue's bound: RSS growth per 1000 cycles [bytes]
RSS_PER_1000 = 5 * MB
#: the least RSS bound of a shorter run: RSS moves in steps (one more 1 MiB obmalloc
#: arena or glibc heap extent from fragmentation: +0.9 MB seen once in 600 leak-free
#: AUVPlant cycles; with the compiled plant kernel loaded, one step of +2.0 to +2.4 MB
#: within cycles 30-180 in some runs and none in others, and flat afterwards: +0.04,
#: +0.02, -0.01 MB in the next three windows of 150 cycles, so a plateau, not a leak), so
#: 200 cycles cannot be held to 200/1000 of 5 MB; the allocated-block and object counts
#: below are what catch a small leak in the quick run (the 1000-cycle run keeps the
#: issue's 5 MB)
RSS_FLOOR = 3 * MB
WARMUP = 50
#: Python-level bounds per measured cycle: allocated blocks (measured without a leak:
#: -194..+208 over 950 cycles, caches settling; with the _CONSTS leak +44,600..+45,000)
#: and gc-tracked objects (measured: 0; with the leak +2850)
BLOCKS_PER_CYCLE = 5
OBJECTS_PER_CYCLE = 0.1

linux_only = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="runs auvftc's native binary (binaries/linux64)")

CHILD = """
import ctypes, gc, json, os, sys
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave

fmu, unzipdir, cycles, warmup = sys.argv[1], sys.argv[2], int(sys.argv[3]), int(sys.argv[4])
STEPS, H = 3, 0.2
trim = getattr(ctypes.CDLL(None), "malloc_trim", None)      # glibc

def measure():
    gc.collect()
    if trim is not None:
        trim(0)
    with open("/proc/self/statm") as fh:
        resident = int(fh.read().split()[1])
    return {"rss": resident * os.sysconf("SC_PAGE_SIZE"),
            "blocks": sys.getallocatedblocks(), "objects": len(gc.get_objects())}

md = read_model_description(fmu)
unzipped = extract(fmu, unzipdir)
for i in range(1, cycles + 1):
    slave = FMU2Slave(guid=md.guid, unzipDirectory=unzipped,
                      modelIdentifier=md.coSimulation.modelIdentifier, instanceName="leak")
    slave.instantiate()
    slave.setupExperiment(startTime=0.0)
    slave.enterInitializationMode()
    slave.exitInitializationMode()
    t = 0.0
    for _ in range(STEPS):
        slave.doStep(t, H)                  # fmpy raises on fmi2Discard, Error, Fatal
        t += H
    slave.terminate()
    slave.freeInstance()                    # fmpy then unloads the library
    del slave
    if i == warmup:
        before = measure()
after = measure()
aliases = sorted(n for n in sys.modules if n.startswith("auvftc_") and "." not in n)
states = sys.modules.get("_auvftc_fmu_states")
print(json.dumps({
    "before": before, "after": after, "aliases": aliases,
    "consts": {a: len(sys.modules[a + ".model.dynamics"]._CONSTS) for a in aliases
               if a + ".model.dynamics" in sys.modules},
    "states": len(states.table) if states is not None else 0}))
"""


def cycle_fmu(fmu, tmp_path, cycles: int, warmup: int = WARMUP) -> dict:
    proc = subprocess.run([sys.executable, "-c", textwrap.dedent(CHILD), str(fmu),
                           str(tmp_path / "unzipped"), str(cycles), str(warmup)],
                          capture_output=True, text=True, timeout=1800)
    assert proc.returncode == 0, (
        f"child exited with {proc.returncode}\nstdout:\n{proc.stdout[-4000:]}\n"
        f"stderr:\n{proc.stderr[-4000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def check_no_growth(name: str, report: dict, cycles: int, warmup: int = WARMUP) -> None:
    measured = cycles - warmup
    before, after = report["before"], report["after"]
    rss = after["rss"] - before["rss"]
    blocks = after["blocks"] - before["blocks"]
    objects = after["objects"] - before["objects"]
    print(f"{name}: {cycles} cycles, after {warmup}: RSS {rss / MB:+.2f} MB, "
          f"{blocks:+d} blocks, {objects:+d} objects")
    assert rss < max(RSS_PER_1000 * cycles / 1000, RSS_FLOOR), (
        f"{name}: RSS grew {rss / MB:.2f} MB over {measured} cycles")
    assert blocks < BLOCKS_PER_CYCLE * measured, (
        f"{name}: {blocks} more allocated blocks after {measured} cycles")
    assert objects < OBJECTS_PER_CYCLE * measured, (
        f"{name}: {objects} more gc-tracked objects after {measured} cycles")
    assert len(report["aliases"]) == 1, report["aliases"]
    assert all(n == 0 for n in report["consts"].values()), report["consts"]
    assert report["states"] == 0


@linux_only
@pytest.mark.parametrize("name", ["AUVPlant", "MPCRNN"])
def test_create_step_free_does_not_grow_quick(name, fmu_path, tmp_path):
    cycles = 200
    check_no_growth(name, cycle_fmu(fmu_path(name), tmp_path, cycles), cycles)


#: cycles of the long test; NMPC's one step is a cold Levenberg-Marquardt solve (30 ms,
#: 90 s for 1000 cycles), so it gets 400 (the bounds scale with the cycles measured)
LONG_CYCLES = {"NMPC": 400}


@linux_only
@pytest.mark.slow
@pytest.mark.parametrize("name", NAMES)
def test_create_step_free_does_not_grow(name, fmu_path, tmp_path):
    cycles = LONG_CYCLES.get(name, 1000)
    check_no_growth(name, cycle_fmu(fmu_path(name), tmp_path, cycles), cycles)


def test_dynamics_cache_holds_only_live_params():
    """The constants cache of the float hot path follows its params objects' lives."""
    base = load_vehicle()
    x = np.array([1.0, -2.0, 0.3, 0.8, -0.1, 0.05])
    tau = np.array([40.0, -10.0, 5.0])
    gc.collect()
    size = len(dynamics._CONSTS)
    expected = dynamics.F(base, x, tau, 0.2)
    live = base.replace(name="live")
    k = dynamics._consts(live)
    assert dynamics._consts(live) is k               # a hit: the same constants
    for i in range(200):
        # short-lived params with different values: ids are reused, and each must get
        # its own constants, never a dead object's
        p = base.replace(name=f"p{i}", M=base.M * (1.0 + i / 100))
        assert dynamics._consts(p).m11 == float(p.M[0, 0])
        del p
    gc.collect()
    assert len(dynamics._CONSTS) <= size + 2         # base (if new) and live only
    assert dynamics._consts(live) is k
    assert dynamics.F(base, x, tau, 0.2).tobytes() == expected.tobytes()
    del live, k
    gc.collect()
    assert len(dynamics._CONSTS) <= size + 1
