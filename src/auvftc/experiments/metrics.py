"""Metrics of SPEC §8 (thesis Ch. 3.4.1, 4.3): pure functions of a run's columns.

A run is a mapping column name -> (K,) array with the names the runner writes:
``t``, ``ref.x|y|psi``, ``plant.eta.x|y|psi``, ``observer.x_hat.x|y|psi``,
``controller.tau_cmd.X|Y|N``, ``observer.gamma_hat[i]``, ``faults.gamma_true[i]``,
``controller.solve_time``, ``observer.step_time`` (times in s); from a dual EKF also
``observer.Pw_diag[i]``, ``observer.adapting`` (0/1), ``observer.change_stat``, and
``plant.nu.u|v|r`` for the Cramér–Rao bound.

Definitions (per state s in x, y, psi; heading errors wrapped to (-pi, pi]):
- ``mse``: mean over the K samples of the tracking error e = r - x_true, squared;
- ``mse_est``: mean of the estimation error (x_hat - x_true) squared (the magnitude the
  thesis's "MSE" tables match, SPEC §8);
- ``sse``: steady-state error |e(T)| at the last sample (thesis);
  ``sse_final10``: mean |e| over the final 10 % of the samples (robust to noise);
- ``tracking_cost``: sum e^2 Ts;
- ``control_cost``: (1/K) sum du^2 per input and their total (thesis Table 3.6), with
  du(k) = u(k) - u(k-1) and u(-1) = u0; ``input_energy``: (1/K) sum u^2;
- ``gamma_error``: |gamma_hat_i(T) - gamma_i(T)| (None when the observer estimates no
  gamma); ``fdi_time_s``: time after the fault onset from which |gamma_hat_i - gamma_i|
  stays within 5 % of gamma_i (None if never, or no fault on that actuator);
- per actuator ("1", "2", "3"), None without a dual EKF: ``gamma_error_max_after40``
  the largest |gamma_hat_i - gamma_i| from onset + 40 s on (None if the run is
  shorter); ``gamma_settle_time_s`` the time after onset from which it stays <= 0.02
  (None if never); ``gamma_crlb`` the 1-sigma Cramér–Rao bound on gamma_i from the
  run's own trajectory (true states, commanded inputs) over the 40 s after onset, with
  the observer's noise model (:func:`auvftc.observers.crlb.gamma_crlb`; None if not
  determined by the data); ``gamma_crlb_final`` the same bound over every sample from
  onset to the end (beside ``gamma_error``, the final error); ``gamma_calibration`` the fraction of the samples from onset
  on inside the filter's 2-sigma band |gamma_hat_i - gamma_i| <= 2 sqrt(Pw_ii);
- ``gamma_eff_error``: |gamma_hat_i(T) - gamma_eff_i(T)| against the effective gain
  ``ref.gamma_eff[i]`` = gamma_i / k of a plant whose M and D are k times the model's
  (docs/observers.md, identifiability; None for any other plant);
- ``change_detections``: the change test's detections, rising edges of
  ``observer.adapting`` (the initial fast phase, adapting from t = 0, is not one);
  ``change_false_detections``: those before onset, or all in a fault-free run (None
  without a dual EKF);
- ``controller_ms`` / ``observer_ms``: median, p95 and max of the per-step times
  measured inside the components;
- sensor faults (SPEC §12; None without a SensorFaults block, or for an observer without
  sensor FDI): a channel is faulty when ``sensors.active.<c>`` is ever true, its onset
  the first such sample; ``sensor_detection_delay_s`` the time from the earliest onset
  to the first flag ``observer.sensor_fault[i]`` on a faulty channel at or after its
  onset (None if missed or no sensor fault); ``sensor_detection_delay_5sigma_s`` the same
  from the first sample where the fault signal |f_i| reaches SIGMA_LEVEL measurement
  standard deviations (the onset if it never does: noise); ``sensor_false_alarms`` rising
  edges of flags on channels that are never faulty, plus those before the onset on the
  faulty ones; ``sensor_isolation`` 1.0 when the first flag at or after the onset names
  a faulty channel (and none other at that sample), else 0.0 (None without a fault; its
  mean over runs is the isolation rate); ``sensor_bias_error`` |b_hat_i(T) - f_i(T)| per
  faulty channel flagged at the end (None elsewhere). The aiding channels (fix_x, fix_y,
  heading2; AIDING_FLAGS) count where the run has them and the observer their flags;
- the information bound of a sensor-fault run (``sensor_bound_sd``, ``sensor_bound_abs``,
  ``sensor_tracking_ratio_bound``) is added by the executor: :mod:`auvftc.experiments.bound`.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from ..model.aiding import AidingConfig
from ..model.dynamics import wrap_angle
from ..model.sensor_faults import AIDING_CHANNELS

_AIDING = AidingConfig()

AXES = ("x", "y", "psi")
INPUTS = ("X", "Y", "N")
FDI_BAND = 0.05
#: |gamma_hat - gamma| band of gamma_settle_time_s, window of gamma_crlb and of
#: gamma_error_max_after40 [s]
GAMMA_TOL = 0.02
GAMMA_WINDOW_S = 40.0
#: sensor faults: the fault size, in measurement standard deviations, from which
#: ``sensor_detection_delay_5sigma_s`` counts (the issue's ">= 5 sigma" faults)
SIGMA_LEVEL = 5.0
SENSOR_CHANNELS = ("x", "y", "psi", "u", "v", "r")
#: the observer flag of each aiding channel (docs/spec.md §1 "Aiding sensors"): one flag
#: for the fix (both coordinates come in one acoustic fix), one for the gyro heading
AIDING_FLAGS = {"fix_x": "observer.aiding_fault[1]", "fix_y": "observer.aiding_fault[1]",
                "heading2": "observer.aiding_fault[2]"}
#: their healthy noise std: the plant's defaults fix_std, fix_std, heading2_std
AIDING_STD = (_AIDING.fix_std, _AIDING.fix_std, _AIDING.heading2_std)
_SENSOR_KEYS = ("sensor_detection_delay_s", "sensor_detection_delay_5sigma_s",
                "sensor_false_alarms", "sensor_isolation", "sensor_bias_error")


def tracking_errors(run: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """e = r - x_true per axis (K,), heading wrapped."""
    out = {a: run[f"ref.{a}"] - run[f"plant.eta.{a}"] for a in AXES}
    out["psi"] = wrap_angle(out["psi"])
    return out


def estimation_errors(run: Mapping[str, np.ndarray]) -> dict[str, np.ndarray]:
    """x_hat - x_true per axis (K,), heading wrapped."""
    out = {a: run[f"observer.x_hat.{a}"] - run[f"plant.eta.{a}"] for a in AXES}
    out["psi"] = wrap_angle(out["psi"])
    return out


def _per_axis(errors: Mapping[str, np.ndarray], fn) -> dict[str, float]:
    return {a: float(fn(errors[a])) for a in AXES}


def timing_ms(seconds: np.ndarray) -> dict[str, float]:
    """median, p95, max of per-step times given in seconds, in ms."""
    ms = np.asarray(seconds, dtype=float) * 1e3
    return {"median": float(np.median(ms)), "p95": float(np.percentile(ms, 95)),
            "max": float(ms.max())}


def settle_time(err: np.ndarray, band: np.ndarray | float, t: np.ndarray,
                onset: float) -> float | None:
    """Time after onset from which |err| <= band holds to the end (None if never)."""
    inside = np.abs(err) <= band
    after = t >= onset - 1e-9
    bad = np.nonzero(after & ~inside)[0]
    if not after.any():
        return None
    if bad.size == 0:
        return 0.0
    last_bad = bad[-1]
    if last_bad == len(t) - 1:
        return None
    return float(t[last_bad + 1] - onset)


_GAMMA_KEYS = ("gamma_error_max_after40", "gamma_settle_time_s", "gamma_crlb",
               "gamma_crlb_final", "gamma_eff_error", "gamma_calibration", "change_detections", "change_false_detections")


def gamma_metrics(run: Mapping[str, np.ndarray], Ts: float, onset: float,
                  params=None, observer_settings=None) -> dict:
    """The gamma-estimation metrics of a dual-EKF run (module docstring).

    ``params``: the observer's VehicleParams (default: the bundled default model);
    ``observer_settings``: its DualEKFSettings or settings table (default: the
    defaults), whose ``R``, ``Q``, ``P0`` are the noise model of the bound."""
    t = np.asarray(run["t"], dtype=float)
    K = len(t)
    after = t >= onset - 1e-9
    late = t >= onset + GAMMA_WINDOW_S - 1e-9
    g = np.column_stack([run[f"faults.gamma_true[{i}]"] for i in (1, 2, 3)])
    g_hat = np.column_stack([run[f"observer.gamma_hat[{i}]"] for i in (1, 2, 3)])
    err = np.abs(g_hat - g)
    out: dict = {k: None for k in _GAMMA_KEYS}
    out["gamma_error_max_after40"] = ({str(i + 1): float(err[late, i].max()) for i in range(3)}
                                      if late.any() else None)
    out["gamma_settle_time_s"] = {str(i + 1): settle_time(err[:, i], GAMMA_TOL, t, onset)
                                  for i in range(3)}
    if all(f"ref.gamma_eff[{i}]" in run for i in (1, 2, 3)):
        out["gamma_eff_error"] = {str(i): float(abs(run[f"observer.gamma_hat[{i}]"][-1]
                                                    - run[f"ref.gamma_eff[{i}]"][-1]))
                                  for i in (1, 2, 3)}
    if all(f"observer.Pw_diag[{i}]" in run for i in (1, 2, 3)) and after.any():
        pw = np.column_stack([run[f"observer.Pw_diag[{i}]"] for i in (1, 2, 3)])
        inside = err <= 2.0 * np.sqrt(np.maximum(pw, 0.0))
        out["gamma_calibration"] = {str(i + 1): float(np.mean(inside[after, i]))
                                    for i in range(3)}
    if "observer.adapting" in run:
        adapting = np.asarray(run["observer.adapting"]) > 0.5
        edges = np.nonzero(adapting[1:] & ~adapting[:-1])[0] + 1
        fault_free = bool(np.all(g == 1.0))
        out["change_detections"] = int(edges.size)
        out["change_false_detections"] = int(edges.size if fault_free
                                             else np.sum(t[edges] < onset - 1e-9))
    states = [f"plant.eta.{a}" for a in AXES] + [f"plant.nu.{n}" for n in ("u", "v", "r")]
    if all(c in run for c in states) and after.any():
        k0 = int(np.argmax(after))
        k1 = min(k0 + int(round(GAMMA_WINDOW_S / Ts)), K - 1)
        if k1 > k0:
            from ..model.vehicle import load_vehicle
            from ..observers.crlb import gamma_crlb
            from ..observers.settings import DualEKFSettings
            st = observer_settings
            if st is None:
                st = DualEKFSettings()
            elif isinstance(st, Mapping):
                st = DualEKFSettings.from_dict(st)
            x = np.column_stack([run[c] for c in states])
            u = np.column_stack([run[f"controller.tau_cmd.{n}"] for n in INPUTS])
            model = params if params is not None else load_vehicle()
            for key, stop in (("gamma_crlb", k1), ("gamma_crlb_final", K - 1)):
                bound = gamma_crlb(model, x, u, Ts, st.R, st.Q, (k0, stop), gamma=g,
                                   P0=st.P0)
                out[key] = {str(i + 1): (float(b) if math.isfinite(b) else None)
                            for i, b in enumerate(bound)}
    return out


def _rising(flags: np.ndarray) -> np.ndarray:
    """Indices of the samples where a 0/1 series (K,) rises (the first one if it starts
    raised)."""
    f = np.asarray(flags) > 0.5
    return np.nonzero(f & ~np.concatenate([[False], f[:-1]]))[0]


def sensor_metrics(run: Mapping[str, np.ndarray], meas_std: Sequence[float] | None = None,
                   aiding_std: Sequence[float] = AIDING_STD) -> dict:
    """The sensor-fault metrics of one run (module docstring; SPEC §12). ``meas_std``
    (6,) the measurement noise std of the channels (default: SPEC §1's); the aiding
    channels count where the run has their faults and the observer's flags (an observer
    that fuses the aiding sensors), with their noise std ``aiding_std`` (3,)."""
    out: dict = {k: None for k in _SENSOR_KEYS}
    if not all(f"sensors.active.{c}" in run for c in SENSOR_CHANNELS) or \
            not all(f"observer.sensor_fault[{i}]" in run for i in range(1, 7)):
        return out
    if meas_std is None:
        from ..model.disturbances import MEAS_STD_THESIS as meas_std
    channels = list(SENSOR_CHANNELS)
    flag_cols = [f"observer.sensor_fault[{i}]" for i in range(1, 7)]
    std = list(meas_std)
    for c, s in zip(AIDING_CHANNELS, aiding_std):
        if f"sensors.active.{c}" in run and AIDING_FLAGS[c] in run:
            channels.append(c)
            flag_cols.append(AIDING_FLAGS[c])
            std.append(s)
    t = np.asarray(run["t"], dtype=float)
    active = np.column_stack([np.asarray(run[f"sensors.active.{c}"]) > 0.5
                              for c in channels])
    # the distinct flags (one serves both fix coordinates) and each channel's flag
    distinct = list(dict.fromkeys(flag_cols))
    group = np.array([distinct.index(col) for col in flag_cols])
    flagged = np.column_stack([np.asarray(run[col]) > 0.5 for col in distinct])
    flags = flagged[:, group]
    fsig = np.column_stack([np.asarray(run[f"sensors.fault_signal.{c}"], dtype=float)
                            for c in channels])
    faulty = active.any(axis=0)
    onset_k = np.where(faulty, np.argmax(active, axis=0), len(t))
    # a flag is faulty from the earliest onset of the channels it serves
    flag_onset = np.array([onset_k[group == g].min() for g in range(len(distinct))])
    false = sum(int(np.sum(_rising(flagged[:, g]) < flag_onset[g]))
                for g in range(len(distinct)))
    out["sensor_false_alarms"] = false
    if not faulty.any():
        return out
    k0 = int(onset_k[faulty].min())
    big = np.abs(fsig) >= SIGMA_LEVEL * np.asarray(std, dtype=float)
    manifest_k = np.where(faulty & big.any(axis=0), np.argmax(big, axis=0), onset_k)
    k5 = int(manifest_k[faulty].min())
    correct = flags & faulty & (np.arange(len(t))[:, None] >= onset_k)
    hits = np.nonzero(correct.any(axis=1))[0]
    if hits.size:
        out["sensor_detection_delay_s"] = float(t[hits[0]] - t[k0])
        out["sensor_detection_delay_5sigma_s"] = float(max(0.0, t[hits[0]] - t[k5]))
    any_after = np.nonzero(flags[k0:].any(axis=1))[0]
    if any_after.size:
        first = flags[k0 + any_after[0]]
        named = flag_onset[group] < len(t)       # a flag shared with a faulty channel
        out["sensor_isolation"] = float(bool(first[faulty].any() and not first[~named].any()))
    else:
        out["sensor_isolation"] = 0.0
    if all(f"observer.sensor_bias_hat[{i}]" in run for i in range(1, 7)):
        err: dict = {c: None for c in SENSOR_CHANNELS}
        for i, c in enumerate(SENSOR_CHANNELS):
            if faulty[i] and flags[-1, i]:
                b = float(np.asarray(run[f"observer.sensor_bias_hat[{i + 1}]"])[-1])
                err[c] = abs(b - float(fsig[-1, i]))
        out["sensor_bias_error"] = err
    return out


def run_metrics(run: Mapping[str, np.ndarray], Ts: float, u0: Sequence[float],
                onset: float, estimates_gamma: bool, params=None,
                observer_settings=None, sensor_fdi: bool = True) -> dict:
    """Every metric of one run (see the module docstring). ``params`` and
    ``observer_settings`` (the dual EKF's vehicle model and settings) give the noise model
    of ``gamma_crlb`` (:func:`gamma_metrics`; defaults when None). ``sensor_fdi``: the
    observer runs the sensor FDI (else the sensor metrics are None, SPEC §12)."""
    e = tracking_errors(run)
    e_est = estimation_errors(run)
    K = len(run["t"])
    tail = max(1, math.ceil(0.1 * K))
    u = np.column_stack([run[f"controller.tau_cmd.{n}"] for n in INPUTS])
    du = np.diff(np.vstack([np.asarray(u0, dtype=float), u]), axis=0)
    control = {n: float(np.mean(du[:, i] ** 2)) for i, n in enumerate(INPUTS)}
    control["total"] = float(sum(control.values()))
    energy = {n: float(np.mean(u[:, i] ** 2)) for i, n in enumerate(INPUTS)}
    energy["total"] = float(sum(energy.values()))
    gamma_error = fdi = None
    if estimates_gamma:
        gamma_error, fdi = {}, {}
        for i in (1, 2, 3):
            g_hat, g = run[f"observer.gamma_hat[{i}]"], run[f"faults.gamma_true[{i}]"]
            gamma_error[str(i)] = float(abs(g_hat[-1] - g[-1]))
            faulty = bool(np.any(g < 1.0))
            fdi[str(i)] = (settle_time(g_hat - g, FDI_BAND * g, run["t"], onset)
                           if faulty else None)
    gamma = (gamma_metrics(run, Ts, onset, params, observer_settings) if estimates_gamma
             else {k: None for k in _GAMMA_KEYS})
    return {
        "mse": _per_axis(e, lambda a: np.mean(a ** 2)),
        "mse_est": _per_axis(e_est, lambda a: np.mean(a ** 2)),
        "sse": _per_axis(e, lambda a: abs(a[-1])),
        "sse_final10": _per_axis(e, lambda a: np.mean(np.abs(a[-tail:]))),
        "tracking_cost": _per_axis(e, lambda a: np.sum(a ** 2) * Ts),
        "control_cost": control,
        "input_energy": energy,
        "gamma_error": gamma_error,
        "fdi_time_s": fdi,
        **gamma,
        **(sensor_metrics(run) if sensor_fdi else {k: None for k in _SENSOR_KEYS}),
        "controller_ms": timing_ms(run["controller.solve_time"]),
        "observer_ms": timing_ms(run["observer.step_time"]),
        "fallbacks": int(np.sum(run.get("controller.fallback", np.zeros(K)))),
    }


def _mean_nested(values: list):
    first = values[0]
    if isinstance(first, dict):
        return {k: _mean_nested([v[k] for v in values]) for k in first}
    if first is None or any(v is None for v in values):
        return None
    return float(np.mean(values))


def aggregate(per_run: list[dict], timings: dict[str, np.ndarray], wall: list[float]) -> dict:
    """Mean of every per-run metric over the runs (as the thesis averages 20 runs);
    timings pooled over all steps of all runs; wall time per run (mean)."""
    out = {k: _mean_nested([r[k] for r in per_run])
           for k in per_run[0] if k not in ("controller_ms", "observer_ms", "fallbacks")}
    out["controller_ms"] = timing_ms(timings["controller"])
    out["observer_ms"] = timing_ms(timings["observer"])
    out["fallbacks"] = int(sum(r["fallbacks"] for r in per_run))
    out["wall_s"] = float(np.mean(wall))
    out["runs"] = len(per_run)
    return out
