"""The fault blocks' fast path is the standalone C fault cores (docs/performance.md, "The
compiled fast path"; src/auvftc/standalone/c/faults_core_lib.c,
auvftc.model.kernel.faults_core): one ctypes call per step, equal to the Python reference
(auvftc.model.faults.apply_faults / effectiveness, auvftc.model.sensor_faults.
apply_sensor_faults: the oracle) to the last bit over long seeded random schedules of
every fault kind and over the E4.2 and e5_sensor cases; the same refusals with the same
messages; picklable as the structs' bytes (the FMUs' state), continuing on the reference
path when a restored state finds no library.
"""

from __future__ import annotations

import io
import math
import shutil
import subprocess
import warnings

import numpy as np
import pytest

from auvftc import clib
from auvftc.errors import ConfigError, InputError
from auvftc.experiments.scenario import load_scenario
from auvftc.fmi.state import _StatePickler, _StateUnpickler
from auvftc.model import sensor_faults as sfm
from auvftc.model.disturbances import MEAS_STD_THESIS
from auvftc.model.faults import (FAULT_TYPES, HARDOVER_SIDES, ActuatorFault,
                                 ActuatorFaultMap, apply_faults, effectiveness, loe_faults)
from auvftc.model.kernel import faults_core
from auvftc.model.vehicle import load_vehicle

from test_standalone_cores import fmu_config_error, load_fmu_class

LIMITS = (np.array([-400.0, -350.0, -100.0]), np.array([400.0, 300.0, 120.0]))


def bits(a) -> bytes:
    return np.asarray(a, dtype=np.float64).tobytes()


def af_pair(faults, tau_min, tau_max):
    fast = ActuatorFaultMap(faults, tau_min, tau_max)
    ref = ActuatorFaultMap(faults, tau_min, tau_max, kernel="reference")
    assert fast.kernel == "fast" and ref.kernel == "reference", fast.kernel_note
    assert isinstance(fast._core, faults_core.ActuatorFaultsCore) and ref._core is None
    return fast, ref


def sf_pair(faults, meas_std, seed):
    fast = sfm.SensorFaultMap(faults, meas_std, seed)
    ref = sfm.SensorFaultMap(faults, meas_std, seed, kernel="reference")
    assert fast.kernel == "fast" and ref.kernel == "reference", fast.kernel_note
    assert isinstance(fast._core, faults_core.SensorFaultsCore) and ref._core is None
    return fast, ref


def same_sensor_state(a: sfm.SensorFaultState, b: sfm.SensorFaultState) -> bool:
    return (bits(a.held) == bits(b.held) and (a.frozen == b.frozen).all()
            and a.rngs == b.rngs)


def random_actuator_fault(rng, i, tau_min, tau_max, Ts) -> ActuatorFault:
    kind = FAULT_TYPES[rng.integers(len(FAULT_TYPES))]
    # onsets on the step grid (the tolerance decides them) or anywhere, abrupt or ramped
    onset = float(rng.integers(0, 300)) * Ts if rng.random() < 0.5 else rng.uniform(0, 60)
    ramp = 0.0 if rng.random() < 0.4 else float(rng.choice([rng.uniform(0, 20), 1e-12]))
    gamma = float(rng.choice([rng.uniform(1e-6, 1.0), 1.0]))
    return ActuatorFault(type=kind, gamma=gamma if kind == "loe" else float(rng.random()),
                         lock_value=float(rng.uniform(tau_min[i], tau_max[i])),
                         hardover=HARDOVER_SIDES[rng.integers(2)], onset=onset, ramp=ramp)


@pytest.mark.parametrize("seed", range(6))
def test_actuator_faults_fast_equals_reference_on_random_schedules(seed):
    rng = np.random.default_rng(1000 + seed)
    Ts = 0.2
    tau_min, tau_max = LIMITS
    for _schedule in range(4):
        faults = tuple(random_actuator_fault(rng, i, tau_min, tau_max, Ts) for i in range(3))
        fast, ref = af_pair(faults, tau_min, tau_max)
        t = 0.0
        for k in range(1500):
            tau_cmd = rng.normal(size=3) * [300.0, 250.0, 80.0] * (10.0 if k % 97 == 0 else 1)
            tau_f, g_f = fast.step(tau_cmd, t)
            tau_r, g_r = ref.step(tau_cmd, t)
            assert bits(tau_f) == bits(tau_r) and bits(g_f) == bits(g_r), (k, faults)
            # the reference block is the library functions
            assert bits(tau_r) == bits(apply_faults(tau_cmd, t, faults, tau_min, tau_max))
            assert bits(g_r) == bits(effectiveness(t, faults))
            # a host accumulates t (onsets then fall near, not on, the grid); some steps
            # are uneven
            t += Ts if k % 13 else rng.uniform(0.001, 0.5)


