"""``nanopos`` command line: run scenario files, regenerate reports.

    nanopos run scenarios/tracking.toml [--out results] [--jobs N] [--fmus native|fmi3]
    nanopos run scenarios/montecarlo.toml [--samples N] [--executor dask | --scheduler ADDR] [--resume]
    nanopos run scenarios/montecarlo.toml --scheduler tls://HOST:8786 --tls-ca-file ca.pem \
        --tls-cert client.pem --tls-key client.key
    nanopos validate scenarios/tracking.toml [--force]
    nanopos report results/tracking
    nanopos check scenarios/tracking.toml --reference checks/tracking [--junit FILE] [--update]

``run`` validates the whole scenario first (a bad file exits with code 2 and a
message naming file, key and value, before any output is touched), builds the
FMUs if they are missing or stale, runs the cases in worker processes (2 by
default) with a progress bar, and writes ``<out>/<scenario>/``: one CSV per
case, ``metrics.json``, the plots (PNG) and ``report.md``.  Everything is
written into a temporary folder beside it and renamed at the end, so an
existing results folder is replaced only by a complete one.

Exit codes: 0 all cases ran; 2 bad scenario or arguments, or a filesystem failure
(one line naming the path and the cause); 3 some case failed (an FMU error or
non-finite metrics) or diverged (its MAX error above the scan amplitude, or clamped in
more than 5 % of its measured steps): the results are still written, the status is in
metrics.json and the report; a run whose cases *all* failed goes to
``<out>/<scenario>.failed/`` when ``<out>/<scenario>/`` holds earlier results, which it
never replaces; 4 the Dask scheduler was lost mid-run (one line naming it; the finished
cases are in the journal, ``--resume`` continues); 130 / 143 interrupted by SIGINT /
SIGTERM (workers ended, no temporary folder left, earlier results kept; ``--resume``
continues; the run ends within 2 s of the signal, see :func:`_arm_deadline`); 1 any
other error.  A refused cluster (TLS asked for without certificates, a certificate file
missing or unreadable, a refused TLS handshake, a scheduler not reachable within
``--scheduler-timeout`` seconds) is exit 2 too, with one line naming the scheduler or file.
"""

from __future__ import annotations

import argparse
import os
import shutil
import sys
import time
from pathlib import Path

from .runner import fmu_paths
from .scenario import FMU_KINDS, ScenarioError, check_against_fmus, load_scenario
from .scenario_schema import error_lines

__all__ = ["main"]


def _validate(path, samples=None, force=False, kind=None):
    """The scenario and its FMUs; ``kind`` (``--fmus``) overrides the file's ``[run] fmus``."""
    sc = load_scenario(path, samples=samples, force=force)
    if kind is not None:
        sc.fmus = kind
    try:
        fmus = fmu_paths(build=True, kind=sc.fmus)
    except RuntimeError as exc:
        raise ScenarioError(path, "run.fmus", sc.fmus, str(exc)) from None
    check_against_fmus(sc, {m: str(p) for m, p in fmus.items()})
    return sc, {m: str(p) for m, p in fmus.items()}


class Terminated(BaseException):
    """SIGTERM, raised in the main thread so that every cleanup runs (exit 143)."""


def _on_sigterm(signum, frame):
    _arm_deadline(143, "terminated")
    raise Terminated()


def _on_sigint(signum, frame):
    _arm_deadline(130, "interrupted")
    raise KeyboardInterrupt()


#: after SIGINT / SIGTERM the run's own cleanup (workers killed, temporary folders removed)
#: has this long; then a watchdog thread does it the hard way and exits
DEADLINE_S = 1.2


def _arm_deadline(status: int, what: str):
    """Start (once) the watchdog that ends the process ``DEADLINE_S`` after a signal
    whatever the main thread is doing (waiting on a worker pool's threads, a Dask
    cluster's shutdown): every descendant process SIGKILLed, the run's temporary folders
    removed (the resume journal kept), the usual message, exit ``status``."""
    import threading

    if getattr(_arm_deadline, "armed", False) or not _AS_PROGRAM:
        return
    _arm_deadline.armed = True
    out = getattr(_arm_deadline, "out", "results")

    def fire():
        time.sleep(DEADLINE_S)
        from .campaign import remove_active_tmp
        from .executors import kill_descendants

        try:
            kill_descendants()
            remove_active_tmp()
            remove = getattr(_run_tmpdir, "remove_dir", None)
            if remove is not None:
                remove()
            if not getattr(_arm_deadline, "said", False):
                print(
                    f"\n{what}: earlier results kept; `--resume` continues from the journal in {out}",
                    file=sys.stderr,
                )
            sys.stderr.flush()
        finally:
            os._exit(status)

    threading.Thread(target=fire, name="nanopos-deadline", daemon=True).start()


