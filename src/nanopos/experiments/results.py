"""Results on disk and the metrics computed from them: one CSV per case in
fmpy.util.write_csv's layout (quoted header, ``time`` first) and the per-case
tracking metrics.  Owned by the experiments layer; the report, the plots and the
command line read and write results only through here."""

from __future__ import annotations

import numpy as np

__all__ = [
    "write_csv",
    "read_csv",
    "case_metrics",
    "write_cases_table",
    "cases_table",
    "merge_cases_tables",
    "read_cases_table",
    "MetricsError",
    "load_metrics",
    "METRIC_COLUMNS",
]


def write_csv(path, result: np.ndarray) -> None:
    """Write the structured array ``result`` to the CSV file ``path`` in
    fmpy.util.write_csv's layout (quoted header)."""
    names = result.dtype.names
    cols = np.column_stack([result[n].astype(np.float64) for n in names])
    fmt = ["%.17g"] * len(names)
    header = ",".join(f'"{n}"' for n in names)
    np.savetxt(path, cols, fmt=fmt, delimiter=",", header=header, comments="")


def read_csv(path) -> np.ndarray:
    """Read the CSV file ``path`` written by :func:`write_csv` (or fmpy) into a structured
    array."""
    with open(path) as fh:
        names = [n.strip().strip('"') for n in fh.readline().strip().split(",")]
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    out = np.empty(len(data), dtype=[(n, np.float64) for n in names])
    for i, n in enumerate(names):
        out[n] = data[:, i]
    return out


def case_metrics(res: np.ndarray, case, metrics: dict, step: float) -> dict:
    """MAX / RMS error [um], control RMS / peak [V] and saturation count over the
    measured window ``[t_measure, t_stop)`` (whole periods for periodic runs).

    ``res`` is the run's result (rows ``t_0 .. t_N`` at the communication ``step``
    [s]), ``case`` its :class:`~nanopos.experiments.scenario.Case` (the window), and
    ``metrics`` the scenario's metrics table (which signals are the error, the
    control and the saturation count)."""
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
        u = res[metrics["control"]][a + 1 : n + 1]
        out["u_rms_V"] = float(np.sqrt(np.mean(u * u)))
        out["u_peak_V"] = float(np.max(np.abs(u)))
    if "saturation" in metrics:
        s = res[metrics["saturation"]]
        out["saturation_count"] = int(s[n] - s[a])
        out["saturation_total"] = int(s[n])
    return out


# ---- cases.parquet: one row per case, metrics and parameters ------------------------
#: per-case metric columns of cases.parquet (null where the case has none)
METRIC_COLUMNS = (
    "max_error_um",
    "rms_error_um",
    "mean_error_um",
    "u_rms_V",
    "u_peak_V",
    "saturation_count",
    "saturation_total",
    "wall_time_s",
    "steps",
    "t_stop",
    "t_measure",
)


def _column(values):
    """A pyarrow array of one column: bool, int64, float64 or string (mixed types as
    float64 when all numeric, else as strings)."""
    import pyarrow as pa

    vals = [v for v in values if v is not None]
    if vals and all(isinstance(v, bool) for v in vals):
        return pa.array(values, pa.bool_())
    if vals and all(isinstance(v, int) and not isinstance(v, bool) for v in vals):
        return pa.array(values, pa.int64())
    if all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
        return pa.array([None if v is None else float(v) for v in values], pa.float64())
    return pa.array([None if v is None else str(v) for v in values], pa.string())


def cases_table(cases: list, indices=None):
    """The ``cases.parquet`` table (no metadata) of the metrics dicts ``cases``, whose case
    numbers are ``indices`` (default ``0 .. len - 1``): see :func:`write_cases_table`."""
    import pyarrow as pa

    cols = {
        "case": list(range(len(cases))) if indices is None else [int(i) for i in indices],
        "id": [c["id"] for c in cases],
        "group": [c.get("group") for c in cases],
        "sample": [c.get("sample") for c in cases],
        "status": [c.get("status") for c in cases],
        "error": [c.get("error") for c in cases],
        "diverged": [c.get("diverged") for c in cases],
        "frequency": [c.get("frequency") for c in cases],
        "csv": [c.get("csv") for c in cases],
    }
    comps = sorted({n for c in cases for n in c.get("models", {})})
    for n in comps:
        cols[f"model.{n}"] = [c.get("models", {}).get(n) for c in cases]
    for k in METRIC_COLUMNS:
        cols[k] = [c.get(k) for c in cases]
    pnames = sorted({(n, q) for c in cases for n, p in c.get("params", {}).items() for q in p})
    for n, q in pnames:
        cols[f"param.{n}.{q}"] = [c.get("params", {}).get(n, {}).get(q) for c in cases]
    return pa.table({k: _column(v) for k, v in cols.items()})


def _column_order(names) -> list:
    """The columns of :func:`cases_table` in its order: the fixed ones, ``model.*`` sorted,
    the metrics, ``param.*`` sorted by (component, parameter)."""
    fixed = ["case", "id", "group", "sample", "status", "error", "diverged", "frequency", "csv"]
    models = sorted(n for n in names if n.startswith("model."))
    params = sorted((n for n in names if n.startswith("param.")), key=lambda n: tuple(n[6:].split(".", 1)))
    return fixed + models + list(METRIC_COLUMNS) + params


