"""The benchmark's figures: ``growth.png`` (median controller step time vs the
prediction horizon N, one line per Nu, one panel per controller/backend, the thesis's
Table 3.7 dotted) and ``qp_times.png`` (per-solve time histograms of both QP backends,
one panel per replayed stream). ``rnn_convergence.png`` (the thesis's Figure 3.2) is
drawn by :func:`auvftc.experiments.report.network_convergence_figure`."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Mapping

import numpy as np

from .common import median, to_ms

__all__ = ["write_figures"]


def _plt():
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    return plt


def _growth_figure(plt, doc: dict, path: Path) -> None:
    """Median controller time [ms, log scale] vs N, one line per Nu, per controller;
    the thesis's Table 3.7 beside MPC-RNN (rnn) and NMPC (lm)."""
    from ..experiments.thesis import TABLE_3_7_MS, TABLE_3_7_N
    cases = list(dict.fromkeys((r["controller"], r["backend"]) for r in doc["controller"]))
    nus = sorted({r["Nu"] for r in doc["controller"]} | {1, 3, 5})

    def color(Nu: int) -> str:
        return f"C{nus.index(Nu) % 10}"

    ncol = 2
    nrow = max(1, math.ceil(len(cases) / ncol))
    fig, axes = plt.subplots(nrow, ncol, figsize=(11, 4 * nrow), squeeze=False)
    for ax, case in zip(axes.ravel(), cases):
        sel = [r for r in doc["controller"] if (r["controller"], r["backend"]) == case]
        for Nu in sorted({r["Nu"] for r in sel}):
            pts = sorted((r["N"], r["median_ms"]) for r in sel if r["Nu"] == Nu)
            ax.plot([p[0] for p in pts], [p[1] for p in pts], "o-", color=color(Nu),
                    label=f"Nu = {Nu}")
        thesis_key = {"mpc-rnn": "MPC-RNN", "nmpc": "NMPC"}.get(case[0])
        if thesis_key and case[1] in ("rnn", "lm"):
            for Nu in (1, 3, 5):
                ax.plot(TABLE_3_7_N, TABLE_3_7_MS[(thesis_key, Nu)], "x:", color=color(Nu),
                        alpha=0.7, label=f"thesis Table 3.7, Nu = {Nu}")
        ax.set_yscale("log")
        ax.set_xlabel("prediction horizon N")
        ax.set_ylabel("median step time [ms]")
        ax.set_title(f"{case[0]} ({case[1]})")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    for ax in axes.ravel()[len(cases):]:
        ax.set_visible(False)
    fig.suptitle("Controller step time vs horizon (E3.2 setting, true-state feedback)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _qp_times_figure(plt, reps: Mapping[str, dict], path: Path) -> None:
    """Histograms of the per-solve time [ms, log bins] of rnn and osqp per stream."""
    from matplotlib.ticker import NullFormatter
    fig, axes = plt.subplots(1, max(1, len(reps)), figsize=(5.5 * max(1, len(reps)), 4),
                             squeeze=False)
    for ax, (name, r) in zip(axes.ravel(), reps.items()):
        bs = [b for b in ("rnn", "osqp", "daqp") if b in r["times"]]
        allt = np.concatenate([to_ms(r["times"][b]) for b in bs])
        lo, hi = max(1e-3, float(allt.min())), max(2e-3, float(allt.max()))
        bins = np.logspace(np.log10(lo), np.log10(hi), 40)
        for b in bs:
            ax.hist(to_ms(r["times"][b]), bins=bins, alpha=0.6,
                    label=f"{b} (median {median(to_ms(r['times'][b])):.3f} ms)")
        ax.set_xscale("log")
        ax.xaxis.set_minor_formatter(NullFormatter())
        ax.set_xlabel("solve time [ms]")
        ax.set_ylabel("QPs")
        ax.set_title(f"{name} QP stream")
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def write_figures(doc: dict, reps: Mapping[str, dict], out: Path) -> list[Path]:
    """growth.png (median controller time vs N, one line per Nu, per controller) and
    qp_times.png (per-solve time distributions of both backends); returns their paths.
    ``reps``: stream name -> :func:`auvftc.bench.qp.replay_stream` result."""
    plt = _plt()
    paths = [out / "growth.png", out / "qp_times.png"]
    _growth_figure(plt, doc, paths[0])
    _qp_times_figure(plt, reps, paths[1])
    return paths
