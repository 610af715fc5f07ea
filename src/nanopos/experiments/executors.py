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

Cases travel in batches (:class:`Batches`): a task is a list of cases whose size
follows the measured per-case cost (about :attr:`Batches.TARGET_S` of work per task,
smaller towards the end so that the workers finish together), so that neither the
Dask scheduler (~2 ms per task) nor the pool's pickling limits a study of cheap
native cases.  Results still reach ``on_result`` case by case as each batch ends.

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
from collections.abc import Mapping
from pathlib import Path

from .case_run import case_context, case_info, run_batch, run_one
from .cluster_security import CONNECT_TIMEOUT_S, connect

__all__ = [
    "case_context",
    "run_one",
    "LocalPool",
    "DaskExecutor",
    "make_executor",
    "EXECUTORS",
    "Batches",
    "CaseSet",
    "SchedulerLost",
    "kill_descendants",
]

EXECUTORS = ("local", "dask")


class SchedulerLost(RuntimeError):
    """The Dask scheduler went away mid-run (killed, its machine lost): the cases done so
    far are in the journal, ``--resume`` continues (``nanopos run`` exits 4, one line)."""


def kill_descendants(pid: int | None = None, keep=()) -> list[int]:
    """SIGKILL every descendant process of ``pid`` (default: this process) but those in
    ``keep``, found in /proc (Linux; elsewhere nothing is found): the workers of both
    executors, Dask's nannies and their workers.  Returns the pids signalled."""
    pid = os.getpid() if pid is None else pid
    kids: dict[int, list[int]] = {}
    try:
        entries = os.listdir("/proc")
    except OSError:
        return []
    for d in entries:
        if d.isdigit():
            try:
                with open(f"/proc/{d}/stat") as fh:
                    ppid = int(fh.read().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            kids.setdefault(ppid, []).append(int(d))
    out, todo = [], [pid]
    while todo:
        for c in kids.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    out = [c for c in out if c not in set(keep)]
    for c in out:
        try:
            os.kill(c, signal.SIGKILL)
        except OSError:
            pass
    return out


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

    def __init__(
        self, fmus: dict, jobs: int = 2, in_process: bool | None = None, batch_s: float | None = None
    ):
        self.fmus, self.jobs, self._ex = fmus, jobs, None
        self.batch_s = batch_s  # work per task (s), None: Batches.TARGET_S, 0: one case per task
        self.in_process = (jobs == 1) if in_process is None else in_process

    def run(self, ctx, cases: dict, traces, on_result):
        """``cases``: index -> Case."""
        if self.in_process:
            for i, case in cases.items():
                info, trace = run_one(ctx, case, self.fmus, traces)
                on_result(i, info, trace)
            return
        from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
        from concurrent.futures.process import BrokenProcessPool
        from multiprocessing import get_context

        pending = dict.fromkeys(cases)  # the indices left, in order (the cases made when batched)
        for _attempt in range(self.RESTARTS + 1):
            if self._ex is None:
                self._ex = ProcessPoolExecutor(
                    max_workers=self.jobs,
                    mp_context=get_context("spawn"),
                    initializer=_pool_worker_init,
                    initargs=(os.getpid(),),
                )
            batches = Batches(CaseSet(cases, list(pending)), self.jobs, self.batch_s)
            futs = {}

            def fill(futs=futs, batches=batches):  # two batches in flight per worker
                while len(futs) < 2 * self.jobs:
                    b = batches.next()
                    if not b:
                        return
                    futs[self._ex.submit(run_batch, ctx, b, self.fmus, traces)] = b

            try:
                fill()
                while futs:
                    done, _ = wait(futs, return_when=FIRST_COMPLETED)
                    for fut in done:
                        b = futs.pop(fut)
                        out, elapsed = fut.result()
                        batches.observe(len(b), elapsed)
                        for i, info, trace in out:
                            on_result(i, info, trace)
                            del pending[i]
                    fill()
                return
            except BrokenProcessPool as exc:  # a worker died: a new pool runs the rest
                broken = exc
                self._ex.shutdown(wait=False, cancel_futures=True)
                self._ex = None
        for i in pending:  # the pool broke RESTARTS + 1 times on these
            info = case_info(cases[i], ctx["step"])
            info.update(
                status="failed",
                wall_time_s=0.0,
                error=f"worker process lost {self.RESTARTS + 1} times: {type(broken).__name__}: {broken}",
            )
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


# ---- batches ----------------------------------------------------------------------
class CaseSet(Mapping):
    """The cases ``indices`` of the sequence ``cases``, as a read-only mapping index -> case
    whose cases are fetched when asked for (a Monte-Carlo study's cases are made on
    demand: :class:`.scenario_montecarlo.MonteCarloCases`); what the executors take."""

    def __init__(self, cases, indices):
        self._cases = cases
        self._idx = list(indices)
        self._in = None

    def __getitem__(self, i):
        if self._in is None:
            self._in = set(self._idx)
        if i not in self._in:
            raise KeyError(i)
        return self._cases[i]

    def __iter__(self):
        return iter(self._idx)

    def __len__(self):
        return len(self._idx)


class Batches:
    """The cases ``{index: case}`` cut into tasks: :meth:`next` gives the next list of
    ``(index, case)``, sized from the per-case cost measured so far (:meth:`observe`).

    Before any measurement a task is one case.  Then a task holds about ``TARGET_S``
    of work (at most ``MAX_SIZE`` cases), and never more than ``1 / (2 workers)`` of the
    cases left, so that the last tasks are short and the workers end together.  At
    0.5 s per task the Dask scheduler (~2 ms per task, ``benchmarks/sweep_scaling.py``)
    costs < 0.5 % of a worker; a case of the pythonfmu kind (~0.1-0.3 s) still goes
    alone or in pairs, a native case (~2 ms) in batches of ~250."""

    TARGET_S = 0.5
    MAX_SIZE = 500

    def __init__(self, cases, workers: int, target_s: float | None = None):
        self._cases = cases  # index -> case (a dict or a CaseSet: cases made when batched)
        self._keys = list(cases)
        self._pos = 0
        self.workers = max(1, int(workers))
        self.target_s = self.TARGET_S if target_s is None else float(target_s)
        self.case_s = None  # measured cost of one case (s), a running mean over the cases seen
        self._n = 0
        self._t = 0.0

    def left(self) -> int:
        return len(self._keys) - self._pos

    def size(self) -> int:
        left = self.left()
        if self.case_s is None:
            return min(1, left)
        by_cost = int(self.target_s / max(self.case_s, 1e-6))
        tail = -(-left // (2 * self.workers))
        return max(1, min(by_cost, tail, self.MAX_SIZE, left))

    def next(self) -> list:
        n = self.size()
        b = [(i, self._cases[i]) for i in self._keys[self._pos : self._pos + n]]
        self._pos += n
        return b

    def observe(self, n_cases: int, elapsed_s: float):
        if n_cases > 0 and elapsed_s >= 0:
            self._n += n_cases
            self._t += elapsed_s
            self.case_s = self._t / self._n


# ---- Dask -------------------------------------------------------------------------
def _fmu_blobs(fmus: dict) -> tuple[str, dict]:
    """The FMU files' bytes by model name and their digest; with native FMUs also the
    compiled step loop beside them (key :data:`.dask_worker.LOOP_KEY`), so that a worker
    runs the native case runner like a local one (without it: the master's Python loop,
    the same results ~100x slower per step)."""
    from ..cosim.master import LOOP_LIBRARY
    from .dask_worker import LOOP_KEY

    blobs = {m: Path(p).read_bytes() for m, p in sorted(fmus.items())}
    dirs = {Path(p).resolve().parent for p in fmus.values()}
    if len(dirs) == 1 and (next(iter(dirs)) / LOOP_LIBRARY).is_file():
        blobs[LOOP_KEY] = (next(iter(dirs)) / LOOP_LIBRARY).read_bytes()
    h = hashlib.sha256()
    for m, b in blobs.items():
        h.update(m.encode() + b"\0" + hashlib.sha256(b).digest())
    return h.hexdigest()[:16], blobs


class DaskExecutor:
    """A LocalCluster of ``jobs`` worker processes, or the cluster at ``scheduler``."""

    kind = "dask"

    def __init__(
        self,
        fmus: dict,
        jobs: int = 2,
        scheduler: str | None = None,
        quiet=True,
        batch_s: float | None = None,
        security=None,
        timeout: float = CONNECT_TIMEOUT_S,
    ):
        import logging

        from distributed import Client, LocalCluster

        from .dask_worker import FmuFiles

        self.cluster = None
        self.scheduler = scheduler
        self.batch_s = batch_s  # work per task (s), None: Batches.TARGET_S, 0: one case per task
        if quiet:  # the scheduler's and nannies' INFO lines would run over the progress bar
            logging.getLogger("distributed").setLevel(logging.ERROR)
        self.digest, blobs = _fmu_blobs(fmus)
        if scheduler:
            self.client = connect(scheduler, security, timeout)
        else:
            tls = {"protocol": "tls://", "security": security} if security is not None else {}
            self.cluster = LocalCluster(
                n_workers=jobs,
                processes=True,
                threads_per_worker=1,
                dashboard_address=None,
                silence_logs=logging.CRITICAL if quiet else logging.WARNING,
                worker_class="distributed.Nanny",
                **tls,
            )
            self.client = Client(self.cluster, security=security)
        self.address = scheduler or getattr(self.cluster, "scheduler_address", "the local scheduler")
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
        import asyncio

        try:
            self._run_cases(ctx, cases, traces, on_result)
        except (Exception, asyncio.CancelledError) as exc:
            if self._lost(exc):
                import logging

                # the client's own reconnect task logs a traceback when it is cancelled at close
                for name in ("distributed", "distributed.client", "distributed.utils"):
                    logging.getLogger(name).setLevel(logging.CRITICAL + 1)
                first = (str(exc).strip().splitlines() or [""])[0]
                why = (
                    "connection lost"
                    if "connection-lost" in first or self.client.status != "running"
                    else f"{type(exc).__name__}: {first}"
                )
                raise SchedulerLost(f"the Dask scheduler {self.address} was lost mid-run ({why})") from None
            raise

    def _lost(self, exc) -> bool:
        """True when ``exc`` comes from the connection to the scheduler, not from a case."""
        from distributed.client import ClosedClientError

        return isinstance(exc, ClosedClientError) or self.client.status != "running"

    def _run_cases(self, ctx, cases: dict, traces, on_result):
        import asyncio

        from distributed import as_completed

        from .dask_worker import dask_batch

        self._run += 1
        futs = {}
        n_tasks = itertools.count()
        n_workers = max(1, len(self.client.scheduler_info().get("workers", {})))
        batches = Batches(cases, n_workers, self.batch_s)

        def submit(b):
            key = f"nanopos-{self.digest}-{os.getpid()}-{self._run}-{next(n_tasks)}-{b[0][0]}"
            fut = self.client.submit(dask_batch, ctx, b, self.digest, traces, pure=False, retries=1, key=key)
            futs[fut] = b
            return fut

        # tasks in flight: enough to keep every worker busy while the parent takes results,
        # few enough that the scheduler's memory stays bounded at 1e5 cases
        window = max(16, 4 * n_workers)
        ac = as_completed()
        for _ in range(window):
            b = batches.next()
            if not b:
                break
            ac.add(submit(b))
        for fut in ac:
            b = futs.pop(fut)
            try:
                out, elapsed = fut.result()
            except (Exception, asyncio.CancelledError) as exc:  # e.g. KilledWorker: a case kills workers
                if self._lost(exc):
                    raise
                fut.release()
                if len(b) > 1:  # each case again on its own: only the one that kills is failed
                    for one in b:
                        ac.add(submit([one]))
                    continue
                i, case = b[0]
                info = case_info(case, ctx["step"])
                info.update(status="failed", error=f"{type(exc).__name__}: {exc}", wall_time_s=0.0)
                out = [(i, info, None)]
            else:
                fut.release()
                batches.observe(len(b), elapsed)
            nxt = batches.next()
            if nxt:
                ac.add(submit(nxt))
            for i, info, trace in out:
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


def make_executor(
    kind: str,
    fmus: dict,
    jobs: int = 2,
    scheduler: str | None = None,
    security=None,
    timeout: float = CONNECT_TIMEOUT_S,
):
    if kind == "dask" or scheduler:
        return DaskExecutor(fmus, jobs, scheduler, security=security, timeout=timeout)
    if kind != "local":
        raise ValueError(f"executor {kind!r}: one of {EXECUTORS}")
    return LocalPool(fmus, jobs)


def resource_tracker_pid() -> int | None:
    """The pid of this process's multiprocessing resource tracker (it ends by itself when
    this process exits, and unlinks the pool's semaphores; killing it early makes
    multiprocessing start another and complain)."""
    try:
        from multiprocessing import resource_tracker

        return resource_tracker._resource_tracker._pid
    except Exception:  # noqa: BLE001 - a private attribute: no tracker known
        return None
