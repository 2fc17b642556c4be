"""The C forms of qp_backend "daqp" and "osqp" (src/auvftc/standalone/c/auvftc_qp_dense.c)
against the pip packages they stand for (through auvftc.qp's DAQPSolver and OSQPSolver, the
Python MPCRNN FMU's backends), and the standalone MPCRNN core running them against the
Python MPCNPL (kernel "reference", the same backend) on an E4.2 closed-loop stream.

Tolerances: x and the objective to 1e-8 relative (REL) where both answers are exact: DAQP
and the C dual active-set method solve the KKT system of the final working set, OSQP and
its C form polish the ADMM answer onto the guessed active set, so the two x of the same
strictly convex QP (unique x) agree to what the KKT systems' conditioning leaves of double
rounding (observed <= 4e-13); 1e-8 leaves margin for cond(H) ~ 1e6 and fails an answer
that is not the solution. An unpolished OSQP answer (no active row guessed, or the polish
rejected: the C form does the same) is an ADMM iterate, checked against the exact solution
to its own accuracy (OSQP_ACC). Iteration counts: DAQP's are not compared (the C path
refactors where DAQP updates its LDL', and takes other steps); the ADMM iteration counts
and polish outcomes equal OSQP's on nearly every QP (asserted on the E4.2 QPs). Statuses
equal; for DAQP the status its exit flag maps to (DAQP_STATUS): DAQPSolver turns a
non-finite x of an infeasible exit into "numerical_error", which depends on what DAQP leaves
in its buffers.
"""

from __future__ import annotations

import ctypes
import dataclasses
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from auvftc.bench.common import scenario_variant
from auvftc.bench.qp import STRESS_DU
from auvftc.controllers import MPCNPL, MPCSettings
from auvftc.controllers.kernel.core import setting_value
from auvftc.experiments.experiment import (controller_settings, observer_settings,
                                           plant_config_extra)
from auvftc.experiments.scenario import OBSERVER_FMUS, load_scenario
from auvftc.model.faults import apply_faults, loe_faults
from auvftc.model.plant import Plant, PlantConfig
from auvftc.model.vehicle import load_vehicle
from auvftc.observers import make_observer
from auvftc.qp import QP
from auvftc.qp.daqp_backend import DAQP_STATUS, DAQPSolver
from auvftc.qp.osqp_backend import OSQPSolver

ROOT = Path(__file__).resolve().parents[1]
C_DIR = ROOT / "src" / "auvftc" / "standalone" / "c"
FLAGS = ["-std=c11", "-O2", "-ffp-contract=off", "-fPIC", "-shared", "-Wall", "-Wextra",
         "-fno-math-errno"]
STATUSES = ("solved", "max_iter", "infeasible", "numerical_error")
#: x and objective agreement (module docstring)
REL = 1e-8
#: closed-loop samples (the fault G5 starts at k = 50)
STEPS = 200
REAL, INT, BOOL, CHOICE = range(4)


def _compile(tmp_path_factory, name: str, sources: list[Path]) -> ctypes.CDLL:
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("gcc is not available: the standalone C sources cannot be compiled")
    out = tmp_path_factory.mktemp(name) / f"lib{name}.so"
    res = subprocess.run([gcc, *FLAGS, "-o", str(out), *map(str, sources), "-lm"],
                         capture_output=True, text=True)
    assert res.returncode == 0, res.stderr
    assert "warning" not in res.stderr, res.stderr
    return ctypes.CDLL(str(out))


@pytest.fixture(scope="module")
def qplib(tmp_path_factory):
    so = _compile(tmp_path_factory, "qpdense",
                  [C_DIR / "auvftc_qp_dense.c", C_DIR / "auvftc_qp_dense_testapi.c"])
    P, I = ctypes.c_void_p, ctypes.c_int
    so.auvftc_qp_test_daqp.argtypes = [I, I] + [P] * 10
    so.auvftc_qp_test_daqp.restype = I
    so.auvftc_qp_test_osqp.argtypes = [I, I] + [P] * 8 + [I] + [P] * 4
    so.auvftc_qp_test_osqp.restype = I
    so.auvftc_qp_test_kkt_rel.argtypes = [I, I] + [P] * 7
    so.auvftc_qp_test_kkt_rel.restype = ctypes.c_double
    return so


