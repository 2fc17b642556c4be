"""The plant's aiding sensors (docs/spec.md §1, "Aiding sensors"; auvftc.model.aiding):
off by default and then invisible (x, y, d_c, w bit for bit those of the plant without
them, on both kernels); the acoustic fix's timing on the communication points (pings,
latency, the first point at or after an instant, one fix per point, the newest of fixes
due together); its values (the true position at its time of validity, noise, outliers,
dropouts) and the gyro heading's noise and bias random walk, against their settings; the
streams of the contract (spawn keys (3,), (4,), every draw whatever the rates);
determinism and pickling; the fast path (the C plant core) equal to the reference to
the last bit, its pickles and its restore without the library; the AUVPlant FMU's
parameters and outputs through fmpy, and the standalone AUVPlant equal to the Python FMU.
"""

from __future__ import annotations

import dataclasses
import io
import math
import warnings

import numpy as np
import pytest

from auvftc import clib
from auvftc.errors import ConfigError, NumericalError
from auvftc.fmi.host import ERROR, OK, FMUInstance
from auvftc.fmi.state import _StatePickler, _StateUnpickler
from auvftc.model.aiding import (AIDING_FIELDS, AIDING_STREAMS, FIX_TIME_TOLERANCE,
                                 AidingConfig, AidingSample, AidingSuite, aiding_streams)
from auvftc.model.kernel import core
from auvftc.model.kernel.core import core_covers
from auvftc.model.plant import Plant, PlantConfig
from auvftc.model.random import Stream
from auvftc.model.vehicle import load_vehicle

#: every disturbance on (drift, current, process force, measurement noise)
DISTURBED = dict(drift_sigma=1.0, drift_bound=8.0, drift0=(1.5, -0.5), current=(0.2, -0.1),
                 process_std=(5.0, 5.0, 1.0))
TS = 0.2


def tau_at(k: int) -> np.ndarray:
    return np.array([300 * math.sin(0.05 * k) + 40 * math.cos(0.31 * k),
                     200 * math.cos(0.07 * k), 60 * math.sin(0.11 * k + 1.0)])


def bits(a) -> bytes:
    return np.asarray(a, dtype=np.float64).tobytes()


def run(plant: Plant, steps: int, h: float = TS) -> list[tuple]:
    """(t, x, y, d_c, w, aid, aid_bias) after reset and after each of ``steps`` steps."""
    rows = [(plant.t, plant.x.copy(), plant.y.copy(), plant.d_c.copy(), plant.w.copy(),
             plant.aid, plant.aid_bias)]
    for k in range(steps):
        plant.step(tau_at(k), h)
        rows.append((plant.t, plant.x.copy(), plant.y.copy(), plant.d_c.copy(),
                     plant.w.copy(), plant.aid, plant.aid_bias))
    return rows


def aided(steps: int, h: float = TS, seed: int = 3, params=None, **aid) -> list[tuple]:
    cfg = PlantConfig(seed=seed, aiding=True, kernel="reference", **DISTURBED, **aid)
    return run(Plant(params or load_vehicle(), cfg), steps, h)


def fixes(rows) -> list[tuple[float, AidingSample]]:
    """(t, sample) of the points where a fix is delivered."""
    return [(r[0], r[5]) for r in rows if r[5].fix_valid]


# ---- off by default: nothing changes ---------------------------------------------------

def test_defaults_are_the_table():
    cfg = PlantConfig()
    assert cfg.aiding is False
    assert {n: getattr(cfg, n) for n in AIDING_FIELDS} == dict(
        fix_period_s=1.0, fix_std=0.3, fix_latency_s=0.5, fix_outlier_rate=0.0,
        fix_outlier_size=5.0, fix_dropout_rate=0.0, heading2_std=0.002, heading2_rw=1e-4,
        heading2_bias0=0.0)
    assert dataclasses.asdict(AidingConfig()) == {n: getattr(cfg, n) for n in AIDING_FIELDS}


def test_aiding_off_and_on_leave_x_y_d_c_w_bit_for_bit_on_both_kernels():
    """200 steps at seed 3 with every disturbance: the fast kernel, the reference, the
    reference with other (unused) aiding settings and the plant with aiding on give the
    same x, y, d_c, w to the last bit; aid is None without aiding."""
    params = load_vehicle()
    base = PlantConfig(seed=3, **DISTURBED)
    fast = Plant(params, base)
    assert fast.kernel == "fast", fast.kernel_note
    runs = {"fast": run(fast, 200)}
    for name, cfg in (("reference", dataclasses.replace(base, kernel="reference")),
                      ("reference, other aiding settings",
                       dataclasses.replace(base, kernel="reference", fix_std=2.0,
                                           heading2_rw=0.5, fix_period_s=0.2)),
                      ("aiding on", dataclasses.replace(base, aiding=True))):
        runs[name] = run(Plant(params, cfg), 200)
    for name, rows in runs.items():
        for k, (row, ref) in enumerate(zip(rows, runs["fast"])):
            assert row[0] == ref[0], (name, k)
            assert all(bits(a) == bits(b) for a, b in zip(row[1:5], ref[1:5])), (name, k)
        if name != "aiding on":
            assert all(r[5] is None and r[6] is None for r in rows), name
    assert all(isinstance(r[5], AidingSample) for r in runs["aiding on"])