def _run_tmpdir():
    """Extracted FMUs of this process and of its workers go into ``<TMPDIR>/nanopos-<pid>``
    (removed at exit; one left by a killed process is removed by the next run)."""
    import atexit
    import tempfile

    from .campaign import clean_stale

    if getattr(_run_tmpdir, "dir", None) is not None:
        return _run_tmpdir.dir
    base = Path(tempfile.gettempdir())
    clean_stale(base, _STALE_TMP)
    d = base / f"nanopos-{os.getpid()}"
    d.mkdir(exist_ok=True)
    tempfile.tempdir = str(d)
    os.environ["TMPDIR"] = str(d)  # spawned workers inherit it
    _run_tmpdir.dir = d

    def _remove():
        from ..cosim import fmi_host

        fmi_host._cleanup()
        shutil.rmtree(d, ignore_errors=True)

    atexit.register(_remove)
    _run_tmpdir.remove = _remove
    _run_tmpdir.remove_dir = lambda: shutil.rmtree(d, ignore_errors=True)
    return d


def cmd_run(args) -> int:
    import signal

    if args.jobs < 1:
        print(f"error: --jobs = {args.jobs} must be >= 1", file=sys.stderr)
        return 2
    _run_tmpdir()
    _arm_deadline.out = args.out
    main = _main_thread()
    prev = signal.signal(signal.SIGTERM, _on_sigterm) if main else None
    prev_int = signal.signal(signal.SIGINT, _on_sigint) if main else None
    try:
        return _run(args)
    except KeyboardInterrupt:
        _end_workers()
        _arm_deadline.said = True
        print(
            f"\ninterrupted: earlier results kept; `--resume` continues from the journal in {args.out}",
            file=sys.stderr,
        )
        return 130
    except Terminated:
        _end_workers()
        _arm_deadline.said = True
        print(
            f"terminated: earlier results kept; `--resume` continues from the journal in {args.out}",
            file=sys.stderr,
        )
        return 143
    finally:
        if prev is not None:
            signal.signal(signal.SIGTERM, prev)
        if prev_int is not None:
            signal.signal(signal.SIGINT, prev_int)


def _end_workers():
    """After an interrupt: no worker process outlives the run (the executors' close
    killed theirs; this catches one being spawned at that moment, Dask's nannies)."""
    from .executors import kill_descendants, resource_tracker_pid

    if _AS_PROGRAM:  # never from main() called in another program (its own children are its own)
        kill_descendants(keep=[resource_tracker_pid()])


