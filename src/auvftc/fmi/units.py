"""Slave bases for the observer and controller FMUs (SPEC §10).

``fmus/KalmanFilter.py``, ``fmus/ExtendedKalmanFilter.py`` and ``fmus/DualEKF.py``
subclass :class:`ObserverSlave`; ``fmus/MPCRNN.py``, ``fmus/NMPC.py`` and
``fmus/LinearMPC.py`` subclass :class:`ControllerSlave`. They only pick the library class;
the variable map lives here once. Settings fields become parameters through
:class:`auvftc.fmi.binder.SettingsBinder`.

Both kinds are discrete-time units with sample time ``Ts`` and their own sample clock
(:class:`auvftc.fmi.slave.SampledSlave`): samples at startTime + k Ts, any communication
step. A ``doStep`` whose interval holds sample instant t_k uses the inputs set before it
and publishes the result (x_hat(k), or u(k)) as its outputs.
"""

from __future__ import annotations

from typing import ClassVar

import numpy as np
from pythonfmu.enums import Fmi2Status

from ..controllers import CONTROLLERS, reference_from_dict
from ..model.dynamics import INPUT_NAMES, INPUT_UNITS, STATE_NAMES, STATE_UNITS
from ..errors import ConfigError
from .binder import SettingsBinder
from .slave import (INPUT, INPUT_LABELS, NED_LABELS, OUTPUT, PARAM, STATE_LABELS,
                    SampledSlave, quote_variables, rename_keys)
from ..observers import OBSERVER_KINDS, make_observer
from ..model.vehicle import DEFAULT_MODEL, load_vehicle

_SQ = ("m2", "m2", "rad2", "m2/s2", "m2/s2", "rad2/s2")
_Q_INTENSITY = ("m2/s", "m2/s", "rad2/s", "m2/s3", "m2/s3", "rad2/s3")
_X_WEIGHT = ("1/m2", "1/m2", "1/rad2", "s2/m2", "s2/m2", "s2/rad2")
_U_WEIGHT = ("1/N2", "1/N2", "1/(N.m)2")

OBSERVER_UNITS = {"Ts": "s", "x0": STATE_UNITS, "P0": _SQ, "R": _SQ, "Re": _SQ,
                  "Q": _Q_INTENSITY, "u0": INPUT_UNITS, "drift0": "N", "drift_q": "N2/s",
                  "drift_P0": "N2", "change_hold_s": "s"}
_ACTUATORS = tuple(f"actuator {i + 1}, {label}" for i, label in enumerate(INPUT_LABELS))
#: what each entry of a vector (or matrix diagonal) settings field is ({c} below)
OBSERVER_COMPONENTS = {"x0": STATE_LABELS, "P0": STATE_LABELS, "R": STATE_LABELS,
                       "Q": STATE_LABELS, "Re": STATE_LABELS, "u0": INPUT_LABELS,
                       "gamma0": _ACTUATORS, "Pw0": _ACTUATORS, "drift0": NED_LABELS}
