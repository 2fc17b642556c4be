"""Figures (PNG) and ``report.md`` of a results folder.

One set of figures per (fault case, drift level), with the variants overlaid, drawn from
each variant's first run: x–y path with the reference, states against the reference,
inputs, estimation errors, gamma_hat against the true gamma (with the filter's 2-sigma
band), |gamma_hat - gamma| beside the filter's sigma and the Cramér–Rao bound from the
run's own trajectory (a dual EKF's runs), controller time and QP iterations per step.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Mapping

import numpy as np

from .experiment import RunSpec
from .results import read_series
from .statistics import half_width
from .metrics import estimation_errors
from .scenario import Scenario

FIGURES = ("path", "states", "inputs", "estimation", "gamma", "gamma_error", "timing")


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def figure_name(case: str, drift: float, kind: str) -> str:
    tag = f"{case}" + ("" if drift == 0 else f"_drift{drift:g}")
    return f"fig_{tag}_{kind}.png".replace(" ", "_")


def _first_runs(scn: Scenario, specs: list[RunSpec], out: Path) -> tuple[dict, dict]:
    """(case, drift) -> [(label, columns)] of each variant's first run, and label ->
    its RunSpec."""
    groups: dict[tuple, list] = {}
    spec_of: dict[str, RunSpec] = {}
    seen = set()
    for s in specs:
        if s.group in seen:
            continue
        seen.add(s.group)
        label = s.variant.name
        if s.point:
            from .sweep import point_label
            label += point_label(s.point)
        groups.setdefault((s.case, s.drift), []).append((label, read_series(out, s.group,
                                                                            s.seed)))
        spec_of[label] = s
    return groups, spec_of


def _bound_path(scn: Scenario, spec: RunSpec, c: Mapping[str, np.ndarray]) -> np.ndarray:
    """The Cramér–Rao bound on gamma (K, 3) of a dual-EKF run from its onset to every
    sample, with the run's observer model and settings (inf before onset)."""
    from ..model.vehicle import load_vehicle
    from ..observers.crlb import gamma_crlb_path
    from ..observers.settings import DualEKFSettings
    from .experiment import observer_settings
    st = DualEKFSettings.from_dict(observer_settings(scn, spec.variant))
    x = np.column_stack([c[f"plant.eta.{a}"] for a in ("x", "y", "psi")]
                        + [c[f"plant.nu.{n}"] for n in ("u", "v", "r")])
    u = np.column_stack([c[f"controller.tau_cmd.{n}"] for n in ("X", "Y", "N")])
    g = np.column_stack([c[f"faults.gamma_true[{i}]"] for i in (1, 2, 3)])
    k0 = int(np.argmax(np.asarray(c["t"]) >= scn.onset - 1e-9))
    return gamma_crlb_path(load_vehicle(scn.model), x, u, scn.Ts, st.R, st.Q, k0, gamma=g,
                           P0=st.P0)


