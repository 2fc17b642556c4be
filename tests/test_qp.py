"""Tests of auvftc.qp: the projection recurrent neural network QP solver against OSQP.

Not tests: ``python tests/test_qp.py`` prints the timing on the representative
15-variable / 35-row MPC QP, ``python tests/test_qp.py stats [default|no-chebyshev|euler]``
the iteration / accuracy statistics on the random test problems (both quoted in
docs/qp.md).
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest

from auvftc.errors import ConfigError
from auvftc.qp import BACKENDS, QP, STATUSES, OSQPSolver, QPResult, RNNSolver, make_solver, solve

ACC = 1e-6  # required agreement: max|x_rnn - x_osqp| <= ACC * (1 + ||x_osqp||_inf)


# --------------------------------------------------------------------------------------
# Problem generators
# --------------------------------------------------------------------------------------


def make_H(rng: np.random.Generator, n: int, cond: float | None) -> np.ndarray:
    """SPD Hessian: ``A A^T / n + I`` (cond ~ 5-10) or a prescribed condition number,
    times a random overall scale 1e-2..1e2."""
    if cond is None:
        A = rng.standard_normal((n, n))
        H = A @ A.T / n + np.eye(n)
    else:
        Q, _ = np.linalg.qr(rng.standard_normal((n, n)))
        H = (Q * np.logspace(0.0, math.log10(cond), n)) @ Q.T
    H = 0.5 * (H + H.T)
    return H * 10.0 ** rng.uniform(-2.0, 2.0)


def random_qp(rng: np.random.Generator, n: int, m: int, cond: float | None, kind: str) -> QP:
    """Strictly convex QP with a known feasible point.

    Rows: scaled unit rows (bounds on single variables) and dense Gaussian rows; about
    15 % lower-only, 15 % upper-only, 3 % equality rows, 3 % vacuous (both bounds
    infinite). ``kind="active"``: the unconstrained optimum is placed on a ray from the
    feasible point just past the k-th constraint crossing (k random, up to n/2), so it
    violates k rows; ``kind="loose"``: it is halfway to the first crossing (no row
    active).
    """
    H = make_H(rng, n, cond)
    if m == 0:
        return QP(H, 10.0 * rng.standard_normal(n), np.zeros((0, n)), np.zeros(0), np.zeros(0))
    nb = min(n, int(rng.integers(0, m + 1) * 0.5))
    Eb = np.eye(n)[rng.choice(n, nb, replace=False)] * rng.uniform(0.5, 2.0, (nb, 1))
    E = np.vstack([Eb, rng.standard_normal((m - nb, n))])[rng.permutation(m)]
    x0 = rng.standard_normal(n)
    s0 = E @ x0
    w = np.linalg.norm(E, axis=1)
    lo = s0 - rng.uniform(0.1, 2.0, m) * w
    hi = s0 + rng.uniform(0.1, 2.0, m) * w
    u = rng.random(m)
    lo[u < 0.15] = -np.inf
    hi[(u >= 0.15) & (u < 0.3)] = np.inf
    eq = (u >= 0.3) & (u < 0.33) & (np.arange(m) < n // 3)
    lo[eq] = hi[eq] = s0[eq]
    vac = (u >= 0.33) & (u < 0.36)
    lo[vac], hi[vac] = -np.inf, np.inf
    d = rng.standard_normal(n)
    d /= np.linalg.norm(d)
    ed = E @ d
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(ed > 0, (hi - s0) / ed, np.where(ed < 0, (lo - s0) / ed, np.inf))
    t = np.sort(t[np.isfinite(t) & (t > 0)])
    if kind == "loose" or t.size == 0:
        tt = 0.5 * t[0] if t.size else 1.0
    else:
        k = int(rng.integers(1, max(2, min(t.size, n // 2) + 1)))
        tt = t[k - 1] * 1.1 if k == t.size else 0.5 * (t[k - 1] + t[k])
    f = -H @ (x0 + tt * d)
    return QP(H, f, E, lo, hi)


N_CHUNKS, PER_CHUNK = 8, 65  # 520 problems


def random_cases(chunk: int) -> list[tuple[QP, dict]]:
    """Seeded problems: 60 % small (n 2-15, m <= 3n), 32 % medium (n 10-40, m <= 3n),
    8 % large (n 40-100, m n-300); H: half ``AA^T/n + I``, a quarter cond 1e3, a quarter
    cond 1e4; every 5th problem loose, every 13th unconstrained (m = 0)."""
    rng = np.random.default_rng(20240 + chunk)
    out = []
    for j in range(PER_CHUNK):
        i = chunk * PER_CHUNK + j
        r = rng.random()
        if r < 0.6:
            n = int(rng.integers(2, 16))
            m = int(rng.integers(0, 3 * n + 1))
        elif r < 0.92:
            n = int(rng.integers(10, 41))
            m = int(rng.integers(0, 3 * n + 1))
        else:
            n = int(rng.integers(40, 101))
            m = int(rng.integers(n, 301))
        cond = [None, None, 1e3, 1e4][i % 4]
        kind = "loose" if i % 5 == 4 else "active"
        if i % 13 == 0:
            m = 0
        out.append((random_qp(rng, n, m, cond, kind), {"i": i, "n": n, "m": m, "cond": cond, "kind": kind}))
    return out


def mpc_like_qp(x=(0.0, 0.0, math.pi / 15, 0.0, 0.0, 0.0), u_prev=(4.0, 4.0, 0.0), k=0, N=20, Nu=5):
    """The representative Chapter-4 MPC QP: 15 variables (Nu = 5 moves of 3 inputs), 35 rows.

    3-DOF vehicle (SPEC §1, ``thesis_code`` set) linearised at ``x`` and discretised by
    zero-order hold (Ts = 0.2 s); step-response dynamic matrix G (SPEC §4.3);
    ``H = 2 (G' Qbar G + Rbar)``, Q = 5e4 I6, R = I3 (E4.1); rows: 15 input bounds
    ``|u| <= (400, 400, 100)`` through the lower-triangular ``Itil`` and 20 yaw-rate
    bounds ``|r| <= pi/6`` over the horizon. The reference is 8 m ahead in x, so the
    inputs saturate. Returns ``(QP, (Ad, Bd))``.
    """
    from scipy.linalg import expm

    x = np.asarray(x, dtype=float)
    u_prev = np.asarray(u_prev, dtype=float)
    Ts = 0.2
    M = np.diag([200.0, 250.0, 80.0])
    D = np.diag([170.0, 100.0, 50.0])
    c, s = math.cos(x[2]), math.sin(x[2])
    A = np.zeros((6, 6))
    A[:3, 3:] = [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]
    A[3:, 3:] = -np.linalg.solve(M, D)
    B = np.zeros((6, 3))
    B[3:, :] = np.linalg.inv(M)
    big = np.zeros((9, 9))
    big[:6, :6] = A * Ts
    big[:6, 6:] = B * Ts
    Phi = expm(big)
    Ad, Bd = Phi[:6, :6], Phi[:6, 6:]
    y0 = np.zeros((N, 6))
    xx = x.copy()
    for i in range(N):
        xx = Ad @ xx + Bd @ u_prev
        y0[i] = xx
    S, acc, P = [], np.zeros((6, 3)), np.eye(6)
    for _ in range(N):
        acc = acc + P @ Bd
        P = P @ Ad
        S.append(acc.copy())
    G = np.zeros((6 * N, 3 * Nu))
    for i in range(N):
        for w in range(min(i + 1, Nu)):
            G[6 * i : 6 * i + 6, 3 * w : 3 * w + 3] = S[i - w]
    t = (np.arange(1, N + 1) + k) * Ts
    rbar = np.stack([0.5 * np.cos(t / (3 * np.pi)) + 9.5, 2.5 + 0 * t, np.pi / 3 + 0 * t, 0 * t, 0 * t, 0 * t], 1)
    Q, R = 5e4, 1.0
    H = 2.0 * (Q * G.T @ G + R * np.eye(3 * Nu))
    H = 0.5 * (H + H.T)
    f = -2.0 * Q * G.T @ (rbar - y0).ravel()
    Itil = np.kron(np.tril(np.ones((Nu, Nu))), np.eye(3))
    umax = np.array([400.0, 400.0, 100.0])
    rows_r = [6 * i + 5 for i in range(N)]
    E = np.vstack([Itil, G[rows_r]])
    lo = np.concatenate([np.tile(-umax - u_prev, Nu), -np.pi / 6 - y0[:, 5]])
    hi = np.concatenate([np.tile(umax - u_prev, Nu), np.pi / 6 - y0[:, 5]])
    return QP(H, f, E, lo, hi), (Ad, Bd)


def mpc_sequence(K=60):
    """QPs of a closed loop on the linear model (inputs from the OSQP solutions)."""
    x = np.array([0.0, 0.0, math.pi / 15, 0.0, 0.0, 0.0])
    u = np.array([4.0, 4.0, 0.0])
    out = []
    for k in range(K):
        qp, (Ad, Bd) = mpc_like_qp(x, u, k)
        out.append(qp)
        u = u + solve(qp, "osqp").x[:3]
        x = Ad @ x + Bd @ u
    return out


def rel_err(x, ref) -> float:
    return float(np.max(np.abs(np.asarray(x) - ref), initial=0.0) / (1.0 + np.max(np.abs(ref), initial=0.0)))


# --------------------------------------------------------------------------------------
# RNN vs OSQP on random problems
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("chunk", range(N_CHUNKS))
def test_rnn_matches_osqp_on_random_qps(chunk):
    rnn, ref = RNNSolver(), OSQPSolver()
    bad = []
    for qp, meta in random_cases(chunk):
        ro = ref.solve(qp)
        rr = rnn.solve(qp)
        err = rel_err(rr.x, ro.x)
        if not (ro.status == "solved" and rr.status == "solved" and err <= ACC):
            bad.append((meta, ro.status, rr.status, rr.iterations, err))
            continue
        # the network's fixed point is a KKT point in original units, duals included
        kkt = qp.kkt_residual_rel(rr.x, rr.z)
        if not kkt <= 1e-7:
            bad.append((meta, "kkt", kkt))
    assert not bad, bad


def test_random_distribution_has_the_intended_mix():
    """Guard the generator: enough active / loose / unconstrained / ill-conditioned /
    large problems, so the comparison above means what it claims."""
    n_active = n_loose_nonempty = n_m0 = n_cond4 = n_large = n_big_m = 0
    max_n = max_m = 0
    for chunk in range(N_CHUNKS):
        for qp, meta in random_cases(chunk):
            r = solve(qp, "osqp")
            active = int(np.sum(np.abs(r.z) > 1e-7 * (1.0 + np.abs(r.z).max(initial=0.0))))
            unc = np.linalg.solve(qp.H, -qp.f)
            s = qp.E @ unc
            violated = int(np.sum((s < qp.lower - 1e-9) | (s > qp.upper + 1e-9)))
            n_active += active > 0 and violated > 0
            n_loose_nonempty += meta["m"] > 0 and violated == 0
            n_m0 += meta["m"] == 0
            n_cond4 += meta["cond"] == 1e4
            n_large += meta["n"] >= 40
            n_big_m += meta["m"] >= 150
            max_n, max_m = max(max_n, meta["n"]), max(max_m, meta["m"])
    assert n_active >= 300
    assert n_loose_nonempty >= 60
    assert n_m0 >= 30
    assert n_cond4 >= 120
    assert n_large >= 25 and n_big_m >= 20
    assert max_n >= 90 and max_m >= 270


def test_ill_conditioned_active_pieces_are_solved_by_the_network():
    """cond(H) = 1e4 with about n/2 active rows: stiff pieces (b/a ~ 1e3-1e4) where
    constant-step Euler needs 1e4-1e5 steps; the network must still reach 1e-6."""
    rng = np.random.default_rng(7)
    for _ in range(12):
        n = int(rng.integers(4, 25))
        qp = random_qp(rng, n, 2 * n, 1e4, "active")
        ro, rr = solve(qp, "osqp"), solve(qp, "rnn")
        assert ro.status == "solved" and rr.status == "solved"
        assert rel_err(rr.x, ro.x) <= ACC


def test_constant_step_euler_reaches_the_same_fixed_point():
    """adaptive_step=False is the plain network of SPEC §5 (diag(W) = 1, lam*dt =
    1.9/lambda_max); same equilibrium, neural time = iterations * dt."""
    rng = np.random.default_rng(3)
    for _ in range(10):
        n = int(rng.integers(3, 15))
        qp = random_qp(rng, n, 2 * n, None, "active")
        ro = solve(qp, "osqp")
        rr = solve(qp, "rnn", adaptive_step=False, max_iter=200000)
        assert rr.status == "solved" and rel_err(rr.x, ro.x) <= ACC
        step0 = rr.info["step0"]
        assert step0 == pytest.approx(1.9 / rr.info["lambda_max"])
        assert rr.neural_time == pytest.approx(rr.iterations * step0 / 100.0)
        assert rr.info["chebyshev_stages"] == 0


def test_mpc_like_qp_matches_osqp_and_duals_agree():
    qp, _ = mpc_like_qp()
    assert (qp.n, qp.m) == (15, 35)
    ro, rr = solve(qp, "osqp"), solve(qp, "rnn")
    assert ro.status == rr.status == "solved"
    assert rel_err(rr.x, ro.x) <= ACC
    # same multiplier convention for both backends: H x + f = E' z
    assert np.abs(qp.H @ rr.x + qp.f - qp.E.T @ rr.z).max() <= 1e-6 * np.abs(qp.f).max()
    assert np.abs(rr.z - ro.z).max() <= 1e-5 * (1.0 + np.abs(ro.z).max())
    s = qp.E @ rr.x
    at_lower = rr.z > 1e-6 * np.abs(rr.z).max()
    at_upper = rr.z < -1e-6 * np.abs(rr.z).max()
    assert at_lower.any() or at_upper.any()  # the representative QP has active rows
    tol = 1e-6 * (1.0 + np.abs(s).max())
    assert np.all(np.abs(s[at_lower] - qp.lower[at_lower]) <= tol)
    assert np.all(np.abs(s[at_upper] - qp.upper[at_upper]) <= tol)


def test_mpc_sequence_warm_started_matches_osqp():
    seq = mpc_sequence(20)
    rnn = RNNSolver()
    prev = None
    for qp in seq:
        rr = rnn.solve(qp, warm_start=prev)
        ro = solve(qp, "osqp")
        assert rr.status == "solved" and rel_err(rr.x, ro.x) <= ACC
        prev = rr


# --------------------------------------------------------------------------------------
# Closed forms, warm start, statuses
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize("backend", BACKENDS)
def test_unconstrained_closed_form(backend):
    rng = np.random.default_rng(11)
    for n in (1, 2, 7, 30):
        A = rng.standard_normal((n, n))
        H = A @ A.T + 0.5 * np.eye(n)
        f = rng.standard_normal(n) * 5.0
        x_star = np.linalg.solve(H, -f)
        m = 4
        E = rng.standard_normal((m, n))
        variants = [
            QP(H, f),  # E None
            QP(H, f, np.zeros((0, n)), np.zeros(0), np.zeros(0)),  # m = 0
            QP(H, f, E, np.full(m, -np.inf), np.full(m, np.inf)),  # all rows vacuous
        ]
        for qp in variants:
            r = solve(qp, backend)
            assert r.status == "solved", (n, r.status)
            assert rel_err(r.x, x_star) <= 1e-9
            assert r.z.shape == (qp.m,)
            if backend == "rnn":
                assert r.iterations == 0 and r.neural_time == 0.0
                assert np.all(r.z == 0.0)


def test_inactive_constraints_converge_immediately():
    """Loose bounds: z = 0 is already the equilibrium, one field evaluation confirms it."""
    rng = np.random.default_rng(5)
    n = 10
    A = rng.standard_normal((n, n))
    H = A @ A.T + np.eye(n)
    f = rng.standard_normal(n)
    x_star = np.linalg.solve(H, -f)
    E = rng.standard_normal((25, n))
    s = E @ x_star
    r = solve(QP(H, f, E, s - 1.0, s + 1.0), "rnn")
    assert r.status == "solved" and r.iterations == 1
    assert rel_err(r.x, x_star) <= 1e-12


def _perturbed_pairs(count=12, seed=99, rel=1e-4):
    rng = np.random.default_rng(seed)
    pairs = []
    for i in range(count):
        n = int(rng.integers(5, 30))
        m = int(rng.integers(n, 3 * n))
        qp = random_qp(rng, n, m, [None, 1e3][i % 2], "active")
        f2 = qp.f + rel * np.abs(qp.f).max() * rng.standard_normal(n)
        pairs.append((qp, QP(qp.H, f2, qp.E, qp.lower, qp.upper)))
    return pairs


@pytest.mark.parametrize("adaptive", [True, False])
def test_warm_start_reduces_rnn_iterations(adaptive):
    kw = {"adaptive_step": adaptive, "max_iter": 200000}
    cold_total = warm_total = fewer = 0
    for qp, qp2 in _perturbed_pairs():
        first = solve(qp, **kw)
        cold = solve(qp2, **kw)
        warm = solve(qp2, warm_start=first, **kw)
        warm_arr = solve(qp2, warm_start=np.array(first.z), **kw)  # an array works too
        assert cold.status == warm.status == warm_arr.status == "solved"
        assert warm_arr.iterations == warm.iterations
        assert rel_err(warm.x, cold.x) <= 1e-7
        cold_total += cold.iterations
        warm_total += warm.iterations
        fewer += warm.iterations < cold.iterations
    assert warm_total < 0.8 * cold_total, (warm_total, cold_total)
    assert fewer >= 8


def test_warm_start_from_osqp_result_and_mismatched_size():
    qp, _ = mpc_like_qp()
    ro = solve(qp, "osqp")
    cold = solve(qp, "rnn")
    warm = solve(qp, "rnn", warm_start=ro)  # osqp's z is in the same convention
    assert warm.status == "solved" and warm.iterations < cold.iterations
    assert rel_err(warm.x, ro.x) <= ACC
    ignored = solve(qp, "rnn", warm_start=np.ones(qp.m + 3))  # wrong row count: ignored
    assert ignored.iterations == cold.iterations
    np.testing.assert_array_equal(ignored.x, cold.x)
    # osqp accepts an rnn result as warm start as well
    r2 = solve(qp, "osqp", warm_start=warm)
    assert r2.status == "solved" and rel_err(r2.x, ro.x) <= 1e-8
    with pytest.raises(ConfigError, match="warm_start"):
        solve(qp, "rnn", warm_start=np.ones((2, 2)))


def test_max_iter_gives_unconverged_status_and_finite_x():
    qp, _ = mpc_like_qp()
    r = solve(qp, "rnn", max_iter=5)
    assert r.status == "max_iter" and not r.converged
    assert r.iterations == 5
    assert np.all(np.isfinite(r.x)) and np.all(np.isfinite(r.z))
    assert r.residual > 0.0
    ro = solve(qp, "osqp", max_iter=5, polishing=False)
    assert ro.status == "max_iter" and np.all(np.isfinite(ro.x))


@pytest.mark.parametrize("backend", BACKENDS)
def test_infeasible_problem_is_reported(backend):
    """x1 <= 0 and x1 + x2 >= 1 and x2 <= 0: each row is fine, together impossible."""
    H = np.eye(2)
    f = np.array([1.0, -1.0])
    E = np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    qp = QP(H, f, E, [-np.inf, 1.0, -np.inf], [0.0, np.inf, 0.0])
    r = solve(qp, backend, max_iter=5000)
    assert r.status == "infeasible"
    assert not r.converged and np.all(np.isfinite(r.x))


def test_zero_row_with_impossible_bound_is_infeasible():
    qp = QP(np.eye(2), np.zeros(2), np.array([[0.0, 0.0], [1.0, 0.0]]), [1.0, -1.0], [2.0, 1.0])
    r = solve(qp, "rnn")
    assert r.status == "infeasible" and np.all(np.isfinite(r.x))
    ok = QP(np.eye(2), np.ones(2), np.array([[0.0, 0.0], [1.0, 0.0]]), [-1.0, -0.5], [2.0, 1.0])
    r = solve(ok, "rnn")
    assert r.status == "solved"
    np.testing.assert_allclose(r.x, [-0.5, -1.0], atol=1e-9)


def test_equality_and_duplicate_rows():
    """Equality rows and an exactly duplicated active row (W singular, z not unique)."""
    rng = np.random.default_rng(21)
    n = 6
    A = rng.standard_normal((n, n))
    H = A @ A.T + np.eye(n)
    f = 10.0 * rng.standard_normal(n)
    e = rng.standard_normal(n)
    E = np.vstack([e, e, np.eye(n)[0]])
    qp = QP(H, f, E, [0.5, 0.5, -0.1], [0.5, 0.5, 0.1])
    ro, rr = solve(qp, "osqp"), solve(qp, "rnn")
    assert ro.status == rr.status == "solved"
    assert rel_err(rr.x, ro.x) <= ACC
    assert abs(e @ rr.x - 0.5) <= 1e-8


def test_result_is_frozen_and_statuses_documented():
    qp, _ = mpc_like_qp()
    r = solve(qp)
    assert isinstance(r, QPResult) and r.converged and r.backend == "rnn"
    assert r.status in STATUSES
    assert r.solve_time > 0.0 and r.neural_time > 0.0 and r.iterations > 0
    with pytest.raises(AttributeError):
        r.status = "max_iter"  # type: ignore[misc]
    with pytest.raises(ValueError):
        r.x[0] = 1.0
    assert solve(qp, "osqp").neural_time == 0.0


# --------------------------------------------------------------------------------------
# Input validation
# --------------------------------------------------------------------------------------


def _good():
    return np.eye(3) * 2.0, np.ones(3), np.eye(3), -np.ones(3), np.ones(3)


@pytest.mark.parametrize(
    "mutate, word",
    [
        (lambda a: a.update(H=np.ones((3, 2))), "H"),  # non-square
        (lambda a: a.update(H=np.diag([1.0, -1.0, 1.0])), "positive definite"),  # not SPD
        (lambda a: a.update(H=np.array([[1.0, 0.5, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])), "symmetric"),
        (lambda a: a.update(H=np.diag([1.0, np.inf, 1.0])), "H"),
        (lambda a: a.update(f=np.array([1.0, np.nan, 0.0])), "f"),  # NaN in f
        (lambda a: a.update(f=np.ones(4)), "f"),
        (lambda a: a.update(E=np.ones((3, 4))), "E"),
        (lambda a: a.update(E=np.array([[1.0, 0, 0], [0, np.nan, 0], [0, 0, 1]])), "E"),
        (lambda a: a.update(lower=np.array([-1.0, 2.0, -1.0])), "lower"),  # lower > upper
        (lambda a: a.update(lower=np.array([-1.0, np.nan, -1.0])), "lower"),
        (lambda a: a.update(upper=np.ones(2)), "upper"),
        (lambda a: a.update(lower=np.array([-1.0, np.inf, -1.0]), upper=np.full(3, np.inf)), "lower"),
    ],
)
def test_bad_qp_inputs_raise_config_error(mutate, word):
    H, f, E, lo, hi = _good()
    args = {"H": H, "f": f, "E": E, "lower": lo, "upper": hi}
    mutate(args)
    with pytest.raises(ConfigError, match=word):
        QP(**args)
    assert issubclass(ConfigError, ValueError)


def test_lower_greater_than_upper_names_the_row():
    H, f, E, lo, hi = _good()
    lo = np.array([-1.0, -1.0, 3.0])
    with pytest.raises(ConfigError, match=r"lower\[2\]"):
        QP(H, f, E, lo, hi)


def test_unknown_backend_and_settings():
    qp = QP(*_good())
    with pytest.raises(ConfigError, match="quadprog") as exc:
        solve(qp, backend="quadprog")
    assert "rnn" in str(exc.value) and "osqp" in str(exc.value)
    with pytest.raises(ConfigError, match="tolerance") as exc:
        solve(qp, "rnn", tolerance=1e-3)
    assert "tol" in str(exc.value) and "max_iter" in str(exc.value)  # lists allowed names
    with pytest.raises(ConfigError, match="lam"):
        solve(qp, "osqp", lam=100.0)
    with pytest.raises(ConfigError, match="step"):
        RNNSolver(step=2.5)
    with pytest.raises(ConfigError, match="max_iter"):
        RNNSolver(max_iter=0)
    with pytest.raises(ConfigError, match="qp"):
        solve("not a qp")  # type: ignore[arg-type]
    assert isinstance(make_solver("osqp"), OSQPSolver)


# --------------------------------------------------------------------------------------
# Solver objects: OSQP matrix updates, RNN cache
# --------------------------------------------------------------------------------------


def test_osqp_solver_object_updates_in_place():
    seq = mpc_sequence(6)
    s = OSQPSolver()
    r1 = s.solve(seq[0])
    assert s.setups == 1 and s.updates == 0
    for qp in seq[1:]:
        r = s.solve(qp)  # same (n, m): update(Px, Ax, q, l, u), no new setup
        fresh = solve(qp, "osqp")
        assert r.status == fresh.status == "solved"
        assert rel_err(r.x, fresh.x) <= 1e-8
    assert s.setups == 1 and s.updates == len(seq) - 1
    # matrices really are replaced: a different H/E of the same shape
    rng = np.random.default_rng(0)
    other = random_qp(rng, 15, 35, None, "active")
    r_other = s.solve(other)
    assert rel_err(r_other.x, solve(other, "osqp").x) <= 1e-8 and s.setups == 1
    # warm start from the previous result is accepted and gives the same answer
    rw = s.solve(seq[1], warm_start=r1)
    assert rel_err(rw.x, solve(seq[1], "osqp").x) <= 1e-8
    # a new shape needs a new setup
    s.solve(random_qp(rng, 15, 20, None, "active"))
    assert s.setups == 2


def test_rnn_solver_caches_factorisation_for_equal_H_E():
    qp, _ = mpc_like_qp()
    s = RNNSolver()
    s.solve(qp)
    s.solve(QP(qp.H, qp.f * 1.01, qp.E, qp.lower, qp.upper))
    assert s.setups == 1
    r = s.solve(QP(qp.H * 1.01, qp.f, qp.E, qp.lower, qp.upper))
    assert s.setups == 2
    fresh = solve(QP(qp.H * 1.01, qp.f, qp.E, qp.lower, qp.upper))
    assert rel_err(r.x, fresh.x) <= 1e-12


# --------------------------------------------------------------------------------------
# Timing snippet (not a test): python tests/test_qp.py
# --------------------------------------------------------------------------------------


def _timing(reps: int = 3) -> None:
    seq = mpc_sequence(60)
    ref = [solve(q, "osqp") for q in seq]
    constrained = [i for i, r in enumerate(ref) if np.any(np.abs(r.z) > 1e-8 * (1.0 + np.abs(r.z).max()))]
    print(f"closed-loop sequence: {len(seq)} QPs of n={seq[0].n}, m={seq[0].m}; {len(constrained)} with active rows")
    for backend in BACKENDS:
        for warm in (False, True):
            best = None
            for _ in range(reps):
                s = make_solver(backend)
                prev, its, ts, errs = None, [], [], []
                for q, r0 in zip(seq, ref):
                    t0 = time.perf_counter()
                    qp = QP(q.H, q.f, q.E, q.lower, q.upper)  # construction + validation included
                    r = s.solve(qp, warm_start=prev if warm else None)
                    ts.append(time.perf_counter() - t0)
                    its.append(r.iterations)
                    errs.append(rel_err(r.x, r0.x))
                    prev = r
                if best is None or np.median(ts) < np.median(best[1]):
                    best = (its, ts, errs)
            its, ts, errs = best
            c_its = [its[i] for i in constrained]
            c_ts = [ts[i] for i in constrained]
            print(
                f"{backend:4s} warm={warm!s:5s}  all: median {np.median(its):6.1f} it {1e3 * np.median(ts):.3f} ms | "
                f"constrained: median {np.median(c_its):6.1f} it {1e3 * np.median(c_ts):.3f} ms, "
                f"max {max(c_its)} it {1e3 * max(c_ts):.3f} ms | max rel err vs osqp {max(errs):.1e}"
            )
    qp = seq[0]
    for adaptive in (True, False):
        s = RNNSolver(adaptive_step=adaptive)
        ts = []
        for _ in range(200):
            t0 = time.perf_counter()
            r = s.solve(QP(qp.H, qp.f, qp.E, qp.lower, qp.upper))
            ts.append(time.perf_counter() - t0)
        print(f"QP #0 cold, adaptive_step={adaptive!s:5s}: {r.iterations} it, median {1e3 * np.median(ts):.3f} ms")


def _stats(variant: str = "default") -> None:
    """Iterations / accuracy of the network on the 520 test problems (docs/qp.md)."""
    kw: dict = {}
    if variant == "euler":
        kw = {"adaptive_step": False, "max_iter": 200000}
    elif variant == "no-chebyshev":
        RNNSolver._CHEB_KAPPA = math.inf
    rows = []
    t_rnn = t_osqp = 0.0
    for chunk in range(N_CHUNKS):
        for qp, meta in random_cases(chunk):
            ro = solve(qp, "osqp")
            rr = solve(qp, "rnn", **kw)
            t_rnn += rr.solve_time
            t_osqp += ro.solve_time
            active = int(np.sum(np.abs(ro.z) > 1e-7 * (1.0 + np.abs(ro.z).max(initial=0.0))))
            rows.append((meta["cond"] or 0.0, active, rr.iterations, rel_err(rr.x, ro.x), rr.status == "solved"))
    a = np.array(rows)
    print(f"variant={variant}: {len(a)} problems, rnn total {t_rnn:.2f} s, osqp total {t_osqp:.2f} s")
    print(f"  solved {int(a[:, 4].sum())}/{len(a)}; max rel err vs osqp {a[a[:, 4] == 1, 3].max():.1e}, "
          f"median {np.median(a[:, 3]):.1e}")
    for label, sel in [
        ("all", np.ones(len(a), bool)),
        ("with active rows", a[:, 1] > 0),
        ("cond ~5-10", (a[:, 0] == 0) & (a[:, 1] > 0)),
        ("cond 1e3", (a[:, 0] == 1e3) & (a[:, 1] > 0)),
        ("cond 1e4", (a[:, 0] == 1e4) & (a[:, 1] > 0)),
    ]:
        it = a[sel, 2]
        print(f"  {label:17s} n={sel.sum():3d}: iterations median {np.median(it):7.1f}  p90 {np.percentile(it, 90):8.1f}  "
              f"max {it.max():7.0f}")


if __name__ == "__main__":
    import sys

    if len(sys.argv) > 1 and sys.argv[1] == "stats":
        _stats(sys.argv[2] if len(sys.argv) > 2 else "default")
    else:
        _timing()
