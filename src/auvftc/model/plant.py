"""The simulated AUV (SPEC §1): true state, disturbances, measurement.

A small class with a step API. The true state is integrated with the input held over
each communication step (zero-order hold), by fixed-step RK4 with steps of at most
``max_step`` (default) or by scipy's adaptive ``solve_ivp`` (``integrator = "solve_ivp"``).
The drift force and the process force are held over a step too and advanced after it.
The fixed-step RK4 runs in compiled code by default (``kernel = "fast"``,
:mod:`auvftc.model.kernel`: the same state to the last bit, docs/performance.md);
``kernel = "reference"`` is the Python code below, kept as the oracle, and without a C
compiler the fast path falls back to it with a :class:`~auvftc.clib.KernelFallbackWarning`
(``Plant.kernel`` / ``Plant.kernel_note`` say which path runs). solve_ivp is unaffected.
The work of one step is bounded: more than ``max_substeps`` integrator steps (RK4 steps,
or DOP853 steps) is refused, and a step whose solution does not reach t + h finite is
refused too (the plant then keeps its state).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np
from scipy.integrate import DOP853

from . import disturbances as dist
from ..clib import KERNELS, warn_fallback
from ..config import as_array, as_choice, as_float, as_int, check_keys, frozen
from .dynamics import NX, f_current, integrate
from ..errors import ConfigError, InputError, NumericalError
from .kernel import plant_kernel
from .vehicle import VehicleParams

#: SPEC §7 initial state [0, 0, pi/15, 0, 0, 0].
X0_THESIS = (0.0, 0.0, math.pi / 15, 0.0, 0.0, 0.0)
INTEGRATORS = ("rk4", "solve_ivp")
#: default bound of the internal steps of one step (``max_substeps``): RK4 or DOP853 steps
#: of the plant, and samples of one doStep of a discrete FMU (SPEC §10). At 0.01 s per RK4
#: step it allows communication steps up to 10^4 s; a step needing more RK4 steps (h = 1e9
#: s) is refused before any work, and a crawling DOP853 run is stopped after 10^6 steps
#: (measured: about 10 us per RK4 step, 160 us per DOP853 step; lower it for a tighter bound)
MAX_SUBSTEPS = 10**6


@dataclass(frozen=True)
class PlantConfig:
    """Plant settings (all SI units).

    x0 (6,) initial state; meas_std (6,) measurement noise std (SPEC §1 Rn);
    meas_noise on/off; drift_sigma [N/sqrt(s)] and drift_bound [N] of the random-walk
    drift force, drift0 (2,) its initial NED value [N]; current (2,) constant NED current
    velocity [m/s]; process_std (3,) body-frame process force std [N, N, N·m] (held per
    step); seed; integrator "rk4" | "solve_ivp"; max_step [s] of RK4; rtol/atol of
    solve_ivp; max_substeps: the most integrator steps one ``step`` may take (RK4 steps
    of at most max_step, or DOP853 steps), more is refused; kernel: "fast" (default: the
    RK4 in compiled C, falling back to "reference" with a warning when no C compiler is
    available) or "reference" (the Python code, the oracle); both give the same state
    (docs/performance.md). solve_ivp has no compiled path.
    """

    x0: np.ndarray = field(default_factory=lambda: frozen(X0_THESIS))
    meas_std: np.ndarray = field(default_factory=lambda: frozen(dist.MEAS_STD_THESIS))
    meas_noise: bool = True
    drift_sigma: float = 0.0
    drift_bound: float = 50.0
    drift0: np.ndarray = field(default_factory=lambda: frozen((0.0, 0.0)))
    current: np.ndarray = field(default_factory=lambda: frozen((0.0, 0.0)))
    process_std: np.ndarray = field(default_factory=lambda: frozen((0.0, 0.0, 0.0)))
    seed: int = 0
    integrator: str = "rk4"
    max_step: float = 0.01
    rtol: float = 1e-10
    atol: float = 1e-12
    max_substeps: int = MAX_SUBSTEPS
    kernel: str = "fast"

    def __post_init__(self) -> None:
        for name, shape in (("x0", (6,)), ("meas_std", (6,)), ("drift0", (2,)),
                            ("current", (2,)), ("process_std", (3,))):
            object.__setattr__(self, name, as_array(getattr(self, name), name, shape))
        if (self.meas_std < 0).any() or (self.process_std < 0).any():
            raise ConfigError("'meas_std' and 'process_std' must be non-negative")
        as_float(self.drift_sigma, "drift_sigma", lo=0.0)
        as_float(self.drift_bound, "drift_bound", lo=0.0)
        if math.hypot(*self.drift0) > self.drift_bound:
            raise ConfigError(f"'drift0' {self.drift0.tolist()} exceeds 'drift_bound' "
                              f"{self.drift_bound}")
        as_int(self.seed, "seed", lo=0)
        as_choice(self.integrator, "integrator", INTEGRATORS)
        as_float(self.max_step, "max_step", lo=0.0, lo_open=True)
        as_float(self.rtol, "rtol", lo=0.0, lo_open=True)
        as_float(self.atol, "atol", lo=0.0, lo_open=True)
        as_int(self.max_substeps, "max_substeps", lo=1)
        as_choice(self.kernel, "kernel", KERNELS)
        if not isinstance(self.meas_noise, bool):
            raise ConfigError(f"'meas_noise' must be true or false, got {self.meas_noise!r}")

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str = "plant") -> "PlantConfig":
        """From a TOML table with the field names as keys (unknown keys rejected)."""
        check_keys(data, cls.__dataclass_fields__, where)
        try:
            return cls(**dict(data))
        except ConfigError as exc:
            raise ConfigError(f"{where}: {exc}") from exc


class Plant:
    """The AUV: ``reset()``, then ``step(tau, h)`` per communication step.

    Attributes after each call: ``t`` [s], ``x`` (6,) true state, ``y`` (6,) measurement
    of x at t, ``d_c`` (3,) NED drift force acting over the next step, ``w`` (3,) process
    force acting over the next step.
    """

    def __init__(self, params: VehicleParams, config: PlantConfig | None = None) -> None:
        self.params = params
        self.config = config or PlantConfig()
        #: the RK4 path that runs ("fast" or "reference") and why
        self.kernel, self.kernel_note = "reference", f"kernel = {self.config.kernel!r}"
        self._kernel = None
        if self.config.kernel == "fast" and self.config.integrator == "rk4":
            self._kernel, why = plant_kernel(params)
            if self._kernel is None:
                warn_fallback("plant RK4", why)
                self.kernel_note = f"fast kernel unavailable: {why}"
            else:
                self.kernel, self.kernel_note = "fast", why
        self.reset()

    def reset(self) -> None:
        """Back to t = 0, x = x0, with the random streams restarted from the seed."""
        cfg = self.config
        self._rng = dist.streams(cfg.seed)
        self.t = 0.0
        self.x = np.array(cfg.x0, dtype=float)
        self.d_c = np.array([cfg.drift0[0], cfg.drift0[1], 0.0])
        self.w = dist.process_force(cfg.process_std, self._rng["process"])
        self.y = self._measure(self.x)

    def _measure(self, x: np.ndarray) -> np.ndarray:
        """y = x + n for the true state x (6,), n from the measurement stream."""
        noise_std = self.config.meas_std if self.config.meas_noise else np.zeros(NX)
        return dist.measurement(x, noise_std, self._rng["measurement"])

    def step(self, tau: np.ndarray, h: float) -> np.ndarray:
        """Advance by h [s] with the applied input tau (3,) [N, N, N·m] held; returns y.

        Raises InputError for a non-finite tau or h <= 0 or a step needing more than
        ``max_substeps`` RK4 steps, NumericalError if the state became non-finite or
        solve_ivp needed more than ``max_substeps`` steps or did not reach t + h (the
        plant then keeps its previous state), or if a drawn force or the measurement
        overflowed (absurd noise settings; the plant keeps its state, its random streams
        have moved on: the C plant core keeps those too).
        """
        tau = np.asarray(tau, dtype=float)
        if tau.shape != (3,) or not np.isfinite(tau).all():
            raise InputError(f"'tau' must be 3 finite values, got {tau.tolist()}")
        if not (h > 0 and math.isfinite(h)):
            raise InputError(f"step size must be positive and finite, got {h}")
        x_new = self._integrate(tau, h)
        if not np.isfinite(x_new).all():
            raise NumericalError(
                f"plant state became non-finite at t = {self.t + h} s (tau = {tau.tolist()})")
        cfg = self.config
        d_c = dist.drift_step(self.d_c, cfg.drift_sigma, cfg.drift_bound, h,
                              self._rng["drift"])
        w = dist.process_force(cfg.process_std, self._rng["process"])
        y = self._measure(x_new)
        if not (np.isfinite(d_c).all() and np.isfinite(w).all() and np.isfinite(y).all()):
            # absurd noise settings (1e308) overflow a draw; the streams have moved
            raise NumericalError(
                f"the drift force, process force or measurement became non-finite at "
                f"t = {self.t + h} s (check 'meas_std', 'process_std' and 'drift_sigma')")
        self.x, self.t, self.d_c, self.w, self.y = x_new, self.t + h, d_c, w, y
        return self.y

    def _integrate(self, tau: np.ndarray, h: float) -> np.ndarray:
        cfg = self.config
        current = cfg.current if cfg.current.any() else None
        if cfg.integrator == "solve_ivp":
            return self._solve_ivp(tau, h, current)
        n = float(h) / float(cfg.max_step)       # Python floats: inf, no warning
        if not n - 1e-9 <= cfg.max_substeps:   # also catches an overflow to inf
            needed = math.ceil(n - 1e-9) if n < 1e15 else f"{n:.3g}"   # inf: no ceil
            raise InputError(
                f"a step of {h} s needs {needed} RK4 steps of at most "
                f"'max_step' = {cfg.max_step} s, more than 'max_substeps' = "
                f"{cfg.max_substeps}: refused (use shorter communication steps, or raise "
                "'max_step' or 'max_substeps')")
        substeps = max(1, math.ceil(n - 1e-9))
        if self._kernel is not None:
            x = self._kernel.run(self.x, tau, self.d_c, self.w, current, h, substeps)
            if x is not None:                  # None: the library is gone (warned)
                return x
        if current is None:
            return integrate(self.params, self.x, tau, h, d_c=self.d_c, w=self.w,
                             substeps=substeps)
        x = self.x.copy()
        hs = h / substeps
        for _ in range(substeps):
            k1 = f_current(self.params, x, tau, None, self.d_c, self.w, current)
            k2 = f_current(self.params, x + 0.5 * hs * k1, tau, None, self.d_c, self.w, current)
            k3 = f_current(self.params, x + 0.5 * hs * k2, tau, None, self.d_c, self.w, current)
            k4 = f_current(self.params, x + hs * k3, tau, None, self.d_c, self.w, current)
            x = x + hs / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
        return x

    def _solve_ivp(self, tau: np.ndarray, h: float, current) -> np.ndarray:
        """DOP853 over [0, h], stepped as ``solve_ivp`` steps it (the same result, bit for
        bit) but at most ``max_substeps`` steps. A run that fails or stops short of h is
        an error, never a result: with an absurd input (tau = 1e300) scipy's step size
        underflows and ``solve_ivp`` returns its unadvanced start value."""
        cfg = self.config

        def fun(_t, x):
            return f_current(self.params, x, tau, None, self.d_c, self.w, current)

        where = f"solve_ivp (DOP853) from t = {self.t} s over {h} s"
        with np.errstate(over="ignore", invalid="ignore", divide="ignore"):
            solver = DOP853(fun, 0.0, self.x, h, rtol=cfg.rtol, atol=cfg.atol)
            steps, message = 0, ""
            while solver.status == "running":
                if steps >= cfg.max_substeps:
                    raise NumericalError(
                        f"{where} took 'max_substeps' = {cfg.max_substeps} steps and "
                        f"reached only t + {solver.t} s: refused (use shorter communication "
                        "steps, or raise 'max_substeps', 'rtol' or 'atol')")
                message = solver.step()
                steps += 1
        if solver.status != "finished" or solver.t != h:
            raise NumericalError(f"{where} did not advance to t + h: {message} "
                                 f"(tau = {tau.tolist()})")
        return solver.y
