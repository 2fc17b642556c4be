"""The compiled fast path: the QP data of MPC-NPL by the C kernel against the
numpy reference, element-wise, on every QP of the E3.1 and E4.2 streams and of the
constrained stress stream; the compiled network against the reference network (run to a
tight tolerance: the oracle) and OSQP; the fallback without a compiler; the kernels
shipped inside an FMU; pickling (FMU states). No timing is asserted here (``auvftc
bench`` reports the speed)."""

from __future__ import annotations

import dataclasses
import os
import shutil
import subprocess
import sys
import warnings
import zipfile

import numpy as np
import pytest
from kernel_common import unpack_without_compiler

from auvftc import clib
from auvftc.bench.qp import STRESS_DU, record_stream
from auvftc.controllers import MPCNPL, MPCSettings
from auvftc.controllers import kernel as kernel_mod
from auvftc.errors import ConfigError
from auvftc.model import kernel as plant_kernel_mod
from auvftc.model.vehicle import load_vehicle
from auvftc.observers import kernel as obs_kernel_mod
from auvftc.qp import QP, OSQPSolver, RNNSolver
from auvftc.qp import rnn_fast

#: the issue's agreement: both paths equal to this on every QP (absolute)
AGREE = 1e-9
#: the oracle network's stopping tolerance (the default 1e-9 is relative, scaled units:
#: on the constrained QPs its own error is up to ~1e-6 absolute in du [N])
ORACLE_TOL = 1e-13

STREAMS = {
    "e3_1": ("e3_1", "MPC-RNN + EKF", "ExtendedKalmanFilter", "healthy", None, None),
    "e4_2": ("e4_2", "AFT MPC-RNN + dual EKF", "DualEKF", "G5", None, None),
    "stress": ("e4_2", "AFT MPC-RNN + dual EKF", "DualEKF", "G5", 150,
               {"du_min": [-v for v in STRESS_DU], "du_max": list(STRESS_DU)}),
}


@pytest.fixture(scope="module", params=sorted(STREAMS))
def stream(request):
    scenario, variant, observer, case, steps, overrides = STREAMS[request.param]
    return record_stream(request.param, scenario, variant, observer, case, steps, overrides)


def _replay(stream):
    """The stream's controller inputs through a fast controller; per step the numpy and
    the compiled QP data from identical inputs, and the QP the fast path solved."""
    ctrl = MPCNPL(stream.ctrl.params, dataclasses.replace(stream.ctrl.settings,
                                                          kernel="fast"))
    assert ctrl.kernel == "fast", ctrl.kernel_note
    for x, g, t in stream.inputs:
        ref = ctrl.build_problem(x, g, t)
        fast = ctrl.build_problem_fast(x, g, t)
        ctrl.step(x, g, t)
        yield ref, fast


def test_compiled_qp_data_equals_the_numpy_reference_on_every_qp(stream):
    worst = dict.fromkeys(("y0", "Ad", "Bd", "G", "H", "f", "E", "lower", "upper"), 0.0)
    n = 0
    for ref, fast in _replay(stream):
        n += 1
        for key in worst:
            a, b = getattr(ref, key), getattr(fast, key)
            assert a.shape == b.shape, key
            worst[key] = max(worst[key], float(np.max(np.abs(a - b), initial=0.0)))
    assert n == len(stream.qps)
    assert all(v <= AGREE for v in worst.values()), worst


