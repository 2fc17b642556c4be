"""Sensor faults on the aiding channels (docs/sensor_faults.md §1, SPEC §12): the acoustic
fix (fix_x, fix_y: per delivered fix, on the fix's time of validity, with "dropout") and
the gyro heading (heading2: per sample), in the library, the SensorFaults FMU and the
standalone C FMU (which equals the Python FMU bit for bit, aiding faults included)."""

import math
import pickle

import numpy as np
import pytest

from auvftc.errors import ConfigError, InputError
from auvftc.fmi.host import ERROR, OK, FMUInstance
from auvftc.model.aiding import AidingSample
from auvftc.model.random import stream
from auvftc.model.sensor_faults import (AIDING_CHANNELS, ALL_SENSOR_CHANNELS, FIX_STD,
                                        HEADING2_STD, MEAS_STD_THESIS, SENSOR_CHANNELS,
                                        SensorFault, SensorFaultMap, apply_aiding_faults,
                                        apply_sensor_faults, initial_aiding_state,
                                        initial_state, sensor_faults_from_table)

TS = 0.2
LATENCY = 0.4            # a fix is delivered 2 steps after its time of validity
STD = np.array(MEAS_STD_THESIS)
NONE3 = (SensorFault(),) * 3


def true_fix(t_fix):
    """The healthy fix taken at t_fix [s] (a vehicle moving north-east)."""
    return 100.0 + 1.5 * t_fix, -40.0 + 0.5 * t_fix


def inputs(steps, every=5):
    """The plant's aiding outputs at t_k = k Ts: a fix every ``every`` steps, delivered
    LATENCY after its time of validity (held between), heading2 a ramp."""
    rows, fix = [], (0.0, 0.0, 0.0)
    for k in range(steps):
        t = k * TS
        valid = k >= 2 and (k - 2) % every == 0
        if valid:
            t_fix = t - LATENCY
            fix = (*true_fix(t_fix), t_fix)
        rows.append(AidingSample(fix[0], fix[1], fix[2], valid, 0.3 + 0.01 * t))
    return rows


def run(faults3, steps=300, seed=7, every=5, fix_std=FIX_STD, heading2_std=HEADING2_STD,
        aids=None):
    """(inputs, outputs, f (steps, 3), active (steps, 3), final state) of
    apply_aiding_faults over ``steps`` samples."""
    aids = inputs(steps, every) if aids is None else aids
    state = initial_aiding_state(seed)
    outs, fs, acts = [], [], []
    for k, aid in enumerate(aids):
        out, f, a, state = apply_aiding_faults(aid, k * TS, faults3, fix_std, heading2_std,
                                               state)
        outs.append(out)
        fs.append(f)
        acts.append(a)
    return aids, outs, np.array(fs), np.array(acts), state


def on(channel, fault):
    return tuple(fault if c == channel else SensorFault() for c in AIDING_CHANNELS)


def fixes(aids):
    return [k for k, a in enumerate(aids) if a.fix_valid]


# ---- each type on each channel ---------------------------------------------------------

@pytest.mark.parametrize("j, channel", [(0, "fix_x"), (1, "fix_y")])
def test_bias_acts_per_fix_from_the_fix_time_of_validity(j, channel):
    onset = 10.2             # the fix delivered at 10.4 s was taken at 10.0 s: healthy
    aids, outs, fs, acts, _ = run(on(channel, SensorFault("bias", onset=onset,
                                                          magnitude=2.5)))
    other = 1 - j
    seen_late = False
    for k in fixes(aids):
        a, o = aids[k], outs[k]
        faulty = a.fix_t >= onset - 1e-9
        assert o.fix_valid and o.fix_t == a.fix_t
        assert (o[j] - a[j] == pytest.approx(2.5, abs=1e-12)) if faulty else o[j] == a[j], k
        assert o[other] == a[other] and fs[k, other] == 0.0
        assert acts[k, j] == faulty and not acts[k, other]
        # delivered after the onset but taken before it: healthy (the fix's clock)
        seen_late |= k * TS >= onset and not faulty
        if not faulty:
            assert o[j] == a[j] and fs[k, j] == 0.0
    assert seen_late
    assert outs[-1].heading2 == aids[-1].heading2 and not acts[:, 2].any()


def test_bias_on_heading2_is_per_sample():
    aids, outs, fs, acts, _ = run(on("heading2", SensorFault("bias", onset=3.0,
                                                             magnitude=-0.02)))
    k0 = 15                                       # t = 15 * 0.2 = 3.0000000000000004
    assert not acts[:k0, 2].any() and acts[k0:, 2].all()
    assert np.allclose(fs[k0:, 2], -0.02, atol=1e-15) and np.all(fs[:k0, 2] == 0.0)
    assert all(o.heading2 == a.heading2 for o, a in zip(outs[:k0], aids[:k0]))
    assert all(o[:4] == a[:4] for o, a in zip(outs, aids))       # the fix untouched


