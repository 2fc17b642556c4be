"""Cramér–Rao lower bound on gamma from a run's own trajectory (docs/observers.md §4).

The information the measurements of a window carry about the actuator effectiveness
gamma, given the inputs the run actually applied and the noise model of the filter:

    model    x_{k+1} = Phi_k x_k + G_k gamma + w_k,   w_k ~ N(0, Q_d,k)
             y_k     = C x_k + v_k,                   v_k ~ N(0, R)

with ``(Phi_k, G_k)`` the dual EKF's linearisation along the *true* trajectory
(``Phi_k = expm(Ts A_k)``, ``G_k = zoh(A_k, df/dgamma, Ts)[1]``, ``A_k = df/dx(x_k, u_k)``;
``Q_d = (Phi Q Phi' + Q) Ts/2`` as in the filter). The Kalman predictor's innovations
``eps_k`` have covariance ``S_k = C P-_k C' + R`` (independent of gamma), so the Fisher
information of gamma is

    I = sum_{k = k0+1}^{k1} H_k' S_k^-1 H_k,     H_k = C dx-_k/dgamma,
    dx-_{k+1}/dgamma = Phi_k (I - K_k C) dx-_k/dgamma + G_k,   dx-_{k0}/dgamma = 0,

(the sensitivity recursion of the dual EKF, eq. 4.5 with the posterior factor
``(I - K C)`` of its static derivative; ``K_k`` the Kalman gain) and every unbiased
estimator of gamma from ``y_{k0+1..k1}`` has ``std(gamma_i) >= sqrt((I^-1)_ii)``. The
sensitivity starts at zero at ``k0``: the bound is on the gamma acting from the window's
start on (a fault from onset), with the state known only through the measurements (the
state covariance is propagated from the prior ``P0`` at sample 0). A lower bound: perfect
model, known noise, no drift.
"""

from __future__ import annotations

import math
from typing import Sequence

import numpy as np

from ..model.dynamics import expm_small, jacobians
from ..model.vehicle import VehicleParams

__all__ = ["fisher_information", "bound_from_information", "linearise", "gamma_crlb",
           "gamma_crlb_path"]


def _per_step(M: np.ndarray | None, K: int, shape: tuple[int, int]) -> np.ndarray:
    if M is None:
        return np.zeros((K,) + shape)
    M = np.asarray(M, dtype=float)
    return np.broadcast_to(M, (K,) + shape) if M.ndim == 2 else M


def fisher_information(phis: np.ndarray, Gs: np.ndarray, C: np.ndarray, R: np.ndarray,
                       Qd: np.ndarray | None = None, P0: np.ndarray | None = None,
                       start: int = 0, stop: int | None = None,
                       path: bool = False) -> np.ndarray:
    """Fisher information (p, p) of gamma from the measurements ``y_{start+1..stop}`` of
    the linear model above (module docstring).

    phis (K, n, n), Gs (K, n, p): ``x_{k+1} = phis[k] x_k + Gs[k] gamma + w_k``, k < K;
    C (m, n), R (m, m): ``y_k = C x_k + v_k`` for k = 0..K; Qd (n, n) or (K, n, n) the
    covariance of w_k (None: 0); P0 (n, n) the covariance of the prior of x_0 (None: 0,
    the initial state known); gamma acts from sample ``start`` on (the sensitivity is
    zero there); ``stop`` the last measurement used (default K). With ``path``, the
    information of ``y_{start+1..k}`` for every k = 0..stop, (stop + 1, p, p) (zero up to
    ``start``), from the same single pass.
    """
    phis, Gs = np.asarray(phis, dtype=float), np.asarray(Gs, dtype=float)
    C, R = np.atleast_2d(np.asarray(C, dtype=float)), np.atleast_2d(np.asarray(R, dtype=float))
    K, n, _ = phis.shape
    p = Gs.shape[2]
    stop = K if stop is None else int(stop)
    if not 0 <= start <= stop <= K:
        raise ValueError(f"window [{start}, {stop}] outside the samples 0..{K}")
    Qd = _per_step(Qd, K, (n, n))
    P = np.zeros((n, n)) if P0 is None else np.array(P0, dtype=float)  # P-_0 (prior)
    dx = np.zeros((n, p))                                              # dx-_k/dgamma
    info = np.zeros((p, p))
    running = np.zeros((stop + 1, p, p)) if path else None
    eye = np.eye(n)
    for k in range(stop + 1):
        S = C @ P @ C.T + R
        S_inv = np.linalg.inv(S)
        Kk = P @ C.T @ S_inv
        if start < k:
            H = C @ dx
            info += H.T @ S_inv @ H
        if path:
            running[k] = 0.5 * (info + info.T)
        if k == stop:
            break
        IKC = eye - Kk @ C
        P_post = IKC @ P @ IKC.T + Kk @ R @ Kk.T                       # Joseph form
        P = phis[k] @ P_post @ phis[k].T + Qd[k]
        P = 0.5 * (P + P.T)
        dx = phis[k] @ IKC @ dx + Gs[k] if k >= start else dx
    return running if path else 0.5 * (info + info.T)