def test_actuator_faults_reach_every_kind_fully_developed():
    """The random schedules above are not vacuous: each kind's fully developed value."""
    tau_min, tau_max = LIMITS
    faults = (ActuatorFault("loe", gamma=0.25, onset=1.0, ramp=2.0),
              ActuatorFault("lock", lock_value=-50.0, onset=0.0),
              ActuatorFault("hardover", hardover="min", onset=3.0, ramp=1.0))
    fast, _ref = af_pair(faults, tau_min, tau_max)
    tau, gamma = fast.step([100.0, 100.0, 10.0], 10.0)
    assert tau.tolist() == [25.0, -50.0, -100.0] and gamma.tolist() == [0.25, 0.0, 0.0]
    tau, gamma = fast.step([100.0, 100.0, 10.0], 2.0)      # half way through the ramp
    assert tau.tolist() == [62.5, -50.0, 10.0] and gamma.tolist() == [0.625, 0.0, 1.0]
    fl = ActuatorFaultMap((ActuatorFault("float", onset=0.5), ActuatorFault(),
                           ActuatorFault("hardover", onset=0.5)), tau_min, tau_max)
    assert fl.step([7.0, 7.0, 7.0], 0.5 - 1e-10)[0].tolist() == [0.0, 7.0, 120.0]


@pytest.mark.parametrize("case", sorted(load_scenario("e4_2").cases))
def test_actuator_faults_e4_2_cases(case):
    scn = load_scenario("e4_2")
    params = load_vehicle()
    faults = loe_faults(scn.cases[case], scn.onset, scn.ramp)
    fast, ref = af_pair(faults, params.tau_min, params.tau_max)
    rng = np.random.default_rng(42)
    t = 0.0
    for k in range(int(round(scn.T / scn.Ts))):
        tau_cmd = rng.uniform(params.tau_min, params.tau_max)
        out_f, out_r = fast.step(tau_cmd, t), ref.step(tau_cmd, t)
        assert bits(out_f[0]) == bits(out_r[0]) and bits(out_f[1]) == bits(out_r[1]), k
        t += scn.Ts
    assert bits(out_f[1]) == bits(np.asarray(scn.cases[case], dtype=float))


def random_sensor_fault(rng, Ts) -> sfm.SensorFault:
    kind = sfm.SENSOR_FAULT_TYPES[rng.integers(len(sfm.SENSOR_FAULT_TYPES))]
    onset = float(rng.integers(0, 200)) * Ts if rng.random() < 0.5 else rng.uniform(0, 40)
    duration = math.inf if rng.random() < 0.4 else float(rng.uniform(0.05, 30.0))
    magnitude = {"noise": rng.uniform(1.0, 20.0), "outlier": rng.uniform(0.0, 5.0)}.get(
        kind, rng.normal() * 2.0)
    return sfm.SensorFault(type=kind, onset=onset, magnitude=float(magnitude),
                           rate=float(rng.choice([rng.random(), 0.0, 1.0])),
                           duration=duration)


@pytest.mark.parametrize("seed", [0, 1, 77, 2**31 + 5, 2**32 - 1])
def test_sensor_faults_fast_equals_reference_on_random_schedules(seed):
    rng = np.random.default_rng(seed % 1000)
    Ts = 0.2
    meas_std = np.array(MEAS_STD_THESIS) * rng.uniform(0.5, 3.0, size=6)
    for _schedule in range(3):
        faults = tuple(random_sensor_fault(rng, Ts) for _ in range(6))
        fast, ref = sf_pair(faults, meas_std, seed)
        assert same_sensor_state(fast.state(), ref.state())
        t = 0.0
        n_active = 0
        for k in range(1500):
            y_true = rng.normal(size=6) * [50, 50, 3, 1, 1, 0.3]
            y_f, f_f, a_f = fast.step(y_true, t)
            y_r, f_r, a_r = ref.step(y_true, t)
            assert bits(y_f) == bits(y_r) and bits(f_f) == bits(f_r), (k, faults)
            assert a_f.dtype == bool and (a_f == a_r).all(), k
            n_active += int(a_f.sum())
            t += Ts if k % 17 else rng.uniform(0.001, 0.6)
        # the held values, the frozen flags and the streams' positions are the same
        assert same_sensor_state(fast.state(), ref.state())
        assert n_active > 0


