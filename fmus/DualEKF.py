"""FMU DualEKF: the dual EKF of SPEC §3 (thesis Algorithm 2), with FDI and the optional
drift-aware augmentation (thin shell over auvftc.observers)."""

from auvftc.fmi.units import DualObserverSlave


class DualEKF(DualObserverSlave):
    """Measured y and applied command u in; state, effectiveness and fault flags out."""

    description = ("Dual EKF (SPEC §3, thesis Algorithm 2, eq. 4.5-4.7, 4.11): state and "
                   "actuator effectiveness gamma_hat, fault detection and isolation; "
                   "drift_aware = true also estimates the current drift force")
    observer_kind = "dual_ekf"

    def __init__(self, **kwargs):
        # Defined here on purpose: pythonfmu 0.7 finds the slave's module through a
        # method defined in this script; without one, a second instance in the same
        # process fails to instantiate (a PythonFMU 0.7 defect, reported upstream).
        super().__init__(**kwargs)
