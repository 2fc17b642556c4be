"""FMU AUVPlant: the 3-DOF AUV of SPEC §1 (thin shell over auvftc.model.plant.Plant)."""

import numpy as np

from auvftc.model.dynamics import INPUT_NAMES, INPUT_UNITS, STATE_NAMES, STATE_UNITS
from auvftc.errors import ConfigError
from auvftc.fmi.slave import (INPUT, INPUT_LABELS, NED_LABELS, OUTPUT, PARAM, STATE_LABELS,
                              AuvftcSlave, check_choice, quote_variables, rename_keys)
from auvftc.clib import KERNELS
from auvftc.model.aiding import AIDING_FIELDS
from auvftc.model.plant import INTEGRATORS, Plant, PlantConfig
from auvftc.model.vehicle import DEFAULT_MODEL, VehicleParams, load_vehicle

_M_ENTRIES = ((0, 0), (1, 1), (1, 2), (2, 2))
_M_UNITS = ("kg", "kg", "kg.m", "kg.m2")
_D_UNITS = ("kg/s", "kg/s", "kg.m/s", "kg/s", "kg/s", "kg.m/s", "kg.m/s", "kg.m/s", "kg.m2/s")
_DOF = ("surge", "sway", "yaw")
#: units and meanings of the aiding sensors' parameters (model.aiding.AIDING_FIELDS order;
#: docs/spec.md §1, "Aiding sensors")
_AIDING_UNITS = ("s", "m", "s", "1", "m", "1", "rad", "rad/s0.5", "rad")
_AIDING_DESCRIPTIONS = (
    "time between acoustic pings (> 0; aiding = true)",
    "acoustic fix noise standard deviation per axis (aiding = true)",
    "delay from an acoustic fix's time of validity to its delivery (aiding = true)",
    "probability per acoustic fix of an outlier, in [0, 1] (aiding = true)",
    "outlier size per axis of an acoustic fix, sign +-1 per axis (aiding = true)",
    "probability per ping that the acoustic fix is lost, in [0, 1] (aiding = true)",
    "white noise standard deviation of the gyro heading heading2 (aiding = true)",
    "intensity of the random-walk bias of heading2 [rad/sqrt(s)] (aiding = true)",
    "initial bias of heading2 (aiding = true)")
#: PlantConfig field -> the FMU variables that hold it (for parameter messages)
_CONFIG_VARIABLES = {"x0": [f"x0.{n}" for n in STATE_NAMES],
                     "meas_std": [f"meas_std.{n}" for n in STATE_NAMES],
                     "drift0": ["drift0.x", "drift0.y"], "current": ["current.x", "current.y"],
                     "process_std": [f"process_std.{n}" for n in INPUT_NAMES]}
#: VehicleParams field -> the inline FMU variables that hold it
_VEHICLE_VARIABLES = {
    "M": quote_variables([f"vehicle.M[{i + 1},{j + 1}]" for i, j in _M_ENTRIES]),
    "D_lin": quote_variables([f"vehicle.D[{i},{j}]" for i in (1, 3) for j in (1, 3)]),
    "D_quad": quote_variables([f"vehicle.D_quad[{i}]" for i in (1, 3)])}