def _run(args) -> int:
    from .campaign import ResumeError, run_scenario
    from .cluster_security import EXIT_CLUSTER, ClusterError, TlsFiles, cluster_security, plain_tcp_warning
    from .executors import SchedulerLost

    try:
        sc, fmus = _validate(args.scenario, args.samples, args.force, args.fmus)
    except ScenarioError as exc:
        print("\n".join(error_lines(exc)), file=sys.stderr)
        return 2
    executor = "dask" if args.scheduler else args.executor
    try:
        security = cluster_security(
            args.scheduler, executor, TlsFiles(args.tls_ca_file, args.tls_cert, args.tls_key)
        )
    except ClusterError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_CLUSTER
    if args.scheduler and (warning := plain_tcp_warning(args.scheduler)):
        print(warning, file=sys.stderr)
    try:
        final, results, meta = run_scenario(
            sc,
            fmus,
            Path(args.out),
            executor=executor,
            jobs=args.jobs,
            scheduler=args.scheduler,
            traces=True if args.traces else None,
            resume=args.resume,
            bar=not args.quiet,
            t_start=_T_START,
            security=security,
            connect_timeout=args.scheduler_timeout,
        )
    except ResumeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except ClusterError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_CLUSTER
    except SchedulerLost as exc:
        print(
            f"error: {exc}; the finished cases are kept in the journal in {args.out}, `--resume` continues",
            file=sys.stderr,
        )
        return 4
    print(
        f"{sc.name}: {len(results)} cases on the {sc.fmus} FMUs in {meta['elapsed_s']:.1f} s "
        f"({meta['jobs']} workers, {meta['executor']}) -> {final}/report.md"
    )
    bad = False
    if hasattr(results, "column"):  # a Monte-Carlo run's cases, by column (campaign.CaseRows)
        pairs = list(zip(results.column("id"), results.column("status"), strict=True))
    else:
        pairs = [(r["id"], r["status"]) for r in results]
    for status, what in (
        ("failed", "failed"),
        ("diverged", "diverged (error above the scan amplitude or clamped in > 5 % of the measured steps)"),
    ):
        ids = [cid for cid, st in pairs if st == status]
        if ids:
            bad = True
            shown = ", ".join(ids[:20]) + (f", ... ({len(ids) - 20} more)" if len(ids) > 20 else "")
            print(f"{len(ids)} case(s) {what}: {shown}", file=sys.stderr)
    if final.name.endswith(".failed"):
        print(
            f"every case failed: the earlier complete results in {final.parent / sc.name} are kept; "
            f"this run is in {final}",
            file=sys.stderr,
        )
    return 3 if bad else 0


def _main_thread():
    import threading

    return threading.current_thread() is threading.main_thread()


def cmd_validate(args) -> int:
    from .scenario import LIMITS

    try:
        sc, _ = _validate(args.scenario, args.samples, args.force)
    except ScenarioError as exc:
        print("\n".join(error_lines(exc)), file=sys.stderr)
        return 2
    print(
        f"{args.scenario}: valid, {len(sc.cases)} cases, {sc.total_steps} steps "
        f"(limits: {LIMITS['cases']} cases, {LIMITS['steps_per_case']} steps per case, "
        f"{LIMITS['total_steps']} steps in all)"
    )
    return 0