@pytest.mark.parametrize("j, channel", [(0, "fix_x"), (1, "fix_y")])
def test_drift_grows_with_the_fix_time(j, channel):
    onset, rate = 8.0, 0.05
    aids, outs, fs, _, _ = run(on(channel, SensorFault("drift", onset=onset,
                                                       magnitude=rate)))
    for k in fixes(aids):
        expected = rate * max(0.0, aids[k].fix_t - onset) if aids[k].fix_t >= onset else 0.0
        assert fs[k, j] == pytest.approx(expected, abs=1e-12), k
        assert outs[k][j] == pytest.approx(aids[k][j] + expected, abs=1e-12)
    assert fs[fixes(aids)[-1], j] > 2.0        # about 0.05 x (59 - 8) s


def test_drift_on_heading2_is_a_gyro_that_drifts():
    _, _, fs, acts, _ = run(on("heading2", SensorFault("drift", onset=5.0,
                                                       magnitude=1e-3)))
    k = np.arange(300)
    expected = np.where(acts[:, 2], 1e-3 * (k * TS - 5.0), 0.0)
    assert acts[25:, 2].all() and not acts[:25, 2].any()
    assert np.allclose(fs[:, 2], expected, atol=1e-15)


@pytest.mark.parametrize("j, channel", [(0, "fix_x"), (1, "fix_y")])
def test_freeze_holds_the_first_faulty_fix_as_new_fixes_come(j, channel):
    onset, duration = 10.0, 20.0
    aids, outs, _, acts, _ = run(on(channel, SensorFault("freeze", onset=onset,
                                                         duration=duration)))
    during = [k for k in fixes(aids) if onset <= aids[k].fix_t < onset + duration - 1e-9]
    assert len(during) >= 10
    first = aids[during[0]][j]
    assert len({aids[k][j] for k in during}) == len(during)      # the fixes move on
    assert all(outs[k][j] == first for k in during)               # the output does not
    assert all(outs[k].fix_t == aids[k].fix_t for k in during)    # new fixes, stale value
    after = [k for k in fixes(aids) if aids[k].fix_t >= onset + duration]
    assert after and all(outs[k][j] == aids[k][j] for k in after)
    assert all(acts[k, j] for k in during) and not any(acts[k, j] for k in after)


def test_freeze_on_heading2_holds_the_first_faulty_sample():
    aids, outs, _, _, _ = run(on("heading2", SensorFault("freeze", onset=4.0)))
    assert all(o.heading2 == aids[20].heading2 for o in outs[20:])
    assert outs[19].heading2 == aids[19].heading2 != aids[20].heading2


@pytest.mark.parametrize("j, channel, std", [(0, "fix_x", 0.3), (1, "fix_y", 0.7),
                                             (2, "heading2", 0.004)])
def test_noise_raises_the_total_std_to_magnitude_times_the_healthy(j, channel, std):
    n = 20000
    aids, _, fs, acts, _ = run(on(channel, SensorFault("noise", magnitude=4.0)), steps=n,
                               every=1, fix_std=std, heading2_std=std)
    taken = np.array([a.fix_valid for a in aids]) if j < 2 else np.ones(n, bool)
    sample = fs[taken, j]
    assert sample.size > 0.99 * n and acts[taken, j].all()
    extra = std * math.sqrt(4.0 ** 2 - 1.0)
    # the sample std of 20000 normals has a relative std of 0.5 %: 5 % is 10 sigma
    assert np.std(sample) == pytest.approx(extra, rel=0.05)
    assert abs(np.mean(sample)) < 5 * extra / math.sqrt(sample.size)
    assert np.all(fs[:, [i for i in range(3) if i != j]] == 0.0)


def test_noise_draws_the_channel_stream_once_per_fix():
    """fix_x's stream is SeedSequence([seed, 6]); fix_y's [seed, 7]; heading2's
    [seed, 8]: one normal per delivered fix (per sample for heading2), nothing between."""
    seed, m = 13, 3.0
    faults = tuple(SensorFault("noise", magnitude=m) for _ in AIDING_CHANNELS)
    aids, outs, _, _, _ = run(faults, steps=100, seed=seed)
    for j in (0, 1):
        rng = stream([seed, 6 + j])
        extra = FIX_STD * math.sqrt(m ** 2 - 1.0)
        assert [outs[k][j] for k in fixes(aids)] == [
            aids[k][j] + extra * rng.standard_normal() for k in fixes(aids)]
    rng = stream([seed, 8])
    extra = HEADING2_STD * math.sqrt(m ** 2 - 1.0)
    assert [o.heading2 for o in outs] == [a.heading2 + extra * rng.standard_normal()
                                          for a in aids]


@pytest.mark.parametrize("j, channel", [(0, "fix_x"), (1, "fix_y"), (2, "heading2")])
def test_outliers_have_the_rate_per_fix_and_the_size(j, channel):
    n = 20000
    aids, _, fs, _, _ = run(on(channel, SensorFault("outlier", magnitude=5.0, rate=0.05)),
                            steps=n, every=2)
    taken = np.array([a.fix_valid for a in aids]) if j < 2 else np.ones(n, bool)
    hits = fs[taken, j] != 0.0
    count = int(taken.sum())
    # binomial(count, 0.05): +-5 std
    mean, sd = 0.05 * count, math.sqrt(count * 0.05 * 0.95)
    assert abs(hits.sum() - mean) < 5 * sd, (hits.sum(), mean)
    assert np.allclose(np.abs(fs[taken, j][hits]), 5.0, rtol=0, atol=1e-12)
    assert 0.4 < np.mean(fs[taken, j][hits] > 0) < 0.6
    if j < 2:                    # between fixes the held fix's signal, not a new draw
        changes = np.flatnonzero(np.diff(fs[:, j]) != 0) + 1
        assert set(changes) <= set(fixes(aids))


