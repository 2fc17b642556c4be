"""The common observer interface (a contract the controllers and FMUs rely on).

Every observer is a class ``Obs(params: VehicleParams, settings: <Settings>)`` with

- ``reset()``: back to the prior ``(x0, P0)`` at ``t_0 = 0`` (and ``(gamma0, Pw0)``, the
  dual EKF's prior of gamma and of its covariance P_gamma);
- ``step(y, u) -> ObserverOutput``: one sample. ``y`` (6,) is the measurement at
  ``t_k``; ``u`` (3,) is the commanded input applied over the previous sample
  ``[t_{k-1}, t_k)``, i.e. ``u(k-1)``. The first call after construction or ``reset()``
  is sample ``k = 0`` at ``t_0``: it only applies the measurement update to the prior
  ``(x0, P0)`` (there is no interval before ``t_0``, so ``u`` is checked but not used).
  Every later call predicts over one ``Ts`` with ``u`` and then updates with ``y``;
  the sample time is ``t_k = k Ts``.

Errors at run time never raise: a non-finite ``y`` or ``u`` or a numerical failure gives
an output with ``status != "ok"`` that says what happened, and the observer keeps its
last good estimate and covariances unchanged (the sample counter still advances, so
``t`` stays on the sample clock; the rejected interval is simply not integrated).
Wrong shapes are programming errors and raise :class:`~auvftc.errors.InputError`.
No output field is ever NaN.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from ..model.dynamics import expm_small, wrap_angle  # noqa: F401 (re-exported)
from ..errors import ConfigError, InputError, NumericalError
from ..model.aiding import AidingSample
from ..model.vehicle import VehicleParams
from .fdi import NOT_DETECTED

__all__ = ["ObserverOutput", "Observer", "STATUS_OK", "joseph_update", "symmetrize", "gain",
           "expm_small"]

STATUS_OK = "ok"
_ZERO3 = (0.0, 0.0, 0.0)
_FALSE3 = (False, False, False)
_NOT3 = (NOT_DETECTED,) * 3


def _ro(a) -> np.ndarray:
    out = np.array(a, dtype=float)
    out.setflags(write=False)
    return out


@dataclass(frozen=True, eq=False)
class ObserverOutput:
    """One observer sample (read-only arrays; never NaN).

    x_hat (6,) state estimate at t_k [m, m, rad, m/s, m/s, rad/s] (heading not wrapped);
    gamma_hat (3,) actuator effectiveness estimate (ones for KF/EKF); P_diag (6,) the
    diagonal of the state covariance; innovation_norm: sqrt(eps^T S^-1 eps), the
    Mahalanobis norm of the innovation eps = y - C x- with S = C P- C^T + R (-1.0 when the
    sample was rejected); status "ok" or a message; Pw_diag (3,) diagonal of P_gamma, the
    covariance of gamma_hat (zeros for KF/EKF); fault_detected (3,) bools and
    detection_time (3,) [s] (-1.0 when not detected); d_hat (3,) NED drift force estimate
    [N, N, N·m] (zeros unless drift-aware); adapting: the dual EKF's change-triggered
    forgetting is in a fast phase (False for KF/EKF and the other forgetting modes);
    change_stat: its score-test statistic T = Z' V^+ Z (0.0 in a fast phase, for KF/EKF
    and the other modes); sensor_fault (6,) bools, sensor_bias_hat (6,) [channel units]
    and sensor_detection_time [s] (-1.0: none) of the sensor FDI (SPEC §12; False, zeros
    and -1.0 when it is off); drift_selected: the drift-aware model's estimate is output
    (the dual EKF with drift_aware; with drift_select, False while the drift-free
    filter's is); aiding_fault (2,) bools (fix, gyro heading), aiding_detection_time (2,)
    [s] (-1.0: none) and heading2_bias_hat [rad] of the aiding fusion (observers.aiding;
    False, -1.0 and 0.0 when it is off); step_time [s] wall time of the step
    (perf_counter); t [s] sample time t_k; k the sample index.
    """

    x_hat: np.ndarray
    gamma_hat: np.ndarray
    P_diag: np.ndarray
    innovation_norm: float
    status: str
    Pw_diag: np.ndarray = field(default_factory=lambda: _ro(_ZERO3))
    fault_detected: tuple = _FALSE3
    detection_time: tuple = _NOT3
    d_hat: np.ndarray = field(default_factory=lambda: _ro(_ZERO3))
    adapting: bool = False
    change_stat: float = 0.0
    drift_selected: bool = False
    sensor_fault: tuple = (False,) * 6
    sensor_bias_hat: np.ndarray = field(default_factory=lambda: _ro((0.0,) * 6))
    sensor_detection_time: float = NOT_DETECTED
    aiding_fault: tuple = (False, False)
    aiding_detection_time: tuple = (NOT_DETECTED, NOT_DETECTED)
    heading2_bias_hat: float = 0.0
    step_time: float = 0.0
    t: float = 0.0
    k: int = 0

    @property
    def ok(self) -> bool:
        return self.status == STATUS_OK


def symmetrize(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P + P.T)


def joseph_update(P_pred: np.ndarray, K: np.ndarray, C: np.ndarray, R: np.ndarray
                  ) -> np.ndarray:
    """(I - K C) P- (I - K C)^T + K R K^T, symmetrised (PD whenever P- is).

    C is the measurement (output) matrix of the filter being updated (y = C x + n; for the
    dual EKF's parameter filter C_gamma = C dx-/dgamma), never the Coriolis matrix C(nu).
    """
    IKC = np.eye(P_pred.shape[0]) - K @ C
    return symmetrize(IKC @ P_pred @ IKC.T + K @ R @ K.T)


def gain(P_pred: np.ndarray, C: np.ndarray, R: np.ndarray
         ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Kalman gain K = P- C^T S^-1 with S = C P- C^T + R; returns (K, S, S^-1).

    C is the measurement (output) matrix, as in :func:`joseph_update`.

    S^-1 comes from the Cholesky factor (raises NumericalError if S is not positive
    definite); numpy rather than scipy.linalg because on these 3x3 / 6x6 matrices the
    call overhead dominates.
    """
    PCt = P_pred @ C.T
    S = symmetrize(C @ PCt + R)
    try:
        L_inv = np.linalg.inv(np.linalg.cholesky(S))
    except np.linalg.LinAlgError as exc:
        raise NumericalError(f"innovation covariance is not positive definite: {exc}") from exc
    S_inv = L_inv.T @ L_inv
    return PCt @ S_inv, S, S_inv


class Observer:
    """Base class: input checks, timing, reject-and-hold; subclasses implement
    ``_reset_state()``, ``_compute(y, u, first) -> dict`` (new internal values, no side
    effects) and ``_commit(values)``, ``_output_fields()``."""

    settings_type: ClassVar[type] = object
    kind: ClassVar[str] = "observer"

    def __init__(self, params: VehicleParams, settings: Any = None) -> None:
        if not isinstance(params, VehicleParams):
            raise ConfigError(f"{self.kind}: 'params' must be VehicleParams, "
                              f"got {type(params).__name__}")
        if settings is None:
            settings = self.settings_type()
        elif isinstance(settings, dict):
            settings = self.settings_type.from_dict(settings)
        if not isinstance(settings, self.settings_type):
            raise ConfigError(f"{self.kind}: 'settings' must be {self.settings_type.__name__}"
                              f", got {type(settings).__name__}")
        self.params = params
        self.settings = settings
        self.Ts = float(settings.Ts)
        self._setup()
        self.reset()

    # -- to implement -----------------------------------------------------------------
    def _setup(self) -> None:  # constants
        pass

    def _reset_state(self) -> None:
        raise NotImplementedError

    def _compute(self, y: np.ndarray, u: np.ndarray, first: bool,
                 aid: AidingSample | None = None) -> dict:
        raise NotImplementedError

    def _commit(self, values: dict) -> None:
        for k, v in values.items():
            setattr(self, k, v)

    def _output_fields(self) -> dict:
        raise NotImplementedError

    # -- public -----------------------------------------------------------------------
    def reset(self) -> None:
        """Back to the prior at t_0 (the next step() is sample k = 0)."""
        self.k = 0
        self.innovation_norm = -1.0
        self.status = STATUS_OK
        self._reset_state()
        self.last = self._make_output(-1.0, STATUS_OK, 0.0, t=0.0, k=-1)

    @property
    def t(self) -> float:
        """Time of the latest processed sample [s] (t_k = k Ts)."""
        return (self.k - 1) * self.Ts

    def step(self, y: Any, u: Any, aid: AidingSample | None = None) -> ObserverOutput:
        """One sample: measurement y (6,) at t_k, input u (3,) applied over [t_{k-1}, t_k),
        and the aiding sensors' sample ``aid`` (docs/spec.md §1 "Aiding sensors"; used
        when the settings' ``aiding.enabled``, else ignored; None: no aiding data)."""
        t_start = time.perf_counter()
        y = self._vector(y, 6, "y")
        u = self._vector(u, 3, "u")
        aid = self._aiding_sample(aid)
        k = self.k
        first = k == 0
        status = STATUS_OK
        bad_y = [i for i in range(6) if not math.isfinite(y[i])]
        bad_u = [i for i in range(3) if not math.isfinite(u[i])]
        if bad_y or bad_u:
            parts = []
            if bad_y:
                parts.append("measurement " + ", ".join(f"y[{i}] = {y[i]}" for i in bad_y))
            if bad_u:
                parts.append("input " + ", ".join(f"u[{i}] = {u[i]}" for i in bad_u))
            status = ("rejected non-finite " + " and ".join(parts)
                      + "; estimate held")
        else:
            try:
                with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                    values = self._compute(y, u, first, aid)
                self._check_finite(values)
            except (NumericalError, np.linalg.LinAlgError, FloatingPointError,
                    ValueError, OverflowError) as exc:
                status = f"numerical failure at t = {k * self.Ts:g} s: {exc}; estimate held"
            else:
                self._commit(values)
        self.k = k + 1
        self.status = status
        inn = self.innovation_norm if status == STATUS_OK else -1.0
        out = self._make_output(inn, status, time.perf_counter() - t_start,
                                t=k * self.Ts, k=k)
        self.last = out
        return out

    # -- helpers ----------------------------------------------------------------------
    def _aiding_sample(self, aid: Any) -> AidingSample | None:
        """aid as an AidingSample (None when absent or the fusion is off); InputError
        for anything that is not five values (fix_x, fix_y, fix_t, fix_valid, heading2).
        Non-finite values are not an error: such a fix or heading is not fused."""
        if aid is None or not self.settings.aiding.enabled:
            return None
        try:
            fix_x, fix_y, fix_t, fix_valid, heading2 = aid
            return AidingSample(float(fix_x), float(fix_y), float(fix_t), bool(fix_valid),
                                float(heading2))
        except (TypeError, ValueError) as exc:
            raise InputError(f"{self.kind}: 'aid' must be an AidingSample (fix_x, fix_y, "
                             f"fix_t, fix_valid, heading2): {exc}") from exc

    def _vector(self, v: Any, n: int, name: str) -> np.ndarray:
        try:
            a = np.asarray(v, dtype=float).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise InputError(f"{self.kind}: '{name}' must be {n} numbers: {exc}") from exc
        if a.shape != (n,):
            raise InputError(f"{self.kind}: '{name}' must have {n} values, got {a.shape[0]}")
        return a

    @staticmethod
    def _check_finite(values: dict) -> None:
        for key, v in values.items():
            if hasattr(v, "finite_values"):     # a record (observers.aiding.AidingState)
                v = v.finite_values()
            # a sum is NaN/inf if any element is (or if it overflows: equally fatal)
            if not math.isfinite(float(np.sum(v))):
                raise NumericalError(f"'{key}' became non-finite")

    def _innovation(self, y: np.ndarray, y_pred: np.ndarray) -> np.ndarray:
        eps = y - y_pred
        if self.settings.wrap_heading:
            eps[2] = wrap_angle(eps[2])
        return eps

    @staticmethod
    def _mahalanobis(eps: np.ndarray, S_inv: np.ndarray) -> float:
        return float(math.sqrt(max(0.0, float(eps @ S_inv @ eps))))

    def _make_output(self, innovation_norm: float, status: str, step_time: float,
                     t: float, k: int) -> ObserverOutput:
        fields = self._output_fields()
        return ObserverOutput(innovation_norm=float(innovation_norm), status=status,
                              step_time=float(step_time), t=float(t), k=int(k), **fields)
