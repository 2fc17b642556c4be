"""Figures (PNG) and ``report.md`` of a results folder.

One set of figures per (fault case, drift level), with the variants overlaid, drawn from
each variant's first run: x–y path with the reference, states against the reference,
inputs, estimation errors, gamma_hat against the true gamma, controller time and QP
iterations per step.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .experiment import RunSpec
from .metrics import estimation_errors
from .scenario import Scenario

FIGURES = ("path", "states", "inputs", "estimation", "gamma", "timing")


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def figure_name(case: str, drift: float, kind: str) -> str:
    tag = f"{case}" + ("" if drift == 0 else f"_drift{drift:g}")
    return f"fig_{tag}_{kind}.png".replace(" ", "_")


def _first_runs(scn: Scenario, specs: list[RunSpec], out: Path) -> dict:
    from .runner import read_csv, variant_dir
    groups: dict[tuple, list] = {}
    seen = set()
    for s in specs:
        if s.group in seen:
            continue
        seen.add(s.group)
        path = out / variant_dir(s.group) / f"run{s.seed}.csv"
        groups.setdefault((s.case, s.drift), []).append((s.variant.name, read_csv(path)))
    return groups


def write_figures(scn: Scenario, specs: list[RunSpec], out: Path) -> list[Path]:
    """Draw every figure; returns the PNG paths."""
    plt = _plt()
    written = []
    for (case, drift), runs in _first_runs(scn, specs, out).items():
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
                ax.plot(t, c[f"observer.gamma_hat[{i}]"], label=name)
            ax.set_ylabel(f"gamma_{i}"); ax.grid(True); ax.set_ylim(-0.05, 1.25)
        axes[0].legend(fontsize=7); axes[0].set_title(title + ": effectiveness estimate")
        axes[-1].set_xlabel("t [s]")
        written.append(_save(fig, out / figure_name(case, drift, "gamma"), plt))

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
    from .runner import table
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


def _g(v, digits=3) -> str:
    if v is None:
        return "–"
    return f"{v:.{digits}g}"


def _th(thesis: dict | None, key: str, sub: str | None = None):
    if not thesis or key not in thesis:
        return None
    v = thesis[key]
    if sub is None:
        return v if not isinstance(v, dict) else None
    return v.get(sub) if isinstance(v, dict) else None


def results_markdown(doc: dict) -> str:
    """Markdown tables of a metrics.json document, the thesis's value beside ours
    ("ours / thesis"), for docs/results.md."""
    rows = ["| variant | MSE_est x / y / psi | MSE x / y / psi (tracking) | SSE x / y / psi "
            "| final-10% mean abs e x / y / psi | control cost (total) | abs gamma error 1 / 2 / 3 "
            "| controller ms median / p95 | fallbacks |",
            "|---|---|---|---|---|---|---|---|---|"]
    for name, e in doc["variants"].items():
        th = e.get("thesis") or {}

        def triple(key, thesis_key=None):
            ours = " / ".join(_g(e[key][a]) for a in ("x", "y", "psi"))
            tk = thesis_key or key
            if isinstance(th.get(tk), dict):
                ours += " (thesis " + " / ".join(_g(th[tk].get(a)) for a in ("x", "y", "psi")) + ")"
            return ours
        ge = e["gamma_error"]
        gtxt = "–" if ge is None else " / ".join(_g(ge[k]) for k in ("1", "2", "3"))
        if isinstance(th.get("gamma_error"), dict):
            gtxt += " (thesis " + " / ".join(_g(th["gamma_error"].get(k)) for k in ("1", "2", "3")) + ")"
        cc = _g(e["control_cost"]["total"], 4)
        if th.get("control_cost_total") is not None:
            cc += f" (thesis {_g(th['control_cost_total'], 4)})"
        ms = f"{_g(e['controller_ms']['median'])} / {_g(e['controller_ms']['p95'])}"
        if th.get("controller_ms") is not None:
            ms += f" (thesis {_g(th['controller_ms'])})"
        label = name.replace("|", "\\|")
        rows.append(f"| {label} | {triple('mse_est', 'mse')} | {triple('mse')} | {triple('sse')} "
                    f"| {triple('sse_final10')} | {cc} | {gtxt} | {ms} | {e['fallbacks']} |")
    return "\n".join(rows) + "\n"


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
