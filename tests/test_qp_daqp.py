"""The DAQP backend (``qp_backend = "daqp"``, docs/qp.md) against OSQP on the random QPs
of tests/test_qp.py, its multiplier convention, warm start and statuses."""

from __future__ import annotations

import numpy as np
import pytest

from auvftc.bench.common import quiet_c_stdout
from auvftc.errors import ConfigError
from auvftc.qp import QP, DAQPSolver, OSQPSolver, make_solver, solve

from test_qp import ACC, N_CHUNKS, random_cases, rel_err


@pytest.mark.parametrize("chunk", range(N_CHUNKS))
def test_daqp_matches_osqp_on_random_qps(chunk):
    daqp, ref = DAQPSolver(), OSQPSolver()
    bad = []
    with quiet_c_stdout():
        for qp, meta in random_cases(chunk):
            ro, rd = ref.solve(qp), daqp.solve(qp)
            err = rel_err(rd.x, ro.x)
            if not (ro.status == "solved" and rd.status == "solved" and err <= ACC):
                bad.append((meta, ro.status, rd.status, err))
                continue
            # z in the network's convention: H x + f = E' z, a KKT point
            if not qp.kkt_residual_rel(rd.x, rd.z) <= 1e-7:
                bad.append((meta, "kkt", qp.kkt_residual_rel(rd.x, rd.z)))
    assert not bad, bad


def test_daqp_signs_warm_start_and_infeasible():
    qp = QP(np.eye(2), np.array([-2.0, 2.0]), np.eye(2), [-1.0, -1.0], [1.0, 1.0])
    r = solve(qp, "daqp")
    np.testing.assert_allclose(r.x, [1.0, -1.0], atol=1e-12)
    # upper bound active: z < 0; lower bound active: z > 0 (QPResult convention)
    assert r.z[0] < 0 < r.z[1]
    np.testing.assert_allclose(qp.H @ r.x + qp.f, qp.E.T @ r.z, atol=1e-12)
    again = make_solver("daqp").solve(qp, warm_start=r)
    assert again.status == "solved" and again.iterations <= r.iterations
    bad = QP(np.eye(2), np.array([1.0, -1.0]), np.array([[1.0, 0.0], [1.0, 1.0], [0.0, 1.0]]),
             [-np.inf, 1.0, -np.inf], [0.0, np.inf, 0.0])
    assert solve(bad, "daqp").status == "infeasible"
    free = QP(np.eye(2), np.ones(2))
    np.testing.assert_allclose(solve(free, "daqp").x, [-1.0, -1.0], atol=1e-12)


def test_daqp_settings_are_checked():
    with pytest.raises(ConfigError, match="lam"):
        DAQPSolver(lam=1.0)
    with pytest.raises(ConfigError, match="primal_tol"):
        DAQPSolver(primal_tol="tight")
