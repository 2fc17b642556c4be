"""Observer step time (``observer`` in bench.json): ``ObserverOutput.step_time`` of the
KF, the EKF and the dual EKF (recurrent and static derivative, and the drift-aware one
with the drift hypothesis, two filters per sample; their compiled sample, the default,
and the numpy reference path as ``*_reference``), replayed on the measurements and
inputs of the recorded E4.2 QP stream."""

from __future__ import annotations

from typing import Callable

from .common import median, no_gc, p95, to_ms
from .qp import Stream

__all__ = ["bench_observers", "OBSERVER_CASES"]

#: the drift hypothesis as in the variant "AFT MPC-RNN + active fault diagnosis"
DRIFT_SELECT = {"drift_aware": True, "forgetting": "change_triggered", "drift_select": True}
#: (row name, observer kind, extra settings)
OBSERVER_CASES = (("kf", "kf", {}), ("ekf", "ekf", {}),
                  ("dual_ekf_recurrent", "dual_ekf", {"derivative": "recurrent"}),
                  ("dual_ekf_static", "dual_ekf", {"derivative": "static"}),
                  ("dual_ekf_recurrent_reference", "dual_ekf",
                   {"derivative": "recurrent", "kernel": "reference"}),
                  ("dual_ekf_static_reference", "dual_ekf",
                   {"derivative": "static", "kernel": "reference"}),
                  ("dual_ekf_drift_select", "dual_ekf", DRIFT_SELECT),
                  ("dual_ekf_drift_select_reference", "dual_ekf",
                   {**DRIFT_SELECT, "kernel": "reference"}))


def bench_observers(stream: Stream, log: Callable[[str], None]) -> list[dict]:
    """Each observer replayed on the stream's (y, u(k-1)); step_time medians."""
    from ..observers import make_observer
    from ..model.vehicle import load_vehicle
    params = load_vehicle("thesis_code")
    base = {k: v for k, v in stream.observer_table["table"].items() if k in ("Ts", "x0")}
    rows = []
    for name, kind, extra in OBSERVER_CASES:
        obs = make_observer(kind, params, {**base, **extra})
        times, bad = [], 0
        with no_gc():
            for y, u in zip(stream.ys, stream.us):
                out = obs.step(y, u)
                times.append(out.step_time)
                bad += out.status != "ok"
        t = to_ms(times[1:] if len(times) > 1 else times)   # sample 0: update only
        rows.append({"observer": name, "median_ms": median(t), "p95_ms": p95(t),
                     "steps": int(t.size), "not_ok": int(bad)})
        log(f"observer {name}: median {rows[-1]['median_ms']:.3f} ms")
    return rows
