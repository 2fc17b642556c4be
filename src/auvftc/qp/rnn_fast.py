"""The compiled network (``RNNSolver(kernel="fast")``): SPEC §5, thesis eq. 3.14-3.16.

``rnn_fast.c`` runs the same projection network as :mod:`.rnn` -- scaled rows (unit
diagonal of ``W``), explicit Euler steps of eq. 3.15 in neural time, output eq. 3.16 --
in one ctypes call per solve, with what docs/qp.md ("The compiled network") asks of the
network where constraints bind:

* the feasible-unconstrained shortcut: if ``a = -H^-1 f`` satisfies every row, it is the
  solution (the network's equilibrium ``z = 0``; from ``z(0) = 0`` it is exactly the
  network's first step) and no neuron state is formed;
* the warm start from the caller's (shifted) previous ``z``;
* the Euler step from the spectrum of the current piece of the scaled ``W``:
  ``alpha = 2 / (1 + 1.05 b)``, ``b = max(1, lambda_max(W_SS))`` (power iteration), and
  the global ``1.9 / (1.05 lambda_max(W))`` after a residual grew;
* the active-set polish: at a check whose clipped set the network has not offered
  before, the equality-constrained KKT system on those rows (``W_SS z_S = bound_S -
  q_S``), accepted only if the polished state is a fixed point of the network to
  ``tol``. The network decides the active set; the polish only finishes the job.

The reference integrator (:class:`.rnn.RNNSolver` with ``kernel="reference"``: tuned
Euler, Chebyshev super-steps) stays the oracle; both meet the same stopping tolerance,
so their answers agree to about ``tol`` (tests/test_kernel.py).
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

from ..clib import load_function

__all__ = ["SOURCE", "fast_library", "STATUS", "INFO_KEYS", "SETTINGS_SIZE"]

SOURCE = Path(__file__).resolve().parent / "rnn_fast.c"
#: C return code -> QPResult.status ("not_pd": H is not positive definite)
STATUS = ("solved", "max_iter", "infeasible", "numerical_error", "not_pd")
#: the C info vector, in order
INFO_KEYS = ("iterations", "residual", "neural_time", "polished", "polish_attempts",
             "step", "rows_used", "shortcut", "global_step", "retunes")
#: tol, max_iter, check_every, eps_infeasible, lam, polish, shortcut
SETTINGS_SIZE = 7

#: rnn_fast's arguments: two sizes, then the buffers
ARGTYPES = [ctypes.c_int, ctypes.c_int] + [ctypes.c_void_p] * 10


def fast_library() -> tuple[object | None, str]:
    """The C function ``rnn_fast`` (argument types set), or None and why not
    (loaded once per process, a failure retried: :func:`auvftc.clib.load_function`)."""
    return load_function(SOURCE, "rnn_fast", ARGTYPES)