OBSERVER_DESCRIPTIONS = {
    "Ts": "sample time of the unit's own clock: samples at startTime + k Ts, whatever the "
          "communication step",
    "x0": "initial estimate of the {c} (the prior at t_0)",
    "P0": "initial variance of the {c} estimate",
    "R": "measurement noise variance of the {c}",
    "Q": "process noise intensity on the {c} (continuous time)",
    "Re": "measurement noise variance of the {c} seen by the weight (gamma) filter",
    "Pw0": "initial variance of gamma_hat[{i}] ({c})",
    "gamma0": "initial effectiveness estimate of {c}",
    "lambda_w": "forgetting factor of the weight (gamma) filter",
    "lambda_x": "forgetting factor of the state filter (P- divided by lambda_x)",
    "gamma_min": "lower clamp of gamma_hat", "gamma_max": "upper clamp of gamma_hat",
    "derivative": "dx/dgamma: recurrent (eq. 4.5-4.7, 4.11) or static",
    "forgetting": "uniform, directional or change_triggered forgetting of P_gamma (the "
                  "covariance of gamma_hat)",
    "lambda_slow": "forgetting factor of the weight filter outside a fast phase "
                   "(change_triggered only)",
    "lambda_fast": "forgetting factor of the weight filter during a fast phase "
                   "(change_triggered only)",
    "change_rho": "exponential window of the score test on the weight-filter innovations "
                  "(change_triggered only)",
    "change_threshold": "threshold of the score test statistic T = Z' V^+ Z (16.27: 0.999 "
                        "quantile of chi2(3); change_triggered only)",
    "change_direction": "changes of gamma the score test looks for: two_sided (any, "
                        "T = Z' V^+ Z) or loss (a loss of effectiveness only, the one-sided "
                        "T_loss = max over delta <= 0 of 2 delta' Z - delta' V delta; "
                        "change_triggered only)",
    "change_loss_threshold": "threshold of the one-sided statistic T_loss (19.60: "
                             "chi-bar-square(3) quantile of tail 5e-5; change_direction "
                             "loss only)",
    "change_hold_s": "length of a fast phase after a detected change, and of the initial "
                     "one (change_triggered only)",
    "change_reset_sd": "standard deviation added to gamma_hat at a detected change "
                       "(P_gamma += sd^2 I; change_triggered only)",
    "drift_aware": "also estimate the NED drift force (augmented state)",
    "u0": "{c} of the input at which the KF linearises (with x0)",
    "substeps": "RK4 (or Euler) steps per sample in the discrete model F",
    "method": "integration scheme of the discrete model F: rk4 or euler",
    "wrap_heading": "wrap the heading innovation to (-pi, pi]",
    "weight_noise": "innovation covariance of the weight filter: Re (as the thesis) or full "
                    "(adds the state part C P- C^T)",
    "excitation_ref": "per-step information ratio at which a direction counts as half "
                      "excited (directional forgetting only)",
    "pw_max": "eigenvalue cap of P_gamma (the no-excitation remedy)",
    "pw_min": "eigenvalue floor of P_gamma",
    "sensitivity": "dx-/dgamma recursion: zoh (phi = expm(Ts A)) or exact (Jacobians of "
                   "the RK4 step)",
    "drift_q": "random-walk intensity of the estimated drift force (drift_aware only)",
    "drift0": "initial estimate of the {c} drift force (drift_aware only)",
    "drift_P0": "initial variance of the drift force estimate (drift_aware only)",
    "drift_select": "run the filter without drift states beside the drift-aware one and "
                    "output the one the innovations favour (drift_aware and change_triggered "
                    "forgetting only)",
    "drift_select_rho": "exponential window of the drift hypothesis's log-likelihood ratio",
    "drift_select_threshold": "hysteresis of the drift hypothesis: |log-likelihood ratio| "
                              "[nats] at which the selection switches",
    "drift_select_min_s": "time without a fast phase before the drift hypothesis may change "
                          "the selection",
    "q_mode": "Q is an intensity, Q_d = (Ad Q Ad^T + Q) Ts/2 (continuous), or the discrete "
              "covariance itself (discrete)",
    "kernel": "dual EKF sample: fast (the compiled C core, shipped in the FMU) or reference "
              "(numpy)",
}
CONTROLLER_UNITS = {"Ts": "s", "Q": _X_WEIGHT, "R": _U_WEIGHT, "u0": INPUT_UNITS,
                    "du_min": INPUT_UNITS, "du_max": INPUT_UNITS, "x0": STATE_UNITS,
                    "gtol": "1", "xtol": "1", "ftol": "1", "mu0": "1", "kkt_tol": "1",
                    "linearisation_tol": "1"}
CONTROLLER_COMPONENTS = {"Q": STATE_LABELS, "R": INPUT_LABELS, "u0": INPUT_LABELS,
                         "du_min": INPUT_LABELS, "du_max": INPUT_LABELS, "x0": STATE_LABELS}