@pytest.fixture(scope="module")
def corelib(tmp_path_factory):
    so = _compile(tmp_path_factory, "mpcrnn_qp", [C_DIR / "mpcrnn_core_lib.c"])
    P, D, I, S = ctypes.c_void_p, ctypes.c_double, ctypes.c_int, ctypes.c_size_t
    sig = {"mpcrnn_lib_sizeof": (S, [I]), "mpcrnn_lib_n_fields": (S, []),
           "mpcrnn_lib_field": (ctypes.c_char_p, [I, P, P]),
           "mpcrnn_config_defaults": (None, [P]),
           "mpcrnn_config_set_real": (I, [P, ctypes.c_char_p, P, I, P]),
           "mpcrnn_config_set_int": (I, [P, ctypes.c_char_p, I, P]),
           "mpcrnn_config_set_choice": (I, [P, ctypes.c_char_p, ctypes.c_char_p, P]),
           "mpcrnn_lib_init": (I, [P, P, P, P]),
           "mpcrnn_lib_sample": (I, [P, D, P, P, P, P])}
    for name, (res_t, args) in sig.items():
        fn = getattr(so, name)
        fn.restype, fn.argtypes = res_t, args
    return so


def _buf(a) -> np.ndarray | None:
    return None if a is None else np.ascontiguousarray(a, dtype=float)


def _ptr(a: np.ndarray | None):
    return None if a is None else a.ctypes.data


def _data(qp: QP) -> list[np.ndarray]:
    return [_buf(v) for v in (qp.H, qp.f, qp.E, qp.lower, qp.upper)]


def c_daqp(lib, qp: QP, z_warm=None):
    """(status, x, z, iterations) of the C "daqp" solver."""
    n, m = qp.n, qp.m
    x, z, it = np.zeros(n), np.zeros(max(m, 1)), ctypes.c_int()
    data, zw = _data(qp), _buf(z_warm)
    rc = lib.auvftc_qp_test_daqp(n, m, *map(_ptr, data), _ptr(zw), None, _ptr(x), _ptr(z),
                                 ctypes.byref(it))
    assert rc >= 0
    return STATUSES[rc], x, z[:m], it.value


def c_osqp(lib, qp: QP, x_warm=None, z_warm=None, settings=None, rho: float = 0.0):
    """(status, x, z, iterations, kkt, rho, polished) of the C "osqp" backend
    (OSQPSolver.solve's logic), starting from ``rho`` (0: the setting's) and returning the
    one adaptive rho left (OSQP keeps it in the workspace that OSQPSolver reuses for a QP
    of the same shape: see RhoChain) and status_polish (1: polished)."""
    n, m = qp.n, qp.m
    x, z, it, info = np.zeros(n), np.zeros(max(m, 1)), ctypes.c_int(), np.array([0, 0, rho])
    data, xw, zw, st = _data(qp), _buf(x_warm), _buf(z_warm), _buf(settings)
    rc = lib.auvftc_qp_test_osqp(n, m, *map(_ptr, data), _ptr(xw), _ptr(zw), _ptr(st), 1,
                                 _ptr(x), _ptr(z), ctypes.byref(it), _ptr(info))
    assert rc >= 0
    return STATUSES[rc], x, z[:m], it.value, info[1], info[2], int(info[0])


