"""Small dense linear-algebra helpers of the QP layer (SPEC §5): direct LAPACK calls.

The MPC solves one small QP per sample (n ~ 15, m ~ 35), so the numpy/scipy wrappers'
argument checking would cost more than the factorisations themselves; these call LAPACK
through ``scipy.linalg.lapack`` directly. All matrices are float64, all quantities
dimensionless (they carry the units of the QP's data). scipy is imported on first use:
the compiled fast path never calls these, and an FMU that does not need scipy starts
without its import (about a third of a second).
"""

from __future__ import annotations

import functools
import math

import numpy as np

__all__ = ["all_finite", "chol_solve", "cholesky", "eigvalsh", "lambda_max"]


@functools.cache
def _lapack():
    """scipy's LAPACK wrappers (``scipy.linalg.lapack``), imported once, when first used."""
    from scipy.linalg import lapack
    return lapack


def all_finite(arr: np.ndarray) -> bool:
    """True iff every element of the float array ``arr`` (any shape) is finite."""
    # Fast path: a NaN/inf anywhere makes the sum non-finite; a finite sum proves it.
    if math.isfinite(float(arr.sum())):
        return True
    return bool(np.isfinite(arr).all())


def cholesky(H: np.ndarray) -> np.ndarray | None:
    """Lower Cholesky factor ``L`` of the symmetric ``(n, n)`` matrix ``H``, ``H = L L^T``
    (LAPACK dpotrf), or None if ``H`` is not positive definite.

    The QP's strict convexity (SPEC §5, thesis eq. 3.11: ``H`` positive definite) is
    checked by this factorisation.
    """
    c, info = _lapack().dpotrf(H, lower=1, clean=1)
    if info != 0 or not np.all(np.diag(c) > 0.0):
        return None
    return c


def chol_solve(L: np.ndarray, B: np.ndarray) -> np.ndarray:
    """``H^-1 B`` for ``B`` of shape ``(n,)`` or ``(n, r)`` from the lower Cholesky factor
    ``L`` of ``H`` (LAPACK dpotrs); no explicit inverse (the ``H^-1 E^T`` and ``H^-1 f``
    of thesis eq. 3.14-3.16)."""
    x, info = _lapack().dpotrs(L, B, lower=1)
    if info != 0:  # pragma: no cover - only for malformed input
        raise ValueError(f"dpotrs failed (info={info})")
    return x


def eigvalsh(A: np.ndarray) -> np.ndarray:
    """Eigenvalues, ascending, ``(k,)``, of the symmetric ``(k, k)`` matrix ``A`` (LAPACK
    dsyevd without eigenvectors)."""
    out = _lapack().dsyevd(A, compute_v=0)
    if out[-1] != 0:  # pragma: no cover
        return np.linalg.eigvalsh(A)
    return out[0]


def lambda_max(A: np.ndarray) -> float:
    """Largest eigenvalue of the symmetric ``(k, k)`` matrix ``A``, ``k >= 1`` (LAPACK
    dsyevr, top eigenvalue only): the network's ``lambda_max(W)`` of SPEC §5."""
    k = A.shape[0]
    out = _lapack().dsyevr(A, compute_v=0, range="I", il=k, iu=k)
    if out[-1] != 0:  # pragma: no cover
        return float(np.linalg.eigvalsh(A)[-1])
    return float(out[0][0])
