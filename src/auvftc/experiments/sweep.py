"""``[sweep]``: vary any scenario key, as a grid or as Latin-hypercube samples (docs/scale.md).

A ``[sweep]`` table holds, besides the horizon grid ``N = [...], Nu = [...]`` of E3.2
(every variant repeated as "N=.. Nu=.. NAME", pairs with Nu > N left out), any number
of scenario keys, each quoted, with the values to give it::

    [sweep]
    "faults.cases.LOE[1]" = { from = 0.1, to = 1.0, steps = 10 }   # a range
    "drift" = [0.0, 0.5, 1.0, 2.0]                                   # a list
    "controller_settings.Q" = [1e4, 5e4]
    samples = 20        # optional: 20 Latin-hypercube points instead of the grid
    seed = 7            # optional: the points' seed (default: the scenario's seed)

Keys (list indices ``[i]`` count from 1, like the actuator channels):

* any key of the file by its dotted path: ``T``, ``Ts``, ``drift_bound``, ``x0[i]``,
  ``faults.onset``, ``faults.ramp``, ``faults.cases.NAME[i]`` (the effectiveness of
  channel i in case NAME), ``reference.omega``, ...;
* ``drift``: the drift intensity (the run set's one level);
* ``plant.NAME``: a plant FMU parameter (``plant.meas_std.x``, ``plant.max_step``);
* ``observer_settings.KEY`` / ``controller_settings.KEY``: in every variant's table
  (nested keys with dots: ``controller_settings.excitation.amplitude``; ``N``, ``Nu``,
  the weights ``Q``, ``R``, ...); ``variants[i].KEY...``: in variant i only.

Grid: every combination (the first key outermost); a range gives ``steps`` evenly spaced
values (integers if ``from`` and ``to`` are and the values are whole). ``samples = K``:
K points of a Latin hypercube (``scipy.stats.qmc.LatinHypercube``, seeded): a range is
sampled continuously (integers uniformly if ``from`` and ``to`` are integers; values
rounded to 6 significant digits), a list by index. A point that sets both ``N`` and
``Nu`` of a controller with Nu > N is left out; a sweep that leaves no point is a
configuration error, as is any point whose scenario does not validate (the message
names the point and the key).

Each point is the scenario file with the point's values, validated like a file
(:func:`scenario_for`); its runs carry the point (``RunSpec.point``) and their metrics.json
NAME ends in ``| key=value, ...``. Work is bounded: at most :data:`MAX_POINTS` points,
:data:`MAX_RUNS_TOTAL` runs and :data:`MAX_TOTAL_STEPS` communication steps in all.
"""

from __future__ import annotations

import copy
import itertools
import math
import re
from dataclasses import dataclass, field, fields, replace
from typing import Any, Mapping

import numpy as np

from ..config import as_float, as_int, as_seed
from ..errors import ConfigError

#: bounds on the work a scenario may ask for (named in the messages)
MAX_POINTS = 10_000
MAX_RUNS_TOTAL = 100_000
MAX_TOTAL_STEPS = 100_000_000

LEGACY = ("N", "Nu")
RESERVED = ("samples", "seed")
#: keys a sweep may not vary (they name or shape the scenario, not a run)
FORBIDDEN = ("name", "description", "runs", "seed", "sweep", "variants", "connections")
_SEGMENT = re.compile(r"^([A-Za-z0-9_-]+)(?:\[(\d+)\])?$")
_VARIANT_KEY = re.compile(r"^variants\[(\d+)\]\.(.+)$")


def _round(v: float, digits: int) -> float:
    return float(f"{v:.{digits}g}")


@dataclass(frozen=True)
class Axis:
    """One swept key: a list of ``values``, or a range ``lo``..``hi`` (``steps`` values
    on a grid; ``integer``: whole numbers)."""

    key: str
    values: tuple = ()
    lo: float | None = None
    hi: float | None = None
    steps: int | None = None
    integer: bool = False

    @property
    def is_range(self) -> bool:
        return self.lo is not None

    def grid(self) -> tuple:
        if not self.is_range:
            return self.values
        raw = np.linspace(self.lo, self.hi, self.steps)
        out = [_round(float(v), 12) for v in raw]
        if self.integer and all(float(v).is_integer() for v in out):
            return tuple(int(v) for v in out)
        return tuple(out)

    def sample(self, u: np.ndarray) -> list:
        """Values for the unit-interval coordinates ``u``."""
        if not self.is_range:
            n = len(self.values)
            return [self.values[min(int(x * n), n - 1)] for x in u]
        lo, hi = min(self.lo, self.hi), max(self.lo, self.hi)
        if self.integer:
            span = int(hi - lo) + 1
            return [int(lo) + min(int(x * span), span - 1) for x in u]
        return [_round(lo + float(x) * (hi - lo), 6) for x in u]