def test_compiled_network_equals_the_oracle_on_every_qp(stream):
    """max |du_fast - du_oracle| <= 1e-9 on every QP, each solver with its own
    warm-start chain as in the controller; the fast answers also match OSQP."""
    fast, oracle, osqp = RNNSolver(kernel="fast"), RNNSolver(tol=ORACLE_TOL), OSQPSolver()
    assert fast.kernel == "fast"
    warm = {"fast": None, "oracle": None}
    worst, worst_osqp = 0.0, 0.0
    from auvftc.bench.common import quiet_c_stdout
    with quiet_c_stdout():
        for qp in stream.qps:
            rf = fast.solve(qp, warm_start=warm["fast"])
            ro = oracle.solve(qp, warm_start=warm["oracle"])
            assert rf.status == "solved" and ro.status == "solved"
            warm = {"fast": stream.ctrl.shifted_warm_start(rf),
                    "oracle": stream.ctrl.shifted_warm_start(ro)}
            worst = max(worst, float(np.max(np.abs(rf.x - ro.x))))
            rs = osqp.solve(qp)
            worst_osqp = max(worst_osqp, float(np.max(np.abs(rf.x - rs.x))
                                               / (1.0 + np.max(np.abs(rs.x)))))
            assert qp.kkt_residual_rel(rf.x, rf.z) <= 1e-9
    assert worst <= AGREE, worst
    assert worst_osqp <= 1e-6, worst_osqp


def test_fast_controller_follows_the_oracle_in_closed_loop():
    """Fast and oracle controllers in one closed loop (E4 preset, G5 after 10 s, with
    increment limits so that constraints bind): every applied du within 1e-9."""
    from auvftc.model import dynamics
    p = load_vehicle("thesis_code")
    du = {"du_min": [-v for v in STRESS_DU], "du_max": list(STRESS_DU)}
    fast = MPCNPL(p, MPCSettings.preset("E4", kernel="fast", **du))
    oracle = MPCNPL(p, MPCSettings.preset("E4", kernel="reference",
                                          qp_settings={"tol": ORACLE_TOL}, **du))
    x = np.array([0.0, 0.0, np.pi / 15, 0.0, 0.0, 0.0])
    worst, constrained = 0.0, 0
    for k in range(80):
        g = np.ones(3) if k < 50 else np.array([0.25, 0.5, 0.75])
        of, oo = fast.step(x, g, 0.2 * k), oracle.step(x, g, 0.2 * k)
        assert not of.fallback and not oo.fallback
        worst = max(worst, float(np.max(np.abs(fast.last_info["du"]
                                               - oracle.last_info["du"]))))
        constrained += fast.last_info["qp_iterations"] > 0
        x = dynamics.integrate(p, x, of.tau_cmd, 0.2, gamma=g, substeps=4)
    assert worst <= AGREE and constrained > 10


@pytest.mark.parametrize("backend", ["rnn", "osqp", "daqp"])
def test_every_backend_takes_the_fast_qp_data(backend):
    p = load_vehicle("thesis_code")
    ref = MPCNPL(p, MPCSettings.preset("E4", kernel="reference", qp_backend=backend))
    fast = MPCNPL(p, MPCSettings.preset("E4", kernel="fast", qp_backend=backend))
    x = np.array([0.0, 0.0, np.pi / 15, 0.0, 0.0, 0.0])
    from auvftc.bench.common import quiet_c_stdout
    with quiet_c_stdout():
        for k in range(5):
            a, b = ref.step(x, np.ones(3), 0.2 * k), fast.step(x, np.ones(3), 0.2 * k)
            assert not a.fallback and not b.fallback
            # the rnn reference stops at its own tolerance (relative 1e-9)
            tol = 1e-6 if backend == "rnn" else 1e-7
            np.testing.assert_allclose(b.tau_cmd, a.tau_cmd, rtol=0, atol=tol)


def test_non_finite_prediction_falls_back_with_the_reference_reason():
    p = load_vehicle("thesis_code")
    ctrls = [MPCNPL(p, MPCSettings.preset("E4", kernel=k)) for k in ("reference", "fast")]
    x = np.array([0.0, 0.0, 0.0, 1e154, 0.0, 0.0])        # overflows the prediction
    outs = [c.step(x, np.ones(3), 0.0) for c in ctrls]
    assert outs[0].status == outs[1].status and outs[1].fallback, [o.status for o in outs]


