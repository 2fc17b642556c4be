"""The targets, the thesis's figures and the printed report (``targets``, ``thesis`` in
bench.json and ``table.txt``: the thesis's Tables 3.5, 3.7 and 4.11 beside ours, the QP
solvers, the observers, the FMU overhead, the E4.2 run, the targets). No timing is ever
asserted in the tests; the targets are reported."""

from __future__ import annotations

__all__ = ["TARGETS", "targets", "thesis_block", "format_tables"]

#: the issue's targets (reported, never asserted)
TARGETS = {
    "mpc_rnn_step_ms_N20_Nu5": 1.0,
    "ratio_rnn_osqp": 1.0,
    "e4_2_wall_s": 5.0,
    "growth_N8_Nu1_to_N11_Nu5": 1.6,
    # the compiled fast path (docs/performance.md)
    "kernel_ratio_fast_reference": 0.3,
    "kernel_max_abs_diff": 1e-9,
    "qp_stress_ratio_rnn_osqp": 1.0,
    "qp_stress_ratio_rnn_osqp_p95": 1.0,
    "qp_ratio_rnn_daqp": 3.0,
    "e4_2_wall_ratio_fast_reference": 0.5,
    # the next goal (docs/performance.md, "The compiled fast path")
    "qp_ratio_rnn_daqp_next": 2.0,
    # the standalone C FMUs (docs/interop.md "Standalone FMUs")
    "standalone_e4_2_wall_ratio": 0.25,
    "standalone_mpcrnn_step_us": 100.0,
    # the peers (docs/performance.md "Peers: do-mpc and CasADi"): our SQP NMPC against
    # do-mpc's IPOPT, MPC-RNN against CasADi's qrqp on the same QP (CPU medians, the
    # largest over the cases), and the two NMPCs' closed loops within 0.1 mm
    "peers_ratio_nmpc_dompc": 0.5,
    "peers_ratio_mpcrnn_casadi_qp": 0.7,
    "peers_trajectory_diff_m": 1e-4,
    # MPC-NPLPT on E3.1 at N = 40, Nu = 5 (docs/controllers.md): within 5 % of NMPC's
    # control cost and MSE, at most 3 times MPC-NPL's step time (CPU medians)
    "nplt_ratio_cost": 1.05,
    "nplt_ratio_mse": 1.05,
    "nplt_ratio_time": 3.0,
}


def _row(rows: list[dict], controller: str, backend: str | None, N: int, Nu: int):
    """The controller row at (N, Nu) (any backend if ``backend`` is None), or None."""
    for r in rows:
        if r["controller"] == controller and r["N"] == N and r["Nu"] == Nu and \
                (backend is None or r["backend"] == backend):
            return r
    return None


def _target(name: str, value: float | None, limit: float, unit: str, note: str = "",
            evaluable: bool = True) -> dict:
    met = None if value is None or not evaluable else bool(value <= limit)
    return {"name": name, "target": f"<= {limit:g} {unit}".strip(), "value": value,
            "met": met, "note": note}


def targets(doc: dict) -> list[dict]:
    """The TARGETS judged on the document (``met`` None: no value, or not evaluable).
    Only the families that ran are judged (``auvftc bench --only``)."""
    out: list[dict] = []
    if "controller" in doc and "qp" in doc:
        out += _core_targets(doc)
    out += _peers_targets(doc)
    out += _nplt_targets(doc)
    return out


def _nplt_targets(doc: dict) -> list[dict]:
    c = doc.get("controllers")
    if not c:
        return []
    return [
        _target("MPC-NPLPT / NMPC control cost (E3.1, N=40 Nu=5)", c.get("nplt_ratio_cost"),
                TARGETS["nplt_ratio_cost"], "x"),
        _target("MPC-NPLPT / NMPC MSE, worst axis (E3.1, N=40 Nu=5)", c.get("nplt_ratio_mse"),
                TARGETS["nplt_ratio_mse"], "x"),
        _target("MPC-NPLPT / MPC-NPL step CPU median (E3.1, N=40 Nu=5)",
                c.get("nplt_ratio_time"), TARGETS["nplt_ratio_time"], "x"),
    ]