CONTROLLER_DESCRIPTIONS = {
    "Ts": "sample time of the unit's own clock: samples at startTime + k Ts, whatever the "
          "communication step",
    "N": "prediction horizon (samples)", "Nu": "control horizon (samples)",
    "Q": "weight on the {c} tracking error",
    "R": "weight on the {c} increment",
    "u0": "{c} of the input u(-1) held before the first sample",
    "du_min": "lower limit of the per-sample {c} increment (-inf: none)",
    "du_max": "upper limit of the per-sample {c} increment (inf: none)",
    "qp_backend": "QP solver: rnn (projection neural network), osqp or daqp",
    "kernel": "QP construction and network: fast (compiled C, shipped in the FMU) or "
              "reference (numpy)",
    "dmc_offset": "add the DMC offset d(k) = y(k) - y(k|k-1) (eq. 2.38-2.39)",
    "output_constraints": "enforce |r| <= r_max and |psi| <= psi_max over the horizon",
    "x0": "{c} of the state at which the linear MPC linearises (with u0)",
    "wrap_heading": "shift the heading reference by 2 pi so the controller never turns the "
                    "long way round",
    "model_substeps": "RK4 steps per sample in the prediction model",
    "drift_feedforward": "predict with the drift-force estimate d_hat held over the horizon",
    "accept_unconverged": "apply the optimiser's unconverged result at its iteration cap "
                          "(saturated) instead of holding the last input",
    "max_iter": "iteration cap per sample of the NMPC's optimiser (LM or SQP)",
    "gtol": "LM stop: scaled projected-gradient tolerance",
    "xtol": "LM stop: relative step tolerance",
    "ftol": "LM stop: relative cost-reduction tolerance",
    "mu0": "initial LM damping, relative to max diag(J'J) (Marquardt's tau)",
    "jacobian": "LM Jacobian: sensitivity (exact, forward tangent propagation) or fd "
                "(forward differences)",
    "solver": "NMPC optimiser: lm (projected Levenberg-Marquardt) or sqp (Gauss-Newton SQP)",
    "qp_solver": "QP solver of the SQP steps: daqp or rnn (the compiled network)",
    "kkt_tol": "SQP stop: scale-free projected-gradient (KKT) tolerance",
    "rti": "real-time iteration: one SQP step per sample from the shifted previous plan",
    "linearisation": "where the QP's model is linearised: point (MPC-NPL), trajectory "
                     "(MPC-NPLT, along the shifted previous plan) or trajectory_repeated "
                     "(MPC-NPLPT, re-linearised along each new plan)",
    "max_linearisations": "cap on the linearisations per sample of trajectory_repeated",
    "linearisation_tol": "trajectory_repeated stops when no input of the plan moves by "
                         "more than this fraction of its range (u_max - u_min)",
}
STATUS_CODES = {"ok": 0, "warning": 1, "fallback": 2}


