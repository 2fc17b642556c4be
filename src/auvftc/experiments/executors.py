"""Where the runs of ``auvftc run`` run (docs/scale.md): ``--executor processes`` (worker
processes on this machine, the default) or ``--executor dask`` (a Dask cluster: a
LocalCluster of ``--jobs`` workers, or the scheduler at ``--scheduler ADDRESS``).

Every executor runs :func:`execute` on (index, scenario, RunSpec) tasks and yields
(index, result) as runs finish; the result (metrics, time series, wall and CPU time)
travels back to the client, which alone writes the results folder. Workers need no
shared filesystem: the FMUs reach them as bytes, once per worker
(:mod:`auvftc.experiments.fmustore`). A run's seed fixes its result, so the results do
not depend on the executor or the number of workers (timing columns aside).

``close(now=True)`` (an interrupt, an error) stops within a few seconds and leaves no
worker process behind: local workers get SIGTERM, then SIGKILL; a LocalCluster is
closed; a remote cluster's pending runs are cancelled (a run already running on a
remote worker finishes there, its result unused).
"""

from __future__ import annotations

import logging
import os
import pickle
import signal
import sys
import tempfile
import threading
import time
import traceback
import uuid
from collections import deque
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterable, Iterator, Mapping

from ..errors import ConfigError
from .fmustore import FMUBlob, materialize

EXECUTORS = ("processes", "dask")
#: most worker processes / Dask workers --jobs may ask for
MAX_JOBS = 256
#: seconds a local worker has to exit after SIGTERM before SIGKILL
TERM_GRACE_S = 1.0
#: seconds DaskExecutor.close waits for the Dask client and cluster to close: after the
#: last run, after an interrupt or error (``now``)
DASK_CLOSE_S = 20.0
DASK_CLOSE_NOW_S = 2.0


@dataclass(frozen=True)
class Task:
    """One run to do: its index in the scenario's run list, its scenario (the sweep
    point's, if any), its RunSpec."""

    index: int
    scenario: Any
    spec: Any


def execute(scn, spec, mode: str, fmus: Mapping[str, Path] | None) -> dict:
    """One run in this process: metrics, time series, wall and CPU time [s]."""
    from ..model.vehicle import load_vehicle
    from .experiment import initial_input, observer_settings, run_one, sensor_fdi_enabled
    from .metrics import run_metrics
    from .scenario import OBSERVER_FMUS
    cpu0 = time.process_time()
    cols, wall = run_one(scn, spec, fmus, mode)
    dual = OBSERVER_FMUS[spec.variant.observer] == "dual_ekf"
    # the Cramér–Rao bound with the filter's own model and noise model (SPEC §8)
    metrics = run_metrics(cols, scn.Ts, initial_input(scn, spec), scn.onset,
                          estimates_gamma=dual,
                          params=load_vehicle(scn.model) if dual else None,
                          observer_settings=observer_settings(scn, spec.variant) if dual
                          else None,
                          sensor_fdi=sensor_fdi_enabled(scn, spec))
    if scn.has_sensors:                  # the information bound (docs/sensor_faults.md §4)
        from .experiment import sensor_bound
        metrics.update(sensor_bound(scn, spec, cols, metrics["sse_final10"]))
    return {"columns": cols, "metrics": metrics, "wall": wall,
            "cpu": time.process_time() - cpu0, "pid": os.getpid()}


def _portable(exc: BaseException) -> BaseException:
    """The exception itself if it survives pickling, else a RuntimeError with its text;
    the worker's traceback is attached as a note."""
    note = "".join(traceback.format_exception(exc)).rstrip()
    try:
        pickle.loads(pickle.dumps(exc))
        out = exc
    except Exception:
        out = RuntimeError(f"{type(exc).__name__}: {exc}")
    try:
        out.add_note(f"in the worker (pid {os.getpid()}):\n{note}")
    except Exception:  # pragma: no cover
        pass
    return out


# ---------------------------------------------------------------------------------
# In this process (--jobs 1)
# ---------------------------------------------------------------------------------

class InlineExecutor:
    """Every run in the client process, one after another (``--jobs 1``)."""

    name = "processes"

    def __init__(self, blobs: Mapping[str, FMUBlob], mode: str) -> None:
        self.mode = mode
        self.fmus = materialize(blobs) if blobs else None
        self.workers = 1

    def run(self, tasks: Iterable[Task]) -> Iterator[tuple[int, dict]]:
        for t in tasks:
            yield t.index, execute(t.scenario, t.spec, self.mode, self.fmus)

    def close(self, now: bool = False) -> None:
        pass


