"""Convex QP layer: the one-layer projection recurrent neural network and OSQP.

Problem (SPEC §5, thesis eq. 3.11)::

    min_x  1/2 x^T H x + f^T x    s.t.  lower <= E x <= upper

with ``H`` symmetric positive definite. Two backends solve it behind one interface:

``"rnn"``
    The one-layer projection recurrent neural network of thesis Ch. 2.8.1 / eq. 3.15-3.16
    (SPEC §5), integrated in neural time by explicit (Euler / Runge-Kutta-Chebyshev)
    steps. This is the solver the thesis's MPC-RNN is about; here the network's
    equilibrium really is what solves the QP.
``"osqp"``
    OSQP (ADMM) with tight tolerances and solution polishing: the reference the network
    is checked and timed against.

Use :func:`solve` for one-off problems and a solver object (:class:`RNNSolver`,
:class:`OSQPSolver`, or :func:`make_solver`) in a loop: the objects cache
factorisations (RNN) or the OSQP workspace (OSQP matrix updates + warm start).

Sign convention of the dual vector (both backends)
--------------------------------------------------
``QPResult.z`` is the multiplier of the row constraints in the convention of the
thesis's Lagrangian (eq. 3.12), ``L = 1/2 x'Hx + f'x - z'(Ex - eta)``:

* stationarity ``H x + f = E^T z``  (so ``x = H^-1 (E^T z - f)``, eq. 3.16), and
* ``z_i > 0`` only if row ``i`` sits on its lower bound, ``z_i < 0`` only if it sits on
  its upper bound, ``z_i = 0`` for inactive rows.

For the network this is its neuron state (unscaled). For OSQP, whose own multiplier
``y`` satisfies ``H x + f + E^T y = 0``, the result stores ``z = -y``. A ``QPResult``
from either backend can therefore warm-start either backend.

See ``docs/qp.md`` for the derivation, the scaling and step choice, the stopping rule
and measured accuracy/iteration counts.

Modules
-------
``problem``
    :class:`QP`, :class:`QPResult`, ``STATUSES`` and the settings / warm-start checks
    both backends share.
``linalg``
    LAPACK helpers (Cholesky factor and solves, symmetric eigenvalues).
``rnn``
    :class:`RNNSolver`, its ``(H, E)`` cache and the state of one integration.
``osqp_backend``
    :class:`OSQPSolver`.
``daqp_backend``
    :class:`DAQPSolver` (DAQP, the dense active-set yardstick of ``auvftc bench``).
``rnn_fast``
    the compiled network behind ``RNNSolver(kernel="fast")``.
``backends``
    ``BACKENDS``, :func:`make_solver`, :func:`solve`.
"""

from .backends import BACKENDS, make_solver, solve
from .daqp_backend import DAQPSolver
from .osqp_backend import OSQPSolver
from .problem import QP, STATUSES, QPResult
from .rnn import RNNSolver

__all__ = [
    "BACKENDS",
    "STATUSES",
    "QP",
    "QPResult",
    "RNNSolver",
    "OSQPSolver",
    "DAQPSolver",
    "make_solver",
    "solve",
]
