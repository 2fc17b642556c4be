"""Output references for the controllers (SPEC §7).

Every reference is a frozen dataclass built from numbers (never from text that is
evaluated). It gives the (6,) output reference ``[x, y, psi, u, v, r]`` at a time ``t``
[s] -- position [m] and heading [rad] from the reference, velocity references 0 -- and a
vectorised preview ``(len(times), 6)`` used for ``r_bar = [r(t+Ts) ... r(t+N Ts)]``, and
``position(t)``, the ``(x, y, psi)`` of one time as Python floats by the same arithmetic
(the fast MPC path's incremental preview evaluates one new point per sample with it).

Kinds (``kind`` key of a TOML ``[reference]`` table):

- ``setpoint``: constant ``point = [x, y, psi]`` (E3.1: ``[2.4, 2, pi/4]``).
- ``cosine``: ``r_i(t) = offset_i + amplitude_i cos(omega_i t + phase_i)`` per axis; the
  defaults are the Chapter 4 reference ``[0.5 cos(t/(3 pi)) + 1.5, 2.5, pi/3]`` (E4.x).
- ``waypoints``: piecewise-linear through ``points`` (K, 3) at strictly increasing
  ``times`` (K,), held constant before the first and after the last time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Mapping, Union

import numpy as np

from ..config import as_array, as_choice, check_keys
from ..errors import ConfigError, InputError

__all__ = ["Setpoint", "Cosine", "Waypoints", "Reference", "reference_from_dict",
           "E31_SETPOINT", "CH4_COSINE"]


def _tuple3(value: Any, key: str) -> tuple[float, float, float]:
    arr = as_array(value, key, (3,))
    return (float(arr[0]), float(arr[1]), float(arr[2]))


def _times(times: Any) -> np.ndarray:
    t = np.asarray(times, dtype=float)
    if t.ndim > 1 or not np.isfinite(t).all():
        raise InputError(f"reference times must be a finite scalar or 1-D array, got {times!r}")
    return t


def _pad(pos: np.ndarray) -> np.ndarray:
    """(n, 3) positions/heading -> (n, 6) output reference with zero velocity references."""
    out = np.zeros((pos.shape[0], 6))
    out[:, :3] = pos
    return out


class _Base:
    """Shared call interface: ``ref(t) -> (6,)``, ``ref.preview(times) -> (n, 6)``."""

    def _pos(self, t: np.ndarray) -> np.ndarray:  # (n,) -> (n, 3)
        raise NotImplementedError

    def __call__(self, t: float) -> np.ndarray:
        tt = _times(t)
        if tt.ndim != 0:
            raise InputError("reference(t) takes a scalar time; use preview() for arrays")
        return _pad(self._pos(tt.reshape(1)))[0]

    def preview(self, times: Any) -> np.ndarray:
        """(len(times), 6) references at the given times [s]."""
        return _pad(self._pos(np.atleast_1d(_times(times))))

    def position(self, t: float) -> tuple[float, float, float]:
        """``(x [m], y [m], psi [rad])`` at one finite time ``t`` [s], unchecked: the
        first three columns of ``preview([t])`` by the same floating-point operations,
        without numpy's per-call overhead (about 1 us instead of 8)."""
        raise NotImplementedError

    def to_dict(self) -> dict[str, Any]:
        raise NotImplementedError


@dataclass(frozen=True)
class Setpoint(_Base):
    """Constant reference ``point = (x [m], y [m], psi [rad])``."""

    point: tuple[float, float, float]

    def __post_init__(self) -> None:
        object.__setattr__(self, "point", _tuple3(self.point, "reference.point"))

    def _pos(self, t: np.ndarray) -> np.ndarray:
        return np.broadcast_to(np.array(self.point), (t.shape[0], 3))

    def position(self, t: float) -> tuple[float, float, float]:
        return self.point

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "setpoint", "point": list(self.point)}


