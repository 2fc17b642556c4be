"""QP solvers on the same MPC QPs (``qp`` and ``qp_stress`` in bench.json).

An in-process MPC-RNN closed loop of E3.1 (setpoint, N = 9, Nu = 1, EKF) and of E4.2
(cosine, N = 20, Nu = 5, dual EKF, LOE G5 from t = 10 s), both from the scenario files,
records every QP the controller passes to its solver (``MPCNPL.last_info["problem"]``):
:func:`record_stream`. The list is then solved by a fresh ``rnn`` and a fresh ``osqp``
solver, interleaved QP by QP, each backend with its own warm-start chain exactly as in
the controller (the previous result shifted by one sample,
``MPCNPL.shifted_warm_start``; dropped after an unsolved QP): :func:`replay_stream`.
Per-solve medians [ms] and the ratio of the medians. Nearly all of these QPs have no
active constraint, so a stress stream (E4.2 with increment limits ``STRESS_DU``, most
QPs constrained) is replayed the same way and reported apart (:func:`bench_qp_stress`).
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any, Callable, Mapping

import numpy as np

from .common import (E31_VARIANT, E42_CASE, E42_VARIANT, BenchConfig, median, no_gc, p95,
                     quiet_c_stdout, scenario_variant, to_ms)

__all__ = ["Stream", "record_stream", "replay_stream", "bench_qp", "bench_qp_stress",
           "STRESS_DU"]

#: increment limits of the stress stream [N, N, N·m per sample]
STRESS_DU = (8.0, 8.0, 2.0)


@dataclass
class Stream:
    """A recorded MPC-RNN closed loop: its QPs, the controller (for the warm-start
    shift), the observer's inputs (y, u(k-1)) and the scenario's observer settings."""

    name: str
    N: int
    Nu: int
    qps: list
    ctrl: Any
    ys: list
    us: list
    observer_table: dict
    controller_ms: list


def record_stream(name: str, scenario: str, variant: str, observer: str, case: str,
                  steps: int | None, overrides: Mapping[str, Any] | None = None) -> Stream:
    """Run the scenario's MPC-RNN variant in process (plant with noise, observer,
    faults, Gauss-Seidel data flow as the master) and record every QP the controller
    passes to its solver; ``overrides`` change the controller's settings."""
    from .. import qp as qpmod
    from ..controllers import MPCNPL, MPCSettings
    from ..experiments.experiment import (plant_config_extra, controller_settings,
                                          observer_settings)
    from ..model.faults import apply_faults, loe_faults
    from ..observers import make_observer
    from ..model.plant import Plant, PlantConfig
    from ..experiments.scenario import OBSERVER_FMUS, load_scenario
    from ..model.vehicle import load_vehicle
    scn = load_scenario(scenario)
    v = scenario_variant(scn, variant, "MPCRNN", observer)
    gamma = scn.cases[case]
    plant_p, model_p = load_vehicle(scn.plant_model), load_vehicle(scn.model)
    cfg = {"x0": list(scn.x0), "seed": scn.seed, "drift_sigma": 0.0,
           "drift_bound": scn.drift_bound, **plant_config_extra(dict(scn.plant))}
    plant = Plant(plant_p, PlantConfig.from_dict(cfg))
    faults = loe_faults(gamma, onset=scn.onset, ramp=scn.ramp)
    obs_table = observer_settings(scn, v)
    obs = make_observer(OBSERVER_FMUS[v.observer], model_p, obs_table)
    ctrl = MPCNPL(model_p, MPCSettings.from_dict({**controller_settings(scn, v),
                                                  **dict(overrides or {})}))
    u = np.array(ctrl.settings.u0, dtype=float)
    qps, ys, us, ctrl_times = [], [], [], []
    n = scn.steps if steps is None else min(int(steps), scn.steps)
    for k in range(n):
        t = k * scn.Ts
        ys.append(np.array(plant.y))
        us.append(u.copy())
        est = obs.step(plant.y, u)
        out = ctrl.step(est.x_hat, est.gamma_hat, t)
        ctrl_times.append(out.solve_time)
        prob = ctrl.last_info.get("problem")
        if prob is not None:
            qps.append(qpmod.QP(prob.H, prob.f, prob.E, prob.lower, prob.upper))
        u = np.array(out.tau_cmd, dtype=float)
        plant.step(apply_faults(u, t, faults, plant_p.tau_min, plant_p.tau_max), scn.Ts)
    return Stream(name, ctrl.N, ctrl.Nu, qps, ctrl, ys, us,
                  {"kind": OBSERVER_FMUS[v.observer], "table": obs_table}, ctrl_times)


