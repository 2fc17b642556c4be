"""FMU ExtendedKalmanFilter: the EKF of SPEC §3 (thin shell over auvftc.observers)."""

from auvftc.fmi.units import ObserverSlave


class ExtendedKalmanFilter(ObserverSlave):
    """Measured y and applied command u in; state estimate out (gamma_hat = 1)."""

    description = ("EKF state observer (SPEC §3, thesis Algorithm 1))")
    observer_kind = "ekf"

    def __init__(self, **kwargs):
        # Defined here on purpose: pythonfmu 0.7 finds the slave's module through a
        # method defined in this script; without one, a second instance in the same
        # process fails to instantiate (a PythonFMU 0.7 defect, reported upstream).
        super().__init__(**kwargs)