def cmd_report(args) -> int:
    from .montecarlo import write_report
    from .results import MetricsError, load_metrics

    d = Path(args.results)
    if not (d / "metrics.json").is_file():
        print(f"error: {d / 'metrics.json'} does not exist", file=sys.stderr)
        return 2
    try:
        meta = load_metrics(d)
    except MetricsError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.plots:
        from .montecarlo import make_plots

        missing = [c["csv"] for c in meta["cases"] if c.get("csv") and not (d / c["csv"]).is_file()]
        if missing:
            print(
                f"error: {d}: {len(missing)} trace CSV(s) of metrics.json missing (first: {missing[0]}): "
                "cannot redraw the plots; rerun the scenario",
                file=sys.stderr,
            )
            return 2
        make_plots(d, meta)
    try:
        p = write_report(d)
    except (KeyError, TypeError, ValueError) as exc:
        print(f"error: {d / 'metrics.json'}: cannot report: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 2
    print(p)
    return 0


_T_START = time.perf_counter()
_AS_PROGRAM = False  # True in the `nanopos` command (console_main): the process is the run's own


_STALE_TMP = __import__("re").compile(r"^nanopos-(?P<pid>\d+)$")


def main(argv=None) -> int:
    """The command line; a filesystem failure (OSError) exits 2 with one line naming
    the path and the cause."""
    try:
        return _main(argv)
    except RecursionError:  # a guard: the scenario loader refuses deep nesting by itself
        print("error: input nested too deeply to process (RecursionError)", file=sys.stderr)
        return 2
    except OSError as exc:
        where = exc.filename if exc.filename is not None else ""
        cause = exc.strerror or str(exc)
        extra = f" -> {exc.filename2}" if getattr(exc, "filename2", None) else ""
        print(f"error: {where}{extra}: {cause}" if where else f"error: {cause}", file=sys.stderr)
        return 2


def _main(argv=None) -> int:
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
    r.add_argument(
        "--samples", type=int, help="Monte-Carlo: number of samples (overrides montecarlo.samples)"
    )
    r.add_argument(
        "--executor",
        choices=["local", "dask"],
        default="local",
        help="local process pool (default) or a Dask LocalCluster of --jobs worker processes",
    )
    r.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="submit to the Dask cluster at ADDRESS (e.g. tls://10.0.0.5:8786, tcp://127.0.0.1:8786)",
    )
    r.add_argument(
        "--tls-ca-file",
        metavar="PEM",
        help="TLS: the CA certificate of the cluster (as dask scheduler/worker --tls-ca-file)",
    )
    r.add_argument("--tls-cert", metavar="PEM", help="TLS: this client's certificate (may hold its key)")
    r.add_argument("--tls-key", metavar="PEM", help="TLS: this client's private key")
    r.add_argument(
        "--scheduler-timeout",
        metavar="SECONDS",
        type=float,
        default=None,
        help="seconds to wait for the scheduler (default: 20)",
    )
    r.add_argument(
        "--traces",
        action="store_true",
        help="write every case's CSV (default: sweeps all, Monte-Carlo worst and median only)",
    )
    r.add_argument(
        "--resume",
        action="store_true",
        help="compute only the cases an interrupted run of this scenario did not finish",
    )
    r.add_argument("--force", action="store_true", help="run a scenario beyond the documented limits")
    r.add_argument(
        "--fmus",
        choices=FMU_KINDS,
        default=None,
        help="the kind of FMU to run on (default: the scenario's [run] fmus, else pythonfmu)",
    )
    v = sub.add_parser("validate", help="validate a scenario file (exit 2 if invalid)")
    v.add_argument("scenario")
    v.add_argument("--samples", type=int, help="Monte-Carlo: number of samples")
    v.add_argument("--force", action="store_true", help="accept a scenario beyond the documented limits")
    p = sub.add_parser("report", help="regenerate report.md from <results>/metrics.json")
    p.add_argument("results")
    p.add_argument("--plots", action="store_true", help="also redraw the plots from the CSVs")
    _check_parser(sub)
    sub.add_parser(
        "tune", help="tune every controller with the same optimiser and budget (nanopos tune --help)"
    )
    args = ap.parse_args(argv)
    cmds = {"run": cmd_run, "validate": cmd_validate, "report": cmd_report, "check": cmd_check}
    return cmds[args.cmd](args)


def _check_parser(sub):
    c = sub.add_parser(
        "check",
        help="compare a scenario's run with a reference run (docs/check.md); "
        "exit 0 all hold, 1 a check fails, 2 bad input",
    )
    c.add_argument("scenario")
    c.add_argument("--reference", required=True, metavar="DIR", help="the reference run (--update writes it)")
    c.add_argument("--results", metavar="DIR", help="check this earlier run instead of running the scenario")
    c.add_argument("--update", action="store_true", help="write the reference run into --reference DIR")
    c.add_argument("--junit", metavar="FILE", help="also write a JUnit XML file (one testcase per case)")
    c.add_argument(
        "--fmus",
        metavar="KIND",
        help="pythonfmu (default), native (build/fmus/native), fmi3 (build/fmus/fmi3) or a folder of FMUs",
    )
    c.add_argument(
        "--out",
        default="results/check",
        help="results root of the run (default: results/check, beside nanopos run's results)",
    )
    c.add_argument("--jobs", type=int, default=2, help="worker processes (default: 2)")
    c.add_argument("--no-plots", action="store_true", help="no PNG per failing case")
    c.add_argument("--quiet", action="store_true", help="no progress bar")


def cmd_check(args) -> int:
    from .check import cmd_check as _cmd_check

    return _cmd_check(args)


def console_main():
    """The ``nanopos`` command: :func:`main`, then an exit that survives pythonfmu's
    exit handlers when FMU binaries were loaded in this process (``--jobs 1``); the
    extracted FMUs are removed first (the exit may skip the atexit handlers)."""
    from ..cosim.fmi_host import exit_process

    global _AS_PROGRAM
    _AS_PROGRAM = True
    try:
        rc = main()
    except KeyboardInterrupt:  # outside a run (e.g. while building the FMUs)
        rc = 130
    remove = getattr(_run_tmpdir, "remove", None)
    if remove is not None:
        remove()
    exit_process(rc)  # after an interrupt the watchdog (_arm_deadline) bounds this exit too


if __name__ == "__main__":
    console_main()