def test_settings_and_solver_reject_an_unknown_kernel():
    with pytest.raises(ConfigError, match="kernel"):
        MPCSettings(kernel="numba")
    with pytest.raises(ConfigError, match="kernel"):
        RNNSolver(kernel="numba")
    assert MPCSettings().kernel == "fast"


def test_trusted_qp_with_an_indefinite_H_is_refused_by_the_fast_network():
    qp = QP.trusted(-np.eye(2), np.zeros(2), np.eye(2), -np.ones(2), np.ones(2))
    with pytest.raises(ConfigError, match="positive definite"):
        RNNSolver(kernel="fast").solve(qp)
    with pytest.raises(ConfigError, match="positive definite"):
        qp.cholesky


def test_fast_network_infeasible_and_zero_rows():
    H, f = np.eye(2), np.array([1.0, -1.0])
    E = np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    qp = QP(H, f, E, [-np.inf, 1.0, -np.inf], [0.0, np.inf, 0.0])
    r = RNNSolver(kernel="fast", max_iter=5000).solve(qp)
    assert r.status == "infeasible" and np.all(np.isfinite(r.x))
    bad = QP(np.eye(2), np.zeros(2), np.array([[0.0, 0.0], [1.0, 0.0]]), [1.0, -1.0],
             [2.0, 1.0])
    assert RNNSolver(kernel="fast").solve(bad).status == "infeasible"


def test_fast_network_matches_osqp_on_random_qps():
    from test_qp import ACC, N_CHUNKS, random_cases, rel_err
    fast, ref = RNNSolver(kernel="fast"), OSQPSolver()
    bad = []
    from auvftc.bench.common import quiet_c_stdout
    with quiet_c_stdout():
        for chunk in range(N_CHUNKS):
            for qp, meta in random_cases(chunk):
                ro, rf = ref.solve(qp), fast.solve(qp)
                err = rel_err(rf.x, ro.x)
                if not (ro.status == "solved" and rf.status == "solved" and err <= ACC):
                    bad.append((meta, ro.status, rf.status, rf.iterations, err))
    assert not bad, bad


def test_fast_controller_pickles_and_continues_identically():
    """Through the FMU state's own (safe) pickler: the kernel keeps no C pointers."""
    import io
    from auvftc.fmi.state import _StatePickler, _StateUnpickler
    p = load_vehicle("thesis_code")
    c = MPCNPL(p, MPCSettings.preset("E4", kernel="fast"))
    x = np.array([0.0, 0.0, np.pi / 15, 0.0, 0.0, 0.0])
    c.step(x, np.ones(3), 0.0)
    buf = io.BytesIO()
    _StatePickler(buf, None).dump(c)
    d = _StateUnpickler(io.BytesIO(buf.getvalue()), None).load()
    a, b = c.step(x, np.ones(3), 0.2), d.step(x, np.ones(3), 0.2)
    assert d.kernel == "fast"
    np.testing.assert_array_equal(a.tau_cmd, b.tau_cmd)


def _full_preview(ctrl, x, t):
    """The reference path's r_bar at (x_hat, t): every point r(t + i Ts) evaluated, the
    dither at the controller's current levels, the heading aligned (the oracle)."""
    from auvftc.controllers.mpc import align_heading
    r = ctrl.reference_preview(t + ctrl._lead)
    align_heading(r, float(x[2]))
    return r


def _fresh_preview(ctrl, x, t):
    """The fast preview of a controller without a cache (rebuilt point by point)."""
    from auvftc.controllers.mpc import align_heading
    c = MPCNPL(ctrl.params, ctrl.settings, core=False)
    if ctrl.excitation is not None:
        c.excitation.level[:] = ctrl.excitation.level
    r, smooth = c.reference_preview_fast(t)
    align_heading(r, float(x[2]), smooth)
    return r