class RhoChain:
    """The C side of one OSQPSolver's workspace: the rho its next solve starts from (the
    setting's after a new setup, the last adapted one after an in-place update)."""

    def __init__(self, solver: OSQPSolver) -> None:
        self.solver, self.rho, self.setups = solver, 0.0, solver.setups

    def solve(self, lib, qp: QP, warm=None):
        """OSQPSolver.solve(qp, warm) and the C backend from the same state."""
        ref = self.solver.solve(qp, warm_start=warm)
        if self.solver.setups != self.setups:      # a fresh workspace: rho = the setting
            self.rho, self.setups = 0.0, self.solver.setups
        xw = None if warm is None else np.asarray(warm.x)
        zw = None if warm is None else np.asarray(warm.z)
        res = c_osqp(lib, qp, xw, zw, rho=self.rho)
        self.rho = res[5]
        return ref, res


def objective(qp: QP, x: np.ndarray) -> float:
    return float(0.5 * x @ qp.H @ x + qp.f @ x)


def assert_same_solution(qp: QP, x_c: np.ndarray, x_py: np.ndarray, what: str) -> None:
    scale = max(float(np.abs(x_py).max()), 1e-6)
    err = float(np.abs(x_c - x_py).max()) / scale
    assert err <= REL, f"{what}: x differs by {err:.3g} relative"
    fo_c, fo_py = objective(qp, x_c), objective(qp, x_py)
    assert abs(fo_c - fo_py) <= REL * max(abs(fo_py), 1e-6), f"{what}: {fo_c!r} vs {fo_py!r}"


# ---- seeded random QPs ---------------------------------------------------------------------

def random_qp(rng: np.random.Generator, kind: str) -> QP:
    """A strictly convex QP, n <= 24 variables, m <= 49 two-sided rows: some one-sided
    (infinite bounds), some equality rows, active and inactive rows around a feasible point
    (kind "feasible"), or with a conflicting row triple (kind "infeasible": the bounds of
    rows 0, 1 force x_0 + x_1 >= 2 while row 2 asks x_0 + x_1 <= 1)."""
    n = int(rng.integers(2, 25))
    m = int(rng.integers(3 if kind == "infeasible" else 0, 50))
    A = rng.standard_normal((n, n))
    H = A @ A.T + 0.1 * np.eye(n)
    if rng.random() < 0.3:
        H *= 10.0 ** rng.uniform(-2, 4)
    f = rng.standard_normal(n) * 10.0 ** rng.uniform(-1, 2)
    E = rng.standard_normal((m, n))
    x0 = rng.standard_normal(n)
    s = E @ x0
    lo, hi = s - rng.uniform(0, 1, m), s + rng.uniform(0, 1, m)
    r = rng.random(m)
    lo[r < 0.15] = -np.inf
    hi[(r >= 0.15) & (r < 0.3)] = np.inf
    eq = rng.random(m) < 0.1
    lo[eq] = hi[eq] = s[eq]
    if kind == "infeasible":
        E[:3] = 0.0
        E[0, 0] = E[1, 1] = 1.0
        E[2, :2] = 1.0
        lo[:3] = [1.0, 1.0, -np.inf]
        hi[:3] = [np.inf, np.inf, 1.0]
    return QP(H, f, E, lo, hi)


@pytest.fixture(scope="module")
def random_qps():
    rng = np.random.default_rng(20261225)
    return ([random_qp(rng, "feasible") for _ in range(270)] +
            [random_qp(rng, "infeasible") for _ in range(30)])


def test_daqp_against_the_package_on_random_qps(qplib, random_qps):
    solver = DAQPSolver()
    statuses = []
    for i, qp in enumerate(random_qps):
        ref = solver.solve(qp)
        expect = DAQP_STATUS[ref.info["exitflag"]]
        status, x, z, _ = c_daqp(qplib, qp)
        assert status == expect, (i, status, expect)
        statuses.append(status)
        if status == "solved":
            assert_same_solution(qp, x, ref.x, f"daqp QP {i}")
            assert qp.kkt_residual_rel(x, z) <= 1e-9
    assert statuses.count("infeasible") == 30 and statuses.count("solved") == 270