def write_figures(scn: Scenario, specs: list[RunSpec], out: Path) -> list[Path]:
    """Draw every figure; returns the PNG paths."""
    plt = _plt()
    written = []
    groups, spec_of = _first_runs(scn, specs, out)
    for (case, drift), runs in groups.items():
        title = f"{scn.name} {case}" + ("" if drift == 0 else f", drift {drift:g} N/sqrt(s)")
        t = runs[0][1]["t"]

        fig, ax = plt.subplots(figsize=(6, 5))
        ax.plot(runs[0][1]["ref.x"], runs[0][1]["ref.y"], "k--", label="reference")
        for name, c in runs:
            ax.plot(c["plant.eta.x"], c["plant.eta.y"], label=name)
        ax.set_xlabel("x [m]"); ax.set_ylabel("y [m]"); ax.set_title(title + ": path")
        ax.axis("equal"); ax.legend(fontsize=7); ax.grid(True)
        written.append(_save(fig, out / figure_name(case, drift, "path"), plt))

        fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
        for ax, a, unit in zip(axes, ("x", "y", "psi"), ("m", "m", "rad")):
            ax.plot(t, runs[0][1][f"ref.{a}"], "k--", label="reference")
            for name, c in runs:
                ax.plot(t, c[f"plant.eta.{a}"], label=name)
            ax.set_ylabel(f"{a} [{unit}]"); ax.grid(True)
        axes[0].legend(fontsize=7); axes[0].set_title(title + ": states")
        axes[-1].set_xlabel("t [s]")
        written.append(_save(fig, out / figure_name(case, drift, "states"), plt))

        fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
        for ax, n, unit in zip(axes, ("X", "Y", "N"), ("N", "N", "N·m")):
            for name, c in runs:
                ax.step(t, c[f"controller.tau_cmd.{n}"], where="post", label=name)
            ax.set_ylabel(f"{n} [{unit}]"); ax.grid(True)
        axes[0].legend(fontsize=7); axes[0].set_title(title + ": commanded inputs")
        axes[-1].set_xlabel("t [s]")
        written.append(_save(fig, out / figure_name(case, drift, "inputs"), plt))

        fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
        for name, c in runs:
            err = estimation_errors(c)
            for ax, a in zip(axes, ("x", "y", "psi")):
                ax.plot(t, err[a], label=name, lw=0.8)
        for ax, a in zip(axes, ("x [m]", "y [m]", "psi [rad]")):
            ax.set_ylabel(f"x_hat - x: {a}"); ax.grid(True)
        axes[0].legend(fontsize=7); axes[0].set_title(title + ": estimation errors")
        axes[-1].set_xlabel("t [s]")
        written.append(_save(fig, out / figure_name(case, drift, "estimation"), plt))

        fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
        for i, ax in enumerate(axes, start=1):
            ax.plot(t, runs[0][1][f"faults.gamma_true[{i}]"], "k--", label="true gamma")
            for name, c in runs:
                g_hat = c[f"observer.gamma_hat[{i}]"]
                line, = ax.plot(t, g_hat, label=name)
                if f"observer.Pw_diag[{i}]" in c:          # the filter's 2-sigma band
                    sd2 = 2.0 * np.sqrt(np.maximum(c[f"observer.Pw_diag[{i}]"], 0.0))
                    ax.fill_between(t, g_hat - sd2, g_hat + sd2, color=line.get_color(),
                                    alpha=0.2, lw=0)
            ax.set_ylabel(f"gamma_{i}"); ax.grid(True); ax.set_ylim(-0.05, 1.25)
        axes[0].legend(fontsize=7); axes[0].set_title(title + ": effectiveness estimate "
                                                  "(band: 2 sqrt(Pw_diag))")
        axes[-1].set_xlabel("t [s]")
        written.append(_save(fig, out / figure_name(case, drift, "gamma"), plt))

        dual = [(n, c) for n, c in runs if "observer.Pw_diag[1]" in c and "plant.nu.u" in c]
        if dual:
            fig, axes = plt.subplots(3, 1, figsize=(8, 7), sharex=True)
            for name, c in dual:
                bound = _bound_path(scn, spec_of[name], c)
                for i, ax in enumerate(axes, start=1):
                    err = np.abs(c[f"observer.gamma_hat[{i}]"] - c[f"faults.gamma_true[{i}]"])
                    line, = ax.semilogy(t, np.maximum(err, 1e-5), lw=0.8, label=name)
                    ax.semilogy(t, np.sqrt(np.maximum(c[f"observer.Pw_diag[{i}]"], 1e-10)),
                                "--", color=line.get_color(), lw=0.8)
                    ax.semilogy(t, bound[:, i - 1], ":", color=line.get_color(), lw=1.2)
            for i, ax in enumerate(axes, start=1):
                ax.set_ylabel(f"gamma_{i} error"); ax.grid(True, which="both", alpha=0.4)
                ax.set_ylim(1e-4, 1.0)
            axes[0].legend(fontsize=7)
            axes[0].set_title(title + ": |gamma_hat - gamma| (solid), filter sigma (dashed), "
                              "Cramér–Rao bound since onset (dotted)", fontsize=8)
            axes[-1].set_xlabel("t [s]")
            written.append(_save(fig, out / figure_name(case, drift, "gamma_error"), plt))

        fig, axes = plt.subplots(2, 1, figsize=(8, 6), sharex=True)
        for name, c in runs:
            axes[0].semilogy(t, np.maximum(c["controller.solve_time"] * 1e3, 1e-3), label=name)
            if "controller.qp_iterations" in c:
                axes[1].plot(t, c["controller.qp_iterations"], label=name)
        axes[0].set_ylabel("controller time [ms]"); axes[1].set_ylabel("QP / LM iterations")
        for ax in axes:
            ax.grid(True)
        axes[0].legend(fontsize=7); axes[0].set_title(title + ": controller effort per step")
        axes[-1].set_xlabel("t [s]")
        written.append(_save(fig, out / figure_name(case, drift, "timing"), plt))
    return written


