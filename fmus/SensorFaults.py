"""FMU SensorFaults: per-channel sensor faults of SPEC §12 (thin shell over
auvftc.model.sensor_faults), between the plant's y and the observer's y, and between the
plant's aiding outputs (acoustic fix, gyro heading) and the observer's."""

import numpy as np

from auvftc.clib import KERNELS
from auvftc.config import as_float
from auvftc.fmi.slave import (INPUT, OUTPUT, PARAM, STATE_LABELS, AuvftcSlave, check_choice,
                              rename_keys)
from auvftc.model.aiding import AidingSample
from auvftc.model.dynamics import STATE_NAMES, STATE_UNITS
from auvftc.model.sensor_faults import (AIDING_CHANNELS, FIX_STD, HEADING2_STD,
                                        MEAS_STD_THESIS, SENSOR_FAULT_TYPES, SensorFault,
                                        SensorFaultMap, channel_fault_types)

#: what each aiding channel (sensor_faults.AIDING_CHANNELS) is, and its unit
AIDING_LABELS = ("acoustic position fix north (x)", "acoustic position fix east (y)",
                 "gyro (second) heading")
AIDING_UNITS = ("m", "m", "rad")


class SensorFaults(AuvftcSlave):
    """Healthy measurement in, faulty measurement and the true fault signal out."""

    description = ("Sensor faults (SPEC §12): none, bias, drift, freeze, noise, outlier per "
                   "measured channel (x, y, psi, u, v, r) and aiding channel (acoustic fix "
                   "x, y per fix, with dropout; gyro heading) from an onset time, seeded")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        n = len(STATE_NAMES)
        self.types = ["none"] * n
        self.onset = np.zeros(n)
        self.magnitude = np.zeros(n)
        self.rate = np.zeros(n)
        self.duration = np.full(n, np.inf)
        self.meas_std = np.array(MEAS_STD_THESIS, dtype=float)
        self.seed = 0
        self.y_true = np.zeros(n)
        self.y = np.zeros(n)
        self.signal = np.zeros(n)
        self.active = [False] * n
        self.kernel = "fast"
        self.faults = None
        self.block = None
        # the aiding channels (fix_x, fix_y, heading2): their own tables, so that the six
        # state channels' arrays stay as the C fault core reads them
        na = len(AIDING_CHANNELS)
        self.aid_types = ["none"] * na
        self.aid_onset = np.zeros(na)
        self.aid_magnitude = np.zeros(na)
        self.aid_rate = np.zeros(na)
        self.aid_duration = np.full(na, np.inf)
        self.fix_std = FIX_STD
        self.heading2_std = HEADING2_STD
        self.fix_true = np.zeros(3)          # x [m], y [m], t [s]
        self.fix_true_valid = False
        self.heading2_true = np.zeros(1)
        self.fix = np.zeros(3)
        self.fix_valid = False
        self.heading2 = np.zeros(1)
        self.aid_signal = np.zeros(na)
        self.aid_active = [False] * na
        for i, (c, label) in enumerate(zip(STATE_NAMES, STATE_LABELS)):
            self.string(f"fault.{c}.type", self._item_getter(self.types, i),
                        f"fault type of the {label} sensor: " + ", ".join(SENSOR_FAULT_TYPES),
                        self._param_setter(self.types, i))
        self.reals([f"fault.{c}.onset" for c in STATE_NAMES], self.onset, PARAM, "s",
                   [f"fault onset time of the {label} sensor" for label in STATE_LABELS])
        self.reals([f"fault.{c}.magnitude" for c in STATE_NAMES], self.magnitude, PARAM,
                   STATE_UNITS,
                   [f"fault size of the {label} sensor: bias value, drift rate (per "
                    "second), noise std factor (>= 1, unitless) or outlier size"
                    for label in STATE_LABELS])
        self.reals([f"fault.{c}.rate" for c in STATE_NAMES], self.rate, PARAM, "1",
                   [f"outlier probability per sample of the {label} sensor (outlier only)"
                    for label in STATE_LABELS])
        self.reals([f"fault.{c}.duration" for c in STATE_NAMES], self.duration, PARAM, "s",
                   [f"how long the {label} sensor fault lasts after onset (inf: "
                    "permanent)" for label in STATE_LABELS])
        self.reals([f"meas_std.{c}" for c in STATE_NAMES], self.meas_std, PARAM, STATE_UNITS,
                   [f"healthy noise standard deviation of the {label} sensor (scaled by "
                    "a noise fault)" for label in STATE_LABELS])
        # the seed is unsigned 32-bit; the fmi2Integer (signed 32-bit) carries its bits
        self.integer("seed", lambda: self.seed - 2 ** 32 if self.seed >= 2 ** 31 else self.seed,
                     PARAM, "seed of the fault noise and outlier draws (one stream per "
                     "channel)", lambda v: setattr(self, "seed", int(v) & 0xFFFFFFFF))
        self.reals([f"y_true.{c}" for c in STATE_NAMES], self.y_true, INPUT, STATE_UNITS,
                   [f"healthy measured {label} (the plant's y)" for label in STATE_LABELS])
        self.reals([f"y.{c}" for c in STATE_NAMES], self.y, OUTPUT, STATE_UNITS,
                   [f"measured {label} after the sensor fault" for label in STATE_LABELS])
        self.reals([f"fault_signal.{c}" for c in STATE_NAMES], self.signal, OUTPUT,
                   STATE_UNITS, [f"true additive sensor error of the {label} (faulty minus "
                                 "healthy measurement)" for label in STATE_LABELS])
        for i, label in enumerate(STATE_LABELS):
            self.boolean(f"active.{STATE_NAMES[i]}", self._item_getter(self.active, i),
                         OUTPUT, f"the {label} sensor fault is acting at this step")
        # registered last: the earlier value references are unchanged
        self.string("kernel", lambda: self.kernel,
                    "fault sample: fast (the compiled C fault core, shipped in the FMU) or "
                    "reference (Python); the same outputs and draws to the last bit",
                    lambda v: setattr(self, "kernel", v))
        self._register_aiding()

    def _register_aiding(self):
        """The aiding channels' variables, registered after every other one (the earlier
        value references are unchanged): the acoustic fix and the gyro heading pass
        through unchanged unless faulted (auvftc.model.sensor_faults, apply_aiding_faults;
        the fix channels act per delivered fix, on the fix's time of validity)."""
        for i, (c, label) in enumerate(zip(AIDING_CHANNELS, AIDING_LABELS)):
            self.string(f"fault.{c}.type", self._item_getter(self.aid_types, i),
                        f"fault type of the {label} sensor: "
                        + ", ".join(channel_fault_types(c)),
                        self._param_setter(self.aid_types, i))
        clock = ("time of validity of each fix", "time of validity of each fix",
                 "sample time")
        self.reals([f"fault.{c}.onset" for c in AIDING_CHANNELS], self.aid_onset, PARAM,
                   "s", [f"fault onset time of the {label} sensor (on the {k})"
                         for label, k in zip(AIDING_LABELS, clock)])
        self.reals([f"fault.{c}.magnitude" for c in AIDING_CHANNELS], self.aid_magnitude,
                   PARAM, AIDING_UNITS,
                   [f"fault size of the {label} sensor: bias value, drift rate (per "
                    "second), noise std factor (>= 1, unitless) or outlier size"
                    + ("; unused by dropout" if c != "heading2" else "")
                    for c, label in zip(AIDING_CHANNELS, AIDING_LABELS)])
        self.reals([f"fault.{c}.rate" for c in AIDING_CHANNELS], self.aid_rate, PARAM, "1",
                   [f"outlier probability per {'fix' if c != 'heading2' else 'sample'} of "
                    f"the {label} sensor (outlier only)"
                    for c, label in zip(AIDING_CHANNELS, AIDING_LABELS)])
        self.reals([f"fault.{c}.duration" for c in AIDING_CHANNELS], self.aid_duration,
                   PARAM, "s", [f"how long the {label} sensor fault lasts after onset "
                                "(inf: permanent)" for label in AIDING_LABELS])
        self.real_scalar("fix_std", lambda: self.fix_std, PARAM, "m",
                         "healthy noise standard deviation of the acoustic position fix "
                         "per axis (scaled by a noise fault on fix_x or fix_y)",
                         lambda v: setattr(self, "fix_std", float(v)))
        self.real_scalar("heading2_std", lambda: self.heading2_std, PARAM, "rad",
                         "healthy white noise standard deviation of the gyro heading "
                         "(scaled by a noise fault on heading2)",
                         lambda v: setattr(self, "heading2_std", float(v)))
        self.reals(["fix_true.x", "fix_true.y", "fix_true.t"], self.fix_true, INPUT,
                   ["m", "m", "s"],
                   ["north position x of the plant's last delivered acoustic fix (healthy)",
                    "east position y of the plant's last delivered acoustic fix (healthy)",
                    "time of validity of the plant's last delivered acoustic fix"])
        self.boolean("fix_true.valid", lambda: self.fix_true_valid, INPUT,
                     "the plant delivers a new acoustic fix at this communication point",
                     lambda v: setattr(self, "fix_true_valid", bool(v)))
        self.reals(["heading2_true"], self.heading2_true, INPUT, "rad",
                   "healthy gyro heading of the plant (heading plus the gyro's bias and "
                   "noise)")
        self.reals(["fix.x", "fix.y", "fix.t"], self.fix, OUTPUT, ["m", "m", "s"],
                   ["north position x of the last delivered acoustic fix after the sensor "
                    "fault (held between fixes)",
                    "east position y of the last delivered acoustic fix after the sensor "
                    "fault (held between fixes)",
                    "time of validity of the last delivered acoustic fix (held)"])
        self.boolean("fix.valid", lambda: self.fix_valid, OUTPUT,
                     "a new acoustic fix is delivered at this step (false for a fix lost "
                     "to a dropout fault)")
        self.reals(["heading2"], self.heading2, OUTPUT, "rad",
                   "gyro heading after the sensor fault")
        self.reals([f"fault_signal.{c}" for c in AIDING_CHANNELS], self.aid_signal, OUTPUT,
                   AIDING_UNITS,
                   [f"true additive sensor error of the {label} (faulty minus healthy"
                    + (", of the fix held)" if c != "heading2" else ")")
                    for c, label in zip(AIDING_CHANNELS, AIDING_LABELS)])
        for i, (c, label) in enumerate(zip(AIDING_CHANNELS, AIDING_LABELS)):
            self.boolean(f"active.{c}", self._item_getter(self.aid_active, i), OUTPUT,
                         f"the {label} sensor fault is acting "
                         + ("on the last fix received" if c != "heading2" else
                            "at this step"))

    def configure(self):
        check_choice(self.kernel, "kernel", KERNELS)
        faults = []
        for i, c in enumerate(STATE_NAMES):
            where = f"fault.{c}"
            check_choice(self.types[i], f"{where}.type", SENSOR_FAULT_TYPES)
            try:
                faults.append(SensorFault(type=self.types[i], onset=float(self.onset[i]),
                                          magnitude=float(self.magnitude[i]),
                                          rate=float(self.rate[i]),
                                          duration=float(self.duration[i])))
            except ValueError as exc:      # the key of SensorFault -> the FMU variable
                raise type(exc)(rename_keys(str(exc), lambda k, w=where: f"'{w}.{k}'")) \
                    from exc
            as_float(float(self.meas_std[i]), f"meas_std.{c}", lo=0.0)
        for i, c in enumerate(AIDING_CHANNELS):
            where = f"fault.{c}"
            check_choice(self.aid_types[i], f"{where}.type", channel_fault_types(c))
            try:
                faults.append(SensorFault(type=self.aid_types[i],
                                          onset=float(self.aid_onset[i]),
                                          magnitude=float(self.aid_magnitude[i]),
                                          rate=float(self.aid_rate[i]),
                                          duration=float(self.aid_duration[i])))
            except ValueError as exc:
                raise type(exc)(rename_keys(str(exc), lambda k, w=where: f"'{w}.{k}'")) \
                    from exc
        self.faults = tuple(faults)
        self.block = SensorFaultMap(self.faults, self.meas_std, self.seed, self.kernel,
                                    fix_std=self.fix_std, heading2_std=self.heading2_std)
        self.y[:] = self.y_true
        self.signal[:] = 0.0
        self.active[:] = [False] * len(STATE_NAMES)
        self.fix[:] = self.fix_true
        self.fix_valid = self.fix_true_valid
        self.heading2[:] = self.heading2_true
        self.aid_signal[:] = 0.0
        self.aid_active[:] = [False] * len(AIDING_CHANNELS)

    def step(self, t, h):
        # A map evaluated once per doStep at its start t (as ActuatorFaults, SPEC §10):
        # the measurement the observer gets at t_k; random draws advance per doStep.
        y, f, active = self.block.step(self.y_true, t)
        # the aiding channels after the six (on the Python reference path); the
        # outputs are written once both are done, so a refused step leaves them at
        # their last good values
        aid, f_aid, active_aid = self.block.step_aiding(
            AidingSample(float(self.fix_true[0]), float(self.fix_true[1]),
                         float(self.fix_true[2]), bool(self.fix_true_valid),
                         float(self.heading2_true[0])), t)
        self.y[:] = y
        self.signal[:] = f
        self.active[:] = [bool(a) for a in active]
        self.fix[:] = (aid.fix_x, aid.fix_y, aid.fix_t)
        self.fix_valid = bool(aid.fix_valid)
        self.heading2[0] = aid.heading2
        self.aid_signal[:] = f_aid
        self.aid_active[:] = [bool(a) for a in active_aid]

    def __repr__(self):  # pragma: no cover - debugging aid only
        return f"SensorFaults({self.types})"