def test_daqp_warm_start_changes_the_path_not_the_answer(qplib, random_qps):
    """The previous z seeds the working set (DAQPSolver's dual_start): the answer of a
    perturbed QP from the exact active set, from a wrong one (signs flipped) and cold."""
    rng = np.random.default_rng(7)
    solver = DAQPSolver()
    fewer = 0
    for i, qp in enumerate(random_qps[:120]):
        cold = c_daqp(qplib, qp)
        if cold[0] != "solved" or not np.any(cold[2]):
            continue
        ref = solver.solve(qp, warm_start=cold[2])
        assert ref.status == "solved"
        warm = c_daqp(qplib, qp, cold[2])
        wrong = c_daqp(qplib, qp, -cold[2] + rng.standard_normal(qp.m))
        for name, res in (("warm", warm), ("wrong", wrong)):
            assert res[0] == "solved", (i, name)
            assert_same_solution(qp, res[1], ref.x, f"daqp QP {i} {name} start")
        assert warm[3] <= 1, (i, warm[3])   # the exact active set: no change needed
        fewer += warm[3] < cold[3]
    assert fewer > 30


#: how close an unpolished OSQP answer is to the solution, relative to max |x|: ADMM stops
#: at eps_abs = eps_rel = 1e-10 on the residuals, which leaves up to 1.8e-8 on the QPs
#: here (observed; cond(H) ~ 1e3-1e4), so a bound well above that and far below the
#: difference a wrong active set makes
OSQP_ACC = 1e-6
#: the closed loop with osqp, per input component relative to max(|tau_i|, 1e-3): an
#: unpolished answer's error (above) is held on in u(k-1) and read relative to the
#: smaller components (observed 1.8e-6), so 10x that
LOOP_OSQP = 2e-5


def assert_osqp_solution(qp: QP, res, ref, what: str) -> bool:
    """The C backend's answer ``res`` (c_osqp) against OSQPSolver's ``ref``. Both polished
    (status_polish 1): both are the exact solution of the same active set, to REL. OSQP
    does not polish where it guesses no active row (status_polish 2) and may reject a
    polished answer (-1), and so does the C form: such an answer is an ADMM iterate, only
    within OSQP_ACC of the solution, so it is checked against the exact solution (DAQP's)
    to OSQP_ACC, the C one to REL where it was polished. The polish statuses must agree
    on most QPs (checked by the callers through the return value: True if the REL
    comparison with OSQP held)."""
    x_c, polished = res[1], res[6]
    if ref.info["status_polish"] == 1 and polished == 1:
        assert_same_solution(qp, x_c, ref.x, what)
        return True
    exact = DAQPSolver().solve(qp).x
    scale = max(float(np.abs(exact).max()), 1e-6)
    if polished == 1:
        assert_same_solution(qp, x_c, exact, what + " (exact)")
    assert float(np.abs(x_c - exact).max()) <= OSQP_ACC * scale, what
    assert float(np.abs(ref.x - exact).max()) <= OSQP_ACC * scale, what + " (OSQP)"
    return False


def test_osqp_against_the_package_on_random_qps(qplib, random_qps):
    chain = RhoChain(OSQPSolver())
    statuses = []
    polished = 0
    for i, qp in enumerate(random_qps):
        ref, res = chain.solve(qplib, qp)
        status, x, z, _, kkt = res[:5]
        assert status == ref.status, (i, status, ref.status)
        statuses.append(status)
        if status == "solved":
            polished += assert_osqp_solution(qp, res, ref, f"osqp QP {i}")
            assert kkt <= 1e-6 and qp.kkt_residual_rel(x, z) <= 1e-6
        else:   # OSQPSolver's fallback_x (zeros, no warm start) and z = 0
            assert not np.any(x) and not np.any(z)
    assert statuses.count("infeasible") == 30 and statuses.count("solved") == 270
    assert polished > 200


def test_kkt_residual_matches_the_python_one(qplib, random_qps):
    rng = np.random.default_rng(3)
    for qp in random_qps[:60]:
        x = rng.standard_normal(qp.n)
        z = rng.standard_normal(qp.m) * (rng.random(qp.m) < 0.5)
        data = _data(qp)
        got = qplib.auvftc_qp_test_kkt_rel(qp.n, qp.m, *map(_ptr, data), _ptr(_buf(x)),
                                           _ptr(_buf(z)))
        assert got == pytest.approx(qp.kkt_residual_rel(x, z), rel=1e-12)


