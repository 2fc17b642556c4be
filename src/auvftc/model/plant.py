"""The simulated AUV (SPEC §1): true state, disturbances, measurement.

A small class with a step API. The true state is integrated with the input held over
each communication step (zero-order hold), by fixed-step RK4 with steps of at most
``max_step`` (default) or by scipy's adaptive ``solve_ivp`` (``integrator = "solve_ivp"``).
The drift force and the process force are held over a step too and advanced after it.

With ``kernel = "fast"`` (the default) and ``integrator = "rk4"`` the whole sample runs
in the standalone C plant core (``standalone/c/plant_core.c``, the core of the
standalone AUVPlant FMU) through ctypes, one call per step
(:mod:`auvftc.model.kernel.core`): the RK4, the drift random walk, the process force
and the measurement draws, so the plant's numerics exist once; the same state to the
last bit (docs/performance.md, "The compiled fast path"). ``kernel = "reference"`` is
the Python code below, kept as the oracle; without a C compiler the fast path falls
back to it with a :class:`~auvftc.clib.KernelFallbackWarning` (``Plant.kernel`` /
``Plant.kernel_note`` say which path runs). ``integrator = "solve_ivp"`` always runs
scipy's DOP853 in Python: it is the named reference integrator, and the core's C
DOP853 agrees with it only to about 1e-11 (plant_core.h), not bit for bit.
With ``aiding = true`` the plant also carries the aiding sensors (an acoustic position
fix and a second, gyro heading: :mod:`auvftc.model.aiding`, docs/spec.md §1, "Aiding
sensors"), drawn from two streams of their own after the state and y, so x, y, d_c and
w are those of the same plant without them; the fast path runs them in the C plant core
too (bit for bit the Python suite, :class:`~auvftc.model.aiding.AidingSuite`).
The work of one step is bounded: more than ``max_substeps`` integrator steps (RK4 steps,
or DOP853 steps) is refused, and a step whose solution does not reach t + h finite is
refused too (the plant then keeps its state).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from . import disturbances as dist
from ..clib import KERNELS, warn_fallback
from ..config import as_array, as_choice, as_float, as_int, check_keys, frozen
from .aiding import AIDING_FIELDS, AidingConfig, AidingSample, AidingSuite
from .dynamics import NX, f_current, integrate
from ..errors import ConfigError, InputError, NumericalError
from .kernel.core import CoreRefusal, core_covers, plant_core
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
#: the aiding sensors' default settings (the defaults of PlantConfig's fields of the
#: same names)
_AIDING = AidingConfig()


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
    whole rk4 step in the C plant core, falling back to "reference" with a warning when
    no C compiler is available) or "reference" (the Python code, the oracle); both give
    the same state (docs/performance.md). solve_ivp has no compiled path, nor have a
    seed >= 2^32 or max_substeps >= 2^31 (the core's integer types).

    aiding (default false) switches on the aiding sensors (docs/spec.md §1, "Aiding
    sensors"; on both paths; the fast path takes a fix_latency_s of at most 60
    fix_period_s, the core's queue of fixes in flight) with fix_period_s [s], fix_std [m],
    fix_latency_s [s], fix_outlier_rate [1], fix_outlier_size [m], fix_dropout_rate [1],
    heading2_std [rad], heading2_rw [rad/sqrt(s)], heading2_bias0 [rad]
    (:class:`~auvftc.model.aiding.AidingConfig`; validated whether aiding is on or not).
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
    aiding: bool = False
    fix_period_s: float = _AIDING.fix_period_s
    fix_std: float = _AIDING.fix_std
    fix_latency_s: float = _AIDING.fix_latency_s
    fix_outlier_rate: float = _AIDING.fix_outlier_rate
    fix_outlier_size: float = _AIDING.fix_outlier_size
    fix_dropout_rate: float = _AIDING.fix_dropout_rate
    heading2_std: float = _AIDING.heading2_std
    heading2_rw: float = _AIDING.heading2_rw
    heading2_bias0: float = _AIDING.heading2_bias0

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
        if not isinstance(self.aiding, bool):
            raise ConfigError(f"'aiding' must be true or false, got {self.aiding!r}")
        aiding = AidingConfig.from_plant_config(self)      # checks and floats the fields
        for name in AIDING_FIELDS:
            object.__setattr__(self, name, getattr(aiding, name))

    def aiding_config(self) -> AidingConfig | None:
        """The aiding sensors' settings, or None with ``aiding = false``."""
        return AidingConfig.from_plant_config(self) if self.aiding else None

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
    force acting over the next step. On the fast path they are copies of the C core's
    state taken after each call (fresh arrays each step, as on the reference path;
    writing into them does not change the plant). ``aid``: the aiding sensors' sample at
    t (:class:`~auvftc.model.aiding.AidingSample`) and ``aid_bias`` [rad] the true bias
    of its heading2 at t, both None with ``aiding = false`` (docs/spec.md §1, "Aiding
    sensors").
    """

    def __init__(self, params: VehicleParams, config: PlantConfig | None = None) -> None:
        self.params = params
        self.config = config or PlantConfig()
        #: the path that runs ("fast": the C plant core, or "reference") and why
        self.kernel, self.kernel_note = "reference", f"kernel = {self.config.kernel!r}"
        self._core = None
        aiding = self.config.aiding_config()
        #: the aiding sensors (None: aiding = false), drawing from their own streams
        self._aiding = None if aiding is None else AidingSuite(aiding, self.config.seed)
        self.aid: AidingSample | None = None
        self.aid_bias: float | None = None
        if self.config.kernel == "fast":
            uncovered = core_covers(self.config)
            if uncovered:                       # no compiled path for it: not a fallback
                self.kernel_note = uncovered
            else:
                self._core, why = plant_core(params, self.config)
                if self._core is None:
                    warn_fallback("plant core", why)
                    self.kernel_note = f"fast kernel unavailable: {why}"
                else:
                    self.kernel, self.kernel_note = "fast", why   # names the library
        self.reset()

    def _publish(self, out: np.ndarray) -> None:
        """The attributes from the core's published state out (25,) (kernel.core OUT_*;
        ``aid`` and ``aid_bias`` from its aiding sample when aiding is on)."""
        self.t = float(out[0])
        self.x, self.y, self.d_c, self.w = out[1:7], out[7:13], out[13:16], out[16:19]
        if self._aiding is not None:
            a = out[19:25].tolist()             # Python floats, as the suite's
            self.aid = AidingSample(a[0], a[1], a[2], a[3] != 0.0, a[4])
            self.aid_bias = a[5]

    def _drop_core(self) -> None:
        """The core's library is gone (a state restored in a process without it):
        continue on the reference path from the core's streams and aiding suite state
        (warned once)."""
        why = self._core.why_unavailable()
        self._rng = self._core.streams()
        if self._aiding is not None:
            for name, value in self._core.aiding_state().items():
                setattr(self._aiding, name, value)
        self._core = None
        warn_fallback("plant core", why)
        self.kernel, self.kernel_note = "reference", f"fast kernel unavailable: {why}"

    def reset(self) -> None:
        """Back to t = 0, x = x0, with the random streams restarted from the seed."""
        if self._core is not None:
            out = self._core.reset()
            if out is not None:
                self._publish(out)
                return
            self._drop_core()
        cfg = self.config
        self._rng = dist.streams(cfg.seed)
        self.t = 0.0
        self.x = np.array(cfg.x0, dtype=float)
        self.d_c = np.array([cfg.drift0[0], cfg.drift0[1], 0.0])
        self.w = dist.process_force(cfg.process_std, self._rng["process"])
        self.y = self._measure(self.x)
        if self._aiding is not None:
            self.aid = self._aiding.reset(self.x, self.t)
            self.aid_bias = self._aiding.bias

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
        overflowed (absurd noise settings; the plant keeps its state; on the reference
        path its random streams have moved on, the C plant core of the fast path keeps
        them where they were), or an aiding value (``aid``; its suite keeps its state).
        """
        tau = np.asarray(tau, dtype=float)
        if self._core is not None:
            if tau.shape != (3,):
                raise InputError(f"'tau' must be 3 finite values, got {tau.tolist()}")
            try:
                out = self._core.step(tau, float(h))
            except CoreRefusal as exc:
                # the core checks what the lines below check: the same refusals, reported
                # with the plant's own messages and kinds (its state is unchanged)
                self._check_input(tau, h)
                self._substeps(h)
                raise NumericalError(str(exc)) from None
            if out is not None:
                self._publish(out)
                return self.y
            self._drop_core()
        self._check_input(tau, h)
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
        if self._aiding is not None:
            # after everything else, from its own streams: x, y, d_c, w are unchanged by
            # it; a refusal here leaves the suite as it was
            self.aid = self._aiding.step(h, self.t + h, x_new)
            self.aid_bias = self._aiding.bias
        self.x, self.t, self.d_c, self.w, self.y = x_new, self.t + h, d_c, w, y
        return self.y

    @staticmethod
    def _check_input(tau: np.ndarray, h: float) -> None:
        """InputError unless tau (3,) is finite and h [s] positive and finite."""
        if tau.shape != (3,) or not np.isfinite(tau).all():
            raise InputError(f"'tau' must be 3 finite values, got {tau.tolist()}")
        if not (h > 0 and math.isfinite(h)):
            raise InputError(f"step size must be positive and finite, got {h}")

    def _substeps(self, h: float) -> int:
        """The RK4 steps of a step of h [s] (steps of at most max_step); InputError if
        more than max_substeps (plant_core.c integrate_rk4 counts them the same way)."""
        cfg = self.config
        n = float(h) / float(cfg.max_step)       # Python floats: inf, no warning
        if not n - 1e-9 <= cfg.max_substeps:   # also catches an overflow to inf
            needed = math.ceil(n - 1e-9) if n < 1e15 else f"{n:.3g}"   # inf: no ceil
            raise InputError(
                f"a step of {h} s needs {needed} RK4 steps of at most "
                f"'max_step' = {cfg.max_step} s, more than 'max_substeps' = "
                f"{cfg.max_substeps}: refused (use shorter communication steps, or raise "
                "'max_step' or 'max_substeps')")
        return max(1, math.ceil(n - 1e-9))

    def _integrate(self, tau: np.ndarray, h: float) -> np.ndarray:
        cfg = self.config
        current = cfg.current if cfg.current.any() else None
        if cfg.integrator == "solve_ivp":
            return self._solve_ivp(tau, h, current)
        substeps = self._substeps(h)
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
            from scipy.integrate import DOP853  # only here: an FMU starts without scipy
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
