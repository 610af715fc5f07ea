"""``nanopos check``: a scenario's run against a stored reference run, for CI.

    nanopos check SCENARIO --reference DIR [--results RUN] [--junit FILE] [--fmus KIND]
    nanopos check SCENARIO --reference DIR --update

The check runs the scenario (or reads ``--results`` of an earlier ``nanopos run`` /
``nanopos check``) and compares, case by case, every checked signal sample by sample
and the metrics with the reference run in DIR.  The tolerances are the scenario's
``[check]`` table (:class:`~nanopos.experiments.scenario.CheckSpec`, defaults
:data:`~nanopos.experiments.scenario.CHECK_DEFAULTS`, docs/check.md):

* a sample x_i holds when ``|x_i - r_j| <= abs + rel * |r_j|`` for a reference
  sample r_j with ``|i - j| <= shift_steps`` (a time-shift allowance for event-like
  corners: a switch one step early or late);
* a metric holds when ``|run| <= factor * |reference| + metric_abs``.

``--update`` writes the reference instead: one CSV per case with the time and the
checked signals (``%.17g``: every double as it was), ``metrics.json`` with the
cases' metrics and where they came from (the scenario file's sha256, every FMU's
sha256 and kind, the tool versions).  A reference made with one kind of FMU
(pythonfmu or native) checks a run made with the other unchanged: the comparison
needs only the model and variable names, which both kinds share; differing FMU
hashes are reported, never a failure.

Output: one line per case on the terminal, ``check.md`` (the worst deviations,
one PNG per failing case under ``check/``) in the run's folder, and with
``--junit FILE`` a JUnit XML file (one testcase per case).

Exit codes: 0 every check holds; 1 a check fails (or a case of the run failed);
2 bad input (scenario, reference, results folder or arguments).
"""

from __future__ import annotations

import gzip
import hashlib
import json
import math
import platform
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from xml.sax.saxutils import escape, quoteattr

import numpy as np

from .publish import publish, staging
from .results import read_csv
from .scenario import FMU_KINDS, CheckSpec, ScenarioError, check_against_fmus, load_scenario
from .scenario_schema import error_lines

__all__ = [
    "CheckInputError",
    "SignalResult",
    "MetricResult",
    "CaseResult",
    "compare_signal",
    "compare_case",
    "compare_runs",
    "resolve_fmus",
    "run_scenario",
    "write_reference",
    "write_junit",
    "write_check_md",
    "cmd_check",
    "FMU_KINDS",
]

REFERENCE_FORMAT = 1
# time grids of a run and its reference: the same steps, computed the same way; 1e-9 of
# a step allows for a different rounding of k * h, one sample of shift is 1.
_TIME_TOL_STEPS = 1e-9
_WORST_ROWS = 20  # rows of the worst-deviation table in check.md


class CheckInputError(ValueError):
    """Bad input of a check (exit code 2): names the file or option and what is wrong."""


# ---- comparison -----------------------------------------------------------------------
@dataclass
class SignalResult:
    signal: str
    ok: bool
    n: int  # samples compared
    n_out: int  # samples out of tolerance
    t: float  # time of the worst sample [s]
    value: float  # run's value there
    reference: float  # the reference sample it was compared with (best within the shift)
    diff: float  # value - reference
    tolerance: float  # abs + rel * |reference|
    shift: int  # steps between the sample and its best reference sample
    ratio: float  # |diff| / tolerance (inf when the tolerance is 0 and diff is not)
    t_first: float | None  # time of the first sample out of tolerance
    abs: float
    rel: float
    shift_steps: int

    def message(self) -> str:
        shift = f", best within +/-{self.shift_steps} steps" if self.shift_steps else ""
        at = f" (shifted {self.shift:+d} steps)" if self.shift else ""
        if self.ok:
            return (
                f"{self.signal}: holds, worst at t = {self.t:.6g} s: |diff| {abs(self.diff):.3g} "
                f"<= tolerance {self.tolerance:.3g}{shift}"
            )
        d = _digits(self.reference, self.diff)
        return (
            f"{self.signal} at t = {self.t:.6g} s: {self.value:.{d}g} vs reference "
            f"{self.reference:.{d}g}{at}, diff {self.diff:+.3g} > tolerance {self.tolerance:.3g} "
            f"(abs {self.abs:g} + rel {self.rel:g} x |reference|{shift}); {self.n_out} of {self.n} "
            f"samples out, the first at t = {self.t_first:.6g} s"
        )


