"""Open-loop observer benchmarks: seeded plant data, observer runs, figures.

Used by the tests (tests/test_observers_*.py) and to compute the figures in
docs/observers.md::

    OPENBLAS_NUM_THREADS=1 python -m auvftc.observers.accuracy   # all tables (~2 min)
    python -m auvftc.observers.accuracy faults     # G1-G6, defaults vs thesis preset
    python -m auvftc.observers.accuracy drift      # plain vs drift-aware, with/without drift
    python -m auvftc.observers.accuracy derivative # recurrent vs static
    python -m auvftc.observers.accuracy ekf        # EKF RMS / NEES, Chapter 3 settings
    python -m auvftc.observers.accuracy ekf_matched # EKF NEES, process noise matched
    python -m auvftc.observers.accuracy noexc      # forgetting without excitation
    python -m auvftc.observers.accuracy timing     # median step times

The input is a known, persistently exciting sum of sinusoids within the actuator limits
(:func:`pe_input`); the plant is :class:`auvftc.model.plant.Plant` (RK4, 0.01 s substeps,
measurement noise Rn, optional drift), the faults are applied to the commanded input by
:func:`auvftc.model.faults.apply_faults`, and the observer sees the commanded input.
"""

from __future__ import annotations

import math
import sys
import time
from dataclasses import dataclass
from typing import Sequence

import numpy as np

from ..model.dynamics import wrap_angle
from ..model.faults import apply_faults, effectiveness, loe_faults
from ..model.plant import Plant, PlantConfig
from ..model.vehicle import VehicleParams, load_vehicle
from .base import Observer
from .dual_ekf import DualEKF
from .ekf import EKF
from .settings import DualEKFSettings, EKFSettings

__all__ = ["FAULT_SETS", "pe_input", "PlantData", "simulate", "run", "RunResult",
           "settle_time", "gamma_errors"]

#: The thesis's LOE scenarios (SPEC §7).
FAULT_SETS = {
    "G1": (0.1, 0.5, 0.1), "G2": (1.0, 0.1, 0.1), "G3": (1.0, 1.0, 0.1),
    "G4": (0.1, 0.1, 0.1), "G5": (0.25, 0.5, 0.75), "G6": (1.0, 0.5, 0.75),
}

# (amplitude, angular frequency [rad/s], phase [rad]) per input channel
_PE = (
    ((150.0, 0.31, 0.0), (100.0, 0.83, 1.0), (50.0, 1.9, 2.0)),     # X [N]
    ((150.0, 0.37, 0.5), (100.0, 0.97, 2.5), (50.0, 2.3, 0.3)),     # Y [N]
    ((30.0, 0.43, 0.2), (20.0, 1.13, 1.7), (10.0, 2.7, 3.0)),       # N [N m]
)


def pe_input(t: float, scale: Sequence[float] = (1.0, 1.0, 1.0)) -> np.ndarray:
    """Persistently exciting commanded input at t [s]: per channel a sum of three
    sinusoids (|X|, |Y| <= 300 N, |N| <= 60 N m, inside the limits), times ``scale``."""
    return np.array([scale[i] * sum(a * math.sin(w * t + ph) for a, w, ph in _PE[i])
                     for i in range(3)])


@dataclass(frozen=True)
class PlantData:
    """t (K+1,) sample times; x (K+1, 6) true states; y (K+1, 6) measurements;
    u (K+1, 3) commanded input applied over [t_k, t_k+1) (the last row is unused);
    gamma (K+1, 3) true effectiveness over the interval ending at t_k (row 0: ones);
    d_c (K+1, 3) drift force over the interval ending at t_k."""

    t: np.ndarray
    x: np.ndarray
    y: np.ndarray
    u: np.ndarray
    gamma: np.ndarray
    d_c: np.ndarray


