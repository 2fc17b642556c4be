"""Validated, frozen settings of the observers (SPEC §3, §7; docs/observers.md).

One dataclass per observer; every field is checked on construction (also by
``dataclasses.replace``) and normalised (matrices become read-only float arrays).
``from_dict`` reads a TOML-like table with strict keys: an unknown key raises ConfigError
naming it and listing the allowed ones. A table may start from a named preset
(``preset = "thesis"``) and override single fields; ``from_toml`` reads a file (a path,
or the name of a file in ``models/observers/``).

Covariances (``P0``, ``R``, ``Q``, ``Pw0``, ``Re``) may be given as a scalar (times the
identity), a list (the diagonal) or a full symmetric matrix. Units follow the state
``[x, y, psi, u, v, r]`` = [m, m, rad, m/s, m/s, rad/s]: ``R``/``Re`` in unit², ``Q`` is a
continuous-time intensity in unit²/s (discretised as in Algorithm 1,
``Q_d = (phi Q phi^T + Q) Ts/2``).

Defaults:

- KF / EKF: the Chapter 3 settings of SPEC §3 (``P0 = I6``, ``R = Rn``,
  ``Q = diag([5e-5]*3 + [1e-5]*3)^2``), ``Ts = 0.2 s``, ``x0 = [0, 0, pi/15, 0, 0, 0]``;
  the KF linearises at ``(x0, u0)``, ``u0 = [4, 4, 0]``.
- Dual EKF: settings that meet the accuracy targets of docs/observers.md (Chapter 4
  state-filter tuning, ``lambda_w = 0.97`` with directional forgetting and a covariance
  cap). The preset ``"thesis"`` is the literal Chapter 4 / appendix A.2 tuning
  (``Px0 = I6, Pw0 = I3, Re = Rn, Q = diag([5e-2]*3 + [1e-2]*3)^2,
  lambda_w = lambda_x = 0.999``, uniform forgetting, no cap); ``"drift_aware"`` is the
  default with the drift-force augmentation switched on.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, Mapping

from ..clib import KERNELS
from ..config import as_array, as_bool, as_choice, as_float, as_int, as_symmetric_matrix, load_toml
from ..model.disturbances import MEAS_STD_THESIS
from ..errors import ConfigError
from ..settings import SettingsMixin
from ..paths import MODELS_DIR
from .aiding import AidingSettings
from .fdi import FDISettings
from .sensor_fdi import SensorFDISettings

__all__ = ["KFSettings", "EKFSettings", "DualEKFSettings", "FDISettings",
           "X0_THESIS", "U0_THESIS", "RN_THESIS", "Q_CH3", "Q_CH4", "OBSERVER_SETTINGS_DIR",
           "DERIVATIVES", "SENSITIVITIES", "FORGETTING", "WEIGHT_NOISE",
           "CHANGE_DIRECTIONS"]

#: SPEC §7 initial state and input.
X0_THESIS = (0.0, 0.0, math.pi / 15, 0.0, 0.0, 0.0)
U0_THESIS = (4.0, 4.0, 0.0)
#: SPEC §1 measurement noise covariance Rn = diag([5e-2]*3 + [1e-2]*3)^2.
RN_THESIS = tuple(s * s for s in MEAS_STD_THESIS)
#: Chapter 3 process-noise intensity (appendix A.1 line 17).
Q_CH3 = tuple(s * s for s in (5e-5, 5e-5, 5e-5, 1e-5, 1e-5, 1e-5))
#: Chapter 4 process-noise intensity (appendix A.2 line 17).
Q_CH4 = tuple(s * s for s in (5e-2, 5e-2, 5e-2, 1e-2, 1e-2, 1e-2))
#: Folder of observer settings files (``models/observers/*.toml``).
OBSERVER_SETTINGS_DIR = MODELS_DIR / "observers"

DERIVATIVES = ("recurrent", "static")
SENSITIVITIES = ("zoh", "exact")
FORGETTING = ("uniform", "directional", "change_triggered")
WEIGHT_NOISE = ("Re", "full")
#: the changes of gamma the change test looks for: any ("two_sided", T = Z' V^+ Z) or a
#: loss of effectiveness only ("loss", sensor_fdi.loss_statistic)
CHANGE_DIRECTIONS = ("two_sided", "loss")
Q_MODES = ("continuous", "discrete")
METHODS = ("rk4", "euler")


_cov = as_symmetric_matrix
_bool = as_bool


class _SettingsMixin(SettingsMixin):
    """The shared settings behaviour (auvftc.settings), plus ``from_toml``."""

    section: ClassVar[str] = "observer"
    _presets: ClassVar[dict[str, dict[str, Any]]] = {"default": {}}

    def _check_common(self) -> None:
        s, w = object.__setattr__, self.section
        s(self, "Ts", as_float(self.Ts, f"{w}.Ts", lo=0.0, lo_open=True))
        s(self, "x0", as_array(self.x0, f"{w}.x0", (6,)))
        s(self, "P0", _cov(self.P0, 6, f"{w}.P0", definite=True))
        s(self, "R", _cov(self.R, 6, f"{w}.R", definite=True))
        s(self, "Q", _cov(self.Q, 6, f"{w}.Q", definite=False))
        s(self, "substeps", as_int(self.substeps, f"{w}.substeps", lo=1, hi=1000))
        s(self, "method", as_choice(self.method, f"{w}.method", METHODS))
        s(self, "wrap_heading", _bool(self.wrap_heading, f"{w}.wrap_heading"))
        # nested tables, off by default: SPEC §12 and docs/spec.md §12 "Fusion of the suite"
        self._nested("sensor_fdi", SensorFDISettings, "sensor-FDI settings")
        self._nested("aiding", AidingSettings, "aiding-sensor settings")

    def _nested(self, name: str, cls, what: str) -> None:
        """Field ``name`` as a ``cls`` (a table is read with cls.from_dict); a
        ConfigError naming the field and cls's keys for anything else."""
        value, w = getattr(self, name), self.section
        if isinstance(value, Mapping):
            value = cls.from_dict(value, where=f"{w}.{name}")
        elif not isinstance(value, cls):
            raise ConfigError(f"'{w}.{name}' must be a table of {what} "
                              f"(keys: {', '.join(cls.field_names())}), got {value!r}")
        object.__setattr__(self, name, value)

    @classmethod
    def from_toml(cls, path: str | Path, table: str | None = None):
        """From a TOML file (a path, or a name in ``models/observers/``); ``table``
        selects a sub-table (default: the whole file)."""
        p = Path(path)
        if p.suffix != ".toml" and not p.exists():
            p = OBSERVER_SETTINGS_DIR / f"{path}.toml"
        data = load_toml(p)
        if table is not None:
            if table not in data:
                raise ConfigError(f"'{p}': no table [{table}]")
            data = data[table]
        return cls.from_dict(data, where=str(p) if table is None else f"{p} [{table}]")