def test_aiding_runs_on_the_fast_path_up_to_the_cores_queue():
    """The C plant core runs the suite; a latency of more than 60 ping periods (more
    fixes in flight than its queue holds) runs the reference without a warning."""
    assert core_covers(PlantConfig(aiding=True)) == ""
    assert core_covers(PlantConfig(aiding=True, fix_period_s=0.1, fix_latency_s=6.0)) == ""
    too_late = PlantConfig(aiding=True, fix_period_s=0.1, fix_latency_s=6.01)
    assert "acoustic fixes in flight" in core_covers(too_late)
    assert core_covers(dataclasses.replace(too_late, aiding=False)) == ""   # no queue
    with warnings.catch_warnings():
        warnings.simplefilter("error", clib.KernelFallbackWarning)
        fast = Plant(load_vehicle(), PlantConfig(aiding=True))
        slow = Plant(load_vehicle(), too_late)
    assert fast.kernel == "fast", fast.kernel_note
    assert slow.kernel == "reference" and "acoustic fixes" in slow.kernel_note
    layout, _ = core._layout()
    assert layout[16] == core.AIDING_MAX_PENDING == core.AIDING_MAX_LATENCY_PERIODS + 4


# ---- timing ------------------------------------------------------------------------------

def test_fix_timing_period_1_latency_half_a_second():
    """Ts = 0.2, period 1, latency 0.5: fix n (taken at t = n) is delivered at the first
    point >= n + 0.5, i.e. t = n + 0.6; fix.valid only there; fix.t = n; held between."""
    rows = aided(50)
    got = fixes(rows)
    assert [round(t, 9) for t, _ in got] == [round(n + 0.6, 9) for n in range(10)]
    assert [s.fix_t for _, s in got] == pytest.approx(range(10), abs=1e-12)
    held = (0.0, 0.0, 0.0)
    for t, _, _, _, _, aid, _ in rows:
        if aid.fix_valid:
            held = (aid.fix_x, aid.fix_y, aid.fix_t)
        assert (aid.fix_x, aid.fix_y, aid.fix_t) == held, t
    assert rows[0][5][:4] == (0.0, 0.0, 0.0, False)       # nothing before the first


def test_latency_0_delivers_at_the_ping_point():
    got = fixes(aided(25, fix_latency_s=0.0))
    assert [round(t, 9) for t, _ in got] == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0]
    assert all(s.fix_t == t for t, s in got)


def test_pings_between_points_are_taken_at_the_first_point_after():
    """Period 0.3 with Ts 0.2: ping n at 0.3 n is taken at the first point >= 0.3 n (the
    tolerance: 3 x 0.2 and 0.6 are the same point)."""
    got = fixes(aided(20, fix_period_s=0.3, fix_latency_s=0.0))
    want = [0.0, 0.4, 0.6, 1.0, 1.2, 1.6, 1.8, 2.2, 2.4, 2.8, 3.0, 3.4, 3.6, 4.0]
    assert [round(t, 9) for t, _ in got] == want
    # with a latency, the time of validity is still the ping's point
    # with a latency of 0.5 s each is delivered at the first point >= t + 0.5 (every
    # such t is on the grid: t + 0.6), its time of validity still the point it was taken
    late = fixes(aided(20, fix_period_s=0.3, fix_latency_s=0.5))
    assert [round(t, 9) for t, _ in late] == [round(w + 0.6, 9) for w in want if w <= 3.4]
    assert [round(s.fix_t, 9) for _, s in late] == [w for w in want if w <= 3.4]


@pytest.mark.parametrize("kernel", ["fast", "reference"])
def test_one_fix_per_point_and_the_newest_of_fixes_due_together(kernel):
    """Steps of 0.1 s with period 0.1 and latency 0.15 take fixes at 0, 0.1, 0.2 (due at
    0.15, 0.25, 0.35): the first is delivered at 0.2; a step of 1.0 s to t = 1.2 makes
    the other two due: the newest (t = 0.2) is delivered, the older one is lost; of the
    pings 0.3 .. 1.2 passed over only one is taken, at 1.2, and delivered at the first
    point >= 1.35."""
    plant = Plant(load_vehicle(), PlantConfig(seed=5, aiding=True, fix_period_s=0.1,
                                              fix_latency_s=0.15, fix_std=0.0,
                                              kernel=kernel))
    assert plant.kernel == kernel, plant.kernel_note
    seen = []
    for h in (0.1, 0.1, 1.0, 0.1, 0.1):
        plant.step(np.zeros(3), h)
        seen.append((round(plant.t, 9), plant.aid.fix_valid, round(plant.aid.fix_t, 9)))
        if len(seen) == 3:
            pending = (plant._core.aiding_state()["pending"] if plant._core is not None
                       else plant._aiding.pending)
            assert [round(p[1], 9) for p in pending] == [1.2]
    assert seen == [(0.1, False, 0.0), (0.2, True, 0.0), (1.2, True, 0.2),
                    (1.3, False, 0.2), (1.4, True, 1.2)]


