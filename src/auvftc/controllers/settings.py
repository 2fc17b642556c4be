"""Validated, frozen settings of the controllers (SPEC §4, §6, §7).

One dataclass per controller; every field is checked on construction (also by
``dataclasses.replace``), and ``from_dict`` reads a TOML table with strict keys: an
unknown key raises ConfigError naming it and listing the allowed ones. A table may start
from a named preset (``preset = "E3.1"``) and override single fields.

Defaults are the Chapter 4 (E4.x) tuning: ``Ts = 0.2 s, N = 20, Nu = 5, Q = 5e4 I6,
R = I3, u(0) = [4, 4, 0]`` and the Chapter 4 cosine reference. Presets:

- ``"E3.1"``: ``N = 9, Nu = 1, Q = 1e4 I6``, setpoint ``[2.4, 2, pi/4]``;
- ``"E4"``:   ``N = 20, Nu = 5, Q = 5e4 I6``, cosine ``[0.5 cos(t/(3 pi)) + 1.5, 2.5, pi/3]``.

Weights ``Q`` (6x6, output order ``x, y, psi, u, v, r``) and ``R`` (3x3, input order
``X, Y, N``) may be given as a scalar (times the identity), a diagonal (list) or a full
symmetric matrix; ``Q`` must be positive semidefinite, ``R`` positive definite. Input
limits come from the vehicle (:class:`~auvftc.model.vehicle.VehicleParams`).
"""

from __future__ import annotations

import math
import types
from dataclasses import dataclass, field
from typing import Any, ClassVar, Mapping

import numpy as np

from ..clib import KERNELS  # how MPC-NPL builds and solves its QP (docs/performance.md)
from ..config import as_array, as_bool, as_choice, as_float, as_int, as_symmetric_matrix
from ..errors import ConfigError
from ..settings import SettingsMixin
from .excitation import ExcitationSettings, excitation_from
from .reference import CH4_COSINE, E31_SETPOINT, reference_from_dict

__all__ = ["MPCSettings", "NMPCSettings", "LMPCSettings", "PRESETS", "QP_BACKENDS",
           "NMPC_JACOBIANS", "NMPC_SOLVERS", "NMPC_QP_SOLVERS", "LINEARISATIONS", "KERNELS"]

QP_BACKENDS = ("rnn", "osqp", "daqp")
NMPC_JACOBIANS = ("sensitivity", "fd")
#: the NMPC's optimiser: Levenberg–Marquardt (the reference) or Gauss–Newton SQP
NMPC_SOLVERS = ("lm", "sqp")
#: the QP solver of the NMPC's SQP iterations
NMPC_QP_SOLVERS = ("daqp", "rnn")
#: where MPC-NPL linearises: at the current point (the thesis's MPC-NPL), along the
#: predicted trajectory of the previous plan (MPC-NPLT) or repeatedly along the
#: trajectory of the latest plan within the sample (MPC-NPLPT); docs/controllers.md
LINEARISATIONS = ("point", "trajectory", "trajectory_repeated")
_X0_THESIS = (0.0, 0.0, math.pi / 15, 0.0, 0.0, 0.0)

#: Named presets (SPEC §7); every settings class accepts them.
PRESETS: dict[str, dict[str, Any]] = {
    "E3.1": {"N": 9, "Nu": 1, "Q": 1e4, "reference": E31_SETPOINT},
    "E4": {"N": 20, "Nu": 5, "Q": 5e4, "reference": CH4_COSINE},
}


_weight = as_symmetric_matrix
_bool = as_bool


def _scalar_table(value: Any, key: str) -> types.MappingProxyType:
    if not isinstance(value, Mapping):
        raise ConfigError(f"'{key}' must be a table of solver settings, got {value!r}")
    out = {}
    for k, v in value.items():
        if not isinstance(k, str):
            raise ConfigError(f"'{key}': setting names must be strings, got {k!r}")
        if not isinstance(v, (bool, int, float, str)):
            raise ConfigError(f"'{key}.{k}' must be a number, boolean or string, got {v!r}")
        out[k] = v
    return types.MappingProxyType(out)


@dataclass(frozen=True, eq=False)
class _Common(SettingsMixin):
    """Fields shared by all controllers."""

    Ts: float = 0.2
    N: int = 20
    Nu: int = 5
    Q: Any = 5e4
    R: Any = 1.0
    u0: Any = (4.0, 4.0, 0.0)
    reference: Any = CH4_COSINE
    wrap_heading: bool = True
    model_substeps: int = 1

    section: ClassVar[str] = "settings"
    _presets: ClassVar[dict[str, dict[str, Any]]] = PRESETS

    def __post_init__(self) -> None:
        s = object.__setattr__
        w = self.section
        s(self, "Ts", as_float(self.Ts, f"{w}.Ts", lo=0.0, lo_open=True))
        s(self, "N", as_int(self.N, f"{w}.N", lo=1, hi=10_000))
        s(self, "Nu", as_int(self.Nu, f"{w}.Nu", lo=1, hi=self.N))
        s(self, "Q", _weight(self.Q, 6, f"{w}.Q", definite=False))
        s(self, "R", _weight(self.R, 3, f"{w}.R", definite=True))
        s(self, "u0", as_array(self.u0, f"{w}.u0", (3,)))
        s(self, "reference", reference_from_dict(self.reference, f"{w}.reference"))
        s(self, "wrap_heading", _bool(self.wrap_heading, f"{w}.wrap_heading"))
        s(self, "model_substeps", as_int(self.model_substeps, f"{w}.model_substeps",
                                         lo=1, hi=1000))