def _peers_targets(doc: dict) -> list[dict]:
    p = doc.get("peers")
    if not p:
        return []
    note = ""
    if p.get("skipped"):
        note = "peers skipped"
    elif p.get("failed"):
        note = "formulation checks failed"
    ok = not note
    sqp = next((r["status"] for r in p.get("rows", []) if r["controller"] == "nmpc-sqp"
                and r["status"] != "ok"), None)
    sqp_note = note or ("" if sqp is None else f"SQP NMPC {sqp}")
    return [
        _target("peers: SQP NMPC / do-mpc CPU median (max over N, Nu)",
                p.get("ratio_nmpc_dompc"), TARGETS["peers_ratio_nmpc_dompc"], "x",
                sqp_note, evaluable=ok),
        _target("peers: MPC-RNN / CasADi qrqp CPU median (max over N, Nu)",
                p.get("ratio_mpcrnn_casadi_qp"), TARGETS["peers_ratio_mpcrnn_casadi_qp"],
                "x", note, evaluable=ok),
        _target("peers: SQP NMPC vs do-mpc closed-loop position difference",
                p.get("trajectory_diff_m"), TARGETS["peers_trajectory_diff_m"], "m",
                sqp_note, evaluable=ok),
    ]


def _core_targets(doc: dict) -> list[dict]:
    rows, e4 = doc["controller"], doc.get("controller_e4_2", [])
    g = _row(rows, "mpc-rnn", "rnn", 20, 5)
    e = _row(e4, "mpc-rnn", "rnn", 20, 5)
    a, b = _row(rows, "mpc-rnn", "rnn", 8, 1), _row(rows, "mpc-rnn", "rnn", 11, 5)
    steps = doc.get("e4_2_steps")
    out = [
        _target("MPC-RNN step median, N=20 Nu=5 (grid, E3.2 setting)",
                g["median_ms"] if g else None, TARGETS["mpc_rnn_step_ms_N20_Nu5"], "ms"),
        _target("MPC-RNN step median, N=20 Nu=5 (E4.2 setting)",
                e["median_ms"] if e else None, TARGETS["mpc_rnn_step_ms_N20_Nu5"], "ms"),
        _target("RNN/OSQP per-solve time ratio (medians)", doc["qp"]["ratio_rnn_osqp"],
                TARGETS["ratio_rnn_osqp"], ""),
        _target("E4.2 run wall time (1000 steps, 4 FMUs)", doc.get("e4_2_wall_s"),
                TARGETS["e4_2_wall_s"], "s",
                "" if steps == 1000 else f"not evaluated: the run had {steps} steps",
                evaluable=steps == 1000),
        _target("MPC-RNN growth (N=8,Nu=1) -> (N=11,Nu=5)",
                b["median_ms"] / a["median_ms"] if a and b else None,
                TARGETS["growth_N8_Nu1_to_N11_Nu5"], "x"),
    ]
    k, qs, e42 = doc.get("kernel") or {}, doc.get("qp_stress") or {}, doc.get("e4_2") or {}
    out += [
        _target("fast / reference MPC-RNN step (E4.2 stream, medians)",
                k.get("ratio_fast_reference"), TARGETS["kernel_ratio_fast_reference"], "x"),
        _target("max |du fast - oracle| (E4.2 stream)", k.get("max_abs_diff"),
                TARGETS["kernel_max_abs_diff"], ""),
        _target("RNN/OSQP per-solve ratio, stress stream (medians)",
                qs.get("ratio_rnn_osqp"), TARGETS["qp_stress_ratio_rnn_osqp"], ""),
        _target("RNN/OSQP per-solve ratio, stress stream (p95s)",
                qs.get("ratio_rnn_osqp_p95"), TARGETS["qp_stress_ratio_rnn_osqp_p95"], ""),
        _target("RNN/DAQP per-solve ratio, thesis streams (medians)",
                doc["qp"].get("ratio_rnn_daqp"), TARGETS["qp_ratio_rnn_daqp"], "x"),
        _target("E4.2 run wall time, fast / reference kernel",
                e42.get("wall_ratio_fast_reference"),
                TARGETS["e4_2_wall_ratio_fast_reference"], "x"),
        _target("next goal: RNN/DAQP, thesis streams (medians)",
                doc["qp"].get("ratio_rnn_daqp"), TARGETS["qp_ratio_rnn_daqp_next"], "x"),
        _target("next goal: RNN/DAQP, stress stream (medians)",
                qs.get("ratio_rnn_daqp"), TARGETS["qp_ratio_rnn_daqp_next"], "x"),
    ]
    sa = doc.get("standalone") or {}
    ctrl = sa.get("controller_e4_2") or {}
    out += [
        _target("E4.2 run wall time, standalone / Python FMUs", sa.get("e4_2_wall_ratio"),
                TARGETS["standalone_e4_2_wall_ratio"], "x",
                "" if sa.get("e4_2_cpu_ratio") is None
                else f"CPU ratio {sa['e4_2_cpu_ratio']:.3g}"),
        _target("standalone MPCRNN doStep, E4.2 stream (median)",
                ctrl.get("standalone_wall_us"), TARGETS["standalone_mpcrnn_step_us"], "us",
                "" if ctrl.get("standalone_cpu_us") is None
                else f"CPU {ctrl['standalone_cpu_us']:.3g} us"),
    ]
    from .scale import SCALE_TARGETS
    s = doc.get("scale") or {}
    for name, o in (s.get("overhead") or {}).items():
        out.append(_target(f"auvftc run per-run overhead ({name}, one-step runs)",
                           o["overhead_s_per_run"], SCALE_TARGETS["overhead_s_per_run"], "s"))
    for r in s.get("rows", []):
        if r["workers"] == 2:
            v = r["speedup"]
            out.append({"name": f"auvftc run 2-worker speedup ({r['executor']}, "
                                f"{r['runs']} runs)",
                        "target": f">= {SCALE_TARGETS['speedup_2_workers']:g} x", "value": v,
                        "met": bool(v >= SCALE_TARGETS["speedup_2_workers"]),
                        "note": "" if doc.get("machine", {}).get("cores", 2) >= 2
                        else "fewer than 2 cores"})
    return out


