"""The QP backends on the QPs the MPC really generates: every QP of an E3.1
run and of an E4.2 run (and a constrained E4.2 stream), the closed loops with an EKF or
the dual EKF, and the network's convergence in neural time (thesis Figure 3.2)."""

import dataclasses

import numpy as np
import pytest

from auvftc.bench.qp import record_stream, replay_stream
from auvftc.experiments.experiment import run_in_process, run_specs
from auvftc.experiments.report import network_convergence_figure
from auvftc.experiments.scenario import Variant, load_scenario

TOL = 1e-6


@pytest.mark.parametrize("name, scenario, variant, observer, case, steps, overrides", [
    ("e3_1", "e3_1", "MPC-RNN + EKF", "ExtendedKalmanFilter", "healthy", None, None),
    ("e4_2", "e4_2", "AFT MPC-RNN + dual EKF", "DualEKF", "G5", None, None),
    ("e4_2_du_limits", "e4_2", "AFT MPC-RNN + dual EKF", "DualEKF", "G5", 150,
     {"du_min": [-8.0, -8.0, -2.0], "du_max": [8.0, 8.0, 2.0]}),
])
def test_rnn_matches_osqp_on_every_qp_of_a_run(name, scenario, variant, observer, case, steps,
                                               overrides):
    stream = record_stream(name, scenario, variant, observer, case, steps, overrides)
    scn = load_scenario(scenario)
    assert len(stream.qps) == (steps or scn.steps)
    rep = replay_stream(stream)
    assert rep["unsolved"] == {"rnn": 0, "osqp": 0, "daqp": 0, "rnn_ref": 0}
    # max |x_rnn - x_osqp| <= 1e-6 (1 + |x|_inf) on every QP
    assert float(np.max(rep["rel"])) <= TOL
    if overrides:
        assert rep["active"].mean() > 0.3   # the stream really exercises constraints


def _backends(scenario, case, T, observer, observer_settings, preset):
    scn = load_scenario(scenario)
    variants = tuple(Variant(f"MPC-RNN {b}", observer, "MPCRNN", observer_settings,
                             {"preset": preset, "qp_backend": b}) for b in ("rnn", "osqp"))
    scn = dataclasses.replace(scn, T=T, runs=1, cases={case: scn.cases[case]},
                              drift=(0.0,), variants=variants)
    return [run_in_process(scn, spec) for spec in run_specs(scn)]


@pytest.mark.parametrize("scenario, case, T, observer, preset", [
    ("e3_1", "healthy", 20.0, "ExtendedKalmanFilter", "E3.1"),
    ("e4_2", "G5", 30.0, "DualEKF", "E4"),
])
def test_closed_loop_rnn_and_osqp_give_the_same_trajectories(scenario, case, T, observer,
                                                             preset):
    rnn, osqp = _backends(scenario, case, T, observer, {}, preset)
    for col in ("plant.eta.x", "plant.eta.y", "plant.eta.psi", "plant.nu.u", "plant.nu.v",
                "plant.nu.r", "observer.x_hat.x", "observer.gamma_hat[1]"):
        assert np.max(np.abs(rnn[col] - osqp[col])) <= TOL, col
    for n in "XYN":
        col = f"controller.tau_cmd.{n}"
        scale = 1.0 + np.max(np.abs(osqp[col]))
        assert np.max(np.abs(rnn[col] - osqp[col])) <= TOL * scale, col


def test_network_converges_within_one_sample_figure(tmp_path):
    stream = record_stream("e4_2", "e4_2", "AFT MPC-RNN + dual EKF", "DualEKF", "G5", 2)
    qp = stream.qps[0]
    path = tmp_path / "rnn_convergence.png"
    tr = network_convergence_figure(qp, path, Ts=0.2)
    assert path.stat().st_size > 10_000
    assert np.max(np.abs(tr["x_rnn"] - tr["x_osqp"])) <= TOL * (1 + np.abs(tr["x_osqp"]).max())
    # the trajectory starts at the unconstrained optimum and ends at the constrained one
    assert np.max(np.abs(tr["x"][0] - tr["x_osqp"])) > 1.0
    assert np.max(np.abs(tr["x"][-1] - tr["x_osqp"])) < 1e-3
    assert 0 < tr["converged_t"] and np.all(np.diff(tr["t"]) > 0)