@pytest.mark.parametrize("channel", ["fix_x", "fix_y"])
def test_dropout_loses_the_fix_while_active(channel):
    onset, duration = 10.0, 8.0
    aids, outs, fs, acts, _ = run(on(channel, SensorFault("dropout", onset=onset,
                                                          duration=duration)))
    j = AIDING_CHANNELS.index(channel)
    lost = [k for k in fixes(aids) if onset <= aids[k].fix_t < onset + duration - 1e-9]
    kept = [k for k in fixes(aids) if k not in lost]
    assert len(lost) >= 7 and any(aids[k].fix_t >= onset + duration for k in kept)
    assert all(not outs[k].fix_valid for k in lost)
    assert all(outs[k].fix_valid and outs[k][:3] == aids[k][:3] for k in kept)
    assert not any(o.fix_valid for o, a in zip(outs, aids) if not a.fix_valid)
    # both coordinates hold the last fix delivered before the dropout
    before = max(k for k in kept if k < lost[0])
    for k in range(lost[0], max(lost) + 1):
        assert outs[k][:3] == outs[before][:3], k
    assert all(acts[k, j] for k in lost) and not any(acts[k, j] for k in kept)
    assert np.all(fs == 0.0)            # nothing additive: the fix is simply not there


def test_a_dropped_fix_is_not_seen_by_the_other_channel():
    """A noise fault on fix_y draws only for fixes that are delivered: with fix_x's
    dropout it gives the same values as a plant that lost those fixes itself."""
    drop = SensorFault("dropout", onset=10.0, duration=6.0)
    noise = SensorFault("noise", magnitude=5.0)
    aids, outs, _, _, _ = run((drop, noise, SensorFault()))
    lost = {k for k in fixes(aids) if 10.0 <= aids[k].fix_t < 16.0 - 1e-9}
    plant_lost = [a._replace(fix_valid=False) if k in lost else a for k, a in enumerate(aids)]
    # the plant that lost them holds the previous fix
    held = None
    for k, a in enumerate(plant_lost):
        if a.fix_valid:
            held = a
        elif held is not None:
            plant_lost[k] = held._replace(fix_valid=False, heading2=a.heading2)
    _, ref, _, _, _ = run((SensorFault(), noise, SensorFault()), aids=plant_lost)
    delivered = [k for k in fixes(aids) if k not in lost]
    assert [outs[k].fix_y for k in delivered] == [ref[k].fix_y for k in delivered]


@pytest.mark.parametrize("fault", [SensorFault("bias", magnitude=1.0),
                                   SensorFault("noise", magnitude=3.0),
                                   SensorFault("outlier", magnitude=2.0, rate=1.0),
                                   SensorFault("freeze"), SensorFault("dropout", onset=5.0)],
                         ids=lambda f: f.type)
def test_nothing_happens_between_fixes(fault):
    """Between valid fixes the outputs, the fault signal and the active flags hold those
    of the last fix, and no stream moves."""
    aids = inputs(60)
    state = initial_aiding_state(3)
    faults = (fault, SensorFault(), SensorFault())
    last = None
    for k, aid in enumerate(aids):
        out, f, a, new = apply_aiding_faults(aid, k * TS, faults, FIX_STD, HEADING2_STD,
                                             state)
        if not aid.fix_valid:
            assert new.rngs[:2] == state.rngs[:2] and new.frozen == state.frozen
            if last is not None:
                assert out[:3] == last[0][:3] and not out.fix_valid
                assert f[:2].tolist() == last[1][:2].tolist()
                assert a[:2].tolist() == last[2][:2].tolist()
        else:
            last = (out, f, a)
        state = new
    # a fault on fix_x between valid fixes: the output held, as the plant holds its input
    if fault.type == "bias":
        k = fixes(aids)[-1] + 1
        out, *_ = apply_aiding_faults(aids[k], k * TS, faults, FIX_STD, HEADING2_STD, state)
        assert out.fix_x == aids[k].fix_x + 1.0 and out.fix_y == aids[k].fix_y


def test_healthy_fix_channels_pass_any_input_through():
    state = initial_aiding_state(0)
    rng = np.random.default_rng(2)
    for k in range(50):
        aid = AidingSample(*rng.normal(size=3).tolist(), bool(rng.random() < 0.3),
                           float(rng.normal()))
        out, f, a, state = apply_aiding_faults(aid, k * TS, NONE3, FIX_STD, HEADING2_STD,
                                               state)
        assert out == aid and not f.any() and not a.any()