def _axis(key: str, value: Any, sampled: bool) -> Axis:
    where = f'sweep."{key}"'
    if isinstance(value, list):
        if not value:
            raise ConfigError(f"'{where}' must be a non-empty list of values")
        if len(value) > MAX_POINTS:
            raise ConfigError(f"'{where}' has {len(value)} values, more than the bound of "
                              f"{MAX_POINTS} points (MAX_POINTS)")
        return Axis(key, values=tuple(value))
    if isinstance(value, Mapping):
        allowed = ("from", "to") if sampled else ("from", "to", "steps")
        unknown = [k for k in value if k not in allowed]
        if unknown:
            extra = (" ('steps' is for a grid: with 'samples' the range is sampled "
                     "continuously)" if "steps" in unknown and sampled else "")
            raise ConfigError(f"'{where}': unknown key '{unknown[0]}'; allowed keys: "
                              f"{', '.join(allowed)}{extra}")
        for k in allowed:
            if k not in value:
                raise ConfigError(f"'{where}': missing required key '{k}'")
        lo = as_float(value["from"], f"{where}.from")
        hi = as_float(value["to"], f"{where}.to")
        integer = all(isinstance(value[k], int) and not isinstance(value[k], bool)
                      for k in ("from", "to"))
        steps = None if sampled else as_int(value["steps"], f"{where}.steps", lo=1)
        if steps is not None and steps > MAX_POINTS:
            raise ConfigError(f"'{where}.steps' = {steps} is more than the bound of "
                              f"{MAX_POINTS} points (MAX_POINTS)")
        return Axis(key, lo=lo, hi=hi, steps=steps, integer=integer)
    raise ConfigError(f"'{where}' must be a list of values or a range "
                      f"{{from = .., to = ..{'' if sampled else ', steps = ..'}}}, got "
                      f"{type(value).__name__} {value!r}")


def _check_key(key: str) -> None:
    where = f'sweep."{key}"'
    if key in FORBIDDEN or key.split(".")[0].split("[")[0] in ("sweep", "connections"):
        raise ConfigError(f"'{where}': '{key}' cannot be swept (allowed: any run setting; "
                          f"not {', '.join(FORBIDDEN)})")
    if key.startswith("plant."):
        if not key[len("plant."):]:
            raise ConfigError(f"'{where}': name the plant parameter (plant.NAME)")
        return
    rest = key
    m = _VARIANT_KEY.match(key)
    if m:
        if int(m.group(1)) < 1:
            raise ConfigError(f"'{where}': variants are counted from 1")
        rest = m.group(2)
        if rest.split(".")[0] in ("name", "observer", "controller"):
            raise ConfigError(f"'{where}': a variant's name, observer and controller "
                              "cannot be swept")
    for seg in rest.split("."):
        sm = _SEGMENT.match(seg)
        if not sm:
            raise ConfigError(f"'{where}': '{seg}' is not a key (letters, digits, _, -; an "
                              "optional [i] with i counted from 1)")
        if sm.group(2) is not None and int(sm.group(2)) < 1:
            raise ConfigError(f"'{where}': list indices are counted from 1")


@dataclass(frozen=True)
class Sweep:
    """The general keys of a [sweep] table (not the N/Nu horizon grid)."""

    axes: tuple
    samples: int | None = None
    seed: int | None = None
    #: (parsed file, path) -> Scenario: the scenario files' validator (scenario.py's
    #: scenario_from_dict, given by it: this module does not import it)
    validate: Any = field(default=None, compare=False, repr=False)
    _cache: dict = field(default_factory=dict, compare=False, repr=False)

    def __getstate__(self) -> dict:        # the cache and the validator stay here
        return {"axes": self.axes, "samples": self.samples, "seed": self.seed}

    def __setstate__(self, state: dict) -> None:
        for k, v in state.items():
            object.__setattr__(self, k, v)
        object.__setattr__(self, "validate", None)
        object.__setattr__(self, "_cache", {})

    @property
    def keys(self) -> tuple:
        return tuple(a.key for a in self.axes)

    def points(self, default_seed: int = 1) -> list[tuple]:
        """Every point ((key, value), ...), in order; points with Nu > N left out."""
        if self.samples is None:
            combos = itertools.product(*(a.grid() for a in self.axes))
        else:
            from scipy.stats import qmc
            seed = self.seed if self.seed is not None else default_seed
            u = qmc.LatinHypercube(d=len(self.axes), rng=np.random.default_rng(seed)
                                   ).random(self.samples)
            cols = [a.sample(u[:, j]) for j, a in enumerate(self.axes)]
            combos = zip(*cols)
        out = []
        for values in combos:
            point = tuple(zip(self.keys, values))
            if not _horizons_excluded(point):
                out.append(point)
        return out

    def count(self) -> int:
        if self.samples is not None:
            return self.samples
        return math.prod(len(a.grid()) for a in self.axes)

    def check(self, scn) -> None:
        """Bounds on the work, and the first point validated (at load)."""
        n_points = self.count()
        if n_points > MAX_POINTS:
            raise ConfigError(f"'sweep' has {n_points} points, more than the bound of "
                              f"{MAX_POINTS} (MAX_POINTS)")
        drifts = 1 if "drift" in self.keys else len(scn.drift)
        runs = n_points * len(scn.cases) * drifts * len(scn.variants) * scn.runs
        if runs > MAX_RUNS_TOTAL:
            raise ConfigError(f"'sweep': {n_points} points x {len(scn.cases)} case(s) x "
                              f"{drifts} drift level(s) x {len(scn.variants)} variant(s) x "
                              f"{scn.runs} runs = {runs} runs, more than the bound of "
                              f"{MAX_RUNS_TOTAL} (MAX_RUNS_TOTAL)")
        if runs * scn.steps > MAX_TOTAL_STEPS:
            raise ConfigError(f"'sweep': {runs} runs of {scn.steps} steps, more than the "
                              f"bound of {MAX_TOTAL_STEPS} steps in all (MAX_TOTAL_STEPS)")
        points = self.points(scn.seed)
        if not points:
            raise ConfigError("'sweep' produces no run: every point has Nu > N")
        point_scenario(scn, points[0])


