"""The compiled fast path of the dual EKF sample (SPEC §3, thesis Algorithm 2;
docs/observers.md, docs/performance.md).

:class:`DualEKFKernel` wraps ``dual_ekf_step.c``: one ctypes call computes a whole sample
of :meth:`auvftc.observers.dual_ekf.DualEKF._compute` -- the time updates with the block
exponential (phi, G_gamma and the recurrent dphi_i), the state update, R_gamma, the
forgetting of P_gamma, the score test of change-triggered forgetting, the parameter
update and the posterior sensitivities -- which the numpy reference path computes with
about forty numpy calls (kept unchanged as the oracle; ``kernel = "reference"``), and
ln det S of the state filter's innovation covariance (the drift hypothesis); with
``sensitivity = "exact"`` the sensitivity recursion takes the exact Jacobians of the RK4
(or Euler) step, computed in the C code as ``DualEKF._flow_jacobians`` computes them.
The configurations with sensor FDI have no compiled path here (:func:`covers`; the
standalone DualEKF core runs them in C with the sample's two parts, dual_ekf_predict and
dual_ekf_update). The library is compiled once per source hash (:mod:`auvftc.clib`);
:func:`dual_ekf_kernel` returns None and the reason when it cannot be had, and the
filter then runs the reference path.
"""

from __future__ import annotations

import ctypes
from pathlib import Path

import numpy as np

from ...clib import KernelObject, address, load_function, warn_fallback
from ...errors import NumericalError
from ...model.kernel import VEH_SIZE, pack_vehicle
from ...model.vehicle import VehicleParams

__all__ = ["SOURCE", "DualEKFKernel", "dual_ekf_kernel", "covers", "Layout",
           "EXPM_LARGE_NORM", "STATUS_MESSAGES"]

SOURCE = Path(__file__).resolve().parent / "dual_ekf_step.c"

#: largest state dimension (6, or 8 with the drift augmentation): the size of the Q_c slot
NMAX = 8
NY, NG = 6, 3
#: offsets of the real configuration (C_* in dual_ekf_step.c)
C_VEH = 0
C_QC = C_VEH + VEH_SIZE
C_R = C_QC + NMAX * NMAX
C_RE = C_R + NY * NY
C_SCALARS = ("Ts", "lambda_x", "lambda_w", "excitation_ref", "lambda_slow", "lambda_fast",
             "change_rho", "change_threshold", "reset_var", "pw_min", "pw_max",
             "gamma_min", "gamma_max")
C_TS = C_RE + NY * NY
C_SIZE = C_TS + len(C_SCALARS)
#: the integer configuration (I_* in dual_ekf_step.c)
I_FIELDS = ("n", "recurrent", "forgetting", "weight_full", "euler", "substeps", "wrap",
            "hold", "exact")
FORGETTING_CODES = {"uniform": 0, "directional": 1, "change_triggered": 2}
#: input after the state: y (6), u(k-1) (3), k, fast_end, first
IN_EXTRA = NY + NG + 3
#: output after the state: change_stat, fast_end, adapting, innovation_norm, ln det S
OUT_EXTRA = 5
#: return code: the block matrix's norm needs scipy's expm (the sample runs the reference)
EXPM_LARGE_NORM = 2
_NOT_PD = "Matrix is not positive definite"       # numpy's LinAlgError text
#: the other return codes: the NumericalError the reference path raises for the same failure
STATUS_MESSAGES = {1: "non-finite matrix in the matrix exponential",
                   3: f"innovation covariance is not positive definite: {_NOT_PD}",
                   4: f"weight innovation noise not positive definite: {_NOT_PD}",
                   5: f"innovation covariance is not positive definite: {_NOT_PD}"}

#: dual_ekf_step's arguments: cfg, icfg, in, out
ARGTYPES = [ctypes.c_void_p] * 4


def _function():
    """The C function ``dual_ekf_step`` and the reason, or None and why (auvftc.clib)."""
    return load_function(SOURCE, "dual_ekf_step", ARGTYPES)


class Layout:
    """Offsets of the filter state in the kernel's input and output vectors (``layout``
    in dual_ekf_step.c) for state dimension n: x (n), P (n, n), gamma (3), P_gamma (3, 3),
    dx_dgamma (n, 3), dP_dgamma (3, n, n), change_Z (3), change_V (3, 3)."""

    __slots__ = ("n", "x", "P", "gamma", "Pg", "dx", "dP", "Z", "V", "size")

    def __init__(self, n: int) -> None:
        self.n = n
        self.x = 0
        self.P = self.x + n
        self.gamma = self.P + n * n
        self.Pg = self.gamma + NG
        self.dx = self.Pg + NG * NG
        self.dP = self.dx + n * NG
        self.Z = self.dP + NG * n * n
        self.V = self.Z + NG
        self.size = self.V + NG * NG

    def __getstate__(self):
        return {k: getattr(self, k) for k in self.__slots__}

    def __setstate__(self, state):
        for k, v in state.items():
            object.__setattr__(self, k, v)


def covers(settings) -> tuple[bool, str]:
    """Whether the compiled sample covers these DualEKFSettings, and if not why: sensor
    FDI (SPEC §12) runs the reference path (its tests and filter bank sit between the
    time update and the measurement updates of the sample)."""
    if settings.sensor_fdi.enabled:
        return False, "sensor_fdi.enabled has no compiled path"
    return True, ""


