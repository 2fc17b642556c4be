"""Full FMU state (docs/interop.md): fmi2GetFMUstate/fmi2SetFMUstate hold the whole internal state
(covariances, warm starts, caches, random generators), so a rollback master works:
save at t, run 10 s, restore, run again -> identical outputs."""

import copy
import math
import pickle

import numpy as np
import pytest
from fmpy.fmi1 import FMICallException

from auvftc.fmi.master import Master, UnitSpec, expand_connection
from auvftc.fmi.binder import SettingsBinder
from auvftc.fmi.state import STATE_MAGIC, FMUState, restore_into
from auvftc.fmi.host import DISCARD, ERROR, OK, FMUInstance
from auvftc.experiments.scenario import DEFAULT_CONNECTIONS

TS = 0.2
TIMING = ("solve_time", "step_time")


def io_tables(fmus):
    from fmpy import read_model_description
    outs, ins = {}, {}
    for unit, path in fmus.items():
        md = read_model_description(str(path))
        outs[unit] = [v.name for v in md.modelVariables if v.causality == "output"]
        ins[unit] = [v.name for v in md.modelVariables if v.causality == "input"]
    return outs, ins


def make_master(fmu_path, observer, controller, controller_settings, observer_settings=""):
    files = {"plant": fmu_path("AUVPlant"), "faults": fmu_path("ActuatorFaults"),
             "observer": fmu_path(observer), "controller": fmu_path(controller)}
    outs, ins = io_tables(files)
    conns = []
    for src, dst, delayed in DEFAULT_CONNECTIONS:
        conns += expand_connection(src, dst, outs, ins, delayed)
    faults = {}
    for i, g in enumerate((0.25, 0.5, 0.75), start=1):
        faults.update({f"fault[{i}].type": "loe", f"fault[{i}].gamma": g,
                       f"fault[{i}].onset": 3.0})
    units = [
        # drift and process noise on: three random streams whose generator state matters
        UnitSpec("plant", files["plant"], {"seed": 7, "drift_sigma": 1.0,
                                           "process_std.X": 2.0, "process_std.N": 0.5}),
        UnitSpec("faults", files["faults"], faults),
        UnitSpec("observer", files["observer"], {"settings": observer_settings}),
        UnitSpec("controller", files["controller"], {"settings": controller_settings}),
    ]
    return Master(units, conns, TS)


def snapshot(master, serialise=False):
    """Every unit's FMU state plus the master's own bookkeeping (what a rollback master
    keeps)."""
    states = {}
    for name, inst in master.units.items():
        state = inst.slave.getFMUstate()
        if serialise:
            blob = inst.slave.serializeFMUstate(state)
            inst.slave.freeFMUstate(state)
            state = blob
        states[name] = state
    return states, copy.deepcopy((master._latest, master._latest_all, master.k, master.t))


def restore(master, saved, serialised=False):
    states, book = saved
    for name, inst in master.units.items():
        state = states[name]
        if serialised:
            state = inst.slave.deSerializeFMUstate(state)
        inst.slave.setFMUstate(state)
        if serialised:
            inst.slave.freeFMUstate(state)
    master._latest, master._latest_all, master.k, master.t = copy.deepcopy(book)


def record(master, steps):
    rows = []
    for _ in range(steps):
        rec = master.step()
        rows.append({f"{u}.{n}": v for u, values in rec.items()
                     for n, v in zip(master.outputs[u], values) if not n.endswith(TIMING)})
    return rows


LOOPS = [
    ("DualEKF", "MPCRNN", 'preset = "E4"\nqp_backend = "rnn"'),
    ("ExtendedKalmanFilter", "MPCRNN", 'preset = "E4"\nqp_backend = "osqp"'),
    ("DualEKF", "NMPC", 'preset = "E3.1"\nN = 10\nNu = 3'),
    ("KalmanFilter", "LinearMPC", 'preset = "E3.1"'),
]


@pytest.mark.parametrize("observer, controller, settings", LOOPS,
                         ids=[f"{o}+{c}" for o, c, _ in LOOPS])
def test_rollback_master_reproduces_the_closed_loop(fmu_path, observer, controller, settings):
    master = make_master(fmu_path, observer, controller, settings)
    try:
        record(master, 25)                                  # to t = 5 s (fault at 3 s)
        saved = snapshot(master)
        first = record(master, 50)                          # 10 s
        restore(master, saved)
        again = record(master, 50)
        assert again == first                               # bitwise, every output
        blobs = snapshot(master, serialise=False)           # states can be taken repeatedly
        restore(master, saved)                              # and one state set twice
        assert record(master, 50) == first
        restore(master, blobs)
    finally:
        master.close()
    # the window really moved: the plant's measurement noise and the estimates changed
    assert first[0]["plant.y.x"] != first[-1]["plant.y.x"]
    if observer == "DualEKF":
        # the effectiveness estimate was moving (the fault is on from t = 3 s)
        assert first[-1]["observer.gamma_hat[1]"] != first[0]["observer.gamma_hat[1]"]


def test_serialised_states_roll_back_too(fmu_path):
    master = make_master(fmu_path, "DualEKF", "MPCRNN", 'preset = "E4"\nqp_backend = "rnn"')
    try:
        record(master, 20)
        saved = snapshot(master, serialise=True)
        assert all(isinstance(b, (bytes, bytearray)) and bytes(b).startswith(STATE_MAGIC)
                   for b in saved[0].values())
        first = record(master, 50)
        restore(master, saved, serialised=True)
        assert record(master, 50) == first
    finally:
        master.close()