def test_sensor_faults_each_kind_moves_the_streams_alike():
    """A schedule with every kind at once, long enough that freeze repeats (a later
    fault of the channel freezes anew) and the outlier and noise draws run for long."""
    faults = (sfm.SensorFault("freeze", onset=0.0, duration=0.6),
              sfm.SensorFault("noise", onset=1.0, magnitude=4.0),
              sfm.SensorFault("outlier", magnitude=2.0, rate=0.3),
              sfm.SensorFault("drift", onset=3.3, magnitude=-0.01, duration=50.0),
              sfm.SensorFault("bias", onset=0.2, magnitude=0.5, duration=0.2),
              sfm.SensorFault())
    fast, ref = sf_pair(faults, MEAS_STD_THESIS, 9)
    t, hits = 0.0, 0
    for k in range(3000):
        y_true = np.full(6, math.sin(0.1 * k))
        if k == 1500:                   # the freeze channel's fault again
            t = 0.0
        y_f, f_f, _ = fast.step(y_true, t)
        y_r, f_r, _ = ref.step(y_true, t)
        assert bits(y_f) == bits(y_r) and bits(f_f) == bits(f_r), k
        hits += f_f[2] != 0.0
        t += 0.2
    assert 600 < hits < 1200                    # rate 0.3 of 3000 samples
    assert same_sensor_state(fast.state(), ref.state())


#: the e5_sensor cases with a fault on a state channel, what the C core steps (a case
#: with faults on the aiding channels only runs the Python reference on both kernels:
#: tests/test_aiding_faults.py compares those with the standalone FMU's C)
E5_STATE_CASES = sorted(c for c, faults in load_scenario("e5_sensor").sensor_cases.items()
                        if any(f.type != "none" for f in faults[:6]))


@pytest.mark.parametrize("case", E5_STATE_CASES)
@pytest.mark.parametrize("seed", [1, 2, 20])
def test_sensor_faults_e5_sensor_cases(case, seed):
    scn = load_scenario("e5_sensor")
    faults = scn.sensor_cases[case]
    fast, ref = sf_pair(faults, MEAS_STD_THESIS, seed)
    rng = np.random.default_rng(seed)
    t = 0.0
    active = 0
    for k in range(int(round(scn.T / scn.Ts))):
        y_true = rng.normal(size=6) * [20, 20, 1, 1, 0.5, 0.2]
        y_f, f_f, a_f = fast.step(y_true, t)
        y_r, f_r, a_r = ref.step(y_true, t)
        assert bits(y_f) == bits(y_r) and bits(f_f) == bits(f_r) and (a_f == a_r).all(), k
        active += int(a_f.any())
        t += scn.Ts
    assert active > 0 and same_sensor_state(fast.state(), ref.state())


def test_kernel_notes_name_the_library():
    af, _ = af_pair(tuple(ActuatorFault() for _ in range(3)), *LIMITS)
    sf, _ = sf_pair(tuple(sfm.SensorFault() for _ in range(6)), MEAS_STD_THESIS, 0)
    for block in (af, sf):
        assert "faults_core_lib-" in block.kernel_note and ".so" in block.kernel_note
    ref = ActuatorFaultMap(af.faults, *LIMITS, kernel="reference")
    assert ref.kernel_note == "kernel = 'reference'"


def test_outputs_are_fresh_copies():
    faults = (ActuatorFault("loe", gamma=0.5), ActuatorFault(), ActuatorFault())
    fast, _ = af_pair(faults, *LIMITS)
    tau, gamma = fast.step([10.0, 20.0, 30.0], 1.0)
    fast.step([1.0, 2.0, 3.0], 1.0)
    assert tau.tolist() == [5.0, 20.0, 30.0] and gamma.tolist() == [0.5, 1.0, 1.0]
    sf, _ = sf_pair((sfm.SensorFault("bias", magnitude=1.0),) + (sfm.SensorFault(),) * 5,
                    MEAS_STD_THESIS, 0)
    y, f, active = sf.step(np.zeros(6), 0.0)
    sf.step(np.ones(6), 0.2)
    assert y.tolist() == [1.0] + [0.0] * 5 and f[0] == 1.0 and active.tolist()[0]