class DualEKFKernel(KernelObject):
    """The compiled sample of one dual EKF (fixed settings, vehicle and state dimension).

    ``run(x, P, gamma, P_gamma, dx_dgamma, dP_dgamma, change_Z, change_V, y, u, k,
    fast_end, first, logdet=False)`` -> the values dict of ``DualEKF._compute_filter``
    (the same keys, views into one fresh array; ``innovation_logdet`` with ``logdet``),
    or None when this sample needs scipy's matrix exponential or
    the library cannot be had (a state restored in a process without a compiler; warned
    once): the caller then runs the reference path. Raises NumericalError with the reference
    path's message for a matrix that is not positive definite or a non-finite matrix
    exponential. Shapes and units as :class:`auvftc.observers.dual_ekf.DualEKF`: x (n,)
    [m, m, rad, m/s, m/s, rad/s (, N, N)], P (n, n), gamma (3,) [-], P_gamma (3, 3),
    dx_dgamma (n, 3), dP_dgamma (3, n, n), change_Z (3,), change_V (3, 3); y (6,) the
    measurement, u (3,) u(k-1) [N, N, N·m]; k the sample index, fast_end the first
    sample after the current fast phase, first: sample 0.
    """

    # Part of the filter's FMU state (pickled, auvftc.fmi.state): only arrays and
    # numbers are kept; the addresses of the constant buffers are taken again on use
    # (KernelObject).
    __slots__ = ("layout", "change", "_cfg", "_icfg", "_inp", "_ptrs")

    def __init__(self, params: VehicleParams, settings, n: int, Qc: np.ndarray,
                 hold: int) -> None:
        st = settings
        cfg = np.zeros(C_SIZE)
        cfg[C_VEH:C_QC] = pack_vehicle(params)
        cfg[C_QC:C_QC + n * n] = np.asarray(Qc, dtype=float).ravel()
        cfg[C_R:C_RE] = np.asarray(st.R, dtype=float).ravel()
        cfg[C_RE:C_TS] = np.asarray(st.Re, dtype=float).ravel()
        # the settings' own fields, and the variance added to P_gamma at a detection
        derived = {"reset_var": st.change_reset_sd ** 2}
        cfg[C_TS:] = [float(derived[name] if name in derived else getattr(st, name))
                      for name in C_SCALARS]
        icfg = {"n": n, "recurrent": int(st.derivative == "recurrent"),
                "forgetting": FORGETTING_CODES[st.forgetting],
                "weight_full": int(st.weight_noise == "full"),
                "euler": int(st.method == "euler"), "substeps": int(st.substeps),
                "wrap": int(st.wrap_heading), "hold": int(hold),
                "exact": int(st.sensitivity == "exact")}
        self.layout = Layout(n)
        self.change = st.forgetting == "change_triggered"
        self._cfg = cfg
        self._icfg = np.array([icfg[name] for name in I_FIELDS], dtype=np.intc)
        self._inp = np.zeros(self.layout.size + IN_EXTRA)
        self._ptrs: tuple | None = None

    def run(self, x, P, gamma, P_gamma, dx_dgamma, dP_dgamma, change_Z, change_V, y, u,
            k: int, fast_end: int, first: bool, logdet: bool = False) -> dict | None:
        ptrs = self._ptrs
        if ptrs is None:
            ptrs = self._ptrs = tuple(address(a) for a in (self._cfg, self._icfg,
                                                           self._inp))
        L, inp = self.layout, self._inp
        n = L.n
        inp[L.x:L.P] = x
        inp[L.P:L.gamma] = P.ravel()
        inp[L.gamma:L.Pg] = gamma
        inp[L.Pg:L.dx] = P_gamma.ravel()
        inp[L.dx:L.dP] = dx_dgamma.ravel()
        inp[L.dP:L.Z] = dP_dgamma.ravel()
        inp[L.Z:L.V] = change_Z
        inp[L.V:L.size] = change_V.ravel()
        e = L.size
        inp[e:e + NY] = y
        inp[e + NY:e + NY + NG] = u
        inp[e + NY + NG:] = (k, fast_end, 1.0 if first else 0.0)
        fn, why = _function()
        if fn is None:
            warn_fallback("dual EKF sample", why)
            return None
        out = np.empty(L.size + OUT_EXTRA)
        status = fn(ptrs[0], ptrs[1], ptrs[2], address(out))
        if status:
            if status == EXPM_LARGE_NORM:
                return None
            raise NumericalError(STATUS_MESSAGES[status])
        values = {"x": out[L.x:L.P], "P": out[L.P:L.gamma].reshape(n, n),
                  "gamma": out[L.gamma:L.Pg], "P_gamma": out[L.Pg:L.dx].reshape(NG, NG),
                  "dx_dgamma": out[L.dx:L.dP].reshape(n, NG),
                  "dP_dgamma": out[L.dP:L.Z].reshape(NG, n, n),
                  "innovation_norm": float(out[e + 3])}
        if logdet:
            values["innovation_logdet"] = float(out[e + 4])
        if self.change:
            values.update(change_Z=out[L.Z:L.V], change_V=out[L.V:L.size].reshape(NG, NG),
                          change_stat=float(out[e]), fast_end=int(out[e + 1]),
                          adapting=bool(out[e + 2]))
        return values


def dual_ekf_kernel(params: VehicleParams, settings, n: int, Qc: np.ndarray, hold: int
                    ) -> tuple[DualEKFKernel | None, str]:
    """A :class:`DualEKFKernel`, or None and why it is not available (a configuration
    without a compiled path, or no compiled library)."""
    ok, why = covers(settings)
    if not ok:
        return None, why
    fn, why = _function()
    if fn is None:
        return None, why
    return DualEKFKernel(params, settings, n, Qc, hold), why
