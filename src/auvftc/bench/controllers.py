"""Controller step time (``controller``, ``controller_e4_2`` and ``profile`` in
bench.json).

``ControllerOutput.solve_time`` (measured inside the component) over a grid of horizons
N x Nu (Nu <= N) for MPC-RNN with each backend, NMPC and linear MPC: closed loop with
true-state feedback (plant RK4 with 4 substeps, no noise) in the E3.2 setting (E3.1
setpoint, Q = 1e4 I6, healthy), ``warmup`` steps then ``steps`` timed steps, ``repeats``
times (:func:`bench_controllers`). The same four controllers are timed at N = 20,
Nu = 5 in the E4.2 setting (cosine, Q = 5e4 I6, LOE G5 from k = 50 in the plant and as
gamma_hat), the timed window spanning the fault onset, and the MPC-RNN step is split
into its parts (:func:`bench_controllers_e4`).
"""

from __future__ import annotations

import time
from typing import Callable, Sequence

import numpy as np

from .common import TS, BenchConfig, median, no_gc, p95, quiet_c_stdout, to_ms

__all__ = ["bench_controllers", "bench_controllers_e4", "bench_nplt", "G5", "E4_ONSET_STEP"]

#: the E4.2 fault case (loss of effectiveness per thruster channel)
G5 = (0.25, 0.5, 0.75)
#: sample at which G5 starts in the E4.2 setting (t = 10 s)
E4_ONSET_STEP = 50


def _make_controller(case: tuple[str, str], preset: str, N: int, Nu: int, params):
    from ..controllers import MPCNPL, NMPC, LinearMPC, LMPCSettings, MPCSettings, NMPCSettings
    name, backend = case
    if name == "mpc-rnn":
        return MPCNPL(params, MPCSettings.preset(preset, N=N, Nu=Nu, qp_backend=backend))
    if name == "nmpc":
        return NMPC(params, NMPCSettings.preset(preset, N=N, Nu=Nu))
    return LinearMPC(params, LMPCSettings.preset(preset, N=N, Nu=Nu))


def _gamma_schedule(fault: Sequence[float] | None) -> Callable[[int], np.ndarray]:
    """gamma at sample k: healthy, or ``fault`` from E4_ONSET_STEP on."""
    ones = np.ones(3)
    if fault is None:
        return lambda k: ones
    g = np.array(fault, dtype=float)
    return lambda k: ones if k < E4_ONSET_STEP else g


def _closed_loop(ctrl, params, warmup: int, steps: int,
                 gamma_at: Callable[[int], np.ndarray],
                 keep: list | None = None) -> tuple[list[float], list[int], dict]:
    """True-state feedback loop; returns the timed solve_time [s], iterations, statuses
    (with the CPU time [s] of each timed step under ``statuses["_cpu"]``). ``keep``
    collects (x, gamma, t, u_prev) of the timed steps (for the profile)."""
    from ..model import dynamics
    from ..model.plant import X0_THESIS
    x = np.array(X0_THESIS, dtype=float)
    times, iters, statuses, cpu = [], [], {}, []
    for k in range(warmup + steps):
        g = gamma_at(k)
        t = TS * k
        if keep is not None and k >= warmup:
            keep.append((x.copy(), g.copy(), t, ctrl.u_prev))
        c0 = time.process_time()
        out = ctrl.step(x, g, t)
        c1 = time.process_time()
        if k >= warmup:
            cpu.append(c1 - c0)
            times.append(out.solve_time)
            iters.append(out.iterations)
            key = out.status.split(":")[0]
            statuses[key] = statuses.get(key, 0) + 1
        x = dynamics.integrate(params, x, out.tau_cmd, TS, gamma=g, substeps=4)
    statuses["_cpu"] = cpu
    return times, iters, statuses