def test_the_state_is_never_changed_and_the_map_pickles():
    faults = (SensorFault("noise", magnitude=2.0), SensorFault("outlier", magnitude=1.0,
                                                               rate=0.5),
              SensorFault("noise", magnitude=2.0))
    aids = inputs(40, every=1)
    state = initial_aiding_state(9)
    for k, aid in enumerate(aids[:20]):
        _, _, _, state = apply_aiding_faults(aid, k * TS, faults, 0.3, 0.01, state)
    snapshot = pickle.dumps(state)
    a = apply_aiding_faults(aids[20], 4.0, faults, 0.3, 0.01, state)
    b = apply_aiding_faults(aids[20], 4.0, faults, 0.3, 0.01, state)
    assert pickle.dumps(state) == snapshot           # the streams did not move
    assert a[0] == b[0] and np.array_equal(a[1], b[1]) and a[3].rngs == b[3].rngs
    # the map: a pickled copy continues with the same numbers
    m = SensorFaultMap((SensorFault(),) * 6 + faults, STD, 9, fix_std=0.3,
                       heading2_std=0.01)
    for k, aid in enumerate(aids[:20]):
        m.step_aiding(aid, k * TS)
    twin = pickle.loads(pickle.dumps(m))
    for k, aid in enumerate(aids[20:], start=20):
        x, y = m.step_aiding(aid, k * TS), twin.step_aiding(aid, k * TS)
        assert x[0] == y[0] and np.array_equal(x[1], y[1])


def test_determinism_and_channel_independence():
    noisy = tuple(SensorFault("noise", magnitude=3.0) for _ in AIDING_CHANNELS)
    a, b, c = run(noisy, seed=3)[2], run(noisy, seed=3)[2], run(noisy, seed=4)[2]
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    only_y = run(on("fix_y", noisy[1]), seed=3)[2]
    assert np.array_equal(only_y[:, 1], a[:, 1])
    # the aiding streams are not the state channels' (SeedSequence([seed, 0..5]))
    state_rngs = initial_state(3).rngs
    assert all(r != s for r in initial_aiding_state(3).rngs for s in state_rngs)


# ---- the six state channels are unchanged ------------------------------------------------

SIX = (SensorFault("bias", onset=3.0, magnitude=0.7), SensorFault("outlier", magnitude=0.5,
                                                                   rate=0.3),
       SensorFault("freeze", onset=5.0, duration=7.0), SensorFault("noise", magnitude=8.0),
       SensorFault("drift", onset=1.0, magnitude=-0.05), SensorFault())
AID3 = (SensorFault("noise", magnitude=5.0), SensorFault("dropout", onset=2.0),
        SensorFault("outlier", magnitude=0.1, rate=0.5))


@pytest.mark.parametrize("kernel", ["fast", "reference"])
def test_six_channels_bit_for_bit_with_nine_faults(kernel):
    six = SensorFaultMap(SIX, STD, 21, kernel=kernel)
    healthy9 = SensorFaultMap(SIX + NONE3, STD, 21, kernel=kernel)
    faulty9 = SensorFaultMap(SIX + AID3, STD, 21, kernel=kernel)
    state = initial_state(21)
    rng = np.random.default_rng(5)
    aids = inputs(200, every=1)
    for k in range(200):
        y_true = rng.normal(size=6) * [10, 10, 1, 1, 1, 0.3]
        t = k * TS
        faulty9.step_aiding(aids[k], t)            # the aiding streams are their own
        ref = apply_sensor_faults(y_true, t, SIX + AID3, STD, state)
        state = ref[3]
        for m in (six, healthy9, faulty9):
            y, f, a = m.step(y_true, t)
            assert y.tobytes() == ref[0].tobytes() and f.tobytes() == ref[1].tobytes(), k
            assert np.array_equal(a, ref[2])
    assert healthy9.step_aiding(aids[0], 0.0)[0] == aids[0]
    assert six.step_aiding(aids[5], 1.0)[0] == aids[5]


def test_tables_of_nine_channels():
    faults = sensor_faults_from_table({"psi": {"type": "bias", "magnitude": 0.1},
                                       "fix_y": {"type": "dropout", "onset": 3.0},
                                       "heading2": {"type": "drift", "magnitude": 1e-4}})
    assert len(faults) == 9 == len(ALL_SENSOR_CHANNELS)
    assert [f.type for f in faults] == ["none", "none", "bias", "none", "none", "none",
                                        "none", "dropout", "drift"]
    with pytest.raises(ConfigError) as exc:
        sensor_faults_from_table({"heading": {"type": "bias"}})
    assert "allowed keys: psi, r, u, v, x, y" in str(exc.value)
    assert all(c in str(exc.value) for c in AIDING_CHANNELS)


@pytest.mark.parametrize("channel", ["psi", "x", "r", "heading2"])
def test_dropout_elsewhere_is_rejected_naming_the_channel(channel):
    with pytest.raises(ConfigError) as exc:
        sensor_faults_from_table({channel: {"type": "dropout"}}, "faults.cases.c.sensors")
    assert f"'faults.cases.c.sensors.{channel}.type'" in str(exc.value)
    assert "fix_x and fix_y only" in str(exc.value)
    i = ALL_SENSOR_CHANNELS.index(channel)
    faults = tuple(SensorFault("dropout") if n == i else SensorFault() for n in range(9))
    with pytest.raises(ConfigError, match=rf"'faults\[{i}\]\.type \({channel}\)'"):
        SensorFaultMap(faults, STD, 0)
    if i < 6:
        with pytest.raises(ConfigError, match=rf"'faults\[{i}\]\.type \({channel}\)'"):
            apply_sensor_faults(np.zeros(6), 0.0, faults, STD, initial_state(0))


