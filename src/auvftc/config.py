"""Strict readers for TOML tables: every key checked, every message names the key.

Used by the vehicle model files (``models/``), the observer/controller settings and the
scenario files (``scenarios/``). Nothing read here is ever evaluated as code.
"""

from __future__ import annotations

import math
import tomllib
from pathlib import Path
from typing import Any, Iterable, Mapping

import numpy as np

from .errors import ConfigError, ModelFileError


def load_toml(path: str | Path) -> dict[str, Any]:
    """Read a TOML file into a dict.

    Raises ModelFileError if the file does not exist and ConfigError if it is not TOML.
    """
    path = Path(path)
    if not path.is_file():
        raise ModelFileError(f"file not found: '{path}' (give an existing TOML file)")
    try:
        with path.open("rb") as fh:
            return tomllib.load(fh)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"'{path}' is not valid TOML: {exc}") from exc
    except UnicodeDecodeError as exc:
        raise ConfigError(f"'{path}' is not UTF-8 text (byte {exc.start}: "
                          f"{exc.object[exc.start:exc.start + 1]!r}); TOML files must be "
                          "UTF-8") from exc
    except OSError as exc:
        raise ConfigError(f"cannot read '{path}': {exc.strerror}") from exc


def check_keys(table: Mapping[str, Any], allowed: Iterable[str], where: str,
               required: Iterable[str] = ()) -> None:
    """Reject unknown and missing keys with a message that lists the allowed ones."""
    allowed = list(allowed)
    for key in table:
        if key not in allowed:
            raise ConfigError(
                f"{where}: unknown key '{key}'; allowed keys: {', '.join(sorted(allowed))}")
    for key in required:
        if key not in table:
            raise ConfigError(f"{where}: missing required key '{key}'")


def as_float(value: Any, key: str, *, lo: float = -math.inf, hi: float = math.inf,
             lo_open: bool = False, hi_open: bool = False, allow_inf: bool = False) -> float:
    """A finite float inside [lo, hi] (open ends on request); ints are accepted."""
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"'{key}' must be a number, got {type(value).__name__} {value!r}")
    v = float(value)
    if math.isnan(v) or (math.isinf(v) and not allow_inf):
        raise ConfigError(f"'{key}' must be finite, got {v}")
    if v < lo or v > hi or (lo_open and v == lo) or (hi_open and v == hi):
        lb = "(" if lo_open else "["
        rb = ")" if hi_open else "]"
        raise ConfigError(f"'{key}' must be in {lb}{lo}, {hi}{rb}, got {v}")
    return v


def as_int(value: Any, key: str, *, lo: int | None = None, hi: int | None = None) -> int:
    """An integer inside [lo, hi]."""
    if isinstance(value, bool) or not isinstance(value, int):
        raise ConfigError(f"'{key}' must be an integer, got {type(value).__name__} {value!r}")
    if (lo is not None and value < lo) or (hi is not None and value > hi):
        raise ConfigError(f"'{key}' must be in [{lo}, {hi}], got {value}")
    return value


#: the largest seed: seeds are unsigned 32-bit integers (an FMU's Integer carries their
#: 32 bits, :func:`seed_to_fmi`)
SEED_MAX = 2 ** 32 - 1


def as_seed(value: Any, key: str = "seed", runs: int = 1) -> int:
    """A seed in [0, 2**32 - 1] such that the ``runs`` seeds value, value + 1, ...
    all are (never wrapped)."""
    seed = as_int(value, key, lo=0, hi=SEED_MAX)
    if seed + runs - 1 > SEED_MAX:
        raise ConfigError(f"'{key}' = {seed} with {runs} runs: the last run's seed "
                          f"{seed + runs - 1} exceeds {SEED_MAX} (seeds are unsigned "
                          "32-bit integers)")
    return seed


def seed_to_fmi(seed: int) -> int:
    """An unsigned 32-bit seed as the signed 32-bit fmi2Integer with the same bits (the
    plant FMU reads it back with ``& 0xFFFFFFFF``)."""
    seed = as_seed(seed)
    return seed - 2 ** 32 if seed >= 2 ** 31 else seed


def as_choice(value: Any, key: str, choices: Iterable[str]) -> str:
    """One of a fixed set of strings."""
    choices = list(choices)
    if not isinstance(value, str) or value not in choices:
        raise ConfigError(f"'{key}' must be one of {', '.join(choices)}; got {value!r}")
    return value