def _controller_row(case, N, Nu, times, iters, statuses, steps) -> dict:
    t = to_ms(times)
    statuses = dict(statuses)
    cpu = to_ms(statuses.pop("_cpu", []))
    return {"controller": case[0], "backend": case[1], "N": int(N), "Nu": int(Nu),
            "median_ms": median(t), "p95_ms": p95(t), "max_ms": float(t.max()),
            "cpu_median_ms": median(cpu) if cpu.size else None,
            "iterations_median": median(iters), "iterations_max": int(max(iters)),
            "steps": int(steps),
            "statuses": statuses}


def bench_controllers(cfg: BenchConfig, log: Callable[[str], None]) -> list[dict]:
    """The grid in the E3.2 setting (E3.1 preset with N, Nu overridden). The repeats
    are the outer loop, so that a burst of load from other jobs hits one repeat of
    many points rather than every sample of one point."""
    from ..model.vehicle import load_vehicle
    params = load_vehicle("thesis_code")
    gamma_at = _gamma_schedule(None)
    points = [(tuple(case), N, Nu) for case in cfg.controllers for N, Nu in cfg.grid()]
    acc: dict[tuple, tuple[list, list, dict]] = {p: ([], [], {}) for p in points}
    for rep in range(cfg.repeats):
        for case, N, Nu in points:
            times, iters, statuses = acc[(case, N, Nu)]
            with quiet_c_stdout(), no_gc():
                ctrl = _make_controller(case, "E3.1", N, Nu, params)
                t, it, st = _closed_loop(ctrl, params, cfg.warmup, cfg.steps, gamma_at)
            times += t
            iters += it
            for k, v in st.items():
                statuses[k] = statuses.get(k, 0 if k != "_cpu" else []) + v
        log(f"controller grid: repeat {rep + 1}/{cfg.repeats} done ({len(points)} points)")
    rows = []
    for (case, N, Nu), (times, iters, statuses) in acc.items():
        rows.append(_controller_row(case, N, Nu, times, iters, statuses, len(times)))
        log(f"controller {case[0]}/{case[1]} N={N} Nu={Nu}: median "
            f"{rows[-1]['median_ms']:.3f} ms, p95 {rows[-1]['p95_ms']:.3f} ms")
    return rows


def bench_controllers_e4(cfg: BenchConfig, log: Callable[[str], None]
                         ) -> tuple[list[dict], dict]:
    """The four controllers at N = 20, Nu = 5 in the E4.2 setting, and a profile of the
    MPC-RNN step (where the time goes)."""
    from ..model.vehicle import load_vehicle
    params = load_vehicle("thesis_code")
    gamma_at = _gamma_schedule(G5)
    rows, states = [], []
    for case in cfg.controllers:
        keep = states if tuple(case) == ("mpc-rnn", "rnn") else None
        with quiet_c_stdout(), no_gc():
            ctrl = _make_controller(tuple(case), "E4", 20, 5, params)
            times, iters, statuses = _closed_loop(ctrl, params, cfg.e4_warmup, cfg.e4_steps,
                                                  gamma_at, keep)
        row = _controller_row(case, 20, 5, times, iters, statuses, len(times))
        rows.append(row)
        log(f"controller (E4.2 setting) {case[0]}/{case[1]} N=20 Nu=5: "
            f"median {row['median_ms']:.3f} ms")
    profile = _profile_mpc(params, states, rows) if states else {}
    return rows, profile


