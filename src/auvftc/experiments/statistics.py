"""Spread of the per-run metrics over a variant's runs (metrics.json ``stats``, docs/scenarios.md).

For every metric (and every channel of a metric table) of the runs of one variant NAME:
``{mean, std, p5, p50, p95, ci95_low, ci95_high, n}``: ``n`` the runs with a value (a
run whose metric is None, e.g. a settle time never reached, is left out), ``std`` the
sample standard deviation (ddof = 1), the percentiles by linear interpolation, and the
95 % confidence interval of the *mean* from Student's t distribution with n - 1 degrees
of freedom: mean -/+ t(0.975, n - 1) std / sqrt(n). With one run, std and the interval
are null; a metric no run has is null.
"""

from __future__ import annotations

import math
from typing import Any, Iterable, Mapping

import numpy as np

STAT_KEYS = ("mean", "std", "p5", "p50", "p95", "ci95_low", "ci95_high", "n")


def summary(values: Iterable[Any]) -> dict | None:
    """The statistics of the numbers among ``values`` (None and non-finite left out)."""
    vals = [float(v) for v in values
            if v is not None and not isinstance(v, (str, Mapping))
            and math.isfinite(float(v))]
    n = len(vals)
    if n == 0:
        return None
    a = np.asarray(vals)
    mean = float(a.mean())
    out = {"mean": mean, "std": None, "p5": float(np.percentile(a, 5)),
           "p50": float(np.percentile(a, 50)), "p95": float(np.percentile(a, 95)),
           "ci95_low": None, "ci95_high": None, "n": n}
    if n > 1:
        from scipy.stats import t
        std = float(a.std(ddof=1))
        half = float(t.ppf(0.975, n - 1)) * std / math.sqrt(n)
        out.update(std=std, ci95_low=mean - half, ci95_high=mean + half)
    return out


def metric_stats(per_run: list[Mapping[str, Any]]) -> dict:
    """Nested like one run's metrics: every number replaced by its :func:`summary` over
    the runs."""
    keys: dict[str, None] = {}
    for r in per_run:
        if isinstance(r, Mapping):
            keys.update(dict.fromkeys(r))
    out = {}
    for k in keys:
        values = [r.get(k) if isinstance(r, Mapping) else None for r in per_run]
        if any(isinstance(v, Mapping) for v in values):
            out[k] = metric_stats([v if isinstance(v, Mapping) else {} for v in values])
        elif all(v is None for v in values):
            out[k] = None
        else:
            out[k] = summary(values)
    return out


def half_width(stats: Mapping[str, Any] | None) -> float | None:
    """The 95 % confidence half-width of the mean (None without one)."""
    if not stats or stats.get("ci95_high") is None:
        return None
    return 0.5 * (stats["ci95_high"] - stats["ci95_low"])
