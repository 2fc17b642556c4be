"""The information bound of a run: a Kalman filter on the true model with the fault known
(SPEC §1, §12).

Beside a sensor-fault case's tracking error the experiments report the posterior
standard deviation that a Kalman filter would reach on the *true* model, linearised along
the run's *true* trajectory, with every sensor fault known (a frozen channel, an outlier
sample, a lost fix are simply not used; an x5 noise is a x5 measurement sd; a bias or a
drift of known onset but unknown size is an offset state of the filter, ``offsets``,
which the data estimate along with the state: a bias of known size would cost nothing,
and no estimator knows it). For a linear-Gaussian model that filter's
covariance is the posterior covariance of the state given the measurements, the bound no
estimator beats; along the true trajectory it is the usual linearised (posterior
Cramér–Rao) approximation of that bound for the nonlinear vehicle. The covariances do not
depend on the measured values, so only the run's inputs enter: true states, applied
forces, the plant's disturbance intensities and which measurements exist.

**Filter state** ``s = [x, y, psi, u, v, r, (d_cx, d_cy), (b)]``: the vehicle state of
SPEC §1, the two NED drift-force components [N] when ``drift_sigma > 0`` and the bias of
the gyro heading [rad] when a gyro heading is in use (``n = 6``, ``8``, ``7`` or ``9``).

**Dynamics.** Over step k, ``[t_k, t_k+1)``, the plant holds ``tau_k``, the drift force
and the process force ``w_k`` (SPEC §1, Disturbances and uncertainty); linearised about
``(x_k, tau_k, d_c,k)`` (gamma = 1: ``tau`` is the force after the actuator faults)::

    s_dot = A_aug,k s + B_w w_k,      A_aug,k = [[A_k, B_d,k, 0], [0, 0, 0], [0, 0, 0]]
    A_k   = df/dx (x_k, tau_k, d_c,k)          (dynamics.jacobians)
    B_d,k = df/dd_c = [0; M^-1 J(psi_k)' [:, :2]]   (d_c enters as J(psi)' d_c, SPEC §1)
    B_w   = df/dw   = [0; M^-1]                  (body-frame process force)

discretised exactly for the held inputs by one matrix exponential per step::

    expm(Ts [[A_aug,k, B_w], [0, 0]]) = [[Phi_k, G_w,k], [0, I]]
    s_k+1 = Phi_k s_k + G_w,k w_k + [0_6; e_d,k; e_b,k]
    Q_k   = G_w,k diag(process_std^2) G_w,k' + blockdiag(0_6, drift_sigma^2 Ts I_2,
                                                      heading2_rw^2 Ts)

The drift force is the plant's *discrete* random walk (SPEC §1: per communication step h,
``d_c += sigma sqrt(h) n``, held over the step), so ``Q_d = sigma^2 Ts`` per axis with the
drift held over the step (the zero-order hold above) is the plant's own model, exact; the
integrated continuous random walk (drift varying inside the step, ``Ts^3/3`` terms) would
describe a different plant. It assumes the plant's communication step equals ``Ts``. The
plant's projection of the walk onto the disc of radius ``drift_bound`` is not modelled
(it is nonlinear; at sigma = 1 N/sqrt(s) the walk's sd after 200 s is 14 N, a 50 N bound
is 3.5 sd away). The gyro heading's bias advances after each step like the drift force
(``b_k+1 = b_k + heading2_rw sqrt(Ts) n``), the process force is a fresh
``N(0, diag(process_std^2))`` sample held over each step (both exact as discretised).

**Measurements** at sample k (SPEC §1, §12; the aiding suite of model/aiding.py)::

    y_k,i      = x_k,i + n,          R = (meas_std_i scale_k,i)^2,  channels with use[k, i]
    heading2_k = psi_k + b_k + n2,   R = heading2_std^2,            where heading2[k]
    fix (m, d) = [x_m, y_m] + n_f,   R = fix_std^2 I_2,             used from sample d on

Prior ``P0`` at sample 0 (default): ``diag(meas_std^2)`` on the vehicle state, 0 on the
drift (the plant's initial drift is known), ``heading2_bias_sd0^2`` on the bias; sample 0
then adds its own measurements.

**Delayed fixes, exactly.** ``sd[k]`` is the posterior given exactly the measurements
*delivered* by sample k: a fix valid at m and delivered at d is not used before d and,
from d on, is a measurement of the position at m. Done by re-filtering: the filter stores
its prior and posterior covariance at every sample; when fixes are delivered at sample d
it restarts from its stored prior at ``s = min`` of their validity indices (a prior that
only measurements valid before s enter, all of them already delivered) and re-runs the
update and prediction over ``s..d`` with every measurement delivered by d (which also
overwrites the stored history that later fixes restart from). Chosen over a shift register
of past positions in the state because it is exact for any ``(m, d)`` pairs (any latency,
lost fixes, fixes overtaking each other) without growing the state; the extra cost is one
pass over each fix's latency window (3 samples per fix at 0.2 s, 0.5 s latency).

Updates use the Joseph form; every measurement variance must be positive.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from ..config import as_float
from ..errors import ConfigError, InputError
from ..model.dynamics import NX, STATE_NAMES, expm_small, jacobians, rotation
from ..model.vehicle import VehicleParams

__all__ = ["SensorModel", "BoundResult", "information_bound", "discretise",
           "delayed_kalman_covariances", "bound_abs"]


def _bool_array(value, key: str, shape: tuple[int, ...]) -> np.ndarray:
    arr = np.asarray(value)
    if arr.shape != shape:
        raise ConfigError(f"'{key}' must have shape {shape}, got {arr.shape}")
    if arr.dtype != bool:
        raise ConfigError(f"'{key}' must be a boolean array, got dtype {arr.dtype}")
    out = arr.copy()
    out.setflags(write=False)
    return out


def _float_array(value, key: str, shape: tuple[int, ...] | None = None) -> np.ndarray:
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"'{key}' must be a numeric array: {exc}") from exc
    if shape is not None and arr.shape != shape:
        raise ConfigError(f"'{key}' must have shape {shape}, got {arr.shape}")
    if not np.isfinite(arr).all():
        raise ConfigError(f"'{key}' must be finite")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class SensorModel:
    """The sensors in use at each sample of a run, with the fault known (validated).

    Attributes:
        meas_std: (6,) healthy sd of ``y = x + n`` [m, m, rad, m/s, m/s, rad/s] (> 0).
        use: (K+1, 6) bool, channel i measured at sample k (a frozen channel: False from
            the freeze on; an outlier sample or a dropout: False).
        scale: (K+1, 6) sd factor (> 0, finite; noise x5 -> 5); a known bias or drift is
            removed by the known-fault filter: scale 1.
        fixes: ``(m, d)`` pairs of sample indices, ``0 <= m <= d <= K``: a position fix
            valid at sample m (the position at t_m) delivered at sample d; only the fixes
            in use (lost ones, outliers and dropped-out ones left out).
        fix_std: fix noise sd per axis [m] (> 0).
        heading2: (K+1,) bool, gyro heading measured at sample k; None: no gyro heading
            (and no bias state).
        heading2_std: its white-noise sd [rad] (> 0).
        heading2_rw: its bias random walk intensity [rad/sqrt(s)] (>= 0).
        heading2_bias_sd0: prior sd of the bias at sample 0 [rad] (>= 0; the plant's
            ``heading2_bias0`` known: 0).
        offsets: ``(j, coef)`` pairs: an unknown constant theta (a state of its own,
            prior sd ``offset_sd0``) adds ``coef[k] theta`` to channel j's measurement at
            sample k (j = 0..5 the six channels, 6 the gyro heading; coef (K+1,)): a bias
            of unknown size from its onset (coef 1 from there), a drift of unknown rate
            (coef t_k - onset).
        offset_sd0: the offsets' prior sd (default 100: no prior information).

    Raises ConfigError naming the field for a wrong shape, type or value.
    """

    meas_std: np.ndarray
    use: np.ndarray
    scale: np.ndarray
    fixes: tuple = ()
    fix_std: float = 0.3
    heading2: np.ndarray | None = None
    heading2_std: float = 0.002
    heading2_rw: float = 1e-4
    heading2_bias_sd0: float = 0.0
    offsets: tuple = ()
    offset_sd0: float = 100.0

    def __post_init__(self) -> None:
        s = object.__setattr__
        meas_std = _float_array(self.meas_std, "meas_std", (NX,))
        if (meas_std <= 0).any():
            raise ConfigError(f"'meas_std' must be positive, got {meas_std.tolist()}")
        s(self, "meas_std", meas_std)
        use = np.asarray(self.use)
        if use.ndim != 2 or use.shape[1] != NX or use.shape[0] < 1:
            raise ConfigError(f"'use' must have shape (K+1, 6), got {use.shape}")
        n1 = use.shape[0]
        s(self, "use", _bool_array(use, "use", (n1, NX)))
        scale = _float_array(self.scale, "scale", (n1, NX))
        if (scale <= 0).any():
            raise ConfigError("'scale' must be positive (a channel not measured: use False)")
        s(self, "scale", scale)
        s(self, "fixes", self._check_fixes(self.fixes, n1 - 1))
        s(self, "fix_std", as_float(self.fix_std, "fix_std", lo=0.0, lo_open=True))
        if self.heading2 is not None:
            s(self, "heading2", _bool_array(self.heading2, "heading2", (n1,)))
        s(self, "heading2_std", as_float(self.heading2_std, "heading2_std", lo=0.0,
                                         lo_open=True))
        s(self, "heading2_rw", as_float(self.heading2_rw, "heading2_rw", lo=0.0))
        s(self, "heading2_bias_sd0", as_float(self.heading2_bias_sd0, "heading2_bias_sd0",
                                              lo=0.0))
        offsets = []
        for i, item in enumerate(self.offsets):
            try:
                j, coef = item
            except (TypeError, ValueError) as exc:
                raise ConfigError(f"'offsets[{i}]' must be a (channel, coef) pair: {exc}") \
                    from exc
            if j not in range(NX + 1) or (j == NX and self.heading2 is None):
                raise ConfigError(f"'offsets[{i}]' channel must be 0..5 (or 6, the gyro "
                                  f"heading, when it is in use), got {j!r}")
            offsets.append((int(j), _float_array(coef, f"offsets[{i}]", (n1,))))
        s(self, "offsets", tuple(offsets))
        s(self, "offset_sd0", as_float(self.offset_sd0, "offset_sd0", lo=0.0, lo_open=True))

    @staticmethod
    def _check_fixes(fixes, K: int) -> tuple[tuple[int, int], ...]:
        try:
            pairs = [tuple(p) for p in fixes]
        except TypeError as exc:
            raise ConfigError(f"'fixes' must be a sequence of (m, d) pairs: {exc}") from exc
        out = []
        for p in pairs:
            if len(p) != 2 or not all(isinstance(i, (int, np.integer)) and
                                      not isinstance(i, (bool, np.bool_)) for i in p):
                raise ConfigError(f"'fixes' entries must be (m, d) integer pairs, got {p!r}")
            m, d = int(p[0]), int(p[1])
            if not 0 <= m <= d <= K:
                raise ConfigError(f"'fixes' entry ({m}, {d}) must have 0 <= m <= d <= K = {K}")
            out.append((m, d))
        return tuple(out)

    @property
    def n_samples(self) -> int:
        """K + 1, the number of samples the model describes."""
        return self.use.shape[0]

    @classmethod
    def healthy(cls, n_samples: int, meas_std: Sequence[float], **kw) -> "SensorModel":
        """All six channels measured at every one of ``n_samples`` samples with scale 1;
        ``kw`` the other fields."""
        return cls(meas_std=np.asarray(meas_std, dtype=float),
                   use=np.ones((n_samples, NX), dtype=bool),
                   scale=np.ones((n_samples, NX)), **kw)


class BoundResult(NamedTuple):
    """The bound of a run.

    sd: (K+1, 6) posterior sd of ``[x, y, psi, u, v, r]`` at sample k given exactly the
        measurements delivered by sample k [m, m, rad, m/s, m/s, rad/s].
    P: (K+1, n, n) the posterior covariance of the filter state at sample k (same
        information set).
    names: the n filter-state names (``STATE_NAMES`` + "d_cx", "d_cy" + "heading2_bias").
    """

    sd: np.ndarray
    P: np.ndarray
    names: tuple[str, ...]


def discretise(params: VehicleParams, x_true: np.ndarray, tau: np.ndarray, Ts: float, *,
               drift_sigma: float = 0.0, process_std: Sequence[float] = (0.0, 0.0, 0.0),
               bias_state: bool = False, heading2_rw: float = 0.0,
               d_c: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(Phi (K, n, n), Q (K, n, n)) of the filter state along the true trajectory (module
    docstring): x_true (K+1, 6) or (K, 6) (only rows 0..K-1 are linearisation points),
    tau (K, 3) the applied force over [t_k, t_k+1) [N, N, N·m], Ts [s]; drift states when
    ``drift_sigma`` [N/sqrt(s)] > 0, a bias state when ``bias_state`` (random walk
    ``heading2_rw`` [rad/sqrt(s)]); ``d_c`` (K, 2 or 3) the true NED drift force for the
    linearisation's psi column (None: 0). Inputs are taken as already validated."""
    K = tau.shape[0]
    nd = 2 if drift_sigma > 0 else 0
    n = NX + nd + (1 if bias_state else 0)
    pstd = np.asarray(process_std, dtype=float)
    has_w = bool((pstd > 0).any())
    nz = n + (3 if has_w else 0)
    phis, Qs = np.empty((K, n, n)), np.zeros((K, n, n))
    Z = np.zeros((nz, nz))
    Minv_Ts = params.M_inv * Ts
    if has_w:
        Z[3:6, n:] = Minv_Ts                        # B_w = [0; M^-1]
    Sw = np.diag(pstd ** 2)
    q_const = np.zeros(n)
    q_const[NX:NX + nd] = drift_sigma ** 2 * Ts
    if bias_state:
        q_const[-1] = heading2_rw ** 2 * Ts
    dc = np.zeros(3)
    for k in range(K):
        if d_c is not None:
            dc[:d_c.shape[1]] = d_c[k]
        A = jacobians(params, x_true[k], tau[k], None, dc)[0]
        Z[:NX, :NX] = A * Ts
        if nd:
            Z[3:6, NX:NX + 2] = Minv_Ts @ rotation(x_true[k, 2]).T[:, :2]
        E = expm_small(Z)
        phis[k] = E[:n, :n]
        if has_w:
            G = E[:n, n:]
            Qs[k] = G @ Sw @ G.T
        Qs[k][np.diag_indices(n)] += q_const
    return phis, Qs