@dataclass(frozen=True, eq=False)
class MPCSettings(_Common):
    """MPC-NPL (MPC-RNN) settings (SPEC §4).

    Attributes (besides the common Ts [s], N, Nu, Q, R, u0 [N, N, N·m], reference,
    wrap_heading, model_substeps):
        du_min, du_max: (3,) per-sample input-increment limits [N, N, N·m] (±inf = none;
            du_min <= 0 <= du_max so that holding the input is always admissible).
        output_constraints: impose |r| <= r_max and |psi| <= psi_max of the vehicle on the
            predicted outputs (default off: the thesis code had y bounds ±inf).
        dmc_offset: add the DMC disturbance estimate d(k) = y(k) - y(k|k-1) (eq. 2.38-2.39)
            to the free response.
        drift_feedforward: predict with the observer's NED drift-force estimate d_hat held
            over the horizon (beyond the thesis; with the drift-aware dual EKF).
        qp_backend: "rnn" (the one-layer recurrent network of SPEC §5), "osqp" or "daqp"
            (dual active-set, the dense yardstick).
        kernel: "fast" (default: the QP data and the network in compiled code, falling
            back to "reference" with a warning when no C compiler is available) or
            "reference" (the numpy code, kept as the oracle); both give the same QP to
            1e-9 (docs/controllers.md).
        qp_settings: solver settings passed through to the QP layer.
        accept_unconverged: apply an unconverged (max_iter) QP solution (saturated)
            instead of falling back to the last input. Default False.
        excitation: information-gated excitation of the reference (ExcitationSettings
            or a table; off by default; docs/controllers.md).
        linearisation: "point" (default, the thesis's MPC-NPL: the model linearised at
            (x_hat(k), u(k-1))), "trajectory" (MPC-NPLT: linearised along the predicted
            trajectory of the previous plan, shifted) or "trajectory_repeated"
            (MPC-NPLPT: re-linearised along each new plan within the sample).
        max_linearisations: the cap on linearisations per sample of
            "trajectory_repeated" (1 is "trajectory").
        linearisation_tol: "trajectory_repeated" stops when no input of the plan moved
            by more than this fraction of its range (u_max - u_min) between two
            linearisations [-].
    """

    du_min: Any = (-math.inf, -math.inf, -math.inf)
    du_max: Any = (math.inf, math.inf, math.inf)
    output_constraints: bool = False
    dmc_offset: bool = False
    drift_feedforward: bool = False
    qp_backend: str = "rnn"
    qp_settings: Any = field(default_factory=dict)
    accept_unconverged: bool = False
    excitation: Any = field(default_factory=ExcitationSettings)
    kernel: str = "fast"
    linearisation: str = "point"
    max_linearisations: int = 5
    linearisation_tol: float = 1e-6

    section: ClassVar[str] = "mpc"

    def __post_init__(self) -> None:
        super().__post_init__()
        s = object.__setattr__
        w = self.section
        du_min = as_array(self.du_min, f"{w}.du_min", (3,), allow_inf=True)
        du_max = as_array(self.du_max, f"{w}.du_max", (3,), allow_inf=True)
        if (du_min > 0).any() or np.isposinf(du_min).any():
            raise ConfigError(f"'{w}.du_min' must be <= 0 (or -inf), got {du_min.tolist()}")
        if (du_max < 0).any() or np.isneginf(du_max).any():
            raise ConfigError(f"'{w}.du_max' must be >= 0 (or inf), got {du_max.tolist()}")
        s(self, "du_min", du_min)
        s(self, "du_max", du_max)
        s(self, "output_constraints", _bool(self.output_constraints, f"{w}.output_constraints"))
        s(self, "dmc_offset", _bool(self.dmc_offset, f"{w}.dmc_offset"))
        s(self, "drift_feedforward", _bool(self.drift_feedforward, f"{w}.drift_feedforward"))
        s(self, "qp_backend", as_choice(self.qp_backend, f"{w}.qp_backend", QP_BACKENDS))
        s(self, "kernel", as_choice(self.kernel, f"{w}.kernel", KERNELS))
        s(self, "qp_settings", _scalar_table(self.qp_settings, f"{w}.qp_settings"))
        s(self, "accept_unconverged", _bool(self.accept_unconverged, f"{w}.accept_unconverged"))
        s(self, "excitation", excitation_from(self.excitation, f"{w}.excitation", self.Ts))
        s(self, "linearisation", as_choice(self.linearisation, f"{w}.linearisation",
                                           LINEARISATIONS))
        s(self, "max_linearisations", as_int(self.max_linearisations,
                                             f"{w}.max_linearisations", lo=1, hi=100))
        s(self, "linearisation_tol", as_float(self.linearisation_tol,
                                              f"{w}.linearisation_tol", lo=0.0))