def test_osqp_settings_reach_the_solver(qplib, random_qps):
    """A loose tolerance without polishing gives an inexact answer in fewer iterations;
    max_iter = 1 stops with "max_iter" (as OSQPSolver maps OSQP_MAX_ITER_REACHED)."""
    qp = next(q for q in random_qps if c_osqp(qplib, q)[0] == "solved" and
              c_osqp(qplib, q)[3] > 50)
    tight = c_osqp(qplib, qp)
    # rho sigma alpha eps_abs eps_rel eps_prim_inf eps_dual_inf delta ar_tol max_iter
    # scaling adaptive_rho ar_interval check_termination check_dualgap polishing
    # polish_refine_iter warm_starting kkt_check
    base = [0.1, 1e-6, 1.6, 1e-10, 1e-10, 1e-4, 1e-4, 1e-6, 5.0, 100000, 10, 1, 50, 25, 1, 1,
            20, 1, 1e-6]
    loose = list(base)
    loose[3] = loose[4] = 1e-3
    loose[15] = 0
    loose[18] = 1.0
    res = c_osqp(qplib, qp, settings=loose)
    assert res[0] == "solved" and res[3] < tight[3]
    assert np.abs(res[1] - tight[1]).max() > 1e-9
    one = list(base)
    one[9] = 1
    assert c_osqp(qplib, qp, settings=one)[0] == "max_iter"
    py = OSQPSolver(max_iter=1).solve(qp)
    assert py.status == "max_iter"


# ---- the MPC's own QPs (E4.2) ----------------------------------------------------------------

def closed_loop(backend: str, stress: bool, steps: int = STEPS):
    """E4.2's "AFT MPC-RNN + dual EKF" with qp_backend = ``backend`` and kernel =
    "reference" (the Python FMU's oracle path) in process, LOE fault G5: as
    tests/test_standalone_mpcrnn.py records its streams; ``stress``: with the increment
    limits STRESS_DU (auvftc.bench.qp's stress stream: most QPs with active rows, the
    thesis tuning's are nearly all unconstrained). Returns the vehicle, settings,
    controller, sample times, controller inputs, outputs, status texts and the QP of
    each sample (with the warm start the controller gave its solver)."""
    scn = load_scenario("e4_2")
    v = scenario_variant(scn, "AFT MPC-RNN + dual EKF", "MPCRNN", "DualEKF")
    plant_p, model_p = load_vehicle(scn.plant_model), load_vehicle(scn.model)
    cfg = {"x0": list(scn.x0), "seed": scn.seed, "drift_sigma": 0.0,
           "drift_bound": scn.drift_bound, **plant_config_extra(dict(scn.plant))}
    plant = Plant(plant_p, PlantConfig.from_dict(cfg))
    faults = loe_faults(scn.cases["G5"], onset=scn.onset, ramp=scn.ramp)
    obs = make_observer(OBSERVER_FMUS[v.observer], model_p, observer_settings(scn, v))
    d = dict(controller_settings(scn, v))
    d.update(qp_backend=backend, kernel="reference")
    if stress:
        d.update(du_min=[-v for v in STRESS_DU], du_max=list(STRESS_DU))
    settings = MPCSettings.from_dict(d)
    ctrl = MPCNPL(model_p, settings)
    assert ctrl.kernel == "reference"
    u = np.array(settings.u0, dtype=float)
    times, ins, outs, texts, qps = [], [], [], [], []
    for k in range(steps):
        t = k * scn.Ts
        est = obs.step(plant.y, u)
        row = np.concatenate([est.x_hat, est.gamma_hat, np.asarray(est.d_hat)[:2],
                              est.Pw_diag, [float(bool(est.adapting))]])
        warm = ctrl._warm
        ctrl.last_info = {}
        out = ctrl.step(row[:6], row[6:9], t, d_hat=(row[9], row[10], 0.0),
                        Pw_diag=row[11:14], adapting=bool(row[14]))
        prob = ctrl.last_info.get("problem")
        if prob is not None:
            qps.append((QP(prob.H, prob.f, prob.E, prob.lower, prob.upper), warm))
        status = 2 if out.fallback else (0 if out.status == "solved" else 1)
        times.append(t)
        ins.append(row)
        outs.append([*out.tau_cmd, status, float(out.fallback)])
        texts.append(out.status)
        u = np.array(out.tau_cmd, dtype=float)
        plant.step(apply_faults(u, t, faults, plant_p.tau_min, plant_p.tau_max), scn.Ts)
    return model_p, settings, np.array(times), np.array(ins), np.array(outs), texts, qps