def test_incremental_preview_equals_the_full_evaluation_over_an_e4_2_run():
    """E4.2-like closed loop (E4 preset: cosine, N = 20; LOE G5 from t = 10 s), 1000
    samples at t = k Ts as the units' sample clock: the fast path's r_bar (shifted by one
    row per sample, one new point) equals the reference path's full evaluation to 1e-12
    and a preview rebuilt from nothing bit for bit; a jump in t, a repeated t, a reset
    and a pickled copy (an FMU state) keep it so."""
    import io
    from auvftc.fmi.state import _StatePickler, _StateUnpickler
    from auvftc.model import dynamics
    p = load_vehicle("thesis_code")
    # the Python orchestration's preview cache (the C core has its own:
    # tests/test_standalone_mpcrnn.py compares the two)
    ctrl = MPCNPL(p, MPCSettings.preset("E4", kernel="fast"), core=False)
    assert ctrl.kernel == "fast", ctrl.kernel_note
    Ts = ctrl.Ts
    x = np.array([0.0, 0.0, np.pi / 15, 0.0, 0.0, 0.0])
    worst, shifted, k = 0.0, 0, 0
    ks = [*range(0, 400), *range(450, 700), 699, *range(700, 1050)]   # a jump, a repeat
    for n, k in enumerate(ks):
        g = np.ones(3) if k < 50 else np.array([0.25, 0.5, 0.75])
        t = k * Ts
        shifted += ctrl._pv_k == k - 1
        out = ctrl.step(x, g, t)
        assert not out.fallback
        r = ctrl.last_info["problem"].r_bar
        worst = max(worst, float(np.max(np.abs(r - _full_preview(ctrl, x, t)))))
        if n % 97 == 0:
            np.testing.assert_array_equal(r, _fresh_preview(ctrl, x, t))
        if k == 800:
            ctrl.reset(out.tau_cmd)
        if k == 900:             # continue on a copy restored from a state
            buf = io.BytesIO()
            _StatePickler(buf, None).dump(ctrl)
            ctrl = _StateUnpickler(io.BytesIO(buf.getvalue()), None).load()
            assert ctrl._pv_k == k and ctrl._pv_ref is ctrl.reference
        x = dynamics.integrate(p, x, out.tau_cmd, Ts, gamma=g, substeps=4)
    assert worst <= 1e-12, worst
    assert shifted >= len(ks) - 5       # first sample, the jump, the repeat, the reset


def test_incremental_preview_with_the_dither_a_heading_wrap_and_off_the_grid():
    from auvftc.controllers.reference import Waypoints
    p = load_vehicle("thesis_code")
    x = np.array([0.2, 0.1, 3.0, 0.0, 0.0, 0.0])
    # the excitation on (levels rising with a large P_gamma): the dither is added at
    # the sample-index times to the kept nominal preview
    on = MPCNPL(p, MPCSettings.preset("E4", kernel="fast", excitation={"enabled": True}),
                core=False)
    # a heading reference through +-pi within one sample: align_heading must unwrap
    wrap = MPCNPL(p, MPCSettings.preset("E4", kernel="fast", reference=Waypoints(
        [0.0, 10.0, 10.2, 40.0], [[0, 0, 2.0], [1, 1, 3.1], [1, 1, -3.1], [2, 2, -2.0]])),
                  core=False)
    for ctrl, kw in ((on, {"Pw_diag": [1e-2] * 3}), (wrap, {})):
        worst, smooth = 0.0, set()
        for k in range(120):
            t = k * ctrl.Ts
            ctrl.step(x, np.ones(3), t, **kw)
            r = ctrl.last_info["problem"].r_bar
            worst = max(worst, float(np.max(np.abs(r - _full_preview(ctrl, x, t)))))
            smooth.add(ctrl._pv_jumps == 0)
        assert worst <= 1e-12, worst
    assert on.excitation_level.tolist() == [1.0, 1.0]
    assert smooth == {True, False}      # the wrap entered and left the preview
    # off the sample grid (t != k Ts): the full evaluation, and no cache kept
    t = 3.3 * wrap.Ts + 1e-3
    wrap.step(x, np.ones(3), t)
    np.testing.assert_array_equal(wrap.last_info["problem"].r_bar,
                                  _full_preview(wrap, x, t))
    assert wrap._pv_k is None