@pytest.fixture
def unit(fmu_path):
    made = []

    def make(name, params=None):
        inst = FMUInstance(fmu_path(name), f"{name}{len(made)}")
        assert inst.initialize(params or {}) == OK
        made.append(inst)
        return inst
    yield make
    for inst in made:
        inst.terminate()


def _drive(inst, k0, k1):
    out = []
    for k in range(k0, k1):
        inst.set({"y.x": 0.1 * k, "y.psi": 0.2, "u.X": 10.0 * math.sin(k)})
        assert inst.do_step(TS, k * TS) == OK
        out.append(inst.get(["x_hat.x", "x_hat.u", "P_diag[1]", "gamma_hat[1]"]))
    return out


def test_state_holds_covariances_not_only_variables(unit):
    obs = unit("DualEKF")
    _drive(obs, 0, 5)
    state = obs.slave.getFMUstate()
    first = _drive(obs, 5, 15)
    obs.slave.setFMUstate(state)
    # the registered outputs are back at their values at the save ...
    assert obs.get(["x_hat.x"])[0] != first[-1][0]
    # ... and so is the filter inside: the same inputs give the same estimates
    assert _drive(obs, 5, 15) == first
    obs.slave.freeFMUstate(state)


def _status(call, *args) -> int:
    """The fmi2Status of an fmpy call (fmpy raises on anything worse than a warning)."""
    try:
        call(*args)
    except FMICallException as exc:
        return exc.status
    return OK


def test_foreign_corrupt_and_hostile_states_are_refused(unit, tmp_path):
    plant, obs = unit("AUVPlant"), unit("DualEKF")
    _drive(obs, 0, 3)
    good = obs.slave.getFMUstate()
    before = obs.get(["x_hat.x", "P_diag[1]"])
    # a state of another unit type
    plant_state = plant.slave.getFMUstate()
    assert _status(obs.slave.setFMUstate, plant_state) == ERROR     # refused at once
    assert obs.do_step(TS, 0.6) in (DISCARD, ERROR)
    assert any("belongs to unit 'AUVPlant'" in m for m in obs.messages())
    assert obs.get(["x_hat.x", "P_diag[1]"]) == before       # left as it was
    # corrupt bytes and a pickle that would run a command: refused, nothing executed
    marker = tmp_path / "pwned"

    class Evil:
        def __reduce__(self):
            import os
            return (os.system, (f"touch {marker}",))
    # a state serialised before the package layout by layer (version 1): refused
    old_version = b"AUVFTC-FMUSTATE-1\nDualEKF\n" + bytes(obs.slave.serializeFMUstate(good))[
        len(STATE_MAGIC) + len(b"DualEKF\n"):]
    assert STATE_MAGIC == b"AUVFTC-FMUSTATE-2\n"
    # bytes without the current header are refused when deserialised ...
    for blob in (b"garbage", old_version):
        assert _status(obs.slave.deSerializeFMUstate, blob) == ERROR
        assert "the bytes are not a serialised auvftc FMU state" in obs.messages()[-1]
    # ... a pickle that cannot be used when it is set; the unit then discards its steps
    for blob in (STATE_MAGIC + b"DualEKF\n" + b"\x80\x05junk",
                 STATE_MAGIC + b"DualEKF\n" + pickle.dumps(Evil())):
        state = obs.slave.deSerializeFMUstate(blob)
        assert _status(obs.slave.setFMUstate, state) == ERROR
        obs.slave.freeFMUstate(state)
        assert obs.do_step(TS, 0.6) in (DISCARD, ERROR)
        assert any("fmi2SetFMUstate refused" in m for m in obs.messages())
    assert not marker.exists()
    assert any("may not refer to posix.system" in m or "may not refer to os.system" in m
               for m in obs.messages())
    # a valid state makes the unit usable again
    obs.slave.setFMUstate(good)
    assert obs.get(["x_hat.x", "P_diag[1]"]) == before
    assert obs.do_step(TS, 0.6) == OK
    for s, owner in ((good, obs), (plant_state, plant)):
        owner.slave.freeFMUstate(s)


def test_capability_flags_are_declared(fmu_path):
    from fmpy import read_model_description
    from auvftc.fmi.build import fmu_scripts
    for script in fmu_scripts():
        cs = read_model_description(str(fmu_path(script.stem))).coSimulation
        assert cs.canGetAndSetFMUstate and cs.canSerializeFMUstate, script.stem


def test_restore_into_keeps_identity_of_closed_over_objects():
    arr, lst, table = np.zeros(3), [np.ones(2), "a"], {"k": np.zeros(2), "gone": 1}
    getter = lambda: float(arr[1])                                     # noqa: E731
    saved = copy.deepcopy((np.array([1.0, 2.0, 3.0]), [np.array([5.0, 6.0]), "b"],
                           {"k": np.array([7.0, 8.0]), "new": 2}))
    assert restore_into(arr, saved[0]) is arr and getter() == 2.0
    inner = lst[0]
    assert restore_into(lst, saved[1]) is lst and lst[0] is inner and lst[1] == "b"
    k = table["k"]
    assert restore_into(table, saved[2]) is table and table["k"] is k
    assert table == {"k": k, "new": 2} and k.tolist() == [7.0, 8.0]
    # a differently shaped array or another type is replaced
    assert restore_into(np.zeros(2), saved[0]) is saved[0]
    assert SettingsBinder._state_in_place
    assert repr(FMUState("AUVPlant", b"xy")).startswith("FMUState('AUVPlant', 2 bytes")
