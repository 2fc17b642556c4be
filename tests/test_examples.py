"""examples/quickstart.ipynb runs from a fresh clone and shows what it claims.

The notebook's code cells are taken from its JSON and run in order, as one script, in
a fresh interpreter (no Jupyter needed), against the session's freshly built FMUs.
"""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

NOTEBOOK = Path(__file__).resolve().parents[1] / "examples" / "quickstart.ipynb"
TIMEOUT = 300  # [s]; the whole notebook takes about 3 s


def code_cells(path: Path = NOTEBOOK) -> list[str]:
    nb = json.loads(path.read_text(encoding="utf-8"))
    assert nb["nbformat"] == 4
    cells = [c for c in nb["cells"] if c["cell_type"] == "code"]
    assert cells, "the notebook has no code cells"
    sources = []
    for i, cell in enumerate(cells):
        src = "".join(cell["source"])
        # committed clean: no outputs, never executed
        assert cell["outputs"] == [] and cell["execution_count"] is None, f"code cell {i}"
        # plain Python only, so that it runs without IPython
        assert not re.search(r"^\s*[%!]", src, re.M), f"code cell {i} uses IPython syntax"
        sources.append(src)
    return sources


def test_notebook_structure():
    nb = json.loads(NOTEBOOK.read_text(encoding="utf-8"))
    kinds = [c["cell_type"] for c in nb["cells"]]
    assert kinds.count("markdown") >= kinds.count("code") // 2
    assert len(code_cells()) >= 4


@pytest.fixture(scope="module")
def run(fmu_dir, tmp_path_factory):
    """Run the notebook once; returns (completed process, its working folder)."""
    work = tmp_path_factory.mktemp("quickstart")
    script = work / "quickstart.py"
    script.write_text("".join(f"# ---- code cell {i}\n{src}\n\n"
                              for i, src in enumerate(code_cells())), encoding="utf-8")
    env = dict(os.environ, AUVFTC_FMU_DIR=str(fmu_dir), MPLBACKEND="Agg", TMPDIR=str(work))
    proc = subprocess.run([sys.executable, str(script)], cwd=work, env=env,
                          capture_output=True, text=True, timeout=TIMEOUT)
    assert proc.returncode == 0, f"notebook failed:\n{proc.stdout}\n{proc.stderr}"
    return proc, work


def _match(pattern: str, text: str) -> re.Match:
    m = re.search(pattern, text)
    assert m, f"no line matching {pattern!r} in the notebook's output:\n{text}"
    return m


def test_fmu_loop_matches_library_loop(run):
    proc, _ = run
    diff = float(_match(r"max \|x_fmu - x_lib\| = (\S+)", proc.stdout).group(1))
    # measured 0.000e+00: the FMUs wrap the same Plant and MPCNPL objects, stepped in the
    # same order with the same settings, so the trajectories are bitwise identical; the
    # tolerance only leaves room for rounding (same bound as tests/test_cosim.py)
    assert diff <= 1e-12, diff


def test_vehicle_reaches_the_setpoint(run):
    proc, _ = run
    m = _match(r"distance to the setpoint: (\S+) m -> (\S+) m", proc.stdout)
    start, end = float(m.group(1)), float(m.group(2))
    # measured 3.124 m -> 7.6e-05 m after 100 steps of 0.2 s (E3.1 setpoint [2.4, 2])
    assert start == pytest.approx(3.124, abs=1e-3)
    assert end < 0.05
    assert start - end > 3.0


def test_plot_is_saved_and_instances_are_cleaned_up(run):
    proc, work = run
    png = Path(_match(r"plot saved to (.+)", proc.stdout).group(1).strip())
    assert png.is_file() and png.stat().st_size > 10_000
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert work in png.parents                          # a temporary folder, via TMPDIR
    # the finally clause ran: both extracted FMU folders were removed after freeInstance
    assert not list(work.glob("plant_*")) and not list(work.glob("controller_*"))