def _pickled(obj):
    buf = io.BytesIO()
    _StatePickler(buf, None).dump(obj)
    return _StateUnpickler(io.BytesIO(buf.getvalue()), None).load()


NOISY = (sfm.SensorFault("noise", magnitude=3.0), sfm.SensorFault("outlier", magnitude=1.0,
                                                                   rate=0.5),
         sfm.SensorFault("freeze", onset=1.0), sfm.SensorFault("drift", magnitude=0.1),
         sfm.SensorFault("bias", magnitude=-0.2), sfm.SensorFault())


def test_blocks_pickle_and_continue_identically():
    """The blocks are part of the FMUs' states (auvftc.fmi.state): a core pickles as its
    struct's bytes, and the copy continues bit for bit."""
    af, af_ref = af_pair((ActuatorFault("loe", gamma=0.3, onset=2.0, ramp=4.0),
                          ActuatorFault("lock", lock_value=12.0, onset=1.0),
                          ActuatorFault("hardover", onset=5.0)), *LIMITS)
    sf, sf_ref = sf_pair(NOISY, MEAS_STD_THESIS, 123)
    rng = np.random.default_rng(5)
    for k in range(30):
        af.step(rng.normal(size=3) * 100, 0.2 * k)
        y = rng.normal(size=6)
        sf.step(y, 0.2 * k)
        sf_ref.step(y, 0.2 * k)
    af_copy, sf_copy = _pickled(af), _pickled(sf)
    assert af_copy.kernel == sf_copy.kernel == "fast"
    assert af_copy._core._ptrs is None and sf_copy._core._ptrs is None
    assert same_sensor_state(sf_copy.state(), sf.state())
    for k in range(30, 90):
        tau_cmd, y = rng.normal(size=3) * 100, rng.normal(size=6)
        outs = [b.step(tau_cmd, 0.2 * k) for b in (af, af_copy, af_ref)]
        assert len({bits(o[0]) + bits(o[1]) for o in outs}) == 1, k
        outs = [b.step(y, 0.2 * k) for b in (sf, sf_copy, sf_ref)]
        assert len({bits(o[0]) + bits(o[1]) for o in outs}) == 1, k


def test_restored_state_without_the_library_continues_on_the_reference(monkeypatch):
    """A state restored where the core's library cannot be had: the block warns once
    and continues on the reference path from the core's streams and frozen values."""
    sf, _ = sf_pair(NOISY, MEAS_STD_THESIS, 31)
    af, _ = af_pair((ActuatorFault("loe", gamma=0.3, onset=2.0, ramp=4.0),
                     ActuatorFault(), ActuatorFault("float", onset=3.0)), *LIMITS)
    rng = np.random.default_rng(8)
    for k in range(25):
        sf.step(rng.normal(size=6), 0.2 * k)
    sf_copy, af_copy = _pickled(sf), _pickled(af)
    monkeypatch.setattr(faults_core, "load_function",
                        lambda *_a: (None, "no C compiler found (test)"))
    monkeypatch.setattr(clib, "_WARNED", set())
    y, tau_cmd = rng.normal(size=6), np.array([100.0, -20.0, 5.0])
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        out_copy = sf_copy.step(y, 5.0)
        af_out = af_copy.step(tau_cmd, 4.0)
    assert len([w for w in caught if issubclass(w.category, clib.KernelFallbackWarning)]) == 2
    for copy in (sf_copy, af_copy):
        assert copy.kernel == "reference" and copy._core is None
        assert "no C compiler found (test)" in copy.kernel_note
    monkeypatch.undo()
    out = sf.step(y, 5.0)
    assert bits(out_copy[0]) == bits(out[0])
    assert bits(af_out[0]) == bits(af.step(tau_cmd, 4.0)[0])
    for k in range(26, 80):
        y = rng.normal(size=6)
        a, b = sf.step(y, 0.2 * k), sf_copy.step(y, 0.2 * k)
        assert bits(a[0]) == bits(b[0]) and (a[2] == b[2]).all(), k
    assert same_sensor_state(sf.state(), sf_copy.state())