class ObserverSlave(SampledSlave):
    """y (6) and the applied command u (3) in; x_hat, gamma_hat, covariances out."""

    observer_kind: ClassVar[str] = "ekf"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        settings_type = OBSERVER_KINDS[self.observer_kind][1]
        self.model = DEFAULT_MODEL
        self.string("model", lambda: self.model, "vehicle model the observer uses (file path "
                    "or bundled name: thesis_code, thesis_text)",
                    lambda v: setattr(self, "model", v))
        self.binder = SettingsBinder(self, settings_type, OBSERVER_UNITS, OBSERVER_DESCRIPTIONS,
                                     components=OBSERVER_COMPONENTS)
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
                   [f"measured {c} at t_k" for c in STATE_LABELS])
        self.reals([f"u.{n}" for n in INPUT_NAMES], self.u, INPUT, INPUT_UNITS,
                   [f"{c} command applied over the previous sample, u(k-1)"
                    for c in INPUT_LABELS])
        self.reals([f"x_hat.{n}" for n in STATE_NAMES], self.x_hat, OUTPUT, STATE_UNITS,
                   [f"estimate of the {c} at t_k" for c in STATE_LABELS])
        self.reals([f"gamma_hat[{i}]" for i in (1, 2, 3)], self.gamma_hat, OUTPUT, "1",
                   [f"estimated effectiveness of {c} (1 for KF/EKF)" for c in _ACTUATORS])
        self.reals([f"P_diag[{i}]" for i in range(1, 7)], self.P_diag, OUTPUT, _SQ,
                   [f"estimated variance of the {c} (diagonal entry {{i}} of P)"
                    for c in STATE_LABELS])
        self.reals(["innovation_norm", "step_time"], self.scalars, OUTPUT, ("1", "s"),
                   [("Mahalanobis norm of the measurement innovation at t_k (-1 if the "
                     "sample was rejected)"),
                    "wall-clock time the observer step took"])
        self.integer("status", lambda: self.status, OUTPUT,
                     "0 ok, 1 sample rejected or numerical failure (estimate held; logged)")
        self.d_hat = np.zeros(2)
        self.reals(["d_hat.x", "d_hat.y"], self.d_hat, OUTPUT, "N",
                   [f"estimated {c} drift force (0 unless the dual EKF is drift_aware)"
                    for c in NED_LABELS])
        self._extra_outputs()
        self.register_clock()
        self._sensor_outputs()       # after the clock: earlier value references unchanged
        self._aiding_variables()     # last: earlier value references unchanged

    def _aiding_variables(self) -> None:
        """The aiding sensors' inputs and the fusion's outputs (docs/spec.md §1 "Aiding
        sensors", observers.aiding; read only with ``aiding.enabled`` in the settings)."""
        self.fix = np.zeros(3)                      # fix.x, fix.y, fix.t
        self.fix_valid = False
        self.heading2 = np.zeros(1)
        self.reals(["fix.x", "fix.y", "fix.t"], self.fix, INPUT, ("m", "m", "s"),
                   ["north position of the latest acoustic fix", "east position of the "
                    "latest acoustic fix", "time of validity of the latest acoustic fix "
                    "(on the host's time axis)"])
        self.boolean("fix.valid", lambda: self.fix_valid, INPUT,
                     "a new acoustic fix is delivered at this sample (fused once)",
                     lambda v: setattr(self, "fix_valid", bool(v)))
        self.reals(["heading2"], self.heading2, INPUT, "rad",
                   ["gyro (second) heading measurement at t_k"])
        self.aiding_fault = [False, False]
        self.aiding_detection_time = np.full(2, -1.0)
        self.heading2_bias_hat = 0.0
        for i, what in enumerate(("the acoustic fix (an outlier, or lost)",
                                  "the gyro heading")):
            self.boolean(f"aiding_fault[{i + 1}]", lambda j=i: self.aiding_fault[j], OUTPUT,
                         f"a fault of {what} is flagged (aiding fusion)")
        self.reals(["aiding_detection_time[1]", "aiding_detection_time[2]"],
                   self.aiding_detection_time, OUTPUT, "s",
                   ["time of the first flag of the acoustic fix (-1: none)",
                    "time of the first flag of the gyro heading (-1: none)"])
        self.real_scalar("heading2_bias_hat", lambda: self.heading2_bias_hat, OUTPUT, "rad",
                         "estimated bias of the gyro heading (0 without aiding fusion)")

    def _sensor_outputs(self) -> None:
        """The sensor FDI's outputs (SPEC §12; false, 0 and -1 while it is off)."""
        self.sensor_fault = [False] * 6
        self.sensor_bias_hat = np.zeros(6)
        self.sensor_detection_time = -1.0
        for i, c in enumerate(STATE_LABELS):
            self.boolean(f"sensor_fault[{i + 1}]", lambda j=i: self.sensor_fault[j], OUTPUT,
                         f"a fault of the {c} sensor is flagged (sensor FDI; the channel "
                         "is excluded from the update while flagged)")
        self.reals([f"sensor_bias_hat[{i}]" for i in range(1, 7)], self.sensor_bias_hat,
                   OUTPUT, STATE_UNITS, [f"estimated bias of the {c} sensor while flagged "
                                         "(0 otherwise)" for c in STATE_LABELS])
        self.real_scalar("sensor_detection_time", lambda: self.sensor_detection_time,
                         OUTPUT, "s", "time of the first sensor fault flag (-1: none)")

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

    def sample_period(self) -> float:
        return self.settings.Ts

    def sample(self, t_k):
        aid = None
        if self.settings.aiding.enabled:           # fix.t: host time -> the library's
            aid = (self.fix[0], self.fix[1], self.fix[2] - self.start_time, self.fix_valid,
                   self.heading2[0])
        out = self.obs.step(self.y, self.u, aid)
        self.x_hat[:] = out.x_hat
        self.gamma_hat[:] = out.gamma_hat
        self.P_diag[:] = out.P_diag
        self.scalars[:] = (out.innovation_norm, out.step_time)
        self.status = 0 if out.ok else 1
        self.d_hat[:] = out.d_hat[:2]
        if not out.ok:
            self.log(f"t = {t_k:g} s: {out.status}", Fmi2Status.warning)
        self._publish_extra(out)
        self.sensor_fault[:] = [bool(b) for b in out.sensor_fault]
        self.sensor_bias_hat[:] = out.sensor_bias_hat
        td = float(out.sensor_detection_time)     # library time -> the host's time axis
        self.sensor_detection_time = td + self.start_time if td >= 0 else td
        self.aiding_fault[:] = [bool(b) for b in out.aiding_fault]
        ta = np.asarray(out.aiding_detection_time, dtype=float)
        self.aiding_detection_time[:] = np.where(ta >= 0, ta + self.start_time, ta)
        self.heading2_bias_hat = float(out.heading2_bias_hat)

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
                   [f"estimated variance of gamma_hat[{{i}}] ({c}; diagonal entry {{i}} "
                    "of P_gamma)" for c in _ACTUATORS])
        self.reals([f"detection_time[{i}]" for i in (1, 2, 3)], self.detection_time, OUTPUT,
                   "s", "time t_d at which a fault of actuator {i} was detected (-1: none)")
        for i in range(3):
            self.boolean(f"fault_detected[{i + 1}]", lambda j=i: self.detected[j], OUTPUT,
                         f"a fault of actuator {i + 1} has been detected (FDI test)")
        self.adapting = False
        self.change_stat = 0.0
        self.boolean("adapting", lambda: self.adapting, OUTPUT,
                     "change-triggered forgetting is in a fast phase (after a detected "
                     "change, or the initial one): gamma_hat is adapting (false for the "
                     "other forgetting modes)")
        self.real_scalar("change_stat", lambda: self.change_stat, OUTPUT, "1",
                         "score test statistic T = Z' V^+ Z of change-triggered forgetting "
                         "(0 during a fast phase and for the other forgetting modes)")
        self.drift_selected = bool(self.binder.default.drift_aware)
        self.boolean("drift_selected", lambda: self.drift_selected, OUTPUT,
                     "the outputs are the drift-aware filter's (drift_aware; with "
                     "drift_select false while the drift-free filter's are)")

    def _publish_extra(self, out):
        self.Pw_diag[:] = out.Pw_diag
        # the library counts from its first sample; outputs are on the host's time axis
        td = np.asarray(out.detection_time, dtype=float)
        self.detection_time[:] = np.where(td >= 0, td + self.start_time, td)
        self.detected[:] = [bool(b) for b in out.fault_detected]
        self.adapting = bool(out.adapting)
        self.change_stat = float(out.change_stat)
        self.drift_selected = bool(out.drift_selected)