def test_no_compiler_falls_back_to_the_reference_with_a_warning(no_compiler):
    p = load_vehicle("thesis_code")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        c = MPCNPL(p, MPCSettings.preset("E4", kernel="fast"))
    assert c.kernel == "reference" and "no C compiler" in c.kernel_note
    assert c._solver.kernel == "reference"
    assert any(issubclass(w.category, clib.KernelFallbackWarning) for w in caught)
    out = c.step(np.array([0.0, 0.0, np.pi / 15, 0.0, 0.0, 0.0]), np.ones(3), 0.0)
    assert not out.fallback


def _copy_kernel_sources(dest):
    """The three C kernels and the model headers they include, at their places in a copy
    ``dest`` of the package folder; returns (mpc_build.c, plant_rk4.c, auv_dynamics.h)."""
    header = plant_kernel_mod.SOURCE.parent / "auv_dynamics.h"
    sens = plant_kernel_mod.SOURCE.parent / "auv_sensitivity.h"
    out = []
    for path in (kernel_mod.SOURCE, plant_kernel_mod.SOURCE, obs_kernel_mod.SOURCE, header,
                 sens):
        target = dest / path.relative_to(clib._PACKAGE_DIR)
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(path, target)
        out.append(target)
    return out[0], out[1], out[3]


def test_library_key_hashes_the_included_headers(tmp_path, monkeypatch):
    """The key covers the files a source includes (``#include "..."``, relative to the
    including file), not where the package is: editing the model header changes the key
    of every kernel including it (they are rebuilt); a missing header is reported."""
    mpc, plant, header = _copy_kernel_sources(tmp_path / "auvftc")
    assert [n for n, _ in clib.includes(mpc)] == ["../../model/kernel/auv_dynamics.h",
                                                  "../../model/kernel/auv_sensitivity.h"]
    assert clib.includes(plant) == [("auv_dynamics.h", header.resolve())]
    assert clib.includes(rnn_fast.SOURCE) == []
    # a copy elsewhere has the key of the package's own source (shipped libraries match)
    assert clib.library_key(mpc) == clib.library_key(kernel_mod.SOURCE)
    before = (clib.library_key(mpc), clib.library_key(plant))
    header.write_text(header.read_text() + "\n/* edited */\n")
    after = (clib.library_key(mpc), clib.library_key(plant))
    assert after[0] != before[0] and after[1] != before[1]
    assert clib.library_key(mpc) == after[0]                   # deterministic
    header.unlink()
    monkeypatch.setattr(clib, "_ROOTS", [])
    lib, why = clib.find_or_build(mpc)
    assert lib is None and "auv_dynamics.h" in why and "missing" in why, why


@pytest.fixture(scope="module")
def mpcrnn_fmu(tmp_path_factory):
    from auvftc.fmi.build import build_all
    (fmu,) = build_all(tmp_path_factory.mktemp("fmus"), ["MPCRNN"])
    return fmu