def _joseph(P: np.ndarray, H: np.ndarray, r: np.ndarray) -> np.ndarray:
    """Posterior covariance after measuring ``H s + v``, v ~ N(0, diag(r))."""
    S = H @ P @ H.T
    S[np.diag_indices(len(r))] += r
    Kt = np.linalg.solve(S, H @ P)                  # (K_gain)', S symmetric
    IKH = np.eye(P.shape[0]) - Kt.T @ H
    out = IKH @ P @ IKH.T + (Kt.T * r) @ Kt
    return 0.5 * (out + out.T)


def delayed_kalman_covariances(phis: np.ndarray, Qs: np.ndarray, P0: np.ndarray,
                               immediate: Sequence[tuple[np.ndarray, np.ndarray]],
                               delayed: Sequence[tuple[int, int, np.ndarray, np.ndarray]] = ()
                               ) -> np.ndarray:
    """Posterior covariances (K+1, n, n) of the linear model
    ``s_k+1 = phis[k] s_k + w_k``, ``w_k ~ N(0, Qs[k])``, ``s_0 ~ N(., P0)``, where entry
    k is given exactly the measurements delivered by sample k.

    immediate: K+1 pairs ``(H (p_k, n), r (p_k,))``: measured and delivered at sample k
        (p_k may be 0); delayed: ``(m, d, H (q, n), r (q,))``: a measurement of ``s_m``
        delivered at sample d >= m. Noise variances r must be positive. Exact delayed
        updates by re-filtering from the stored prior at the earliest validity among the
        measurements delivered at d (module docstring)."""
    K = len(phis)
    n = P0.shape[0]
    by_delivery: dict[int, list[int]] = {}
    for i, (m, d, _H, _r) in enumerate(delayed):
        by_delivery.setdefault(d, []).append(i)
    by_validity: dict[int, list[int]] = {}
    delivered = np.zeros(len(delayed), dtype=bool)
    for i, (m, _d, _H, _r) in enumerate(delayed):
        by_validity.setdefault(m, []).append(i)
    prior = np.empty((K + 1, n, n))
    post = np.empty((K + 1, n, n))
    out = np.empty((K + 1, n, n))

    def update(j: int) -> np.ndarray:
        H, r = immediate[j]
        rows = [(H, r)] if len(r) else []
        rows += [(delayed[i][2], delayed[i][3]) for i in by_validity.get(j, ()) if delivered[i]]
        if not rows:
            return prior[j]
        if len(rows) == 1:
            return _joseph(prior[j], *rows[0])
        return _joseph(prior[j], np.vstack([h for h, _ in rows]),
                       np.concatenate([v for _, v in rows]))

    for k in range(K + 1):
        prior[k] = P0 if k == 0 else phis[k - 1] @ post[k - 1] @ phis[k - 1].T + Qs[k - 1]
        new = by_delivery.get(k, ())
        for i in new:
            delivered[i] = True
        start = min([delayed[i][0] for i in new] + [k])
        for j in range(start, k + 1):
            if j > start:
                prior[j] = phis[j - 1] @ post[j - 1] @ phis[j - 1].T + Qs[j - 1]
            post[j] = update(j)
        out[k] = post[k]
    return out