REFERENCE_KINDS = ("", "setpoint", "cosine", "waypoints")


def _reference_variables(key: str) -> str | None:
    """The FMU variables behind a reference key of a library message."""
    field = key.split(".")[-1]
    if field in ("times", "points"):
        return "'reference.waypoints'"
    if field in ("point", "offset", "amplitude", "omega", "phase"):
        return quote_variables([f"reference.{field}[{i}]" for i in (1, 2, 3)])
    return None


class ControllerSlave(SampledSlave):
    """x_hat (6) and gamma_hat (3) in; tau_cmd (3) and telemetry out. MPC-RNN and NMPC
    (settings with an ``excitation`` table) also take the gate inputs Pw_diag[1..3] and
    adapting and output excitation_level.psi/.xy (docs/controllers.md)."""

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
                                     CONTROLLER_DESCRIPTIONS, skip=tuple(self.fixed_settings),
                                     components=CONTROLLER_COMPONENTS)
        self.ref_kind = ""
        self.ref_waypoints = ""
        self.ref = {k: np.zeros(3) for k in ("point", "amplitude", "omega", "phase", "offset")}
        self.string("reference.kind", lambda: self.ref_kind,
                    "reference trajectory: setpoint, cosine, waypoints, or empty to keep the "
                    "settings' reference (default: the Chapter 4 cosine)",
                    lambda v: setattr(self, "ref_kind", v))
        units = ("m", "m", "rad")
        pose = STATE_LABELS[:3]
        self.reals([f"reference.point[{i}]" for i in (1, 2, 3)], self.ref["point"], PARAM,
                   units, [f"setpoint of the {c} (kind setpoint)" for c in pose])
        self.reals([f"reference.offset[{i}]" for i in (1, 2, 3)], self.ref["offset"], PARAM,
                   units, [f"cosine reference offset of the {c}: r = offset + amplitude "
                           "cos(omega t + phase)" for c in pose])
        self.reals([f"reference.amplitude[{i}]" for i in (1, 2, 3)], self.ref["amplitude"],
                   PARAM, units, [f"cosine reference amplitude of the {c}" for c in pose])
        self.reals([f"reference.omega[{i}]" for i in (1, 2, 3)], self.ref["omega"], PARAM,
                   "rad/s", [f"cosine reference angular frequency of the {c}" for c in pose])
        self.reals([f"reference.phase[{i}]" for i in (1, 2, 3)], self.ref["phase"], PARAM,
                   "rad", [f"cosine reference phase of the {c}" for c in pose])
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
                   [f"estimate of the {c} at t_k" for c in STATE_LABELS])
        self.reals([f"gamma_hat[{i}]" for i in (1, 2, 3)], self.gamma_hat, INPUT, "1",
                   [f"estimated effectiveness of {c} (1: healthy, no FTC)" for c in _ACTUATORS])
        self.reals(["d_hat.x", "d_hat.y"], self.d_hat, INPUT, "N",
                   [f"estimated {c} drift force (used if drift_feedforward)"
                    for c in NED_LABELS])
        #: information-gated excitation (MPC-RNN, NMPC): its gate's inputs, its levels
        self.has_excitation = "excitation" in settings_type.field_names()
        self.Pw_diag = np.zeros(3)
        self.adapting = False
        self.excitation_level = np.zeros(2)
        if self.has_excitation:
            self.reals([f"Pw_diag[{i}]" for i in (1, 2, 3)], self.Pw_diag, INPUT, "1",
                       [f"variance of gamma_hat[{i + 1}] ({c}; the observer's P_gamma "
                        "diagonal), gates the reference excitation if enabled"
                        for i, c in enumerate(_ACTUATORS)])
            self.boolean("adapting", lambda: self.adapting, INPUT,
                         "the observer is re-adapting gamma_hat after a detected change: "
                         "full reference excitation (if enabled)",
                         lambda v: setattr(self, "adapting", bool(v)))
        self.reals([f"tau_cmd.{n}" for n in INPUT_NAMES], self.tau_cmd, OUTPUT, INPUT_UNITS,
                   [f"commanded {c}, u(k)" for c in INPUT_LABELS])
        if self.has_excitation:
            self.reals(["excitation_level.psi", "excitation_level.xy"],
                       self.excitation_level, OUTPUT, ("1", "1"),
                       ["level (0..1) of the heading dither added to the reference at u(k)",
                        "level (0..1) of the x/y dither added to the reference at u(k)"])
        self.reals(["solve_time", "violation"], self.telemetry, OUTPUT, ("s", "1"),
                   [("wall-clock time of the controller step (prediction, linearisation, "
                     "optimisation)"),
                    ("largest constraint violation of the applied plan, in the units of the "
                     "violated constraint (0: feasible)")])
        self.integer("qp_iterations", lambda: self.iterations, OUTPUT,
                     "optimiser iterations of this step (QP or Levenberg-Marquardt)")
        self.integer("status", lambda: self.status, OUTPUT,
                     "0 solved, 1 accepted unconverged, 2 fallback (last input held; logged)")
        self.boolean("fallback", lambda: self.fallback, OUTPUT,
                     "the optimisation failed and the last input (saturated) was applied")
        self.register_clock()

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
            try:
                reference_from_dict(ref, where="parameter 'reference'")
            except ConfigError as exc:
                raise ConfigError(rename_keys(str(exc), _reference_variables)) from exc
            extra["reference"] = ref
        self.settings = self.binder.build(extra)
        cls = CONTROLLERS[self.controller_kind][0]
        self.ctrl = cls(params, self.settings)
        self.tau_cmd[:] = self.settings.u0

    def sample_period(self) -> float:
        return self.settings.Ts

    def sample(self, t_k):
        extra = {"Pw_diag": self.Pw_diag, "adapting": self.adapting} \
            if self.has_excitation else {}
        out = self.ctrl.step(self.x_hat, self.gamma_hat, t_k,
                             d_hat=(self.d_hat[0], self.d_hat[1], 0.0), **extra)
        self.tau_cmd[:] = out.tau_cmd
        if self.has_excitation:
            self.excitation_level[:] = self.ctrl.excitation_level
        self.telemetry[:] = (out.solve_time, out.violation)
        self.iterations = out.iterations
        self.fallback = out.fallback
        self.status = 2 if out.fallback else (0 if out.status == "solved" else 1)
        if self.status:
            self.log(f"t = {t_k:g} s: {out.status}", Fmi2Status.warning)
