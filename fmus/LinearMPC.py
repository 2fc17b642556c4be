"""FMU LinearMPC: linear MPC with a one-time linearisation (SPEC §6 baseline)."""

from auvftc.fmi.units import ControllerSlave


class LinearMPC(ControllerSlave):
    """x_hat (from the KF) in; tau_cmd out (unconstrained closed form, saturated)."""

    description = ("Linear MPC (SPEC §6, eq. 3.20): model linearised once at (x0, u0), "
                   "unconstrained closed form with the step-response matrix, saturated")
    controller_kind = "lmpc"

    def __init__(self, **kwargs):
        # Defined here on purpose: pythonfmu 0.7 finds the slave's module through a
        # method defined in this script; without one, a second instance in the same
        # process fails to instantiate (a PythonFMU 0.7 defect, reported upstream).
        super().__init__(**kwargs)