def test_map_refuses_bad_aiding_inputs_and_parameters():
    m = SensorFaultMap((SensorFault(),) * 6 + (SensorFault("bias", magnitude=1e308),
                                                SensorFault(), SensorFault()), STD, 0)
    before = m.aiding_state()
    with pytest.raises(InputError, match="'heading2_true' = nan"):
        m.step_aiding(AidingSample(0.0, 0.0, 0.0, True, math.nan), 0.0)
    with pytest.raises(ConfigError, match="not finite"):
        m.step_aiding(AidingSample(1e308, 0.0, 0.0, True, 0.0), 0.0)
    assert m.aiding_state() is before
    for key in ("fix_std", "heading2_std"):
        with pytest.raises(ConfigError, match=f"'{key}' must be in"):
            SensorFaultMap((SensorFault(),) * 6, STD, 0, **{key: -1.0})


# ---- the SensorFaults FMU ----------------------------------------------------------------

AID_IN = ["fix_true.x", "fix_true.y", "fix_true.t", "fix_true.valid", "heading2_true"]
AID_OUT = (["fix.x", "fix.y", "fix.t", "fix.valid", "heading2"]
           + [f"fault_signal.{c}" for c in AIDING_CHANNELS]
           + [f"active.{c}" for c in AIDING_CHANNELS])


def drive(fmu, aids, y_true=None):
    rows = []
    for k, aid in enumerate(aids):
        fmu.set(dict(zip(AID_IN, aid)))
        if y_true is not None:
            fmu.set({f"y_true.{c}": v for c, v in zip(SENSOR_CHANNELS, y_true(k))})
        assert fmu.do_step(TS, k * TS) == OK, fmu.messages()
        rows.append([float(v) for v in fmu.get(AID_OUT)])
    return np.array(rows)


def expected_rows(faults9, seed, aids, **stds):
    m = SensorFaultMap(faults9, STD, seed, **stds)
    rows = []
    for k, aid in enumerate(aids):
        out, f, a = m.step_aiding(aid, k * TS)
        rows.append([*out[:3], float(out.fix_valid), out.heading2, *f, *a.astype(float)])
    return np.array(rows)


def test_fmu_fix_outlier_and_heading2_drift_equal_the_library(fmu_path):
    params = {"seed": 17, "fix_std": 0.5, "heading2_std": 0.003,
              "fault.fix_x.type": "outlier", "fault.fix_x.magnitude": 4.0,
              "fault.fix_x.rate": 0.5, "fault.fix_x.onset": 2.0,
              "fault.heading2.type": "drift", "fault.heading2.magnitude": 2e-3,
              "fault.heading2.onset": 6.0, "fault.psi.type": "bias",
              "fault.psi.magnitude": 0.1}
    fmu = FMUInstance(fmu_path("SensorFaults"), "aiding")
    try:
        assert fmu.initialize(params) == OK, fmu.messages()
        aids = inputs(150, every=2)
        rows = drive(fmu, aids, y_true=lambda k: [0.1 * k + i for i in range(6)])
        assert fmu.get(["fault_signal.psi"])[0] == pytest.approx(0.1)
    finally:
        fmu.terminate()
    faults = (SensorFault(), SensorFault(), SensorFault("bias", magnitude=0.1),
              SensorFault(), SensorFault(), SensorFault(),
              SensorFault("outlier", onset=2.0, magnitude=4.0, rate=0.5), SensorFault(),
              SensorFault("drift", onset=6.0, magnitude=2e-3))
    ref = expected_rows(faults, 17, aids, fix_std=0.5, heading2_std=0.003)
    assert np.array_equal(rows, ref)
    hits = [k for k in fixes(aids) if rows[k, 5] != 0.0]
    assert 15 < len(hits) < 60
    assert np.allclose(np.abs(rows[hits, 5]), 4.0, rtol=0, atol=1e-12)
    assert rows[-1, 7] == pytest.approx(2e-3 * (149 * TS - 6.0))
    assert np.all(rows[:30, 7] == 0.0) and rows[30:, 10].all()