def _horizons_excluded(point: tuple) -> bool:
    """A point that sets N and Nu of the same table(s) with Nu > N."""
    by_prefix: dict[str, dict] = {}
    for key, value in point:
        prefix, _, last = key.rpartition(".")
        if last in LEGACY and prefix.endswith("controller_settings"):
            by_prefix.setdefault(prefix, {})[last] = value
    return any(isinstance(d.get("N"), (int, float)) and isinstance(d.get("Nu"), (int, float))
               and d["Nu"] > d["N"] for d in by_prefix.values())


def parse_sweep(table: Mapping[str, Any], validate=None) -> tuple[dict | None, Sweep | None]:
    """(the N/Nu horizon grid or None, the general sweep or None) of a [sweep] table;
    ``validate(data, path)``: the scenario validator the points are checked with."""
    legacy = {k: table[k] for k in LEGACY if k in table}
    if legacy and set(legacy) != set(LEGACY):
        raise ConfigError("'sweep.N' and 'sweep.Nu' go together (the horizon grid); to vary "
                          "one of them alone use \"controller_settings.N\" or "
                          "\"controller_settings.Nu\"")
    for key, values in legacy.items():
        if not isinstance(values, list) or not values:
            raise ConfigError(f"'sweep.{key}' must be a non-empty list of integers")
        for j, v in enumerate(values):
            as_int(v, f"sweep.{key}[{j}]", lo=1, hi=200)
    samples = table.get("samples")
    if samples is not None:
        samples = as_int(samples, "sweep.samples", lo=1, hi=MAX_POINTS)
    seed = table.get("seed")
    if seed is not None:
        seed = as_seed(seed, "sweep.seed")
    axes = []
    for key, value in table.items():
        if key in LEGACY or key in RESERVED:
            continue
        _check_key(key)
        axes.append(_axis(key, value, samples is not None))
    if not axes:
        if not legacy:
            raise ConfigError("'sweep' names no key to vary, so it produces no run (give "
                              "\"KEY\" = [values] or N = [...], Nu = [...])")
        if samples is not None or seed is not None:
            raise ConfigError("'sweep.samples' and 'sweep.seed' need a key to sample "
                              "(\"KEY\" = {from = .., to = ..})")
        return legacy, None
    return (legacy or None), Sweep(tuple(axes), samples, seed, validate)


# ---------------------------------------------------------------------------------
# Points: the file with the point's values
# ---------------------------------------------------------------------------------

def _split(seg: str, where: str) -> tuple[str, int | None]:
    m = _SEGMENT.match(seg)
    if not m:
        raise ConfigError(f"'{where}': '{seg}' is not a key")
    return m.group(1), (int(m.group(2)) if m.group(2) is not None else None)


def _set_path(table: dict, path: str, value: Any, where: str) -> None:
    parts = path.split(".")
    node = table
    for i, seg in enumerate(parts):
        name, idx = _split(seg, where)
        last = i == len(parts) - 1
        if idx is None:
            if last:
                node[name] = value
                return
            child = node.get(name)
            if child is None:
                child = node[name] = {}
            elif not isinstance(child, dict):
                raise ConfigError(f"'{where}': '{name}' is not a table")
            node = child
            continue
        seq = node.get(name)
        if not isinstance(seq, list):
            raise ConfigError(f"'{where}': '{name}' is not a list in the scenario (it "
                              "must be given to index it)")
        if idx > len(seq):
            raise ConfigError(f"'{where}': index {idx} is beyond the {len(seq)} entries "
                              f"of '{name}' (counted from 1)")
        seq = node[name] = list(seq)
        if last:
            seq[idx - 1] = value
            return
        if not isinstance(seq[idx - 1], dict):
            raise ConfigError(f"'{where}': '{name}[{idx}]' is not a table")
        node = seq[idx - 1]


