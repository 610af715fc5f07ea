"""``nanopos`` command line: run scenario files, regenerate reports.

    nanopos run scenarios/tracking.toml [--out results] [--jobs N]
    nanopos validate scenarios/tracking.toml
    nanopos report results/tracking

``run`` validates the whole scenario first (a bad file exits with code 2 and a
message naming file, key and value, before any output is touched), builds the
FMUs if they are missing or stale, runs the cases in worker processes (2 by
default) with a progress bar, and writes ``<out>/<scenario>/``: one CSV per
case, ``metrics.json``, the plots (PNG) and ``report.md``.  Everything is
written into a temporary folder beside it and renamed at the end, so an
existing results folder is replaced only by a complete one.

Exit codes: 0 all cases ran; 2 bad scenario or arguments; 3 some case failed
(an FMU error or divergence: the results are still written, the failure is in
metrics.json and the report); 1 any other error.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import sys
import time
from concurrent.futures import ProcessPoolExecutor, as_completed
from multiprocessing import get_context
from pathlib import Path

import numpy as np

from .scenario import ScenarioError, check_against_fmus, load_scenario

__all__ = ["main", "repo_root", "fmu_paths", "run_case", "case_metrics", "write_csv"]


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


def write_csv(path, result: np.ndarray) -> None:
    """Write a structured array as CSV in fmpy.util.write_csv's layout (quoted header)."""
    names = result.dtype.names
    cols = np.column_stack([result[n].astype(np.float64) for n in names])
    fmt = ["%.17g"] * len(names)
    header = ",".join(f'"{n}"' for n in names)
    np.savetxt(path, cols, fmt=fmt, delimiter=",", header=header, comments="")


def read_csv(path) -> np.ndarray:
    """Read a CSV written by :func:`write_csv` (or fmpy) into a structured array."""
    with open(path) as fh:
        names = [n.strip().strip('"') for n in fh.readline().strip().split(",")]
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    out = np.empty(len(data), dtype=[(n, np.float64) for n in names])
    for i, n in enumerate(names):
        out[n] = data[:, i]
    return out


def case_metrics(res: np.ndarray, case, metrics: dict, step: float) -> dict:
    """MAX / RMS error [um], control RMS / peak [V] and saturation count over the
    measured window ``[t_measure, t_stop)`` (whole periods for periodic runs)."""
    a = int(round(case.t_measure / step))
    n = len(res) - 1  # rows 0..N
    out = {"window_s": [case.t_measure, case.t_stop], "window_samples": n - a}
    if "error" in metrics:
        m, r = metrics["error"]
        e = res[m][a:n] - res[r][a:n]
        out["max_error_um"] = float(np.max(np.abs(e)))
        out["rms_error_um"] = float(np.sqrt(np.mean(e * e)))
        out["mean_error_um"] = float(np.mean(e))
    if "control" in metrics:
        # row k + 1 holds the command held over [t_k, t_k+1]: the window's commands
        u = res[metrics["control"]][a + 1:n + 1]
        out["u_rms_V"] = float(np.sqrt(np.mean(u * u)))
        out["u_peak_V"] = float(np.max(np.abs(u)))
    if "saturation" in metrics:
        s = res[metrics["saturation"]]
        out["saturation_count"] = int(s[n] - s[a])
        out["saturation_total"] = int(s[n])
    return out


def run_case(sc, case_index: int, fmus: dict, out_dir: str) -> dict:
    """Worker: run one case of the validated scenario ``sc`` (a :class:`Scenario`, or
    a path to load) through the FMUs, write its CSV, return its metrics."""
    import logging

    from .master import cosimulate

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


def _validate(path):
    sc = load_scenario(path)
    fmus = fmu_paths(build=True)
    check_against_fmus(sc, {m: str(p) for m, p in fmus.items()})
    return sc, {m: str(p) for m, p in fmus.items()}