def test_delivery_tolerance_and_long_steps_in_the_suite():
    """An instant closer than FIX_TIME_TOLERANCE to a point counts as at it; a point just
    before it does not."""
    suite = AidingSuite(AidingConfig(fix_period_s=1.0, fix_latency_s=0.5, fix_std=0.0), 0)
    x = np.zeros(6)
    assert not suite.reset(x).fix_valid
    assert not suite.step(0.5 - 1e-6, 0.5 - 1e-6, x).fix_valid        # before 0.5
    assert suite.step(1e-6 - 0.5 * FIX_TIME_TOLERANCE, 0.5 - 0.5 * FIX_TIME_TOLERANCE,
                      x).fix_valid                                     # at 0.5
    assert suite.next_ping == 1
    suite.step(1e6, 1e6, x)                          # a million pings passed over: one
    assert suite.next_ping == 1_000_001 and len(suite.pending) == 1


# ---- values ------------------------------------------------------------------------------

def test_without_noise_the_fix_is_the_true_position_at_its_time():
    rows = aided(60, fix_std=0.0, fix_period_s=0.6, fix_latency_s=0.4)
    x_at = {round(r[0], 9): r[1] for r in rows}
    got = fixes(rows)
    assert len(got) >= 15
    for _, s in got:
        x = x_at[round(s.fix_t, 9)]
        assert (s.fix_x, s.fix_y) == (x[0], x[1])


def _suite_run(n: int, seed: int = 1, **aid) -> tuple[list[AidingSample], list[float]]:
    """n communication points of 0.2 s of a suite whose every point is a ping (period =
    Ts, latency 0), on a fixed state; the samples and the true biases."""
    suite = AidingSuite(AidingConfig(fix_period_s=TS, fix_latency_s=0.0, **aid), seed)
    x = np.array([10.0, -20.0, 0.3, 0.0, 0.0, 0.0])
    samples, biases = [suite.reset(x)], [suite.bias]
    for k in range(1, n):
        samples.append(suite.step(TS, k * TS, x))
        biases.append(suite.bias)
    return samples, biases


def test_fix_noise_has_its_standard_deviation():
    samples, _ = _suite_run(2000, fix_std=0.3)
    assert all(s.fix_valid for s in samples)
    e = np.array([[s.fix_x - 10.0, s.fix_y + 20.0] for s in samples])
    assert abs(e.std() / 0.3 - 1) < 0.05, e.std()
    assert np.abs(e.mean(axis=0)).max() < 4 * 0.3 / math.sqrt(2000)
    assert abs(np.corrcoef(e.T)[0, 1]) < 4 / math.sqrt(2000)       # independent axes


def _within_binomial(count: int, n: int, p: float) -> bool:
    return abs(count - n * p) <= 4 * math.sqrt(n * p * (1 - p))


def test_outliers_and_dropouts_at_their_rates():
    n = 4000
    samples, _ = _suite_run(n, seed=2, fix_std=0.0, fix_outlier_rate=0.05,
                            fix_dropout_rate=0.2)
    valid = [s for s in samples if s.fix_valid]
    assert _within_binomial(n - len(valid), n, 0.2), n - len(valid)
    e = np.array([[s.fix_x - 10.0, s.fix_y + 20.0] for s in valid])
    # an outlier is +-5 m on both axes (one hit draw per fix, one sign per axis)
    assert set(np.abs(e).ravel()) == {0.0, 5.0}
    hit = np.abs(e[:, 0]) == 5.0
    assert np.array_equal(hit, np.abs(e[:, 1]) == 5.0)
    assert _within_binomial(int(hit.sum()), len(valid), 0.05), hit.sum()
    for axis in (0, 1):
        assert _within_binomial(int((e[hit, axis] > 0).sum()), int(hit.sum()), 0.5)


def test_draws_do_not_depend_on_the_rates():
    """Every draw is made whatever the rates: a fix delivered with and without dropouts
    and outliers has the same noise (the streams stay aligned)."""
    a, _ = _suite_run(300, seed=4)
    b, _ = _suite_run(300, seed=4, fix_dropout_rate=0.5, fix_outlier_rate=0.5,
                      heading2_rw=0.0)
    same = [(sa, sb) for sa, sb in zip(a, b) if sb.fix_valid and abs(sb.fix_x - 10) < 4.0]
    assert len(same) > 50
    assert all((sa.fix_x, sa.fix_y) == (sb.fix_x, sb.fix_y) for sa, sb in same)


def test_heading2_noise_and_bias_random_walk():
    """heading2 - psi - b has sd heading2_std; the bias increments have sd rw sqrt(Ts)
    (4000 points, within 5 %); the bias starts at heading2_bias0."""
    rw, std, b0 = 1e-3, 0.002, 0.05
    rows = aided(4000, heading2_rw=rw, heading2_std=std, heading2_bias0=b0)
    assert rows[0][6] == b0
    noise = np.array([r[5].heading2 - r[1][2] - r[6] for r in rows])
    assert abs(noise.std() / std - 1) < 0.05, noise.std()
    assert abs(noise.mean()) < 4 * std / math.sqrt(noise.size)
    inc = np.diff([r[6] for r in rows])
    assert abs(inc.std() / (rw * math.sqrt(TS)) - 1) < 0.05, inc.std()
    assert abs(inc.mean()) < 4 * rw * math.sqrt(TS) / math.sqrt(inc.size)


