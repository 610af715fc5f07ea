"""Running a validated scenario's cases: where the FMUs are (built on demand), one
case with its CSV (:func:`run_case`, around :func:`.case_run.run_one`, the unit of
work of every executor) and the metadata of metrics.json.  Every run of a whole
scenario (``nanopos run``, ``nanopos check``) goes through
:func:`.campaign.run_scenario` (executors, resume journal, results folder)."""

from __future__ import annotations

import sys
from pathlib import Path

from .results import write_csv
from .scenario import check_against_fmus, load_scenario

__all__ = ["repo_root", "fmu_paths", "run_case", "metadata", "task_pool"]


def repo_root() -> Path:
    """The project root (the folder with build_fmus.py): from the package
    location (editable install), else the current directory or its parents."""
    here = Path(__file__).resolve()
    for cand in [*here.parents, Path.cwd(), *Path.cwd().parents]:
        if (cand / "build_fmus.py").is_file() and (cand / "fmus").is_dir():
            return cand
    raise RuntimeError("cannot find the nanopos-fmu project root (build_fmus.py): run from the repo")


def fmu_paths(build: bool = True, kind: str = "pythonfmu") -> dict:
    """Model name -> FMU path in <root>/build/fmus (``kind = "pythonfmu"``) or
    <root>/build/fmus/native (``"native"``, the C twins) or <root>/build/fmus/fmi3
    (``"fmi3"``, the C twins as FMI 3.0 Co-Simulation FMUs), building if missing or
    stale.  A native FMU that cannot be had (no C compiler, a model that did not
    build) is a RuntimeError naming it."""
    root = repo_root()
    if str(root) not in sys.path:
        sys.path.insert(0, str(root))
    import build_fmus

    if kind not in ("pythonfmu", "native", "fmi3"):
        raise ValueError(f"FMU kind {kind!r}: must be 'pythonfmu', 'native' or 'fmi3'")
    if build:
        fmus = build_fmus.ensure_built(build_fmus.DEFAULT_DEST)
    else:
        fmus = build_fmus.expected_fmus(build_fmus.DEFAULT_DEST)
    if kind == "pythonfmu":
        return fmus
    expected = build_fmus.expected_fmi3_fmus if kind == "fmi3" else build_fmus.expected_native_fmus
    native = expected(build_fmus.DEFAULT_DEST)
    what = "FMI 3.0 native" if kind == "fmi3" else "native"
    if not native:
        raise RuntimeError(f"{what} FMUs requested but no C compiler was found (gcc, cc or $CC)")
    missing = [str(p) for p in native.values() if not p.exists()]
    if missing:
        raise RuntimeError(f"{what} FMUs missing (see `python build_fmus.py`): {', '.join(missing)}")
    return native


def run_case(sc, case_index: int, fmus: dict, out_dir: str) -> dict:
    """Run case number ``case_index`` of the validated scenario ``sc`` (a
    :class:`Scenario`, or a path to load) through the FMUs ``fmus`` (model name ->
    FMU file), write its CSV into ``out_dir``, return its metrics
    (:func:`.case_run.run_one` does the work)."""
    from .case_run import case_context, run_one

    if not hasattr(sc, "cases"):
        sc = load_scenario(sc)
        check_against_fmus(sc, fmus)
    from .own_fmu import add_user_fmus  # own-FMU hook

    info, trace = run_one(case_context(sc), sc.cases[case_index], add_user_fmus(sc, fmus), traces=True)
    if trace is not None:
        write_csv(Path(out_dir) / info["csv"], trace)
    return info


class _Serial:
    """``map`` in this process (``jobs = 1``), the interface of an executor."""

    map = staticmethod(map)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        return False


def task_pool(jobs: int):
    """An executor for plain picklable functions (e.g. ``fair_study.evaluate(params, case)``):
    worker processes spawned like :class:`.executors.LocalPool`'s (same exit handling,
    they end with their parent), or this process for ``jobs = 1``.  Use as
    ``with task_pool(2) as pool: pool.map(fn, a, b)``."""
    import os
    from concurrent.futures import ProcessPoolExecutor
    from multiprocessing import get_context

    from .executors import _pool_worker_init

    if jobs == 1:
        return _Serial()
    return ProcessPoolExecutor(
        max_workers=jobs,
        mp_context=get_context("spawn"),
        initializer=_pool_worker_init,
        initargs=(os.getpid(),),
    )


def metadata(sc, results, jobs):
    """The ``metrics.json`` document of a run of the scenario ``sc``: the scenario's
    settings, the plant's defaults, ``jobs`` (the number of worker processes) and
    ``results``, the cases' metrics in case order."""
    from ..physics.plant import PiezoAxisPlant

    return {
        "scenario": sc.name,
        "file": str(sc.path),
        "description": sc.description,
        "fmus": getattr(sc, "fmus", "pythonfmu"),
        "step_s": sc.step,
        "coupling": sc.coupling,
        "order": sc.order,
        "connections": [f"{a} -> {b}" for a, b in sc.connections],
        "metrics": sc.metrics,
        "jobs": jobs,
        "plant_defaults": PiezoAxisPlant.PARAM_DEFAULTS,
        "cases": results,
        **_own_fmu_metadata(sc),  # own-FMU hook: "user_models", when the scenario has any
    }


def _own_fmu_metadata(sc) -> dict:
    from .own_fmu import metadata_entry

    return metadata_entry(sc)