_STREAMS: dict[tuple[str, bool], tuple] = {}


def stream(backend: str, stress: bool) -> tuple:
    """closed_loop(backend, stress), recorded once per module run."""
    key = (backend, stress)
    if key not in _STREAMS:
        _STREAMS[key] = closed_loop(backend, stress)
    return _STREAMS[key]


@pytest.fixture(scope="module")
def stream_daqp():
    return stream("daqp", False)


@pytest.mark.parametrize("stress", [False, True], ids=["e4_2", "du_limits"])
def test_the_mpc_qps_daqp(qplib, stress):
    """The QPs of the E4.2 loop, each with the controller's own warm start (the shifted
    previous solution), through DAQP and the C solver."""
    qps = stream("daqp", stress)[-1]
    assert len(qps) >= STEPS - 5
    solver = DAQPSolver()
    active = 0
    for i, (qp, warm) in enumerate(qps):
        ref = solver.solve(qp, warm_start=warm)
        zw = None if warm is None else np.asarray(warm.z)
        status, x, z, _ = c_daqp(qplib, qp, zw)
        assert status == DAQP_STATUS[ref.info["exitflag"]] == "solved", i
        assert_same_solution(qp, x, ref.x, f"E4.2 QP {i} (daqp)")
        active += bool(np.any(z))
    if stress:
        assert active > STEPS // 2   # most of these QPs have active rows


@pytest.mark.parametrize("stress", [False, True], ids=["e4_2", "du_limits"])
def test_the_mpc_qps_osqp(qplib, stress):
    """The QPs of the E4.2 loop with the controller's warm starts through OSQPSolver and
    the C backend (one workspace each: the adapted rho carried from QP to QP); the polish
    outcome (polished, rejected, nothing to polish) and the ADMM iteration count the same
    as OSQP's on nearly every QP."""
    qps = stream("osqp", stress)[-1]
    assert len(qps) >= STEPS - 5
    chain = RhoChain(OSQPSolver())
    polished = same_polish = same_iters = 0
    for i, (qp, warm) in enumerate(qps):
        ref, res = chain.solve(qplib, qp, warm)
        assert res[0] == ref.status == "solved", i
        polished += assert_osqp_solution(qp, res, ref, f"E4.2 QP {i} (osqp)")
        same_polish += res[6] == ref.info["status_polish"]
        same_iters += res[3] == ref.iterations
    if stress:
        assert polished > STEPS // 2
    assert same_polish >= 0.95 * len(qps) and same_iters >= 0.9 * len(qps), \
        (same_polish, same_iters, len(qps))


# ---- the MPCRNN core with qp_backend "daqp" / "osqp" ---------------------------------------------

class Err:
    def __init__(self, lib):
        self.buf = ctypes.create_string_buffer(lib.mpcrnn_lib_sizeof(2))

    @property
    def text(self) -> str:
        return self.buf.value.decode()


def table(lib) -> dict[str, int]:
    out = {}
    for i in range(lib.mpcrnn_lib_n_fields()):
        ints = (ctypes.c_int * 7)()
        offs = (ctypes.c_size_t * 2)()
        key = lib.mpcrnn_lib_field(i, ints, offs).decode()
        out[key] = ints[0]
    return out


