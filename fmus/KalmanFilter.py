"""FMU KalmanFilter: the KF of SPEC §3 (thin shell over auvftc.observers)."""

from auvftc.fmi.units import ObserverSlave


class KalmanFilter(ObserverSlave):
    """Measured y and applied command u in; state estimate out (gamma_hat = 1)."""

    description = ("KF state observer (SPEC §3, appendix A lines 62-86, 115-121: model linearised once)")
    observer_kind = "kf"

    def __init__(self, **kwargs):
        # Defined here on purpose: pythonfmu 0.7 finds the slave's module through a
        # method defined in this script; without one, a second instance in the same
        # process fails to instantiate (a PythonFMU 0.7 defect, reported upstream).
        super().__init__(**kwargs)
