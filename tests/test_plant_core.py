"""The plant's fast path is the standalone C plant core (docs/performance.md, "The
compiled fast path"; src/auvftc/standalone/c/plant_core_lib.c, auvftc.model.kernel.core):
one ctypes call per step, equal to the Python reference plant (the oracle) to the last
bit over E4.2-like runs with drift, current, process and measurement noise; the same
refusals with the same messages; picklable as the struct's bytes (the AUVPlant FMU's
state), continuing on the reference path when a restored state finds no library; the
configurations the core does not cover run the reference without a warning.
"""

from __future__ import annotations

import dataclasses
import io
import math
import shutil
import subprocess
import warnings

import numpy as np
import pytest

from auvftc import clib
from auvftc.errors import InputError, NumericalError
from auvftc.fmi.state import _StatePickler, _StateUnpickler
from auvftc.model import disturbances as dist
from auvftc.model.kernel import core
from auvftc.model.plant import Plant, PlantConfig
from auvftc.model.vehicle import load_vehicle

from test_standalone_cores import COUPLED  # a vehicle with sway-yaw coupling


#: E4.2-like settings (Ts = 0.2 s, 20 RK4 substeps): every disturbance on
E42_LIKE = dict(drift_sigma=1.0, drift_bound=8.0, drift0=(1.5, -0.5), current=(0.2, -0.1),
                process_std=(5.0, 5.0, 1.0))


def bits(a) -> bytes:
    return np.asarray(a, dtype=np.float64).tobytes()


def same(a: Plant, b: Plant) -> bool:
    return (a.t == b.t and bits(a.x) == bits(b.x) and bits(a.y) == bits(b.y)
            and bits(a.d_c) == bits(b.d_c) and bits(a.w) == bits(b.w))


def pair(params, **kw) -> tuple[Plant, Plant]:
    cfg = PlantConfig(**kw)
    fast = Plant(params, cfg)
    ref = Plant(params, dataclasses.replace(cfg, kernel="reference"))
    assert fast.kernel == "fast" and ref.kernel == "reference", fast.kernel_note
    return fast, ref


def tau_at(k: int, scale: float = 1.0) -> np.ndarray:
    return scale * np.array([300 * math.sin(0.05 * k) + 40 * math.cos(0.31 * k),
                             200 * math.cos(0.07 * k), 60 * math.sin(0.11 * k + 1.0)])


@pytest.mark.parametrize("seed", [0, 7, 12345, 2**32 - 1])
@pytest.mark.parametrize("params", [load_vehicle(), COUPLED], ids=["thesis_code", "coupled"])
def test_fast_plant_is_the_core_and_equals_the_reference(params, seed):
    fast, ref = pair(params, seed=seed, **E42_LIKE)
    assert isinstance(fast._core, core.PlantCore)
    assert "plant_core_lib-" in fast.kernel_note          # the core's library runs
    assert same(fast, ref)
    scale = params.M[0, 0] / 200.0
    drift_max = 0.0
    for k in range(600):
        y_fast, y_ref = fast.step(tau_at(k, scale), 0.2), ref.step(tau_at(k, scale), 0.2)
        assert bits(y_fast) == bits(y_ref), k
        assert same(fast, ref), k
        drift_max = max(drift_max, math.hypot(fast.d_c[0], fast.d_c[1]))
    # the run moved and the drift reached its bound: the projection ran too
    assert np.abs(fast.x[3:5]).max() > 0.1 and fast.t == pytest.approx(120.0)
    assert drift_max == pytest.approx(E42_LIKE["drift_bound"], rel=1e-12)
    assert fast._core.streams() == ref._rng                 # the streams' positions
    fast.reset()
    ref.reset()
    assert same(fast, ref) and fast.t == 0.0
    for k in range(5):
        fast.step(tau_at(k, scale), 0.2)
        ref.step(tau_at(k, scale), 0.2)
    assert same(fast, ref)


@pytest.mark.parametrize("kw", [
    dict(meas_noise=False, max_step=0.03, current=(0.0, 0.25), drift_sigma=3.0,
         drift_bound=2.0),
    dict(meas_std=(0.1, 0.0, 0.02, 0.0, 0.05, 0.0), process_std=(0.0, 9.0, 0.0)),
    dict(x0=(1.0, -2.0, 0.3, 0.5, -0.1, 0.05)),
], ids=["odd_substeps_tight_bound", "partial_noise", "x0"])
def test_fast_plant_equals_the_reference_with_uneven_steps(kw):
    fast, ref = pair(COUPLED, seed=99, **kw)
    steps = [0.2, 0.05, 0.37, 0.01, 0.2, 1.3]
    for k in range(300):
        h = steps[k % len(steps)]
        fast.step(tau_at(k), h)
        ref.step(tau_at(k), h)
        assert same(fast, ref), k