def _digits(ref, diff) -> int:
    """Significant digits that show a difference ``diff`` on a value of size ``ref``."""
    if not (math.isfinite(ref) and math.isfinite(diff)) or diff == 0 or ref == 0:
        return 9
    return int(min(17, max(9, math.ceil(math.log10(abs(ref) / abs(diff))) + 3)))


@dataclass
class MetricResult:
    metric: str
    ok: bool
    value: float | None
    reference: float | None
    factor: float
    slack: float

    def message(self) -> str:
        if self.value is None:
            return f"{self.metric}: missing from the run (reference {self.reference:.6g})"
        grow = (
            f"x{abs(self.value) / abs(self.reference):.4g}" if self.reference else f"{self.value:.3g} from 0"
        )
        verdict = "<=" if self.ok else ">"
        return (
            f"{self.metric} {self.reference:.6g} -> {self.value:.6g} ({grow} {verdict} allowed "
            f"x{self.factor:g} + {self.slack:g})"
        )


@dataclass
class CaseResult:
    id: str
    signals: list = field(default_factory=list)
    metrics: list = field(default_factory=list)
    problems: list = field(default_factory=list)  # what prevented a comparison
    notes: list = field(default_factory=list)  # what a passing case should still say
    diverged: str | None = None  # why the run's case is "diverged" (records.divergence)
    wall_time_s: float = 0.0
    run_csv: Path | None = None
    ref_csv: Path | None = None

    @property
    def ok(self) -> bool:
        return not self.problems and all(s.ok for s in self.signals) and all(m.ok for m in self.metrics)

    def failures(self) -> list[str]:
        return (
            list(self.problems)
            + [s.message() for s in self.signals if not s.ok]
            + [m.message() for m in self.metrics if not m.ok]
        )

    def verdict(self) -> str:
        if self.ok:
            worst = max(self.signals, key=lambda s: (s.ratio, abs(s.diff)), default=None)
            w = (
                ""
                if worst is None
                else "; every sample equals the reference"
                if worst.diff == 0
                else f"; worst {worst.signal} {worst.ratio:.2g} of its tolerance "
                f"(diff {worst.diff:+.3g} at t = {worst.t:.6g} s)"
            )
            d = f" [diverged: {self.diverged}]" if self.diverged else ""
            n = "".join(f" [{x}]" for x in self.notes)
            return f"PASS {self.id}: {len(self.signals)} signals, {len(self.metrics)} metrics{w}{d}{n}"
        f = self.failures()
        more = f" (+{len(f) - 1} more)" if len(f) > 1 else ""
        d = f" [diverged: {self.diverged}]" if self.diverged else ""
        return f"FAIL {self.id}: {f[0]}{more}{d}"


def compare_signal(name, t, x, r, tol) -> SignalResult:
    """Compare the run's samples ``x`` with the reference ``r`` (same time grid ``t``)
    under the :class:`~nanopos.experiments.scenario.SignalTolerance` ``tol``."""
    x = np.asarray(x, dtype=float)
    r = np.asarray(r, dtype=float)
    n = len(r)
    if n == 0 or len(x) != n:
        raise CheckInputError(f"{name}: {len(x)} samples against {n} of the reference")
    bound = tol.abs + tol.rel * np.abs(r)
    best = np.full(n, np.inf)  # min over the shifts of |x_i - r_j| - bound_j
    best_s = np.zeros(n, dtype=int)
    for s in [0] + [v for k in range(1, tol.shift_steps + 1) for v in (-k, k)]:
        lo, hi = max(0, -s), min(n, n - s)
        if hi <= lo:
            continue
        d = np.abs(x[lo:hi] - r[lo + s : hi + s]) - bound[lo + s : hi + s]
        better = d < best[lo:hi]  # NaN never wins: a NaN sample stays out (inf)
        best[lo:hi][better] = d[better]
        best_s[lo:hi][better] = s
    out = best > 0
    idx = np.arange(n)
    j = idx + best_s
    diff = x - r[j]
    tl = bound[j]
    with np.errstate(divide="ignore", invalid="ignore"):
        ratio = np.where(
            tl > 0, np.abs(diff) / np.where(tl > 0, tl, 1.0), np.where(np.abs(diff) > 0, np.inf, 0.0)
        )
    ratio = np.where(np.isnan(ratio) | np.isinf(best), np.inf, ratio)
    # the worst sample: the largest diff / tolerance (failing samples first), then |diff|
    w = int(np.lexsort((np.abs(np.nan_to_num(diff, nan=np.inf)), ratio, out))[-1])
    first = int(np.argmax(out)) if out.any() else None
    return SignalResult(
        name,
        not out.any(),
        n,
        int(out.sum()),
        float(t[w]),
        float(x[w]),
        float(r[j[w]]),
        float(diff[w]),
        float(tl[w]),
        int(best_s[w]),
        float(ratio[w]),
        None if first is None else float(t[first]),
        tol.abs,
        tol.rel,
        tol.shift_steps,
    )


