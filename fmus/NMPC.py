"""FMU NMPC: nonlinear MPC by Levenberg-Marquardt (SPEC §6; FT-NMPC with gamma_hat)."""

from auvftc.fmi.units import ControllerSlave


class NMPC(ControllerSlave):
    """x_hat and gamma_hat in; tau_cmd and solver telemetry out."""

    description = ("NMPC (SPEC §6, thesis Ch. 3.3): full nonlinear prediction, "
                   "Levenberg-Marquardt least squares, input limits; FT-NMPC with gamma_hat")
    controller_kind = "nmpc"

    def __init__(self, **kwargs):
        # Defined here on purpose: pythonfmu 0.7 finds the slave's module through a
        # method defined in this script; without one, a second instance in the same
        # process fails to instantiate (a PythonFMU 0.7 defect, reported upstream).
        super().__init__(**kwargs)
