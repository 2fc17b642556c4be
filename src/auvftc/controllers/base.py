"""The common controller interface (a contract: the controller FMUs wrap it).

Every controller is constructed as ``Controller(params: VehicleParams, settings)`` and
used as::

    ctrl.reset(u0=None)                      # u(-1) = u0 (default settings.u0)
    out = ctrl.step(x_hat, gamma_hat, t)     # x_hat (6,), gamma_hat (3,), t = t_k [s]
    out.tau_cmd                              # (3,) command u(k) [N, N, N·m]

The controller keeps the last applied input u(k-1) and its warm start internally.
``t`` is the time of sample k; the reference preview is ``r(t + Ts) ... r(t + N Ts)``.

Failure handling (SPEC §1, §10): a non-finite or wrongly shaped ``x_hat``/``gamma_hat``/
``t`` raises :class:`~auvftc.errors.InputError` (state unchanged). A failed or
unconverged optimisation, or a non-finite prediction/linearisation (e.g. overflow of a
held-input prediction), never raises: the controller applies the last input saturated to
the limits, sets ``fallback=True`` and says why in ``status``
(``"fallback:<reason>"``). No output is ever NaN.
"""

from __future__ import annotations

import math
import time
from abc import ABC, abstractmethod
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..config import frozen
from ..errors import ConfigError, InputError, NumericalError, SolverError
from ..model.vehicle import VehicleParams
from .excitation import Excitation, check_adapting

__all__ = ["ControllerOutput", "Controller", "check_vector"]


@dataclass(frozen=True, eq=False)
class ControllerOutput:
    """Result of one controller step.

    Attributes:
        tau_cmd: (3,) applied command u(k) [N, N, N·m], within the input limits, finite.
        solve_time: wall time of the whole step (prediction, linearisation, optimisation)
            [s], measured inside the component.
        iterations: optimiser iterations (QP solver or LM; 0 for the closed-form LMPC).
        status: "solved", "max_iter" (NMPC with accept_unconverged), or
            "fallback:<reason>".
        violation: max constraint violation of the applied plan (the optimal increment
            sequence with its first move replaced by the applied one) over the
            controller's constraints (input limits over the control horizon, increment
            limits, output limits if enabled) [N, N·m, rad, rad/s; unscaled]. The applied
            tau_cmd itself always satisfies the input (and increment) limits exactly.
        fallback: True if the last input was held because the optimisation failed.
    """

    tau_cmd: np.ndarray
    solve_time: float
    iterations: int
    status: str
    violation: float
    fallback: bool


