"""FMU parameters for the fields of a frozen settings dataclass (observer and
controller settings), so that each slave script stays a thin map (SPEC §10)."""

from __future__ import annotations

import re
import tomllib
from typing import Sequence

import numpy as np
from pythonfmu import Real
from pythonfmu.enums import Fmi2Variability

from ..errors import ConfigError
from .slave import PARAM, AuvftcSlave, quote_variables, rename_keys

#: how a message marks a key that only the String parameter ``settings`` holds
IN_SETTINGS = " (in parameter 'settings')"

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

    ``descriptions``: field -> text; for a vector or matrix a template with ``{i}``
    (1-based entry), ``{c}`` (what the entry is, from ``components[field]``) and
    ``{name}`` (the field). An invalid value is reported by the FMU variable that holds
    it (``'N'``, ``'R[2]'``); a key reachable only through ``settings``, or whose value
    came from there, as ``'reference.kind' (in parameter 'settings')``; never by the
    library's internal key (``'mpc.N'``).
    """

    #: restored in place by fmi2SetFMUstate (the registered getters close over it)
    _state_in_place = True

    def __init__(self, slave: AuvftcSlave, settings_type, units: dict[str, object],
                 descriptions: dict[str, str], skip: Sequence[str] = (),
                 components: dict[str, Sequence[str]] | None = None) -> None:
        self.slave = slave
        self.settings_type = settings_type
        self.default = settings_type()
        self.text = ""
        self.values: dict[str, object] = {}
        self.touched: dict[str, set[int] | bool] = {}
        self.kinds: dict[str, str] = {}
        self.components = components or {}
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
                             desc + " (diagonal entry {i} of {name}; full matrix via "
                             "'settings')", unit)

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
        components = self.components.get(name, [f"entry {i + 1}" for i in range(len(arr))])
        for i in range(len(arr)):
            self.slave.add_variable(Real(
                f"{name}[{i + 1}]", causality=PARAM, variability=Fmi2Variability.fixed,
                description=desc.format(i=i + 1, c=components[i], name=name),
                getter=lambda a=arr, j=i: float(a[j]),
                setter=self._mark(name, i)), units[i])

    def build(self, extra: dict[str, object] | None = None):
        """The settings: ``settings`` text, then explicitly set parameters, then ``extra``."""
        try:
            table = tomllib.loads(self.text) if self.text.strip() else {}
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"parameter 'settings' is not valid TOML: {exc}") from exc
        try:
            base = self.settings_type.from_dict(table, where="parameter 'settings'")
        except ConfigError as exc:
            raise ConfigError(self.fmu_message(str(exc), "parameter 'settings'", None)) \
                from exc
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
        try:
            return self.settings_type.from_dict(merged, where="parameters")
        except ConfigError as exc:
            from_text = {k for k in table if k not in self.touched}
            raise ConfigError(self.fmu_message(str(exc), "parameters", from_text)) from exc

    def fmu_message(self, message: str, where: str, from_text: set[str] | None) -> str:
        """A settings class's message with its keys (``'mpc.N'``, ``'dual_ekf.R'``,
        ``'fdi.threshold'``) turned into what the FMU user set: the FMU variable
        (``'N'``; ``'R[2]'`` for the entries set, ``'R[1]'..'R[6]'`` if none was), or
        ``'key' (in parameter 'settings')`` for a nested key, a field without an FMU
        variable, or a value taken from ``settings`` (``from_text``: those fields; None:
        every field, the message is about the ``settings`` text alone)."""
        section = self.settings_type.section
        fields = set(self.settings_type.field_names())
        original, renamed = message, False
        if f"'{where}.preset'" in message:       # the preset key of the settings table
            message = message.replace(f"'{where}.preset'", "'preset'" + IN_SETTINGS)
            renamed = True
        if message.startswith(where + ": "):
            message = message[len(where) + 2:]
        nested = re.match(rf"{re.escape(section)}\.(\w+)( \([^)]*\))?: ", message)
        if nested:                                 # 'dual_ekf.fdi: ...' (a nested table)
            rest, field = message[nested.end():], nested.group(1)
            message = (rest if f"'{field}." in rest
                       else f"'{field}'{nested.group(2) or ''}: {rest}")

        def rename(key: str) -> str | None:
            nonlocal renamed
            parts = key.split(".")
            if parts[0] == section and len(parts) > 1:
                parts = parts[1:]
            field = parts[0]
            if field not in fields:
                return None
            renamed = True
            if (len(parts) > 1 or field not in self.kinds or from_text is None
                    or field in from_text):
                return f"'{'.'.join(parts)}'{IN_SETTINGS}"
            if self.kinds[field] in ("vector", "diag"):
                touched = self.touched.get(field)
                if touched:
                    return ", ".join(f"'{field}[{i + 1}]'" for i in sorted(touched))
                return quote_variables([f"{field}[{i + 1}]"
                                        for i in range(len(self.values[field]))])
            return f"'{field}'"

        message = rename_keys(message, rename)
        return message if renamed else original