def bound_from_information(info: np.ndarray) -> np.ndarray:
    """1-sigma bounds ``sqrt((I^-1)_ii)`` (p,); ``inf`` for a parameter the information
    does not determine (the Schur complement of I on it is not positive)."""
    info = np.asarray(info, dtype=float)
    p = info.shape[0]
    out = np.empty(p)
    scale = max(float(np.max(np.abs(np.diag(info)))), 0.0)
    for i in range(p):
        rest = [j for j in range(p) if j != i]
        b = info[i, rest]
        schur = info[i, i] - (b @ np.linalg.pinv(info[np.ix_(rest, rest)], rcond=1e-12) @ b
                              if rest else 0.0)
        out[i] = 1.0 / math.sqrt(schur) if schur > 1e-12 * scale and schur > 0 else math.inf
    return out


def linearise(params: VehicleParams, x: np.ndarray, u: np.ndarray, Ts: float,
              gamma: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(phis (K, 6, 6), Gs (K, 6, 3)) along states x (K+1, 6) and inputs u (K+1 or K, 3)
    held over [t_k, t_k+1): the ZOH of (A_k, df/dgamma) at (x_k, u_k, gamma_k), as the
    dual EKF's step 2 (one block exponential)."""
    x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
    K = len(x) - 1
    g = np.ones((K + 1, 3)) if gamma is None else np.asarray(gamma, dtype=float)
    phis, Gs = np.empty((K, 6, 6)), np.empty((K, 6, 3))
    Z = np.zeros((9, 9))
    for k in range(K):
        A, _B, Bg = jacobians(params, x[k], u[k], g[k])
        Z[:6, :6] = A * Ts
        Z[:6, 6:] = Bg * Ts
        E = expm_small(Z)
        phis[k], Gs[k] = E[:6, :6], E[:6, 6:]
    return phis, Gs


def _discrete_q(phis: np.ndarray, Q: np.ndarray | None, Ts: float) -> np.ndarray | None:
    """Q_d,k = (Phi_k Q Phi_k' + Q) Ts/2 for every step (the filter's discretisation)."""
    if Q is None:
        return None
    Qc = np.asarray(Q, dtype=float)
    return np.array([(ph @ Qc @ ph.T + Qc) * (0.5 * Ts) for ph in phis])


def gamma_crlb(params: VehicleParams, x: np.ndarray, u: np.ndarray, Ts: float,
               R: np.ndarray, Q: np.ndarray | None, window: Sequence[int],
               gamma: np.ndarray | None = None, P0: np.ndarray | None = None) -> np.ndarray:
    """1-sigma Cramér–Rao bound (3,) on gamma over the samples ``window = (k0, k1)``
    of a trajectory: true states x (K+1, 6) at t_k, commanded inputs u (K+1, 3) applied
    over [t_k, t_k+1) (the input gamma multiplies), true gamma (K+1, 3) (optional),
    measurement covariance R (6, 6), continuous process-noise intensity Q (6, 6) (None:
    a deterministic model), prior covariance P0 of the state at sample 0 (None: I6).
    gamma acts from k0; the measurements y_{k0+1..k1} are used (module docstring)."""
    k0, k1 = int(window[0]), int(window[1])
    phis, Gs = linearise(params, np.asarray(x)[:k1 + 1], np.asarray(u)[:k1 + 1], Ts,
                         None if gamma is None else np.asarray(gamma)[:k1 + 1])
    Qd = _discrete_q(phis, Q, Ts)
    info = fisher_information(phis, Gs, np.eye(6), R, Qd,
                              np.eye(6) if P0 is None else P0, start=k0, stop=k1)
    return bound_from_information(info)


def gamma_crlb_path(params: VehicleParams, x: np.ndarray, u: np.ndarray, Ts: float,
                    R: np.ndarray, Q: np.ndarray | None, start: int,
                    gamma: np.ndarray | None = None,
                    P0: np.ndarray | None = None) -> np.ndarray:
    """The bound of :func:`gamma_crlb` over ``(start, k)`` for every sample k of the
    trajectory, (K+1, 3) for x (K+1, 6): how accurate gamma could be known at t_k from
    the measurements since ``start``; ``inf`` where the data do not yet determine it
    (always up to ``start``). The figures draw it beside the filter's error."""
    x, u = np.asarray(x, dtype=float), np.asarray(u, dtype=float)
    phis, Gs = linearise(params, x, u, Ts, gamma)
    Qd = _discrete_q(phis, Q, Ts)
    infos = fisher_information(phis, Gs, np.eye(6), R, Qd, np.eye(6) if P0 is None else P0,
                               start=start, stop=len(phis), path=True)
    return np.array([bound_from_information(I) for I in infos])