def test_fast_step_runs_no_python_disturbances(monkeypatch):
    """The whole sample is in C: the Python draws and integrator are never called."""
    fast, ref = pair(load_vehicle(), seed=3, **E42_LIKE)

    def forbidden(*_a, **_k):
        raise AssertionError("the fast path ran Python plant code")
    for name in ("drift_step", "process_force", "measurement", "streams"):
        monkeypatch.setattr(dist, name, forbidden)
    monkeypatch.setattr(Plant, "_integrate", forbidden)
    for k in range(10):
        fast.step(tau_at(k), 0.2)
    fast.reset()
    monkeypatch.undo()
    for k in range(10):
        ref.step(tau_at(k), 0.2)
    ref.reset()
    assert same(fast, ref)


def test_attributes_are_fresh_copies():
    """Each step publishes new arrays (as the reference does): a reference kept by a
    caller does not change, and writing into one does not change the plant."""
    fast, ref = pair(load_vehicle(), seed=5, **E42_LIKE)
    y0, x0 = fast.y, fast.x
    y0_bits = bits(y0)
    fast.step(tau_at(0), 0.2)
    ref.step(tau_at(0), 0.2)
    assert bits(y0) == y0_bits and fast.y is not y0
    x0[:] = 1e6
    fast.x[:] = -1e6
    fast.step(tau_at(1), 0.2)
    ref.step(tau_at(1), 0.2)
    assert same(fast, ref)


def test_refusals_match_the_reference_and_keep_the_state():
    params = load_vehicle()
    fast, ref = pair(params, max_substeps=30, **E42_LIKE)
    for k in range(3):
        fast.step(tau_at(k), 0.2)
        ref.step(tau_at(k), 0.2)
    before = (fast._core.__getstate__()["state"], bits(fast.x), bits(fast.y), fast.t)
    bad = [((np.nan, 0.0, 0.0), 0.2, InputError), ((0.0, np.inf, 0.0), 0.2, InputError),
           ((1.0, 2.0), 0.2, InputError), ((1.0, 2.0, 3.0), 0.0, InputError),
           ((1.0, 2.0, 3.0), -0.2, InputError), ((1.0, 2.0, 3.0), math.inf, InputError),
           ((1.0, 2.0, 3.0), math.nan, InputError), ((1.0, 2.0, 3.0), 0.31, InputError),
           ((1.0, 2.0, 3.0), 1e300, InputError), ((1e300, 1e300, 1e300), 0.2, NumericalError)]
    for tau, h, kind in bad:
        with pytest.raises(kind) as got_fast:
            fast.step(np.array(tau), h)
        with pytest.raises(kind) as got_ref:
            ref.step(np.array(tau), h)
        assert str(got_fast.value) == str(got_ref.value), (tau, h)
        assert type(got_fast.value) is type(got_ref.value)
        after = (fast._core.__getstate__()["state"], bits(fast.x), bits(fast.y), fast.t)
        assert after == before, (tau, h)
    assert same(fast, ref)
    fast.step(tau_at(3), 0.3)           # 30 substeps: allowed, and both still agree
    ref.step(tau_at(3), 0.3)
    assert same(fast, ref)


@pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")
def test_overflowing_noise_is_refused_with_the_state_kept():
    """meas_std = 1e308: a measurement overflows when a draw exceeds 1.8 in magnitude;
    at that step the fast path refuses as the reference does (same message) and keeps
    its whole state, streams included (the reference's streams move on, so the runs
    part there: docs/performance.md)."""
    fast, ref = pair(load_vehicle(), meas_std=(1e308,) * 6)
    for k in range(60):
        before = (fast._core.__getstate__()["state"], fast.t)
        try:
            ref.step(tau_at(k), 0.2)
        except NumericalError as exc:
            with pytest.raises(NumericalError) as got:
                fast.step(tau_at(k), 0.2)
            assert str(got.value) == str(exc) and "measurement" in str(exc)
            assert (fast._core.__getstate__()["state"], fast.t) == before
            break
        fast.step(tau_at(k), 0.2)
        assert same(fast, ref), k
    else:
        pytest.fail("no measurement overflowed in 60 steps")
    assert k >= 1, "the first step overflowed: nothing compared before it"


