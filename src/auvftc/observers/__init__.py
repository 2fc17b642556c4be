"""State and fault observers (SPEC §3): KF, EKF, dual EKF (+ drift-aware variant), FDI.

All observers share one interface (see :mod:`auvftc.observers.base`)::

    obs = EKF(params, EKFSettings())          # or KF / DualEKF / DriftAwareDualEKF
    out = obs.step(y, u_prev)                 # -> ObserverOutput (x_hat, gamma_hat, ...)
    obs.reset()

``make_observer(kind, params, settings)`` builds one by name (``OBSERVER_KINDS``), with
settings given as a settings object, a dict/TOML table or None (the defaults).
docs/observers.md has the equations, choices, tuning and measured figures.
"""

from __future__ import annotations

from typing import Any, Mapping

from ..config import as_choice
from ..model.vehicle import VehicleParams
from .base import STATUS_OK, Observer, ObserverOutput
from .dual_ekf import DriftAwareDualEKF, DualEKF
from .ekf import EKF
from .fdi import NOT_DETECTED, FaultDetector, FDISettings
from .kf import KF
from .settings import DualEKFSettings, EKFSettings, KFSettings

__all__ = ["Observer", "ObserverOutput", "STATUS_OK", "KF", "EKF", "DualEKF",
           "DriftAwareDualEKF", "KFSettings", "EKFSettings", "DualEKFSettings",
           "FDISettings", "FaultDetector", "NOT_DETECTED", "OBSERVER_KINDS",
           "make_observer", "settings_for"]

#: name -> (observer class, settings class)
OBSERVER_KINDS: dict[str, tuple[type, type]] = {
    "kf": (KF, KFSettings),
    "ekf": (EKF, EKFSettings),
    "dual_ekf": (DualEKF, DualEKFSettings),
    "dual_ekf_drift": (DriftAwareDualEKF, DualEKFSettings),
}


def settings_for(kind: str, data: Any = None):
    """Settings of observer ``kind`` from None (defaults), a table or a settings object."""
    as_choice(kind, "observer", OBSERVER_KINDS)
    cls = OBSERVER_KINDS[kind][1]
    if data is None:
        return cls.preset("drift_aware") if kind == "dual_ekf_drift" else cls()
    if isinstance(data, Mapping):
        if kind == "dual_ekf_drift":
            data = {"drift_aware": True, **data}
        return cls.from_dict(data, where=kind)
    return data


def make_observer(kind: str, params: VehicleParams, settings: Any = None) -> Observer:
    """An observer by name: "kf", "ekf", "dual_ekf", "dual_ekf_drift"."""
    obs_cls = OBSERVER_KINDS[as_choice(kind, "observer", OBSERVER_KINDS)][0]
    return obs_cls(params, settings_for(kind, settings))