def test_fmu_dropout_and_bad_aiding_parameters(fmu_path):
    fmu = FMUInstance(fmu_path("SensorFaults"), "dropout")
    try:
        assert fmu.initialize({"fault.fix_y.type": "dropout", "fault.fix_y.onset": 4.0,
                               "fault.fix_y.duration": 4.0}) == OK, fmu.messages()
        aids = inputs(80)
        rows = drive(fmu, aids)
    finally:
        fmu.terminate()
    valid = {k: rows[k, 3] == 1.0 for k in fixes(aids)}
    assert [valid[k] for k in fixes(aids)] == [not (4.0 <= aids[k].fix_t < 8.0 - 1e-9)
                                               for k in fixes(aids)]
    assert not rows[[k for k in range(80) if k not in valid], 3].any()
    for params, needle in [({"fault.psi.type": "dropout"}, "'fault.psi.type'"),
                           ({"fault.heading2.type": "dropout"}, "'fault.heading2.type'"),
                           ({"fault.fix_x.type": "noise", "fault.fix_x.magnitude": 0.5},
                            "'fault.fix_x.magnitude' must be in [1.0"),
                           ({"fix_std": -0.1}, "'fix_std' must be in"),
                           ({"fault.fix_y.duration": 0.0}, "'fault.fix_y.duration'")]:
        bad = FMUInstance(fmu_path("SensorFaults"), "bad", logging_on=False)
        try:
            assert bad.initialize(params) == ERROR
            assert any(needle in m for m in bad.messages()), (needle, bad.messages())
        finally:
            bad.terminate()


def test_fmu_state_holds_the_aiding_channels(fmu_path):
    """fmi2Get/SetFMUstate (serialised): the fix channels' held fix, freeze and streams
    come back, so a rolled-back run repeats its draws."""
    fmu = FMUInstance(fmu_path("SensorFaults"), "state")
    try:
        assert fmu.initialize({"seed": 2, "fault.fix_x.type": "noise",
                               "fault.fix_x.magnitude": 3.0, "fault.fix_y.type": "freeze",
                               "fault.fix_y.onset": 1.0, "fault.heading2.type": "outlier",
                               "fault.heading2.magnitude": 0.2,
                               "fault.heading2.rate": 0.5}) == OK, fmu.messages()
        aids = inputs(40, every=3)
        drive(fmu, aids[:20])
        state = fmu.slave.getFMUstate()
        data = fmu.slave.serializeFMUstate(state)
        fmu.slave.freeFMUstate(state)
        first = drive_from(fmu, aids, 20)
        restored = fmu.slave.deSerializeFMUstate(data)
        fmu.slave.setFMUstate(restored)
        fmu.slave.freeFMUstate(restored)
        again = drive_from(fmu, aids, 20)
    finally:
        fmu.terminate()
    assert np.array_equal(first, again)
    assert len(set(first[:, 0])) > 3 and len(set(first[:, 1])) == 1   # noisy x, frozen y


def drive_from(fmu, aids, k0):
    rows = []
    for k in range(k0, len(aids)):
        fmu.set(dict(zip(AID_IN, aids[k])))
        assert fmu.do_step(TS, k * TS) == OK, fmu.messages()
        rows.append([float(v) for v in fmu.get(AID_OUT)])
    return np.array(rows)


# ---- the standalone C FMU ------------------------------------------------------------

STATE_OUT = ([f"y.{c}" for c in SENSOR_CHANNELS]
             + [f"fault_signal.{c}" for c in SENSOR_CHANNELS]
             + [f"active.{c}" for c in SENSOR_CHANNELS])
ALL_OUT = AID_OUT + STATE_OUT


def drive_both(c, py, aids, y_true, k0=0):
    """Step the standalone (c) and the Python (py) SensorFaults on the same inputs from
    step k0; every output of both after each step, (steps, len(ALL_OUT)) each."""
    rows_c, rows_py = [], []
    for k in range(k0, len(aids)):
        values = dict(zip(AID_IN, aids[k]))
        values.update({f"y_true.{ch}": v for ch, v in zip(SENSOR_CHANNELS, y_true(k))})
        for inst, rows in ((c, rows_c), (py, rows_py)):
            inst.set(values)
            assert inst.do_step(TS, k * TS) == OK, (k, inst.messages())
            rows.append([float(v) for v in inst.get(ALL_OUT)])
    return np.array(rows_c), np.array(rows_py)


def bits(a):
    """The IEEE bits of a float array (equal bits: -0.0 != 0.0, nan == nan)."""
    return np.ascontiguousarray(a, dtype=float).view(np.uint64)


def state_y(k):
    """A healthy measurement that moves (so a frozen or stale value would show)."""
    return [0.05 * k + 0.3 * i - 1.0 for i in range(6)]


#: one aiding fault per case (on the fix channels all six types, on heading2 all five),
#: with onsets inside the run and, for some, an end; (channel, fault parameters)
STANDALONE_CASES = {
    f"{ch}_{kind}": (ch, dict(params, type=kind))
    for ch in ("fix_x", "fix_y")
    for kind, params in [("bias", {"onset": 10.2, "magnitude": 2.5, "duration": 30.0}),
                         ("drift", {"onset": 8.0, "magnitude": -0.05}),
                         ("freeze", {"onset": 10.0, "duration": 20.0}),
                         ("noise", {"onset": 3.0, "magnitude": 4.0}),
                         ("outlier", {"onset": 1.0, "magnitude": 5.0, "rate": 0.4}),
                         ("dropout", {"onset": 10.0, "duration": 8.0})]
}
STANDALONE_CASES.update({
    f"heading2_{kind}": ("heading2", dict(params, type=kind))
    for kind, params in [("drift", {"onset": 5.0, "magnitude": 1e-3}),
                         ("bias", {"onset": 3.0, "magnitude": -0.02, "duration": 20.0}),
                         ("freeze", {"onset": 4.0, "duration": 10.0}),
                         ("noise", {"onset": 2.0, "magnitude": 3.0}),
                         ("outlier", {"magnitude": 0.2, "rate": 0.3})]
})