def thesis_block() -> dict:
    """The thesis's timing tables [ms] and its machine, for bench.json."""
    from ..experiments.thesis import TABLE_3_5_MS, TABLE_3_7_MS, TABLE_3_7_N, TABLE_4_11_MS
    return {"table_3_5_ms": dict(TABLE_3_5_MS),
            "table_3_7_N": list(TABLE_3_7_N),
            "table_3_7_ms": {f"{c} Nu={nu}": list(v) for (c, nu), v in TABLE_3_7_MS.items()},
            "table_4_11_ms": {k: list(v) for k, v in TABLE_4_11_MS.items()},
            "machine": "2.67 GHz quad-core, MATLAB (thesis; its MPC-RNN used quadprog)"}


# ----------------------------------------------------------------------------------
# The printed report, one function per table
# ----------------------------------------------------------------------------------

def _fmt_ms(v: float | None) -> str:
    if v is None:
        return "-"
    return f"{v:.3g}" if v < 100 else f"{v:.0f}"


def _table(rows: list[list[str]]) -> str:
    """Left-aligned columns, a dashed rule under the header row."""
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _cell(rows: list[dict], ctrl: str, backend: str | None, N: int, Nu: int) -> str:
    r = _row(rows, ctrl, backend, N, Nu)
    return _fmt_ms(r["median_ms"]) if r else "-"


def _machine_line(doc: dict) -> str:
    m = doc["machine"]
    return (f"machine: {m['cpu_model']}, {m['cores']} cores, python {m['python']}, numpy "
            f"{m['numpy']}, BLAS threads {m['blas_threads'] or m['blas_threads_env']}, "
            f"load average {m['loadavg']} at start, {m.get('loadavg_end')} at end"
            + ("; shared with other jobs" if m.get("shared_with_other_jobs") else "")
            + (" (quick)" if doc["settings"]["quick"] else ""))


def _table_3_5(doc: dict) -> list[str]:
    from ..experiments.thesis import TABLE_3_5_MS
    rows = doc["controller"]
    t = [["controller", "ours", "thesis"],
         ["LMPC", _cell(rows, "lmpc", None, 9, 1), f"[{TABLE_3_5_MS['LMPC']:g}]"],
         ["NMPC", _cell(rows, "nmpc", None, 9, 1), f"[{TABLE_3_5_MS['NMPC']:g}]"],
         ["MPC-RNN (rnn)", _cell(rows, "mpc-rnn", "rnn", 9, 1),
          f"[{TABLE_3_5_MS['MPC-RNN']:g}]"],
         ["MPC-RNN (osqp)", _cell(rows, "mpc-rnn", "osqp", 9, 1), "-"]]
    return ["\nTable 3.5 (E3.1, N = 9, Nu = 1): controller time per step [ms], "
            "median; thesis in brackets", _table(t)]