def merge_cases_tables(tables: list):
    """One table from ``tables``, parts of :func:`cases_table` (cases in any order, each once): rows
    sorted by case, every column of any part (null where a part has none), each column
    typed as :func:`cases_table` types the values of all the parts together, so the
    result equals ``cases_table`` of all the cases at once."""
    import pyarrow as pa
    import pyarrow.compute as pc

    names = _column_order({n for t in tables for n in t.column_names})
    n_rows = sum(t.num_rows for t in tables)
    cols = {}
    for name in names:
        types = {t.schema.field(name).type for t in tables if name in t.column_names}
        real = {ty for ty in types if ty != pa.null()}
        if len(real) <= 1:
            ty = next(iter(real)) if real else pa.null()
        elif real == {pa.int64(), pa.float64()}:
            ty = pa.float64()
        else:  # mixed kinds: typed from the values, as one cases_table would
            ty = None
        parts = []
        for t in tables:
            if name in t.column_names:
                col = t.column(name)
                parts.append(col.cast(ty) if ty is not None and col.type != ty else col)
            else:
                parts.append(pa.nulls(t.num_rows, ty if ty is not None else pa.null()))
        if ty is None:
            cols[name] = _column([v for p in parts for v in p.to_pylist()])
        else:
            cols[name] = pa.chunked_array([c for p in parts for c in getattr(p, "chunks", [p])], type=ty)
    table = pa.table(cols) if cols else pa.table({})
    if n_rows and tables:
        table = table.take(pc.sort_indices(table.column("case")))
    return table.combine_chunks()


def write_cases_table(path, cases, drawn: list | None = None, meta: dict | None = None) -> None:
    """Write ``cases.parquet`` to ``path``: for each case of ``cases`` (the metrics dicts, or
    a table of :func:`cases_table` / :func:`merge_cases_tables`) its index, id, group,
    sample, status, error, models, metrics (:data:`METRIC_COLUMNS`) and every component
    parameter as ``param.<comp>.<name>``; the ``drawn`` parameter names and ``meta`` go
    into the schema metadata."""
    import json

    import pyarrow.parquet as pq

    table = cases if hasattr(cases, "schema") else cases_table(cases)
    md = {
        b"nanopos.drawn": json.dumps(list(drawn or [])).encode(),
        b"nanopos.meta": json.dumps(meta or {}).encode(),
    }
    pq.write_table(table.replace_schema_metadata(md), str(path))


def read_cases_table(path):
    """(pyarrow Table, drawn parameter names, meta) of the cases.parquet file ``path``."""
    import json

    import pyarrow.parquet as pq

    t = pq.read_table(str(path))
    md = t.schema.metadata or {}
    return t, json.loads(md.get(b"nanopos.drawn", b"[]")), json.loads(md.get(b"nanopos.meta", b"{}"))


# ---- metrics.json, checked -------------------------------------------------------
class MetricsError(ValueError):
    """A metrics.json that cannot be reported on: names the file and the key.

    The message reads ``"{file}: {key}: {msg}"``; ``file`` and ``key`` are kept as
    attributes.
    """

    def __init__(self, file, key, msg):
        self.file, self.key = str(file), key
        super().__init__(f"{file}: {key}: {msg}")


_META_KEYS = {
    "scenario": str,
    "file": str,
    "step_s": (int, float),
    "coupling": str,
    "order": list,
    "jobs": int,
    "cases": list,
}


def load_metrics(folder) -> dict:
    """Read ``<folder>/metrics.json`` and check the keys the report reads; a file that
    is not JSON or misses a key raises :class:`MetricsError` naming file and key."""
    import json
    from pathlib import Path

    p = Path(folder) / "metrics.json"
    try:
        meta = json.loads(p.read_text())
    except json.JSONDecodeError as exc:
        raise MetricsError(
            p, f"(line {exc.lineno}, column {exc.colno})", f"not valid JSON: {exc.msg}"
        ) from None
    except UnicodeDecodeError as exc:
        raise MetricsError(p, "(file)", f"not UTF-8 text: {exc}") from None
    if not isinstance(meta, dict):
        raise MetricsError(p, "(top level)", f"must be an object, is {type(meta).__name__}")
    for k, t in _META_KEYS.items():
        if k not in meta:
            raise MetricsError(p, k, "missing")
        if not isinstance(meta[k], t) or isinstance(meta[k], bool):
            raise MetricsError(p, k, f"must be {t}, is {meta[k]!r:.80}")
    from .records import CaseRecord

    for i, c in enumerate(meta["cases"]):
        try:  # the typed record names the key: "cases[3].status: missing"
            CaseRecord.from_dict(c, f"cases[{i}]")
        except ValueError as exc:
            key, _, msg = str(exc).partition(": ")
            raise MetricsError(p, key, msg) from None
    if "montecarlo" in meta:
        mc = meta["montecarlo"]
        if not isinstance(mc, dict) or not isinstance(mc.get("cases_file"), str):
            raise MetricsError(p, "montecarlo.cases_file", "missing")
        if not (Path(folder) / mc["cases_file"]).is_file():
            raise MetricsError(
                p, "montecarlo.cases_file", f"{Path(folder) / mc['cases_file']} does not exist"
            )
    return meta