@dataclass(frozen=True)
class Cosine(_Base):
    """Per-axis cosine ``offset + amplitude cos(omega t + phase)``; defaults = Chapter 4.

    amplitude [m, m, rad], omega [rad/s], phase [rad], offset [m, m, rad].
    """

    amplitude: tuple[float, float, float] = (0.5, 0.0, 0.0)
    omega: tuple[float, float, float] = (1.0 / (3.0 * math.pi), 0.0, 0.0)
    phase: tuple[float, float, float] = (0.0, 0.0, 0.0)
    offset: tuple[float, float, float] = (1.5, 2.5, math.pi / 3)

    def __post_init__(self) -> None:
        for name in ("amplitude", "omega", "phase", "offset"):
            object.__setattr__(self, name, _tuple3(getattr(self, name), f"reference.{name}"))
        object.__setattr__(self, "_arrays", tuple(
            np.array(v) for v in (self.amplitude, self.omega, self.phase, self.offset)))

    def _pos(self, t: np.ndarray) -> np.ndarray:
        a, w, ph, o = self._arrays  # type: ignore[attr-defined]
        return o + a * np.cos(np.outer(t, w) + ph)

    def position(self, t: float) -> tuple[float, float, float]:
        # the operations of _pos in its order: o + a cos(t w + ph)
        cos = math.cos
        (a0, a1, a2), (w0, w1, w2) = self.amplitude, self.omega
        (p0, p1, p2), (o0, o1, o2) = self.phase, self.offset
        return (o0 + a0 * cos(t * w0 + p0), o1 + a1 * cos(t * w1 + p1),
                o2 + a2 * cos(t * w2 + p2))

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "cosine", "amplitude": list(self.amplitude), "omega": list(self.omega),
                "phase": list(self.phase), "offset": list(self.offset)}


@dataclass(frozen=True, eq=False)
class Waypoints(_Base):
    """Piecewise-linear reference through ``points`` (K, 3) at increasing ``times`` (K,) [s].

    Held at the first point before ``times[0]`` and at the last after ``times[-1]``.
    """

    times: np.ndarray
    points: np.ndarray

    def __post_init__(self) -> None:
        try:
            times = np.array(self.times, dtype=float)
            points = np.array(self.points, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"'reference.times'/'reference.points' must be numeric: {exc}") \
                from exc
        if times.ndim != 1 or times.size < 1 or not np.isfinite(times).all():
            raise ConfigError(f"'reference.times' must be a non-empty finite 1-D list, got "
                              f"{np.asarray(self.times).tolist()}")
        if times.size > 1 and not (np.diff(times) > 0).all():
            raise ConfigError("'reference.times' must be strictly increasing")
        if points.shape != (times.size, 3) or not np.isfinite(points).all():
            raise ConfigError(f"'reference.points' must be a finite ({times.size}, 3) array "
                              f"(one [x, y, psi] per time), got shape {points.shape}")
        times.setflags(write=False)
        points.setflags(write=False)
        object.__setattr__(self, "times", times)
        object.__setattr__(self, "points", points)

    def _pos(self, t: np.ndarray) -> np.ndarray:
        return np.column_stack([np.interp(t, self.times, self.points[:, i]) for i in range(3)])

    def position(self, t: float) -> tuple[float, float, float]:
        x, y, psi = (float(np.interp(t, self.times, self.points[:, i])) for i in range(3))
        return (x, y, psi)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": "waypoints", "times": self.times.tolist(), "points": self.points.tolist()}

    def __eq__(self, other: object) -> bool:
        return (isinstance(other, Waypoints) and np.array_equal(self.times, other.times)
                and np.array_equal(self.points, other.points))

    __hash__ = None  # type: ignore[assignment]


Reference = Union[Setpoint, Cosine, Waypoints]

#: E3.1 setpoint (SPEC §7).
E31_SETPOINT = Setpoint((2.4, 2.0, math.pi / 4))
#: Chapter 4 cosine reference of E4.1/E4.2 (SPEC §7).
CH4_COSINE = Cosine()

_KEYS = {
    "setpoint": ("kind", "point"),
    "cosine": ("kind", "amplitude", "omega", "phase", "offset"),
    "waypoints": ("kind", "times", "points"),
}


def reference_from_dict(data: Mapping[str, Any], where: str = "reference") -> Reference:
    """Build a reference from a TOML-like table with a ``kind`` key (strict keys)."""
    if isinstance(data, (Setpoint, Cosine, Waypoints)):
        return data
    if not isinstance(data, Mapping):
        raise ConfigError(f"{where}: must be a table with a 'kind' key, got {data!r}")
    if "kind" not in data:
        raise ConfigError(f"{where}: missing required key 'kind' (one of {', '.join(_KEYS)})")
    kind = as_choice(data["kind"], f"{where}.kind", _KEYS)
    check_keys(data, _KEYS[kind], f"{where} (kind '{kind}')")
    args = {k: v for k, v in data.items() if k != "kind"}
    if kind == "setpoint":
        check_keys(data, _KEYS[kind], where, required=("point",))
        return Setpoint(**args)
    if kind == "cosine":
        return Cosine(**args)
    check_keys(data, _KEYS[kind], where, required=("times", "points"))
    return Waypoints(**args)