def _active(qp, x: np.ndarray) -> bool:
    """Whether any constraint row of ``qp`` is active (within 1e-7 relative) at x."""
    if qp.m == 0:
        return False
    s = qp.E @ x
    tol = 1e-7 * (1.0 + np.abs(s))
    return bool(np.any((s - qp.lower <= tol) | (qp.upper - s <= tol)))


def replay_stream(stream: Stream) -> dict:
    """Solve the recorded QPs with a fresh rnn and a fresh osqp solver, interleaved,
    each with its own warm-start chain as in the controller.

    Returns {"times": {backend: [s] per QP}, "iters": {backend: [...]}, "unsolved":
    {backend: count}, "active": bool array (a constraint active at the osqp solution),
    "rel": array of max |x_rnn - x_osqp| / (1 + max |x_osqp|)}."""
    from ..controllers.mpc import make_qp_solver
    s = stream.ctrl.settings
    solvers = {"rnn": make_qp_solver("rnn", s.qp_settings if s.qp_backend == "rnn" else {}),
               "osqp": make_qp_solver("osqp", s.qp_settings if s.qp_backend == "osqp" else {})}
    warm: dict[str, Any] = {"rnn": None, "osqp": None}
    times: dict[str, list[float]] = {"rnn": [], "osqp": []}
    iters: dict[str, list[int]] = {"rnn": [], "osqp": []}
    unsolved = {"rnn": 0, "osqp": 0}
    active, rel = [], []
    pc = time.perf_counter
    with quiet_c_stdout(), no_gc():
        for qp in stream.qps:
            xs = {}
            for b, solver in solvers.items():
                t0 = pc()
                res = solver.solve(qp, warm_start=warm[b])
                times[b].append(pc() - t0)
                iters[b].append(int(res.iterations))
                ok = res.status == "solved"
                unsolved[b] += not ok
                warm[b] = stream.ctrl.shifted_warm_start(res) if ok else None
                xs[b] = np.asarray(res.x)
            active.append(_active(qp, xs["osqp"]))
            rel.append(float(np.max(np.abs(xs["rnn"] - xs["osqp"]))
                             / (1.0 + np.max(np.abs(xs["osqp"])))))
    return {"times": times, "iters": iters, "unsolved": unsolved,
            "active": np.array(active, dtype=bool), "rel": np.array(rel)}


def _qp_summary(rep: Mapping[str, Any], mask: np.ndarray | None = None) -> dict:
    """Medians [ms], p95, max and iterations of a replay (of the QPs in ``mask``)."""
    t = {b: to_ms(rep["times"][b]) for b in ("rnn", "osqp")}
    it = {b: np.asarray(rep["iters"][b], dtype=float) for b in ("rnn", "osqp")}
    if mask is not None:
        t = {b: v[mask] for b, v in t.items()}
        it = {b: v[mask] for b, v in it.items()}
    n = int(t["rnn"].size)
    if n == 0:
        return {"qps": 0, "rnn_ms_median": None, "osqp_ms_median": None,
                "ratio_rnn_osqp": None, "rnn_iterations_median": None}
    rnn, osqp_ = median(t["rnn"]), median(t["osqp"])
    return {"qps": n, "rnn_ms_median": rnn, "osqp_ms_median": osqp_,
            "ratio_rnn_osqp": rnn / osqp_, "rnn_iterations_median": median(it["rnn"]),
            "osqp_iterations_median": median(it["osqp"]), "rnn_ms_p95": p95(t["rnn"]),
            "osqp_ms_p95": p95(t["osqp"]), "rnn_ms_max": float(t["rnn"].max()),
            "osqp_ms_max": float(t["osqp"].max()),
            "rnn_iterations_max": float(it["rnn"].max())}