def _table_3_7(doc: dict) -> list[str]:
    from ..experiments.thesis import TABLE_3_7_MS, TABLE_3_7_N
    rows = doc["controller"]
    t = [["Nu", "controller"] + [f"N = {N}" for N in TABLE_3_7_N]]
    for Nu in (1, 3, 5):
        for label, ctrl, backend in (("MPC-RNN", "mpc-rnn", "rnn"), ("NMPC", "nmpc", None)):
            th = TABLE_3_7_MS[(label, Nu)]
            t.append([str(Nu), label] + [f"{_cell(rows, ctrl, backend, N, Nu)} [{v:g}]"
                                         for N, v in zip(TABLE_3_7_N, th)])
    return ["\nTable 3.7 (E3.2): median controller time per step [ms], thesis in "
            "brackets", _table(t)]


def _grid_table(doc: dict) -> list[str]:
    rows = doc["controller"]
    Ns = sorted({r["N"] for r in rows})
    Nus = sorted({r["Nu"] for r in rows})
    t = [["controller", "Nu"] + [f"N = {N}" for N in Ns]]
    for case in dict.fromkeys((r["controller"], r["backend"]) for r in rows):
        for Nu in Nus:
            cells = []
            for N in Ns:
                r = _row(rows, case[0], case[1], N, Nu)
                cells.append(f"{_fmt_ms(r['median_ms'])} [{_fmt_ms(r['p95_ms'])}]" if r
                             else "-")
            if any(c != "-" for c in cells):
                t.append([f"{case[0]} ({case[1]})", str(Nu)] + cells)
    return ["\nWhole grid (E3.2 setting): median [p95] controller time per step [ms]",
            _table(t)]


def _table_4_11(doc: dict) -> list[str]:
    from ..experiments.thesis import TABLE_4_11_MS
    rows, e4 = doc["controller"], doc.get("controller_e4_2", [])
    ft, aft = TABLE_4_11_MS["FT-NMPC"], TABLE_4_11_MS["AFT MPC-RNN"]
    e = doc.get("e4_2") or {}
    t = [["controller", "ours (E4.2 setting)", "ours (grid)", "ours (FMU, E4.2 run)",
          "thesis"],
         ["FT-NMPC", _cell(e4, "nmpc", None, 20, 5), _cell(rows, "nmpc", None, 20, 5), "-",
          f"[{ft[0]:g}-{ft[1]:g}]"],
         ["AFT MPC-RNN (rnn)", _cell(e4, "mpc-rnn", "rnn", 20, 5),
          _cell(rows, "mpc-rnn", "rnn", 20, 5), _fmt_ms(e.get("controller_ms_median")),
          f"[{aft[0]:g}-{aft[1]:g}]"],
         ["AFT MPC-RNN (osqp)", _cell(e4, "mpc-rnn", "osqp", 20, 5),
          _cell(rows, "mpc-rnn", "osqp", 20, 5), "-", "-"],
         ["LMPC", _cell(e4, "lmpc", None, 20, 5), _cell(rows, "lmpc", None, 20, 5), "-",
          "-"]]
    return ["\nTable 4.11 (E4.2, N = 20, Nu = 5): controller time per step [ms], "
            "median; thesis range in brackets", _table(t)]


