"""Metrics of SPEC §8 (thesis Ch. 3.4.1, 4.3): pure functions of a run's columns.

A run is a mapping column name -> (K,) array with the names the runner writes:
``t``, ``ref.x|y|psi``, ``plant.eta.x|y|psi``, ``observer.x_hat.x|y|psi``,
``controller.tau_cmd.X|Y|N``, ``observer.gamma_hat[i]``, ``faults.gamma_true[i]``,
``controller.solve_time``, ``observer.step_time`` (times in s).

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
- ``controller_ms`` / ``observer_ms``: median, p95 and max of the per-step times
  measured inside the components.
"""

from __future__ import annotations

import math
from typing import Mapping, Sequence

import numpy as np

from ..model.dynamics import wrap_angle

AXES = ("x", "y", "psi")
INPUTS = ("X", "Y", "N")
FDI_BAND = 0.05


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


def run_metrics(run: Mapping[str, np.ndarray], Ts: float, u0: Sequence[float],
                onset: float, estimates_gamma: bool) -> dict:
    """Every metric of one run (see the module docstring)."""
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