def test_the_streams_of_the_contract():
    """"fix" and "heading2" are SeedSequence(seed, spawn_key=(3,)) and (4,): the first
    fix (taken at t = 0) is x0 + fix_std n1, n2 of the first two normals of "fix"; the
    first heading2 is psi0 + bias0 + heading2_std n of "heading2"; after a step the
    bias moved by rw sqrt(h) times its next normal and heading2 used the one after."""
    seed = 17
    assert AIDING_STREAMS == {"fix": (3,), "heading2": (4,)}
    fix = Stream.from_seed_sequence(np.random.SeedSequence(seed, spawn_key=(3,)))
    hdg = Stream.from_seed_sequence(np.random.SeedSequence(seed, spawn_key=(4,)))
    assert aiding_streams(seed) == {"fix": fix, "heading2": hdg}
    cfg = PlantConfig(seed=seed, aiding=True, fix_latency_s=0.0, heading2_bias0=0.01)
    plant = Plant(load_vehicle(), cfg)
    n1, n2 = fix.standard_normal(), fix.standard_normal()
    assert (plant.aid.fix_x, plant.aid.fix_y) == (cfg.x0[0] + 0.3 * n1, cfg.x0[1] + 0.3 * n2)
    assert plant.aid.heading2 == cfg.x0[2] + 0.01 + 0.002 * hdg.standard_normal()
    plant.step(np.zeros(3), TS)
    bias = 0.01 + 1e-4 * math.sqrt(TS) * hdg.standard_normal()
    assert plant.aid_bias == bias
    assert plant.aid.heading2 == plant.x[2] + bias + 0.002 * hdg.standard_normal()


def test_same_seed_same_everything_another_seed_differs():
    a, b, c = aided(60, seed=8), aided(60, seed=8), aided(60, seed=9)
    assert all(ra[5] == rb[5] and ra[6] == rb[6] for ra, rb in zip(a, b))
    assert all(bits(ra[1]) == bits(rb[1]) for ra, rb in zip(a, b))
    assert [r[5].heading2 for r in a] != [r[5].heading2 for r in c]
    assert [s.fix_x for _, s in fixes(a)] != [s.fix_x for _, s in fixes(c)]


def _pickled(obj):
    buf = io.BytesIO()
    _StatePickler(buf, None).dump(obj)
    return _StateUnpickler(io.BytesIO(buf.getvalue()), None).load()


def test_a_pickled_plant_continues_identically():
    """Mid-run, with a fix pending: the copy (read as an FMU state is) continues with
    the same x, y, aid and bias as the original (the reference path; the fast path's
    pickles: test_a_pickled_fast_plant_continues_identically_also_without_the_library)."""
    params = load_vehicle()
    plant = Plant(params, PlantConfig(seed=6, aiding=True, fix_period_s=0.6,
                                      fix_outlier_rate=0.3, fix_dropout_rate=0.2,
                                      kernel="reference", **DISTURBED))
    for k in range(17):
        plant.step(tau_at(k), TS)
    assert plant._aiding.pending, "the test wants a fix in flight"
    copy = _pickled(plant)
    for k in range(17, 80):
        plant.step(tau_at(k), TS)
        copy.step(tau_at(k), TS)
        assert copy.aid == plant.aid and copy.aid_bias == plant.aid_bias, k
        assert bits(copy.x) == bits(plant.x) and bits(copy.y) == bits(plant.y), k


def test_reset_restarts_the_suite():
    plant = Plant(load_vehicle(), PlantConfig(seed=2, aiding=True))
    first = run(plant, 30)
    plant.reset()
    again = run(plant, 30)
    assert [r[5] for r in first] == [r[5] for r in again]
    assert [r[6] for r in first] == [r[6] for r in again]


# ---- the fast path: the C plant core -----------------------------------------------------

def fast_and_reference(params=None, **kw) -> tuple[Plant, Plant]:
    cfg = PlantConfig(aiding=True, **kw)
    fast = Plant(params or load_vehicle(), cfg)
    ref = Plant(params or load_vehicle(), dataclasses.replace(cfg, kernel="reference"))
    assert fast.kernel == "fast" and ref.kernel == "reference", fast.kernel_note
    return fast, ref


def same_rows(a: tuple, b: tuple) -> bool:
    """Two rows of :func:`run` equal to the last bit (t, x, y, d_c, w, aid, aid_bias)."""
    return (a[0] == b[0] and all(bits(u) == bits(v) for u, v in zip(a[1:5], b[1:5]))
            and bits(a[5]) == bits(b[5]) and a[5].fix_valid == b[5].fix_valid
            and bits([a[6]]) == bits([b[6]]))


def suite_state(plant: Plant) -> dict:
    """The suite's state: the core's (fast path) or the Python suite's."""
    if plant._core is not None:
        state = plant._core.aiding_state()
    else:
        a = plant._aiding
        state = dict(streams=a.streams, bias=a.bias, next_ping=a.next_ping,
                     pending=list(a.pending), last=a.last)
    state["streams"] = {k: s.__getstate__() for k, s in state["streams"].items()}
    state["pending"] = [bits(p) for p in state["pending"]]
    state["bias"], state["last"] = bits([state["bias"]]), bits(state["last"])
    return state


