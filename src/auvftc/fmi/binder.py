"""FMU parameters for the fields of a frozen settings dataclass (observer and
controller settings), so that each slave script stays a thin map (SPEC §10)."""

from __future__ import annotations

import tomllib
from typing import Sequence

import numpy as np
from pythonfmu import Real
from pythonfmu.enums import Fmi2Variability

from ..errors import ConfigError
from .slave import PARAM, AuvftcSlave

class SettingsBinder:
    """FMU parameters for the fields of a frozen settings dataclass (observers,
    controllers), so each slave script stays a thin map.

    For each field of the default settings object: a float -> Real ``name``, an int ->
    Integer, a bool -> Boolean, a str -> String, a vector (n,) -> Reals ``name[i]``, a
    square matrix -> Reals ``name[i]`` holding its diagonal. Other fields (nested tables
    such as a reference trajectory or solver options) are reachable through the String
    parameter ``settings``: TOML text of the settings table (parsed as data by tomllib,
    never evaluated), which may name a ``preset``. ``build()`` starts from ``settings``
    and overrides only the parameters the host actually set, so a preset's values are not
    masked by build-time start values.
    """

    #: restored in place by fmi2SetFMUstate (the registered getters close over it)
    _state_in_place = True

    def __init__(self, slave: AuvftcSlave, settings_type, units: dict[str, object],
                 descriptions: dict[str, str], skip: Sequence[str] = ()) -> None:
        self.slave = slave
        self.settings_type = settings_type
        self.default = settings_type()
        self.text = ""
        self.values: dict[str, object] = {}
        self.touched: dict[str, set[int] | bool] = {}
        self.kinds: dict[str, str] = {}
        slave.string("settings", lambda: self.text,
                     "TOML text of the full settings table (optional; may set 'preset'); "
                     "parameters set explicitly override it", self._set_text)
        for name in settings_type.field_names():
            if name in skip:
                continue
            value = getattr(self.default, name)
            desc = descriptions.get(name, name.replace("_", " "))
            unit = units.get(name, "1")
            if isinstance(value, bool):
                self._scalar(name, bool(value), "bool", desc)
            elif isinstance(value, int):
                self._scalar(name, int(value), "int", desc)
            elif isinstance(value, float):
                self._scalar(name, float(value), "float", desc, unit)
            elif isinstance(value, str):
                self._scalar(name, value, "str", desc)
            elif isinstance(value, np.ndarray) and value.ndim == 1:
                self._vector(name, np.array(value, dtype=float), "vector", desc, unit)
            elif isinstance(value, np.ndarray) and value.ndim == 2 and \
                    value.shape[0] == value.shape[1]:
                self._vector(name, np.array(np.diag(value), dtype=float), "diag",
                             desc + " (diagonal entry {i}; full matrix via 'settings')", unit)

    def _set_text(self, text: str) -> None:
        self.text = text

    def _mark(self, name: str, index: int | None = None):
        def set_(v):
            if index is None:
                self.values[name] = v
                self.touched[name] = True
            else:
                self.values[name][index] = v
                self.touched.setdefault(name, set()).add(index)
        return set_

    def _scalar(self, name, value, kind, desc, unit="1"):
        self.values[name] = value
        self.kinds[name] = kind
        getter = lambda n=name: self.values[n]
        if kind == "bool":
            self.slave.boolean(name, getter, PARAM, desc, self._mark(name))
        elif kind == "int":
            self.slave.integer(name, getter, PARAM, desc, self._mark(name))
        elif kind == "str":
            self.slave.string(name, getter, desc, self._mark(name))
        else:
            self.slave.real_scalar(name, getter, PARAM, unit, desc, self._mark(name))

    def _vector(self, name, arr, kind, desc, unit):
        self.values[name] = arr
        self.kinds[name] = kind
        units = [unit] * len(arr) if isinstance(unit, str) else list(unit)
        for i in range(len(arr)):
            self.slave.add_variable(Real(
                f"{name}[{i + 1}]", causality=PARAM, variability=Fmi2Variability.fixed,
                description=desc.format(i=i + 1), getter=lambda a=arr, j=i: float(a[j]),
                setter=self._mark(name, i)), units[i])

    def build(self, extra: dict[str, object] | None = None):
        """The settings: ``settings`` text, then explicitly set parameters, then ``extra``."""
        try:
            table = tomllib.loads(self.text) if self.text.strip() else {}
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"parameter 'settings' is not valid TOML: {exc}") from exc
        base = self.settings_type.from_dict(table, where="parameter 'settings'")
        overrides: dict[str, object] = {}
        for name, touched in self.touched.items():
            kind, value = self.kinds[name], self.values[name]
            if kind in ("vector", "diag"):
                current = np.array(getattr(base, name), dtype=float)
                for i in touched:
                    if kind == "vector":
                        current[i] = value[i]
                    else:
                        current[i, i] = value[i]
                overrides[name] = current
            else:
                overrides[name] = value
        overrides.update(extra or {})
        if not overrides:
            return base
        merged = base.to_dict()
        merged.pop("preset", None)
        for k, v in overrides.items():
            merged[k] = v.tolist() if isinstance(v, np.ndarray) else v
        return self.settings_type.from_dict(merged, where="parameters")
