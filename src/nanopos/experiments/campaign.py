"""One ``nanopos run``: cases through an executor, a resume journal, the results folder.

:func:`run_scenario` runs the cases not yet done, recording each finished case in a
journal ``<out>/.<name>.resume/`` (one JSON line per case, the trace CSVs beside it),
so that ``--resume`` after an interrupt computes only the missing cases.  At the end
it writes ``<out>/.<name>.tmp-<pid>/`` (``cases.parquet``, ``metrics.json``, CSVs,
plots, ``report.md``), renames it to ``<out>/<name>/`` (an earlier results folder is
replaced only by a complete one) and removes the journal.  On an interrupt the
temporary folder is removed and the journal kept.  Temporary folders left by a
process that no longer exists (a SIGKILL) are removed by the next run.

Traces: every case's CSV for a sweep (its plots read them) or with ``traces=True``;
for a Monte-Carlo run only the worst and the median case (by MAX error) of each
configuration, re-run with traces after the campaign (a case's result depends on the
case alone, so the re-run must reproduce its metrics exactly; a difference is an error).
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import os
import re
import shutil
import time
from pathlib import Path

from .executors import case_context, make_executor
from .publish import publish, with_path
from .records import CaseRecord, classify
from .results import write_cases_table, write_csv

__all__ = ["run_scenario", "ResumeError", "clean_stale", "pid_alive", "select_traced", "remove_active_tmp"]

_STALE = re.compile(r"^\.(?P<name>.+)\.(tmp|old)-(?P<pid>\d+)$")


_ACTIVE_TMP: set = set()  # the temporary results folders of the runs in progress in this process


def remove_active_tmp():
    """Remove the temporary results folders of the runs in progress (an interrupt's
    watchdog, which cannot wait for the run's own ``finally``); journals are kept."""
    for p in list(_ACTIVE_TMP):
        shutil.rmtree(p, ignore_errors=True)


class ResumeError(RuntimeError):
    """``--resume`` with a journal of another scenario, or a run already in progress."""


def pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def clean_stale(root: Path, pattern=_STALE) -> list[Path]:
    """Remove ``root``'s entries matching ``pattern`` (group ``pid``) whose process is gone."""
    removed = []
    try:
        entries = list(Path(root).iterdir())
    except OSError:
        return removed
    for p in entries:
        m = pattern.match(p.name)
        if m and int(m.group("pid")) != os.getpid() and not pid_alive(int(m.group("pid"))):
            shutil.rmtree(p, ignore_errors=True)
            removed.append(p)
    return removed


def _fingerprint(sc, fmus, traces) -> str:
    h = hashlib.sha256()
    h.update(Path(sc.path).read_bytes())
    h.update(
        json.dumps(
            {"samples": (sc.montecarlo or {}).get("samples"), "n": len(sc.cases), "traces": traces}
        ).encode()
    )
    for m, p in sorted(fmus.items()):
        st = Path(p).stat()
        h.update(f"{m}:{st.st_size}:{st.st_mtime_ns}".encode())
    return h.hexdigest()


class Journal:
    """The finished cases of a run, one JSON line each, and their trace CSVs."""

    def __init__(self, root: Path, name: str, fingerprint: str, resume: bool):
        self.dir = root / f".{name}.resume"
        self.traces = self.dir / "traces"
        self.done: dict[int, dict] = {}
        fresh = not resume or not (self.dir / "journal.jsonl").is_file()
        self.discarded = 0  # cases of an interrupted run that a run without --resume drops
        if not resume and (self.dir / "journal.jsonl").is_file():
            self.discarded = max(0, len((self.dir / "journal.jsonl").read_text().splitlines()) - 1)
        if resume and not fresh:
            lines = (self.dir / "journal.jsonl").read_text().splitlines()
            head = json.loads(lines[0]) if lines else {}
            if head.get("fingerprint") != fingerprint:
                raise ResumeError(
                    f"{self.dir}: the journal is of another version of the scenario, its "
                    "sample count or the FMUs; run without --resume to start again"
                )
            for ln in lines[1:]:
                try:
                    rec = json.loads(ln)
                except json.JSONDecodeError:  # the line a kill cut short
                    continue
                self.done[int(rec["index"])] = rec["info"]
        self.dir.mkdir(parents=True, exist_ok=True)
        self._lock = open(self.dir / "lock", "w")
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock.close()
            raise ResumeError(f"{self.dir}: another run of this scenario is in progress") from None
        if fresh:
            shutil.rmtree(self.traces, ignore_errors=True)
            (self.dir / "journal.jsonl").write_text(json.dumps({"fingerprint": fingerprint}) + "\n")
        self.traces.mkdir(exist_ok=True)
        self._fh = open(self.dir / "journal.jsonl", "a")

    def add(self, i, info, trace):
        where = self.dir / "journal.jsonl"
        try:
            if trace is not None:
                where = self.traces / info["csv"]
                write_csv(where, trace)
                where = self.dir / "journal.jsonl"
            self._fh.write(json.dumps({"index": i, "info": info}) + "\n")
            self._fh.flush()
        except OSError as exc:
            raise with_path(exc, where) from None
        self.done[i] = info

    def close(self):
        self._fh.close()
        self._lock.close()

    def remove(self):
        self.close()
        shutil.rmtree(self.dir, ignore_errors=True)


def select_traced(results: list) -> dict:
    """Monte-Carlo: {config: {"worst": index, "median": index}} by MAX error over the
    configuration's ok cases."""
    by = {}
    for i, r in enumerate(results):
        if r.get("status") == "ok" and r.get("max_error_um") is not None:
            by.setdefault(r.get("config", r["group"]), []).append(i)
    out = {}
    for cfg, idx in by.items():
        idx = sorted(idx, key=lambda i: (results[i]["max_error_um"], i))
        out[cfg] = {"worst": idx[-1], "median": idx[(len(idx) - 1) // 2]}
    return out


_COMPARE = ("max_error_um", "rms_error_um", "mean_error_um", "u_rms_V", "u_peak_V", "saturation_count")


def run_scenario(
    sc,
    fmus,
    out_root,
    *,
    executor="local",
    jobs=2,
    scheduler=None,
    traces=None,
    resume=False,
    bar=True,
    on_executor=None,
    on_result=None,
    t_start=None,
    report=True,
    extra_meta=None,
    security=None,
    connect_timeout=None,
):
    """Run ``sc`` into ``out_root/<name>/``; returns ``(folder, results, meta)``.

    Each finished case is classified (:func:`.records.classify`: ``"diverged"`` where its
    error exceeds the scan amplitude or it is clamped in more than 5 % of its measured
    steps).  ``report=False``: no plots and no report.md (``nanopos check``);
    ``extra_meta``: keys added to metrics.json.  A run whose cases all failed does not
    replace an earlier results folder: it goes to ``out_root/<name>.failed/`` instead
    (``folder`` says where).  ``security`` (a :class:`distributed.security.Security`, see
    :mod:`.cluster_security`) and ``connect_timeout`` (seconds) go to the Dask executor."""
    from .cluster_security import CONNECT_TIMEOUT_S

    dask_opts = {"security": security, "timeout": connect_timeout or CONNECT_TIMEOUT_S}
    from tqdm import tqdm

    from .own_fmu import add_user_fmus
    from .runner import metadata

    fmus = add_user_fmus(sc, fmus)  # own-FMU hook (issue 26): the user FMUs ride along (Dask ships them)
    t_start = time.perf_counter() if t_start is None else t_start
    out_root = Path(out_root)
    out_root.mkdir(parents=True, exist_ok=True)
    clean_stale(out_root)
    mc = sc.montecarlo is not None
    all_traces = (not mc) if traces is None else bool(traces)
    journal = Journal(out_root, sc.name, _fingerprint(sc, fmus, all_traces), resume)
    if journal.discarded:
        import sys

        print(
            f"note: {journal.discarded} case(s) of an interrupted run in {journal.dir} discarded "
            "(--resume continues such a run)",
            file=sys.stderr,
        )
    n = len(sc.cases)
    ctx = case_context(sc)
    todo = {i: sc.cases[i] for i in range(n) if i not in journal.done}
    tmp = out_root / f".{sc.name}.tmp-{os.getpid()}"
    _ACTIVE_TMP.add(tmp)
    ex = None
    ok = False
    workers = jobs
    where = journal.dir
    try:
        pb = tqdm(total=n, initial=n - len(todo), desc=sc.name, unit="case", disable=not bar)

        def done(i, info, trace):
            info = classify(info)
            journal.add(i, info, trace)
            pb.update()
            if on_result is not None:
                on_result(i, info, trace, ex)

        try:
            if todo:
                ex = make_executor(executor, fmus, jobs, scheduler, **dask_opts)
                if scheduler:  # the cluster's size, not --jobs
                    workers = len(ex.client.scheduler_info().get("workers", {}))
                if on_executor is not None:
                    on_executor(ex)
                ex.run(ctx, todo, all_traces, done)
        finally:
            pb.close()
        results = [journal.done[i] for i in range(n)]
        traced = {}
        if mc and not all_traces:
            traced = select_traced(results)
            want = sorted({i for d in traced.values() for i in d.values()})
            rerun = {}
            if want:
                if ex is None:
                    ex = make_executor(executor, fmus, jobs, scheduler, **dask_opts)

                def keep(i, info, trace):
                    rerun[i] = (info, trace)

                ex.run(ctx, {i: sc.cases[i] for i in want}, True, keep)
            for i, (info, trace) in rerun.items():
                diff = [k for k in _COMPARE if results[i].get(k) != info.get(k)]
                if diff:
                    raise RuntimeError(
                        f"case {results[i]['id']}: its re-run with traces differs in {diff}: "
                        "the case is not reproducible"
                    )
                write_csv(journal.traces / info["csv"], trace)
                results[i] = dict(results[i], csv=info["csv"])
        if ex is not None:
            ex.close()
            ex = None
        results = [CaseRecord.from_dict(classify(r), f"case {i}").to_dict() for i, r in enumerate(results)]
        where = tmp
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
        for r in results:
            if r.get("csv"):
                os.replace(journal.traces / r["csv"], tmp / r["csv"])
        meta = metadata(sc, results, workers)
        meta["executor"] = "dask" if (executor == "dask" or scheduler) else "local"
        if scheduler:
            meta["scheduler"] = scheduler
        meta["cases_file"] = "cases.parquet"
        drawn = (sc.montecarlo or {}).get("names", [])
        write_cases_table(
            tmp / "cases.parquet",
            results,
            drawn,
            {"scenario": sc.name, "seed": (sc.montecarlo or {}).get("seed")},
        )
        if mc:
            m = sc.montecarlo
            meta["montecarlo"] = {
                "samples": m["samples"],
                "seed": m["seed"],
                "draw": m["draw"],
                "names": m["names"],
                "correlation": m["correlation"],
                "groups": m["groups"],
                "cases_file": "cases.parquet",
                "n_cases": n,
                "n_failed": sum(r["status"] == "failed" for r in results),
                "n_diverged": sum(r["status"] == "diverged" for r in results),
                "traced": {cfg: {k: results[i]["id"] for k, i in d.items()} for cfg, d in traced.items()},
            }
            keep_ids = {results[i]["id"] for d in traced.values() for i in d.values()}
            meta["cases"] = [r for r in results if r["id"] in keep_ids or r["status"] != "ok" or r.get("csv")]
        meta["sum_case_wall_time_s"] = sum(r.get("wall_time_s", 0.0) for r in results)
        meta.update(extra_meta or {})
        meta["elapsed_s"] = time.perf_counter() - t_start
        (tmp / "metrics.json").write_text(json.dumps(meta, indent=1))
        if report:
            from .montecarlo import make_plots, write_report

            make_plots(tmp, meta)
            meta["elapsed_s"] = time.perf_counter() - t_start
            (tmp / "metrics.json").write_text(json.dumps(meta, indent=1))
            write_report(tmp)
        final = out_root / sc.name
        if results and all(r["status"] == "failed" for r in results) and final.exists():
            final = out_root / f"{sc.name}.failed"  # never a failed run over complete results
        publish(tmp, final)
        ok = True
        return final, results, meta
    except OSError as exc:  # a full disk or a file size limit names no file: the folder
        raise with_path(exc, where) from None
    finally:
        if ex is not None:
            ex.close(kill=True)
        shutil.rmtree(tmp, ignore_errors=True)
        _ACTIVE_TMP.discard(tmp)
        if ok:
            journal.remove()
        else:
            journal.close()