@pytest.mark.parametrize("seed", [0, 7, 2**32 - 1])
@pytest.mark.parametrize("latency", [0.0, 0.5])
def test_fast_path_equals_the_reference_bit_for_bit(seed, latency):
    """2000 steps of 0.2 s with every disturbance, pings every 0.7 s (not a multiple of
    Ts), 20 % outliers of 5 m, 30 % dropouts, a drifting gyro bias: x, y, d_c, w, aid
    and aid_bias of the fast path are the reference's to the last bit at every point,
    and so is the suite's whole state (streams, bias, schedule, fixes in flight) at the
    end."""
    fast, ref = fast_and_reference(seed=seed, fix_period_s=0.7, fix_latency_s=latency,
                                   fix_outlier_rate=0.2, fix_dropout_rate=0.3,
                                   heading2_rw=1e-3, heading2_bias0=-0.02, **DISTURBED)
    a, b = run(fast, 2000), run(ref, 2000)
    bad = [k for k, (ra, rb) in enumerate(zip(a, b)) if not same_rows(ra, rb)]
    assert not bad, (bad[:5], a[bad[0]][5], b[bad[0]][5])
    got = fixes(a)
    # 2000 x 0.2 s / 0.7 s pings, 30 % lost; outliers among them
    assert _within_binomial(len(got), 572, 0.7), len(got)
    assert sum(abs(s.fix_x - a[0][1][0]) > 0 for _, s in got) > 0
    assert suite_state(fast) == suite_state(ref)
    fast.reset()
    ref.reset()
    assert same_rows(run(fast, 0)[0], run(ref, 0)[0])


def test_the_fast_path_runs_no_python_suite(monkeypatch):
    """On the fast path the suite is the core's: the Python suite's methods are never
    called, and the samples still equal the reference's."""
    fast, ref = fast_and_reference(seed=4, fix_dropout_rate=0.2)
    a_ref = run(ref, 30)

    def forbidden(*_a, **_k):
        raise AssertionError("the Python aiding suite ran on the fast path")

    for name in ("reset", "step", "advance", "measure", "_ping", "_after"):
        monkeypatch.setattr(AidingSuite, name, forbidden)
    fast.reset()
    a_fast = run(fast, 30)
    assert all(same_rows(x, y) for x, y in zip(a_fast, a_ref))


@pytest.mark.parametrize("steps", [
    (0.1, 0.1, 1.0, 0.1, 0.1, 0.05, 0.37, 2.5, 0.01, 0.2),   # long steps, fixes due together
    (0.05,),                                                  # the queue near its capacity
])
def test_fast_path_equals_the_reference_with_uneven_steps(steps):
    """Uneven steps (pings passed over, the newest of fixes due together) and, with
    period 0.1 s and latency 6 s (60 periods: the most the core takes) in steps of
    0.05 s, 60 fixes in flight after each point (61 while the point's new fix waits
    beside the one delivered): the same samples and suite state as the reference."""
    kw = (dict(fix_period_s=0.1, fix_latency_s=0.15, fix_dropout_rate=0.1) if len(steps) > 1
          else dict(fix_period_s=0.1, fix_latency_s=6.0))
    fast, ref = fast_and_reference(seed=9, fix_outlier_rate=0.1, **kw, **DISTURBED)
    most = 0
    for k in range(400):
        h = steps[k % len(steps)]
        fast.step(tau_at(k), h)
        ref.step(tau_at(k), h)
        row = (fast.t, fast.x, fast.y, fast.d_c, fast.w, fast.aid, fast.aid_bias)
        assert same_rows(row, (ref.t, ref.x, ref.y, ref.d_c, ref.w, ref.aid, ref.aid_bias)), k
        most = max(most, len(ref._aiding.pending))
        if k % 50 == 0:
            assert suite_state(fast) == suite_state(ref), k
    assert most == (60 if len(steps) == 1 else 2), most


def test_a_pickled_fast_plant_continues_identically_also_without_the_library(monkeypatch):
    """With fixes in flight: the fast plant pickles as the core's bytes, the copy
    continues bit for bit on the core; restored where the library cannot be had, it
    continues on the reference path from the core's streams and suite state, equal to
    the reference run (a warning said so)."""
    fast, ref = fast_and_reference(seed=6, fix_period_s=0.3, fix_latency_s=1.1,
                                   fix_outlier_rate=0.3, fix_dropout_rate=0.2,
                                   heading2_rw=1e-3, **DISTURBED)
    for k in range(17):
        fast.step(tau_at(k), TS)
        ref.step(tau_at(k), TS)
    assert len(ref._aiding.pending) >= 2, "the test wants fixes in flight"
    copy, orphan = _pickled(fast), _pickled(fast)
    assert copy.kernel == "fast" and copy._core._ptrs is None
    assert suite_state(copy) == suite_state(ref)
    for k in range(17, 80):
        for p in (fast, copy, ref):
            p.step(tau_at(k), TS)
        assert copy.aid == ref.aid and copy.aid_bias == ref.aid_bias, k
        assert bits(copy.x) == bits(ref.x) and bits(copy.y) == bits(ref.y), k
    again = Plant(load_vehicle(), ref.config)          # the reference from step 17
    for k in range(17):
        again.step(tau_at(k), TS)
    monkeypatch.setattr(core, "load_function", lambda *_a: (None, "no C compiler (test)"))
    monkeypatch.setattr(clib, "_WARNED", set())
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        orphan.step(tau_at(17), TS)
    assert [w for w in caught if issubclass(w.category, clib.KernelFallbackWarning)]
    assert orphan.kernel == "reference" and orphan._core is None
    again.step(tau_at(17), TS)
    for k in range(18, 80):
        orphan.step(tau_at(k), TS)
        again.step(tau_at(k), TS)
        assert orphan.aid == again.aid and orphan.aid_bias == again.aid_bias, k
        assert bits(orphan.x) == bits(again.x) and bits(orphan.y) == bits(again.y), k
    assert suite_state(orphan) == suite_state(again) == suite_state(ref)


