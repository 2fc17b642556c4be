"""The compiled fast path against the reference (``kernel`` in bench.json, docs/performance.md).

The MPC-RNN step (N = 20, Nu = 5) on the E4.2 stream: the controller inputs the recorded
closed loop saw, ``(x_hat, gamma_hat, t)`` per sample (:class:`~.qp.Stream`), are fed to
three controllers interleaved sample by sample: ``kernel = "reference"`` (today's numpy
path, timed), ``kernel = "fast"`` (timed) and the oracle, the reference path with the
network run to ``ORACLE_TOL`` (untimed), so that the difference measured is the fast
path's and not the reference network's own stopping tolerance (1e-9 relative, scaled
units). Per step: wall time (``ControllerOutput.solve_time``) and CPU time
(``process_time``), the solution ``du`` (fast against the oracle, each controller with
its own closed-loop ``u(k-1)``), and the QP data G, H, f element-wise from identical
inputs (``build_problem`` against ``build_problem_fast`` on the fast controller's state,
untimed).

:func:`fast_growth` times the fast step over N x Nu (docs/performance.md).
"""

from __future__ import annotations

import time
from typing import Callable, Sequence

import numpy as np

from .common import median, no_gc, p95, quiet_c_stdout, to_ms
from .qp import Stream

__all__ = ["bench_kernel", "fast_growth", "ORACLE_TOL", "GROWTH_N", "GROWTH_NU"]

#: stopping tolerance of the oracle's network (the default is 1e-9)
ORACLE_TOL = 1e-13
#: horizons of the growth table (fast path, E4 preset, true-state closed loop)
GROWTH_N = (5, 10, 20, 30, 50)
GROWTH_NU = (1, 5, 10, 20)


def _max_diff(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.max(np.abs(np.asarray(a) - np.asarray(b)))) if np.size(a) else 0.0


def bench_kernel(stream: Stream, log: Callable[[str], None]) -> dict:
    """Reference, fast and oracle controllers on the stream's inputs (module docstring)."""
    from ..controllers import MPCNPL
    import dataclasses
    base = stream.ctrl.settings
    params = stream.ctrl.params
    qps = dict(base.qp_settings)
    ctrls = {"reference": MPCNPL(params, dataclasses.replace(base, kernel="reference")),
             "fast": MPCNPL(params, dataclasses.replace(base, kernel="fast")),
             "oracle": MPCNPL(params, dataclasses.replace(
                 base, kernel="reference", qp_settings={**qps, "tol": ORACLE_TOL}))}
    wall: dict[str, list[float]] = {k: [] for k in ctrls}
    cpu: dict[str, list[float]] = {k: [] for k in ctrls}
    diffs = {"du": 0.0, "du_default_tol": 0.0, "G": 0.0, "H": 0.0, "f": 0.0, "tau_cmd": 0.0,
             "H_rel": 0.0}
    fallbacks = dict.fromkeys(ctrls, 0)
    ct = time.process_time
    with quiet_c_stdout(), no_gc():
        for x, g, t in stream.inputs or []:
            # the QP data of both paths from identical inputs (the fast controller's
            # state before its step): build_problem is the numpy reference
            fc = ctrls["fast"]
            pr, pf = fc.build_problem(x, g, t), fc.build_problem_fast(x, g, t)
            for key in ("G", "H", "f"):
                diffs[key] = max(diffs[key], _max_diff(getattr(pf, key), getattr(pr, key)))
            diffs["H_rel"] = max(diffs["H_rel"], _max_diff(pf.H, pr.H)
                                 / (1.0 + float(np.abs(pr.H).max())))
            outs, info = {}, {}
            for name, c in ctrls.items():
                c0 = ct()
                out = c.step(x, g, t)
                cpu[name].append(ct() - c0)
                wall[name].append(out.solve_time)
                fallbacks[name] += bool(out.fallback)
                outs[name], info[name] = out, c.last_info
            f, r, o = info["fast"], info["reference"], info["oracle"]
            if "du" in f and "du" in o:
                diffs["du"] = max(diffs["du"], _max_diff(f["du"], o["du"]))
                diffs["du_default_tol"] = max(diffs["du_default_tol"],
                                              _max_diff(f["du"], r["du"]))
            diffs["tau_cmd"] = max(diffs["tau_cmd"], _max_diff(outs["fast"].tau_cmd,
                                                               outs["oracle"].tau_cmd))
    w = {k: to_ms(v) for k, v in wall.items()}
    c = {k: to_ms(v) for k, v in cpu.items()}
    ref, fast = median(w["reference"]), median(w["fast"])
    doc = {
        "setting": f"MPC-RNN step, E4.2 stream ({len(w['fast'])} samples, N = "
                   f"{stream.N}, Nu = {stream.Nu}), reference / fast interleaved",
        "samples": int(w["fast"].size),
        "fast_kernel": ctrls["fast"].kernel, "fast_kernel_note": ctrls["fast"].kernel_note,
        "reference_ms_median": ref, "fast_ms_median": fast,
        "reference_cpu_ms_median": median(c["reference"]),
        "fast_cpu_ms_median": median(c["fast"]),
        "reference_ms_p95": p95(w["reference"]), "fast_ms_p95": p95(w["fast"]),
        "ratio_fast_reference": fast / ref,
        "cpu_ratio_fast_reference": median(c["fast"]) / median(c["reference"]),
        "max_abs_diff": diffs["du"],
        "max_abs_diff_du_vs_default_tol_reference": diffs["du_default_tol"],
        "max_abs_diff_tau_cmd": diffs["tau_cmd"],
        "max_abs_diff_G": diffs["G"], "max_abs_diff_H": diffs["H"],
        "max_rel_diff_H": diffs["H_rel"], "max_abs_diff_f": diffs["f"],
        "oracle": f"reference path, network tol = {ORACLE_TOL:g}",
        "fallbacks": fallbacks,
    }
    log(f"kernel: reference {ref:.3f} ms, fast {fast:.3f} ms (median step), ratio "
        f"{doc['ratio_fast_reference']:.3f}, max |du fast - oracle| {diffs['du']:.2g}")
    return doc


