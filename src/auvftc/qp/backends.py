"""Backend selection of the QP layer: :func:`make_solver` and :func:`solve` by name.

Both solve the QP of SPEC §5 (thesis eq. 3.11), ``min 1/2 x'Hx + f'x`` s.t.
``lower <= E x <= upper``, with the network of thesis eq. 3.14-3.16 (``"rnn"``), with
OSQP (``"osqp"``) or with DAQP (``"daqp"``, the dense active-set yardstick).
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..errors import ConfigError
from .daqp_backend import DAQPSolver
from .osqp_backend import OSQPSolver
from .problem import QP, QPResult
from .rnn import RNNSolver

__all__ = ["BACKENDS", "make_solver", "solve"]

BACKENDS = ("rnn", "osqp", "daqp")

_SOLVERS = {"rnn": RNNSolver, "osqp": OSQPSolver, "daqp": DAQPSolver}


def make_solver(backend: str = "rnn", **settings: Any) -> RNNSolver | OSQPSolver | DAQPSolver:
    """Reusable solver object for ``backend`` (``"rnn"``, ``"osqp"`` or ``"daqp"``).

    ``settings`` are the backend's (see :class:`~.rnn.RNNSolver` and
    :class:`~.osqp_backend.OSQPSolver`, :class:`~.daqp_backend.DAQPSolver`); an unknown
    backend or setting raises
    :class:`~auvftc.errors.ConfigError` listing the allowed ones.
    """
    cls = _SOLVERS.get(backend) if isinstance(backend, str) else None
    if cls is None:
        raise ConfigError(f"unknown backend {backend!r}; allowed: {', '.join(BACKENDS)}")
    return cls(**settings)


def solve(
    qp: QP, backend: str = "rnn", warm_start: QPResult | np.ndarray | None = None, **settings: Any
) -> QPResult:
    """Solve ``qp`` (``n`` variables, ``m`` rows) once with ``backend`` (``"rnn"`` network
    or ``"osqp"`` reference); returns a :class:`~.problem.QPResult` with ``x`` (n,) and
    ``z`` (m,), ``H x + f = E^T z`` (thesis eq. 3.12).

    ``warm_start``: a previous ``QPResult`` (either backend) or a ``(m,)`` array taken
    as ``z``. ``settings`` are the backend's (see :class:`~.rnn.RNNSolver` and
    :class:`~.osqp_backend.OSQPSolver`); unknown names raise
    :class:`~auvftc.errors.ConfigError` listing the allowed ones. For repeated solves
    use :func:`make_solver` to keep caches and the OSQP workspace.
    """
    return make_solver(backend, **settings).solve(qp, warm_start=warm_start)