def test_fast_path_refuses_a_non_finite_aiding_value_as_the_reference_does():
    """heading2_rw = 1e308 overflows the bias within a few steps: until then both paths
    agree; then the fast path raises the reference's NumericalError with its message
    and keeps its state (the core's bytes unchanged), and refuses the retry alike."""
    fast, ref = fast_and_reference(heading2_rw=1e308)
    for k in range(100):
        before = fast._core.__getstate__()["state"]
        try:
            ref.step(np.zeros(3), TS)
        except NumericalError as exc:
            theirs = str(exc)
            break
        fast.step(np.zeros(3), TS)
        assert fast.aid == ref.aid and fast.aid_bias == ref.aid_bias, k
    else:
        pytest.fail("the bias never overflowed")
    assert k >= 1, "the first step overflowed: nothing compared before it"
    assert "heading2 bias became non-finite" in theirs
    for _ in range(2):
        with pytest.raises(NumericalError) as ours:
            fast.step(np.zeros(3), TS)
        assert str(ours.value) == theirs
        assert fast._core.__getstate__()["state"] == before


def test_an_overflowing_reset_sample_raises_on_both_paths():
    """The sample at t = 0 not finite (fix_std 1e308 times a normal beyond 1.8) or an
    impossible ping schedule (fix_period_s 1e-300): the fast plant's constructor raises
    the reference's NumericalError with the same message, without a fallback warning."""
    cases = [dict(fix_period_s=1e-300, fix_latency_s=0.0)]
    for seed in range(200):
        try:
            Plant(load_vehicle(), PlantConfig(aiding=True, seed=seed, fix_std=1e308,
                                              kernel="reference"))
        except NumericalError:
            cases.append(dict(seed=seed, fix_std=1e308))
            break
    assert len(cases) == 2, "no seed overflowed the first fix"
    said = []
    for kw in cases:
        assert core_covers(PlantConfig(aiding=True, **kw)) == ""
        messages = []
        for kernel in ("reference", "fast"):
            with warnings.catch_warnings():
                warnings.simplefilter("error", clib.KernelFallbackWarning)
                with pytest.raises(NumericalError) as exc:
                    Plant(load_vehicle(), PlantConfig(aiding=True, kernel=kernel, **kw))
            messages.append(str(exc.value))
        assert messages[0] == messages[1], messages
        said.append(messages[0])
    assert said == ["'fix_period_s' = 1e-300 s is too small for t = 0.0 s (more than 2^52 "
                    "pings)", "an aiding measurement became non-finite at t = 0.0 s (check "
                    "'fix_std', 'fix_outlier_size', 'heading2_std')"]


# ---- settings ----------------------------------------------------------------------------

@pytest.mark.parametrize("field, value", [
    ("fix_period_s", 0.0), ("fix_period_s", -1.0), ("fix_std", -1.0),
    ("fix_latency_s", -0.1), ("fix_outlier_rate", 1.5), ("fix_outlier_rate", -0.1),
    ("fix_outlier_size", -5.0), ("fix_dropout_rate", 2.0), ("heading2_std", -1e-3),
    ("heading2_rw", -1e-4), ("heading2_bias0", math.nan), ("fix_std", math.inf),
    ("fix_period_s", "1"), ("aiding", 1)])
def test_invalid_settings_are_refused_naming_the_field(field, value):
    with pytest.raises(ConfigError, match=f"'{field}'"):
        PlantConfig(**{field: value})
    with pytest.raises(ConfigError, match=f"plant: .*'{field}'"):
        PlantConfig.from_dict({field: value})


def test_a_non_finite_aiding_value_is_refused_and_the_plant_keeps_its_state():
    plant = Plant(load_vehicle(), PlantConfig(aiding=True, heading2_rw=1e308,
                                              kernel="reference"))
    t, x, aid, bias = plant.t, plant.x.copy(), plant.aid, plant.aid_bias
    position = {k: s.__getstate__() for k, s in plant._aiding.streams.items()}
    with pytest.raises(NumericalError, match="heading2"):
        for _ in range(100):                    # 1e308 * sqrt(0.2) * n overflows soon
            plant.step(np.zeros(3), TS)
            t, x, aid, bias = plant.t, plant.x.copy(), plant.aid, plant.aid_bias
            position = {k: s.__getstate__() for k, s in plant._aiding.streams.items()}
    assert (plant.t, plant.aid, plant.aid_bias) == (t, aid, bias)
    assert bits(plant.x) == bits(x)
    assert {k: s.__getstate__() for k, s in plant._aiding.streams.items()} == position


# ---- the AUVPlant FMU ----------------------------------------------------------------------

FIX_OUT = ["fix.x", "fix.y", "fix.t", "fix.valid", "heading2", "heading2_bias"]