def cmd_run(args) -> int:
    try:
        sc, fmus = _validate(args.scenario)
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.jobs < 1:
        print(f"error: --jobs = {args.jobs} must be >= 1", file=sys.stderr)
        return 2
    out_root = Path(args.out)
    final = out_root / sc.name
    tmp = out_root / f".{sc.name}.tmp-{os.getpid()}"
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        results = _run_cases(sc, fmus, tmp, args.jobs, not args.quiet)
        t_total = sum(r.get("wall_time_s", 0.0) for r in results)
        meta = _metadata(sc, results, args.jobs)
        meta["elapsed_s"] = time.perf_counter() - _T_START
        meta["sum_case_wall_time_s"] = t_total
        (tmp / "metrics.json").write_text(json.dumps(meta, indent=1))
        from .plots import make_plots
        from .report import write_report

        make_plots(tmp, meta)
        write_report(tmp)
        meta["elapsed_s"] = time.perf_counter() - _T_START
        (tmp / "metrics.json").write_text(json.dumps(meta, indent=1))
        write_report(tmp)
        old = out_root / f".{sc.name}.old-{os.getpid()}"
        if final.exists():
            final.rename(old)
        tmp.rename(final)
        if old.exists():
            shutil.rmtree(old)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    failed = [r["id"] for r in results if r["status"] != "ok"]
    print(f"{sc.name}: {len(results)} cases in {meta['elapsed_s']:.1f} s "
          f"({args.jobs} workers) -> {final}/report.md")
    if failed:
        print(f"{len(failed)} case(s) failed: {', '.join(failed)}", file=sys.stderr)
        return 3
    return 0


def _worker_init():
    """Worker processes end without interpreter finalisation.

    pythonfmu 0.7.0's binary intermittently corrupts the heap when a process that
    has run many FMU instances finalises ("corrupted double-linked list" after all
    results were delivered).  At exit the worker runs the FMU host's cleanup (free
    live instances, remove the extracted FMUs) and then leaves with ``os._exit``.
    """
    import atexit

    from . import fmi_host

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


def _run_cases(sc, fmus, tmp, jobs, bar):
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


def _metadata(sc, results, jobs):
    from .plant import PiezoAxisPlant

    return {
        "scenario": sc.name, "file": str(sc.path), "description": sc.description,
        "step_s": sc.step, "coupling": sc.coupling, "order": sc.order,
        "connections": [f"{a} -> {b}" for a, b in sc.connections],
        "metrics": sc.metrics, "jobs": jobs,
        "plant_defaults": PiezoAxisPlant.PARAM_DEFAULTS,
        "cases": results,
    }


def cmd_validate(args) -> int:
    try:
        sc, _ = _validate(args.scenario)
    except ScenarioError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    print(f"{args.scenario}: valid, {len(sc.cases)} cases")
    return 0


def cmd_report(args) -> int:
    from .report import write_report

    d = Path(args.results)
    if not (d / "metrics.json").is_file():
        print(f"error: {d / 'metrics.json'} does not exist", file=sys.stderr)
        return 2
    if args.plots:
        from .plots import make_plots

        make_plots(d, json.loads((d / "metrics.json").read_text()))
    p = write_report(d)
    print(p)
    return 0


_T_START = time.perf_counter()


def main(argv=None) -> int:
    global _T_START
    _T_START = time.perf_counter()
    ap = argparse.ArgumentParser(prog="nanopos", description="nanopos-fmu scenarios")
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run a scenario file")
    r.add_argument("scenario")
    r.add_argument("--out", default="results", help="results root (default: results)")
    r.add_argument("--jobs", type=int, default=2, help="worker processes (default: 2)")
    r.add_argument("--quiet", action="store_true", help="no progress bar")
    v = sub.add_parser("validate", help="validate a scenario file (exit 2 if invalid)")
    v.add_argument("scenario")
    p = sub.add_parser("report", help="regenerate report.md from <results>/metrics.json")
    p.add_argument("results")
    p.add_argument("--plots", action="store_true", help="also redraw the plots from the CSVs")
    args = ap.parse_args(argv)
    return {"run": cmd_run, "validate": cmd_validate, "report": cmd_report}[args.cmd](args)


def console_main():
    """The ``nanopos`` command: :func:`main`, then an exit that survives pythonfmu's
    exit handlers when FMU binaries were loaded in this process (``--jobs 1``)."""
    from .fmi_host import exit_process

    exit_process(main())


if __name__ == "__main__":
    console_main()
