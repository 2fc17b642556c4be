"""Drift feedforward of the MPC (beyond the thesis): the observer's drift-force estimate
enters the prediction, and removes the steady-state error a constant current force
causes."""

import numpy as np

from auvftc.model import dynamics
from auvftc.controllers import MPCNPL, MPCSettings
from auvftc.model.plant import Plant, PlantConfig
from auvftc.model.vehicle import load_vehicle

D_C = np.array([30.0, -20.0, 0.0])   # N, NED


def test_prediction_uses_d_hat_only_with_feedforward():
    p = load_vehicle()
    x = np.array([1.0, 2.0, 0.4, 0.1, 0.0, 0.01])
    on = MPCNPL(p, MPCSettings.from_dict({"preset": "E4", "drift_feedforward": True}))
    off = MPCNPL(p, MPCSettings.from_dict({"preset": "E4"}))
    for ctrl in (on, off):
        ctrl.d_hat = D_C.copy()
    y_on = on.build_problem(x, np.ones(3), 0.0).y0
    y_off = off.build_problem(x, np.ones(3), 0.0).y0
    u0 = np.array([4.0, 4.0, 0.0])
    assert np.array_equal(y_on, dynamics.simulate_held(p, x, u0, 0.2, 20, d_c=D_C))
    assert np.array_equal(y_off, dynamics.simulate_held(p, x, u0, 0.2, 20))
    assert np.abs(y_on - y_off).max() > 1e-3


def _steady_error(feedforward: bool) -> float:
    p = load_vehicle()
    ctrl = MPCNPL(p, MPCSettings.from_dict({
        "preset": "E3.1", "qp_backend": "osqp", "drift_feedforward": feedforward}))
    plant = Plant(p, PlantConfig(meas_noise=False, drift0=D_C[:2], drift_bound=100.0))
    for k in range(200):
        out = ctrl.step(plant.x, np.ones(3), 0.2 * k, d_hat=plant.d_c)
        plant.step(out.tau_cmd, 0.2)
    return float(np.hypot(plant.x[0] - 2.4, plant.x[1] - 2.0))


def test_feedforward_removes_the_steady_state_error_of_a_constant_drift():
    without, with_ff = _steady_error(False), _steady_error(True)
    assert without > 0.05           # a 36 N current pushes the vehicle off the setpoint
    assert with_ff < 0.1 * without  # the feedforward model compensates it