def test_no_compiler_falls_back_to_the_reference(no_compiler):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        af = ActuatorFaultMap((ActuatorFault("loe", gamma=0.5),) * 3, *LIMITS)
        sf = sfm.SensorFaultMap(NOISY, MEAS_STD_THESIS, 4)
    messages = [str(w.message) for w in caught
                if issubclass(w.category, clib.KernelFallbackWarning)]
    assert any("actuator fault core" in m for m in messages)
    assert any("sensor fault core" in m for m in messages)
    for block in (af, sf):
        assert block.kernel == "reference" and "no C compiler" in block.kernel_note
    ref = sfm.SensorFaultMap(NOISY, MEAS_STD_THESIS, 4, kernel="reference")
    for k in range(20):
        y = np.full(6, 0.1 * k)
        assert bits(sf.step(y, 0.2 * k)[0]) == bits(ref.step(y, 0.2 * k)[0])
    assert af.step([2.0, 4.0, 6.0], 0.0)[0].tolist() == [1.0, 2.0, 3.0]
    assert not no_compiler.exists()


def test_a_seed_beyond_32_bits_runs_the_reference_without_a_warning():
    with warnings.catch_warnings():
        warnings.simplefilter("error", clib.KernelFallbackWarning)   # not a fallback
        sf = sfm.SensorFaultMap(NOISY, MEAS_STD_THESIS, 2**32)
    assert sf.kernel == "reference" and "32-bit" in sf.kernel_note
    ref = sfm.SensorFaultMap(NOISY, MEAS_STD_THESIS, 2**32, kernel="reference")
    for k in range(10):
        assert bits(sf.step(np.ones(6), 0.2 * k)[0]) == bits(ref.step(np.ones(6), 0.2 * k)[0])


def _error(make):
    try:
        make()
    except Exception as exc:        # noqa: BLE001 - the kind is what is compared
        return type(exc), str(exc)
    return None


AF_BAD_CONFIG = {
    "kernel": lambda k: ActuatorFaultMap((ActuatorFault(),) * 3, *LIMITS, kernel="c"),
    "two_faults": lambda k: ActuatorFaultMap((ActuatorFault(),) * 2, *LIMITS, kernel=k),
    "limits_order": lambda k: ActuatorFaultMap((ActuatorFault(),) * 3, [0, 0, 0],
                                               [1, -1, 1], kernel=k),
    "limit_nan": lambda k: ActuatorFaultMap((ActuatorFault(),) * 3, [0, 0, math.nan],
                                            [1, 1, 1], kernel=k),
    "limit_shape": lambda k: ActuatorFaultMap((ActuatorFault(),) * 3, [0, 0], [1, 1],
                                              kernel=k),
    "lock_outside": lambda k: ActuatorFaultMap(
        (ActuatorFault(), ActuatorFault("lock", lock_value=301.0), ActuatorFault()),
        *LIMITS, kernel=k),
}
SF_BAD_CONFIG = {
    "kernel": lambda k: sfm.SensorFaultMap(NOISY, MEAS_STD_THESIS, 0, kernel="C"),
    "five_faults": lambda k: sfm.SensorFaultMap(NOISY[:5], MEAS_STD_THESIS, 0, kernel=k),
    "meas_std_negative": lambda k: sfm.SensorFaultMap(
        NOISY, [0.1, 0.1, -0.01, 0.1, 0.1, 0.1], 0, kernel=k),
    "meas_std_nan": lambda k: sfm.SensorFaultMap(
        NOISY, [0.1, 0.1, 0.1, 0.1, 0.1, math.nan], 0, kernel=k),
    "meas_std_shape": lambda k: sfm.SensorFaultMap(NOISY, [0.1] * 5, 0, kernel=k),
}