def test_fmu_variables_come_after_the_existing_ones(fmu_path):
    from fmpy import read_model_description
    md = read_model_description(str(fmu_path("AUVPlant")))
    names = [v.name for v in md.modelVariables]
    new = ["aiding", *AIDING_FIELDS, *FIX_OUT]
    assert names[-len(new):] == new
    assert names.index("kernel") == len(names) - len(new) - 1
    by = {v.name: v for v in md.modelVariables}
    units = dict(zip(AIDING_FIELDS, ("s", "m", "s", "1", "m", "1", "rad", "rad/s0.5",
                                     "rad")))
    units.update({"fix.x": "m", "fix.y": "m", "fix.t": "s", "heading2": "rad",
                  "heading2_bias": "rad"})
    for name, unit in units.items():
        assert by[name].unit == unit and by[name].description, name
    assert by["aiding"].type == "Boolean" and by["aiding"].start == "false"
    assert by["fix.valid"].type == "Boolean" and by["fix.valid"].causality == "output"
    assert by["fix_std"].start == "0.3" and by["heading2_rw"].start == "0.0001"


def test_fmu_with_aiding_equals_the_library_plant(fmu_path):
    """fmpy's simulate_fmu over 5 s with aiding = true (Ts 0.2, tau 0): fix.valid at
    0.6, 1.6, ... 4.6, fix.t = 0 .. 4 there, heading2 close to eta.psi; every output
    equals the library plant with the same settings."""
    from fmpy import simulate_fmu
    start = {"aiding": True, "seed": 3, "heading2_rw": 1e-3}
    res = simulate_fmu(str(fmu_path("AUVPlant")), stop_time=5.0, step_size=TS,
                       output_interval=TS, start_values=start,
                       output=FIX_OUT + ["eta.x", "eta.y", "eta.psi"])
    assert len(res) == 26
    valid = res["time"][res["fix.valid"].astype(bool)]
    assert valid == pytest.approx([0.6, 1.6, 2.6, 3.6, 4.6], abs=1e-9)
    assert res["fix.t"][res["fix.valid"].astype(bool)] == pytest.approx(range(5), abs=1e-9)
    err = res["heading2"] - res["eta.psi"]
    assert np.abs(err).max() < 0.02 and np.abs(err - res["heading2_bias"]).max() < 0.01
    plant = Plant(load_vehicle(), PlantConfig(aiding=True, seed=3, heading2_rw=1e-3))
    for k, row in enumerate(res):
        if k:        # fmpy's step sizes: between its points k TS (not TS in every bit)
            plant.step(np.zeros(3), k * TS - (k - 1) * TS)
        a = plant.aid
        assert (row["fix.x"], row["fix.y"], row["fix.t"], bool(row["fix.valid"]),
                row["heading2"], row["heading2_bias"]) == (a.fix_x, a.fix_y, a.fix_t,
                                                           a.fix_valid, a.heading2,
                                                           plant.aid_bias), k
        assert (row["eta.x"], row["eta.y"]) == (plant.x[0], plant.x[1]), k


def test_fmu_without_aiding_outputs_the_start_values(fmu_path):
    inst = FMUInstance(fmu_path("AUVPlant"))
    try:
        assert inst.initialize({"fix_std": 2.0}) == OK
        for k in range(5):
            assert inst.do_step(TS, k * TS) == OK
            assert inst.get(FIX_OUT) == [0.0, 0.0, 0.0, False, 0.0, 0.0]
    finally:
        inst.terminate()


def test_fmu_invalid_aiding_parameter_is_an_error_naming_it(fmu_path):
    inst = FMUInstance(fmu_path("AUVPlant"))
    try:
        assert inst.initialize({"aiding": True, "fix_std": -1.0}) == ERROR
        assert any("'fix_std'" in m for m in inst.messages()), inst.messages()
        assert inst.do_step(TS, 0.0) == ERROR
    finally:
        inst.terminate()


#: the aiding FMU parameters of the standalone parity runs: every disturbance, pings
#: every 0.7 s (not a multiple of Ts), outliers, dropouts, a drifting gyro bias
FMU_AIDED = {"aiding": True, "seed": 11, "fix_period_s": 0.7, "fix_latency_s": 0.5,
             "fix_outlier_rate": 0.2, "fix_dropout_rate": 0.3, "heading2_rw": 1e-3,
             "heading2_bias0": 0.01, "drift_sigma": 1.0, "drift_bound": 8.0,
             "current.x": 0.2, "current.y": -0.1, "process_std.X": 5.0,
             "process_std.Y": 5.0, "process_std.N": 1.0}


def _outputs(inst: FMUInstance) -> list[str]:
    return [v.name for v in inst.model_description.modelVariables
            if v.causality == "output" and v.type != "String"]