def _check_inputs(params, x_true, tau, Ts, sensors, drift_sigma, process_std, P0):
    if not isinstance(sensors, SensorModel):
        raise ConfigError(f"'sensors' must be a SensorModel, got {type(sensors).__name__}")
    if not isinstance(params, VehicleParams):
        raise ConfigError(f"'params' must be VehicleParams, got {type(params).__name__}")
    Ts = as_float(Ts, "Ts", lo=0.0, lo_open=True)
    drift_sigma = as_float(drift_sigma, "drift_sigma", lo=0.0)
    try:
        pstd = np.array(process_std, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"'process_std' must be 3 numbers: {exc}") from exc
    if pstd.shape != (3,) or not np.isfinite(pstd).all() or (pstd < 0).any():
        raise ConfigError(f"'process_std' must be 3 finite non-negative numbers, "
                          f"got {pstd.tolist()}")
    x = np.asarray(x_true, dtype=float)
    n1 = sensors.n_samples
    if x.shape != (n1, NX):
        raise InputError(f"'x_true' must have shape (K+1, 6) = ({n1}, 6) as the sensors' "
                         f"'use', got {x.shape}")
    if not np.isfinite(x).all():
        raise InputError("'x_true' must be finite")
    u = np.asarray(tau, dtype=float)
    if u.ndim != 2 or u.shape[1] != 3 or u.shape[0] not in (n1 - 1, n1):
        raise InputError(f"'tau' must have shape (K, 3) = ({n1 - 1}, 3) (or (K+1, 3)), "
                         f"got {u.shape}")
    if not np.isfinite(u).all():
        raise InputError("'tau' must be finite")
    return Ts, drift_sigma, pstd, x, u[:n1 - 1]