class AUVPlant(AuvftcSlave):
    """3-DOF AUV plant: applied tau in; true eta, nu, measured y and drift force out."""

    description = ("3-DOF AUV (SPEC §1, thesis eq. 2.10): applied tau in; true eta/nu, "
                   "measured y = x + n and the NED current drift force out")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        base = load_vehicle(self.model_path(DEFAULT_MODEL))
        cfg = PlantConfig()
        self.model = DEFAULT_MODEL
        self.inline_model = False
        self.integrator = cfg.integrator
        self.kernel = cfg.kernel
        self.M = np.array([base.M[i, j] for i, j in _M_ENTRIES])
        self.D = base.D_lin.ravel().copy()
        self.D_quad = base.D_quad.copy()
        self.x0 = cfg.x0.copy()
        self.meas_std = cfg.meas_std.copy()
        self.noise = np.array([cfg.drift_sigma, cfg.drift_bound, cfg.max_step,
                               cfg.rtol, cfg.atol])
        self.drift0 = cfg.drift0.copy()
        self.current = cfg.current.copy()
        self.process_std = cfg.process_std.copy()
        self.meas_noise = cfg.meas_noise
        self.seed = cfg.seed
        self.tau = np.zeros(3)
        self.x = self.x0.copy()
        self.y = self.x0.copy()
        self.d_c = np.zeros(3)
        self.aiding = cfg.aiding
        self.aid_params = np.array([getattr(cfg, name) for name in AIDING_FIELDS])
        self.fix = np.zeros(3)              # fix.x [m], fix.y [m], fix.t [s]
        self.fix_valid = False
        self.heading2 = np.zeros(2)         # heading2, heading2_bias [rad]
        self.plant = None

        self.string("model", lambda: self.model,
                    "vehicle model file (path) or name of a bundled model: thesis_code, "
                    "thesis_text", lambda v: setattr(self, "model", v))
        self.boolean("inline_model", lambda: self.inline_model, PARAM,
                     "use the inline vehicle.* values instead of the model file",
                     lambda v: setattr(self, "inline_model", bool(v)))
        self.reals([f"vehicle.M[{i + 1},{j + 1}]" for i, j in _M_ENTRIES], self.M, PARAM,
                   _M_UNITS, [f"inertia matrix entry M[{i + 1},{j + 1}] ({_DOF[i]}-{_DOF[j]}) "
                              "incl. added mass (inline model)" for i, j in _M_ENTRIES])
        self.reals([f"vehicle.D[{i},{j}]" for i in range(1, 4) for j in range(1, 4)], self.D,
                   PARAM, _D_UNITS, [f"linear damping matrix entry D_lin[{i + 1},{j + 1}] "
                                     f"({_DOF[i]}-{_DOF[j]}) (inline model)"
                                     for i in range(3) for j in range(3)])
        self.reals([f"vehicle.D_quad[{i}]" for i in range(1, 4)], self.D_quad, PARAM,
                   ("kg/m", "kg/m", "kg.m2"),
                   [f"quadratic damping magnitude of the |{n}| {n} term ({dof}) (inline model)"
                    for n, dof in zip(STATE_NAMES[3:], _DOF)])
        self.reals([f"x0.{n}" for n in STATE_NAMES], self.x0, PARAM, STATE_UNITS,
                   [f"initial {c}" for c in STATE_LABELS])
        self.boolean("meas_noise", lambda: self.meas_noise, PARAM,
                     "add measurement noise n ~ N(0, diag(meas_std)^2) to y",
                     lambda v: setattr(self, "meas_noise", bool(v)))
        self.reals([f"meas_std.{n}" for n in STATE_NAMES], self.meas_std, PARAM, STATE_UNITS,
                   [f"measurement noise standard deviation of the {c}" for c in STATE_LABELS])
        # the seed is unsigned 32-bit; the fmi2Integer (signed 32-bit) carries its bits
        self.integer("seed", lambda: self.seed - 2 ** 32 if self.seed >= 2 ** 31 else self.seed,
                     PARAM, "seed of every random stream (noise, drift, process force, aiding "
                     "sensors)",
                     lambda v: setattr(self, "seed", int(v) & 0xFFFFFFFF))
        self.reals(["drift_sigma", "drift_bound", "max_step", "rtol", "atol"], self.noise,
                   PARAM, ("N/s0.5", "N", "s", "1", "1"),
                   ["intensity of the random-walk drift force [N/sqrt(s)] (0: constant drift)",
                    "bound on the magnitude of the random-walk drift force",
                    "largest step of the fixed-step RK4 integrator (integrator = rk4)",
                    "relative tolerance of solve_ivp (integrator = solve_ivp)",
                    "absolute tolerance of solve_ivp (integrator = solve_ivp)"])
        self.reals(["drift0.x", "drift0.y"], self.drift0, PARAM, "N",
                   [f"initial {c} component of the NED drift force" for c in NED_LABELS])
        self.reals(["current.x", "current.y"], self.current, PARAM, "m/s",
                   [f"{c} component of the constant NED current velocity" for c in NED_LABELS])
        self.reals([f"process_std.{n}" for n in INPUT_NAMES], self.process_std, PARAM,
                   INPUT_UNITS, [f"standard deviation of the process {c} disturbance (body "
                                 "frame, held per step)" for c in INPUT_LABELS])
        self.string("integrator", lambda: self.integrator,
                    "plant integrator: rk4 (fixed step max_step) or solve_ivp (DOP853)",
                    lambda v: setattr(self, "integrator", v))
        self.reals([f"tau.{n}" for n in INPUT_NAMES], self.tau, INPUT, INPUT_UNITS,
                   [f"applied {c} (after actuator faults)" for c in INPUT_LABELS])
        self.reals([f"eta.{n}" for n in STATE_NAMES[:3]], self.x[:3], OUTPUT, STATE_UNITS[:3],
                   [f"true {c} (NED pose)" for c in STATE_LABELS[:3]])
        self.reals([f"nu.{n}" for n in STATE_NAMES[3:]], self.x[3:], OUTPUT, STATE_UNITS[3:],
                   [f"true {c} (body frame)" for c in STATE_LABELS[3:]])
        self.reals([f"y.{n}" for n in STATE_NAMES], self.y, OUTPUT, STATE_UNITS,
                   [f"measured {c} (true value plus noise)" for c in STATE_LABELS])
        self.reals(["d_c.x", "d_c.y"], self.d_c, OUTPUT, "N",
                   [f"{c} component of the current drift force acting over the next step"
                    for c in NED_LABELS])
        self.register_max_substeps("integrator steps (RK4 steps of at most max_step, or "
                                   "solve_ivp's DOP853 steps)")
        # registered last: the earlier value references are unchanged
        self.string("kernel", lambda: self.kernel,
                    "plant step (integrator = rk4): fast (the compiled C plant core, shipped "
                    "in the FMU) or reference (Python); the same state to the last bit",
                    lambda v: setattr(self, "kernel", v))
        # the aiding sensors (docs/spec.md §1, "Aiding sensors"), registered after every
        # other variable: the earlier value references are unchanged
        self.boolean("aiding", lambda: self.aiding, PARAM,
                     "switch on the aiding sensors: an acoustic position fix (fix.*) and a "
                     "gyro heading with a drifting bias (heading2), from streams of their "
                     "own (every other output is the same either way); off: fix.* and "
                     "heading2* stay 0",
                     lambda v: setattr(self, "aiding", bool(v)))
        self.reals(list(AIDING_FIELDS), self.aid_params, PARAM, _AIDING_UNITS,
                   list(_AIDING_DESCRIPTIONS))
        self.reals(["fix.x", "fix.y"], self.fix, OUTPUT, "m",
                   [f"{c} of the last delivered acoustic fix (held; 0 before the first)"
                    for c in NED_LABELS])
        self.reals(["fix.t"], self.fix[2:], OUTPUT, "s",
                   "time of validity of the last delivered acoustic fix (held; 0 before "
                   "the first)")
        self.boolean("fix.valid", lambda: self.fix_valid, OUTPUT,
                     "true only at the communication point where a new acoustic fix is "
                     "delivered")
        self.reals(["heading2", "heading2_bias"], self.heading2, OUTPUT, "rad",
                   ["gyro heading at this communication point (true heading plus bias "
                    "plus white noise)", "true bias of heading2 at this communication "
                    "point (for metrics; not a measurement)"])

    def _vehicle(self) -> VehicleParams:
        try:
            base = load_vehicle(self.model_path(self.model))
        except ConfigError as exc:
            raise ConfigError(f"parameter 'model' = {self.model!r}: {exc}") from exc
        if not self.inline_model:
            return base
        M = np.zeros((3, 3))
        for value, (i, j) in zip(self.M, _M_ENTRIES):
            M[i, j] = M[j, i] = value
            if i == j and not value > 0:
                raise ConfigError(f"parameter 'vehicle.M[{i + 1},{j + 1}]' = {value}: "
                                  "a mass or inertia must be positive")
        try:
            return base.replace(name="inline", M=M, D_lin=self.D.reshape(3, 3),
                                D_quad=self.D_quad.copy())
        except ConfigError as exc:
            message = str(exc).removeprefix("vehicle 'inline': ")
            raise ConfigError("inline vehicle (inline_model = true): "
                              + rename_keys(message, _VEHICLE_VARIABLES.get)) from exc

    def _config_variables(self, key: str) -> str | None:
        """The FMU variables behind a PlantConfig key of a message: the entries that are
        not finite (or negative, for a standard deviation), else all of them."""
        names = _CONFIG_VARIABLES.get(key)
        if names is None:
            return None
        values = getattr(self, key)
        bad = ~np.isfinite(values) | ((values < 0) if key.endswith("_std") else False)
        if bad.any():
            return ", ".join(f"'{n}'" for n, b in zip(names, bad) if b)
        return quote_variables(names)

    def configure(self):
        check_choice(self.integrator, "integrator", INTEGRATORS)
        check_choice(self.kernel, "kernel", KERNELS)
        drift_sigma, drift_bound, max_step, rtol, atol = self.noise
        try:
            cfg = PlantConfig(x0=self.x0.copy(), meas_std=self.meas_std.copy(),
                              meas_noise=self.meas_noise, drift_sigma=drift_sigma,
                              drift_bound=drift_bound, drift0=self.drift0.copy(),
                              current=self.current.copy(), process_std=self.process_std.copy(),
                              seed=self.seed, integrator=self.integrator, max_step=max_step,
                              rtol=rtol, atol=atol, max_substeps=self.max_substeps,
                              kernel=self.kernel, aiding=self.aiding,
                              **{name: float(v) for name, v in zip(AIDING_FIELDS,
                                                                   self.aid_params)})
        except ConfigError as exc:
            raise ConfigError(rename_keys(str(exc), self._config_variables)) from exc
        self.plant = Plant(self._vehicle(), cfg)
        self._publish()

    def _publish(self):
        self.x[:] = self.plant.x
        self.y[:] = self.plant.y
        self.d_c[:] = self.plant.d_c
        aid = self.plant.aid
        if aid is None:                     # aiding = false: the start values
            self.fix[:], self.fix_valid, self.heading2[:] = 0.0, False, 0.0
        else:
            self.fix[:] = aid.fix_x, aid.fix_y, aid.fix_t
            self.fix_valid = bool(aid.fix_valid)
            self.heading2[:] = aid.heading2, self.plant.aid_bias

    def step(self, t, h):
        self.plant.step(self.tau, h)
        self._publish()