def _qp_table(doc: dict) -> list[str]:
    q = doc["qp"]
    t = [["stream", "QPs", "constrained", "rnn ms", "rnn cpu", "osqp ms", "daqp ms",
          "rnn_ref ms", "rnn/osqp", "rnn/daqp", "it rnn/osqp/daqp/ref (median)",
          "constrained: rnn ms", "osqp ms", "daqp ms"]]
    qs = doc.get("qp_stress")
    extra = [("stress: du limits", qs)] if qs else []
    for name, s in list(q["streams"].items()) + [("all", q)] + extra:
        c = s["constrained"]
        t.append([name, str(s.get("qps", s.get("n_qps"))), str(s["n_constrained"]),
                  _fmt_ms(s["rnn_ms_median"]), _fmt_ms(s.get("rnn_cpu_ms_median")),
                  _fmt_ms(s["osqp_ms_median"]), _fmt_ms(s.get("daqp_ms_median")),
                  _fmt_ms(s.get("rnn_ref_ms_median")), f"{s['ratio_rnn_osqp']:.2f}",
                  f"{s.get('ratio_rnn_daqp', float('nan')):.2f}",
                  "/".join(f"{s.get(f'{b}_iterations_median', float('nan')):g}"
                           for b in ("rnn", "osqp", "daqp", "rnn_ref")),
                  _fmt_ms(c["rnn_ms_median"]), _fmt_ms(c["osqp_ms_median"]),
                  _fmt_ms(c.get("daqp_ms_median"))])
    out = ["\nQP solvers on the recorded MPC QPs (per solve, median wall [ms], rnn's CPU "
           "beside; rnn = the controller's network, rnn_ref = the reference integrator)",
           _table(t),
           f"(daqp.solve alone, without any wrapper: median "
           f"{_fmt_ms(q.get('daqp_raw_ms_median'))} ms on the thesis streams; rnn over it "
           f"{q.get('ratio_rnn_daqp_raw', float('nan')):.2f})"]
    if qs:
        out.append(f"(stress stream, not in 'all': {qs['setting']}; p95 rnn "
                   f"{_fmt_ms(qs['rnn_ms_p95'])} ms, osqp {_fmt_ms(qs['osqp_ms_p95'])} ms, "
                   f"daqp {_fmt_ms(qs.get('daqp_ms_p95'))} ms (daqp.solve alone: median "
                   f"{_fmt_ms(qs.get('daqp_raw_ms_median'))} ms), rnn_ref "
                   f"{_fmt_ms(qs.get('rnn_ref_ms_p95'))} ms; rnn/osqp p95 "
                   f"{qs.get('ratio_rnn_osqp_p95', float('nan')):.2f}; max iterations rnn "
                   f"{qs['rnn_iterations_max']:g}, rnn_ref "
                   f"{qs.get('rnn_ref_iterations_max', float('nan')):g}; polished "
                   f"{qs.get('rnn_polished')}, shortcut {qs.get('rnn_shortcut')})")
    return out


def _kernel_lines(doc: dict) -> list[str]:
    """The fast path against the reference (kernel block) and its growth with N, Nu."""
    k = doc.get("kernel")
    if not k:
        return []
    out = [f"\nCompiled fast path ({k['setting']}): reference {_fmt_ms(k['reference_ms_median'])}"
           f" ms wall / {_fmt_ms(k['reference_cpu_ms_median'])} ms CPU, fast "
           f"{_fmt_ms(k['fast_ms_median'])} ms / {_fmt_ms(k['fast_cpu_ms_median'])} ms; "
           f"ratio {k['ratio_fast_reference']:.3f} (CPU {k['cpu_ratio_fast_reference']:.3f}); "
           f"max |du fast - oracle| {k['max_abs_diff']:.2g}, vs the default-tol reference "
           f"{k['max_abs_diff_du_vs_default_tol_reference']:.2g}; max |dG| "
           f"{k['max_abs_diff_G']:.2g}, |dH| {k['max_abs_diff_H']:.2g}, |df| "
           f"{k['max_abs_diff_f']:.2g}"]
    rows = k.get("growth") or []
    if rows:
        Ns = sorted({r["N"] for r in rows})
        t = [["Nu"] + [f"N = {N}" for N in Ns]]
        for Nu in sorted({r["Nu"] for r in rows}):
            cells = []
            for N in Ns:
                r = next((r for r in rows if r["N"] == N and r["Nu"] == Nu), None)
                cells.append("-" if r is None else f"{_fmt_ms(r['fast_ms_median'])} "
                             f"[{_fmt_ms(r['reference_ms_median'])}]")
            t.append([str(Nu)] + cells)
        out += ["Fast MPC-RNN step over N x Nu, median wall [ms] (reference in brackets)",
                _table(t)]
    return out


