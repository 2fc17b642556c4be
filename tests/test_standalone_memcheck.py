"""The standalone C FMUs under valgrind's memcheck, driven by the plain C host
(tests/c/fmi2_host.c): per unit, three whole lives in one process (``--repeat 3``:
instantiate, 100 steps, the FMU state got, serialised, freed, deserialised and set
again (ROLLBACK), terminate, free). Valgrind must report no invalid read or write, no
use of uninitialised memory and no byte definitely lost; the host frees all it
allocates, so what could be lost is the FMU's. The summary is parsed and its numbers
asserted, not only valgrind's exit status (--error-exitcode alone would pass a run in
which valgrind never got to the leak check, e.g. a host that crashed first).

Every unit of auvftc.standalone.STANDALONE_UNITS is covered (the parametrisation reads
the registry).
"""

from __future__ import annotations

import math
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest

from auvftc.standalone import STANDALONE_UNITS
from system_tools import require_tool

pytestmark = pytest.mark.skipif(not sys.platform.startswith("linux"),
                                reason="valgrind and binaries/linux64 need Linux")

HOST_SOURCE = Path(__file__).parent / "c" / "fmi2_host.c"
TS = 0.2
STEPS = 100
ROLLBACK = 40
REPEAT = 3
VALGRIND_OPTIONS = ("--error-exitcode=99", "--leak-check=full",
                    "--errors-for-leak-kinds=definite")


@pytest.fixture(scope="module")
def valgrind():
    return require_tool("valgrind", "runs the C host over the standalone FMUs under memcheck")


@pytest.fixture(scope="module")
def host(tmp_path_factory):
    gcc = require_tool("gcc", "compiles the C host tests/c/fmi2_host.c")
    exe = tmp_path_factory.mktemp("memcheck_host") / "fmi2_host"
    # -g: valgrind's reports then name the host's lines; -O1 as test_c_host.py
    run = subprocess.run([gcc, "-O1", "-g", "-Wall", "-Wextra", "-Werror", "-o", str(exe),
                          str(HOST_SOURCE), "-ldl", "-lpthread"], capture_output=True,
                         text=True)
    assert run.returncode == 0, run.stderr
    return exe


def realistic(name: str, k: int, i: int) -> float:
    """A varying input in each variable's domain (test_c_host.py's sequence): forces,
    effectiveness estimates near 1, variances >= 0, a slowly moving state."""
    if name.startswith(("tau", "u.")):
        return 80.0 * math.sin(0.3 * k + i)
    if name.startswith("gamma"):
        return 0.8 + 0.2 * math.cos(0.2 * k + i)
    if name.startswith("Pw_diag"):
        return 1e-4 * (1.0 + math.sin(0.2 * k + i))
    return 0.5 * math.sin(0.1 * k + i)


class Unzipped:
    """A standalone FMU unzipped; the host's unit specification and its stdin."""

    def __init__(self, fmu: Path, dest: Path):
        from fmpy import read_model_description
        md = read_model_description(str(fmu))
        self.model_id, self.guid = md.coSimulation.modelIdentifier, md.guid
        self.ins = [v for v in md.modelVariables if v.causality == "input" and v.type == "Real"]
        # solve_time / step_time are wall-clock measurements: they differ between the
        # rollback, the repetitions and the first run by nature
        self.outs = [v for v in md.modelVariables
                     if v.causality == "output" and v.type == "Real"
                     and not v.name.endswith(("solve_time", "step_time"))]
        self.dir = dest / self.model_id
        if not self.dir.exists():
            with zipfile.ZipFile(fmu) as zf:
                zf.extractall(self.dir)

    def spec(self, guid: str | None = None, rollback: int | None = ROLLBACK) -> list[str]:
        return ([str(self.dir), self.model_id, guid or self.guid, str(len(self.ins)),
                 *[str(v.valueReference) for v in self.ins], str(len(self.outs)),
                 *[str(v.valueReference) for v in self.outs]]
                + ([str(rollback)] if rollback is not None else []))

    def stdin(self, steps: int = STEPS) -> str:
        return "".join(" ".join(repr(realistic(v.name, k, i)) for i, v in enumerate(self.ins))
                       + "\n" for k in range(steps))


@pytest.fixture(scope="module")
def unzipped(standalone_dir, tmp_path_factory):
    dest = tmp_path_factory.mktemp("memcheck_units")
    return {name: Unzipped(standalone_dir / f"{name}.fmu", dest) for name in STANDALONE_UNITS}


_SUMMARY = {
    "errors": re.compile(r"ERROR SUMMARY: ([\d,]+) errors? from ([\d,]+) contexts?"),
    "definitely_lost": re.compile(r"definitely lost: ([\d,]+) bytes in ([\d,]+) blocks?"),
    "indirectly_lost": re.compile(r"indirectly lost: ([\d,]+) bytes in ([\d,]+) blocks?"),
    "possibly_lost": re.compile(r"possibly lost: ([\d,]+) bytes in ([\d,]+) blocks?"),
    "allocs": re.compile(r"total heap usage: ([\d,]+) allocs, ([\d,]+) frees"),
}