def _pickled(obj):
    buf = io.BytesIO()
    _StatePickler(buf, None).dump(obj)
    return _StateUnpickler(io.BytesIO(buf.getvalue()), None).load()


def test_fast_plant_pickles_and_continues_identically():
    """The plant is part of the AUVPlant FMU's state (auvftc.fmi.state): the core
    pickles as its struct's bytes, and the copy continues bit for bit."""
    fast, ref = pair(COUPLED, seed=11, **E42_LIKE)
    for k in range(40):
        fast.step(tau_at(k), 0.2)
        ref.step(tau_at(k), 0.2)
    copy = _pickled(fast)
    assert copy.kernel == "fast" and isinstance(copy._core, core.PlantCore)
    assert copy._core._ptrs is None and same(copy, fast)
    for k in range(40, 100):
        for p in (fast, copy, ref):
            p.step(tau_at(k), 0.2)
        assert same(copy, fast) and same(copy, ref), k


def test_restored_state_without_the_library_continues_on_the_reference(monkeypatch):
    """A state restored where the core's library cannot be had: the plant warns once
    and continues on the reference path from the core's stream positions, equal to the
    run that kept the core."""
    fast, _ = pair(load_vehicle(), seed=21, **E42_LIKE)
    for k in range(25):
        fast.step(tau_at(k), 0.2)
    copy = _pickled(fast)
    monkeypatch.setattr(core, "load_function",
                        lambda *_a: (None, "no C compiler found (test)"))
    monkeypatch.setattr(clib, "_WARNED", set())
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        copy.step(tau_at(25), 0.2)
    assert [w for w in caught if issubclass(w.category, clib.KernelFallbackWarning)]
    assert copy.kernel == "reference" and copy._core is None
    assert "no C compiler found (test)" in copy.kernel_note
    fast.step(tau_at(25), 0.2)
    assert same(copy, fast)
    for k in range(26, 60):
        fast.step(tau_at(k), 0.2)
        copy.step(tau_at(k), 0.2)
        assert same(copy, fast), k


@pytest.mark.parametrize("kw, why", [
    (dict(integrator="solve_ivp"), "solve_ivp"),
    (dict(seed=2**32), "seed"),
    (dict(max_substeps=2**31), "max_substeps"),
])
def test_configurations_the_core_does_not_cover_run_the_reference(kw, why):
    with warnings.catch_warnings():
        warnings.simplefilter("error", clib.KernelFallbackWarning)   # not a fallback
        fast = Plant(load_vehicle(), PlantConfig(**kw, drift_sigma=1.0))
    assert fast.kernel == "reference" and fast._core is None and why in fast.kernel_note
    ref = Plant(load_vehicle(), PlantConfig(**kw, drift_sigma=1.0, kernel="reference"))
    for k in range(5):
        fast.step(tau_at(k), 0.2)
        ref.step(tau_at(k), 0.2)
    assert same(fast, ref)


def test_no_compiler_falls_back_to_the_reference(no_compiler):
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        plant = Plant(load_vehicle(), PlantConfig(**E42_LIKE))
    assert plant.kernel == "reference" and "no C compiler" in plant.kernel_note
    assert any("plant core" in str(w.message) for w in caught
               if issubclass(w.category, clib.KernelFallbackWarning))
    ref = Plant(load_vehicle(), PlantConfig(**E42_LIKE, kernel="reference"))
    for k in range(5):
        plant.step(tau_at(k), 0.2)
        ref.step(tau_at(k), 0.2)
    assert same(plant, ref)
    assert not no_compiler.exists()


def test_unity_source_compiles_without_warnings(tmp_path):
    """plant_core_lib.c under the project's strict flags (and -Wpedantic)."""
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc is not installed")
    cmd = [gcc, "-std=c11", "-O2", "-ffp-contract=off", "-fPIC", "-shared", "-Wall",
           "-Wextra", "-Wpedantic", "-o", str(tmp_path / "lib.so"), str(core.SOURCE), "-lm"]
    proc = subprocess.run(cmd, capture_output=True, text=True)
    assert proc.returncode == 0 and "warning" not in proc.stderr, proc.stderr