def set_key(lib, cfg, key: str, value, typ: int, err: Err) -> int:
    k = key.encode()
    if typ == REAL:
        arr = np.ascontiguousarray(np.asarray(value, dtype=float).ravel())
        return lib.mpcrnn_config_set_real(cfg, k, arr.ctypes.data, arr.size, err.buf)
    if typ in (INT, BOOL):
        return lib.mpcrnn_config_set_int(cfg, k, int(value), err.buf)
    return lib.mpcrnn_config_set_choice(cfg, k, str(value).encode(), err.buf)


def c_config(lib, s: MPCSettings, extra: dict | None = None):
    """The C config of MPCSettings ``s`` as the FMI layer sets it from the settings text:
    every settings key, qp_settings.* only those the table gives (then ``extra``)."""
    cfg = ctypes.create_string_buffer(lib.mpcrnn_lib_sizeof(0))
    lib.mpcrnn_config_defaults(cfg)
    err = Err(lib)
    types = table(lib)
    qs = dict(s.qp_settings)
    for key, typ in types.items():
        if key.startswith("qp_settings."):
            value = qs.get(key.split(".", 1)[1])
        else:
            value = setting_value(s, key)
        if value is not None:
            assert set_key(lib, cfg, key, value, typ, err) == 0, (key, err.text)
    for key, value in (extra or {}).items():
        assert set_key(lib, cfg, key, value, types[key], err) == 0, (key, err.text)
    return cfg


def vehicle_flat(p) -> np.ndarray:
    return np.concatenate([np.ravel(p.M), np.ravel(p.D_lin), np.ravel(p.D_quad),
                           p.tau_min, p.tau_max, [p.r_max, p.psi_max]]).astype(float)


def init_core(lib, params, cfg):
    core = ctypes.create_string_buffer(lib.mpcrnn_lib_sizeof(1))
    veh = vehicle_flat(params)
    err = Err(lib)
    rc = lib.mpcrnn_lib_init(core, cfg, veh.ctypes.data, err.buf)
    return core, (err.text if rc else "")


def run_core(lib, params, settings, times, ins):
    core, msg = init_core(lib, params, c_config(lib, settings))
    assert msg == "", msg
    outs, texts = [], []
    err = Err(lib)
    for t, row in zip(times, ins):
        out = np.zeros(10)
        text = ctypes.create_string_buffer(64)
        row = np.ascontiguousarray(row, dtype=float)
        assert lib.mpcrnn_lib_sample(core, t, row.ctypes.data, out.ctypes.data, text,
                                     err.buf) == 0, err.text
        outs.append([*out[:3], out[7], out[8]])
        texts.append(text.value.decode())
    return np.array(outs), texts


@pytest.mark.parametrize("stress", [False, True], ids=["e4_2", "du_limits"])
@pytest.mark.parametrize("backend", ["daqp", "osqp"])
def test_core_against_python_mpcnpl(corelib, backend, stress):
    """The applied input, statuses and fallbacks (with their reasons) equal, sample by
    sample. daqp: to REL (1e-8 relative; both answers are the exact solution of the same
    working set). osqp: to LOOP_OSQP: where OSQP returns an unpolished answer (no active
    row detected, or its polish rejected) both answers are ADMM iterates, only as exact as
    the stopping rule (OSQP_ACC), and one sample where the two stop at different
    iterations (a residual within 6 % of its tolerance: 75 and 100 iterations) leaves a
    difference of 2e-6 N.m that the held input carries on (observed: 185 of the 200 E4.2
    samples and 198 of the stress stream's within REL, the largest 1.8e-6 relative)."""
    params, settings, times, ins, py, texts, _ = stream(backend, stress)
    c, ctexts = run_core(corelib, params, settings, times, ins)
    scale = np.maximum(np.abs(py[:, :3]), 1e-3)
    rel = np.abs(c[:, :3] - py[:, :3]) / scale
    k = int(rel.max(axis=1).argmax())
    print(f"\n{backend} {'du limits' if stress else 'e4_2'}: largest relative difference "
          f"{rel.max():.3g} (sample {k}); samples within 1e-8: "
          f"{int((rel.max(axis=1) <= REL).sum())} of {len(rel)}")
    assert rel.max() <= (REL if backend == "daqp" else LOOP_OSQP), \
        (backend, k, c[k, :3], py[k, :3])
    assert np.array_equal(c[:, 3:], py[:, 3:]), backend
    assert ctexts == texts
    assert texts.count("solved") >= STEPS - 5