def check_vector(value: Any, n: int, name: str) -> np.ndarray:
    """A finite float (n,) copy, or InputError naming the input."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"'{name}' must be a numeric vector of length {n}: {exc}") from exc
    if arr.shape != (n,):
        raise InputError(f"'{name}' must have shape ({n},), got {arr.shape}")
    if not np.isfinite(arr).all():
        raise InputError(f"'{name}' must be finite, got {arr.tolist()}")
    return arr


class Controller(ABC):
    """Base class: input checks, u(k-1) bookkeeping, timing and the fallback path."""

    #: short name used in logs and FMU names
    kind: str = "controller"
    settings_type: type = object

    def __init__(self, params: VehicleParams, settings: Any = None) -> None:
        if not isinstance(params, VehicleParams):
            raise ConfigError(f"{self.kind}: 'params' must be VehicleParams, "
                              f"got {type(params).__name__}")
        if settings is None:
            settings = self.settings_type()
        if not isinstance(settings, self.settings_type):
            raise ConfigError(f"{self.kind}: 'settings' must be {self.settings_type.__name__}, "
                              f"got {type(settings).__name__}")
        self.params = params
        self.settings = settings
        #: sample time [s] and horizons, for wrappers
        self.Ts, self.N, self.Nu = settings.Ts, settings.N, settings.Nu
        self.u_min = np.array(params.tau_min, dtype=float)
        self.u_max = np.array(params.tau_max, dtype=float)
        self._check_u0(settings.u0, f"{settings.section}.u0", ConfigError)
        self.reference = settings.reference
        self._u_prev = np.array(settings.u0, dtype=float)
        #: NED drift-force estimate of the current sample (see step)
        self.d_hat = np.zeros(3)
        #: information-gated excitation of the reference (None: off; see step)
        exc = getattr(settings, "excitation", None)
        self.excitation = Excitation(exc, settings.Ts) if exc is not None and exc.enabled \
            else None
        #: diagnostics of the last step (dict; contents depend on the controller)
        self.last_info: dict[str, Any] = {}

    # -- public API ---------------------------------------------------------------
    @property
    def u_prev(self) -> np.ndarray:
        """The last applied input u(k-1) (copy) [N, N, N·m]."""
        return self._u_prev.copy()

    def reset(self, u0: Any = None) -> None:
        """Forget the warm start and history; u(k-1) = u0 (default settings.u0)."""
        if u0 is None:
            u0 = self.settings.u0
        u0 = check_vector(u0, 3, "u0")
        self._check_u0(u0, "u0", InputError)
        self._u_prev = u0
        self.last_info = {}
        if self.excitation is not None:
            self.excitation.reset()
        self._reset()

    def step(self, x_hat: Any, gamma_hat: Any, t: float, d_hat: Any = None,
             Pw_diag: Any = None, adapting: Any = None) -> ControllerOutput:
        """One sample: the command u(k) from the estimate at time t = t_k [s].

        ``d_hat`` (3,): the observer's NED drift-force estimate [N, N, N·m] (zeros if
        None); only controllers with ``drift_feedforward`` use it in their prediction.
        ``Pw_diag`` (3,): the diagonal of the observer's P_gamma (variances of gamma_hat,
        >= 0; zeros if None) and ``adapting`` (bool; False if None): the observer is
        re-adapting after a detected change. Only controllers with ``excitation.enabled``
        use them (they gate the reference dither, docs/controllers.md).
        """
        x = check_vector(x_hat, 6, "x_hat")
        g = check_vector(gamma_hat, 3, "gamma_hat")
        d = np.zeros(3) if d_hat is None else check_vector(d_hat, 3, "d_hat")
        pw = np.zeros(3) if Pw_diag is None else check_vector(Pw_diag, 3, "Pw_diag")
        if (pw < 0).any():
            raise InputError(f"'Pw_diag' must be >= 0 (variances), got {pw.tolist()}")
        adapt = check_adapting(adapting)
        if isinstance(t, bool) or not isinstance(t, (int, float, np.floating, np.integer)) \
                or not math.isfinite(float(t)):
            raise InputError(f"'t' must be a finite number, got {t!r}")
        t = float(t)
        self.d_hat = d
        self._gate(pw, adapt, g)
        t0 = time.perf_counter()
        self.last_info = {}
        try:
            with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
                u, iters, status, viol = self._step(x, g, t)
            if not np.isfinite(u).all():
                raise NumericalError("non-finite command")
            fallback = False
        except (NumericalError, SolverError, np.linalg.LinAlgError) as exc:
            reason = getattr(exc, "reason", None) or _reason(exc)
            iters = int(getattr(exc, "iterations", 0))
            u = np.clip(self._u_prev, self.u_min, self.u_max)
            status, viol, fallback = f"fallback:{reason}", 0.0, True
            self.last_info["error"] = str(exc)
            self._on_fallback()
        self._u_prev = np.array(u, dtype=float)
        return ControllerOutput(tau_cmd=frozen(u), solve_time=time.perf_counter() - t0,
                                iterations=int(iters), status=status,
                                violation=float(viol), fallback=fallback)

    @property
    def excitation_level(self) -> np.ndarray:
        """(heading, x/y) levels in [0, 1] of the reference dither at the last sample
        (zeros when the excitation is off)."""
        return np.zeros(2) if self.excitation is None else self.excitation.level.copy()

    def reference_preview(self, times: Any) -> np.ndarray:
        """(n, 6) output reference at ``times``: the nominal reference plus, with the
        excitation on, the gated dither at the current levels (velocity rows included)."""
        r = self.reference.preview(times)
        if self.excitation is not None:
            self.excitation.add(r, times)
        return r

    # -- to implement --------------------------------------------------------------
    @abstractmethod
    def _step(self, x: np.ndarray, g: np.ndarray, t: float) -> tuple[np.ndarray, int, str, float]:
        """Return (u(k), iterations, status, violation); raise NumericalError/SolverError
        (optionally with attributes ``reason`` and ``iterations``) to fall back."""

    def _reset(self) -> None:
        """Controller-specific reset (warm starts, DMC memory)."""

    def _gate(self, pw: np.ndarray, adapting: bool, g: np.ndarray) -> None:
        """The excitation gate's inputs of this sample: Pw_diag (3,), adapting, gamma_hat
        (3,) (a controller that runs the gate in compiled code takes them itself)."""
        if self.excitation is not None:
            self.excitation.update(pw, adapting, g)

    def _on_fallback(self) -> None:
        """Called after a fallback (e.g. to drop the warm start)."""
        self._reset()

    # -- helpers ---------------------------------------------------------------------
    def _check_u0(self, u0: np.ndarray, key: str, exc: type) -> None:
        if (u0 < self.u_min).any() or (u0 > self.u_max).any():
            raise exc(f"'{key}' = {np.asarray(u0).tolist()} is outside the input limits "
                      f"[{self.u_min.tolist()}, {self.u_max.tolist()}]")

    def saturate(self, u: np.ndarray) -> np.ndarray:
        """Clip an input to the vehicle's limits."""
        return np.minimum(np.maximum(u, self.u_min), self.u_max)


def _reason(exc: BaseException) -> str:
    if isinstance(exc, np.linalg.LinAlgError):
        return "linear_algebra"
    if isinstance(exc, NumericalError):
        return "numerical_error"
    return "solver_error"


def failure(cls: type, reason: str, message: str, iterations: int = 0) -> Exception:
    """An exception carrying a machine-readable fallback reason."""
    exc = cls(message)
    exc.reason = reason  # type: ignore[attr-defined]
    exc.iterations = iterations  # type: ignore[attr-defined]
    return exc