@pytest.mark.parametrize("case", sorted(STANDALONE_CASES))
def test_standalone_aiding_fault_equals_the_python_fmu(standalone_dir, fmu_path, case):
    """Each aiding fault type over 300 steps of a fix every 5th step (delivered 0.4 s
    after its time of validity, held between): every output of the standalone FMU, at
    initialisation and after every step, has the bits of the Python FMU's; the fault
    shows in them (not both passing through)."""
    channel, fault = STANDALONE_CASES[case]
    params = {"seed": 11, "fix_std": 0.4, "heading2_std": 0.003,
              "fault.u.type": "noise", "fault.u.magnitude": 3.0}
    params.update({f"fault.{channel}.{key}": v for key, v in fault.items()})
    c = FMUInstance(standalone_dir / "SensorFaults.fmu", "c")
    py = FMUInstance(fmu_path("SensorFaults"), "py")
    try:
        assert c.initialize(params) == OK, c.messages()
        assert py.initialize(params) == OK, py.messages()
        assert bits(c.get(ALL_OUT)).tolist() == bits(py.get(ALL_OUT)).tolist()
        aids = inputs(300)
        rows_c, rows_py = drive_both(c, py, aids, state_y)
    finally:
        c.terminate()
        py.terminate()
    assert rows_c.shape == (300, len(ALL_OUT))
    for k in range(300):
        assert bits(rows_c[k]).tolist() == bits(rows_py[k]).tolist(), (k, rows_c[k],
                                                                        rows_py[k])
    j = AIDING_CHANNELS.index(channel)
    healthy = np.array([[*a[:3], float(a.fix_valid), a.heading2] for a in aids])
    active = rows_c[:, AID_OUT.index(f"active.{channel}")]
    assert 0 < active.sum() < 300 or fault["type"] == "outlier"
    if fault["type"] == "dropout":
        lost = [k for k in fixes(aids) if rows_c[k, 3] == 0.0]
        assert len(lost) >= 7 and not np.any(rows_c[:, 5:8])
    else:
        signal = rows_c[:, AID_OUT.index(f"fault_signal.{channel}")]
        assert np.count_nonzero(signal) > (20 if j < 2 else 40)
        column = j if j < 2 else 4
        assert not np.array_equal(rows_c[:, column], healthy[:, column])
    if j < 2:        # between fixes the outputs are held: they change on fixes only
        changes = set(np.flatnonzero(np.any(np.diff(rows_c[:, [0, 1, 2, 5, 6]], axis=0)
                                            != 0, axis=1)) + 1)
        assert changes <= set(fixes(aids))


def test_standalone_every_aiding_fault_at_once_and_the_largest_seed(standalone_dir,
                                                                   fmu_path):
    """Faults on all three aiding channels and on state channels together, a fix every
    3rd step, the seed 2^32 - 1 (the fmi2Integer -1): noise on fix_x, a freeze with an
    end on fix_y, outliers on heading2; then a dropout on fix_x beside noise on fix_y
    (the dropped fixes are not drawn for): bit for bit, and the library's numbers."""
    runs = [{"fault.fix_x.type": "noise", "fault.fix_x.magnitude": 2.0,
             "fault.fix_y.type": "freeze", "fault.fix_y.onset": 6.0,
             "fault.fix_y.duration": 9.0, "fault.heading2.type": "outlier",
             "fault.heading2.magnitude": 0.1, "fault.heading2.rate": 0.5,
             "fault.psi.type": "outlier", "fault.psi.magnitude": 0.3,
             "fault.psi.rate": 0.5, "fault.x.type": "freeze", "fault.x.onset": 2.0},
            {"fault.fix_x.type": "dropout", "fault.fix_x.onset": 5.0,
             "fault.fix_x.duration": 10.0, "fault.fix_y.type": "noise",
             "fault.fix_y.magnitude": 6.0, "fault.fix_y.onset": 2.0,
             "fault.heading2.type": "noise", "fault.heading2.magnitude": 10.0}]
    for extra in runs:
        params = {"seed": -1, **extra}
        c = FMUInstance(standalone_dir / "SensorFaults.fmu", "c")
        py = FMUInstance(fmu_path("SensorFaults"), "py")
        try:
            assert c.initialize(params) == OK, c.messages()
            assert py.initialize(params) == OK, py.messages()
            aids = inputs(250, every=3)
            rows_c, rows_py = drive_both(c, py, aids, state_y)
        finally:
            c.terminate()
            py.terminate()
        assert bits(rows_c).tolist() == bits(rows_py).tolist()
        # the library with the seed 2^32 - 1 (what -1 carries) gives these numbers too
        faults = []
        for ch in ALL_SENSOR_CHANNELS:
            keys = {k.split(".")[2]: v for k, v in extra.items()
                    if k.startswith(f"fault.{ch}.")}
            faults.append(SensorFault(**keys))
        ref = expected_rows(tuple(faults), 2 ** 32 - 1, aids)
        assert np.array_equal(rows_c[:, :len(AID_OUT)], ref)
        assert np.count_nonzero(rows_c[:, 5]) + np.count_nonzero(rows_c[:, 6]) > 50