def apply_point(data: Mapping[str, Any], point: tuple) -> dict:
    """The parsed file with the point's values (and without the general sweep keys)."""
    out = copy.deepcopy(dict(data))
    legacy = {k: v for k, v in dict(out.get("sweep") or {}).items() if k in LEGACY}
    if legacy:
        out["sweep"] = legacy
    else:
        out.pop("sweep", None)
    for key, value in point:
        where = f'sweep."{key}"'
        if key == "drift":
            out["drift"] = [value]
        elif key.startswith("plant."):
            plant = out.get("plant")
            plant = out["plant"] = dict(plant) if isinstance(plant, Mapping) else {}
            plant[key[len("plant."):]] = value
        elif key.split(".")[0] in ("observer_settings", "controller_settings"):
            table, _, rest = key.partition(".")
            for v in out.get("variants") or []:
                if isinstance(v, dict):
                    _set_path(v.setdefault(table, {}), rest, value, where)
        elif _VARIANT_KEY.match(key):
            m = _VARIANT_KEY.match(key)
            variants = out.get("variants") or []
            i = int(m.group(1))
            if i > len(variants):
                raise ConfigError(f"'{where}': the scenario has {len(variants)} variant(s) "
                                  "(counted from 1)")
            _set_path(variants[i - 1], m.group(2), value, where)
        else:
            _set_path(out, key, value, where)
    return out


def point_label(point: tuple) -> str:
    """`` | key=value, ...`` (the drift is already in the NAME)."""
    items = [f"{k}={_fmt(v)}" for k, v in point if k != "drift"]
    return f" | {', '.join(items)}" if items else ""


def _fmt(v: Any) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, float):
        return f"{v:.12g}"
    return str(v)


def _validated(scn, data: dict, point: tuple):
    if scn.sweep.validate is None:
        raise RuntimeError("a sweep unpickled without its validator")  # pragma: no cover
    try:
        return scn.sweep.validate(data, scn.path)
    except ConfigError as exc:
        text = str(exc).removeprefix(f"scenario '{scn.path}': ")
        label = ", ".join(f"{k} = {_fmt(v)}" for k, v in point) or "the base"
        raise ConfigError(f"sweep point ({label}): {text}") from None


def point_scenario(scn, point: tuple):
    """The scenario of one point (validated; cached): the file with the point's values,
    and every field the caller changed on ``scn`` (``dataclasses.replace``, e.g. --runs)
    that the point does not set."""
    cache = scn.sweep._cache
    hit = cache.get(point)
    if hit is not None and hit[0] is scn:
        return hit[1]
    base = cache.get(())
    if base is None or base[0] is not scn:
        base = (scn, _validated(scn, apply_point(scn.source, ()), ()))
        cache[()] = base
    base_scn = base[1]
    pscn = _validated(scn, apply_point(scn.source, point), point)
    changes = {}
    for f in fields(scn):
        if f.name in ("sweep", "source"):
            continue
        mine, ref, theirs = (getattr(scn, f.name), getattr(base_scn, f.name),
                             getattr(pscn, f.name))
        if mine != ref and theirs == ref:
            changes[f.name] = mine
    if changes:
        pscn = replace(pscn, **changes)
    cache[point] = (scn, pscn)
    return pscn


def scenario_for(scn, spec):
    """The scenario a RunSpec runs in: its sweep point's (``scn`` itself without one)."""
    if not getattr(spec, "point", ()) or getattr(scn, "sweep", None) is None:
        return scn
    return point_scenario(scn, spec.point)


def sweep_specs(scn, run_specs) -> list:
    """Every run of a [sweep] scenario: by point, then as ``run_specs`` (experiment.py's)
    orders a point's runs."""
    out = []
    for point in scn.sweep.points(scn.seed):
        pscn = point_scenario(scn, point)
        out += [replace(s, point=point) for s in run_specs(pscn)]
    if len(out) > MAX_RUNS_TOTAL:
        raise ConfigError(f"the sweep gives {len(out)} runs, more than the bound of "
                          f"{MAX_RUNS_TOTAL} (MAX_RUNS_TOTAL)")
    return out


def point_columns(specs: list) -> list[str]:
    """The swept keys of the runs, in order (the columns of runs.parquet)."""
    seen: dict[str, None] = {}
    for s in specs:
        for k, _ in getattr(s, "point", ()):
            seen.setdefault(k, None)
    return list(seen)