def _time_mpc_parts(params, states: list) -> dict[str, float]:
    """Median [ms] of each part of an MPC-RNN step (E4 preset), each timed alone on
    ``states`` ((x, gamma, t, u_prev) of a closed loop)."""
    from ..model import dynamics
    from .. import qp as qpmod
    from ..controllers import MPCNPL, MPCSettings
    from ..controllers.mpc import free_trajectory, step_response_G, zoh_small
    # the parts of the reference (numpy) path: the fast path is one compiled call
    s = MPCSettings.preset("E4", qp_backend="rnn", kernel="reference")
    ctrl = MPCNPL(params, s)
    solver = qpmod.make_solver("rnn")
    parts: dict[str, list[float]] = {k: [] for k in (
        "free_trajectory", "linearisation_zoh", "dynamic_matrix_G", "build_problem",
        "qp_validation", "qp_solve", "qp_solve_cached")}
    pc = time.perf_counter
    warm = None
    with no_gc():
        for x, g, t, u_prev in states:
            t0 = pc()
            free_trajectory(params, x, u_prev, s.Ts, s.N, g, s.model_substeps)
            t1 = pc()
            A, B, _ = dynamics.jacobians(params, x, u_prev, g)
            Ad, Bd = zoh_small(A, B, s.Ts)
            t2 = pc()
            step_response_G(Ad, Bd, s.N, s.Nu)
            t3 = pc()
            prob = ctrl.build_problem(x, g, t, u_prev)
            t4 = pc()
            qp = qpmod.QP(prob.H, prob.f, prob.E, prob.lower, prob.upper)
            t5 = pc()
            res = solver.solve(qp, warm_start=warm)
            t6 = pc()
            solver.solve(qp, warm_start=warm)      # (H, E) cached: no preprocessing
            t7 = pc()
            warm = ctrl.shifted_warm_start(res) if res.status == "solved" else None
            for key, dt in zip(parts, (t1 - t0, t2 - t1, t3 - t2, t4 - t3, t5 - t4,
                                       t6 - t5, t7 - t6)):
                parts[key].append(dt)
    return {k: median(to_ms(v)) for k, v in parts.items()}


def _profile_mpc(params, states: list, rows: list[dict]) -> dict:
    """Medians of the parts of an MPC-RNN step (E4.2 setting, N = 20, Nu = 5), each
    timed alone on the states of the timed closed loop."""
    med = _time_mpc_parts(params, states)
    # the parts are the reference path's; so is the step they are compared with
    from ..controllers import MPCNPL, MPCSettings
    ref = MPCNPL(params, MPCSettings.preset("E4", qp_backend="rnn", kernel="reference"))
    times = []
    with no_gc():
        for x, g, t, u_prev in states:
            ref.reset(u_prev)
            times.append(ref.step(x, g, t).solve_time)
    step = median(to_ms(times)) if times else None
    nmpc = next((r for r in rows if r["controller"] == "nmpc"), None)
    out = {
        "setting": "E4.2 (N = 20, Nu = 5, cosine, G5 from k = 50), MPC-RNN rnn, "
                   "kernel = reference (the numpy path's parts; the fast path: 'kernel')",
        "step_ms_median": step,
        "free_trajectory_ms": med["free_trajectory"],
        "linearisation_zoh_ms": med["linearisation_zoh"],
        "dynamic_matrix_G_ms": med["dynamic_matrix_G"],
        "build_problem_ms": med["build_problem"],
        "cost_constraints_ms": max(0.0, med["build_problem"] - med["free_trajectory"]
                                   - med["linearisation_zoh"] - med["dynamic_matrix_G"]),
        "qp_validation_ms": med["qp_validation"],
        "qp_solve_ms": med["qp_solve"],
        "rnn_preprocessing_ms": max(0.0, med["qp_solve"] - med["qp_solve_cached"]),
        "rnn_integration_ms": med["qp_solve_cached"],
    }
    if step is not None:
        out["other_ms"] = max(0.0, step - med["build_problem"] - med["qp_validation"]
                              - med["qp_solve"])
    if nmpc is not None and nmpc["iterations_median"] > 0:
        out["nmpc_ms_per_lm_iteration"] = nmpc["median_ms"] / nmpc["iterations_median"]
        out["nmpc_lm_iterations_median"] = nmpc["iterations_median"]
    return out


#: the horizon of the linearisation study (E3.1, where MPC-NPL loses most to NMPC)
NPLT_N, NPLT_NU = 40, 5