# ---- settings ------------------------------------------------------------------------------------

@pytest.mark.parametrize("backend, key, value", [
    ("osqp", "qp_settings.lam", 50.0),          # a network setting
    ("osqp", "qp_settings.primal_tol", 1e-9),   # a DAQP setting
    ("daqp", "qp_settings.eps_abs", 1e-8),      # an OSQP setting
    ("daqp", "qp_settings.kernel", "fast"),
    ("rnn", "qp_settings.rho", 0.2),
])
def test_a_key_the_backend_does_not_take_is_refused_naming_it(corelib, backend, key, value):
    types = table(corelib)
    cfg = c_config(corelib, MPCSettings(qp_backend=backend), {key: value})
    _, msg = init_core(corelib, load_vehicle("thesis_code"), cfg)
    assert f"'{key}'" in msg and backend in msg, msg
    assert types[key] in (REAL, CHOICE)


def test_an_unknown_or_bad_qp_setting_is_refused_naming_it(corelib):
    cfg = ctypes.create_string_buffer(corelib.mpcrnn_lib_sizeof(0))
    corelib.mpcrnn_config_defaults(cfg)
    err = Err(corelib)
    one = np.array([1.0])
    assert corelib.mpcrnn_config_set_real(cfg, b"qp_settings.linsys_solver", one.ctypes.data,
                                          1, err.buf) != 0
    assert "'qp_settings.linsys_solver'" in err.text
    for backend, key, value in (("osqp", "qp_settings.alpha", 2.5),
                                ("osqp", "qp_settings.max_iter", 0),
                                ("daqp", "qp_settings.iter_limit", 0),
                                ("daqp", "qp_settings.primal_tol", -1.0)):
        cfg = c_config(corelib, MPCSettings(qp_backend=backend), {key: value})
        _, msg = init_core(corelib, load_vehicle("thesis_code"), cfg)
        assert f"'{key}'" in msg, msg


def test_backend_settings_take_the_backends_defaults_and_aliases(corelib, stream_daqp):
    """qp_settings for osqp / daqp given in the settings are accepted (the Python solvers'
    names and aliases); DAQP's iter_limit = 1 makes the E4.2 samples that need more than
    one working-set change "qp_max_iter" fallbacks, on the same samples as in Python."""
    params = stream_daqp[0]
    for backend, extra in (("osqp", {"qp_settings.polish": False,
                                     "qp_settings.warm_start": True,
                                     "qp_settings.max_iter": 4000,
                                     "qp_settings.kkt_check": 1e-5}),
                           ("daqp", {"qp_settings.max_iter": 10,
                                     "qp_settings.dual_tol": 1e-11,
                                     "qp_settings.kkt_check": 1e-7})):
        cfg = c_config(corelib, MPCSettings(qp_backend=backend), extra)
        assert init_core(corelib, params, cfg)[1] == ""
    _, settings, times, ins, _, _, _ = stream("daqp", True)
    s1 = dataclasses.replace(settings, qp_settings={"iter_limit": 1})
    ctrl = MPCNPL(params, s1)
    py = []
    for t, row in zip(times[:80], ins[:80]):
        out = ctrl.step(row[:6], row[6:9], t, d_hat=(row[9], row[10], 0.0),
                        Pw_diag=row[11:14], adapting=bool(row[14]))
        py.append(float(out.fallback))
    c, _ = run_core(corelib, params, s1, times[:80], ins[:80])
    assert np.array_equal(c[:, 4], np.array(py))
    assert sum(py) > 0