def _metric(name, run_v, ref_v, factor, slack) -> MetricResult:
    if run_v is None or not isinstance(run_v, (int, float)) or not math.isfinite(run_v):
        return MetricResult(name, False, None if run_v is None else float(run_v), float(ref_v), factor, slack)
    ok = abs(run_v) <= factor * abs(ref_v) + slack
    return MetricResult(name, bool(ok), float(run_v), float(ref_v), factor, slack)


def compare_case(
    case_id,
    run: dict | None,
    ref: dict | None,
    run_dir: Path,
    ref_dir: Path,
    spec: CheckSpec,
    signals: list,
    step: float,
) -> CaseResult:
    """One case: ``run`` / ``ref`` are the cases' entries of the two metrics.json files."""
    res = CaseResult(case_id)
    if ref is None:
        res.problems.append(f"no reference for this case in {ref_dir} (a new case? rerun with --update)")
        return res
    if run is None:
        res.problems.append(f"the run has no case {case_id} (the reference has it: the scenario changed?)")
        return res
    res.wall_time_s = float(run.get("wall_time_s", 0.0))
    status, ref_status = run.get("status", "ok"), ref.get("status", "ok")
    if status == "failed":
        res.problems.append(f"the case failed to run: {run.get('error', status)}")
        return res
    # "diverged" is a verdict on the numbers (records.divergence), shown, never a check
    # failure by itself: the signals and metrics decide, and equal signals give equal numbers
    # (a reference stored before the rule says "ok" for a case the rule now calls diverged).
    res.diverged = run.get("diverged") if status == "diverged" else None
    if status != "diverged" and ref_status == "diverged":
        res.notes.append("the reference case is diverged; the run is not")
    res.run_csv, res.ref_csv = run_dir / run["csv"], ref_dir / ref["csv"]
    a, b = _read(res.run_csv), _read(res.ref_csv)
    if a is None:
        res.problems.append(f"the run's CSV {res.run_csv} is missing")
        return res
    if len(a) != len(b):
        res.problems.append(
            f"the run has {len(a)} samples to t = {a['time'][-1]:.6g} s, the reference "
            f"{len(b)} to t = {b['time'][-1]:.6g} s"
        )
        return res
    dt = np.max(np.abs(a["time"] - b["time"])) if len(a) else 0.0
    if dt > _TIME_TOL_STEPS * step:
        k = int(np.argmax(np.abs(a["time"] - b["time"])))
        res.problems.append(
            f"time grids differ: sample {k} at t = {a['time'][k]:.9g} s, reference {b['time'][k]:.9g} s"
        )
        return res
    for s in signals:
        if s not in a.dtype.names:
            res.problems.append(f"{s}: not recorded by the run (the reference has it)")
            continue
        res.signals.append(compare_signal(s, b["time"], a[s], b[s], spec.tolerance(s)))
    for m, factor in spec.metrics.items():
        if m in ref.get("metrics", {}):
            got = run.get(m, run.get("metrics", {}).get(m))  # a results or a reference folder
            res.metrics.append(_metric(m, got, ref["metrics"][m], factor, spec.metric_abs))
    return res


def compare_runs(run_dir, ref_dir, spec: CheckSpec, ref_meta: dict, run_meta: dict) -> list[CaseResult]:
    """Every case of the reference and of the run, in the reference's order (new ones last)."""
    run_dir, ref_dir = Path(run_dir), Path(ref_dir)
    runs = {c["id"]: c for c in run_meta["cases"]}
    refs = {c["id"]: c for c in ref_meta["cases"]}
    ids = list(refs) + [i for i in runs if i not in refs]
    step = float(ref_meta.get("step_s") or run_meta.get("step_s") or 1.0)
    return [
        compare_case(
            i,
            runs.get(i),
            refs.get(i),
            run_dir,
            ref_dir,
            spec,
            _checked_signals(spec, refs[i], ref_dir) if i in refs else [],
            step,
        )
        for i in ids
    ]


def _checked_signals(spec: CheckSpec, ref_case: dict, ref_dir: Path) -> list:
    """The signals compared in one case: [check] signals, else every signal of its reference CSV."""
    have = [n for n in _header(Path(ref_dir) / ref_case["csv"]) if n != "time"]
    if spec.signals is None:
        return have
    missing = [s for s in spec.signals if s not in have]
    if missing:
        raise CheckInputError(
            f"{ref_dir}: case {ref_case['id']}: the reference has no signal {missing[0]!r} "
            f"that [check] signals lists (it has {have}): rerun with --update"
        )
    return list(spec.signals)