def bench_nplt(steps: int, log: Callable[[str], None]) -> dict:
    """``controllers`` in bench.json: MPC-NPLT / MPC-NPLPT against NMPC and MPC-NPL
    (docs/spec.md §4.8) on E3.1 at N = 40, Nu = 5: one closed loop per controller
    (true-state feedback, plant RK4 with 4 substeps, no noise) of ``steps`` samples, the
    loops interleaved sample by sample so that the machine's load falls on all alike.

    Keys: ``nplt_ratio_cost`` (MPC-NPLPT's control cost over NMPC's), ``nplt_ratio_mse``
    (the largest of its MSE ratios over x, y, psi), ``nplt_ratio_time`` (its CPU median
    per step over MPC-NPL's), ``nplt_ratio_time_wall``, and ``nplt_rows`` (per
    controller: control cost, MSE per axis, CPU and wall median / p95 [ms], mean
    linearisations per sample)."""
    from ..controllers import MPCNPL, NMPC, MPCSettings, NMPCSettings
    from ..model import dynamics
    from ..model.plant import X0_THESIS
    from ..model.vehicle import load_vehicle
    params = load_vehicle("thesis_code")
    N, Nu = NPLT_N, NPLT_NU
    ctrls = {"nmpc": NMPC(params, NMPCSettings.preset("E3.1", N=N, Nu=Nu))}
    for lin in ("point", "trajectory", "trajectory_repeated"):
        ctrls[f"mpc-rnn/{lin}"] = MPCNPL(params, MPCSettings.preset(
            "E3.1", N=N, Nu=Nu, linearisation=lin))
    ref = np.asarray(ctrls["nmpc"].settings.reference.point, dtype=float)
    state = {k: np.array(X0_THESIS, dtype=float) for k in ctrls}
    rec = {k: {"u": [], "x": [], "cpu": [], "wall": [], "lin": []} for k in ctrls}
    ones = np.ones(3)
    with quiet_c_stdout(), no_gc():
        for k in range(steps):
            for name, ctrl in ctrls.items():
                r = rec[name]
                w0, c0 = time.perf_counter(), time.process_time()
                out = ctrl.step(state[name], ones, TS * k)
                r["cpu"].append(time.process_time() - c0)
                r["wall"].append(time.perf_counter() - w0)
                r["lin"].append(ctrl.last_info.get("linearisations", 0))
                r["u"].append(out.tau_cmd)
                state[name] = dynamics.integrate(params, state[name], out.tau_cmd, TS,
                                                 substeps=4)
                r["x"].append(state[name])
    rows = {}
    for name, r in rec.items():
        u = np.array(r["u"])
        du = np.diff(np.vstack([ctrls[name].settings.u0, u]), axis=0)
        x = np.array(r["x"])
        e = ref[None, :] - x[:, :3]
        e[:, 2] = dynamics.wrap_angle(e[:, 2])
        cpu, wall = to_ms(r["cpu"]), to_ms(r["wall"])
        rows[name] = {"control_cost": float((du ** 2).mean(axis=0).sum()),
                      "mse": [float(v) for v in (e ** 2).mean(axis=0)],
                      "cpu_ms_median": median(cpu), "cpu_ms_p95": p95(cpu),
                      "wall_ms_median": median(wall), "wall_ms_p95": p95(wall),
                      "linearisations_mean": float(np.mean(r["lin"])), "steps": steps}
        log(f"controllers (E3.1, N={N}, Nu={Nu}) {name}: control cost "
            f"{rows[name]['control_cost']:.2f}, CPU median {rows[name]['cpu_ms_median']:.3f} ms")
    best, nplpt, npl = rows["nmpc"], rows["mpc-rnn/trajectory_repeated"], rows["mpc-rnn/point"]
    return {"N": N, "Nu": Nu, "nplt_rows": rows,
            "nplt_ratio_cost": nplpt["control_cost"] / best["control_cost"],
            "nplt_ratio_mse": max(a / b for a, b in zip(nplpt["mse"], best["mse"])),
            "nplt_ratio_time": nplpt["cpu_ms_median"] / npl["cpu_ms_median"],
            "nplt_ratio_time_wall": nplpt["wall_ms_median"] / npl["wall_ms_median"]}
