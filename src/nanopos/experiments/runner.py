"""Running a validated scenario's cases: where the FMUs are (built on demand), one
case through the master (:func:`run_case`, the unit of work of every executor) and
the local process pool with its progress bar."""

from __future__ import annotations

import math
import os
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path

from .results import case_metrics, write_csv
from .scenario import check_against_fmus, load_scenario

__all__ = ["repo_root", "fmu_paths", "run_case", "run_cases", "metadata", "task_pool"]


def repo_root() -> Path:
    """The project root (the folder with build_fmus.py): from the package
    location (editable install), else the current directory or its parents."""
    here = Path(__file__).resolve()
    for cand in [*here.parents, Path.cwd(), *Path.cwd().parents]:
        if (cand / "build_fmus.py").is_file() and (cand / "fmus").is_dir():
            return cand
    raise RuntimeError("cannot find the nanopos-fmu project root (build_fmus.py): run from the repo")


def fmu_paths(build: bool = True) -> dict:
    """Model name -> FMU path in <root>/build/fmus, building if missing or stale."""
    root = repo_root()
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    import build_fmus

    if build:
        return build_fmus.ensure_built(build_fmus.DEFAULT_DEST)
    return build_fmus.expected_fmus(build_fmus.DEFAULT_DEST)


def run_case(sc, case_index: int, fmus: dict, out_dir: str) -> dict:
    """Worker: run one case of the validated scenario ``sc`` (a :class:`Scenario`, or
    a path to load) through the FMUs, write its CSV, return its metrics."""
    import logging

    from ..cosim.master import cosimulate

    # the FMUs' log messages of a failing case go into metrics.json and the report
    # (FmiError names them), not onto the terminal over the progress bar
    logging.getLogger("nanopos.fmi").addHandler(logging.NullHandler())

    if not hasattr(sc, "cases"):
        sc = load_scenario(sc)
        check_against_fmus(sc, fmus)
    case = sc.cases[case_index]
    comps = {n: (fmus[m], p) for n, (m, p) in case.components.items()}
    info = {"id": case.id, "group": case.group, "vars": case.vars,
            "models": {n: m for n, (m, _) in case.components.items()},
            "params": {n: p for n, (_, p) in case.components.items()},
            "t_stop": case.t_stop, "t_measure": case.t_measure, "period": case.period,
            "frequency": (1.0 / case.period) if case.period else None,
            "steps": int(round(case.t_stop / sc.step)), "csv": f"{case.id}.csv"}
    t0 = time.perf_counter()
    try:
        res = cosimulate(comps, sc.connections, 0.0, case.t_stop, sc.step, case.record,
                         coupling=sc.coupling, order=sc.order, instance_prefix=f"{case.id}.")
    except Exception as exc:  # noqa: BLE001 - a failed case is a result, reported as such
        info.update(status="failed", error=f"{type(exc).__name__}: {exc}",
                    wall_time_s=time.perf_counter() - t0)
        return info
    wall = time.perf_counter() - t0
    write_csv(Path(out_dir) / info["csv"], res)
    info.update(case_metrics(res, case, sc.metrics, sc.step))
    finite = all(math.isfinite(v) for k, v in info.items() if k.endswith(("_um", "_V")))
    info.update(status="ok" if finite else "failed", wall_time_s=wall,
                us_per_step=1e6 * wall / max(info["steps"], 1))
    if not finite:
        info["error"] = "non-finite metrics"
    return info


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


class _Serial:
    """``map`` in this process (``jobs = 1``), the interface of an executor."""

    map = staticmethod(map)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def task_pool(jobs: int):
    """An executor for plain picklable functions (e.g. ``fair_study.evaluate(params, case)``):
    the worker processes of :func:`run_cases` (spawned, same exit handling), or this
    process for ``jobs = 1``.  Use as ``with task_pool(2) as pool: pool.map(fn, a, b)``."""
    if jobs == 1:
        return _Serial()
    return ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn"),
                               initializer=_worker_init)


def run_cases(sc, fmus, tmp, jobs, bar):
    from tqdm import tqdm

    n = len(sc.cases)
    results = [None] * n
    pb = tqdm(total=n, desc=sc.name, unit="case", disable=not bar)
    try:
        if jobs == 1:
            for i in range(n):
                results[i] = run_case(sc, i, fmus, str(tmp))
                pb.update()
        else:
            with ProcessPoolExecutor(max_workers=jobs, mp_context=get_context("spawn"),
                                     initializer=_worker_init) as ex:
                futs = {ex.submit(run_case, sc, i, fmus, str(tmp)): i for i in range(n)}
                for fut in as_completed(futs):
                    results[futs[fut]] = fut.result()
                    pb.update()
    finally:
        pb.close()
    return results


def metadata(sc, results, jobs):
    from ..physics.plant import PiezoAxisPlant

    return {
        "scenario": sc.name, "file": str(sc.path), "description": sc.description,
        "step_s": sc.step, "coupling": sc.coupling, "order": sc.order,
        "connections": [f"{a} -> {b}" for a, b in sc.connections],
        "metrics": sc.metrics, "jobs": jobs,
        "plant_defaults": PiezoAxisPlant.PARAM_DEFAULTS,
        "cases": results,
    }