# ---- files ------------------------------------------------------------------------------
def _open_text(path):
    return gzip.open(path, "rt") if str(path).endswith(".gz") else open(path)


def _header(path) -> list:
    try:
        with _open_text(path) as fh:
            return [n.strip().strip('"') for n in fh.readline().strip().split(",")]
    except (OSError, EOFError, UnicodeDecodeError) as exc:
        raise CheckInputError(f"{path}: cannot be read ({type(exc).__name__}: {exc})") from None


def _read(path):
    """A CSV of a run or a reference (``.csv`` or ``.csv.gz``) as a structured array; None
    when the file does not exist; a file that cannot be read is bad input."""
    path = Path(path)
    if not path.is_file():
        return None
    try:
        if not str(path).endswith(".gz"):
            out = read_csv(path)
        else:
            names = _header(path)
            data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
            out = np.empty(len(data), dtype=[(n, np.float64) for n in names])
            for i, n in enumerate(names):
                out[n] = data[:, i]
    except (ValueError, IndexError, OSError, EOFError, UnicodeDecodeError) as exc:
        raise CheckInputError(f"{path}: not a CSV of a run ({type(exc).__name__}: {exc})") from None
    if "time" not in out.dtype.names:
        raise CheckInputError(f"{path}: has no time column (columns: {list(out.dtype.names)})")
    return out


def _load_meta(d: Path, what: str) -> dict:
    p = Path(d) / "metrics.json"
    if not p.is_file():
        kind = "reference folder: make one with --update" if what == "--reference" else "results folder"
        raise CheckInputError(f"{what} {d}: no {p.name} (not a {kind})")
    try:
        meta = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise CheckInputError(f"{p}: not valid JSON: {exc}") from None
    cases = meta.get("cases") if isinstance(meta, dict) else None
    if not isinstance(cases, list) or not all(isinstance(c, dict) and "id" in c for c in cases):
        raise CheckInputError(f"{p}: 'cases' must be a list of cases with an 'id'")
    for c in cases:
        if c.get("status", "ok") != "failed" and "csv" not in c:
            raise CheckInputError(f"{p}: case {c['id']} names no csv")
        if what == "--reference" and not (Path(d) / c.get("csv", "")).is_file():
            raise CheckInputError(f"{p}: case {c['id']}: its CSV {Path(d) / c.get('csv', '?')} is missing")
    return meta


