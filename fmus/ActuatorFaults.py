"""FMU ActuatorFaults: per-actuator faults of SPEC §2 (thin shell over auvftc.model.faults)."""

import numpy as np

from auvftc.model.dynamics import INPUT_NAMES, INPUT_UNITS
from auvftc.model.faults import (FAULT_TYPES, HARDOVER_SIDES, ActuatorFault, apply_faults,
                                 check_fault_limits, effectiveness)
from auvftc.fmi.slave import INPUT, OUTPUT, PARAM, AuvftcSlave, check_choice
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
        self.faults = None
        names = [f"fault[{i}]" for i in range(1, 4)]
        for i, name in enumerate(names):
            self.string(f"{name}.type", self._get(self.types, i),
                        f"fault type of actuator {i + 1} ({INPUT_NAMES[i]}): "
                        + ", ".join(FAULT_TYPES), self._set(self.types, i))
            self.string(f"{name}.hardover", self._get(self.sides, i),
                        f"hard-over side of actuator {i + 1}: max or min",
                        self._set(self.sides, i))
        self.reals([f"{n}.gamma" for n in names], self.gamma, PARAM, "1",
                   "loss-of-effectiveness factor of actuator {i} (0 < gamma <= 1)")
        self.reals([f"{n}.lock_value" for n in names], self.lock_value, PARAM, INPUT_UNITS,
                   "lock-in-place value of actuator {i}")
        self.reals([f"{n}.onset" for n in names], self.onset, PARAM, "s",
                   "fault onset time of actuator {i}")
        self.reals([f"{n}.ramp" for n in names], self.ramp, PARAM, "s",
                   "duration over which the fault of actuator {i} develops (0: abrupt)")
        self.reals([f"tau_min.{n}" for n in INPUT_NAMES], self.tau_min, PARAM, INPUT_UNITS,
                   "lower actuator limit {name} (hard-over min)")
        self.reals([f"tau_max.{n}" for n in INPUT_NAMES], self.tau_max, PARAM, INPUT_UNITS,
                   "upper actuator limit {name} (hard-over max)")
        self.reals([f"tau_cmd.{n}" for n in INPUT_NAMES], self.tau_cmd, INPUT, INPUT_UNITS,
                   "commanded generalised force {name}")
        self.reals([f"tau.{n}" for n in INPUT_NAMES], self.tau, OUTPUT, INPUT_UNITS,
                   "applied generalised force {name} over the step")
        self.reals([f"gamma_true[{i}]" for i in range(1, 4)], self.gamma_true, OUTPUT, "1",
                   "true effectiveness of actuator {i} (1 healthy, gamma for LOE, 0 for "
                   "float/lock/hard-over)")

    @staticmethod
    def _get(values, i):
        return lambda: values[i]

    @staticmethod
    def _set(values, i):
        def set_(v):
            values[i] = v
        return set_

    def configure(self):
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
            except ValueError as exc:
                raise type(exc)(f"{where}: {exc}") from exc
        if not (np.isfinite(self.tau_min).all() and np.isfinite(self.tau_max).all()
                and (self.tau_min < self.tau_max).all()):
            raise ValueError("'tau_min' < 'tau_max' (finite) required for every actuator")
        check_fault_limits(faults, self.tau_min, self.tau_max)
        self.faults = tuple(faults)
        self.tau[:] = apply_faults(self.tau_cmd, 0.0, self.faults, self.tau_min, self.tau_max)

    def step(self, t, h):
        self.tau[:] = apply_faults(self.tau_cmd, t, self.faults, self.tau_min, self.tau_max)
        self.gamma_true[:] = effectiveness(t, self.faults)
