"""FMU SensorFaults: per-channel sensor faults of SPEC §12 (thin shell over
auvftc.model.sensor_faults), between the plant's y and the observer's y."""

import numpy as np

from auvftc.clib import KERNELS
from auvftc.config import as_float
from auvftc.fmi.slave import (INPUT, OUTPUT, PARAM, STATE_LABELS, AuvftcSlave, check_choice,
                              rename_keys)
from auvftc.model.dynamics import STATE_NAMES, STATE_UNITS
from auvftc.model.sensor_faults import (MEAS_STD_THESIS, SENSOR_FAULT_TYPES, SensorFault,
                                        SensorFaultMap)


class SensorFaults(AuvftcSlave):
    """Healthy measurement in, faulty measurement and the true fault signal out."""

    description = ("Sensor faults (SPEC §12): none, bias, drift, freeze, noise, outlier per "
                   "measured channel (x, y, psi, u, v, r) from an onset time, seeded")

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
        self.faults = tuple(faults)
        self.block = SensorFaultMap(self.faults, self.meas_std, self.seed, self.kernel)
        self.y[:] = self.y_true
        self.signal[:] = 0.0
        self.active[:] = [False] * len(STATE_NAMES)

    def step(self, t, h):
        # A map evaluated once per doStep at its start t (as ActuatorFaults, SPEC §10):
        # the measurement the observer gets at t_k; random draws advance per doStep.
        y, f, active = self.block.step(self.y_true, t)
        self.y[:] = y
        self.signal[:] = f
        self.active[:] = [bool(a) for a in active]

    def __repr__(self):  # pragma: no cover - debugging aid only
        return f"SensorFaults({self.types})"