def test_standalone_aiding_state_rolls_back(standalone_dir, fmu_path):
    """fmi2Get/SetFMUstate through a serialised state on the standalone FMU: the aiding
    channels' held fix, freeze and streams come back, a rolled-back run repeats the
    Python FMU's numbers."""
    params = {"seed": 2, "fault.fix_x.type": "noise", "fault.fix_x.magnitude": 3.0,
              "fault.fix_y.type": "freeze", "fault.fix_y.onset": 1.0,
              "fault.heading2.type": "outlier", "fault.heading2.magnitude": 0.2,
              "fault.heading2.rate": 0.5}
    c = FMUInstance(standalone_dir / "SensorFaults.fmu", "c")
    py = FMUInstance(fmu_path("SensorFaults"), "py")
    try:
        assert c.initialize(params) == OK, c.messages()
        assert py.initialize(params) == OK, py.messages()
        aids = inputs(60, every=3)
        drive_both(c, py, aids[:30], state_y)
        state = c.slave.getFMUstate()
        data = c.slave.serializeFMUstate(state)
        c.slave.freeFMUstate(state)
        first, ref = drive_both(c, py, aids, state_y, k0=30)
        restored = c.slave.deSerializeFMUstate(data)
        c.slave.setFMUstate(restored)
        c.slave.freeFMUstate(restored)
        again = []
        for k in range(30, 60):
            c.set(dict(zip(AID_IN, aids[k])))
            c.set({f"y_true.{ch}": v for ch, v in zip(SENSOR_CHANNELS, state_y(k))})
            assert c.do_step(TS, k * TS) == OK, c.messages()
            again.append([float(v) for v in c.get(ALL_OUT)])
    finally:
        c.terminate()
        py.terminate()
    assert bits(first).tolist() == bits(ref).tolist() == bits(np.array(again)).tolist()
    assert len(set(first[:, 0])) > 3 and len(set(first[:, 1])) == 1   # noisy x, frozen y


def test_standalone_refuses_a_non_finite_faulty_fix_as_the_python_fmu(standalone_dir,
                                                                     fmu_path):
    """A bias of 1e308 on a fix of 1e308: both refuse that doStep with the same message,
    keep their outputs, and go on with the same numbers once the fix is finite again
    (the state channels' draws of the refused step kept in both)."""
    params = {"seed": 5, "fault.fix_x.type": "bias", "fault.fix_x.magnitude": 1e308,
              "fault.v.type": "noise", "fault.v.magnitude": 2.0}
    c = FMUInstance(standalone_dir / "SensorFaults.fmu", "c", logging_on=False)
    py = FMUInstance(fmu_path("SensorFaults"), "py", logging_on=False)
    try:
        assert c.initialize(params) == OK and py.initialize(params) == OK
        aids = inputs(40)
        drive_both(c, py, aids[:12], state_y)
        bad = aids[12]._replace(fix_x=1e308, fix_valid=True)
        outs = []
        for inst in (c, py):
            before = inst.get(ALL_OUT)
            inst.set(dict(zip(AID_IN, bad)))
            assert inst.do_step(TS, 12 * TS) >= ERROR
            assert inst.get(ALL_OUT) == before
            outs.append(inst.messages()[-1])
        needle = "faulty aiding sample not finite at t = 2.4000000000000004: fix = (inf, "
        assert all(needle in m for m in outs), outs
        assert outs[0][outs[0].index(needle):] == outs[1][outs[1].index(needle):]
        rows_c, rows_py = drive_both(c, py, aids, state_y, k0=13)
    finally:
        c.terminate()
        py.terminate()
    assert bits(rows_c).tolist() == bits(rows_py).tolist()


def test_standalone_checks_aiding_parameters_as_the_python_fmu(standalone_dir, fmu_path):
    for params in ({"fault.heading2.type": "dropout"}, {"fault.fix_x.onset": -1.0},
                   {"fault.fix_y.rate": 1.5}, {"heading2_std": math.nan},
                   {"fault.fix_x.type": "stuck"}, {"fix_std": -0.3},
                   {"fault.fix_x.type": "noise", "fault.fix_x.magnitude": 0.5},
                   {"fault.heading2.type": "outlier", "fault.heading2.magnitude": -1.0},
                   {"fault.fix_y.duration": 0.0, "fault.heading2.type": "stuck"},
                   {"fault.fix_x.onset": -1.0, "fault.fix_y.type": "stuck"},
                   {"fault.heading2.onset": math.inf, "fix_std": -1.0},
                   {"fault.r.rate": 2.0, "fault.fix_x.type": "stuck"}):
        said = []
        for path in (standalone_dir / "SensorFaults.fmu", fmu_path("SensorFaults")):
            inst = FMUInstance(path, "check", logging_on=False)
            try:
                assert inst.initialize(params) >= ERROR
                said.append(next(m for m in inst.messages()
                                 if m.startswith("invalid parameters")))
            finally:
                inst.terminate()
        assert said[0] == said[1], params