def _save(fig, path: Path, plt) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(scn: Scenario, doc: dict, out: Path) -> Path:
    """``report.md``: the table, the per-variant metrics and every figure."""
    lines = [f"# {scn.name}: results", "", scn.description, "",
             f"{doc['runs']} run(s) per variant, {doc['steps']} steps of {doc['Ts']} s, "
             f"mode `{doc['mode']}`, algorithm `{doc['algorithm']}`, "
             f"machine: {doc['machine']['platform']} ({doc['machine']['cpus']} CPUs).", "",
             "Values in brackets are the thesis's (SPEC §9); its \"MSE\" corresponds to our "
             "estimation-error MSE (SPEC §8). Times are measured inside the components.", "",
             "```", table(doc), "```", ""]
    groups = {}
    for name, e in doc["variants"].items():
        groups.setdefault((e["case"], e["drift"]), []).append(name)
    for (case, drift), names in groups.items():
        lines += [f"## {case}" + ("" if drift == 0 else f", drift {drift:g} N/sqrt(s)"), ""]
        for name in names:
            e = doc["variants"][name]
            ge = e["gamma_error"]
            lines.append(f"- **{name}**: tracking MSE x/y/psi "
                         f"{e['mse']['x']:.3g} / {e['mse']['y']:.3g} / {e['mse']['psi']:.3g}; "
                         f"final-10% |e| {e['sse_final10']['x']:.3g} / "
                         f"{e['sse_final10']['y']:.3g} / {e['sse_final10']['psi']:.3g}; "
                         f"control cost {e['control_cost']['total']:.4g}; "
                         + (f"|gamma error| {', '.join(f'{v:.3g}' for v in ge.values())}; "
                            if ge else "")
                         + f"controller {e['controller_ms']['median']:.3g} ms median "
                         f"({e['controller_ms']['p95']:.3g} p95); fallbacks {e['fallbacks']}")
        lines.append("")
        for kind in FIGURES:
            fig = figure_name(case, drift, kind)
            if (out / fig).exists():
                lines.append(f"![{kind}]({fig})")
        lines.append("")
    path = out / "report.md"
    path.write_text("\n".join(lines))
    return path


def _fmt(v) -> str:
    if v is None:
        return "-"
    if isinstance(v, float) and (v == 0 or 1e-3 <= abs(v) < 1e4):
        return f"{v:.4g}"
    return f"{v:.2e}" if isinstance(v, float) else str(v)


def _thesis(entry: dict, key: str, sub: str | None = None):
    th = entry.get("thesis") or {}
    v = th.get(key)
    if isinstance(v, Mapping) and sub is not None:
        return v.get(sub)
    return None if isinstance(v, Mapping) else v


def _ci(entry: dict, *path: str):
    """The 95 % confidence half-width of the mean of a metric (None: one run, or a
    document without ``stats``)."""
    node = entry.get("stats")
    for key in path:
        if not isinstance(node, Mapping):
            return None
        node = node.get(key)
    return half_width(node) if isinstance(node, Mapping) else None


def table(doc: dict) -> str:
    """The compact end-of-run table: ours (mean ± the 95 % confidence half-width of the
    mean over the runs), with the thesis's value in brackets."""
    head = ["variant", "MSE x", "MSE y", "MSE psi", "MSE_est x", "SSE x", "SSE y",
            "SSE psi", "ctrl cost", "max|gamma err|", "ctrl ms (med)", "obs ms"]
    rows = [head]
    for name, e in doc["variants"].items():
        def pair(value, thesis, *path):
            # mean ± the 95 % confidence half-width of the mean (metrics.json stats)
            hw = _ci(e, *path) if path else None
            return (_fmt(value) + (f" ± {_fmt(hw)}" if hw is not None else "")
                    + (f" [{_fmt(thesis)}]" if thesis is not None else ""))
        ge = e["gamma_error"]
        ge_max = max(ge.values()) if ge else None
        th_ge = _thesis(e, "gamma_error", None)
        th_ge_tab = (e.get("thesis") or {}).get("gamma_error")
        if isinstance(th_ge_tab, Mapping):
            th_ge = max(th_ge_tab.values())
        rows.append([
            name,
            pair(e["mse"]["x"], _thesis(e, "mse", "x"), "mse", "x"),
            pair(e["mse"]["y"], _thesis(e, "mse", "y"), "mse", "y"),
            pair(e["mse"]["psi"], _thesis(e, "mse", "psi"), "mse", "psi"),
            # the thesis's "MSE" matches the estimation error's magnitude (SPEC §8)
            pair(e["mse_est"]["x"], _thesis(e, "mse_est", "x") or _thesis(e, "mse", "x"),
                 "mse_est", "x"),
            pair(e["sse"]["x"], _thesis(e, "sse", "x"), "sse", "x"),
            pair(e["sse"]["y"], _thesis(e, "sse", "y"), "sse", "y"),
            pair(e["sse"]["psi"], _thesis(e, "sse", "psi"), "sse", "psi"),
            pair(e["control_cost"]["total"], _thesis(e, "control_cost_total"),
                 "control_cost", "total"),
            pair(ge_max, th_ge, *(("gamma_error", max(ge, key=ge.get)) if ge else ())),
            pair(e["controller_ms"]["median"], _thesis(e, "controller_ms")),
            _fmt(e["observer_ms"]["median"]),
        ])
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def sweep_table(doc: dict) -> str | None:
    """Table 3.7 layout (rows: controller and Nu, columns: N): our median controller
    time per step [ms] with the thesis's in brackets; None if the scenario has no sweep."""
    from .thesis import TABLE_3_7_MS
    cells: dict[tuple[str, int], dict[int, float]] = {}
    for name, e in doc["variants"].items():
        m = re.match(r".*\| N=(\d+) Nu=(\d+) (.*)$", name)
        if not m:
            return None
        N, Nu, method = int(m.group(1)), int(m.group(2)), m.group(3)
        ctrl = "NMPC" if "NMPC" in method else "MPC-RNN"
        cells.setdefault((ctrl, Nu), {})[N] = e["controller_ms"]["median"]
    Ns = sorted({N for row in cells.values() for N in row})
    head = ["Nu", "controller"] + [f"N = {N}" for N in Ns]
    rows = [head]
    for (ctrl, Nu) in sorted(cells, key=lambda k: (k[1], k[0] != "MPC-RNN")):
        thesis = TABLE_3_7_MS.get((ctrl, Nu))
        row = [str(Nu), ctrl]
        for N in Ns:
            ours = cells[(ctrl, Nu)].get(N)
            th = thesis[N - 8] if thesis and 8 <= N <= 11 else None
            row.append(("-" if ours is None else f"{ours:.3g}")
                       + ("" if th is None else f" [{th:g}]"))
        rows.append(row)
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "median controller time per step [ms], thesis (Table 3.7) in brackets\n" + \
        "\n".join(lines)