def _stream_summary(st: Stream, r: Mapping[str, Any]) -> dict:
    """One stream's entry: :func:`_qp_summary` plus its horizons, the constrained QPs,
    the rnn/osqp difference and the recording controller's median step time."""
    entry = _qp_summary(r)
    entry.update({"N": st.N, "Nu": st.Nu, "n_constrained": int(r["active"].sum()),
                  "constrained": _qp_summary(r, r["active"]),
                  "max_rel_diff_rnn_osqp": float(r["rel"].max()) if r["rel"].size else None,
                  "controller_ms_median": median(to_ms(st.controller_ms)),
                  "unsolved": r["unsolved"]})
    return entry


def bench_qp(cfg: BenchConfig, log: Callable[[str], None]
             ) -> tuple[dict, dict[str, Stream], dict]:
    """Record the E3.1 and E4.2 streams, replay them on both backends."""
    streams = {
        "e3_1": record_stream("e3_1", "e3_1", E31_VARIANT, "ExtendedKalmanFilter", "healthy",
                              cfg.e3_1_qp_steps),
        "e4_2": record_stream("e4_2", "e4_2", E42_VARIANT, "DualEKF", E42_CASE,
                              cfg.e4_2_qp_steps),
    }
    reps = {}
    for name, st in streams.items():
        log(f"qp stream {name}: {len(st.qps)} QPs (N={st.N}, Nu={st.Nu}); replaying")
        reps[name] = replay_stream(st)
    merged = {"times": {b: sum((r["times"][b] for r in reps.values()), []) for b in
                        ("rnn", "osqp")},
              "iters": {b: sum((r["iters"][b] for r in reps.values()), []) for b in
                        ("rnn", "osqp")}}
    active = np.concatenate([r["active"] for r in reps.values()])
    rel = np.concatenate([r["rel"] for r in reps.values()])
    doc = _qp_summary(merged)
    doc.update({
        "n_qps": doc.pop("qps"), "n_constrained": int(active.sum()),
        "constrained": _qp_summary(merged, active),
        "max_rel_diff_rnn_osqp": float(rel.max()) if rel.size else None,
        "unsolved": {b: int(sum(r["unsolved"][b] for r in reps.values()))
                     for b in ("rnn", "osqp")},
        "streams": {name: _stream_summary(streams[name], r) for name, r in reps.items()},
    })
    log(f"qp: rnn {doc['rnn_ms_median']:.3f} ms, osqp {doc['osqp_ms_median']:.3f} ms "
        f"(median per solve), ratio {doc['ratio_rnn_osqp']:.2f}")
    return doc, streams, reps


def bench_qp_stress(cfg: BenchConfig, log: Callable[[str], None]) -> tuple[dict, dict]:
    """A constrained stream: E4.2 (G5) with increment limits STRESS_DU, so that most QPs
    have active rows (the thesis streams are nearly all unconstrained)."""
    du = list(STRESS_DU)
    st = record_stream("e4_2_du_limits", "e4_2", E42_VARIANT, "DualEKF", E42_CASE,
                       cfg.stress_qp_steps,
                       overrides={"du_min": [-v for v in du], "du_max": du})
    log(f"qp stress stream: {len(st.qps)} QPs with increment limits {du}; replaying")
    rep = replay_stream(st)
    entry = _stream_summary(st, rep)
    entry["setting"] = (f"E4.2 G5 with increment limits |du| <= {du} per sample "
                        f"({cfg.stress_qp_steps} steps)")
    log(f"qp stress: rnn {entry['rnn_ms_median']:.3f} ms, osqp "
        f"{entry['osqp_ms_median']:.3f} ms, ratio {entry['ratio_rnn_osqp']:.2f}")
    return entry, rep