@dataclass(frozen=True, eq=False)
class EKFSettings(_SettingsMixin):
    """EKF settings (SPEC §3 Algorithm 1; defaults = Chapter 3).

    Ts [s] sample time; x0 (6,) initial estimate (the prior at t_0); P0 its covariance;
    R measurement-noise covariance (R_c); Q continuous process-noise intensity (Q_c);
    substeps, method: the discrete model F (dynamics.F: RK4 steps per sample, or
    "euler"); wrap_heading: wrap the heading innovation to (-pi, pi]; sensor_fdi: the
    sensor fault tests (SensorFDISettings or a table; SPEC §12; off by default);
    aiding: the fusion of the aiding sensors (AidingSettings or a table;
    observers.aiding; off by default).
    """

    Ts: float = 0.2
    x0: Any = X0_THESIS
    P0: Any = 1.0
    R: Any = RN_THESIS
    Q: Any = Q_CH3
    substeps: int = 1
    method: str = "rk4"
    wrap_heading: bool = True
    sensor_fdi: Any = field(default_factory=SensorFDISettings)
    aiding: Any = field(default_factory=AidingSettings)

    section: ClassVar[str] = "ekf"

    def __post_init__(self) -> None:
        self._check_common()


@dataclass(frozen=True, eq=False)
class KFSettings(EKFSettings):
    """Linear KF settings (SPEC §3, appendix A lines 62–86, 115–121).

    As EKFSettings, plus u0 (3,) the input of the one linearisation point (x0, u0) and
    q_mode: "continuous" (Q is an intensity, Q_d = (Ad Q Ad^T + Q) Ts/2 as in the EKF)
    or "discrete" (Q is used as the discrete covariance, as the appendix code's
    ``P = Ad P Ad' + Qkf``).
    """

    u0: Any = U0_THESIS
    q_mode: str = "continuous"

    section: ClassVar[str] = "kf"

    def __post_init__(self) -> None:
        self._check_common()
        s, w = object.__setattr__, self.section
        s(self, "u0", as_array(self.u0, f"{w}.u0", (3,)))
        s(self, "q_mode", as_choice(self.q_mode, f"{w}.q_mode", Q_MODES))
        if self.sensor_fdi.enabled:
            raise ConfigError(f"'{w}.sensor_fdi.enabled': the KF has no sensor FDI (use "
                              "the EKF or the dual EKF)")
        if self.aiding.enabled:
            raise ConfigError(f"'{w}.aiding.enabled': the KF does not fuse the aiding "
                              "sensors (use the EKF or the dual EKF)")


