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
import os
import shutil
import sys
import time
from pathlib import Path

from .runner import fmu_paths, metadata, run_cases
from .scenario import ScenarioError, check_against_fmus, load_scenario

__all__ = ["main"]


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
        results = run_cases(sc, fmus, tmp, args.jobs, not args.quiet)
        t_total = sum(r.get("wall_time_s", 0.0) for r in results)
        meta = metadata(sc, results, args.jobs)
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
    argv = sys.argv[1:] if argv is None else list(argv)
    if argv[:1] == ["tune"]:  # its own options: nanopos.experiments.tune
        from .tune import main as tune_main

        return tune_main(argv[1:])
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
    sub.add_parser("tune", help="tune every controller with the same optimiser and budget "
                   "(nanopos tune --help)")
    args = ap.parse_args(argv)
    return {"run": cmd_run, "validate": cmd_validate, "report": cmd_report}[args.cmd](args)


def console_main():
    """The ``nanopos`` command: :func:`main`, then an exit that survives pythonfmu's
    exit handlers when FMU binaries were loaded in this process (``--jobs 1``)."""
    from ..cosim.fmi_host import exit_process

    exit_process(main())


if __name__ == "__main__":
    console_main()
