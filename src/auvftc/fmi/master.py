"""The co-simulation master over fmpy's FMI 2.0 API (SPEC §10).

Units are FMUs (loaded through :class:`auvftc.fmi.host.FMUInstance`), connections map one
unit's output onto another's input. Two algorithms with a fixed communication step h:

* ``gauss-seidel`` (default): at each t_k the units are stepped one after another in the
  order derived from the connections, each reading the outputs its predecessors have
  just produced. The loop is broken at ``loop_break`` (the plant): its outputs at t_k are
  those of its previous step, and it is stepped last. For the AUV loop this is plant y(t_k)
  -> observer -> controller -> fault block -> plant step to t_{k+1}: no artificial delay,
  the same data flow as an in-process loop.
* ``jacobi``: every unit reads the outputs of the previous communication point, then all
  step. Each connection then adds one step of delay (as in many FMI tools).

Every output of every unit is recorded at every t_k: for the loop-break unit the value
at t_k (before its step), for the others the value their step at t_k produced (Jacobi:
every unit's value before the step).

``kernel = "fast"`` (default) runs :meth:`Master.run`'s steps in C (:mod:`.loop`: the same
FMI calls with the same values, the records equal bit for bit); ``"reference"`` is the
Python loop of :meth:`Master.step`, which also runs where the loop cannot be compiled
(``loop_note`` says which and why).
"""

from __future__ import annotations

from collections import defaultdict
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Mapping, Sequence

import numpy as np

from .. import clib
from ..errors import ConfigError, SolverError
from .host import OK, STATUS_NAMES, FMUInstance

ALGORITHMS = ("gauss-seidel", "jacobi")
#: variable types a connection may join (both ends of the same type)
CONNECTABLE = ("Real", "Integer", "Boolean")


@dataclass(frozen=True)
class Connection:
    """``src_unit.src_var`` (an output) feeds ``dst_unit.dst_var`` (an input).

    ``delayed``: the destination takes the source's value from the previous
    communication point even in Gauss–Seidel (e.g. the observer's input u(k-1) from the
    controller that steps after it); such edges do not constrain the call order.
    """

    src_unit: str
    src_var: str
    dst_unit: str
    dst_var: str
    delayed: bool = False

    def __str__(self) -> str:
        arrow = "-(previous step)->" if self.delayed else "->"
        return f"{self.src_unit}.{self.src_var} {arrow} {self.dst_unit}.{self.dst_var}"


@dataclass
class UnitSpec:
    """One unit of a system: its FMU and the parameters to apply before initialisation."""

    name: str
    fmu: Path
    parameters: Mapping[str, object] = field(default_factory=dict)


def expand_connection(src: str, dst: str, outputs: Mapping[str, Sequence[str]],
                      inputs: Mapping[str, Sequence[str]],
                      delayed: bool = False) -> list[Connection]:
    """Connections from ``"unit.var"`` strings; a prefix (``"plant.y"``) connects every
    variable ``prefix.<suffix>`` / ``prefix[<i>]`` of the source to the same suffix of the
    destination. Raises ConfigError naming what does not exist."""
    def split(ref: str, kind: str) -> tuple[str, str]:
        if not isinstance(ref, str) or "." not in ref:
            raise ConfigError(f"connection {kind} '{ref}' must be 'unit.variable'")
        unit, var = ref.split(".", 1)
        return unit, var

    su, sv = split(src, "source")
    du, dv = split(dst, "destination")
    for unit, table, kind in ((su, outputs, "source"), (du, inputs, "destination")):
        if unit not in table:
            raise ConfigError(f"connection {src} -> {dst}: unknown {kind} unit '{unit}'; "
                              f"units: {', '.join(sorted(table))}")
    if sv in outputs[su]:
        if dv not in inputs[du]:
            raise ConfigError(f"connection {src} -> {dst}: '{dv}' is not an input of '{du}'"
                              f"; inputs: {', '.join(inputs[du])}")
        return [Connection(su, sv, du, dv, delayed)]

    def members(names: Sequence[str], prefix: str) -> dict[str, str]:
        out = {}
        for n in names:
            if n.startswith(prefix + ".") or n.startswith(prefix + "["):
                out[n[len(prefix):]] = n
        return out

    srcs, dsts = members(outputs[su], sv), members(inputs[du], dv)
    if not srcs:
        raise ConfigError(f"connection {src} -> {dst}: '{sv}' is not an output (or output "
                          f"group) of '{su}'; outputs: {', '.join(outputs[su])}")
    if set(srcs) != set(dsts):
        raise ConfigError(f"connection {src} -> {dst}: the groups do not match "
                          f"({sorted(srcs)} vs {sorted(dsts)})")
    return [Connection(su, srcs[s], du, dsts[s], delayed) for s in sorted(srcs)]


