"""The behaviour every frozen settings dataclass shares (observers, controllers).

Strict construction from TOML-like tables (an unknown key is a ConfigError naming it and
listing the allowed ones), named presets as a base (``preset = "..."``), validated
copies, and plain values for writing back (``from_dict(to_dict())`` round-trips).
"""

from __future__ import annotations

import dataclasses
import types
from typing import Any, ClassVar, Mapping

import numpy as np

from .config import as_choice, check_keys
from .errors import ConfigError


class SettingsMixin:
    """Mixed into ``@dataclass(frozen=True, eq=False)`` settings classes, which set
    ``section`` (the table name used in messages) and ``_presets`` (name -> field values)."""

    section: ClassVar[str] = "settings"
    _presets: ClassVar[Mapping[str, Mapping[str, Any]]] = {"default": {}}

    @classmethod
    def field_names(cls) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(cls))  # type: ignore[arg-type]

    @classmethod
    def presets(cls) -> tuple[str, ...]:
        return tuple(cls._presets)

    @classmethod
    def preset(cls, name: str, **overrides: Any):
        """Settings of a named preset, some fields overridden."""
        as_choice(name, f"{cls.section}.preset", cls._presets)
        values = dict(cls._presets[name])
        values.update(overrides)
        return cls(**values)

    @classmethod
    def from_dict(cls, data: Mapping[str, Any], where: str | None = None):
        """From a TOML-like table; strict keys; an optional ``preset`` key is the base."""
        where = where or cls.section
        if not isinstance(data, Mapping):
            raise ConfigError(f"{where}: settings must be a table, got {data!r}")
        check_keys(data, ("preset",) + cls.field_names(), where)
        values: dict[str, Any] = {}
        if "preset" in data:
            values.update(cls._presets[as_choice(data["preset"], f"{where}.preset",
                                                 cls._presets)])
        values.update({k: v for k, v in data.items() if k != "preset"})
        try:
            return cls(**values)
        except ConfigError as exc:
            msg = str(exc)
            named = msg.startswith(where) or f"'{where}." in msg
            raise ConfigError(msg if named else f"{where}: {msg}") from exc

    def replace(self, **changes: Any):
        """A validated copy with some fields changed."""
        check_keys(changes, self.field_names(), self.section)
        return dataclasses.replace(self, **changes)  # type: ignore[type-var]

    def to_dict(self) -> dict[str, Any]:
        """Plain (TOML-writable) values: arrays as lists, nested settings as tables."""
        out: dict[str, Any] = {}
        for name in self.field_names():
            v = getattr(self, name)
            if isinstance(v, np.ndarray):
                v = v.tolist()
            elif isinstance(v, tuple):
                v = list(v)
            elif isinstance(v, types.MappingProxyType):
                v = dict(v)
            elif hasattr(v, "to_dict"):
                v = v.to_dict()
            out[name] = v
        return out

    def __eq__(self, other: object) -> bool:
        return type(self) is type(other) and self.to_dict() == other.to_dict()  # type: ignore

    __hash__ = None  # type: ignore[assignment]
