"""QP solvers on the same MPC QPs (``qp`` and ``qp_stress`` in bench.json).

An in-process MPC-RNN closed loop of E3.1 (setpoint, N = 9, Nu = 1, EKF) and of E4.2
(cosine, N = 20, Nu = 5, dual EKF, LOE G5 from t = 10 s), both from the scenario files,
records every QP the controller passes to its solver (``MPCNPL.last_info["problem"]``):
:func:`record_stream`. The list is then solved by a fresh ``rnn`` (the controller's
kernel: the compiled network by default), ``osqp`` and ``daqp`` solver and by the
reference network (``rnn_ref``, ``kernel = "reference"``), interleaved QP by QP, each backend with its own warm-start chain exactly as in
the controller (the previous result shifted by one sample,
``MPCNPL.shifted_warm_start``; dropped after an unsolved QP): :func:`replay_stream`.
Per-solve medians [ms] of wall time (``perf_counter``) and CPU time (``process_time``),
beside each other, and the ratios of the medians. Nearly all of these QPs have no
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
           "STRESS_DU", "BACKENDS"]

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
    #: the controller's inputs per step: (x_hat, gamma_hat, t) (for the kernel replay)
    inputs: list | None = None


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
    qps, ys, us, ctrl_times, inputs = [], [], [], [], []
    n = scn.steps if steps is None else min(int(steps), scn.steps)
    for k in range(n):
        t = k * scn.Ts
        ys.append(np.array(plant.y))
        us.append(u.copy())
        est = obs.step(plant.y, u)
        inputs.append((np.array(est.x_hat), np.array(est.gamma_hat), t))
        out = ctrl.step(est.x_hat, est.gamma_hat, t)
        ctrl_times.append(out.solve_time)
        prob = ctrl.last_info.get("problem")
        if prob is not None:
            qps.append(qpmod.QP(prob.H, prob.f, prob.E, prob.lower, prob.upper))
        u = np.array(out.tau_cmd, dtype=float)
        plant.step(apply_faults(u, t, faults, plant_p.tau_min, plant_p.tau_max), scn.Ts)
    return Stream(name, ctrl.N, ctrl.Nu, qps, ctrl, ys, us,
                  {"kind": OBSERVER_FMUS[v.observer], "table": obs_table}, ctrl_times,
                  inputs)


def _active(qp, x: np.ndarray) -> bool:
    """Whether any constraint row of ``qp`` is active (within 1e-7 relative) at x."""
    if qp.m == 0:
        return False
    s = qp.E @ x
    tol = 1e-7 * (1.0 + np.abs(s))
    return bool(np.any((s - qp.lower <= tol) | (qp.upper - s <= tol)))


#: the solvers of a replay: the controller's network, OSQP, DAQP, the reference network
BACKENDS = ("rnn", "osqp", "daqp", "rnn_ref")


def replay_stream(stream: Stream) -> dict:
    """Solve the recorded QPs with a fresh solver of each of :data:`BACKENDS`,
    interleaved, each with its own warm-start chain as in the controller.

    Returns {"times": {backend: wall [s] per QP}, "cpu": {backend: CPU [s] per QP},
    "iters": {backend: [...]}, "unsolved": {backend: count}, "active": bool array (a
    constraint active at the osqp solution), "rel": array of max |x_rnn - x_osqp| /
    (1 + max |x_osqp|), "polished"/"shortcut": counts of the compiled network}."""
    from ..controllers.mpc import make_qp_solver
    s = stream.ctrl.settings
    own = s.qp_settings
    solvers = {"rnn": make_qp_solver("rnn", own if s.qp_backend == "rnn" else {}, s.kernel),
               "osqp": make_qp_solver("osqp", own if s.qp_backend == "osqp" else {}),
               "daqp": make_qp_solver("daqp", own if s.qp_backend == "daqp" else {}),
               "rnn_ref": make_qp_solver("rnn", {k: v for k, v in own.items()
                                                 if k not in ("kernel", "polish", "shortcut")}
                                         if s.qp_backend == "rnn" else {}, "reference")}
    warm: dict[str, Any] = dict.fromkeys(solvers)
    times: dict[str, list[float]] = {b: [] for b in solvers}
    cpu: dict[str, list[float]] = {b: [] for b in solvers}
    iters: dict[str, list[int]] = {b: [] for b in solvers}
    unsolved = dict.fromkeys(solvers, 0)
    active, rel = [], []
    polished = shortcut = 0
    raw: list[float] = []
    pc, ct = time.perf_counter, time.process_time
    import daqp
    with quiet_c_stdout(), no_gc():
        for qp in stream.qps:
            # DAQP's own call alone (arrays copied beforehand, the daqp chain's warm
            # start): the floor without any wrapper, ours or the network's
            args = (np.array(qp.H), np.array(qp.f), np.array(qp.E), np.array(qp.upper),
                    np.array(qp.lower))
            kw = dict(solvers["daqp"].settings)
            zw = warm["daqp"]
            if zw is not None:
                kw["dual_start"] = -np.array(zw.z if hasattr(zw, "z") else zw)
            t0 = pc()
            daqp.solve(*args, **kw)
            raw.append(pc() - t0)
            xs = {}
            for b, solver in solvers.items():
                c0, t0 = ct(), pc()
                res = solver.solve(qp, warm_start=warm[b])
                t1, c1 = pc(), ct()
                times[b].append(t1 - t0)
                cpu[b].append(c1 - c0)
                iters[b].append(int(res.iterations))
                ok = res.status == "solved"
                unsolved[b] += not ok
                warm[b] = stream.ctrl.shifted_warm_start(res) if ok else None
                xs[b] = np.asarray(res.x)
                if b == "rnn":
                    polished += bool(res.info.get("polished"))
                    shortcut += bool(res.info.get("shortcut"))
            active.append(_active(qp, xs["osqp"]))
            rel.append(float(np.max(np.abs(xs["rnn"] - xs["osqp"]))
                             / (1.0 + np.max(np.abs(xs["osqp"])))))
    return {"times": times, "cpu": cpu, "iters": iters, "unsolved": unsolved,
            "active": np.array(active, dtype=bool), "rel": np.array(rel),
            "polished": polished, "shortcut": shortcut, "daqp_raw": raw,
            "rnn_kernel": getattr(solvers["rnn"], "kernel", "reference")}


def _qp_summary(rep: Mapping[str, Any], mask: np.ndarray | None = None) -> dict:
    """Medians [ms] (wall and CPU), p95, max and iterations of a replay (of the QPs in
    ``mask``), per backend, and the ratios of the network to OSQP and DAQP."""
    bs = [b for b in BACKENDS if b in rep["times"]]
    t = {b: to_ms(rep["times"][b]) for b in bs}
    c = {b: to_ms(rep["cpu"][b]) for b in bs if b in rep.get("cpu", {})}
    it = {b: np.asarray(rep["iters"][b], dtype=float) for b in bs}
    if mask is not None:
        t = {b: v[mask] for b, v in t.items()}
        c = {b: v[mask] for b, v in c.items()}
        it = {b: v[mask] for b, v in it.items()}
    n = int(t["rnn"].size)
    if n == 0:
        return {"qps": 0, "rnn_ms_median": None, "osqp_ms_median": None,
                "ratio_rnn_osqp": None, "rnn_iterations_median": None}
    out: dict[str, Any] = {"qps": n}
    for b in bs:
        out[f"{b}_ms_median"] = median(t[b])
        if b in c:
            out[f"{b}_cpu_ms_median"] = median(c[b])
        out[f"{b}_ms_p95"] = p95(t[b])
        out[f"{b}_ms_max"] = float(t[b].max())
        out[f"{b}_iterations_median"] = median(it[b])
        out[f"{b}_iterations_p95"] = p95(it[b])
        out[f"{b}_iterations_max"] = float(it[b].max())
    rnn = out["rnn_ms_median"]
    if rep.get("daqp_raw"):
        rawt = to_ms(rep["daqp_raw"]) if mask is None else to_ms(rep["daqp_raw"])[mask]
        out["daqp_raw_ms_median"] = median(rawt)
        out["ratio_rnn_daqp_raw"] = rnn / out["daqp_raw_ms_median"]
    out["ratio_rnn_osqp"] = rnn / out["osqp_ms_median"]
    out["ratio_rnn_osqp_p95"] = out["rnn_ms_p95"] / out["osqp_ms_p95"]
    if "daqp" in t:
        out["ratio_rnn_daqp"] = rnn / out["daqp_ms_median"]
        out["ratio_rnn_daqp_p95"] = out["rnn_ms_p95"] / out["daqp_ms_p95"]
    if "rnn_ref" in t:
        out["ratio_rnn_rnn_ref"] = rnn / out["rnn_ref_ms_median"]
    if "rnn" in c and "osqp" in c and c["osqp"].size and median(c["osqp"]) > 0:
        out["cpu_ratio_rnn_osqp"] = median(c["rnn"]) / median(c["osqp"])
    return out


def _stream_summary(st: Stream, r: Mapping[str, Any]) -> dict:
    """One stream's entry: :func:`_qp_summary` plus its horizons, the constrained QPs,
    the rnn/osqp difference and the recording controller's median step time."""
    entry = _qp_summary(r)
    entry.update({"N": st.N, "Nu": st.Nu, "n_constrained": int(r["active"].sum()),
                  "constrained": _qp_summary(r, r["active"]),
                  "max_rel_diff_rnn_osqp": float(r["rel"].max()) if r["rel"].size else None,
                  "controller_ms_median": median(to_ms(st.controller_ms)),
                  "unsolved": r["unsolved"], "rnn_kernel": r.get("rnn_kernel"),
                  "rnn_polished": r.get("polished"), "rnn_shortcut": r.get("shortcut")})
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
    merged = {key: {b: sum((r[key][b] for r in reps.values()), []) for b in BACKENDS}
              for key in ("times", "cpu", "iters")}
    merged["daqp_raw"] = sum((r["daqp_raw"] for r in reps.values()), [])
    active = np.concatenate([r["active"] for r in reps.values()])
    rel = np.concatenate([r["rel"] for r in reps.values()])
    doc = _qp_summary(merged)
    doc.update({
        "n_qps": doc.pop("qps"), "n_constrained": int(active.sum()),
        "constrained": _qp_summary(merged, active),
        "max_rel_diff_rnn_osqp": float(rel.max()) if rel.size else None,
        "unsolved": {b: int(sum(r["unsolved"][b] for r in reps.values()))
                     for b in BACKENDS},
        "streams": {name: _stream_summary(streams[name], r) for name, r in reps.items()},
    })
    log(f"qp: rnn {doc['rnn_ms_median']:.4f} ms, osqp {doc['osqp_ms_median']:.4f} ms, "
        f"daqp {doc['daqp_ms_median']:.4f} ms (median per solve), rnn/osqp "
        f"{doc['ratio_rnn_osqp']:.2f}, rnn/daqp {doc['ratio_rnn_daqp']:.2f}")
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
    log(f"qp stress: rnn {entry['rnn_ms_median']:.4f} ms, osqp "
        f"{entry['osqp_ms_median']:.4f} ms, daqp {entry['daqp_ms_median']:.4f} ms; rnn/osqp "
        f"{entry['ratio_rnn_osqp']:.2f} (p95 {entry['ratio_rnn_osqp_p95']:.2f}), rnn/daqp "
        f"{entry['ratio_rnn_daqp']:.2f}")
    return entry, rep
