"""Executors (docs/scale.md): the same results (timing columns aside) from worker
processes (1 and 2), a Dask LocalCluster and a `dask scheduler` + two `dask worker`
processes on 127.0.0.1 started here (bounded in time, always torn down); the FMUs reach
the workers as bytes, extracted once per worker."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from auvftc.experiments import fmustore
from auvftc.experiments.experiment import run_specs
from auvftc.experiments.results import read_runs, read_series
from auvftc.experiments.runner import run_scenario
from auvftc.experiments.scenario import load_scenario
from auvftc.fmi.host import FMUInstance
from scale_common import comparable_rows, write_scenario

STARTUP_S = 60


@pytest.fixture(scope="module")
def fmus(fmu_dir):
    return {p.stem: p for p in fmu_dir.glob("*.fmu")}


@pytest.fixture
def built(fmus, monkeypatch):
    monkeypatch.setattr("auvftc.fmi.build.ensure_built", lambda names=None: fmus)
    return fmus


def test_fmus_are_extracted_once_per_process(fmus, tmp_path):
    blobs = fmustore.read_blobs({"ActuatorFaults": fmus["ActuatorFaults"]})
    blob = blobs["ActuatorFaults"]
    assert blob.data == fmus["ActuatorFaults"].read_bytes() and len(blob.key) == 64
    try:
        fmustore.clear()
        first = fmustore.materialize(blobs, tmp_path)["ActuatorFaults"]
        unzipped = first.parent / "unzipped"
        stamp = unzipped.stat().st_mtime_ns
        again = fmustore.materialize(blobs, tmp_path)["ActuatorFaults"]
        assert again == first and unzipped.stat().st_mtime_ns == stamp
        assert first != fmus["ActuatorFaults"] and str(first).startswith(str(tmp_path))
        inst = FMUInstance(first, "f")
        inst.initialize({})
        try:
            assert Path(inst.unzip_dir) == unzipped           # no extraction per instance
        finally:
            inst.terminate()
        assert unzipped.is_dir()                              # the cache outlives it
    finally:
        fmustore.clear()


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    return load_scenario(write_scenario(tmp_path_factory.mktemp("exec"), runs=2, T=1.0))


def _same(a: Path, b: Path, scn) -> None:
    assert comparable_rows(read_runs(a)) == comparable_rows(read_runs(b))
    for s in run_specs(scn):
        x, y = read_series(a, s.group, s.seed), read_series(b, s.group, s.seed)
        assert set(x) == set(y)
        for col in x:
            if not col.endswith(("solve_time", "step_time")):
                assert np.array_equal(x[col], y[col]), col


@pytest.fixture(scope="module")
def reference(small, fmus, tmp_path_factory):
    """The scenario run in this process (--jobs 1)."""
    mp = pytest.MonkeyPatch()
    mp.setattr("auvftc.fmi.build.ensure_built", lambda names=None: fmus)
    try:
        out = tmp_path_factory.mktemp("ref") / "jobs1"
        run_scenario(small, out, quiet=True, figures=False)
    finally:
        mp.undo()
    return out


def test_two_worker_processes_give_the_same_results(small, built, reference, tmp_path):
    doc = run_scenario(small, tmp_path / "p2", jobs=2, quiet=True, figures=False)
    assert doc["executor"] == "processes" and doc["workers"] == 2
    _same(reference, tmp_path / "p2", small)


def test_dask_local_cluster_gives_the_same_results(small, built, reference, tmp_path):
    pytest.importorskip("distributed")
    doc = run_scenario(small, tmp_path / "lc", jobs=2, executor="dask", quiet=True,
                       figures=False)
    assert doc["executor"] == "dask" and doc["workers"] == 2
    _same(reference, tmp_path / "lc", small)


def _kill_group(p: subprocess.Popen) -> None:
    if p.poll() is None:
        try:
            os.killpg(p.pid, signal.SIGTERM)
            p.wait(5)
        except (ProcessLookupError, subprocess.TimeoutExpired):
            pass
    if p.poll() is None:
        try:
            os.killpg(p.pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
        p.wait(5)


def _loopback_cluster(tmp_path, pythonpath=None):
    """`dask scheduler` and two `dask worker` processes on 127.0.0.1 (own folder, no
    checkout as their working directory); torn down whatever happens. With
    `pythonpath`, the workers import auvftc from there instead of the checkout."""
    pytest.importorskip("distributed")
    dask = shutil.which("dask", path=str(Path(sys.executable).parent)) or shutil.which("dask")
    if dask is None:
        pytest.skip("the 'dask' command is not installed")
    work = tmp_path / "cluster"
    work.mkdir()
    sched_file = work / "scheduler.json"
    procs = []
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTEST")}
    if pythonpath is not None:
        env["PYTHONPATH"] = str(pythonpath)
    try:
        procs.append(subprocess.Popen(
            [dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
             "--scheduler-file", str(sched_file)], cwd=work, env=env,
            stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True))
        deadline = time.monotonic() + STARTUP_S
        while not sched_file.exists():
            assert time.monotonic() < deadline, "the scheduler did not start"
            assert procs[0].poll() is None, "the scheduler exited"
            time.sleep(0.2)
        for i in range(2):
            local = work / f"w{i}"
            local.mkdir()
            procs.append(subprocess.Popen(
                [dask, "worker", "--scheduler-file", str(sched_file), "--nthreads", "1",
                 "--nworkers", "1", "--no-dashboard", "--host", "127.0.0.1",
                 "--local-directory", str(local), "--name", f"w{i}"], cwd=local, env=env,
                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                start_new_session=True))
        import json

        from distributed import Client
        address = json.loads(sched_file.read_text())["address"]
        with Client(address, timeout=STARTUP_S) as client:
            client.wait_for_workers(2, timeout=STARTUP_S)
        yield address, work
    finally:
        for p in reversed(procs):
            _kill_group(p)


@pytest.fixture
def loopback_cluster(tmp_path):
    yield from _loopback_cluster(tmp_path)


@pytest.fixture
def installed_cluster(tmp_path):
    """The loopback cluster whose workers have the package alone, as `pip install
    auvftc` leaves it: a copy of src/auvftc in a site folder with no models/,
    scenarios/ or fmus/ beside it (PYTHONPATH comes before the editable install)."""
    import auvftc
    site = tmp_path / "site-packages"
    shutil.copytree(Path(auvftc.__file__).parent, site / "auvftc",
                    ignore=shutil.ignore_patterns("__pycache__"))
    yield from _loopback_cluster(tmp_path, pythonpath=site)


def test_loopback_scheduler_and_two_workers_give_the_same_results(
        small, built, reference, tmp_path, loopback_cluster):
    address, work = loopback_cluster
    doc = run_scenario(small, tmp_path / "lb", executor="dask", scheduler=address,
                       quiet=True, figures=False)
    assert doc["executor"] == "dask" and doc["workers"] == 2
    _same(reference, tmp_path / "lb", small)
    from distributed import Client

    def cached():
        from auvftc.experiments import fmustore as fs
        return sorted(str(p) for p in fs._LOCAL.values())
    with Client(address, timeout=STARTUP_S) as client:
        per_worker = client.run(cached)
        pids = client.run(os.getpid)
    assert len(per_worker) == 2 and len(set(pids.values())) == 2
    names = sorted(p.name for p in built.values() if p.stem in
                   ("AUVPlant", "ActuatorFaults", "ExtendedKalmanFilter", "DualEKF",
                    "MPCRNN"))
    # Dask does not promise every worker a task of so small a study (under load one
    # worker took all of them, 1 CI run in 5): a worker that ran any holds each FMU
    # once, in its own local directory, not the client's files; one at least ran them
    ran = [paths for paths in per_worker.values() if paths]
    assert ran
    for paths in ran:
        assert sorted(Path(p).name for p in paths) == names
        assert all(str(work) in p for p in paths)


def test_workers_without_a_checkout_give_the_same_results(
        small, built, reference, tmp_path, installed_cluster):
    """No checkout and no shared files on the workers (docs/scale.md). The vehicle
    and observer-settings files then come from the plant FMU's resources."""
    address, work = installed_cluster
    from distributed import Client

    def where():
        import auvftc
        from auvftc.paths import MODELS_DIR
        return str(Path(auvftc.__file__).parent), MODELS_DIR.is_dir()
    with Client(address, timeout=STARTUP_S) as client:
        seen = client.run(where)
    assert len(seen) == 2
    for package, has_models in seen.values():
        assert package == str(tmp_path / "site-packages" / "auvftc") and not has_models
    doc = run_scenario(small, tmp_path / "nc", executor="dask", scheduler=address,
                       quiet=True, figures=False)
    assert doc["executor"] == "dask" and doc["workers"] == 2
    _same(reference, tmp_path / "nc", small)
