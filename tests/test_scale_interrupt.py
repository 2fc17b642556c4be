"""Interrupt and resume (docs/scale.md) with real signals: SIGINT or SIGTERM to `auvftc
run` stops it within 5 s, leaves no process behind, keeps every finished run in
runs.parquet and writes no metrics.json; --resume then finishes; two concurrent runs never
share a folder."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from scale_common import DUAL, write_scenario

psutil = pytest.importorskip("psutil")

STOP_S = 5.0


def _cli(*args: str) -> list[str]:
    return [sys.executable, "-m", "auvftc.cli", "run", *args]


def _env() -> dict:
    return {k: v for k, v in os.environ.items() if not k.startswith("PYTEST")}


def _wait_for_parts(out: Path, p: subprocess.Popen, n: int = 1, timeout: float = 120) -> None:
    deadline = time.monotonic() + timeout
    parts = out / "series" / ".parts"
    while time.monotonic() < deadline:
        if parts.is_dir() and len(list(parts.glob("run-*.parquet"))) >= n:
            return
        if p.poll() is not None:
            raise AssertionError(f"auvftc run ended early ({p.returncode}): "
                                 + p.stderr.read()[-2000:])
        time.sleep(0.1)
    raise AssertionError("no run finished in time")


def _interrupt(tmp_path: Path, sig: int, extra: list[str]) -> tuple[Path, Path, str]:
    scn = write_scenario(tmp_path, runs=12, T=30.0, variants=DUAL)
    out = tmp_path / "out"
    p = subprocess.Popen(_cli(str(scn), "--out", str(out), "--mode", "in-process", *extra),
                         cwd=tmp_path, env=_env(), stdout=subprocess.PIPE,
                         stderr=subprocess.PIPE, text=True, start_new_session=True)
    try:
        _wait_for_parts(out, p)
        time.sleep(0.3)
        family = psutil.Process(p.pid).children(recursive=True)
        assert family, "the run has worker processes"
        t0 = time.monotonic()
        p.send_signal(sig)                      # to the main process only
        try:
            _, err = p.communicate(timeout=30)
        except subprocess.TimeoutExpired:
            raise AssertionError("auvftc run did not stop")
        stopped = time.monotonic() - t0
        assert stopped < STOP_S, f"took {stopped:.1f} s to stop"
        assert p.returncode == 128 + sig, err[-2000:]
        deadline = time.monotonic() + 3.0
        alive = family
        while alive and time.monotonic() < deadline:
            alive = [c for c in family if c.is_running() and
                     c.status() != psutil.STATUS_ZOMBIE]
            time.sleep(0.1)
        assert not alive, f"left behind: {[(c.pid, c.name()) for c in alive]}"
    finally:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait()
    return scn, out, err


def _check_kept(out: Path, err: str) -> int:
    import pyarrow.parquet as pq
    rows = pq.read_table(out / "runs.parquet").num_rows
    assert rows >= 1
    assert not (out / "metrics.json").exists()
    state = json.loads((out / "run.json").read_text())
    assert state["status"] == "interrupted" and state["runs_done"] >= rows
    assert "--resume" in err and not list(out.parent.glob(".out*"))
    return rows


@pytest.mark.slow
def test_sigint_with_worker_processes_then_resume(tmp_path):
    scn, out, err = _interrupt(tmp_path, signal.SIGINT, ["--jobs", "2"])
    kept = _check_kept(out, err)
    done = subprocess.run(_cli(str(scn), "--out", str(out), "--mode", "in-process",
                               "--jobs", "2", "--resume", "--runs", "12"),
                          cwd=tmp_path, env=_env(), capture_output=True, text=True,
                          timeout=600)
    assert done.returncode == 0, done.stderr[-2000:]
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["runs_total"] == 12 and doc["runs_resumed"] >= kept
    assert json.loads((out / "run.json").read_text())["status"] == "complete"


def test_sigterm_with_a_dask_local_cluster(tmp_path):
    pytest.importorskip("distributed")
    _, out, err = _interrupt(tmp_path, signal.SIGTERM, ["--jobs", "2", "--executor", "dask"])
    _check_kept(out, err)


def test_two_concurrent_runs_never_share_a_folder(tmp_path):
    scn = write_scenario(tmp_path, runs=1, T=0.6)
    procs = [subprocess.Popen(_cli(str(scn), "--mode", "in-process"), cwd=tmp_path,
                              env=_env(), stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                              text=True) for _ in range(2)]
    outs = [p.communicate(timeout=300) for p in procs]
    assert [p.returncode for p in procs] == [0, 0], [e[-1000:] for _, e in outs]
    wrote = sorted(line for o, _ in outs for line in o.splitlines() if line.startswith("wrote"))
    assert len(wrote) == 2 and wrote[0] != wrote[1]
    folders = sorted(p.name for p in (tmp_path / "results").iterdir())
    assert folders == ["tiny", "tiny-2"]
    for f in folders:
        assert (tmp_path / "results" / f / "metrics.json").is_file()
