"""FMU MPCRNN: MPC with nonlinear prediction and linearised optimisation whose QP is
solved by the projection recurrent neural network or OSQP (SPEC §4–§5)."""

from auvftc.fmi.units import ControllerSlave


class MPCRNN(ControllerSlave):
    """x_hat and gamma_hat in; tau_cmd and solver telemetry out (AFTC with gamma_hat)."""

    description = ("MPC-NPL (SPEC §4): nonlinear free response, step-response dynamic "
                   "matrix, QP by the one-layer projection neural network (qp_backend = rnn) "
                   "or OSQP; gamma_hat-aware prediction (active fault-tolerant control)")
    controller_kind = "mpc"

    def __init__(self, **kwargs):
        # Defined here on purpose: pythonfmu 0.7 finds the slave's module through a
        # method defined in this script; without one, a second instance in the same
        # process fails to instantiate (a PythonFMU 0.7 defect, reported upstream).
        super().__init__(**kwargs)
