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
from collections.abc import Sequence
from pathlib import Path

from .executors import CaseSet, case_context, make_executor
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
    """The finished cases of a run, one JSON line each, and their trace CSVs; the cases'
    rows of ``cases.parquet`` streamed beside them (``parts/``, one Parquet file per
    :attr:`FLUSH` cases, :func:`.results.cases_table`), so that the parent holds no
    per-case record: ``done`` is the set of finished case indices, ``kept`` the records
    the run still needs whole (every case with ``keep_all``, else the cases that are not
    ``ok``)."""

    FLUSH = 2000  # cases per part

    def __init__(self, root: Path, name: str, fingerprint: str, resume: bool, keep_all: bool = True):
        self.dir = root / f".{name}.resume"
        self.traces = self.dir / "traces"
        self.parts = self.dir / "parts"
        self.keep_all = keep_all
        self.done: set[int] = set()
        self.kept: dict[int, dict] = {}
        self._buf: list[tuple[int, dict]] = []
        self._n_parts = 0
        fresh = not resume or not (self.dir / "journal.jsonl").is_file()
        self.discarded = 0  # cases of an interrupted run that a run without --resume drops
        if not resume and (self.dir / "journal.jsonl").is_file():
            with open(self.dir / "journal.jsonl") as fh:
                self.discarded = max(0, sum(1 for _ in fh) - 1)
        if resume and not fresh:
            with open(self.dir / "journal.jsonl") as fh:
                head = fh.readline()
                head = json.loads(head) if head.strip() else {}
                if head.get("fingerprint") != fingerprint:
                    raise ResumeError(
                        f"{self.dir}: the journal is of another version of the scenario, its "
                        "sample count or the FMUs; run without --resume to start again"
                    )
                in_parts = self._part_cases()
                for ln in fh:
                    try:
                        rec = json.loads(ln)
                    except json.JSONDecodeError:  # the line a kill cut short
                        continue
                    i = int(rec["index"])
                    self._note(i, rec["info"], buffer=i not in in_parts)
        self.dir.mkdir(parents=True, exist_ok=True)
        self._lock = open(self.dir / "lock", "w")
        try:
            fcntl.flock(self._lock, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            self._lock.close()
            raise ResumeError(f"{self.dir}: another run of this scenario is in progress") from None
        if fresh:
            shutil.rmtree(self.traces, ignore_errors=True)
            shutil.rmtree(self.parts, ignore_errors=True)
            (self.dir / "journal.jsonl").write_text(json.dumps({"fingerprint": fingerprint}) + "\n")
        self.traces.mkdir(exist_ok=True)
        self.parts.mkdir(exist_ok=True)
        self._fh = open(self.dir / "journal.jsonl", "a")

    def _part_cases(self) -> set:
        """The case indices in the parts written so far (a part is renamed into place
        whole, so a kill leaves none half written)."""
        import pyarrow.parquet as pq

        out = set()
        for p in sorted(self.parts.glob("part-*.parquet")) if self.parts.is_dir() else []:
            out.update(pq.read_table(p, columns=["case"]).column("case").to_pylist())
        return out

    def _note(self, i, info, buffer=True):
        self.done.add(i)
        if self.keep_all or info.get("status") != "ok":
            self.kept[i] = info
        if buffer:
            self._buf.append((i, info))

    def add(self, i, info, trace):
        where = self.dir / "journal.jsonl"
        try:
            if trace is not None:
                where = self.traces / info["csv"]
                write_csv(where, trace)
                where = self.dir / "journal.jsonl"
            self._fh.write(json.dumps({"index": i, "info": info}) + "\n")
            self._fh.flush()
            self._note(i, info)
            if len(self._buf) >= self.FLUSH:
                where = self.parts
                self.flush()
        except OSError as exc:
            raise with_path(exc, where) from None

    def flush(self):
        """Write the buffered cases' rows as one part (normalised records, case order)."""
        if not self._buf:
            return
        import pyarrow.parquet as pq

        from .results import cases_table

        self._buf.sort(key=lambda x: x[0])
        rows = [CaseRecord.from_dict(classify(r), f"case {i}").to_dict() for i, r in self._buf]
        table = cases_table(rows, [i for i, _ in self._buf])
        name = f"part-{os.getpid()}-{self._n_parts:06d}.parquet"
        while (self.parts / name).exists():  # a part of an earlier run (a resume) is kept
            self._n_parts += 1
            name = f"part-{os.getpid()}-{self._n_parts:06d}.parquet"
        tmp = self.parts / (name + ".tmp")
        pq.write_table(table, str(tmp))
        os.replace(tmp, self.parts / name)
        self._n_parts += 1
        self._buf = []

    def table(self):
        """Every finished case's row of ``cases.parquet``, in case order (the parts merged)."""
        import pyarrow.parquet as pq

        from .results import merge_cases_tables

        self.flush()
        return merge_cases_tables([pq.read_table(p) for p in sorted(self.parts.glob("part-*.parquet"))])

    def infos(self, wanted) -> dict:
        """The journalled records of the cases ``wanted`` (read back from the journal)."""
        wanted = set(wanted)
        out = {i: self.kept[i] for i in wanted if i in self.kept}
        if len(out) == len(wanted):
            return out
        with open(self.dir / "journal.jsonl") as fh:
            fh.readline()
            for ln in fh:
                try:
                    rec = json.loads(ln)
                except json.JSONDecodeError:
                    continue
                i = int(rec["index"])
                if i in wanted and i not in out:
                    out[i] = rec["info"]
        return out

    def close(self):
        self._fh.close()
        self._lock.close()

    def remove(self):
        self.close()
        shutil.rmtree(self.dir, ignore_errors=True)


class CaseRows(Sequence):
    """The cases of a finished run as records (:meth:`.records.CaseRecord.from_row` of the
    rows of ``cases.parquet``, with ``drawn`` and ``config`` of a Monte-Carlo case),
    made when asked for: what :func:`run_scenario` returns for a Monte-Carlo study,
    whose records it does not hold.  ``column(name)``: one column as a list."""

    def __init__(self, table, drawn: list, kept: dict | None = None):
        self._t, self._drawn, self._kept = table, list(drawn), kept or {}

    def __len__(self):
        return self._t.num_rows

    def column(self, name) -> list:
        return self._t.column(name).to_pylist()

    def _record(self, i, row):
        if i in self._kept:
            return self._kept[i]
        d = CaseRecord.from_row(row).to_dict()
        if self._drawn:
            d["drawn"] = {
                k: d["params"].get(k.split(".", 1)[0], {}).get(k.split(".", 1)[1]) for k in self._drawn
            }
        if "_" in d["id"]:
            d["config"] = d["id"].split("_", 1)[1]
        return d

    def __getitem__(self, k):
        if isinstance(k, slice):
            idx = range(*k.indices(len(self)))
            return [self._record(i, r) for i, r in zip(idx, self._t.take(list(idx)).to_pylist(), strict=True)]
        if k < 0:
            k += len(self)
        if not 0 <= k < len(self):
            raise IndexError(k)
        return self._record(k, self._t.slice(k, 1).to_pylist()[0])

    def __iter__(self):
        for a in range(0, len(self), 4096):
            yield from self[a : a + 4096]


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


def select_traced_table(table) -> dict:
    """:func:`select_traced` over a ``cases.parquet`` table (a Monte-Carlo case's
    configuration is its id after the sample prefix)."""
    ids = table.column("id").to_pylist()
    status = table.column("status").to_pylist()
    err = (
        table.column("max_error_um").to_pylist()
        if "max_error_um" in table.column_names
        else [None] * len(ids)
    )
    group = table.column("group").to_pylist()
    by = {}
    for i, (cid, st, e) in enumerate(zip(ids, status, err, strict=True)):
        if st == "ok" and e is not None:
            by.setdefault(cid.split("_", 1)[1] if "_" in cid else group[i], []).append(i)
    out = {}
    for cfg, idx in by.items():
        idx = sorted(idx, key=lambda i: (err[i], i))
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

    fmus = add_user_fmus(sc, fmus)  # own-FMU hook: the user FMUs ride along (Dask ships them)
    t_start = time.perf_counter() if t_start is None else t_start
    out_root = Path(out_root)
    out_root.mkdir(parents=True, exist_ok=True)
    clean_stale(out_root)
    mc = sc.montecarlo is not None
    all_traces = (not mc) if traces is None else bool(traces)
    journal = Journal(out_root, sc.name, _fingerprint(sc, fmus, all_traces), resume, keep_all=not mc)
    if journal.discarded:
        import sys

        print(
            f"note: {journal.discarded} case(s) of an interrupted run in {journal.dir} discarded "
            "(--resume continues such a run)",
            file=sys.stderr,
        )
    n = len(sc.cases)
    ctx = case_context(sc)
    todo = CaseSet(sc.cases, (i for i in range(n) if i not in journal.done))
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
        table = journal.table()  # every case's row, in case order (streamed parts merged)
        if table.num_rows != n:
            raise RuntimeError(f"{journal.dir}: {table.num_rows} cases journalled, {n} expected")
        status = table.column("status").to_pylist()
        traced = {}
        csv_of = {}  # case -> its trace CSV (a Monte-Carlo run's traced cases)
        if mc and not all_traces:
            traced = select_traced_table(table)
            want = sorted({i for d in traced.values() for i in d.values()})
            rerun = {}
            if want:
                if ex is None:
                    ex = make_executor(executor, fmus, jobs, scheduler, **dask_opts)

                def keep(i, info, trace):
                    rerun[i] = (info, trace)

                ex.run(ctx, CaseSet(sc.cases, want), True, keep)
            rows = dict(zip(want, table.take(want).to_pylist(), strict=True)) if want else {}
            for i, (info, trace) in rerun.items():
                diff = [k for k in _COMPARE if rows[i].get(k) != info.get(k)]
                if diff:
                    raise RuntimeError(
                        f"case {rows[i]['id']}: its re-run with traces differs in {diff}: "
                        "the case is not reproducible"
                    )
                write_csv(journal.traces / info["csv"], trace)
                csv_of[i] = info["csv"]
        if ex is not None:
            ex.close()
            ex = None
        if csv_of:  # the traced cases' csv column
            import pyarrow as pa

            csv = table.column("csv").to_pylist()
            for i, name in csv_of.items():
                csv[i] = name
            table = table.set_column(table.column_names.index("csv"), "csv", pa.array(csv, pa.string()))
        csvs = table.column("csv").to_pylist()
        keep_ids = {i for d in traced.values() for i in d.values()}
        # the records kept whole: a sweep's every case; a Monte-Carlo run's traced, not ok or traced
        need = [i for i in range(n) if not mc or i in keep_ids or status[i] != "ok" or csvs[i]]
        norm = {}
        for i, r in journal.infos(need).items():
            norm[i] = CaseRecord.from_dict(classify(r), f"case {i}").to_dict()
            if i in csv_of:
                norm[i]["csv"] = csv_of[i]
        drawn = (sc.montecarlo or {}).get("names", [])
        results = [norm[i] for i in range(n)] if not mc else CaseRows(table, drawn, norm)
        where = tmp
        if tmp.exists():
            shutil.rmtree(tmp)
        tmp.mkdir()
        for name in csvs:
            if name:
                os.replace(journal.traces / name, tmp / name)
        meta = metadata(sc, results if not mc else [], workers)
        meta["executor"] = "dask" if (executor == "dask" or scheduler) else "local"
        if scheduler:
            meta["scheduler"] = scheduler
        meta["cases_file"] = "cases.parquet"
        write_cases_table(
            tmp / "cases.parquet",
            table,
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
                "n_failed": status.count("failed"),
                "n_diverged": status.count("diverged"),
                "traced": {
                    cfg: {k: table.column("id")[i].as_py() for k, i in d.items()} for cfg, d in traced.items()
                },
            }
            meta["cases"] = [norm[i] for i in need]
        wall = table.column("wall_time_s").to_pylist()
        meta["sum_case_wall_time_s"] = sum(0.0 if w is None else w for w in wall)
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
        if status and all(x == "failed" for x in status) and final.exists():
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