def _prior(P0, sensors: SensorModel, n: int, nd: int, nb: int) -> np.ndarray:
    default = np.zeros((n, n))
    default[np.diag_indices(NX)] = sensors.meas_std ** 2
    if nb:
        default[-1, -1] = sensors.heading2_bias_sd0 ** 2
    if P0 is None:
        return default
    try:
        P = np.array(P0, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"'P0' must be a numeric matrix: {exc}") from exc
    if P.shape == (NX, NX) and n > NX:
        default[:NX, :NX] = P
        P = default
    if P.shape != (n, n):
        raise ConfigError(f"'P0' must have shape (6, 6) or ({n}, {n}) (the filter state "
                          f"with {nd} drift and {nb} bias states), got {P.shape}")
    if not np.isfinite(P).all() or not np.allclose(P, P.T, rtol=1e-12, atol=0.0) \
            or (np.diag(P) < 0).any():
        raise ConfigError("'P0' must be a finite symmetric matrix with a non-negative "
                          "diagonal")
    return P


def information_bound(params: VehicleParams, x_true: np.ndarray, tau: np.ndarray,
                      Ts: float, *, sensors: SensorModel, drift_sigma: float = 0.0,
                      process_std: Sequence[float] = (0.0, 0.0, 0.0),
                      P0: np.ndarray | None = None,
                      d_c: np.ndarray | None = None) -> BoundResult:
    """The posterior sd of a Kalman filter on the true model with the faults known, along
    a run (module docstring for the model).

    Args:
        params: the plant's vehicle.
        x_true: (K+1, 6) true states at t_k = k Ts.
        tau: (K, 3) applied forces over [t_k, t_k+1) after actuator faults [N, N, N·m]
            ((K+1, 3) accepted, the last row unused).
        Ts: sample time [s] (the plant's communication step).
        sensors: the measurements in use (:class:`SensorModel`, K+1 samples).
        drift_sigma: the plant's drift-force random walk intensity [N/sqrt(s)] on each
            NED axis (> 0 adds two drift states, initially known: 0).
        process_std: (3,) sd of the body-frame process force held per step [N, N, N·m].
        P0: prior covariance at sample 0, (6, 6) of the vehicle state (drift and bias
            blocks as by default) or (n, n) of the filter state; None: diag(meas_std^2),
            0 on the drift, ``heading2_bias_sd0^2`` on the bias.
        d_c: (K, 2) or (K, 3) the true NED drift force over each step, for the
            linearisation (its psi dependence); None: 0.

    Returns :class:`BoundResult`. Raises ConfigError (settings, the sensor model, P0) or
    InputError (x_true, tau, d_c: shape or non-finite) naming the argument. 0.1-0.3 s
    for K = 1000 with drift, gyro heading and fixes.
    """
    Ts, drift_sigma, pstd, x, u = _check_inputs(params, x_true, tau, Ts, sensors,
                                                drift_sigma, process_std, P0)
    K = x.shape[0] - 1
    if d_c is not None:
        d_c = np.asarray(d_c, dtype=float)
        if d_c.ndim != 2 or d_c.shape[0] not in (K, K + 1) or d_c.shape[1] not in (2, 3) \
                or not np.isfinite(d_c).all():
            raise InputError(f"'d_c' must be a finite (K, 2) or (K, 3) array with K = {K}, "
                             f"got shape {d_c.shape}")
    nd = 2 if drift_sigma > 0 else 0
    nb = 1 if sensors.heading2 is not None else 0
    n = NX + nd + nb
    names = STATE_NAMES + (("d_cx", "d_cy") if nd else ()) + (("heading2_bias",) if nb else ())
    phis, Qs = discretise(params, x, u, Ts, drift_sigma=drift_sigma, process_std=pstd,
                          bias_state=bool(nb), heading2_rw=sensors.heading2_rw, d_c=d_c)
    no = len(sensors.offsets)                       # constants: identity, no noise
    P_start = _prior(P0, sensors, n, nd, nb)
    if no:
        phis = np.concatenate([np.concatenate([phis, np.zeros((K, n, no))], axis=2),
                               np.concatenate([np.zeros((K, no, n)),
                                               np.broadcast_to(np.eye(no), (K, no, no))],
                                              axis=2)], axis=1)
        Qs = np.pad(Qs, ((0, 0), (0, no), (0, no)))
        P_start = np.pad(P_start, ((0, no), (0, no)))
        P_start[n:, n:] = sensors.offset_sd0 ** 2 * np.eye(no)
        names = names + tuple(f"offset[{i}]" for i in range(no))
    eye = np.eye(n + no)
    h2_row = np.zeros((1, n + no))
    if nb:
        h2_row[0, 2] = h2_row[0, n - 1] = 1.0       # heading2 = psi + b + n2
    var = sensors.meas_std ** 2 * sensors.scale ** 2
    immediate = []
    for k in range(K + 1):
        idx = np.flatnonzero(sensors.use[k])
        H, r = eye[idx], var[k, idx]
        if nb and sensors.heading2[k]:
            H = np.vstack([H, h2_row])
            r = np.append(r, sensors.heading2_std ** 2)
            idx = np.append(idx, NX)
        if no:
            H = H.copy()
            for o, (j, coef) in enumerate(sensors.offsets):
                H[idx == j, n + o] = coef[k]        # + coef_k theta_o on channel j
        immediate.append((H, r))
    H_fix, r_fix = eye[:2], np.full(2, sensors.fix_std ** 2)
    delayed = [(m, d, H_fix, r_fix) for m, d in sensors.fixes]
    P = delayed_kalman_covariances(phis, Qs, P_start, immediate, delayed)
    diag = np.einsum("kii->ki", P[:, :NX, :NX])
    sd = np.sqrt(np.maximum(diag, 0.0))
    return BoundResult(sd=sd, P=P, names=names)


def bound_abs(sd):
    """``sqrt(2/pi) sd``: the mean absolute value of a zero-mean Gaussian estimation error
    of standard deviation ``sd`` (any shape, same units). A lower bound on the mean
    |tracking error| when the control error is independent of the estimation error: then
    the tracking error is the sum of the two and its mean |.| is at least that of the
    estimation error alone (Gaussian, symmetric: E|e + c| >= E|e| for c independent)."""
    return math.sqrt(2.0 / math.pi) * np.asarray(sd, dtype=float)