def simulate(params: VehicleParams, steps: int, Ts: float = 0.2, *,
             gamma: Sequence[float] = (1.0, 1.0, 1.0), onset: float = 10.0,
             config: PlantConfig | None = None, u_fun=pe_input) -> PlantData:
    """Seeded open-loop plant data with LOE diag(gamma) from ``onset`` [s]."""
    plant = Plant(params, config or PlantConfig())
    faults = loe_faults(gamma, onset=onset)
    n = steps + 1
    t = np.arange(n) * Ts
    X, Y, U = np.empty((n, 6)), np.empty((n, 6)), np.zeros((n, 3))
    G, D = np.ones((n, 3)), np.zeros((n, 3))
    X[0], Y[0] = plant.x, plant.y
    for k in range(steps):
        U[k] = u_fun(t[k])
        G[k + 1] = effectiveness(t[k], faults)
        D[k + 1] = plant.d_c
        plant.step(apply_faults(U[k], t[k], faults, params.tau_min, params.tau_max), Ts)
        X[k + 1], Y[k + 1] = plant.x, plant.y
    return PlantData(t, X, Y, U, G, D)


@dataclass
class RunResult:
    """Observer outputs along a run: x_hat (K+1, 6), gamma_hat, P (K+1, n, n) state
    covariances (6x6 block), Pw_diag, d_hat, step_time (K+1,), status list, detected
    (K+1, 3) flags and the final detection_time (3,)."""

    x_hat: np.ndarray
    gamma_hat: np.ndarray
    P: np.ndarray
    Pw_diag: np.ndarray
    d_hat: np.ndarray
    step_time: np.ndarray
    status: list
    detected: np.ndarray
    detection_time: np.ndarray


def run(obs: Observer, data: PlantData) -> RunResult:
    """Feed a run through an observer: sample 0 is y(t_0), then (y_k, u_{k-1})."""
    obs.reset()
    n = len(data.t)
    xh, gh, P = np.empty((n, 6)), np.empty((n, 3)), np.empty((n, 6, 6))
    pw, dh, st = np.empty((n, 3)), np.empty((n, 3)), np.empty(n)
    det = np.zeros((n, 3), dtype=bool)
    status = []
    for k in range(n):
        out = obs.step(data.y[k], data.u[k - 1] if k > 0 else data.u[0])
        xh[k], gh[k], pw[k], dh[k], st[k] = (out.x_hat, out.gamma_hat, out.Pw_diag,
                                             out.d_hat, out.step_time)
        P[k] = obs.P[:6, :6]
        det[k] = out.fault_detected
        status.append(out.status)
    return RunResult(xh, gh, P, pw, dh, st, status, det, np.array(out.detection_time))


def gamma_errors(res: RunResult, data: PlantData) -> np.ndarray:
    """|gamma_hat - gamma| (K+1, 3)."""
    return np.abs(res.gamma_hat - data.gamma)


def settle_time(err: np.ndarray, t: np.ndarray, tol: float, onset: float) -> np.ndarray:
    """Per channel: time after onset from which err stays <= tol to the end (inf if
    never; 0 if it never left)."""
    out = np.empty(err.shape[1])
    for i in range(err.shape[1]):
        bad = np.nonzero((err[:, i] > tol) & (t >= onset))[0]
        out[i] = 0.0 if bad.size == 0 else (
            math.inf if bad[-1] == len(t) - 1 else t[bad[-1] + 1] - onset)
    return out


def nees(res: RunResult, data: PlantData) -> np.ndarray:
    """Normalised estimation error squared per sample (K+1,)."""
    e = res.x_hat - data.x
    e[:, 2] = wrap_angle(e[:, 2])
    return np.einsum("ki,ki->k", e, np.linalg.solve(res.P, e[:, :, None])[:, :, 0])


# -- figures for docs/observers.md ------------------------------------------------------
def _fault_table(params, seeds=(1, 2, 3), T=120.0, onset=10.0) -> None:
    steps = int(round(T / 0.2))
    print(f"| set | settings | settle time to 0.02 after onset [s] (X, Y, N), worst of "
          f"seeds {list(seeds)} | max err after onset+40 s | false alarm | t_d - onset [s] |")
    print("|---|---|---|---|---|---|")
    for name, g in FAULT_SETS.items():
        for label, st in (("default", DualEKFSettings()),
                          ("thesis", DualEKFSettings.preset("thesis"))):
            worst_ts, worst_err, fa, td = np.zeros(3), np.zeros(3), False, []
            for seed in seeds:
                data = simulate(params, steps, gamma=g, onset=onset,
                                config=PlantConfig(seed=seed))
                res = run(DualEKF(params, st), data)
                err = gamma_errors(res, data)
                worst_ts = np.maximum(worst_ts, settle_time(err, data.t, 0.02, onset))
                late = data.t >= onset + 40.0
                worst_err = np.maximum(worst_err, err[late].max(axis=0))
                fa |= bool(res.detected[data.t < onset].any())
                td.append(res.detection_time)
            tdm = np.max(np.where(np.array(td) < 0, np.nan, np.array(td) - onset), axis=0)
            print(f"| {name} | {label} | {np.array2string(worst_ts, precision=1)} | "
                  f"{np.array2string(worst_err, precision=3)} | {fa} | "
                  f"{np.array2string(tdm, precision=1)} |")


