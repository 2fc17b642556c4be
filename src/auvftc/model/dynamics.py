"""3-DOF AUV dynamics (SPEC §1, thesis eq. 2.10), Jacobians and discretisation.

State ``x = [x_n, y_n, psi, u, v, r]`` [m, m, rad, m/s, m/s, rad/s]; input
``tau = [X, Y, N]`` [N, N, N·m]; actuator effectiveness ``gamma`` (3,) [-]; drift force
``d_c = [d_cx, d_cy, d_cn]`` in NED [N, N, N·m] (the current model of SPEC §1 has
``d_cn = 0``); process force ``w`` (3,) in the body frame [N, N, N·m].

    eta_dot = J(psi) nu
    M nu_dot = Gamma tau + J(psi)^T d_c + w - C(nu) nu - D(nu) nu

with C(nu), D(nu) as in SPEC §1 (the sign convention of the thesis code's Jacobian,
appendix A lines 64–69).

The discrete model ``F`` shared by observers and controllers (SPEC §3: "one choice, used
consistently") is the classical fourth-order Runge–Kutta step over the sample time with
``tau``, ``gamma`` and ``d_c`` held (zero-order hold), with ``substeps`` RK4 steps per
sample (default 1). The thesis used forward Euler (Ch. 3.2.1); ``method="euler"`` gives
that for comparison. Linearisations are discretised exactly by zero-order hold
(:func:`zoh`), as the thesis code's ``c2d`` does.

The hot path (MPC free trajectories, NMPC residuals) evaluates ``F`` thousands of times
per second on 6-vectors, where numpy's per-call overhead dominates; the private
``_xdot`` works on Python floats for that reason and is ~5x faster than array code.
"""

from __future__ import annotations

import math
import weakref
from typing import Sequence

import numpy as np

from ..errors import NumericalError
from .vehicle import VehicleParams

NX = 6  #: state dimension
NU = 3  #: input dimension
STATE_NAMES = ("x", "y", "psi", "u", "v", "r")
STATE_UNITS = ("m", "m", "rad", "m/s", "m/s", "rad/s")
INPUT_NAMES = ("X", "Y", "N")
INPUT_UNITS = ("N", "N", "N.m")

_ONES3 = (1.0, 1.0, 1.0)
_ZEROS3 = (0.0, 0.0, 0.0)


def rotation(psi: float) -> np.ndarray:
    """J(psi) (3, 3): body-to-NED rotation of the horizontal plane (SPEC §1)."""
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def coriolis(p: VehicleParams, nu: np.ndarray) -> np.ndarray:
    """C(nu) (3, 3) of SPEC §1 (rigid body plus added mass)."""
    u, v, r = nu
    m11, m22, m23 = p.M[0, 0], p.M[1, 1], p.M[1, 2]
    a = m22 * v + m23 * r
    return np.array([[0.0, 0.0, -a], [0.0, 0.0, m11 * u], [a, -m11 * u, 0.0]])


def damping(p: VehicleParams, nu: np.ndarray) -> np.ndarray:
    """D(nu) = D_lin + diag(D_quad * |nu|) (3, 3) of SPEC §1."""
    return p.D_lin + np.diag(p.D_quad * np.abs(nu))


class _Consts:
    """Scalars of VehicleParams unpacked once, for the float hot path."""

    __slots__ = ("m11", "m22", "m23", "mi", "dl", "dq")

    def __init__(self, p: VehicleParams) -> None:
        self.m11, self.m22, self.m23 = float(p.M[0, 0]), float(p.M[1, 1]), float(p.M[1, 2])
        self.mi = tuple(tuple(float(a) for a in row) for row in p.M_inv)
        self.dl = tuple(tuple(float(a) for a in row) for row in p.D_lin)
        self.dq = tuple(float(a) for a in p.D_quad)


#: id(params) -> (weak reference to params, its _Consts). VehicleParams holds arrays, so
#: it is unhashable (no WeakKeyDictionary) and cannot carry the cache itself (FMU states
#: pickle it). The weak reference's callback drops the entry when the params object
#: dies, so the table holds only live objects: it neither keeps dead params alive nor
#: grows with every FMU instance's VehicleParams (tests/test_fmu_leaks.py).
_CONSTS: dict[int, tuple[weakref.ref, _Consts]] = {}


