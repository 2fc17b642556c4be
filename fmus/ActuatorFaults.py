"""FMU ActuatorFaults: per-actuator faults of SPEC §2 (thin shell over auvftc.model.faults)."""

import numpy as np

from auvftc.model.dynamics import INPUT_NAMES, INPUT_UNITS
from auvftc.clib import KERNELS
from auvftc.model.faults import (FAULT_TYPES, HARDOVER_SIDES, ActuatorFault, ActuatorFaultMap,
                                 check_fault_limits)
from auvftc.errors import ConfigError
from auvftc.fmi.slave import (INPUT, INPUT_LABELS, OUTPUT, PARAM, AuvftcSlave, check_choice,
                              rename_keys)
from auvftc.model.vehicle import DEFAULT_MODEL, load_vehicle


class ActuatorFaults(AuvftcSlave):
    """Commanded tau in, applied tau out, with one fault per actuator."""

    description = ("Actuator faults (SPEC §2, eq. 2.22-2.23): none, loe, float, lock, "
                   "hardover per actuator, abrupt or ramped from an onset time")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        vehicle = load_vehicle(self.model_path(DEFAULT_MODEL))
        self.types = ["none"] * 3
        self.sides = ["max"] * 3
        self.gamma = np.ones(3)
        self.lock_value = np.zeros(3)
        self.onset = np.zeros(3)
        self.ramp = np.zeros(3)
        self.tau_min = vehicle.tau_min.copy()
        self.tau_max = vehicle.tau_max.copy()
        self.tau_cmd = np.zeros(3)
        self.tau = np.zeros(3)
        self.gamma_true = np.ones(3)
        self.kernel = "fast"
        self.faults = None
        self.block = None
        names = [f"fault[{i}]" for i in range(1, 4)]
        for i, name in enumerate(names):
            self.string(f"{name}.type", self._item_getter(self.types, i),
                        f"fault type of actuator {i + 1} ({INPUT_LABELS[i]}): "
                        + ", ".join(FAULT_TYPES), self._param_setter(self.types, i))
            self.string(f"{name}.hardover", self._item_getter(self.sides, i),
                        f"hard-over side of actuator {i + 1}: max or min",
                        self._param_setter(self.sides, i))
        self.reals([f"{n}.gamma" for n in names], self.gamma, PARAM, "1",
                   "loss-of-effectiveness factor of actuator {i} (0 < gamma <= 1)")
        self.reals([f"{n}.lock_value" for n in names], self.lock_value, PARAM, INPUT_UNITS,
                   [f"lock-in-place value of actuator {{i}} ({c}), within tau_min/tau_max"
                    for c in INPUT_LABELS])
        self.reals([f"{n}.onset" for n in names], self.onset, PARAM, "s",
                   "fault onset time of actuator {i}")
        self.reals([f"{n}.ramp" for n in names], self.ramp, PARAM, "s",
                   "duration over which the fault of actuator {i} develops (0: abrupt)")
        self.reals([f"tau_min.{n}" for n in INPUT_NAMES], self.tau_min, PARAM, INPUT_UNITS,
                   [f"lower limit of the {c} actuator (hard-over min)" for c in INPUT_LABELS])
        self.reals([f"tau_max.{n}" for n in INPUT_NAMES], self.tau_max, PARAM, INPUT_UNITS,
                   [f"upper limit of the {c} actuator (hard-over max)" for c in INPUT_LABELS])
        self.reals([f"tau_cmd.{n}" for n in INPUT_NAMES], self.tau_cmd, INPUT, INPUT_UNITS,
                   [f"commanded {c} (controller output)" for c in INPUT_LABELS])
        self.reals([f"tau.{n}" for n in INPUT_NAMES], self.tau, OUTPUT, INPUT_UNITS,
                   [f"applied {c} over the step (after the fault)" for c in INPUT_LABELS])
        self.reals([f"gamma_true[{i}]" for i in range(1, 4)], self.gamma_true, OUTPUT, "1",
                   "true effectiveness of actuator {i} (1 healthy, gamma for LOE, 0 for "
                   "float/lock/hard-over)")
        # registered last: the earlier value references are unchanged
        self.string("kernel", lambda: self.kernel,
                    "fault map: fast (the compiled C fault core, shipped in the FMU) or "
                    "reference (Python); the same outputs to the last bit",
                    lambda v: setattr(self, "kernel", v))

    def configure(self):
        check_choice(self.kernel, "kernel", KERNELS)
        faults = []
        for i in range(3):
            where = f"fault[{i + 1}]"
            check_choice(self.types[i], f"{where}.type", FAULT_TYPES)
            check_choice(self.sides[i], f"{where}.hardover", HARDOVER_SIDES)
            try:
                faults.append(ActuatorFault(type=self.types[i], gamma=float(self.gamma[i]),
                                            lock_value=float(self.lock_value[i]),
                                            hardover=self.sides[i], onset=float(self.onset[i]),
                                            ramp=float(self.ramp[i])))
            except ValueError as exc:      # the key of ActuatorFault -> the FMU variable
                raise type(exc)(rename_keys(str(exc), lambda k, w=where: f"'{w}.{k}'")) \
                    from exc
        for i, n in enumerate(INPUT_NAMES):
            lo, hi = self.tau_min[i], self.tau_max[i]
            if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
                raise ConfigError(f"'tau_min.{n}' < 'tau_max.{n}' (finite) required, got "
                                  f"{lo} and {hi}")
        for i, n in enumerate(INPUT_NAMES):   # one actuator at a time: name its variables
            try:
                check_fault_limits(faults[i:i + 1], self.tau_min[i:i + 1],
                                   self.tau_max[i:i + 1])
            except ConfigError as exc:
                raise ConfigError(f"'fault[{i + 1}].lock_value' = {faults[i].lock_value} is "
                                  f"outside ['tau_min.{n}', 'tau_max.{n}'] = "
                                  f"[{self.tau_min[i]}, {self.tau_max[i]}]") from exc
        self.faults = tuple(faults)
        self.block = ActuatorFaultMap(self.faults, self.tau_min, self.tau_max, self.kernel)
        self.tau[:] = self.block.step(self.tau_cmd, 0.0)[0]

    def step(self, t, h):
        # A static map, evaluated at the step's start t for any h (SPEC §10): the plant
        # holds tau over its step, so a fault that sets in inside a step acts from the
        # next communication point on; one evaluation per doStep, so no work bound needed.
        self.tau[:], self.gamma_true[:] = self.block.step(self.tau_cmd, t)
