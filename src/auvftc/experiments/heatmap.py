"""Sweep figures (docs/scale.md, "Sweeps"): the final gamma error and the final-10 %
tracking error over the swept values, averaged over the seeds
(``fig_sweep_<variant>.png``).

The axes are what varies among the runs of one method: each swept key with two or more
values, then the drift level, then the fault case. With two axes: heat maps (first
axis across, second up); with one: the two metrics against it; otherwise none. The gamma
error is that of the swept channel when an axis is a fault case's channel
(``faults.cases.NAME[i]``), else the largest of the three; the tracking error is
hypot(mean |e_x|, mean |e_y|) over the final 10 % of the samples (``sse_final10``).
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np

from .results import variant_dir

_CHANNEL = re.compile(r"^faults\.cases\.[^.]+\[(\d)\]$")


def _axes(scn, rows: list[dict]) -> list[str]:
    keys = list(getattr(getattr(scn, "sweep", None), "keys", ()) or ())
    out = [k for k in keys if k != "drift" and len({r.get(k) for r in rows}) > 1]
    if len({r["drift"] for r in rows}) > 1:
        out.append("drift")
    if len({r["case"] for r in rows}) > 1:
        out.append("case")
    return out


def _gamma(row: dict, channel: int | None) -> float | None:
    if channel is not None:
        return row.get(f"gamma_error.{channel}")
    vals = [row.get(f"gamma_error.{i}") for i in (1, 2, 3)]
    vals = [v for v in vals if v is not None]
    return max(vals) if vals else None


def _tracking(row: dict) -> float | None:
    x, y = row.get("sse_final10.x"), row.get("sse_final10.y")
    return None if x is None or y is None else math.hypot(x, y)


def _mean(values) -> float:
    vals = [v for v in values if v is not None]
    return float(np.mean(vals)) if vals else math.nan


def write_sweep_figures(scn, rows: list[dict], out: Path) -> list[Path]:
    """The sweep figures of a results folder's rows (one per method); [] without a sweep."""
    if getattr(scn, "sweep", None) is None or not rows:
        return []
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    written = []
    for method in dict.fromkeys(r["variant"] for r in rows):
        mine = [r for r in rows if r["variant"] == method]
        axes = _axes(scn, mine)
        if len(axes) not in (1, 2):
            continue
        channel = next((int(m.group(1)) for a in axes if (m := _CHANNEL.match(a))), None)
        panels = [(f"final |gamma_hat_{channel} - gamma_{channel}|" if channel
                   else "final max_i |gamma_hat_i - gamma_i|", lambda r: _gamma(r, channel)),
                  ("final-10 % tracking error hypot(mean|e_x|, mean|e_y|) [m]", _tracking)]
        panels = [(t, f) for t, f in panels if any(f(r) is not None for r in mine)]
        if not panels:
            continue
        xs = sorted({r.get(axes[0]) for r in mine}, key=_order)
        ys = sorted({r.get(axes[1]) for r in mine}, key=_order) if len(axes) == 2 else [None]
        fig, plots = plt.subplots(1, len(panels), figsize=(6.2 * len(panels), 4.6),
                                  squeeze=False)
        for ax, (title, fn) in zip(plots[0], panels):
            grid = np.array([[_mean(fn(r) for r in mine if r.get(axes[0]) == x and
                                    (len(axes) == 1 or r.get(axes[1]) == y))
                              for x in xs] for y in ys])
            if len(axes) == 2:
                im = ax.imshow(grid, origin="lower", aspect="auto", cmap="viridis")
                ax.set_xticks(range(len(xs)), [_label(v) for v in xs], rotation=45,
                              fontsize=7)
                ax.set_yticks(range(len(ys)), [_label(v) for v in ys], fontsize=7)
                ax.set_ylabel(_axis_label(axes[1]))
                fig.colorbar(im, ax=ax)
                for j in range(len(ys)):
                    for i in range(len(xs)):
                        if np.isfinite(grid[j, i]):
                            ax.text(i, j, f"{grid[j, i]:.2g}", ha="center", va="center",
                                    fontsize=6, color="w")
            else:
                ax.plot([_num(v) for v in xs], grid[0], marker="o")
                ax.grid(True)
            ax.set_xlabel(_axis_label(axes[0]))
            ax.set_title(title, fontsize=9)
        n = len({r["seed"] for r in mine})
        fig.suptitle(f"{scn.name}: {method}, mean over {n} seed(s)", fontsize=10)
        fig.tight_layout()
        path = out / f"fig_sweep_{variant_dir(method)}.png"
        fig.savefig(path, dpi=110)
        plt.close(fig)
        written.append(path)
    return written


def _order(v):
    return (0, float(v), "") if isinstance(v, (int, float)) else (1, 0.0, str(v))


def _num(v):
    return float(v) if isinstance(v, (int, float)) else str(v)


def _label(v) -> str:
    return f"{v:g}" if isinstance(v, (int, float)) else str(v)


def _axis_label(key: str) -> str:
    if key == "drift":
        return "drift intensity [N/sqrt(s)]"
    m = _CHANNEL.match(key)
    return f"{key} (effectiveness of actuator {m.group(1)})" if m else key