# ---------------------------------------------------------------------------------
# Worker processes on this machine
# ---------------------------------------------------------------------------------

def _die_with_parent() -> None:
    """Linux: the kernel sends SIGKILL to this worker when its parent dies."""
    if sys.platform.startswith("linux"):
        try:
            import ctypes
            ctypes.CDLL(None).prctl(1, signal.SIGKILL)      # PR_SET_PDEATHSIG
        except Exception:  # pragma: no cover
            pass


def _worker_main(conn, mode: str, cache: str | None) -> None:
    """A worker process: the FMUs (the first message) once, then runs until told to
    stop."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)     # the client decides when to stop
    _die_with_parent()
    try:
        blobs = conn.recv()
        fmus = materialize(blobs, cache) if blobs else None
        conn.send(("ready", -1, os.getpid()))
    except BaseException as exc:
        conn.send(("error", -1, _portable(exc)))
        return
    while True:
        try:
            msg = conn.recv()
        except (EOFError, OSError):
            return
        if msg is None:
            return
        index, scn, spec = msg
        try:
            result = execute(scn, spec, mode, fmus)
        except BaseException as exc:
            try:
                conn.send(("error", index, _portable(exc)))
            except (OSError, EOFError):
                return
            continue
        try:
            conn.send(("ok", index, result))
        except (OSError, EOFError):
            return


class ProcessExecutor:
    """``jobs`` spawned worker processes, each sent one run at a time over a pipe."""

    name = "processes"

    def __init__(self, jobs: int, blobs: Mapping[str, FMUBlob], mode: str) -> None:
        import multiprocessing
        ctx = multiprocessing.get_context("spawn")
        self.cache = tempfile.mkdtemp(prefix="auvftc-workers-")
        self.workers = jobs
        self.procs, self.conns = [], []
        # one BLAS thread per worker (the workers are the parallelism), unless set
        saved = {k: os.environ.get(k) for k in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS",
                                                "MKL_NUM_THREADS")}
        try:
            for k, v in saved.items():
                if v is None:
                    os.environ[k] = "1"
            for _ in range(jobs):
                parent, child = ctx.Pipe()
                p = ctx.Process(target=_worker_main, args=(child, mode, self.cache),
                                daemon=True)
                p.start()
                child.close()
                self.procs.append(p)
                self.conns.append(parent)
            # the FMUs over the pipe once the workers run (not in the start-up data: a
            # worker that dies while starting then breaks the pipe instead of blocking)
            for p, conn in zip(self.procs, self.conns):
                try:
                    conn.send(dict(blobs))
                except OSError:
                    p.join(2.0)
                    raise RuntimeError(f"worker process {p.pid} did not start (exit code "
                                       f"{p.exitcode}); see its error above") from None
        except BaseException:
            self.close(now=True)
            raise
        finally:
            for k, v in saved.items():
                if v is None:
                    os.environ.pop(k, None)

    def run(self, tasks: Iterable[Task]) -> Iterator[tuple[int, dict]]:
        from multiprocessing.connection import wait
        queue = deque(tasks)
        busy: dict[int, int] = {}                      # worker -> task index
        by_conn = {id(c): i for i, c in enumerate(self.conns)}

        def feed(w: int) -> None:
            if queue:
                t = queue.popleft()
                self.conns[w].send((t.index, t.scenario, t.spec))
                busy[w] = t.index

        for w in range(len(self.procs)):
            feed(w)
        while busy:
            conns = [self.conns[w] for w in busy]
            sentinels = [self.procs[w].sentinel for w in busy]
            ready = wait(conns + sentinels, timeout=1.0)
            got = False
            for obj in ready:
                w = by_conn.get(id(obj))
                if w is None or w not in busy:
                    continue
                try:
                    kind, index, payload = self.conns[w].recv()
                except (EOFError, OSError):
                    continue
                got = True
                if kind == "ready":
                    continue
                del busy[w]
                if kind == "error":
                    raise payload
                yield index, payload
                feed(w)
            if not got:
                for w in list(busy):
                    p = self.procs[w]
                    if not p.is_alive() and not self.conns[w].poll():
                        raise RuntimeError(f"worker process {p.pid} died (exit code "
                                           f"{p.exitcode}) during run {busy[w]}")

    def close(self, now: bool = False) -> None:
        for c in self.conns:
            try:
                if not now:
                    c.send(None)
            except (OSError, EOFError, ValueError):
                pass
        deadline = time.monotonic() + (0.0 if now else 5.0)
        for p in self.procs:
            p.join(max(0.0, deadline - time.monotonic()))
        for p in self.procs:
            if p.is_alive():
                p.terminate()
        deadline = time.monotonic() + TERM_GRACE_S
        for p in self.procs:
            p.join(max(0.0, deadline - time.monotonic()))
        for p in self.procs:
            if p.is_alive():
                p.kill()
                p.join(1.0)
        for c in self.conns:
            c.close()
        self.procs, self.conns = [], []
        import shutil
        shutil.rmtree(self.cache, ignore_errors=True)


# ---------------------------------------------------------------------------------
# Dask
# ---------------------------------------------------------------------------------

def _dask_run(scn, spec, mode: str, blobs: Mapping[str, FMUBlob]) -> dict:
    """On a Dask worker: the FMUs from the scattered blobs (extracted once per worker
    process, in its local directory), then the run."""
    fmus = None
    if blobs:
        base = None
        try:
            from distributed import get_worker
            base = get_worker().local_directory
        except Exception:
            pass
        fmus = materialize(blobs, base)
    return execute(scn, spec, mode, fmus)


def _import_distributed():
    try:
        import distributed
    except ImportError:
        raise ConfigError("'--executor dask' needs Dask: pip install 'auvftc[dask]' "
                          "(dask[distributed])") from None
    return distributed


class DaskExecutor:
    """Runs as Dask tasks: on a LocalCluster of ``jobs`` single-threaded worker
    processes, or on the cluster whose scheduler is at ``scheduler``."""

    name = "dask"

    def __init__(self, jobs: int, scheduler: str | None, blobs: Mapping[str, FMUBlob],
                 mode: str, connect_timeout: float = 20.0) -> None:
        distributed = _import_distributed()
        self.mode = mode
        self.cluster = None
        self.token = uuid.uuid4().hex[:8]
        self.futures: dict = {}
        #: the processes the LocalCluster started (its workers; the nannies run in this
        #: process), killed by close if they outlive the cluster's own shutdown
        self._local: list = []
        #: close: the closing (in a helper thread) began / ended
        self._closing, self._closed = threading.Event(), threading.Event()
        self._close_once = threading.Lock()
        try:
            if scheduler:
                try:
                    self.client = distributed.Client(scheduler, timeout=connect_timeout,
                                                     set_as_default=False)
                except (OSError, TimeoutError) as exc:
                    raise ConfigError(f"'--scheduler' '{scheduler}': cannot connect to a "
                                      f"Dask scheduler there ({exc})") from None
            else:
                import dask
                import psutil                   # a dependency of distributed
                before = {c.pid for c in psutil.Process().children(recursive=True)}
                # the worker's statistical profiler samples the running thread every
                # 10 ms: about a third more CPU per run for our deep Python stacks
                with dask.config.set({"distributed.worker.profile.enabled": False}):
                    self.cluster = distributed.LocalCluster(
                        n_workers=jobs, threads_per_worker=1, processes=True,
                        dashboard_address=None, silence_logs=logging.ERROR)
                self.client = distributed.Client(self.cluster, set_as_default=False)
                self._local = [c for c in psutil.Process().children(recursive=True)
                               if c.pid not in before]
            self.workers = max(1, len(self.client.scheduler_info().get("workers", {})))
            self.blobs = {name: self.client.scatter(blob, broadcast=True)
                          for name, blob in blobs.items()}
        except BaseException:
            self.close(now=True)
            raise

    def run(self, tasks: Iterable[Task]) -> Iterator[tuple[int, dict]]:
        distributed = _import_distributed()
        for t in tasks:
            fut = self.client.submit(_dask_run, t.scenario, t.spec, self.mode, self.blobs,
                                     key=f"auvftc-run-{self.token}-{t.index}", pure=False)
            self.futures[fut] = t.index
        for fut in distributed.as_completed(list(self.futures), loop=self.client.loop,
                                            raise_errors=False):
            index = self.futures.pop(fut)
            if fut.status == "error":
                raise fut.exception()
            if fut.status == "cancelled":
                raise RuntimeError(f"run {index} was cancelled by the Dask cluster")
            result = fut.result()
            fut.release()
            yield index, result

    def close(self, now: bool = False) -> None:
        """Cancel the pending runs, close the client, then the LocalCluster (if any),
        within DASK_CLOSE_S (``now``: DASK_CLOSE_NOW_S).

        The closing runs in a helper thread that this (the main) thread waits for:
        SIGINT/SIGTERM raise :class:`~.runner.Interrupted` in the main thread, and raised
        while it waited in Dask's own ``cluster.close()`` (the signal just after the last
        run) Dask cancelled the cluster's close coroutine halfway, which left the
        cluster "closing" for good: ``close(now=True)`` then waited 3 s for it, and
        distributed's atexit hook another 10 s (13 s to stop). Now an interrupt only
        ends the wait, and ``close(now=True)`` waits for the same close. Should that not
        end in time, the LocalCluster's worker processes are killed and the cluster is
        left out of distributed's atexit hook.
        """
        client = getattr(self, "client", None)
        if client is not None and self.futures:
            try:
                client.cancel(list(self.futures), force=True)
            except Exception:
                pass
        self.futures = {}
        if client is not None or self.cluster is not None:
            if not self._closing.is_set():
                # a new thread each time: an interrupt in Thread.start() may come before
                # or after the thread runs; the lock lets only one of them close
                threading.Thread(target=self._close_quietly,
                                 args=(client, self.cluster, now), name="auvftc-dask-close",
                                 daemon=True).start()
            # an Event, not Thread.join: a join that a signal interrupts marks the thread
            # as ended although it runs on (CPython 3.11, gh-90882)
            done = self._closed.wait(DASK_CLOSE_NOW_S if now else DASK_CLOSE_S)
            if not done and self._local:
                self._stop_nannies()
                self._kill_local()              # a nanny waiting for its worker: done
                done = self._closed.wait(1.0)
            if not done and self.cluster is not None:
                self._forget(self.cluster)
        self.cluster = None
        self._kill_local()

    def _close_quietly(self, client, cluster, now: bool) -> None:
        """In the helper thread: the client, then the cluster, closed as Dask does it
        (once). No timeout on the cluster's close: the waiting thread has it (a timeout
        here would again cancel the close halfway)."""
        if not self._close_once.acquire(blocking=False):
            return
        self._closing.set()
        try:
            if client is not None:
                try:
                    client.close(timeout=2 if now else 10)
                except BaseException:
                    pass
            if cluster is not None:
                try:
                    cluster.close()
                except BaseException:
                    pass
        finally:
            self._closed.set()

    def _stop_nannies(self) -> None:
        """The LocalCluster's nannies (in this process) marked closing, so that none
        starts a new worker process for the one :meth:`_kill_local` kills."""
        try:
            from distributed import Nanny
            from distributed.core import Status
            for nanny in list(getattr(self.cluster, "workers", {}).values()):
                if isinstance(nanny, Nanny) and nanny.status not in (Status.closing,
                                                                     Status.closed):
                    nanny.status = Status.closing
        except Exception:  # pragma: no cover
            pass

    @staticmethod
    def _forget(cluster) -> None:
        """The cluster left out of distributed's atexit hook, which would wait another
        10 s for a close that did not end (its processes are killed already)."""
        try:
            from distributed.deploy.spec import SpecCluster
            SpecCluster._instances.discard(cluster)
        except Exception:  # pragma: no cover
            pass

    def _kill_local(self) -> None:
        """Kill the LocalCluster's worker processes that are still running (after a close
        that did not end in time; after a clean close there are none). Not
        multiprocessing's resource tracker, which this process may still use and which
        ends by itself when this process does."""
        if not self._local:
            return
        import psutil
        try:
            from multiprocessing import resource_tracker
            tracker = getattr(resource_tracker._resource_tracker, "_pid", None)
        except Exception:  # pragma: no cover
            tracker = None
        alive = []
        for proc in self._local:
            if proc.pid == tracker:
                continue
            try:
                if proc.is_running():
                    proc.kill()
                    alive.append(proc)
            except psutil.Error:
                pass
        psutil.wait_procs(alive, timeout=2)
        self._local = [p for p in self._local if p.pid == tracker]


def make_executor(executor: str, jobs: int, scheduler: str | None,
                  blobs: Mapping[str, FMUBlob], mode: str):
    """The executor of ``--executor``, ``--jobs``, ``--scheduler``."""
    if executor == "dask":
        return DaskExecutor(jobs, scheduler, blobs, mode)
    if scheduler:
        raise ConfigError("'--scheduler' needs '--executor dask'")
    if jobs == 1:
        return InlineExecutor(blobs, mode)
    return ProcessExecutor(jobs, blobs, mode)