def _drift_table(params, seeds=(1, 2, 3), T=120.0, onset=10.0) -> None:
    steps = int(round(T / 0.2))
    print("| data | observer | max gamma err over [50 s, 120 s] (X, Y, N), worst of seeds |"
          " mean err same window |")
    print("|---|---|---|---|")
    for drift in (0.0, 1.0):
        for label, st in (("plain", DualEKFSettings()),
                          ("drift-aware", DualEKFSettings.preset("drift_aware"))):
            worst, mean = np.zeros(3), np.zeros(3)
            for seed in seeds:
                data = simulate(params, steps, gamma=FAULT_SETS["G5"], onset=onset,
                                config=PlantConfig(seed=seed, drift_sigma=drift,
                                                   drift_bound=50.0))
                res = run(DualEKF(params, st), data)
                err = gamma_errors(res, data)[data.t >= onset + 40.0]
                worst = np.maximum(worst, err.max(axis=0))
                mean += err.mean(axis=0) / len(seeds)
            print(f"| drift sigma {drift} | {label} | {np.array2string(worst, precision=3)} |"
                  f" {np.array2string(mean, precision=4)} |")


def _derivative_table(params, seeds=(1, 2, 3), T=120.0, onset=10.0) -> None:
    steps = int(round(T / 0.2))
    print("| derivative | set | settle time [s] (worst of seeds) | max err after onset+40 s |"
          " median step time [ms] |")
    print("|---|---|---|---|---|")
    for deriv in ("recurrent", "static"):
        for preset in ("default", "thesis"):
            st = DualEKFSettings.preset(preset, derivative=deriv)
            for name in ("G5", "G4"):
                worst_ts, worst_err, times = np.zeros(3), np.zeros(3), []
                for seed in seeds:
                    data = simulate(params, steps, gamma=FAULT_SETS[name], onset=onset,
                                    config=PlantConfig(seed=seed))
                    res = run(DualEKF(params, st), data)
                    err = gamma_errors(res, data)
                    worst_ts = np.maximum(worst_ts, settle_time(err, data.t, 0.02, onset))
                    worst_err = np.maximum(worst_err,
                                           err[data.t >= onset + 40.0].max(axis=0))
                    times.append(np.median(res.step_time[1:]))
                print(f"| {deriv} | {name} ({preset}) | "
                      f"{np.array2string(worst_ts, precision=1)} | "
                      f"{np.array2string(worst_err, precision=3)} | "
                      f"{1e3 * np.median(times):.3f} |")


def _ekf_table(params, seeds=(0, 1, 2, 3, 4)) -> None:
    from scipy.stats import chi2
    lo, hi = chi2.ppf(0.025, 6), chi2.ppf(0.975, 6)
    print("| seed | pos RMS x, y [m] | psi RMS [rad] | mean NEES | frac in 95% band |")
    print("|---|---|---|---|---|")
    for seed in seeds:
        data = simulate(params, 1000, gamma=(1, 1, 1), config=PlantConfig(seed=seed))
        res = run(EKF(params, EKFSettings()), data)
        e = res.x_hat - data.x
        rms = np.sqrt(np.mean(e[1:] ** 2, axis=0))
        v = nees(res, data)[1:]
        frac = np.mean((v >= lo) & (v <= hi))
        print(f"| {seed} | {rms[0]:.4f}, {rms[1]:.4f} | {rms[2]:.4f} | {v.mean():.2f} | "
              f"{frac:.3f} |")