def as_array(value: Any, key: str, shape: tuple[int, ...], *, allow_inf: bool = False) -> np.ndarray:
    """A float array of a fixed shape (read-only), from nested lists or an array."""
    try:
        arr = np.array(value, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError(f"'{key}' must be a numeric array of shape {shape}: {exc}") from exc
    if arr.shape != shape:
        raise ConfigError(f"'{key}' must have shape {shape}, got {arr.shape}")
    if np.isnan(arr).any() or (not allow_inf and np.isinf(arr).any()):
        raise ConfigError(f"'{key}' must be finite, got {arr.tolist()}")
    arr.setflags(write=False)
    return arr


def frozen(arr: np.ndarray) -> np.ndarray:
    """A read-only float copy, for arrays held by frozen dataclasses."""
    out = np.array(arr, dtype=float)
    out.setflags(write=False)
    return out


def _toml_value(value: Any) -> str:
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, (int, np.integer)):
        return str(int(value))
    if isinstance(value, (float, np.floating)):
        v = float(value)
        if math.isnan(v):
            return "nan"
        if math.isinf(v):
            return "inf" if v > 0 else "-inf"
        return repr(v)
    if isinstance(value, str):
        return '"' + value.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n") + '"'
    if isinstance(value, np.ndarray):
        return _toml_value(value.tolist())
    if isinstance(value, (list, tuple)):
        return "[" + ", ".join(_toml_value(v) for v in value) + "]"
    if isinstance(value, Mapping):
        return "{" + ", ".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in value.items()) + "}"
    raise ConfigError(f"cannot write {type(value).__name__} {value!r} as TOML")


def _toml_key(key: str) -> str:
    return key if key.replace("_", "").replace("-", "").isalnum() else _toml_value(str(key))


def toml_dumps(table: Mapping[str, Any]) -> str:
    """A flat TOML document of ``key = value`` lines (nested tables inline).

    Enough for settings tables handed to an FMU's ``settings`` parameter; read back by
    tomllib, never evaluated.
    """
    return "\n".join(f"{_toml_key(k)} = {_toml_value(v)}" for k, v in table.items()) + "\n"


def as_bool(value: Any, key: str) -> bool:
    """A TOML boolean (numbers are not accepted as booleans)."""
    if not isinstance(value, (bool, np.bool_)):
        raise ConfigError(f"'{key}' must be true or false, got {type(value).__name__} {value!r}")
    return bool(value)


def as_symmetric_matrix(value: Any, n: int, key: str, definite: bool) -> np.ndarray:
    """Scalar (times I) / diagonal (n,) / full (n, n) -> symmetric (n, n) read-only matrix.

    Used for covariances and weights. ``definite``: positive definite required, else
    positive semidefinite.
    """
    if isinstance(value, bool):
        raise ConfigError(f"'{key}' must be a number, a list of {n} or a {n}x{n} matrix")
    if isinstance(value, (int, float, np.floating, np.integer)):
        mat = as_float(float(value), key) * np.eye(n)
    else:
        try:
            arr = np.array(value, dtype=float)
        except (TypeError, ValueError) as exc:
            raise ConfigError(f"'{key}' must be numeric: {exc}") from exc
        if arr.shape == (n,):
            mat = np.diag(as_array(arr, key, (n,)))
        elif arr.shape == (n, n):
            mat = np.array(as_array(arr, key, (n, n)))
        else:
            raise ConfigError(f"'{key}' must be a scalar, a list of {n} (diagonal) or a "
                              f"{n}x{n} matrix, got shape {arr.shape}")
    if not np.allclose(mat, mat.T, rtol=0, atol=1e-12 * max(1.0, float(abs(mat).max()))):
        raise ConfigError(f"'{key}' must be symmetric")
    with np.errstate(over="ignore"):
        mat = 0.5 * (mat + mat.T)
    if not np.isfinite(mat).all():          # an entry near the largest double: a + a = inf
        raise ConfigError(f"'{key}' must be finite after symmetrising, 0.5 (M + M^T): an "
                          "entry is too large (at most about 8.9e307)")
    ev = np.linalg.eigvalsh(mat)
    if definite and ev.min() <= 0:
        raise ConfigError(f"'{key}' must be positive definite (eigenvalues {ev.tolist()})")
    if ev.min() < -1e-12 * max(1.0, float(abs(ev).max())):
        raise ConfigError(f"'{key}' must be positive semidefinite (eigenvalues {ev.tolist()})")
    return frozen(mat)