def sha256(path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as fh:
        for block in iter(lambda: fh.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _tool_version() -> dict:
    import fmpy

    from .. import __version__

    v = {
        "nanopos": __version__,
        "python": platform.python_version(),
        "numpy": np.__version__,
        "fmpy": fmpy.__version__,
    }
    try:
        from .runner import repo_root

        root = repo_root()
        rev = subprocess.run(
            ["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, timeout=10
        )
        if rev.returncode == 0:
            v["git_commit"] = rev.stdout.strip()
            st = subprocess.run(
                ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
                capture_output=True,
                text=True,
                timeout=10,
            )
            v["git_modified"] = bool(st.stdout.strip())
    except (OSError, RuntimeError, subprocess.SubprocessError):
        pass
    return v


# ---- FMUs and the run -------------------------------------------------------------------
def resolve_fmus(kind: str, models) -> dict:
    """Model name -> FMU file of the given kind: ``pythonfmu`` (build/fmus, built when
    missing or stale), ``native`` (build/fmus/native, as built), ``fmi3`` (build/fmus/fmi3, the
    FMI 3.0 twins, as built) or a folder of FMUs."""
    from .runner import fmu_paths, repo_root

    if kind == "pythonfmu":
        return {m: str(p) for m, p in fmu_paths(build=True).items()}
    folder = repo_root() / "build" / "fmus" / kind if kind in ("native", "fmi3") else Path(kind)
    if not folder.is_dir():
        hint = (
            f" (build the native FMUs first: they go to build/fmus/{kind})"
            if kind in ("native", "fmi3")
            else ""
        )
        raise CheckInputError(f"--fmus {kind}: no folder {folder}{hint}")
    have = {p.stem: str(p) for p in sorted(folder.glob("*.fmu"))}
    missing = sorted(set(models) - set(have))
    if missing:
        raise CheckInputError(f"--fmus {kind}: {folder} has no FMU for {missing} (it has {sorted(have)})")
    return have


def _kind_of(arg, sc) -> str:
    kind = arg or sc.raw.get("run", {}).get("fmus") or "pythonfmu"
    if not isinstance(kind, str) or not kind:
        raise CheckInputError(f"{sc.path}: run.fmus = {kind!r}: must be one of {list(FMU_KINDS)} or a folder")
    if kind not in FMU_KINDS and not Path(kind).is_dir():
        raise CheckInputError(f"--fmus {kind!r}: must be one of {list(FMU_KINDS)} or a folder of FMUs")
    return kind


def _models(sc) -> set:
    cases = sc.cases.representatives() if hasattr(sc.cases, "representatives") else sc.cases
    return {m for c in cases for m, _ in c.components.values()}


def fmu_kind(path) -> str:
    """``pythonfmu``, ``native`` or ``fmi3`` (a native FMI 3.0 twin) from an FMU's
    modelDescription (its fmiVersion, generationTool and needsExecutionTool), else its
    generationTool."""
    import re
    import zipfile

    try:
        with zipfile.ZipFile(path) as z:
            md = z.read("modelDescription.xml").decode("utf-8", "replace")
    except (OSError, KeyError, zipfile.BadZipFile):
        return "unknown"
    tool = re.search(r'generationTool="([^"]*)"', md)
    tool = tool.group(1) if tool else ""
    if tool.startswith("PythonFMU"):
        return "pythonfmu"
    if tool.endswith("build_fmi3.py"):
        return "fmi3"
    if "native" in tool or re.search(r'needsExecutionTool="false"', md):
        return "native"
    return tool or "unknown"


def content_sha256(path) -> str | None:
    """sha256 over an FMU's members (names and bytes, sorted) with the modelDescription's
    per-build attributes (guid, instantiationToken, generationDateAndTime) blanked: equal for two builds of
    the same sources, where the file's sha256 differs by the archive's timestamps."""
    import re
    import zipfile

    h = hashlib.sha256()
    try:
        with zipfile.ZipFile(path) as z:
            for name in sorted(z.namelist()):
                data = z.read(name)
                if name == "modelDescription.xml":
                    data = re.sub(
                        rb'(guid|instantiationToken|generationDateAndTime)="[^"]*"', rb'\1=""', data
                    )
                h.update(name.encode() + b"\0" + hashlib.sha256(data).digest())
    except (OSError, zipfile.BadZipFile):
        return None
    return h.hexdigest()


def _fmu_provenance(fmus: dict, models) -> dict:
    return {
        m: {
            "file": Path(fmus[m]).name,
            "kind": fmu_kind(fmus[m]),
            "sha256": sha256(fmus[m]),
            "content_sha256": content_sha256(fmus[m]),
        }
        for m in sorted(models)
    }


def run_scenario(sc, fmus: dict, kind: str, out_root, jobs: int, bar: bool) -> Path:
    """Run every case of ``sc`` into ``<out_root>/<name>/`` (CSVs and metrics.json with the
    FMUs' hashes; no plots or report) through :func:`.campaign.run_scenario`, which
    replaces that folder only when complete."""
    from .campaign import run_scenario as run

    final, _, _ = run(
        sc,
        fmus,
        out_root,
        jobs=jobs,
        traces=True,
        bar=bar,
        report=False,
        extra_meta={"fmus": _fmu_provenance(fmus, _models(sc)), "scenario_sha256": sha256(sc.path)},
    )
    return final


def _write_signals(path: Path, a, names) -> None:
    """``names`` of the structured array ``a`` as CSV at %.17g; a ``.gz`` file is written
    reproducibly (no time stamp or file name in its header), so an unchanged reference
    gives the same bytes."""
    import io

    buf = io.StringIO()
    np.savetxt(
        buf,
        np.column_stack([a[n] for n in names]),
        fmt="%.17g",
        delimiter=",",
        comments="",
        header=",".join(f'"{n}"' for n in names),
    )
    data = buf.getvalue().encode()
    if str(path).endswith(".gz"):
        with open(path, "wb") as raw, gzip.GzipFile(filename="", mode="wb", fileobj=raw, mtime=0) as gz:
            gz.write(data)
    else:
        path.write_bytes(data)


def write_reference(run_dir, ref_dir, sc, fmus: dict | None, kind: str | None) -> list:
    """The reference run in ``ref_dir`` from the run in ``run_dir``: per case the time and
    the checked signals (``%.17g``), metrics.json with the metrics and the provenance.
    Replaces ``ref_dir`` only when complete.  Returns the written case ids."""
    run_dir, ref_dir = Path(run_dir), Path(ref_dir)
    meta = _load_meta(run_dir, "--results")
    bad = [c["id"] for c in meta["cases"] if c.get("status", "ok") == "failed"]
    if bad:
        raise CheckInputError(f"{run_dir}: case(s) {bad} failed to run; a reference needs a complete run")
    spec = sc.check
    with staging(ref_dir) as tmp:
        cases = []
        for c in meta["cases"]:
            a = _read(run_dir / c["csv"])
            if a is None:
                raise CheckInputError(f"{run_dir}: case {c['id']}: its CSV {run_dir / c['csv']} is missing")
            recorded = [n for n in a.dtype.names if n != "time"]
            signals = list(spec.signals) if spec.signals is not None else recorded
            missing = [s for s in signals if s not in recorded]
            if missing:
                raise CheckInputError(f"{run_dir / c['csv']}: case {c['id']} did not record {missing}")
            csv = f"{c['id']}.{spec.store}"
            _write_signals(tmp / csv, a, ["time", *signals])
            keep = {
                k: c[k]
                for k in (
                    "id",
                    "group",
                    "vars",
                    "models",
                    "t_stop",
                    "t_measure",
                    "period",
                    "steps",
                    "status",
                    "diverged",
                )
                if k in c
            }
            keep.update(csv=csv, signals=signals)
            keep["metrics"] = {k: c[k] for k in c if k.endswith(("_um", "_V")) or k.startswith("saturation_")}
            cases.append(keep)
        if fmus is not None:
            fmu_block, fmu_note = _fmu_provenance(fmus, _models(sc)), "the FMUs of this run"
        elif isinstance(meta.get("fmus"), dict):
            fmu_block, fmu_note = meta["fmus"], "the FMUs of this run"
        else:
            fmu_block, fmu_note = None, f"unknown: {run_dir} does not record its FMUs"
        out = {
            "scenario": sc.name,
            "file": sc.path.name,
            "step_s": sc.step,
            "cases": cases,
            "reference": {
                "format": REFERENCE_FORMAT,
                "scenario_sha256": sha256(sc.path),
                "fmus": fmu_block,
                "fmus_note": fmu_note,
                "tool": _tool_version(),
                "made_by": f"nanopos check {sc.path} --reference {ref_dir} --update",
            },
        }
        (tmp / "metrics.json").write_text(json.dumps(out, indent=1) + "\n")
        publish(tmp, ref_dir)
    return [c["id"] for c in cases]


# ---- reports ----------------------------------------------------------------------------
def write_junit(results: list, path, suite: str, elapsed: float, notes=()) -> Path:
    """JUnit XML: one testsuite, one testcase per case; a failure's message is its first
    failing check, the body every failing check."""
    path = Path(path)
    nfail = sum(not r.ok for r in results)
    lines = [
        '<?xml version="1.0" encoding="UTF-8"?>',
        f'<testsuites name="nanopos check" tests="{len(results)}" failures="{nfail}" errors="0" '
        f'time="{elapsed:.3f}">',
        f'  <testsuite name={quoteattr(suite)} tests="{len(results)}" failures="{nfail}" errors="0" '
        f'skipped="0" time="{elapsed:.3f}">',
    ]
    if notes:
        lines.append("    <properties>")
        lines += [f'      <property name="note" value={quoteattr(n)}/>' for n in notes]
        lines.append("    </properties>")
    for r in results:
        head = f'    <testcase classname={quoteattr(suite)} name={quoteattr(r.id)} time="{r.wall_time_s:.3f}"'
        if r.ok:
            lines.append(head + "/>")
            continue
        f = r.failures()
        lines.append(head + ">")
        lines.append(
            f'      <failure type="CheckFailure" message={quoteattr(f[0])}>'
            f"{escape(chr(10).join(f))}</failure>"
        )
        lines.append("    </testcase>")
    lines += ["  </testsuite>", "</testsuites>", ""]
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(lines))
    return path


def _plot_case(r: CaseResult, png: Path, ref_name: str) -> Path | None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    a, b = _read(r.run_csv) if r.run_csv else None, _read(r.ref_csv) if r.ref_csv else None
    bad = [s for s in r.signals if not s.ok][:3]
    if a is None or b is None or not bad:
        return None
    fig, axes = plt.subplots(2, len(bad), figsize=(5.2 * len(bad), 5.6), squeeze=False, sharex="col")
    t = b["time"] * 1e3
    for k, s in enumerate(bad):
        top, bot = axes[0, k], axes[1, k]
        top.plot(t, b[s.signal], color="0.55", lw=2.2, label=f"reference ({ref_name})")
        top.plot(t, a[s.signal], color="tab:red", lw=0.9, label="run")
        top.axvline(s.t * 1e3, color="k", lw=0.6, ls=":")
        top.set_title(s.signal)
        top.legend(fontsize=8, loc="best")
        bound = s.abs + s.rel * np.abs(b[s.signal])
        bot.fill_between(
            t,
            -bound,
            bound,
            color="tab:green",
            alpha=0.3,
            lw=0,
            label=f"tolerance (abs {s.abs:g}, rel {s.rel:g}"
            + (f", shift +/-{s.shift_steps}" if s.shift_steps else "")
            + ")",
        )
        bot.plot(t, a[s.signal] - b[s.signal], color="tab:red", lw=0.9, label="run - reference")
        bot.axvline(s.t * 1e3, color="k", lw=0.6, ls=":")
        bot.set_xlabel("t [ms]")
        bot.set_title(f"{s.n_out} of {s.n} samples out; worst at {s.t * 1e3:.4g} ms", fontsize=9)
        bot.legend(fontsize=8, loc="best")
    fig.suptitle(f"{r.id}: FAIL", fontsize=11)
    fig.tight_layout()
    png.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(png, dpi=90)
    plt.close(fig)
    return png


def _diverged_note(results) -> str:
    d = [r.id for r in results if r.diverged]
    return (
        (
            f"; {len(d)} diverged (error above the scan amplitude or clamped in > 5 % of the steps: "
            f"{', '.join(d[:5])}{' ...' if len(d) > 5 else ''})"
        )
        if d
        else ""
    )


def write_check_md(results: list, run_dir, ref_dir, scenario: str, notes=(), plots: bool = True) -> Path:
    """``<run_dir>/check.md``: verdicts, the worst deviations, every failure, the plots."""
    run_dir = Path(run_dir)
    pdir = run_dir / "check"
    if pdir.exists():
        shutil.rmtree(pdir)
    nfail = sum(not r.ok for r in results)
    out = [
        f"# nanopos check: {scenario}",
        "",
        f"Run `{run_dir}` against the reference `{ref_dir}`: "
        f"**{len(results) - nfail} of {len(results)} cases hold, {nfail} fail.**" + _diverged_note(results),
        "",
    ]
    out += [f"* {n}" for n in notes]
    if notes:
        out.append("")
    rows = sorted(((r, s) for r in results for s in r.signals), key=lambda rs: (rs[1].ok, -rs[1].ratio))
    out += [
        "## Worst deviations",
        "",
        "| case | signal | t [s] | value | reference | diff | tolerance | diff / tol. | samples out | |",
        "|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r, s in rows[:_WORST_ROWS]:
        sh = f" ({s.shift:+d} steps)" if s.shift else ""
        d = _digits(s.reference, s.diff)
        out.append(
            f"| {r.id} | {s.signal} | {s.t:.6g} | {s.value:.{d}g} | {s.reference:.{d}g}{sh} | "
            f"{s.diff:+.3g} | {s.tolerance:.3g} | {s.ratio:.3g} | {s.n_out} / {s.n} | "
            f"{'ok' if s.ok else '**FAIL**'} |"
        )
    mrows = [(r, m) for r in results for m in r.metrics]
    if mrows:
        out += [
            "",
            "## Metrics",
            "",
            "| case | metric | reference | run | ratio | allowed | |",
            "|---|---|---|---|---|---|---|",
        ]
        listed = [
            rm
            for rm in sorted(mrows, key=lambda rm: rm[1].ok)
            if not rm[1].ok or len(mrows) <= 4 * _WORST_ROWS
        ]
        for r, m in listed:
            ratio = f"{abs(m.value) / abs(m.reference):.6g}" if m.value is not None and m.reference else "-"
            val = "missing" if m.value is None else f"{m.value:.6g}"
            out.append(
                f"| {r.id} | {m.metric} | {m.reference:.6g} | {val} | {ratio} | x{m.factor:g} "
                f"+ {m.slack:g} | {'ok' if m.ok else '**FAIL**'} |"
            )
        if len(listed) < len(mrows):
            out += [
                "",
                f"({len(mrows) - len(listed)} more metric checks hold; only the failing ones are listed.)",
            ]
    out += ["", "## Cases", ""]
    for r in results:
        out.append(f"* `{r.verdict()}`")
    for r in results:
        if r.ok:
            continue
        out += ["", f"### {r.id}: FAIL", ""] + [f"* {f}" for f in r.failures()]
        png = _plot_case(r, pdir / f"{r.id}.png", Path(ref_dir).name) if plots else None
        if png is not None:
            out += ["", f"![{r.id}](check/{png.name})"]
    p = run_dir / "check.md"
    p.write_text("\n".join(out) + "\n")
    return p


# ---- the command ------------------------------------------------------------------------
def _notes(ref_meta: dict, run_meta: dict, sc) -> list:
    notes = []
    prov = ref_meta.get("reference", {})
    tool = prov.get("tool", {})
    if tool:
        notes.append(
            f"reference made by nanopos {tool.get('nanopos', '?')}"
            + (f" at commit {tool['git_commit'][:12]}" if tool.get("git_commit") else "")
            + (" with local changes" if tool.get("git_modified") else "")
        )
    want = prov.get("scenario_sha256")
    if want and want != sha256(sc.path):
        notes.append(
            f"the scenario file differs from the one the reference was made from (sha256 "
            f"{sha256(sc.path)[:12]} vs {want[:12]})"
        )
    rf, nf = prov.get("fmus") or {}, run_meta.get("fmus") or {}
    # a `nanopos run` folder records only the kind ("pythonfmu"), not per-FMU hashes
    rf, nf = (x if isinstance(x, dict) else {} for x in (rf, nf))
    changed = []
    for m in sorted(set(rf) & set(nf)):
        a, b = rf[m], nf[m]
        if a.get("kind") != b.get("kind"):
            notes.append(f"{m}: a {b.get('kind')} FMU against a reference made with a {a.get('kind')} FMU")
        elif a.get("content_sha256", a.get("sha256")) != b.get("content_sha256", b.get("sha256")):
            changed.append(m)
    if changed:
        notes.append(
            f"built from other sources than the reference's FMUs (content sha256 differs): "
            f"{', '.join(changed)}"
        )
    return notes


def cmd_check(args) -> int:
    t0 = time.perf_counter()
    try:
        sc = load_scenario(args.scenario)
        if args.jobs < 1:
            raise CheckInputError(f"--jobs = {args.jobs} must be >= 1")
        ref_dir = Path(args.reference)
        fmus = kind = None
        if args.results is None:
            kind = _kind_of(args.fmus, sc)
            fmus = resolve_fmus(kind, _models(sc) - set(sc.models))  # own-FMU hook:
            fmus = {**fmus, **{n: str(m.path) for n, m in sc.models.items()}}  # user FMUs as they are
            check_against_fmus(sc, fmus)
        elif args.fmus is not None:
            raise CheckInputError("--fmus is for a run: with --results the run is already made")
        if not args.update:
            ref_meta = _load_meta(ref_dir, "--reference")
            if ref_meta.get("scenario") not in (None, sc.name):
                raise CheckInputError(
                    f"--reference {ref_dir}: made from scenario {ref_meta['scenario']!r}, not {sc.name!r}"
                )
            for c in ref_meta["cases"]:
                _checked_signals(sc.check, c, ref_dir)
        if args.results is not None:
            run_dir = Path(args.results)
            run_meta = _load_meta(run_dir, "--results")
    except (ScenarioError, CheckInputError) as exc:
        print("\n".join(error_lines(exc)), file=sys.stderr)
        return 2
    if args.results is None:
        run_dir = run_scenario(sc, fmus, kind, args.out, args.jobs, not args.quiet)
        run_meta = json.loads((run_dir / "metrics.json").read_text())
    if args.update:
        try:
            ids = write_reference(run_dir, ref_dir, sc, fmus, kind)
        except CheckInputError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
        size = sum(p.stat().st_size for p in ref_dir.iterdir())
        print(
            f"{sc.name}: reference of {len(ids)} cases written to {ref_dir} ({size / 1e3:.0f} kB) "
            f"from {run_dir}"
        )
        return 0
    try:
        results = compare_runs(run_dir, ref_dir, sc.check, ref_meta, run_meta)
    except CheckInputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    notes = _notes(ref_meta, run_meta, sc)
    for r in results:
        print(r.verdict())
    md = write_check_md(results, run_dir, ref_dir, sc.name, notes, plots=not args.no_plots)
    elapsed = time.perf_counter() - t0
    if args.junit:
        write_junit(results, args.junit, f"nanopos check {sc.name}", elapsed, notes)
    for n in notes:
        print(f"note: {n}")
    nfail = sum(not r.ok for r in results)
    print(
        f"{sc.name}: {len(results) - nfail} of {len(results)} cases hold, {nfail} fail"
        + _diverged_note(results)
        + " "
        f"({elapsed:.1f} s) -> {md}" + (f", {args.junit}" if args.junit else "")
    )
    return 1 if nfail else 0