_DUAL_THESIS: dict[str, Any] = {
    "P0": 1.0, "Pw0": 1.0, "R": RN_THESIS, "Re": RN_THESIS, "Q": Q_CH4,
    "lambda_w": 0.999, "lambda_x": 0.999, "forgetting": "uniform", "pw_max": 1e6,
    "weight_noise": "Re", "derivative": "recurrent", "drift_aware": False,
}


@dataclass(frozen=True, eq=False)
class DualEKFSettings(_SettingsMixin):
    """Dual EKF settings (SPEC §3 Algorithm 2, eq. 4.5–4.7, 4.11).

    State filter: Ts, x0, P0 (Px0), R (R^n), Q (intensity, as the EKF), lambda_x
    (forgetting of the state covariance, P- /= lambda_x), substeps, method,
    wrap_heading.

    Weight (effectiveness) filter, the thesis's "weight" w being gamma here: gamma0 (3,)
    initial gamma, Pw0 its covariance P_gamma, Re the weight filter's innovation noise
    covariance, weight_noise "Re" (innovation covariance C_gamma P_gamma C_gamma^T + Re,
    the thesis) or "full" (+ C P- C^T, the state part; C the measurement matrix);
    lambda_w the forgetting factor; forgetting "uniform" (P_gamma- = P_gamma / lambda_w,
    the thesis), "directional" (forget only in the directions the current step
    excites, see docs/observers.md) or "change_triggered" (directional forgetting with
    lambda_slow, switched to lambda_fast for change_hold_s [s] when a windowed score test
    on the gamma-filter innovations detects a change; lambda_w is then unused);
    excitation_ref: the per-step information ratio at which a direction counts as half
    excited (directional and change-triggered forgetting); change-triggered forgetting:
    lambda_slow, lambda_fast the forgetting factors outside / inside a fast phase,
    change_rho the exponential window of the score test (effective length
    1/(1 - change_rho) samples), change_threshold the test's threshold on
    T = Z' V^+ Z (16.27: the 0.999 quantile of chi2(3)), change_direction "two_sided"
    (that T: any change of gamma) or "loss" (the one-sided statistic
    T_loss = max_{delta <= 0} (2 delta' Z - delta' V delta) of a loss of effectiveness,
    sensor_fdi.loss_statistic, detected when above change_loss_threshold; the published
    change_stat is then T_loss; docs/observers.md), change_loss_threshold its threshold
    (19.60: the chi-bar-square(3) quantile of tail probability 5e-5 with the orthant
    weights of V = I, sensor_fdi.chi_bar_square_threshold(5e-5) = 19.602; unused with
    "two_sided"), change_hold_s [s] the length
    of a fast phase (also the initial one, from t_0; the test is suspended in it),
    change_reset_sd: at a detection change_reset_sd^2 I is added to P_gamma; pw_max,
    pw_min: eigenvalue cap and floor of P_gamma (the no-excitation remedy); gamma_min,
    gamma_max: range gamma_hat is kept in; derivative "recurrent" (eq. 4.6–4.7, 4.11) or
    "static" (dKx/dgamma dropped); sensitivity "zoh" (dx-/dgamma recursion with
    phi = expm(Ts A) and dF/dgamma = zoh(A, df/dgamma, Ts)[1]) or "exact" (the exact
    Jacobians of the RK4 step F).

    Drift-aware variant: drift_aware (augment the state with the NED drift force
    [d_cx, d_cy], random walk), drift_q its intensity [N^2/s], drift0 (2,) initial
    value [N], drift_P0 its initial variance [N^2]. drift_select (drift_aware and
    change_triggered forgetting only, no sensor FDI): run beside it the same filter
    without the drift states and output the one the data favour (a windowed
    log-likelihood ratio of their innovations, held during the drift-aware filter's fast
    phases; drift_select_rho its exponential window, drift_select_threshold [nats] the
    hysteresis, drift_select_min_s [s] the time without a fast phase before the
    selection may change; docs/observers.md "Drift hypothesis").

    fdi: fault detection settings (FDISettings or a table); sensor_fdi: the sensor
    fault tests (SensorFDISettings or a table; SPEC §12; off by default); aiding: the
    fusion of the aiding sensors (AidingSettings or a table; observers.aiding; off by
    default).

    kernel: "fast" (default: each sample in the compiled C core, falling back to
    "reference" with a warning when no C compiler is available) or "reference" (the
    numpy code, kept as the oracle); both give the same estimates to 1e-9
    (docs/observers.md). Settings the core refuses run the reference path whatever
    ``kernel`` says: a sensor_fdi window of more than 256 samples, an aiding rate-test
    window (``aiding.heading2_window_s``) of more than 512.
    """

    Ts: float = 0.2
    x0: Any = X0_THESIS
    P0: Any = 1.0
    R: Any = RN_THESIS
    Q: Any = Q_CH4
    lambda_x: float = 1.0
    substeps: int = 1
    method: str = "rk4"
    wrap_heading: bool = True
    gamma0: Any = (1.0, 1.0, 1.0)
    Pw0: Any = 1.0
    Re: Any = RN_THESIS
    weight_noise: str = "full"
    lambda_w: float = 0.97
    forgetting: str = "directional"
    excitation_ref: float = 1e-3
    lambda_slow: float = 1.0
    lambda_fast: float = 0.97
    change_rho: float = 0.96
    change_threshold: float = 16.27
    change_direction: str = "two_sided"
    # sensor_fdi.chi_bar_square_threshold(5e-5) = 19.602 (V = I weights binomial(3, k)/8;
    # the tail 5e-5 is half of chi2(3)'s at 21.11; docs/sensor_faults.md §3 measured it)
    change_loss_threshold: float = 19.60
    change_hold_s: float = 20.0
    change_reset_sd: float = 0.1
    pw_max: float = 1.0
    pw_min: float = 1e-12
    gamma_min: float = 0.01
    gamma_max: float = 1.2
    derivative: str = "recurrent"
    sensitivity: str = "zoh"
    drift_aware: bool = False
    drift_q: float = 1.0
    drift0: Any = (0.0, 0.0)
    drift_P0: float = 10.0
    drift_select: bool = False
    drift_select_rho: float = 0.995
    drift_select_threshold: float = 5.0
    drift_select_min_s: float = 10.0
    fdi: Any = field(default_factory=FDISettings)
    sensor_fdi: Any = field(default_factory=SensorFDISettings)
    kernel: str = "fast"
    aiding: Any = field(default_factory=AidingSettings)

    section: ClassVar[str] = "dual_ekf"
    _presets: ClassVar[dict[str, dict[str, Any]]] = {
        "default": {},
        "thesis": _DUAL_THESIS,
        "drift_aware": {"drift_aware": True},
        "static": {"derivative": "static"},
    }

    def __post_init__(self) -> None:
        self._check_common()
        s, w = object.__setattr__, self.section
        s(self, "lambda_x", as_float(self.lambda_x, f"{w}.lambda_x", lo=0.0, hi=1.0,
                                     lo_open=True))
        s(self, "Pw0", _cov(self.Pw0, 3, f"{w}.Pw0", definite=True))
        s(self, "Re", _cov(self.Re, 6, f"{w}.Re", definite=True))
        s(self, "weight_noise", as_choice(self.weight_noise, f"{w}.weight_noise",
                                          WEIGHT_NOISE))
        s(self, "lambda_w", as_float(self.lambda_w, f"{w}.lambda_w", lo=0.0, hi=1.0,
                                     lo_open=True))
        s(self, "forgetting", as_choice(self.forgetting, f"{w}.forgetting", FORGETTING))
        s(self, "excitation_ref", as_float(self.excitation_ref, f"{w}.excitation_ref",
                                           lo=0.0, lo_open=True))
        s(self, "lambda_slow", as_float(self.lambda_slow, f"{w}.lambda_slow", lo=0.0, hi=1.0,
                                        lo_open=True))
        s(self, "lambda_fast", as_float(self.lambda_fast, f"{w}.lambda_fast", lo=0.0, hi=1.0,
                                        lo_open=True))
        s(self, "change_rho", as_float(self.change_rho, f"{w}.change_rho", lo=0.0, hi=1.0,
                                       lo_open=True, hi_open=True))
        s(self, "change_threshold", as_float(self.change_threshold, f"{w}.change_threshold",
                                             lo=0.0, lo_open=True))
        s(self, "change_direction", as_choice(self.change_direction, f"{w}.change_direction",
                                              CHANGE_DIRECTIONS))
        s(self, "change_loss_threshold", as_float(self.change_loss_threshold,
                                                  f"{w}.change_loss_threshold", lo=0.0,
                                                  lo_open=True))
        s(self, "change_hold_s", as_float(self.change_hold_s, f"{w}.change_hold_s", lo=0.0))
        s(self, "change_reset_sd", as_float(self.change_reset_sd, f"{w}.change_reset_sd",
                                            lo=0.0))
        s(self, "pw_min", as_float(self.pw_min, f"{w}.pw_min", lo=0.0, lo_open=True))
        s(self, "pw_max", as_float(self.pw_max, f"{w}.pw_max", lo=self.pw_min))
        s(self, "gamma_min", as_float(self.gamma_min, f"{w}.gamma_min"))
        s(self, "gamma_max", as_float(self.gamma_max, f"{w}.gamma_max",
                                      lo=self.gamma_min, lo_open=True))
        s(self, "gamma0", as_array(self.gamma0, f"{w}.gamma0", (3,)))
        if ((self.gamma0 < self.gamma_min) | (self.gamma0 > self.gamma_max)).any():
            raise ConfigError(f"'{w}.gamma0' {self.gamma0.tolist()} outside "
                              f"['gamma_min', 'gamma_max'] = [{self.gamma_min}, "
                              f"{self.gamma_max}]")
        s(self, "derivative", as_choice(self.derivative, f"{w}.derivative", DERIVATIVES))
        s(self, "sensitivity", as_choice(self.sensitivity, f"{w}.sensitivity", SENSITIVITIES))
        s(self, "drift_aware", _bool(self.drift_aware, f"{w}.drift_aware"))
        s(self, "drift_q", as_float(self.drift_q, f"{w}.drift_q", lo=0.0))
        s(self, "drift0", as_array(self.drift0, f"{w}.drift0", (2,)))
        s(self, "drift_P0", as_float(self.drift_P0, f"{w}.drift_P0", lo=0.0, lo_open=True))
        s(self, "drift_select", _bool(self.drift_select, f"{w}.drift_select"))
        s(self, "drift_select_rho", as_float(self.drift_select_rho, f"{w}.drift_select_rho",
                                             lo=0.0, hi=1.0, lo_open=True, hi_open=True))
        s(self, "drift_select_threshold", as_float(self.drift_select_threshold,
                                                   f"{w}.drift_select_threshold", lo=0.0))
        s(self, "drift_select_min_s", as_float(self.drift_select_min_s,
                                               f"{w}.drift_select_min_s", lo=0.0))
        if self.drift_select and not self.drift_aware:
            raise ConfigError(f"'{w}.drift_select' = true needs '{w}.drift_aware' = true "
                              f"(it weighs the drift-aware filter against one without drift)")
        if self.drift_select and self.forgetting != "change_triggered":
            raise ConfigError(f"'{w}.drift_select' = true needs '{w}.forgetting' = "
                              f"'change_triggered' (its fast phases hold the likelihood "
                              f"ratio over an actuator fault), got {self.forgetting!r}")
        if self.drift_select and self.sensor_fdi.enabled:
            raise ConfigError(f"'{w}.drift_select' = true needs '{w}.sensor_fdi.enabled' = "
                              f"false (each filter would keep its own sensor exclusions)")
        s(self, "kernel", as_choice(self.kernel, f"{w}.kernel", KERNELS))
        fdi = self.fdi
        if isinstance(fdi, Mapping):
            fdi = FDISettings.from_dict(fdi, where=f"{w}.fdi")
        elif not isinstance(fdi, FDISettings):
            raise ConfigError(f"'{w}.fdi' must be a table of fault-detection settings "
                              f"(keys: {', '.join(FDISettings.field_names())}), got {fdi!r}")
        s(self, "fdi", fdi)