def _consts(p: VehicleParams) -> _Consts:
    entry = _CONSTS.get(id(p))
    if entry is not None and entry[0]() is p:
        return entry[1]
    return _new_consts(p)


def _new_consts(p: VehicleParams, table: dict = _CONSTS) -> _Consts:
    key = id(p)

    def forget(ref: weakref.ref, key: int = key, table: dict = table) -> None:
        # the table is bound, not looked up: callbacks may run at interpreter shutdown
        if table.get(key, (None,))[0] is ref:
            del table[key]

    k = _Consts(p)
    table[key] = (weakref.ref(p, forget), k)
    return k


def _xdot(k: _Consts, x: Sequence[float], f1: float, f2: float, f3: float) -> tuple:
    """x_dot as a tuple, given the total generalised force except -C nu - D nu.

    (f1, f2, f3) = Gamma tau + J^T d_c + w, body frame. Scalar form of SPEC §1.
    """
    psi, u, v, r = x[2], x[3], x[4], x[5]
    c, s = math.cos(psi), math.sin(psi)
    a = k.m22 * v + k.m23 * r
    dl, dq, mi = k.dl, k.dq, k.mi
    g1 = f1 + a * r - (dl[0][0] * u + dl[0][1] * v + dl[0][2] * r) - dq[0] * abs(u) * u
    g2 = f2 - k.m11 * u * r - (dl[1][0] * u + dl[1][1] * v + dl[1][2] * r) - dq[1] * abs(v) * v
    g3 = (f3 - (a * u - k.m11 * u * v)
          - (dl[2][0] * u + dl[2][1] * v + dl[2][2] * r) - dq[2] * abs(r) * r)
    return (c * u - s * v, s * u + c * v, r,
            mi[0][0] * g1 + mi[0][1] * g2 + mi[0][2] * g3,
            mi[1][0] * g1 + mi[1][1] * g2 + mi[1][2] * g3,
            mi[2][0] * g1 + mi[2][1] * g2 + mi[2][2] * g3)


def _forces(x: Sequence[float], tau: Sequence[float], gamma: Sequence[float],
            d_c: Sequence[float], w: Sequence[float]) -> tuple[float, float, float]:
    """Gamma tau + J(psi)^T d_c + w in the body frame (depends on psi through d_c)."""
    c, s = math.cos(x[2]), math.sin(x[2])
    return (gamma[0] * tau[0] + c * d_c[0] + s * d_c[1] + w[0],
            gamma[1] * tau[1] - s * d_c[0] + c * d_c[1] + w[1],
            gamma[2] * tau[2] + d_c[2] + w[2])


def _f_tuple(k: _Consts, x, tau, gamma, d_c, w) -> tuple:
    return _xdot(k, x, *_forces(x, tau, gamma, d_c, w))


def _seq(a, default) -> Sequence[float]:
    return default if a is None else [float(v) for v in np.asarray(a, dtype=float).ravel()]


def f(p: VehicleParams, x: np.ndarray, tau: np.ndarray, gamma: np.ndarray | None = None,
      d_c: np.ndarray | None = None, w: np.ndarray | None = None) -> np.ndarray:
    """Continuous dynamics x_dot = f(x, tau, gamma, d_c) (6,) [SI units/s], SPEC §1.

    Args:
        p: vehicle parameters.
        x: (6,) state; tau: (3,) commanded generalised force [N, N, N·m].
        gamma: (3,) actuator effectiveness (default ones); d_c: (3,) NED drift force
            (default zeros); w: (3,) body-frame process force (default zeros).
    """
    return np.array(_f_tuple(_consts(p), _seq(x, None), _seq(tau, None),
                             _seq(gamma, _ONES3), _seq(d_c, _ZEROS3), _seq(w, _ZEROS3)))