def _noexc_table(params, seed=1) -> None:
    """G5 from 10 s; the yaw moment drops to 2 % of the PE input at 60 s (heading
    settled, actuator 3 barely excited) until 300 s."""
    def u_fun(t):
        u = pe_input(t)
        if t >= 60.0:
            u[2] *= 0.02
        return u
    data = simulate(params, 1500, gamma=FAULT_SETS["G5"], config=PlantConfig(seed=seed),
                    u_fun=u_fun)
    k60 = int(60 / 0.2)
    print("| settings | Pw_33 at 60 s | max Pw_33 after 60 s | max err gamma_3 after 60 s |"
          " max err gamma_1,2 after 60 s |")
    print("|---|---|---|---|---|")
    cases = (("default (directional, cap 1)", DualEKFSettings()),
             ("uniform lambda_w 0.97, cap 1", DualEKFSettings(forgetting="uniform")),
             ("uniform lambda_w 0.97, no cap (1e6)",
              DualEKFSettings(forgetting="uniform", pw_max=1e6)),
             ("thesis (uniform 0.999)", DualEKFSettings.preset("thesis")))
    for label, st in cases:
        res = run(DualEKF(params, st), data)
        err = gamma_errors(res, data)[k60:]
        print(f"| {label} | {res.Pw_diag[k60, 2]:.3g} | {res.Pw_diag[k60:, 2].max():.3g} | "
              f"{err[:, 2].max():.3f} | {np.array2string(err[:, :2].max(axis=0), precision=3)} |")


def _ekf_matched_table(params, seeds=(0, 1, 2, 3, 4)) -> None:
    from scipy.stats import chi2
    lo, hi = chi2.ppf(0.025, 6), chi2.ppf(0.975, 6)
    std = np.array([2.0, 2.0, 0.5])
    Q = np.zeros((6, 6))
    Q[3:, 3:] = params.M_inv @ np.diag(std ** 2 * 0.2) @ params.M_inv.T
    print("| seed | pos RMS x, y [m] | mean NEES | frac in 95% band |")
    print("|---|---|---|---|")
    for seed in seeds:
        data = simulate(params, 1000, gamma=(1, 1, 1),
                        config=PlantConfig(seed=seed, process_std=std))
        res = run(EKF(params, EKFSettings(Q=Q)), data)
        e = res.x_hat - data.x
        rms = np.sqrt(np.mean(e[1:] ** 2, axis=0))
        v = nees(res, data)[1:]
        print(f"| {seed} | {rms[0]:.4f}, {rms[1]:.4f} | {v.mean():.2f} | "
              f"{np.mean((v >= lo) & (v <= hi)):.3f} |")


def _timing(params) -> None:
    from .kf import KF
    data = simulate(params, 1000, gamma=FAULT_SETS["G5"])
    print("| observer | median step [ms] | p95 [ms] |")
    print("|---|---|---|")
    cases = [("KF", KF(params)), ("EKF", EKF(params))]
    for kernel in ("fast", "reference"):        # the compiled sample and the numpy oracle
        cases += [(f"dual EKF recurrent ({kernel})", DualEKF(params, DualEKFSettings(
                      kernel=kernel))),
                  (f"dual EKF static ({kernel})", DualEKF(params, DualEKFSettings(
                      derivative="static", kernel=kernel))),
                  (f"dual EKF drift-aware ({kernel})", DualEKF(params, DualEKFSettings.preset(
                      "drift_aware", kernel=kernel)))]
    for label, obs in cases:
        st = run(obs, data).step_time[1:]
        print(f"| {label} | {1e3 * np.median(st):.3f} | {1e3 * np.percentile(st, 95):.3f} |")


def main(argv: Sequence[str] | None = None) -> None:
    argv = list(sys.argv[1:] if argv is None else argv)
    params = load_vehicle()
    tables = {"ekf": _ekf_table, "ekf_matched": _ekf_matched_table,
              "faults": _fault_table, "drift": _drift_table,
              "derivative": _derivative_table, "noexc": _noexc_table, "timing": _timing}
    which = argv or list(tables)
    for name in which:
        t0 = time.perf_counter()
        print(f"\n## {name}\n")
        tables[name](params)
        print(f"\n({time.perf_counter() - t0:.1f} s)")


if __name__ == "__main__":
    main()

