"""Information-gated excitation of the reference (docs/controllers.md).

A small multisine is added to the controller's output reference while the observer is
uncertain about the actuator effectiveness gamma, so that the closed loop carries the
information the dual EKF needs (the nominal references of the thesis hold the heading
and the sway position almost constant, which leaves gamma_2 and gamma_3 unobservable).

Signals, for a preview time tau [s] (added to the nominal reference, offsets only)::

    psi_d(tau) = a_psi sum_k sin(w_k tau + phi_k),    a_psi = psi_rms sqrt(2 / n_psi)
    x_d(tau)   = a_xy  sum_j sin(v_j tau + theta_j),  a_xy  = xy_rms  sqrt(2 / n_xy)
    y_d(tau)   = a_xy  sum_j cos(v_j tau + theta_j)

(each component has the rms value asked for; x and y are in quadrature, so the
horizontal dither is a sum of circles that excites every body direction whatever the
heading). The velocity references get the derivatives of the added signals, in the
body frame of the (dithered) reference heading psi_r = psi_ref + l_psi psi_d::

    r_d = l_psi psi_d',   [u_d, v_d] = l_xy J(psi_r)^T [x_d', y_d']
    (u_d = c x_d' + s y_d',  v_d = -s x_d' + c y_d',  c = cos psi_r, s = sin psi_r)

The levels ``l = (l_psi, l_xy)`` in [0, 1] are set once per sample k from the observer's
``Pw_diag`` (the diagonal of P_gamma) and its ``adapting`` flag, and held over the
preview::

    sigma = sqrt(max_i Pw_diag_i)                       (gating "max", both levels)
    sigma_psi = sqrt(Pw_diag_3), sigma_xy = sqrt(max(Pw_diag_1, Pw_diag_2))
                                                        (gating "per_channel")
    target = clip((sigma - sd_off) / (sd_on - sd_off), 0, 1),   1 while adapting
    target_xy *= clip(max(gamma_hat_1, gamma_hat_2), xy_scale_min, 1)
                 (xy_scale "gamma_hat" only; xy_scale_min while adapting)
    l(k) = l(k-1) + clip(target - l(k-1), -Ts / ramp_s, Ts / ramp_s),   l(-1) = 0

so the dither is exactly zero while sigma < sd_off (and after a reset), reaches its full
level within ``ramp_s`` once sigma >= sd_on, and never jumps the reference.

Why the x/y amplitude may follow gamma_hat: the dither's body force F is set by the
reference motion, the commanded one is F / gamma, and the information on gamma_i grows
with the square of the commanded force, so sigma_gamma_i ~ gamma_i / F_i. An amplitude
proportional to the estimated effectiveness gives a healthy channel the force it needs
and a weak one (whose commands cost 1 / gamma more) no more than it needs
(docs/controllers.md "Effectiveness-scaled dither").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, ClassVar, Mapping

import numpy as np

from ..config import as_bool, as_choice, as_float
from ..errors import ConfigError, InputError
from ..settings import SettingsMixin

__all__ = ["ExcitationSettings", "Excitation", "excitation_from", "schroeder_phases",
           "GATINGS", "XY_SCALES"]

GATINGS = ("max", "per_channel")
XY_SCALES = ("fixed", "gamma_hat")


def schroeder_phases(n: int) -> tuple[float, ...]:
    """Schroeder's low-crest-factor phases -pi k (k - 1) / n, k = 1..n, wrapped to
    [-pi, pi)."""
    out = []
    for k in range(1, n + 1):
        ph = -math.pi * k * (k - 1) / n
        out.append(ph - 2.0 * math.pi * math.floor((ph + math.pi) / (2.0 * math.pi)) + 0.0)
    return tuple(out)


def _list(value: Any, key: str, positive: bool) -> tuple[float, ...]:
    if isinstance(value, (str, bytes, Mapping)) or not hasattr(value, "__iter__"):
        raise ConfigError(f"'{key}' must be a list of numbers, got {value!r}")
    out = tuple(as_float(v, f"{key}[{i}]", lo=0.0 if positive else -math.inf,
                         lo_open=positive) for i, v in enumerate(value))
    return out


@dataclass(frozen=True, eq=False)
class ExcitationSettings(SettingsMixin):
    """The ``excitation`` table of the MPC-RNN and NMPC settings (off by default).

    enabled: add the gated multisine at all. psi_rms [rad] at psi_omegas [rad/s] with
    psi_phases [rad]; xy_rms [m] (each of x and y) at xy_omegas [rad/s] with xy_phases
    [rad] (empty phases: Schroeder's). sd_on, sd_off: the standard deviation of gamma_hat
    at which the dither is fully on / off (sd_off < sd_on); ramp_s [s]: time for a full
    level change (0: none); gating: "max" (sqrt of the largest Pw_diag entry gates
    both) or "per_channel" (Pw_diag_3 gates the heading, Pw_diag_1,2 the x/y dither);
    xy_scale: "fixed" (the x/y amplitude is xy_rms) or "gamma_hat" (xy_rms times
    clip(max(gamma_hat_1, gamma_hat_2), xy_scale_min, 1), through the same ramp, and
    xy_rms times xy_scale_min while adapting); xy_scale_min in [0, 1]: its floor.
    """

    enabled: bool = False
    psi_rms: float = 0.04
    psi_omegas: Any = (0.9, 1.7, 2.9)
    psi_phases: Any = ()
    xy_rms: float = 0.05
    xy_omegas: Any = (0.8, 1.5)
    xy_phases: Any = ()
    sd_on: float = 0.010
    sd_off: float = 0.006
    ramp_s: float = 2.0
    gating: str = "max"
    xy_scale: str = "fixed"
    xy_scale_min: float = 0.0

    section: ClassVar[str] = "excitation"

    def __post_init__(self) -> None:
        s, w = object.__setattr__, self.section
        s(self, "enabled", as_bool(self.enabled, f"{w}.enabled"))
        s(self, "gating", as_choice(self.gating, f"{w}.gating", GATINGS))
        s(self, "xy_scale", as_choice(self.xy_scale, f"{w}.xy_scale", XY_SCALES))
        s(self, "xy_scale_min", as_float(self.xy_scale_min, f"{w}.xy_scale_min",
                                         lo=0.0, hi=1.0))
        for axis in ("psi", "xy"):
            rms = as_float(getattr(self, f"{axis}_rms"), f"{w}.{axis}_rms", lo=0.0)
            omegas = _list(getattr(self, f"{axis}_omegas"), f"{w}.{axis}_omegas", True)
            if not omegas:
                raise ConfigError(f"'{w}.{axis}_omegas' must name at least one frequency")
            phases = _list(getattr(self, f"{axis}_phases"), f"{w}.{axis}_phases", False)
            if not phases:
                phases = schroeder_phases(len(omegas))
            if len(phases) != len(omegas):
                raise ConfigError(f"'{w}.{axis}_phases' must have one phase per frequency "
                                  f"of '{w}.{axis}_omegas' ({len(omegas)}), got "
                                  f"{len(phases)} (or be empty: Schroeder phases)")
            s(self, f"{axis}_rms", rms)
            s(self, f"{axis}_omegas", omegas)
            s(self, f"{axis}_phases", phases)
        s(self, "sd_off", as_float(self.sd_off, f"{w}.sd_off", lo=0.0))
        s(self, "sd_on", as_float(self.sd_on, f"{w}.sd_on", lo=0.0))
        if not self.sd_on > self.sd_off:
            raise ConfigError(f"'{w}.sd_on' = {self.sd_on} must be greater than "
                              f"'{w}.sd_off' = {self.sd_off}")
        s(self, "ramp_s", as_float(self.ramp_s, f"{w}.ramp_s", lo=0.0))


def excitation_from(value: Any, where: str, Ts: float) -> ExcitationSettings:
    """An ExcitationSettings from a settings object or a table; every frequency must be
    below the Nyquist frequency pi / Ts of the controller's sample time."""
    if isinstance(value, Mapping):
        value = ExcitationSettings.from_dict(value, where=where)
    elif not isinstance(value, ExcitationSettings):
        raise ConfigError(f"'{where}' must be a table of excitation settings (keys: "
                          f"{', '.join(ExcitationSettings.field_names())}), got {value!r}")
    for axis in ("psi", "xy"):
        for i, om in enumerate(getattr(value, f"{axis}_omegas")):
            if om * Ts >= math.pi:
                raise ConfigError(f"'{where}.{axis}_omegas[{i}]' = {om} rad/s must be below "
                                  f"the Nyquist frequency pi / Ts = {math.pi / Ts:g} rad/s")
    return value


class Excitation:
    """The gate (levels, state) and the signals of one controller (module docstring)."""

    def __init__(self, settings: ExcitationSettings, Ts: float) -> None:
        self.settings = settings
        self.Ts = float(Ts)
        s = settings
        self._max_step = math.inf if s.ramp_s == 0 else self.Ts / s.ramp_s
        # a step within rounding of the rate limit lands on the target (so that a full
        # ramp takes ceil(ramp_s / Ts) samples, not one more for 0.1 + ... + 0.1 < 1)
        self._snap = self._max_step * (1.0 + 1e-9)
        self._psi = (s.psi_rms * math.sqrt(2.0 / len(s.psi_omegas)),
                     np.array(s.psi_omegas), np.array(s.psi_phases))
        self._xy = (s.xy_rms * math.sqrt(2.0 / len(s.xy_omegas)),
                    np.array(s.xy_omegas), np.array(s.xy_phases))
        self.level = np.zeros(2)        # (heading, x/y)
        self.target = np.zeros(2)

    def reset(self) -> None:
        self.level = np.zeros(2)
        self.target = np.zeros(2)

    # -- gate ------------------------------------------------------------------------
    def targets(self, Pw_diag: np.ndarray, adapting: bool,
                gamma_hat: Any = None) -> np.ndarray:
        """(heading, x/y) target levels in [0, 1] for one sample; ``gamma_hat`` (3,) is
        used with ``xy_scale = "gamma_hat"`` only (None: no scaling)."""
        s = self.settings
        if adapting:
            target = np.ones(2)
        else:
            var = np.maximum(np.asarray(Pw_diag, dtype=float), 0.0)
            if s.gating == "max":
                v = np.full(2, float(np.max(var)))
            else:
                v = np.array([var[2], max(var[0], var[1])])
            ramp = np.clip((np.sqrt(v) - s.sd_off) / (s.sd_on - s.sd_off), 0.0, 1.0)
            # the ends compared as variances, so that Pw_diag = sd_on^2 is exactly full on
            target = np.where(v >= s.sd_on ** 2, 1.0,
                              np.where(v <= s.sd_off ** 2, 0.0, ramp))
        if s.xy_scale == "gamma_hat" and gamma_hat is not None:
            # while adapting gamma_hat is what the filter is re-learning (just after a
            # fault it is still the healthy value): the floor, not gamma_hat
            g = 0.0 if adapting else max(float(gamma_hat[0]), float(gamma_hat[1]))
            target[1] *= min(max(g, s.xy_scale_min), 1.0)
        return target

    def update(self, Pw_diag: np.ndarray, adapting: bool,
               gamma_hat: Any = None) -> np.ndarray:
        """Advance the levels by one sample (rate-limited towards the targets)."""
        target = self.targets(Pw_diag, adapting, gamma_hat)
        level = self.level.copy()
        for i in range(2):
            diff = target[i] - level[i]
            level[i] = target[i] if abs(diff) <= self._snap \
                else level[i] + math.copysign(self._max_step, diff)
        self.level, self.target = level, target
        return level

    # -- signals -----------------------------------------------------------------------
    def signals(self, times: Any) -> dict[str, np.ndarray]:
        """The unit-level signals and their time derivatives at ``times`` (n,):
        psi, dpsi, x, dx, y, dy (before the levels are applied)."""
        t = np.atleast_1d(np.asarray(times, dtype=float))
        a, w, ph = self._psi
        arg = np.outer(t, w) + ph
        psi, dpsi = a * np.sin(arg).sum(axis=1), a * (np.cos(arg) * w).sum(axis=1)
        a, w, ph = self._xy
        arg = np.outer(t, w) + ph
        x, dx = a * np.sin(arg).sum(axis=1), a * (np.cos(arg) * w).sum(axis=1)
        y, dy = a * np.cos(arg).sum(axis=1), -a * (np.sin(arg) * w).sum(axis=1)
        return {"psi": psi, "dpsi": dpsi, "x": x, "dx": dx, "y": y, "dy": dy}

    def add(self, r: np.ndarray, times: Any) -> np.ndarray:
        """In place: add the dither at the current levels to the reference rows
        ``r`` (n, 6) at ``times`` (n,); nothing is touched while both levels are 0."""
        lp, lx = float(self.level[0]), float(self.level[1])
        if lp == 0.0 and lx == 0.0:
            return r
        sig = self.signals(times)
        if lp != 0.0:
            r[:, 2] += lp * sig["psi"]
            r[:, 5] += lp * sig["dpsi"]
        if lx != 0.0:
            c, s = np.cos(r[:, 2]), np.sin(r[:, 2])
            dx, dy = lx * sig["dx"], lx * sig["dy"]
            r[:, 0] += lx * sig["x"]
            r[:, 1] += lx * sig["y"]
            r[:, 3] += c * dx + s * dy
            r[:, 4] += -s * dx + c * dy
        return r


def check_adapting(value: Any) -> bool:
    """The observer's ``adapting`` flag: None (False) or a boolean; InputError else."""
    if value is None:
        return False
    if isinstance(value, (bool, np.bool_)):
        return bool(value)
    if isinstance(value, (int, np.integer)) and int(value) in (0, 1):
        return bool(value)
    raise InputError(f"'adapting' must be a boolean, got {value!r}")