def _observer_table(doc: dict) -> list[str]:
    return ["\nObservers (E4.2 stream replayed): step time, median [ms]",
            _table([["observer", "median ms", "p95 ms"]] +
                   [[r["observer"], _fmt_ms(r["median_ms"]), _fmt_ms(r["p95_ms"])]
                    for r in doc["observer"]])]


def _fmu_and_e4_2_lines(doc: dict) -> list[str]:
    """The FMU call overhead and the E4.2 run's time split (plant and FMI calls
    estimated from the in-process plant step and the per-call overhead)."""
    f = doc["fmu_overhead"]
    e = doc.get("e4_2") or {}
    plant_s = e["plant_step_ms_in_process"] * e["steps"] / 1e3
    fmi_s = e["fmi_calls_per_step"] * doc["fmu_overhead_us_per_call"] * e["steps"] / 1e6
    return [f"\nFMU call overhead (ActuatorFaults via fmpy): "
            f"{doc['fmu_overhead_us_per_call']:.1f} us per call (setReal "
            f"{f['set_real_us']:.1f}, doStep {f['do_step_us']:.1f}, getReal "
            f"{f['get_real_us']:.1f} us)",
            f"E4.2 through the master ({doc['e4_2_steps']} steps, 4 FMUs, fast kernel): "
            f"{doc['e4_2_wall_s']:.2f} s wall, {e.get('cpu_s', float('nan')):.2f} s CPU; "
            f"reference kernel {(e.get('reference') or {}).get('wall_s', float('nan')):.2f}"
            f" s wall, ratio {e.get('wall_ratio_fast_reference', float('nan')):.2f} (setup {e['setup_s']:.2f} s; controller "
            f"{e['controller_s_total']:.2f} s, observer {e['observer_s_total']:.2f} s, "
            f"plant + faults + master {e['plant_faults_master_s_total']:.2f} s, of "
            f"which plant ~{plant_s:.2f} s and {e['fmi_calls_per_step']} FMI calls per "
            f"step ~{fmi_s:.2f} s)"]


def _standalone_lines(doc: dict) -> list[str]:
    sa = doc.get("standalone")
    if not sa:
        return []
    counts = {r["unit"]: r["instructions_per_step"] for r in sa.get("instructions_per_step", [])}
    t = [["unit", "C us (wall / CPU)", "Python us", "Python / C", "instructions / step"]]
    for r in sa["step_us"]:
        n = counts.get(r["unit"])
        t.append([r["unit"], f"{r['standalone_wall_us']:.1f} / {r['standalone_cpu_us']:.1f}",
                  f"{r['python_wall_us']:.1f}", f"{r['ratio_wall']:.1f}",
                  "-" if n is None else f"{n:,.0f}"])
    out = ["\nStandalone C FMUs: one doStep, median", _table(t)]
    c = sa.get("controller_e4_2")
    if c:
        out.append(f"MPCRNN on the E4.2 stream: {c['standalone_wall_us']:.1f} us "
                   f"(CPU {c['standalone_cpu_us']:.1f} us) against {c['python_wall_us']:.1f} "
                   f"us for the Python FMU")
    if sa.get("e4_2_wall_ratio") is not None:
        e = sa["e4_2"]
        out.append(f"E4.2 through the master: {e['standalone']['wall_s']:.2f} s standalone "
                   f"against {e['python']['wall_s']:.2f} s Python (wall ratio "
                   f"{sa['e4_2_wall_ratio']:.3f}, CPU ratio {sa['e4_2_cpu_ratio']:.3f})")
    if sa.get("instructions_note"):
        out.append(f"instructions: {sa['instructions_note']}")
    return out


def _targets_table(doc: dict) -> list[str]:
    t = [["target", "limit", "ours", "met"]]
    for tg in doc["targets"]:
        v = tg["value"]
        t.append([tg["name"], tg["target"], "-" if v is None else f"{v:.3g}",
                  {True: "yes", False: "NO", None: "n/a"}[tg["met"]]
                  + (f" ({tg['note']})" if tg["note"] else "")])
    return ["\nTargets (reported, not asserted)", _table(t)]