@dataclass(frozen=True, eq=False)
class NMPCSettings(_Common):
    """NMPC / FT-NMPC settings (SPEC §6): Levenberg–Marquardt or Gauss–Newton SQP on
    eq. 3.2.

    Attributes (besides the common fields):
        max_iter: LM iteration cap per sample (the SQP's cap on its steps).
        gtol: scaled projected-gradient tolerance (max_j |J_j' r| / (|J_j| |r|)).
        xtol: relative step tolerance |s| <= xtol (|U| + xtol).
        ftol: relative cost-reduction tolerance (actual and predicted).
        mu0: initial damping mu = mu0 * max diag(J'J) (Marquardt's tau).
        jacobian: "sensitivity" (exact derivative of the RK4 model by forward tangent
            propagation) or "fd" (forward differences, for checking).
        accept_unconverged: apply the last LM (or SQP) iterate when max_iter is hit (it is
            feasible and cheaper than the warm start). Default True; False falls back.
        excitation: information-gated excitation of the reference (as MPCSettings).
        solver: "lm" (default: the projected Levenberg–Marquardt, the reference) or
            "sqp" (Gauss–Newton SQP: per step the box-constrained QP
            ``min p'(J'J)p + 2 (J'r)'p, lo - U <= p <= hi - U`` and an Armijo line search;
            docs/controllers.md). The LM-only settings (gtol, xtol, ftol, mu0) do not
            affect the SQP.
        qp_solver: the QP solver of the SQP iterations, "daqp" (default: DAQP, dual
            active set) or "rnn" (the compiled projection network of SPEC §5).
        kkt_tol: the SQP's stop: "solved" when the scale-free KKT residual
            ``max_j |J_j| |U_j - clip(U_j - J_j'r / |J_j|^2, lo_j, hi_j)| / |r|`` is at
            most this (default 1e-6; for a variable off its bounds it is LM's gtol
            measure).
        rti: real-time iteration (SQP only): exactly one SQP step per sample from the
            shifted previous plan, no KKT test. Default False.
    """

    max_iter: int = 50
    gtol: float = 1e-6
    xtol: float = 1e-9
    ftol: float = 1e-10
    mu0: float = 1e-3
    jacobian: str = "sensitivity"
    accept_unconverged: bool = True
    excitation: Any = field(default_factory=ExcitationSettings)
    solver: str = "lm"
    qp_solver: str = "daqp"
    kkt_tol: float = 1e-6
    rti: bool = False

    section: ClassVar[str] = "nmpc"

    def __post_init__(self) -> None:
        super().__post_init__()
        s = object.__setattr__
        w = self.section
        s(self, "max_iter", as_int(self.max_iter, f"{w}.max_iter", lo=1, hi=100_000))
        for key in ("gtol", "xtol", "ftol"):
            s(self, key, as_float(getattr(self, key), f"{w}.{key}", lo=0.0, hi=1.0))
        s(self, "mu0", as_float(self.mu0, f"{w}.mu0", lo=0.0, lo_open=True))
        s(self, "jacobian", as_choice(self.jacobian, f"{w}.jacobian", NMPC_JACOBIANS))
        s(self, "accept_unconverged", _bool(self.accept_unconverged, f"{w}.accept_unconverged"))
        s(self, "excitation", excitation_from(self.excitation, f"{w}.excitation", self.Ts))
        s(self, "solver", as_choice(self.solver, f"{w}.solver", NMPC_SOLVERS))
        s(self, "qp_solver", as_choice(self.qp_solver, f"{w}.qp_solver", NMPC_QP_SOLVERS))
        s(self, "kkt_tol", as_float(self.kkt_tol, f"{w}.kkt_tol", lo=0.0, lo_open=True))
        s(self, "rti", _bool(self.rti, f"{w}.rti"))


@dataclass(frozen=True, eq=False)
class LMPCSettings(_Common):
    """Linear MPC settings (SPEC §6, appendix A lines 62-86, 134-139).

    Attributes (besides the common fields):
        x0: (6,) state of the one-time linearisation (with u0); default the thesis x(0)
            ``[0, 0, pi/15, 0, 0, 0]``.
    """

    x0: Any = _X0_THESIS

    section: ClassVar[str] = "lmpc"

    def __post_init__(self) -> None:
        super().__post_init__()
        object.__setattr__(self, "x0", as_array(self.x0, f"{self.section}.x0", (6,)))