def network_trajectory(qp, lam: float = 100.0, points: int = 60) -> dict:
    """The projection network's output x(t) over neural time from z(0) = 0 (SPEC §5),
    integrated by plain forward Euler with the stable constant step (the literal network,
    ``adaptive_step = False``): x after k iterations for a geometric grid of k up to
    convergence. Returns {"t": neural time [s], "x": (K, n), "converged_t", "x_osqp"}.
    """
    from ..qp import solve
    ref = solve(qp, backend="osqp")
    final = solve(qp, backend="rnn", lam=lam, adaptive_step=False, max_iter=200_000)
    n_conv = max(1, final.iterations)
    ks = np.unique(np.geomspace(1, n_conv, points).astype(int))
    # z(0) = 0 gives x(0) = -H^-1 f, the unconstrained optimum (SPEC §5 output map)
    xs, ts = [np.linalg.solve(qp.H, -qp.f)], [0.0]
    for k in ks:
        r = solve(qp, backend="rnn", lam=lam, adaptive_step=False, max_iter=int(k))
        xs.append(np.asarray(r.x))
        ts.append(r.neural_time)
    return {"t": np.array(ts), "x": np.array(xs), "converged_t": final.neural_time,
            "iterations": final.iterations, "x_osqp": np.asarray(ref.x),
            "x_rnn": np.asarray(final.x)}


def network_convergence_figure(qp, path: Path, Ts: float, lam: float = 100.0,
                               title: str = "") -> dict:
    """The thesis's Figure 3.2: the network's outputs (the first input increments)
    converging in neural time, against OSQP's solution, with the sample time marked."""
    plt = _plt()
    tr = network_trajectory(qp, lam)
    fig, ax = plt.subplots(figsize=(7, 4.5))
    t_ms = tr["t"] * 1e3
    for j, label in enumerate(("dX", "dY", "dN")[:min(3, qp.n)]):
        line, = ax.plot(t_ms, tr["x"][:, j], marker=".", ms=4, label=f"network {label}")
        ax.axhline(tr["x_osqp"][j], color=line.get_color(), ls="--", lw=0.8)
    ax.axvline(tr["converged_t"] * 1e3, color="k", ls=":", lw=1,
               label=f"converged ({tr['iterations']} Euler steps): "
                     f"{tr['converged_t'] * 1e3:.3g} ms neural time")
    ax.set_xlabel(f"neural time [ms] (lambda = {lam:g}); sample time Ts = {Ts * 1e3:g} ms; "
                  "dashed: OSQP")
    ax.set_ylabel("input increment du(k|k) [N, N, N·m]")
    ax.set_title(title or "projection network convergence within one sample")
    ax.grid(True)
    ax.legend(fontsize=7)
    _save(fig, path, plt)
    return tr
