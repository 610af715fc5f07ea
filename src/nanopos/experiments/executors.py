"""Executors of a scenario's cases: the local process pool (default) and Dask.

The unit of work is :func:`run_one`: one case (a :class:`~.scenario.Case`, small to
ship) through the master, returning its metrics and, on request, its trace (the
recorded array; the parent writes the CSV, so no executor needs a filesystem shared
with the parent).  Every executor calls ``on_result(index, info, trace)`` in the
parent as cases finish, in any order; the results depend on the case only.

* :class:`LocalPool`: ``jobs`` spawned worker processes (``--jobs 1``: in-process).
* :class:`DaskExecutor`: a ``dask.distributed`` LocalCluster of worker *processes*
  (``processes=True, threads_per_worker=1``: a pythonfmu FMU set needs a process of
  its own), or an existing cluster (``scheduler`` address).  The FMU files are sent
  once per worker by a worker plugin and extracted in the worker's local directory:
  no shared filesystem is assumed (the workers need the ``nanopos`` package
  installed).  A lost worker's cases are rescheduled by Dask; a case that keeps
  killing workers is recorded as failed.

Worker processes of both executors ignore SIGINT (the parent decides), end when
the parent dies (a watchdog thread on the parent PID; Dask's own pipe for its
local workers) and are killed by :meth:`close` on an interrupt.

An executor runs whatever FMU files it is given (``runner.fmu_paths(kind=...)``:
the pythonfmu FMUs or their native twins); the Dask path ships their bytes.
"""

from __future__ import annotations

import hashlib
import itertools
import os
import signal
import sys
import threading
import time
from pathlib import Path

from .case_run import case_context, case_info, run_one
from .cluster_security import CONNECT_TIMEOUT_S, connect

__all__ = ["case_context", "run_one", "LocalPool", "DaskExecutor", "make_executor", "EXECUTORS"]

EXECUTORS = ("local", "dask")


# ---- worker processes --------------------------------------------------------------
def _watch_parent(ppid: int, period: float = 0.5):
    """End this process when its parent ``ppid`` is gone (re-parented)."""
    def watch():
        while True:
            time.sleep(period)
            if os.getppid() != ppid:
                os._exit(1)

    threading.Thread(target=watch, name="nanopos-parent-watch", daemon=True).start()


def _worker_init():
    """Worker processes end without interpreter finalisation.

    pythonfmu 0.7.0's binary intermittently corrupts the heap when a process that
    has run many FMU instances finalises ("corrupted double-linked list" after all
    results were delivered).  At exit the worker runs the FMU host's cleanup (free
    live instances, remove the extracted FMUs) and then leaves with ``os._exit``.
    """
    import atexit

    from ..cosim import fmi_host

    def _leave():
        try:
            fmi_host._cleanup()
        finally:
            _hard_exit()

    def _hard_exit():
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(0)

    atexit.register(_leave)