def step_order(units: Sequence[str], connections: Sequence[Connection],
               loop_break: str) -> list[str]:
    """Gauss–Seidel order: topological order of the connection graph without the edges
    out of ``loop_break`` (its outputs at t_k are already known) and without delayed
    edges; ``loop_break`` last. Raises ConfigError if another loop remains."""
    if loop_break not in units:
        raise ConfigError(f"'loop_break' unit '{loop_break}' is not one of {', '.join(units)}")
    deps: dict[str, set[str]] = {u: set() for u in units}
    for c in connections:
        if c.src_unit != loop_break and c.src_unit != c.dst_unit and not c.delayed:
            deps[c.dst_unit].add(c.src_unit)
    order: list[str] = []
    remaining = [u for u in units if u != loop_break]
    while remaining:
        ready = [u for u in remaining if deps[u] <= set(order) | {loop_break}]
        if not ready:
            raise ConfigError("the connections form a loop not broken at "
                              f"'{loop_break}' among {', '.join(remaining)}: mark the "
                              "feedback connection as delayed (previous step)")
        order.extend(ready)
        remaining = [u for u in remaining if u not in ready]
    return order + [loop_break]


class Master:
    """Load, connect and step a system of FMUs with a fixed communication step."""

    def __init__(self, units: Sequence[UnitSpec], connections: Sequence[Connection],
                 step_size: float, algorithm: str = "gauss-seidel",
                 loop_break: str = "plant", kernel: str = "fast") -> None:
        if kernel not in clib.KERNELS:
            raise ConfigError(f"'kernel' must be one of {', '.join(clib.KERNELS)}; "
                              f"got {kernel!r}")
        if algorithm not in ALGORITHMS:
            raise ConfigError(f"'algorithm' must be one of {', '.join(ALGORITHMS)}; "
                              f"got {algorithm!r}")
        if not step_size > 0:
            raise ConfigError(f"'step_size' must be positive, got {step_size}")
        names = [u.name for u in units]
        if len(set(names)) != len(names):
            raise ConfigError(f"unit names must be unique, got {names}")
        self.h = float(step_size)
        self.algorithm = algorithm
        self.loop_break = loop_break
        self.connections = list(connections)
        self.order = step_order(names, self.connections, loop_break)
        self.units: dict[str, FMUInstance] = {}
        try:
            for spec in units:
                if not Path(spec.fmu).is_file():
                    raise ConfigError(f"unit '{spec.name}': FMU file '{spec.fmu}' not found")
                self.units[spec.name] = FMUInstance(spec.fmu, spec.name)
            for spec in units:
                inst = self.units[spec.name]
                unknown = [p for p in spec.parameters if p not in inst.variables]
                if unknown:
                    raise ConfigError(f"unit '{spec.name}': unknown parameter(s) "
                                      f"{', '.join(unknown)} of {Path(spec.fmu).name}")
            self._check_connections()
            for spec in units:
                inst = self.units[spec.name]
                inst.initialize(spec.parameters)
                errors = inst.messages()
                if errors:
                    raise ConfigError(f"unit '{spec.name}' rejected its parameters: "
                                      + "; ".join(errors))
        except BaseException:
            self.close()
            raise
        # Real outputs first (connected and fed), then Integer/Boolean telemetry. Each
        # type is read with one call per unit and step (all its value references at
        # once): the FMI calls, not the values, are what a step pays for
        self.outputs: dict[str, list[str]] = {}
        self._out_refs: dict[str, list[int]] = {}
        self._int_outs: dict[str, list[int]] = {}
        self._bool_outs: dict[str, list[int]] = {}
        #: per unit, the Integer/Boolean outputs in the order of ``self.outputs`` as
        #: (type, value reference, index into the Integer or the Boolean read)
        self._other_outs: dict[str, list[tuple[str, int, int]]] = {}
        for n, u in self.units.items():
            outs = [v for v in u.model_description.modelVariables if v.causality == "output"]
            reals = [v for v in outs if v.type == "Real"]
            others = [v for v in outs if v.type in ("Integer", "Boolean")]
            self.outputs[n] = [v.name for v in reals + others]
            self._out_refs[n] = [v.valueReference for v in reals]
            self._int_outs[n] = [v.valueReference for v in others if v.type == "Integer"]
            self._bool_outs[n] = [v.valueReference for v in others if v.type == "Boolean"]
            index = {"Integer": 0, "Boolean": 0}
            self._other_outs[n] = []
            for v in others:
                self._other_outs[n].append((v.type, v.valueReference, index[v.type]))
                index[v.type] += 1
        self._in_by_unit: dict[str, list[tuple[Connection, int, int]]] = defaultdict(list)
        # Integer / Boolean connections (e.g. the dual EKF's adapting flag): per unit one
        # setInteger and one setBoolean with all such inputs, as for the Reals
        self._in_other: dict[str, dict[str, list[tuple[Connection, int, int]]]] = \
            defaultdict(lambda: {"Integer": [], "Boolean": []})
        for c in self.connections:
            src = self.units[c.src_unit].vr(c.src_var)
            dst = self.units[c.dst_unit].vr(c.dst_var)
            kind = self.units[c.dst_unit].variables[c.dst_var].type
            if kind == "Real":
                self._in_by_unit[c.dst_unit].append((c, src, dst))
            else:
                self._in_other[c.dst_unit][kind].append((c, src, dst))
        self._latest: dict[str, dict[int, float]] = {}
        self._latest_all: dict[str, list[float]] = {}
        for name in self.units:
            self._read(name)
        self.t = 0.0
        self.k = 0
        #: the compiled loop (None: the Python loop) and why
        self._loop, self.loop_note = None, "kernel = 'reference'"
        if kernel == "fast":
            from .loop import compiled_loop
            self._loop, why = compiled_loop(self)
            self.loop_note = why if self._loop is not None else \
                f"Python loop: the compiled loop is unavailable: {why}"

    def _check_connections(self) -> None:
        seen: dict[tuple[str, str], Connection] = {}
        for c in self.connections:
            for unit, var, causality in ((c.src_unit, c.src_var, "output"),
                                         (c.dst_unit, c.dst_var, "input")):
                inst = self.units.get(unit)
                if inst is None:
                    raise ConfigError(f"connection {c}: unknown unit '{unit}'")
                v = inst.variables.get(var)
                if v is None or v.causality != causality:
                    raise ConfigError(f"connection {c}: '{unit}.{var}' is not an {causality}")
                if v.type not in CONNECTABLE:
                    raise ConfigError(f"connection {c}: only Real, Integer and Boolean "
                                      "variables can be connected")
            src_type = self.units[c.src_unit].variables[c.src_var].type
            dst_type = self.units[c.dst_unit].variables[c.dst_var].type
            if src_type != dst_type:
                raise ConfigError(f"connection {c}: a {src_type} output cannot feed a "
                                  f"{dst_type} input")
            key = (c.dst_unit, c.dst_var)
            if key in seen:
                raise ConfigError(f"input {c.dst_unit}.{c.dst_var} is connected twice "
                                  f"({seen[key]} and {c})")
            seen[key] = c

    def _read(self, unit: str) -> list[float]:
        """Read every output of the unit into the feed cache (Reals by value reference,
        Integers and Booleans by (type, value reference)); returns them in the order of
        ``self.outputs[unit]``. At most one getReal, one getInteger and one getBoolean."""
        inst = self.units[unit]
        values = inst.get_reals(self._out_refs[unit])
        latest = dict(zip(self._out_refs[unit], values))
        others = self._other_outs[unit]
        if others:
            read = {"Integer": inst.get_integers(self._int_outs[unit])
                    if self._int_outs[unit] else [],
                    "Boolean": inst.get_booleans(self._bool_outs[unit])
                    if self._bool_outs[unit] else []}
            for kind, ref, i in others:
                value = read[kind][i]
                latest[(kind, ref)] = value
                values.append(float(value))
        self._latest[unit] = latest
        self._latest_all[unit] = values
        return values

    def _feed(self, unit: str, cache: Mapping[str, dict[int, float]]) -> None:
        """Set the unit's connected inputs from the cached source outputs: one setReal,
        and one setInteger / setBoolean if it has such inputs."""
        links = self._in_by_unit.get(unit)
        if links:
            self.units[unit].set_reals([dst for _, _, dst in links],
                                       [cache[c.src_unit][src] for c, src, _ in links])
        other = self._in_other.get(unit)
        if other:
            inst = self.units[unit]
            ints, bools = other["Integer"], other["Boolean"]
            if ints:
                inst.set_integers([dst for _, _, dst in ints],
                                  [int(cache[c.src_unit][("Integer", src)])
                                   for c, src, _ in ints])
            if bools:
                inst.set_booleans([dst for _, _, dst in bools],
                                  [bool(cache[c.src_unit][("Boolean", src)])
                                   for c, src, _ in bools])

    def _do_step(self, unit: str, t: float) -> None:
        inst = self.units[unit]
        status = inst.do_step(self.h, t)
        if status != OK:
            raise SolverError(f"unit '{unit}' answered {STATUS_NAMES[status]} to doStep at "
                              f"t = {t:g} s: " + "; ".join(inst.messages()[-3:]))

    def step(self) -> dict[str, list[float]]:
        """One communication step from t_k; returns the outputs recorded at t_k.

        ``_latest`` holds every unit's outputs as last read (after initialisation, then
        after each of its steps): Gauss–Seidel feeds each unit from it as the units step
        in order, so a unit sees the new outputs of the units before it and the previous
        outputs of the others; Jacobi feeds every unit from the values before the step.
        """
        t = self.k * self.h
        rec: dict[str, list[float]] = {}
        if self.algorithm == "jacobi":
            snapshot = {name: dict(values) for name, values in self._latest.items()}
            for name in self.order:
                rec[name] = list(self._latest_all[name])
                self._feed(name, snapshot)
            for name in self.order:
                self._do_step(name, t)
            for name in self.order:
                self._read(name)
        else:
            rec[self.loop_break] = list(self._latest_all[self.loop_break])
            for name in self.order:
                self._feed(name, self._latest)
                self._do_step(name, t)
                values = self._read(name)
                if name != self.loop_break:
                    rec[name] = values
        self.k += 1
        self.t = self.k * self.h
        return rec

    def run(self, steps: int, progress: Callable[[int], None] | None = None
            ) -> dict[str, dict[str, np.ndarray]]:
        """``steps`` communication steps; returns unit -> output -> (steps,) array and
        ``"time"`` -> ``"t"``."""
        if self._loop is not None:
            return self._run_compiled(steps, progress)
        records: list[dict[str, list[float]]] = []
        for i in range(steps):
            records.append(self.step())
            if progress is not None:
                progress(i + 1)
        out: dict[str, dict[str, np.ndarray]] = {
            "time": {"t": np.arange(steps) * self.h}}
        for name, outs in self.outputs.items():
            data = np.array([r[name] for r in records]) if records else np.empty((0, len(outs)))
            out[name] = {v: data[:, j] for j, v in enumerate(outs)}
        return out

    #: steps per call of the compiled loop when a progress callback wants news
    PROGRESS_CHUNK = 50

    def _run_compiled(self, steps: int, progress: Callable[[int], None] | None
                      ) -> dict[str, dict[str, np.ndarray]]:
        """:meth:`run` by the compiled loop (:mod:`.loop`), in chunks of
        :attr:`PROGRESS_CHUNK` steps if there is a progress callback; the Python loop's
        state (``_latest``, the units' times, ``k``) is kept up to date, so that
        :meth:`step` may follow."""
        loop = self._loop
        for name in self.units:
            off = loop.offsets[name]
            loop.latest[off:off + len(self._latest_all[name])] = self._latest_all[name]
        chunk = steps if progress is None else self.PROGRESS_CHUNK
        parts, done = [], 0
        while done < steps:
            n = min(chunk, steps - done)
            rows, failure = loop.run(self.k, n, self.h, self.algorithm == "jacobi")
            parts.append(rows)
            done += len(rows)
            self.k += len(rows)
            self.t = self.k * self.h
            self._sync_from_loop(failure)
            if failure is not None:
                unit, call, status, k = failure
                inst = self.units[unit]
                name = STATUS_NAMES[status] if 0 <= status < len(STATUS_NAMES) \
                    else str(status)
                raise SolverError(f"unit '{unit}' answered {name} to {call} at t = "
                                  f"{k * self.h:g} s: " + "; ".join(inst.messages()[-3:]))
            if progress is not None:
                progress(done)
        data = np.vstack(parts) if parts else np.empty((0, loop.width))
        out: dict[str, dict[str, np.ndarray]] = {
            "time": {"t": np.arange(steps) * self.h}}
        for name, outs in self.outputs.items():
            off = loop.offsets[name]
            out[name] = {v: data[:, off + j] for j, v in enumerate(outs)}
        return out

    def _sync_from_loop(self, failure) -> None:
        """After compiled steps: the units' times and the feed cache from ``latest``."""
        loop = self._loop
        for name, inst in self.units.items():
            inst.time = self.k * self.h
            off = loop.offsets[name]
            values = loop.latest[off:off + len(self.outputs[name])].tolist()
            n_real = len(self._out_refs[name])
            latest = dict(zip(self._out_refs[name], values[:n_real]))
            for j, (kind, ref, _) in enumerate(self._other_outs[name]):
                raw = values[n_real + j]
                latest[(kind, ref)] = int(raw) if kind == "Integer" else bool(raw)
            self._latest[name] = latest
            self._latest_all[name] = values

    def close(self) -> None:
        for inst in getattr(self, "units", {}).values():
            try:
                inst.terminate()
            except Exception:  # pragma: no cover - best effort on teardown
                pass
        self.units = {}

    def __enter__(self) -> "Master":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