def fast_growth(Ns: Sequence[int], Nus: Sequence[int], warmup: int, steps: int,
                log: Callable[[str], None]) -> list[dict]:
    """Median fast and reference MPC-RNN step [ms] (wall and CPU) over N x Nu (Nu <= N):
    E4 preset (cosine, Q = 5e4 I6), healthy, true-state closed loop (plant RK4, 4
    substeps), ``warmup`` untimed then ``steps`` timed samples, the two kernels
    interleaved sample by sample on the same states."""
    from ..controllers import MPCNPL, MPCSettings
    from ..model import dynamics
    from ..model.plant import X0_THESIS
    from ..model.vehicle import load_vehicle
    params = load_vehicle("thesis_code")
    rows = []
    for N in Ns:
        for Nu in Nus:
            if Nu > N:
                continue
            ctrls = {k: MPCNPL(params, MPCSettings.preset("E4", N=N, Nu=Nu, kernel=k))
                     for k in ("reference", "fast")}
            wall = {k: [] for k in ctrls}
            cpu = {k: [] for k in ctrls}
            x = np.array(X0_THESIS, dtype=float)
            g = np.ones(3)
            with no_gc():
                for k in range(warmup + steps):
                    u = None
                    for name, c in ctrls.items():
                        c0 = time.process_time()
                        out = c.step(x, g, 0.2 * k)
                        c1 = time.process_time()
                        if k >= warmup:
                            wall[name].append(out.solve_time)
                            cpu[name].append(c1 - c0)
                        if name == "fast":
                            u = out.tau_cmd
                    x = dynamics.integrate(params, x, u, 0.2, gamma=g, substeps=4)
            row = {"N": int(N), "Nu": int(Nu), "steps": int(steps),
                   "fast_ms_median": median(to_ms(wall["fast"])),
                   "fast_cpu_ms_median": median(to_ms(cpu["fast"])),
                   "reference_ms_median": median(to_ms(wall["reference"])),
                   "reference_cpu_ms_median": median(to_ms(cpu["reference"]))}
            row["ratio_fast_reference"] = row["fast_ms_median"] / row["reference_ms_median"]
            rows.append(row)
    log(f"kernel growth: {len(rows)} points, fast step "
        f"{min(r['fast_ms_median'] for r in rows):.3f}-"
        f"{max(r['fast_ms_median'] for r in rows):.3f} ms")
    return rows
