"""The information bound of a sensor-fault run, from the run's own columns
(docs/sensor_faults.md §4; the numerics: :mod:`auvftc.observers.info_bound`).

For a run of a scenario with a SensorFaults block: the sensors the run's observer uses
(the six channels; with its settings' ``aiding.enabled`` also the delivered acoustic
fixes and the gyro heading), each fault known (:func:`sensor_model_of`), the true
trajectory (``plant.eta.*``, ``plant.nu.*``), the applied force (``faults.tau.*``: the
actuator faults known too) and the plant's drift intensity give the posterior standard
deviation of the Kalman filter on the true model. Reported per axis over the final 10 %
of the run, beside ``sse_final10`` (the mean |tracking error| over the same samples):

- ``sensor_bound_sd``: the mean posterior sd of x [m], y [m], psi [rad];
- ``sensor_bound_abs``: sqrt(2/pi) times it, the mean |error| of a Gaussian estimation
  error of that sd (:func:`~auvftc.observers.info_bound.bound_abs`), a lower bound on the
  mean |tracking error| when the control error is independent of the estimation error;
- ``sensor_tracking_ratio_bound``: ``sse_final10`` / ``sensor_bound_abs`` (None where the
  bound is 0: without drift the true model is deterministic given tau, docs/sensor_faults.md
  §4).
"""

from __future__ import annotations

import math
from typing import Mapping

import numpy as np

from ..model.dynamics import INPUT_NAMES
from ..model.plant import PlantConfig
from ..model.sensor_faults import AIDING_CHANNELS, SENSOR_CHANNELS
from ..model.vehicle import load_vehicle
from ..observers.info_bound import SensorModel, bound_abs, information_bound

__all__ = ["BOUND_KEYS", "sensor_model_of", "bound_metrics"]

BOUND_KEYS = ("sensor_bound_sd", "sensor_bound_abs", "sensor_tracking_ratio_bound")
_AXES = ("x", "y", "psi")
_TRUE = ("plant.eta.x", "plant.eta.y", "plant.eta.psi", "plant.nu.u", "plant.nu.v",
         "plant.nu.r")


def _active(run: Mapping[str, np.ndarray], channel: str, K1: int) -> np.ndarray:
    col = run.get(f"sensors.active.{channel}")
    return np.zeros(K1, dtype=bool) if col is None else np.asarray(col) > 0.5


def _signal(run: Mapping[str, np.ndarray], channel: str, K1: int) -> np.ndarray:
    col = run.get(f"sensors.fault_signal.{channel}")
    return np.zeros(K1) if col is None else np.asarray(col, dtype=float)


def sensor_model_of(run: Mapping[str, np.ndarray], faults, Ts: float,
                    meas_std: np.ndarray, plant: PlantConfig, fuses_aiding: bool
                    ) -> SensorModel:
    """The sensors a run's observer uses with every fault known: ``faults`` the nine
    SensorFaults of the case (state channels, then fix_x, fix_y, heading2), ``meas_std``
    (6,) the channels' healthy sd, ``plant`` the plant's settings (the aiding suite's
    noise), ``fuses_aiding`` the observer fuses the suite. A frozen channel is not used
    from its onset, an outlier sample (or fix) not at all, an x m noise is an m-fold sd;
    a bias or a drift of a state channel or of the gyro heading is known in type and
    onset but not in size: an offset state (coefficient 1, or t - onset for a drift,
    while it acts; ``SensorModel.offsets``), which the data estimate; a lost fix is not
    delivered."""
    K1 = len(run["t"])
    t = np.asarray(run["t"], dtype=float)
    use = np.ones((K1, 6), dtype=bool)
    scale = np.ones((K1, 6))
    offsets = []
    channels = list(zip(range(6), SENSOR_CHANNELS, faults[:6]))
    if fuses_aiding:
        channels.append((6, AIDING_CHANNELS[2], faults[8]))       # the gyro heading
    for i, c, flt in channels:
        active = _active(run, c, K1)
        if flt.type in ("bias", "drift") and active.any():
            coef = np.where(active, 1.0 if flt.type == "bias" else t - flt.onset, 0.0)
            offsets.append((i, coef))
        if i == 6:
            continue
        if flt.type == "freeze":
            use[active, i] = False
        elif flt.type == "outlier":
            use[active & (_signal(run, c, K1) != 0.0), i] = False
        elif flt.type == "noise":
            scale[active, i] = flt.magnitude
    if not fuses_aiding:
        return SensorModel(meas_std=meas_std, use=use, scale=scale, offsets=tuple(offsets))
    src = "sensors" if "sensors.fix.valid" in run else "plant"
    valid = np.asarray(run[f"{src}.fix.valid"]) > 0.5
    fix_t = np.asarray(run[f"{src}.fix.t"], dtype=float)
    unusable = np.zeros(K1, dtype=bool)         # delivered fixes a known fault spoils
    for c, flt in zip(AIDING_CHANNELS[:2], faults[6:8]):
        active = _active(run, c, K1)
        if flt.type in ("freeze", "noise"):
            unusable |= active
        elif flt.type == "outlier":
            unusable |= active & (_signal(run, c, K1) != 0.0)
    fixes = tuple((int(round(fix_t[d] / Ts)), int(d))
                  for d in np.flatnonzero(valid & ~unusable))
    heading2 = np.ones(K1, dtype=bool)
    if faults[8].type in ("freeze", "noise", "outlier"):
        heading2 &= ~_active(run, AIDING_CHANNELS[2], K1)
    return SensorModel(meas_std=meas_std, use=use, scale=scale, fixes=fixes,
                       fix_std=plant.fix_std, heading2=heading2,
                       heading2_std=plant.heading2_std, heading2_rw=plant.heading2_rw,
                       offsets=tuple(offsets))


def bound_metrics(run: Mapping[str, np.ndarray], sensors: SensorModel, Ts: float,
                  plant_model: str, drift_sigma: float, plant: PlantConfig,
                  sse_final10: Mapping[str, float]) -> dict:
    """The three BOUND_KEYS of a run (module docstring): ``sensors`` from
    :func:`sensor_model_of`, ``plant_model`` the plant's vehicle, ``drift_sigma``
    [N/sqrt(s)] the run's drift intensity, ``sse_final10`` its mean |tracking error| per
    axis over the final 10 %."""
    x_true = np.column_stack([np.asarray(run[c], dtype=float) for c in _TRUE])
    tau = np.column_stack([np.asarray(run[f"faults.tau.{n}"], dtype=float)
                           for n in INPUT_NAMES])
    d_c = (np.column_stack([run["plant.d_c.x"], run["plant.d_c.y"]])[:-1]
           if "plant.d_c.x" in run else None)
    res = information_bound(load_vehicle(plant_model), x_true, tau, Ts, sensors=sensors,
                            drift_sigma=drift_sigma, process_std=plant.process_std, d_c=d_c)
    tail = max(1, math.ceil(0.1 * len(run["t"])))
    sd = {a: float(np.mean(res.sd[-tail:, i])) for i, a in enumerate(_AXES)}
    absolute = {a: float(bound_abs(v)) for a, v in sd.items()}
    ratio = {a: (float(sse_final10[a]) / absolute[a] if absolute[a] > 0.0 else None)
             for a in _AXES}
    return {"sensor_bound_sd": sd, "sensor_bound_abs": absolute,
            "sensor_tracking_ratio_bound": ratio}