@pytest.mark.parametrize("kernel", ["reference", "fast"])
@pytest.mark.parametrize("latency", [0.0, 0.5])
def test_standalone_plant_with_aiding_equals_the_python_fmu(standalone_dir, fmu_path,
                                                            kernel, latency):
    """The standalone AUVPlant with aiding = true against the Python FMU (its numpy
    reference path, and its fast path), 300 steps with a varying tau: every output
    (fix.*, heading2, heading2_bias beside the state, y and d_c) equal at every point,
    fix.valid included."""
    params = dict(FMU_AIDED, fix_latency_s=latency)
    ours = FMUInstance(standalone_dir / "AUVPlant.fmu", "standalone")
    theirs = FMUInstance(fmu_path("AUVPlant"), "python")
    try:
        assert ours.initialize(params) == OK, ours.messages()
        assert theirs.initialize(dict(params, kernel=kernel)) == OK, theirs.messages()
        names = _outputs(theirs)
        assert set(FIX_OUT) <= set(names)
        valid = names.index("fix.valid")
        delivered = 0
        for k in range(301):
            if k:
                tau = dict(zip(("tau.X", "tau.Y", "tau.N"), tau_at(k).tolist()))
                for inst in (ours, theirs):
                    assert inst.set(tau) == OK
                    assert inst.do_step(TS, (k - 1) * TS) == OK, inst.messages()
            a, b = ours.get(names), theirs.get(names)
            assert bits(a) == bits(b), (k, [n for n, x, y in zip(names, a, b) if x != y])
            delivered += bool(a[valid])
        # 60 s of pings every 0.7 s, 30 % lost
        assert _within_binomial(delivered, 86, 0.7), delivered
    finally:
        ours.terminate()
        theirs.terminate()


def test_standalone_plant_with_aiding_through_simulate_fmu(standalone_dir, fmu_path):
    """fmpy's simulate_fmu over 20 s on both FMUs with the same start values: the
    aiding outputs equal to the last bit (the Python FMU on its reference path)."""
    from fmpy import simulate_fmu
    out = FIX_OUT + ["eta.x", "eta.psi"]
    res = [simulate_fmu(str(path), stop_time=20.0, step_size=TS, output_interval=TS,
                        start_values=dict(FMU_AIDED, **extra), output=out)
           for path, extra in ((standalone_dir / "AUVPlant.fmu", {}),
                               (fmu_path("AUVPlant"), {"kernel": "reference"}))]
    assert len(res[0]) == len(res[1]) == 101
    for name in out:
        assert bits(res[0][name]) == bits(res[1][name]), name
    assert res[0]["fix.valid"].sum() > 10 and np.ptp(res[0]["heading2_bias"]) > 0


def test_standalone_plant_aiding_parameters_and_its_queue(standalone_dir):
    """An invalid aiding parameter is refused as the Python FMU refuses it (whether
    aiding is on or not); aiding with a latency of more than 60 ping periods is refused
    naming fix_latency_s (the core's queue of fixes in flight); without aiding the
    outputs keep their start values."""
    path = standalone_dir / "AUVPlant.fmu"
    for params, said in (({"fix_period_s": 0.0}, "'fix_period_s' must be in (0.0, inf], "
                          "got 0.0"),
                         ({"aiding": True, "heading2_bias0": math.inf},
                          "'heading2_bias0' must be finite, got inf"),
                         ({"aiding": True, "fix_period_s": 0.1, "fix_latency_s": 6.5},
                          "'fix_latency_s' = 6.5 s is more than 60 times 'fix_period_s' "
                          "= 0.1 s")):
        inst = FMUInstance(path)
        try:
            assert inst.initialize(params) == ERROR
            assert any(said in m for m in inst.messages()), inst.messages()
        finally:
            inst.terminate()
    inst = FMUInstance(path)
    try:     # 60 periods is taken
        assert inst.initialize({"aiding": True, "fix_period_s": 0.1,
                                "fix_latency_s": 6.0}) == OK, inst.messages()
    finally:
        inst.terminate()
    inst = FMUInstance(path)
    try:
        assert inst.initialize({"fix_std": 2.0, "heading2_bias0": 0.3}) == OK
        for k in range(5):
            assert inst.do_step(TS, k * TS) == OK
            assert inst.get(FIX_OUT) == [0.0, 0.0, 0.0, False, 0.0, 0.0]
    finally:
        inst.terminate()


@pytest.mark.parametrize("which", ["python", "python, reference", "standalone"])
def test_fmu_state_with_aiding_rolls_back_bit_for_bit(fmu_path, which, request):
    """A serialised FMU state taken with a fix in flight: restored, the FMU repeats the
    same outputs (aiding's streams, bias and pending fixes are part of the state): the
    Python FMU on both paths and the standalone FMU."""
    if which == "standalone":
        inst = FMUInstance(request.getfixturevalue("standalone_dir") / "AUVPlant.fmu")
    else:
        inst = FMUInstance(fmu_path("AUVPlant"))
    outs = FIX_OUT + ["eta.x", "y.x"]
    try:
        extra = {"kernel": "reference"} if which == "python, reference" else {}
        assert inst.initialize({"aiding": True, "seed": 4, "fix_period_s": 0.6,
                                "heading2_rw": 1e-3, "drift_sigma": 1.0, **extra}) == OK
        for k in range(4):
            inst.set({"tau.X": 50.0})
            assert inst.do_step(TS, k * TS) == OK
        blob = inst.slave.serializeFMUstate(inst.slave.getFMUstate())
        first = []
        for k in range(4, 20):
            assert inst.do_step(TS, k * TS) == OK
            first.append(inst.get(outs))
        inst.slave.setFMUstate(inst.slave.deSerializeFMUstate(blob))
        again = []
        for k in range(4, 20):
            assert inst.do_step(TS, k * TS) == OK
            again.append(inst.get(outs))
        assert again == first
        assert any(row[3] for row in first)        # fixes were delivered after the save
    finally:
        inst.terminate()
