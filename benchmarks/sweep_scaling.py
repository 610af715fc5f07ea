#!/usr/bin/env python3
"""Sweep throughput: cases per second for the local process pool and for Dask.

    python benchmarks/sweep_scaling.py [--samples 4] [--repeats 2] [--fmus pythonfmu|native]
    python benchmarks/sweep_scaling.py --fmus native            # 1,250 samples = 20,000 cases

With ``--fmus native`` it first measures, in this process and side by side
on the same ``--baseline-cases`` cases, the cost of one case on the path of before
(``nanopos.cosim.master.cosimulate`` through fmpy, ``NANOPOS_FAST_NATIVE=0``), on the
native case runner initialising every instance afresh (``STATE_CACHE = False``) and on
the native case runner (``nanopos.cosim.native_run``): per case the total, the time
in the stepping loop and the rest (the per-case overhead), and the share of time in
stepping.  Then the throughput of "today's" executor path (the local pool, 2 workers,
one case per task, the master) on those cases beside the batched one, and their ratio.

Runs the first ``--samples`` plants of scenarios/montecarlo.toml (16 cases each:
4 controllers x feedforward on/off x 50 / 200 Hz, 2000 / 1100 steps) with

* the local pool (spawned worker processes) with 1 and 2 workers,
* a Dask LocalCluster of worker processes with 1 and 2 workers,

timing only the cases (each executor is started and warmed up on one case before
the clock starts; start-up times are printed separately).  Every configuration runs
``--repeats`` times, interleaved; the best is kept (the machine is shared: the best
is the least disturbed).  Then:

* the speed-up of 2 local workers over 1 (near-linear expected: >= 1.7x on an
  otherwise idle 2-core machine; the load average is printed before and after, and
  beside it the machine's own 2-process ceiling at that moment: a pure-Python CPU loop
  on 1 vs 2 spawned processes, no FMU, none of our code);
* the per-case overhead of the Dask path: (1 / rate_dask1 - 1 / rate_local1), both
  one worker process, same cases;
* the Dask scheduler's own rate on no-op tasks over 2 workers (beside the local
  pool's: the dispatch cost of each path, less noisy than the difference of case
  times), which bounds any cluster; and the projection to N workers:
  rate(N) = min(N * rate_dask1 * e2, scheduler rate), e2 = rate_dask2 / (2 rate_dask1)
  the measured 2-worker efficiency (assumes workers on their own cores, like these).

``--fmus`` chooses the FMU kind (``pythonfmu`` or ``native``, the C twins); the speed-up
the native FMUs bring to a sweep is the ratio of the two runs' rates.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

from nanopos.experiments import case_run  # noqa: E402
from nanopos.experiments.case_run import case_context  # noqa: E402
from nanopos.experiments.executors import Batches, DaskExecutor, LocalPool  # noqa: E402
from nanopos.experiments.runner import fmu_paths  # noqa: E402
from nanopos.experiments.scenario import FMU_KINDS, check_against_fmus, load_scenario  # noqa: E402


def _fmus(kind):
    if kind not in FMU_KINDS:
        raise SystemExit(f"--fmus {kind}: kinds: {list(FMU_KINDS)}")
    return {m: str(p) for m, p in fmu_paths(kind=kind).items()}


def _noop(i):
    return i


def _burn(n=3_000_000):
    t0 = time.perf_counter()
    s = 0
    for i in range(n):
        s += i
    return time.perf_counter() - t0


def machine_ceiling(repeats=3) -> float:
    """What 2 processes get over 1 on this machine now: a pure-Python CPU loop, 4 tasks
    on 1 then on 2 spawned processes (no FMU, no executor of ours): the ceiling any
    2-worker speed-up can reach while others load the machine."""
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    best = {}
    for n in (1, 2):
        with ProcessPoolExecutor(n, mp_context=get_context("spawn")) as ex:
            list(ex.map(_burn, [10] * n))
            dts = []
            for _ in range(repeats):
                t0 = time.perf_counter()
                list(ex.map(_burn, [3_000_000] * 4))
                dts.append(time.perf_counter() - t0)
            best[n] = min(dts)
    return best[1] / best[2]


def timed(ex, ctx, cases):
    done = []
    t0 = time.perf_counter()
    ex.run(ctx, cases, False, lambda i, info, trace: done.append(info["status"]))
    dt = time.perf_counter() - t0
    assert len(done) == len(cases)
    return dt, done.count("ok")


def in_process(ctx, cases, fmus, fast: bool, state_cache: bool = True) -> dict:
    """Per-case cost in this process (CPU time, less disturbed by the other work of a
    shared machine than wall time): total, in the stepping loop (native runner only).
    ``state_cache=False``: the native runner initialising every instance afresh."""
    from nanopos.cosim import native_run
    from nanopos.experiments.case_run import run_one

    case_run.FAST_NATIVE = fast
    native_run.STATE_CACHE = state_cache
    try:
        run_one(ctx, cases[0], fmus, False)  # bindings, plans, extraction: once per process
        loop0 = native_run.STATS["loop_s"]
        c0, w0 = time.process_time(), time.perf_counter()
        for c in cases:
            run_one(ctx, c, fmus, False)
        cpu, wall = time.process_time() - c0, time.perf_counter() - w0
        loop = native_run.STATS["loop_s"] - loop0
    finally:
        case_run.FAST_NATIVE = True
        native_run.STATE_CACHE = True
    n = len(cases)
    return {"cpu_ms": 1e3 * cpu / n, "wall_ms": 1e3 * wall / n, "loop_ms": 1e3 * loop / n if fast else None}


def baseline(ctx, cases, fmus, sc_step):
    """Side by side, in this process: the case cost before (master through fmpy) and now."""
    old = in_process(ctx, cases, fmus, fast=False)
    fresh = in_process(ctx, cases, fmus, fast=True, state_cache=False)
    new = in_process(ctx, cases, fmus, fast=True)
    steps = sum(round(c.t_stop / sc_step) for c in cases) / len(cases)
    print(f"\nper case, in this process ({len(cases)} cases, {steps:.0f} steps each on average; CPU time):")
    print(f"  before (master via fmpy):   {old['cpu_ms']:6.2f} ms   (wall {old['wall_ms']:6.2f} ms)")
    print(
        f"  native, fresh instances:    {fresh['cpu_ms']:6.2f} ms   (wall {fresh['wall_ms']:6.2f} ms), "
        f"of which {fresh['loop_ms']:.2f} ms in the stepping loop (wall; every instance initialised)"
    )
    print(
        f"  native case runner:         {new['cpu_ms']:6.2f} ms   (wall {new['wall_ms']:6.2f} ms), "
        f"of which {new['loop_ms']:.2f} ms in the stepping loop (wall)"
    )
    over = new["wall_ms"] - new["loop_ms"]
    print(
        f"  per-case overhead now: {over:.2f} ms (wall, outside the stepping loop); share of time in "
        f"stepping {100 * new['loop_ms'] / new['wall_ms']:.0f} %; per case "
        f"{old['cpu_ms'] / new['cpu_ms']:.1f}x less CPU ({fresh['cpu_ms'] / new['cpu_ms']:.2f}x less than "
        "with fresh instances: the initialised states restored)"
    )
    return old, new


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument(
        "--samples",
        type=int,
        default=None,
        help="plants of montecarlo.toml (16 cases each; default 4, with --fmus native 1250)",
    )
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument(
        "--only-baseline",
        action="store_true",
        help="native: stop after the side-by-side comparison with the path of before",
    )
    ap.add_argument("--fmus", default="pythonfmu", choices=FMU_KINDS, help="FMU kind (default pythonfmu)")
    ap.add_argument(
        "--baseline-cases",
        type=int,
        default=1600,
        help="native: cases of the side-by-side comparison with the path of before (default 1600)",
    )
    args = ap.parse_args(argv)
    if args.samples is None:
        args.samples = 1250 if args.fmus == "native" else 4

    fmus = _fmus(args.fmus)
    sc = load_scenario(ROOT / "scenarios" / "montecarlo.toml", samples=args.samples, force=True)
    check_against_fmus(sc, fmus)
    ctx = case_context(sc)
    cases = dict(enumerate(sc.cases))
    n = len(cases)
    steps = sum(round(c.t_stop / sc.step) for c in sc.cases)
    load0 = os.getloadavg()
    print(
        f"{n} cases ({steps} steps) of scenarios/montecarlo.toml, FMU kind {args.fmus}, "
        f"{os.cpu_count()} CPUs, load average {load0[0]:.2f} / {load0[1]:.2f} / {load0[2]:.2f} "
        "(1/5/15 min)"
    )

    before = None
    if args.fmus == "native":
        nb = min(args.baseline_cases, n)
        sub = sc.cases[:nb]
        baseline(ctx, sub[: max(16, nb // 4)], fmus, sc.step)
        # today's executor path: one case per task, the master (its workers get NANOPOS_FAST_NATIVE=0)
        os.environ["NANOPOS_FAST_NATIVE"] = "0"
        try:
            old_pool = LocalPool(fmus, 2, in_process=False, batch_s=0)
            timed(old_pool, ctx, {0: sc.cases[0], 1: sc.cases[1]})
        finally:
            del os.environ["NANOPOS_FAST_NATIVE"]
        new_pool = LocalPool(fmus, 2, in_process=False)
        timed(new_pool, ctx, {0: sc.cases[0], 1: sc.cases[1]})
        try:
            t_old = min(timed(old_pool, ctx, dict(enumerate(sub)))[0] for _ in range(args.repeats))
            t_new = min(timed(new_pool, ctx, dict(enumerate(sub)))[0] for _ in range(args.repeats))
        finally:
            old_pool.close()
            new_pool.close()
        before = nb / t_old
        print(
            f"\nlocal pool, 2 workers, the same {nb} cases: before (one case per task, master via fmpy) "
            f"{before:.0f} cases/s ({t_old:.2f} s), now (batched, native case runner) {nb / t_new:.0f} "
            f"cases/s ({t_new:.2f} s): {t_old / t_new:.1f}x (target >= 5x)"
        )

    if args.only_baseline:
        return 0
    configs = [("local", 1), ("local", 2), ("dask", 1), ("dask", 2)]
    execs, startup = {}, {}
    for kind, jobs in configs:
        t0 = time.perf_counter()
        ex = LocalPool(fmus, jobs, in_process=False) if kind == "local" else DaskExecutor(fmus, jobs)
        timed(ex, ctx, {0: sc.cases[0]} if jobs == 1 else {0: sc.cases[0], 1: sc.cases[1]})  # warm-up
        startup[(kind, jobs)] = time.perf_counter() - t0
        execs[(kind, jobs)] = ex
    best = {k: float("inf") for k in configs}
    try:
        for r in range(args.repeats):
            for k in configs:
                dt, ok = timed(execs[k], ctx, cases)
                best[k] = min(best[k], dt)
                print(f"  repeat {r + 1}: {k[0]:5s} x{k[1]}: {dt:7.2f} s, {ok}/{n} ok")
        # the scheduler's own rate: no-op tasks over 2 workers
        client = execs[("dask", 2)].client
        m = 2000
        t0 = time.perf_counter()
        client.gather(client.map(_noop, range(m), pure=False))
        sched_rate = m / (time.perf_counter() - t0)
        # the same no-op tasks through the local pool (2 workers): the dispatch cost of each path
        pool = execs[("local", 2)]._ex
        t0 = time.perf_counter()
        list(pool.map(_noop, range(m), chunksize=1))
        pool_rate = m / (time.perf_counter() - t0)
    finally:
        for ex in execs.values():
            ex.close()
    load1 = os.getloadavg()
    rate = {k: n / best[k] for k in configs}
    print("\nexecutor      workers  cases/s   us/step/worker  start-up (s)")
    for k in configs:
        us = 1e6 * best[k] * k[1] / steps
        print(f"{k[0]:12s}  {k[1]:7d}  {rate[k]:7.2f}   {us:14.1f}  {startup[k]:10.2f}")
    s_local = rate[("local", 2)] / rate[("local", 1)]
    s_dask = rate[("dask", 2)] / rate[("dask", 1)]
    overhead = 1.0 / rate[("dask", 1)] - 1.0 / rate[("local", 1)]
    ceiling = machine_ceiling()
    print(
        f"\nspeed-up 2 vs 1 worker: local pool {s_local:.2f}x, Dask {s_dask:.2f}x "
        f"(near-linear target >= 1.7x on an idle machine); the machine's own 2-process ceiling "
        f"now (pure CPU loop, no FMU): {ceiling:.2f}x"
    )
    print(
        f"load average after: {load1[0]:.2f} / {load1[1]:.2f} / {load1[2]:.2f}"
        + (
            "  <- machine loaded by other work: the speed-ups are not those of an idle machine"
            if max(load0[0], load1[0]) > 0.5 * (os.cpu_count() or 1) + 1.0
            else ""
        )
    )
    print(
        f"Dask per-case overhead (1 worker): {1e3 * overhead:+.1f} ms per case "
        f"({100 * overhead * rate[('local', 1)]:+.1f} % of a case)"
    )
    print(
        f"no-op tasks on 2 workers: Dask {sched_rate:.0f} tasks/s, local pool {pool_rate:.0f} tasks/s: "
        f"dispatch {1e3 / sched_rate:.2f} vs {1e3 / pool_rate:.2f} ms per case"
    )
    e2 = s_dask / 2.0
    case_s = 1.0 / rate[("dask", 1)]  # one worker's cost of a case, Dask path included
    batch = max(1, min(int(Batches.TARGET_S / case_s), Batches.MAX_SIZE))
    cap = sched_rate * batch
    print(
        f"batches: {batch} cases per task at {1e3 * case_s:.2f} ms per case (Batches.TARGET_S = "
        f"{Batches.TARGET_S} s of work per task): the scheduler's cap is {sched_rate:.0f} tasks/s x "
        f"{batch} = {cap:.0f} cases/s (one case per task: {sched_rate:.0f} cases/s)"
    )
    print(f"projection (rate(N) = min(N x {rate[('dask', 1)]:.2f} x {e2:.2f}, {cap:.0f})):")
    for nw in (1, 2, 4, 8, 16, 32, 64, 128, 256):
        r = min(nw * rate[("dask", 1)] * e2 if nw > 1 else rate[("dask", 1)], cap)
        print(f"  {nw:4d} workers: {r:9.1f} cases/s, 100,000 cases in {100000 / r / 60:7.2f} min")
    if before is not None:
        print(
            f"\nthroughput on the native FMUs, 2 workers: local pool {rate[('local', 2)]:.0f} cases/s, "
            f"{rate[('local', 2)] / before:.1f}x the path of before ({before:.0f} cases/s)"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