def _peers_lines(doc: dict) -> list[str]:
    """The peers side by side: CPU median [p95] per controller and (N, Nu), wall medians
    below, the checks and the ratios."""
    p = doc.get("peers")
    if not p:
        return []
    if p.get("skipped"):
        return [f"\nPeers: skipped, {p['skipped']}"]
    rows = p["rows"]
    cases = [tuple(c) for c in p.get("cases") or
             dict.fromkeys((r["N"], r["Nu"]) for r in rows)]
    names = list(dict.fromkeys(r["controller"] for r in rows))

    def cell(name, N, Nu, key):
        r = next((r for r in rows if r["controller"] == name and r["N"] == N
                  and r["Nu"] == Nu), None)
        if r is None or r[f"{key}_median"] is None:
            return "-"
        return f"{_fmt_ms(r[f'{key}_median'])} [{_fmt_ms(r[f'{key}_p95'])}]"
    out = [f"\nPeers (E3.1, interleaved closed loop of {p.get('steps')} samples, plant F): "
           "per step, median [p95] [ms]"]
    for key, label in (("cpu_ms", "CPU"), ("wall_ms", "wall")):
        t = [[f"controller ({label})"] + [f"N={N} Nu={Nu}" for N, Nu in cases]]
        for name in names:
            t.append([name] + [cell(name, N, Nu, key) for N, Nu in cases])
        out.append(_table(t))
    for r in rows:
        if r["status"] != "ok" and (r["N"], r["Nu"]) == cases[0]:
            out.append(f"({r['controller']}: {r['status']})")
    c = p.get("checks") or {}
    pr = c.get("prediction") or {}
    opt = [o["rel_diff"] for o in c.get("optimum", []) if o.get("rel_diff") is not None]
    qps = c.get("qp", [])

    def mx(key):
        v = [q[key] for q in qps if q.get(key) is not None]
        return f"{max(v):.2g}" if v else "-"
    out.append(f"checks {'ok' if c.get('ok') else 'FAILED'}: prediction "
               f"{pr.get('max_rel_diff', float('nan')):.2g}; optimum do-mpc vs NMPC "
               f"{max(opt) if opt else float('nan'):.2g} (NMPC "
               f"{', '.join(sorted({o['nmpc_solver'] for o in c.get('optimum', [])}))}); "
               f"CasADi QP H {mx('H_max_rel_diff')}, f {mx('f_max_rel_diff')}, du vs DAQP "
               f"{mx('du_max_rel_diff_daqp')}, vs our network {mx('du_max_rel_diff_rnn')}")
    if p.get("failed"):
        out.append(f"PEERS FAILED: {p['failed']}")

    def fmt(v, spec=".3g"):
        return "-" if v is None else format(v, spec)
    out.append(f"SQP NMPC / do-mpc CPU {fmt(p.get('ratio_nmpc_dompc'))} (LM "
               f"{fmt(p.get('ratio_nmpc_lm_dompc'))}); MPC-RNN / CasADi qrqp "
               f"{fmt(p.get('ratio_mpcrnn_casadi_qp'))}; SQP NMPC vs do-mpc positions "
               f"{fmt(p.get('trajectory_diff_m'), '.2g')} m (LM "
               f"{fmt(p.get('trajectory_diff_m_lm'), '.2g')} m); max input violation "
               f"{fmt(p.get('max_input_violation'), '.2g')}")
    return out


def format_tables(doc: dict) -> str:
    """The printed report: the thesis's Tables 3.5, 3.7, 4.11 beside ours, QP, observers,
    FMU overhead, E4.2 wall, the peers, targets (the sections of the families that ran:
    each with the bench.json key it needs, None: always)."""
    from .scale import scale_lines
    sections = ((_table_3_5, "controller"), (_table_3_7, "controller"),
                (_grid_table, "controller"), (_table_4_11, "controller"),
                (_qp_table, "qp"), (_kernel_lines, "kernel"), (_observer_table, "observer"),
                (_fmu_and_e4_2_lines, "e4_2"), (_standalone_lines, "standalone"),
                (scale_lines, "scale"), (_peers_lines, "peers"), (_targets_table, None))
    out = [_machine_line(doc)]
    for section, key in sections:
        if key is None or (key in doc and (section is not _fmu_and_e4_2_lines
                                           or "fmu_overhead" in doc)):
            out += section(doc)
    return "\n".join(out)