def _pool_worker_init(ppid: int):
    """Local pool worker: ignore SIGINT, die with the parent, and leave without
    interpreter finalisation (see :func:`_worker_init`) after removing its extracted FMUs."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    _watch_parent(ppid)
    _worker_init()


class LocalPool:
    """``jobs`` spawned worker processes (``jobs == 1``: in this process, unless
    ``in_process=False``)."""

    kind = "local"
    RESTARTS = 3  # a pool broken by a lost worker is restarted this often for the cases left

    def __init__(self, fmus: dict, jobs: int = 2, in_process: bool | None = None):
        self.fmus, self.jobs, self._ex = fmus, jobs, None
        self.in_process = (jobs == 1) if in_process is None else in_process

    def run(self, ctx, cases: dict, traces, on_result):
        """``cases``: index -> Case."""
        if self.in_process:
            for i, case in cases.items():
                info, trace = run_one(ctx, case, self.fmus, traces)
                on_result(i, info, trace)
            return
        from concurrent.futures import ProcessPoolExecutor, as_completed
        from concurrent.futures.process import BrokenProcessPool
        from multiprocessing import get_context

        pending = dict(cases)
        for _attempt in range(self.RESTARTS + 1):
            if self._ex is None:
                self._ex = ProcessPoolExecutor(max_workers=self.jobs, mp_context=get_context("spawn"),
                                               initializer=_pool_worker_init, initargs=(os.getpid(),))
            futs = {self._ex.submit(run_one, ctx, case, self.fmus, traces): i for i, case in pending.items()}
            try:
                for fut in as_completed(futs):
                    info, trace = fut.result()
                    on_result(futs[fut], info, trace)
                    del pending[futs[fut]]
                return
            except BrokenProcessPool as exc:  # a worker died: a new pool runs the rest
                broken = exc
                self._ex.shutdown(wait=False, cancel_futures=True)
                self._ex = None
        for i, case in pending.items():  # the pool broke RESTARTS + 1 times on these
            info = case_info(case, ctx["step"])
            info.update(status="failed", wall_time_s=0.0,
                        error=f"worker process lost {self.RESTARTS + 1} times: "
                              f"{type(broken).__name__}: {broken}")
            on_result(i, info, None)

    def worker_pids(self) -> list[int]:
        return [p.pid for p in (self._ex._processes or {}).values()] if self._ex else []

    def close(self, kill: bool = False):
        ex, self._ex = self._ex, None
        if ex is None:
            return
        if kill:  # an interrupt: do not wait for running cases
            procs = list((ex._processes or {}).values())  # the pool has no public kill
            for p in procs:
                p.kill()
            ex.shutdown(wait=False, cancel_futures=True)
            for p in procs:
                p.join(5)
        else:
            ex.shutdown(wait=True)


# ---- Dask -------------------------------------------------------------------------
def _fmu_blobs(fmus: dict) -> tuple[str, dict]:
    blobs = {m: Path(p).read_bytes() for m, p in sorted(fmus.items())}
    h = hashlib.sha256()
    for m, b in blobs.items():
        h.update(m.encode() + b"\0" + hashlib.sha256(b).digest())
    return h.hexdigest()[:16], blobs


class DaskExecutor:
    """A LocalCluster of ``jobs`` worker processes, or the cluster at ``scheduler``."""

    kind = "dask"

    def __init__(self, fmus: dict, jobs: int = 2, scheduler: str | None = None, quiet=True,
                 security=None, timeout: float = CONNECT_TIMEOUT_S):
        import logging

        from distributed import Client, LocalCluster

        from .dask_worker import FmuFiles

        self.cluster = None
        if quiet:  # the scheduler's and nannies' INFO lines would run over the progress bar
            logging.getLogger("distributed").setLevel(logging.ERROR)
        self.digest, blobs = _fmu_blobs(fmus)
        if scheduler:
            self.client = connect(scheduler, security, timeout)
        else:
            tls = {"protocol": "tls://", "security": security} if security is not None else {}
            self.cluster = LocalCluster(n_workers=jobs, processes=True, threads_per_worker=1,
                                        dashboard_address=None, silence_logs=logging.CRITICAL if quiet
                                        else logging.WARNING, worker_class="distributed.Nanny", **tls)
            self.client = Client(self.cluster, security=security)
        try:
            self.client.register_plugin(FmuFiles(self.digest, blobs))
            self._pids = self.worker_pids() if self.cluster is not None else []
        except BaseException:
            self.close(kill=True)
            raise
        self._run = 0

    def worker_pids(self) -> list[int]:
        return list(self.client.run(os.getpid).values())

    def run(self, ctx, cases: dict, traces, on_result):
        from distributed import as_completed

        from .dask_worker import dask_case

        self._run += 1
        todo = iter(cases.items())
        futs = {}

        def submit(n):  # at most `window` cases in flight: bounded scheduler memory at 1e5 cases
            for i, case in itertools.islice(todo, n):
                fut = self.client.submit(dask_case, ctx, case, self.digest, traces, pure=False, retries=1,
                                         key=f"nanopos-{self.digest}-{os.getpid()}-{self._run}-{i}")
                futs[fut] = (i, case)
                yield fut

        n_workers = max(1, len(self.client.scheduler_info().get("workers", {})))
        window = max(64, 8 * n_workers)
        ac = as_completed(list(submit(window)))
        for fut in ac:
            i, case = futs.pop(fut)
            try:
                info, trace = fut.result()
            except Exception as exc:  # noqa: BLE001 - e.g. KilledWorker: the case kills workers
                info = case_info(case, ctx["step"])
                info.update(status="failed", error=f"{type(exc).__name__}: {exc}", wall_time_s=0.0)
                trace = None
            fut.release()
            for nxt in submit(1):
                ac.add(nxt)
            on_result(i, info, trace)

    def close(self, kill: bool = False):
        pids = getattr(self, "_pids", [])
        try:
            self.client.close(timeout=5)
        except Exception:  # noqa: BLE001
            pass
        if self.cluster is not None:
            try:
                self.cluster.close(timeout=10)
            except Exception:  # noqa: BLE001
                pass
            for pid in pids:  # whatever survived the cluster's shutdown
                try:
                    os.kill(pid, signal.SIGKILL)
                except OSError:
                    pass


def make_executor(kind: str, fmus: dict, jobs: int = 2, scheduler: str | None = None, security=None,
                  timeout: float = CONNECT_TIMEOUT_S):
    if kind == "dask" or scheduler:
        return DaskExecutor(fmus, jobs, scheduler, security=security, timeout=timeout)
    if kind != "local":
        raise ValueError(f"executor {kind!r}: one of {EXECUTORS}")
    return LocalPool(fmus, jobs)