def test_fmu_ships_the_kernels_and_needs_no_compiler(mpcrnn_fmu, tmp_path):
    from auvftc.controllers.kernel import core as core_mod
    resources, env = unpack_without_compiler(
        mpcrnn_fmu, (kernel_mod.SOURCE, rnn_fast.SOURCE, core_mod.SOURCE), tmp_path)
    code = ("import auvftc, sys; assert auvftc.__file__.startswith(sys.argv[1]); "
            "from auvftc import clib; from auvftc.controllers.kernel import SOURCE as a; "
            "from auvftc.qp.rnn_fast import SOURCE as b; from auvftc.qp import RNNSolver; "
            "print(clib.find_or_build(a)[1]); print(clib.find_or_build(b)[1]); "
            "print(RNNSolver(kernel='fast').kernel)")
    out = subprocess.run([sys.executable, "-c", code, str(resources)], env=env,
                         capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.split("\n")
    assert lines[0].startswith("shipped") and lines[1].startswith("shipped"), out.stdout
    assert lines[2] == "fast"
    assert not (tmp_path / "cache").exists()       # nothing was compiled in the host


def test_fmu_without_its_libraries_compiles_the_bundled_sources(mpcrnn_fmu, tmp_path):
    """A host where the shipped libraries do not fit (here: removed) compiles the kernels
    from the FMU's bundled sources, the model header they include travelling with them."""
    with zipfile.ZipFile(mpcrnn_fmu) as z:
        names = [n for n in z.namelist() if f"/{clib.SHIPPED_DIR}/" not in n]
        assert "resources/auvftc/model/kernel/auv_dynamics.h" in names
        z.extractall(tmp_path / "unpacked", members=names)
    resources = tmp_path / "unpacked" / "resources"
    env = {**os.environ, "AUVFTC_CACHE_DIR": str(tmp_path / "cache"),
           "PYTHONPATH": str(resources)}
    code = ("import auvftc, sys; assert auvftc.__file__.startswith(sys.argv[1]); "
            "from auvftc import clib; from auvftc.fmi.build import KERNEL_SOURCES; "
            "[print(s.name, clib.find_or_build(s)[1]) for s in KERNEL_SOURCES]")
    out = subprocess.run([sys.executable, "-c", code, str(resources)], env=env,
                         capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    lines = out.stdout.strip().split("\n")
    from auvftc.fmi.build import KERNEL_SOURCES
    assert len(lines) == len(KERNEL_SOURCES) and all(" compiled " in line for line in lines), \
        out.stdout
    # the same keys as the package's own sources: the header is part of each key
    built = sorted(p.name for p in (tmp_path / "cache").glob("*.so"))
    from auvftc.fmi.build import KERNEL_SOURCES
    assert built == sorted(clib.library_name(s) for s in KERNEL_SOURCES)


def test_fmus_in_one_host_process_use_their_shipped_kernels(tmp_path):
    """fmpy runs a LinearMPC FMU (which imports the controllers, kernel module included,
    from its own folder and deletes that folder afterwards), then the MPCRNN FMU in the
    same process, without a compiler: the MPCRNN FMU must find the kernels in its own
    bundle (auvftc.clib.add_package_root), not fall back."""
    from auvftc.fmi.build import build_all
    fmus = build_all(tmp_path / "fmus", ["LinearMPC", "MPCRNN"])
    empty = tmp_path / "bin"
    empty.mkdir()
    env = {**os.environ, "PATH": str(empty), "AUVFTC_CACHE_DIR": str(tmp_path / "cache")}
    env.pop("CC", None)
    code = ("import sys, fmpy\n"
            "for p in sys.argv[1:]:\n"
            "    fmpy.simulate_fmu(p, stop_time=0.4, output_interval=0.2)\n"
            "loaded = [(name, why) for k, m in sys.modules.items()\n"
            "          if k.startswith('auvftc_') and k.endswith('.clib')\n"
            "          for (_, name), (_, why) in m._FUNCTIONS.items()]\n"
            "print(*sorted({name for name, _ in loaded}),\n"
            "      all(why.startswith('shipped') for _, why in loaded))\n")
    out = subprocess.run([sys.executable, "-c", code, *map(str, sorted(fmus))], env=env,
                         capture_output=True, text=True, cwd=tmp_path)
    assert out.returncode == 0, out.stderr
    assert "KernelFallbackWarning" not in out.stderr, out.stderr
    names = out.stdout.split()
    # the MPC-RNN sample runs the C core (mpcrnn_core_lib); mpc_build and rnn_fast are
    # loaded by the controller's build kernel and QP solver objects
    assert names[-1] == "True" and {"mpc_build", "rnn_fast", "mpcrnn_lib_step"} <= set(names), \
        (out.stdout, out.stderr)