def memcheck_summary(stderr: str) -> dict[str, int]:
    """The numbers of valgrind's summary: errors, bytes definitely/indirectly/possibly
    lost, allocations and frees. A summary valgrind did not print is an AssertionError
    (a run that never reached the leak check proves nothing). "All heap blocks were
    freed" (no leak summary at all) counts as 0 lost."""
    lines = [ln for ln in stderr.splitlines() if ln.startswith("==")]
    text = "\n".join(lines)
    out = {}
    m = _SUMMARY["errors"].search(text)
    assert m, f"no ERROR SUMMARY in valgrind's output:\n{stderr[-3000:]}"
    out["errors"] = int(m.group(1).replace(",", ""))
    m = _SUMMARY["allocs"].search(text)
    assert m, f"no HEAP SUMMARY in valgrind's output:\n{stderr[-3000:]}"
    out["allocs"], out["frees"] = (int(g.replace(",", "")) for g in m.groups())
    all_freed = "All heap blocks were freed" in text
    for key in ("definitely_lost", "indirectly_lost", "possibly_lost"):
        m = _SUMMARY[key].search(text)
        assert m or all_freed, f"no '{key}' in valgrind's leak summary:\n{stderr[-3000:]}"
        out[key] = int(m.group(1).replace(",", "")) if m else 0
    return out


def memcheck(valgrind, host, args: list[str], stdin: str):
    return subprocess.run([valgrind, *VALGRIND_OPTIONS, str(host), *args], input=stdin,
                          capture_output=True, text=True, timeout=600)


def test_the_summary_parser_sees_a_leak_and_an_invalid_read(valgrind, tmp_path):
    """The control: a program that loses 40 bytes and reads past a block must give
    numbers the assertions below would reject (else they could never fail)."""
    gcc = require_tool("gcc", "compiles the memcheck control program")
    src = tmp_path / "leaky.c"
    src.write_text("#include <stdlib.h>\n#include <stdio.h>\n"
                   "int main(void) { int *p = malloc(10 * sizeof *p); p[0] = 1;\n"
                   "  volatile int *q = malloc(4 * sizeof *q); printf(\"%d\\n\", q[4]);\n"
                   "  free((void *)q); p = NULL; return 0; }\n")
    exe = tmp_path / "leaky"
    subprocess.run([gcc, "-O0", "-g", "-o", str(exe), str(src)], check=True)
    run = subprocess.run([valgrind, *VALGRIND_OPTIONS, str(exe)], capture_output=True,
                         text=True, timeout=120)
    summary = memcheck_summary(run.stderr)
    assert run.returncode == 99
    assert summary["definitely_lost"] == 40
    assert summary["errors"] >= 2             # the invalid read and the lost block


@pytest.mark.slow
@pytest.mark.parametrize("name", list(STANDALONE_UNITS))
def test_three_lives_with_rollback_under_memcheck(valgrind, host, unzipped, name):
    unit = unzipped[name]
    run = memcheck(valgrind, host, ["--repeat", str(REPEAT), repr(TS), str(STEPS),
                                    *unit.spec()], unit.stdin())
    summary = memcheck_summary(run.stderr)
    assert run.returncode == 0, run.stderr[-4000:]
    # the host ran all three lives, each with its rollback, to the end
    assert run.stderr.count(f"rollback from step {ROLLBACK} identical") == REPEAT
    assert f"{unit.model_id}: {REPEAT} repetitions identical" in run.stderr
    assert "all units terminated and freed" in run.stderr
    rows = [line.split() for line in run.stdout.splitlines()]
    assert len(rows) == STEPS and all(len(r) == len(unit.outs) for r in rows)
    assert all(math.isfinite(float(x)) for r in rows for x in r)
    assert summary["errors"] == 0, run.stderr[-4000:]
    assert summary["definitely_lost"] == 0, run.stderr[-4000:]
    assert summary["indirectly_lost"] == 0, run.stderr[-4000:]
    # what stays allocated at exit is the dynamic loader's (dlopen'ed libraries), a
    # constant few blocks: not a block per instance, state or step
    assert summary["allocs"] - summary["frees"] <= 16, summary


@pytest.mark.slow
@pytest.mark.parametrize("name", list(STANDALONE_UNITS))
def test_a_refused_instantiation_loses_nothing(valgrind, host, unzipped, name):
    """fmi2Instantiate with a GUID of another build: NULL (exit 4), nothing lost."""
    unit = unzipped[name]
    run = memcheck(valgrind, host, [repr(TS), "1", *unit.spec(guid="{not-this-build}",
                                                           rollback=None)],
                   unit.stdin(1))
    summary = memcheck_summary(run.stderr)
    assert run.returncode == 4, run.stderr[-4000:]
    assert "does not match this binary's" in run.stderr
    assert summary["errors"] == 0 and summary["definitely_lost"] == 0, run.stderr[-4000:]
