"""Slave bases for the observer and controller FMUs (SPEC §10).

``fmus/KalmanFilter.py``, ``fmus/ExtendedKalmanFilter.py`` and ``fmus/DualEKF.py``
subclass :class:`ObserverSlave`; ``fmus/MPCRNN.py``, ``fmus/NMPC.py`` and
``fmus/LinearMPC.py`` subclass :class:`ControllerSlave`. They only pick the library class;
the variable map lives here once. Settings fields become parameters through
:class:`auvftc.fmi.binder.SettingsBinder`.

Both kinds are discrete-time units with sample time ``Ts``: a ``doStep`` from t_k uses
the inputs set at t_k and publishes the result (x_hat(k), or u(k)) as its outputs; the
communication step must equal ``Ts``.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pythonfmu.enums import Fmi2Status

from ..controllers import CONTROLLERS, reference_from_dict
from ..model.dynamics import INPUT_NAMES, INPUT_UNITS, STATE_NAMES, STATE_UNITS
from ..errors import ConfigError, InputError
from .binder import SettingsBinder
from .slave import INPUT, OUTPUT, PARAM, AuvftcSlave
from ..observers import OBSERVER_KINDS, make_observer
from ..model.vehicle import DEFAULT_MODEL, load_vehicle

_SQ = ("m2", "m2", "rad2", "m2/s2", "m2/s2", "rad2/s2")
_Q_INTENSITY = ("m2/s", "m2/s", "rad2/s", "m2/s3", "m2/s3", "rad2/s3")
_X_WEIGHT = ("1/m2", "1/m2", "1/rad2", "s2/m2", "s2/m2", "s2/rad2")
_U_WEIGHT = ("1/N2", "1/N2", "1/(N.m)2")
#: communication steps within this of Ts [s] are accepted as Ts
_TS_TOLERANCE = 1e-9

OBSERVER_UNITS = {"Ts": "s", "x0": STATE_UNITS, "P0": _SQ, "R": _SQ, "Re": _SQ,
                  "Q": _Q_INTENSITY, "u0": INPUT_UNITS, "drift0": "N", "drift_q": "N2/s",
                  "drift_P0": "N2"}
OBSERVER_DESCRIPTIONS = {
    "Ts": "sample time (must equal the communication step)",
    "x0": "initial state estimate",
    "P0": "initial state covariance",
    "R": "measurement noise covariance",
    "Q": "process noise intensity (continuous time)",
    "Re": "measurement noise covariance of the weight filter",
    "Pw0": "initial covariance of gamma_hat",
    "gamma0": "initial effectiveness estimate",
    "lambda_w": "forgetting factor of the weight (gamma) filter",
    "lambda_x": "forgetting factor of the state filter",
    "gamma_min": "lower clamp of gamma_hat", "gamma_max": "upper clamp of gamma_hat",
    "derivative": "dx/dgamma: recurrent (eq. 4.5-4.7, 4.11) or static",
    "forgetting": "uniform or directional forgetting of P_gamma (the covariance of gamma_hat)",
    "drift_aware": "also estimate the NED drift force (augmented state)",
    "u0": "input at which the KF linearises",
}
CONTROLLER_UNITS = {"Ts": "s", "Q": _X_WEIGHT, "R": _U_WEIGHT, "u0": INPUT_UNITS,
                    "du_min": INPUT_UNITS, "du_max": INPUT_UNITS, "x0": STATE_UNITS,
                    "gtol": "1", "xtol": "1", "ftol": "1", "mu0": "1"}
CONTROLLER_DESCRIPTIONS = {
    "Ts": "sample time (must equal the communication step)",
    "N": "prediction horizon (samples)", "Nu": "control horizon (samples)",
    "Q": "output weight", "R": "input-increment weight",
    "u0": "input u(-1) before the first sample",
    "du_min": "lower input-increment limit", "du_max": "upper input-increment limit",
    "qp_backend": "QP solver: rnn (projection neural network) or osqp",
    "dmc_offset": "add the DMC offset d(k) = y(k) - y(k|k-1) (eq. 2.38-2.39)",
    "output_constraints": "enforce |r| <= r_max and |psi| <= psi_max over the horizon",
    "x0": "state at which the linear MPC linearises",
}
STATUS_CODES = {"ok": 0, "warning": 1, "fallback": 2}


def _check_ts(h: float, Ts: float) -> None:
    if abs(h - Ts) > _TS_TOLERANCE:
        raise InputError(f"communication step {h} s differs from the sample time "
                         f"parameter 'Ts' = {Ts} s")


class ObserverSlave(AuvftcSlave):
    """y (6) and the applied command u (3) in; x_hat, gamma_hat, covariances out."""

    observer_kind: ClassVar[str] = "ekf"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        settings_type = OBSERVER_KINDS[self.observer_kind][1]
        self.model = DEFAULT_MODEL
        self.string("model", lambda: self.model, "vehicle model the observer uses (file path "
                    "or bundled name: thesis_code, thesis_text)",
                    lambda v: setattr(self, "model", v))
        self.binder = SettingsBinder(self, settings_type, OBSERVER_UNITS, OBSERVER_DESCRIPTIONS)
        default = self.binder.default
        self.y = np.array(default.x0, dtype=float)
        self.u = np.zeros(3)
        self.x_hat = np.array(default.x0, dtype=float)
        self.gamma_hat = np.ones(3)
        self.P_diag = np.diag(default.P0).astype(float).copy()
        self.scalars = np.array([0.0, 0.0])          # innovation_norm, step_time
        self.status = 0
        self.obs = None
        self.reals([f"y.{n}" for n in STATE_NAMES], self.y, INPUT, STATE_UNITS,
                   "measured {name} at t_k")
        self.reals([f"u.{n}" for n in INPUT_NAMES], self.u, INPUT, INPUT_UNITS,
                   "command {name} applied over the previous sample, u(k-1)")
        self.reals([f"x_hat.{n}" for n in STATE_NAMES], self.x_hat, OUTPUT, STATE_UNITS,
                   "state estimate {name} at t_k")
        self.reals([f"gamma_hat[{i}]" for i in (1, 2, 3)], self.gamma_hat, OUTPUT, "1",
                   "estimated effectiveness of actuator {i} (1 for KF/EKF)")
        self.reals([f"P_diag[{i}]" for i in range(1, 7)], self.P_diag, OUTPUT, _SQ,
                   "diagonal entry {i} of the state covariance")
        self.reals(["innovation_norm", "step_time"], self.scalars, OUTPUT, ("1", "s"),
                   "{name}: Mahalanobis norm of the innovation (-1 if the sample was "
                   "rejected); wall time of the observer step")
        self.integer("status", lambda: self.status, OUTPUT,
                     "0 ok, 1 sample rejected or numerical failure (estimate held; logged)")
        self.d_hat = np.zeros(2)
        self.reals(["d_hat.x", "d_hat.y"], self.d_hat, OUTPUT, "N",
                   "estimated NED drift force {name} (0 unless the dual EKF is drift_aware)")
        self._extra_outputs()

    def _extra_outputs(self) -> None:
        """Further outputs (the dual EKF's); none for KF and EKF."""

    def configure(self):
        try:
            params = load_vehicle(self.model_path(self.model))
        except ConfigError as exc:
            raise ConfigError(f"parameter 'model' = {self.model!r}: {exc}") from exc
        self.settings = self.binder.build()
        self.obs = make_observer(self.observer_kind, params, self.settings)
        self.x_hat[:] = self.settings.x0

    def step(self, t, h):
        _check_ts(h, self.settings.Ts)
        out = self.obs.step(self.y, self.u)
        self.x_hat[:] = out.x_hat
        self.gamma_hat[:] = out.gamma_hat
        self.P_diag[:] = out.P_diag
        self.scalars[:] = (out.innovation_norm, out.step_time)
        self.status = 0 if out.ok else 1
        self.d_hat[:] = out.d_hat[:2]
        if not out.ok:
            self.log(f"t = {t:g} s: {out.status}", Fmi2Status.warning)
        self._publish_extra(out)

    def _publish_extra(self, out) -> None:
        pass


class DualObserverSlave(ObserverSlave):
    """The dual EKF's extra outputs: fault flags, detection times, Pw_diag (diagonal of P_gamma), drift estimate."""

    observer_kind = "dual_ekf"

    def _extra_outputs(self):
        self.Pw_diag = np.diag(self.binder.default.Pw0).astype(float).copy()
        self.detection_time = np.full(3, -1.0)
        self.detected = [False, False, False]
        self.reals([f"Pw_diag[{i}]" for i in (1, 2, 3)], self.Pw_diag, OUTPUT, "1",
                   "diagonal entry {i} of the covariance of gamma_hat")
        self.reals([f"detection_time[{i}]" for i in (1, 2, 3)], self.detection_time, OUTPUT,
                   "s", "time t_d at which a fault of actuator {i} was detected (-1: none)")
        for i in range(3):
            self.boolean(f"fault_detected[{i + 1}]", lambda j=i: self.detected[j], OUTPUT,
                         f"a fault of actuator {i + 1} has been detected (FDI test)")

    def _publish_extra(self, out):
        self.Pw_diag[:] = out.Pw_diag
        self.detection_time[:] = out.detection_time
        self.detected[:] = [bool(b) for b in out.fault_detected]


REFERENCE_KINDS = ("", "setpoint", "cosine", "waypoints")


class ControllerSlave(AuvftcSlave):
    """x_hat (6) and gamma_hat (3) in; tau_cmd (3) and telemetry out."""

    controller_kind: ClassVar[str] = "mpc"
    fixed_settings: ClassVar[dict] = {}

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        settings_type = CONTROLLERS[self.controller_kind][1]
        self.model = DEFAULT_MODEL
        self.string("model", lambda: self.model, "vehicle model the controller uses (file "
                    "path or bundled name: thesis_code, thesis_text)",
                    lambda v: setattr(self, "model", v))
        self.binder = SettingsBinder(self, settings_type, CONTROLLER_UNITS,
                                     CONTROLLER_DESCRIPTIONS, skip=tuple(self.fixed_settings))
        self.ref_kind = ""
        self.ref_waypoints = ""
        self.ref = {k: np.zeros(3) for k in ("point", "amplitude", "omega", "phase", "offset")}
        self.string("reference.kind", lambda: self.ref_kind,
                    "reference trajectory: setpoint, cosine, waypoints, or empty to keep the "
                    "settings' reference (default: the Chapter 4 cosine)",
                    lambda v: setattr(self, "ref_kind", v))
        units = ("m", "m", "rad")
        self.reals([f"reference.point[{i}]" for i in (1, 2, 3)], self.ref["point"], PARAM,
                   units, "setpoint component {i} [x, y, psi]")
        self.reals([f"reference.offset[{i}]" for i in (1, 2, 3)], self.ref["offset"], PARAM,
                   units, "cosine reference offset {i}: r = offset + amplitude cos(omega t + phase)")
        self.reals([f"reference.amplitude[{i}]" for i in (1, 2, 3)], self.ref["amplitude"],
                   PARAM, units, "cosine reference amplitude {i}")
        self.reals([f"reference.omega[{i}]" for i in (1, 2, 3)], self.ref["omega"], PARAM,
                   "rad/s", "cosine reference angular frequency {i}")
        self.reals([f"reference.phase[{i}]" for i in (1, 2, 3)], self.ref["phase"], PARAM,
                   "rad", "cosine reference phase {i}")
        self.string("reference.waypoints", lambda: self.ref_waypoints,
                    "waypoints as numbers 't x y psi; t x y psi; ...' (parsed as numbers, "
                    "never evaluated)", lambda v: setattr(self, "ref_waypoints", v))
        self.x_hat = np.zeros(6)
        self.gamma_hat = np.ones(3)
        self.d_hat = np.zeros(2)
        self.tau_cmd = np.array(self.binder.default.u0, dtype=float)
        self.telemetry = np.zeros(2)                    # solve_time, violation
        self.iterations = 0
        self.status = 0
        self.fallback = False
        self.ctrl = None
        self.reals([f"x_hat.{n}" for n in STATE_NAMES], self.x_hat, INPUT, STATE_UNITS,
                   "state estimate {name} at t_k")
        self.reals([f"gamma_hat[{i}]" for i in (1, 2, 3)], self.gamma_hat, INPUT, "1",
                   "estimated effectiveness of actuator {i} (1: healthy, no FTC)")
        self.reals(["d_hat.x", "d_hat.y"], self.d_hat, INPUT, "N",
                   "estimated NED drift force {name} (used if drift_feedforward)")
        self.reals([f"tau_cmd.{n}" for n in INPUT_NAMES], self.tau_cmd, OUTPUT, INPUT_UNITS,
                   "commanded generalised force {name}, u(k)")
        self.reals(["solve_time", "violation"], self.telemetry, OUTPUT, ("s", "1"),
                   "{name}: wall time of the controller step; max constraint violation of "
                   "the applied plan (input units)")
        self.integer("qp_iterations", lambda: self.iterations, OUTPUT,
                     "optimiser iterations of this step (QP or Levenberg-Marquardt)")
        self.integer("status", lambda: self.status, OUTPUT,
                     "0 solved, 1 accepted unconverged, 2 fallback (last input held; logged)")
        self.boolean("fallback", lambda: self.fallback, OUTPUT,
                     "the optimisation failed and the last input (saturated) was applied")

    def _reference(self) -> dict | None:
        kind = self.ref_kind
        if kind not in REFERENCE_KINDS:
            raise ConfigError(f"parameter 'reference.kind' must be one of "
                              f"{', '.join(k or '(empty)' for k in REFERENCE_KINDS)}; got {kind!r}")
        if kind == "":
            return None
        if kind == "setpoint":
            return {"kind": kind, "point": self.ref["point"].tolist()}
        if kind == "cosine":
            return {"kind": kind, **{k: self.ref[k].tolist()
                                     for k in ("offset", "amplitude", "omega", "phase")}}
        rows = []
        for j, chunk in enumerate(c for c in self.ref_waypoints.split(";") if c.strip()):
            try:
                row = [float(v) for v in chunk.replace(",", " ").split()]
            except ValueError as exc:
                raise ConfigError(f"parameter 'reference.waypoints', waypoint {j + 1}: "
                                  f"{exc}") from exc
            if len(row) != 4:
                raise ConfigError(f"parameter 'reference.waypoints', waypoint {j + 1}: "
                                  f"expected 't x y psi', got {chunk.strip()!r}")
            rows.append(row)
        if not rows:
            raise ConfigError("parameter 'reference.waypoints' is empty")
        arr = np.array(rows)
        return {"kind": kind, "times": arr[:, 0].tolist(), "points": arr[:, 1:].tolist()}

    def configure(self):
        try:
            params = load_vehicle(self.model_path(self.model))
        except ConfigError as exc:
            raise ConfigError(f"parameter 'model' = {self.model!r}: {exc}") from exc
        extra = dict(self.fixed_settings)
        ref = self._reference()
        if ref is not None:
            reference_from_dict(ref, where="parameter 'reference'")
            extra["reference"] = ref
        self.settings = self.binder.build(extra)
        cls = CONTROLLERS[self.controller_kind][0]
        self.ctrl = cls(params, self.settings)
        self.tau_cmd[:] = self.settings.u0

    def step(self, t, h):
        _check_ts(h, self.settings.Ts)
        out = self.ctrl.step(self.x_hat, self.gamma_hat, t,
                             d_hat=(self.d_hat[0], self.d_hat[1], 0.0))
        self.tau_cmd[:] = out.tau_cmd
        self.telemetry[:] = (out.solve_time, out.violation)
        self.iterations = out.iterations
        self.fallback = out.fallback
        self.status = 2 if out.fallback else (0 if out.status == "solved" else 1)
        if self.status:
            self.log(f"t = {t:g} s: {out.status}", Fmi2Status.warning)