@pytest.mark.parametrize("case", sorted(AF_BAD_CONFIG) + sorted(SF_BAD_CONFIG))
def test_bad_configurations_give_the_reference_errors(case):
    make = AF_BAD_CONFIG.get(case) or SF_BAD_CONFIG[case]
    fast, ref = _error(lambda: make("fast")), _error(lambda: make("reference"))
    assert fast is not None and fast == ref and issubclass(fast[0], ConfigError), fast


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_bad_inputs_give_the_reference_errors_and_keep_the_state():
    af, af_ref = af_pair((ActuatorFault("loe", gamma=0.5, onset=1.0),) * 3, *LIMITS)
    for tau_cmd in ([0.0, math.nan, 0.0], [math.inf, 0.0, 0.0], [0.0, 0.0, -math.inf],
                    [1.0, 2.0], [[1.0, 2.0, 3.0]]):
        fast, ref = (_error(lambda b=b: b.step(tau_cmd, 2.0)) for b in (af, af_ref))
        assert fast is not None and fast == ref and fast[0] is InputError, (tau_cmd, fast)
    assert _error(lambda: af.step([0.0, math.nan, 0.0], 0.0))[1] == \
        "input 'tau_cmd.Y' = nan is not finite"

    sf, sf_ref = sf_pair(NOISY, MEAS_STD_THESIS, 3)
    sf.step(np.ones(6), 1.2)
    sf_ref.step(np.ones(6), 1.2)
    before = sf._core.__getstate__()["state"]
    for y in ([0.0] * 5 + [math.nan], [math.inf] + [0.0] * 5, [1.0] * 7):
        fast, ref = (_error(lambda b=b: b.step(y, 1.4)) for b in (sf, sf_ref))
        assert fast is not None and fast == ref and fast[0] is InputError, (y, fast)
    assert sf._core.__getstate__()["state"] == before
    assert same_sensor_state(sf.state(), sf_ref.state())

    # a faulty measurement that overflows: the FMU's ConfigError, the core unchanged
    huge = (sfm.SensorFault("bias", magnitude=1e308),) + (sfm.SensorFault(),) * 5
    sf, sf_ref = sf_pair(huge, MEAS_STD_THESIS, 3)
    assert sf.step(np.full(6, -1e308), 0.0)[0][0] == 0.0
    sf_ref.step(np.full(6, -1e308), 0.0)
    before = sf._core.__getstate__()["state"]
    fast, ref = (_error(lambda b=b: b.step(np.full(6, 1e308), 0.2)) for b in (sf, sf_ref))
    assert fast == ref and fast[0] is ConfigError and "not finite at t = 0.2" in fast[1]
    assert sf._core.__getstate__()["state"] == before


@pytest.mark.parametrize("name", ["ActuatorFaults", "SensorFaults"])
def test_fmu_kernel_parameter(name):
    """The FMUs expose kernel as AUVPlant does: fast by default (the core), reference on
    request, a bad value refused with check_choice's message; both give the same bits."""
    Slave = load_fmu_class(name)
    slaves = {}
    for kernel in ("fast", "reference"):
        s = Slave(instance_name="t", resources=None)
        assert s.kernel == "fast"
        s.kernel = kernel
        if name == "ActuatorFaults":
            s.types[:] = ["loe", "lock", "hardover"]
            s.gamma[0], s.lock_value[1], s.onset[:], s.ramp[0] = 0.4, 50.0, 1.0, 3.0
        else:
            s.types[:] = ["bias", "noise", "outlier", "freeze", "drift", "none"]
            s.magnitude[:] = [0.5, 3.0, 1.0, 0.0, 0.01, 0.0]
            s.rate[2], s.seed = 0.4, 2**32 - 3
        assert fmu_config_error(s) == ""
        assert s.block.kernel == kernel
        slaves[kernel] = s
    outs = {"ActuatorFaults": ("tau", "gamma_true"), "SensorFaults": ("y", "signal")}[name]
    inp = "tau_cmd" if name == "ActuatorFaults" else "y_true"
    rng = np.random.default_rng(2)
    for k in range(200):
        u = rng.normal(size=getattr(slaves["fast"], inp).shape) * 50
        for s in slaves.values():
            getattr(s, inp)[:] = u
            s.step(0.2 * k, 0.2)
        for attr in outs:
            assert bits(getattr(slaves["fast"], attr)) == \
                bits(getattr(slaves["reference"], attr)), (k, attr)
    bad = Slave(instance_name="t", resources=None)
    bad.kernel = "numba"
    assert fmu_config_error(bad) == \
        "parameter 'kernel' must be one of reference, fast; got 'numba'"


def test_unity_source_compiles_without_warnings(tmp_path):
    """faults_core_lib.c under the project's strict flags (and -Wpedantic)."""
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc is not installed")
    cmd = [gcc, "-std=c11", "-O2", "-ffp-contract=off", "-fPIC", "-shared", "-Wall",
           "-Wextra", "-Wpedantic", "-o", str(tmp_path / "lib.so"),
           str(faults_core.SOURCE), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0 and "warning" not in proc.stderr, proc.stderr