def jacobians(p: VehicleParams, x: np.ndarray, tau: np.ndarray,
              gamma: np.ndarray | None = None,
              d_c: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Analytic Jacobians of f: (df/dx (6,6), df/dtau (6,3), df/dgamma (6,3)).

    df/dx generalises the thesis code's matrix (appendix A lines 64–69) to a coupled M,
    quadratic damping and the drift force's dependence on psi.
    """
    x = np.asarray(x, dtype=float)
    tau = np.asarray(tau, dtype=float)
    gamma = np.ones(3) if gamma is None else np.asarray(gamma, dtype=float)
    d_c = np.zeros(3) if d_c is None else np.asarray(d_c, dtype=float)
    psi, u, v, r = x[2:]
    c, s = math.cos(psi), math.sin(psi)
    m11, m22, m23 = p.M[0, 0], p.M[1, 1], p.M[1, 2]
    # d(C(nu) nu + D(nu) nu)/d nu
    dn = np.array([[0.0, -m22 * r, -m22 * v - 2.0 * m23 * r],
                   [m11 * r, 0.0, m11 * u],
                   [(m22 - m11) * v + m23 * r, (m22 - m11) * u, m23 * u]])
    dn += p.D_lin + np.diag(2.0 * p.D_quad * np.abs(x[3:]))
    A = np.zeros((6, 6))
    A[0, 2] = -s * u - c * v
    A[1, 2] = c * u - s * v
    A[0:3, 3:6] = rotation(psi)
    # d(J^T d_c)/dpsi
    dforce_dpsi = np.array([-s * d_c[0] + c * d_c[1], -c * d_c[0] - s * d_c[1], 0.0])
    A[3:6, 2] = p.M_inv @ dforce_dpsi
    A[3:6, 3:6] = -p.M_inv @ dn
    B = np.zeros((6, 3))
    B[3:6, :] = p.M_inv * gamma  # M^-1 diag(gamma)
    Bg = np.zeros((6, 3))
    Bg[3:6, :] = p.M_inv * tau   # M^-1 diag(tau)
    return A, B, Bg


def hessian_x(p: VehicleParams, x: np.ndarray, d_c: np.ndarray | None = None) -> np.ndarray:
    """Second derivatives T[i, j, l] = d^2 f_i / dx_j dx_l (6, 6, 6).

    The tensor of thesis eq. 4.11 (code: r2F_rX2(:, :, j) = T[:, :, j] = d(df/dx)/dx_j).
    f is affine in tau and gamma separately and df/dgamma does not depend on x, so the
    mixed derivatives d^2f/dx dgamma vanish and this tensor is all the recurrent
    dual-EKF derivative needs. Quadratic damping contributes 2 D_quad sign(nu).
    """
    x = np.asarray(x, dtype=float)
    d_c = np.zeros(3) if d_c is None else np.asarray(d_c, dtype=float)
    psi, u, v = x[2], x[3], x[4]
    c, s = math.cos(psi), math.sin(psi)
    m11, m22, m23 = p.M[0, 0], p.M[1, 1], p.M[1, 2]
    T = np.zeros((6, 6, 6))
    # kinematics: f1 = c u - s v, f2 = s u + c v
    T[0, 2, 2] = -c * u + s * v
    T[0, 2, 3] = T[0, 3, 2] = -s
    T[0, 2, 4] = T[0, 4, 2] = -c
    T[1, 2, 2] = -s * u - c * v
    T[1, 2, 3] = T[1, 3, 2] = c
    T[1, 2, 4] = T[1, 4, 2] = -s
    # second derivatives of n(nu) = C(nu) nu + D(nu) nu, indices into nu (0..2)
    d2n = np.zeros((3, 3, 3))
    d2n[0, 1, 2] = d2n[0, 2, 1] = -m22
    d2n[0, 2, 2] = -2.0 * m23
    d2n[1, 0, 2] = d2n[1, 2, 0] = m11
    d2n[2, 0, 1] = d2n[2, 1, 0] = m22 - m11
    d2n[2, 0, 2] = d2n[2, 2, 0] = m23
    for i in range(3):
        d2n[i, i, i] += 2.0 * p.D_quad[i] * np.sign(x[3 + i])
    T[3:6, 3:6, 3:6] = -np.einsum("ab,bjl->ajl", p.M_inv, d2n)
    # d^2 (J^T d_c) / dpsi^2 = -(J^T d_c) restricted to the horizontal components
    d2force = np.array([-(c * d_c[0] + s * d_c[1]), -(-s * d_c[0] + c * d_c[1]), 0.0])
    T[3:6, 2, 2] = p.M_inv @ d2force
    return T


def expm_small(Z: np.ndarray) -> np.ndarray:
    """Matrix exponential of a small matrix: scaling and squaring with a degree-10
    Taylor polynomial (``||Z / 2^s||_1 <= 1/4``, truncation error < 1e-14 relative).

    Used instead of ``scipy.linalg.expm`` because on 6x6..35x35 matrices scipy's routine
    goes through OpenBLAS calls that may use a second thread: on a busy 2-core machine
    that made it 10-20x slower than this plain numpy version. Falls back to scipy for a
    large norm (never the case at Ts = 0.2 s with a sane state).
    """
    norm = float(np.abs(Z).sum(axis=0).max())
    if not math.isfinite(norm):
        raise NumericalError("non-finite matrix in the matrix exponential")
    if norm > 64.0:
        import scipy.linalg     # only for this rare case: an FMU starts without scipy
        return scipy.linalg.expm(Z)
    s = max(0, math.ceil(math.log2(norm / 0.25))) if norm > 0.25 else 0
    X = Z * (0.5 ** s)
    eye = np.eye(Z.shape[0])
    E = eye + X * 0.1
    for k in range(9, 0, -1):
        E = eye + (X @ E) * (1.0 / k)
    for _ in range(s):
        E = E @ E
    return E


def zoh(A: np.ndarray, B: np.ndarray, Ts: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation: (Ad, Bd) = (e^{A Ts}, int_0^Ts e^{A s} ds B).

    A (n, n), B (n, m), Ts [s]. Exact, via the matrix exponential of the augmented
    matrix [[A, B], [0, 0]] Ts (as MATLAB's c2d in the thesis code), computed by
    :func:`expm_small`. Raises NumericalError for non-finite input.
    """
    n, m = B.shape
    aug = np.zeros((n + m, n + m))
    aug[:n, :n] = A * Ts
    aug[:n, n:] = B * Ts
    e = expm_small(aug)
    return e[:n, :n], e[:n, n:]


def _rk4_tuple(k: _Consts, x: tuple, tau, gamma, d_c, w, h: float) -> tuple:
    k1 = _f_tuple(k, x, tau, gamma, d_c, w)
    x2 = tuple(a + 0.5 * h * b for a, b in zip(x, k1))
    k2 = _f_tuple(k, x2, tau, gamma, d_c, w)
    x3 = tuple(a + 0.5 * h * b for a, b in zip(x, k2))
    k3 = _f_tuple(k, x3, tau, gamma, d_c, w)
    x4 = tuple(a + h * b for a, b in zip(x, k3))
    k4 = _f_tuple(k, x4, tau, gamma, d_c, w)
    return tuple(a + h / 6.0 * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                 for a, b1, b2, b3, b4 in zip(x, k1, k2, k3, k4))


def _euler_tuple(k: _Consts, x: tuple, tau, gamma, d_c, w, h: float) -> tuple:
    return tuple(a + h * b for a, b in zip(x, _f_tuple(k, x, tau, gamma, d_c, w)))


_STEPPERS = {"rk4": _rk4_tuple, "euler": _euler_tuple}


def integrate(p: VehicleParams, x: np.ndarray, tau: np.ndarray, h: float, *,
              gamma: np.ndarray | None = None, d_c: np.ndarray | None = None,
              w: np.ndarray | None = None, substeps: int = 1,
              method: str = "rk4") -> np.ndarray:
    """x(t + h) (6,) with tau, gamma, d_c, w held over [t, t + h] (zero-order hold).

    ``method`` is "rk4" (default) or "euler"; ``substeps`` fixed steps of h/substeps.
    """
    step = _STEPPERS[method]
    k = _consts(p)
    xt = tuple(_seq(x, None))
    args = (_seq(tau, None), _seq(gamma, _ONES3), _seq(d_c, _ZEROS3), _seq(w, _ZEROS3))
    hs = h / substeps
    for _ in range(substeps):
        xt = step(k, xt, *args, hs)
    return np.array(xt)


def F(p: VehicleParams, x: np.ndarray, tau: np.ndarray, Ts: float,
      gamma: np.ndarray | None = None, d_c: np.ndarray | None = None,
      substeps: int = 1, method: str = "rk4") -> np.ndarray:
    """The discrete model x(k+1) = F(x(k), tau(k), gamma) (6,) of SPEC §3.

    One RK4 step per substep over Ts [s], inputs held; shared by every observer and
    controller so that prediction and estimation use the same model.
    """
    return integrate(p, x, tau, Ts, gamma=gamma, d_c=d_c, substeps=substeps, method=method)


def simulate_held(p: VehicleParams, x0: np.ndarray, tau: np.ndarray, Ts: float, steps: int,
                  gamma: np.ndarray | None = None, substeps: int = 1,
                  method: str = "rk4", d_c: np.ndarray | None = None) -> np.ndarray:
    """Trajectory of F with the input (and drift force d_c, NED) held: (steps, 6) rows
    x(1) ... x(steps).

    The MPC free response y0 of SPEC §4 step 1; float hot path, no per-step arrays.
    """
    step = _STEPPERS[method]
    k = _consts(p)
    xt = tuple(_seq(x0, None))
    args = (_seq(tau, None), _seq(gamma, _ONES3), _seq(d_c, _ZEROS3), _ZEROS3)
    hs = Ts / substeps
    out = np.empty((steps, NX))
    for i in range(steps):
        for _ in range(substeps):
            xt = step(k, xt, *args, hs)
        out[i] = xt
    return out


def simulate_inputs(p: VehicleParams, x0: np.ndarray, taus: np.ndarray, Ts: float,
                    gamma: np.ndarray | None = None, substeps: int = 1,
                    method: str = "rk4") -> np.ndarray:
    """Trajectory of F under an input sequence taus (K, 3): returns (K, 6), x(1)..x(K)."""
    step = _STEPPERS[method]
    k = _consts(p)
    xt = tuple(_seq(x0, None))
    g = _seq(gamma, _ONES3)
    hs = Ts / substeps
    out = np.empty((len(taus), NX))
    for i, tau in enumerate(np.asarray(taus, dtype=float)):
        t = (float(tau[0]), float(tau[1]), float(tau[2]))
        for _ in range(substeps):
            xt = step(k, xt, t, g, _ZEROS3, _ZEROS3, hs)
        out[i] = xt
    return out


def rollout_sensitivity(p: VehicleParams, x0: np.ndarray, U: np.ndarray, N: int,
                        Ts: float, gamma: np.ndarray | None = None,
                        d_c: np.ndarray | None = None,
                        substeps: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """The prediction of F under an input plan and its exact derivative (SPEC §3, §6).

    x0: (6,) initial state; U: (Nu, 3) input blocks [N, N, N·m], block j applied at step j
    and the last one held from step Nu - 1 to N - 1 (the NMPC's and MPC-NPLT's plan);
    gamma (3,) effectiveness and d_c (3,) NED drift force held; ``substeps`` classical RK4
    steps of Ts / substeps [s] per sample.

    Returns ``Y`` (N, 6), rows x(1)..x(N), and ``dY`` (6N, 3Nu) with
    ``dY[6 i + a, 3 j + b] = d x_a(i + 1) / d U[j, b]``: forward tangent propagation
    through every RK4 stage (RK4 applied to the variational equation
    ``X' = A(x) X + B E_j``, A = df/dx at the stage states, B = df/dtau), so the
    derivative is that of the discrete model itself, not of the continuous one. Not
    checked for finiteness (the callers decide what a non-finite prediction means).
    The compiled form is ``auv_rollout_sensitivity`` (model/kernel/auv_sensitivity.h).
    """
    U = np.asarray(U, dtype=float).reshape(-1, 3)
    Nu = U.shape[0]
    nd = 3 * Nu
    h = Ts / substeps
    g = np.ones(3) if gamma is None else np.asarray(gamma, dtype=float)
    dc = np.zeros(3) if d_c is None else np.asarray(d_c, dtype=float)
    B = np.zeros((NX, 3))
    B[3:6, :] = p.M_inv * g
    Y = np.empty((N, NX))
    dY = np.zeros((N, NX, nd))
    X = np.zeros((NX, nd))
    xk = np.array(x0, dtype=float)
    for i in range(N):
        j = min(i, Nu - 1)
        tau = U[j]
        c = 3 * (j + 1)                    # columns that can be non-zero so far
        Xc = X[:, :c]
        Bu = np.zeros((NX, c))
        Bu[:, 3 * j:c] = B
        for _ in range(substeps):
            k1 = f(p, xk, tau, g, dc)
            K1 = jacobians(p, xk, tau, g, dc)[0] @ Xc + Bu
            x2 = xk + 0.5 * h * k1
            k2 = f(p, x2, tau, g, dc)
            K2 = jacobians(p, x2, tau, g, dc)[0] @ (Xc + 0.5 * h * K1) + Bu
            x3 = xk + 0.5 * h * k2
            k3 = f(p, x3, tau, g, dc)
            K3 = jacobians(p, x3, tau, g, dc)[0] @ (Xc + 0.5 * h * K2) + Bu
            x4 = xk + h * k3
            k4 = f(p, x4, tau, g, dc)
            K4 = jacobians(p, x4, tau, g, dc)[0] @ (Xc + h * K3) + Bu
            xk = xk + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
            Xc = Xc + (h / 6.0) * (K1 + 2.0 * K2 + 2.0 * K3 + K4)
        X[:, :c] = Xc
        Y[i] = xk
        dY[i] = X
    return Y, dY.reshape(NX * N, nd)


def wrap_angle(a):
    """Wrap an angle (or array) to (-pi, pi] [rad]."""
    w = np.mod(np.asarray(a, dtype=float) + math.pi, 2 * math.pi) - math.pi
    w = np.where(w == -math.pi, math.pi, w)
    return float(w) if np.ndim(w) == 0 else w


def f_current(p: VehicleParams, x: np.ndarray, tau: np.ndarray,
              gamma: np.ndarray | None = None, d_c: np.ndarray | None = None,
              w: np.ndarray | None = None, V_c: np.ndarray | None = None) -> np.ndarray:
    """Plant dynamics with a constant NED current velocity V_c (2,) [m/s] (eq. 2.17–2.18).

    Hydrodynamic terms act on the relative velocity nu_r = nu - J(psi)^T [V_c, 0];
    eta_dot = J nu. For a constant irrotational current, M nu_r_dot + C(nu_r) nu_r +
    D(nu_r) nu_r = tau (Fossen 2011, §10.3) and nu_c_dot = r [v_c, -u_c, 0], so

        x_dot = f(x_r) + [V_cx, V_cy, 0, r v_c, -r u_c, 0],  x_r = [eta, nu_r].

    Only the plant uses this form; observers and controllers use f (no current).
    """
    if V_c is None:
        return f(p, x, tau, gamma, d_c, w)
    x = np.asarray(x, dtype=float)
    c, s = math.cos(x[2]), math.sin(x[2])
    u_c = c * V_c[0] + s * V_c[1]
    v_c = -s * V_c[0] + c * V_c[1]
    x_r = x.copy()
    x_r[3] -= u_c
    x_r[4] -= v_c
    out = f(p, x_r, tau, gamma, d_c, w)
    out[0] += V_c[0]
    out[1] += V_c[1]
    out[3] += x[5] * v_c
    out[4] -= x[5] * u_c
    # the kinematics of f(x_r) used nu_r; J nu = J nu_r + V_c, added above
    return out
