"""Monte-Carlo results: statistics, report sections and plots from ``cases.parquet``.

Per configuration (a sweep case: controller x feedforward x frequency in
scenarios/montecarlo.toml), over its ok cases: P50 / P95 / P99 and max of the MAX and
RMS errors, each percentile with a percentile-bootstrap 95 % interval
(:data:`BOOTSTRAP` resamples, seeded with :data:`BOOTSTRAP_SEED`: the same results
give the same report); the worst case with its drawn parameters; the failed cases
with their parameters and messages; and the sensitivity of the MAX error to each
drawn parameter as Spearman's rank correlation.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .records import CaseRecord

__all__ = [
    "write_report",
    "make_plots",
    "config_stats",
    "bootstrap_ci",
    "sensitivity",
    "mc_report",
    "mc_plots",
    "load_cases",
    "BOOTSTRAP",
    "BOOTSTRAP_SEED",
    "PERCENTILES",
]

BOOTSTRAP = 2000
BOOTSTRAP_SEED = 12345
PERCENTILES = (50, 95, 99)
ERRORS = (("max_error_um", "MAX"), ("rms_error_um", "RMS"))


def write_report(folder) -> Path:
    """report.md of a results folder: the Monte-Carlo report for a Monte-Carlo run,
    else :func:`.report.write_report`."""
    import json

    from . import report

    folder = Path(folder)
    meta = json.loads((folder / "metrics.json").read_text())
    if "montecarlo" not in meta:
        return report.write_report(folder)
    p = folder / "report.md"
    p.write_text(mc_report(folder, meta))
    return p


def make_plots(folder, meta) -> list:
    """The plots of a results folder: :func:`mc_plots` for a Monte-Carlo run, else
    :func:`.plots.make_plots`."""
    if "montecarlo" not in meta:
        from . import plots

        return plots.make_plots(folder, meta)
    return mc_plots(folder, meta)


def load_cases(folder, meta) -> tuple[list, list]:
    """(rows as dicts, drawn parameter names) of the results folder's cases.parquet."""
    from .results import read_cases_table

    t, drawn, _ = read_cases_table(Path(folder) / meta["montecarlo"]["cases_file"])
    return t.to_pylist(), drawn


def bootstrap_ci(x, q, n_boot=BOOTSTRAP, seed=BOOTSTRAP_SEED, level=0.95):
    """Percentile-bootstrap interval of the ``q``-th percentile of ``x``."""
    x = np.asarray(x, dtype=float)
    if len(x) < 2:
        return (math.nan, math.nan)
    rng = np.random.default_rng(seed)
    est = np.empty(n_boot)
    for b0 in range(0, n_boot, 200):  # bounded memory for large samples
        b1 = min(n_boot, b0 + 200)
        idx = rng.integers(0, len(x), size=(b1 - b0, len(x)))
        est[b0:b1] = np.percentile(x[idx], q, axis=1)
    a = (1.0 - level) / 2.0
    return float(np.quantile(est, a)), float(np.quantile(est, 1.0 - a))


def _config_label(r):
    from .report import LABEL

    rec = CaseRecord.from_row(r)
    _, ctrl = rec.controller
    f = r.get("frequency")
    if ctrl is not None and f is not None:
        return (LABEL.get(ctrl, ctrl), "on" if rec.feedforward else "off", f"{f:g}")
    return (r.get("config") or r.get("group") or "?", "", "")


def _configs(rows):
    by = {}
    for r in rows:
        cfg = r["id"].split("_", 1)[1] if "_" in r["id"] else r["group"]
        by.setdefault(cfg, []).append(r)
    return by


def config_stats(rows) -> dict:
    """{config: {"label", "n", "n_ok", "n_failed", "n_diverged", metric: {"p50": (v, lo, hi), ...,
    "max": v}, "worst": row}}: the statistics over the ok cases; a diverged case (records.py:
    error above the scan amplitude or clamped in > 5 % of its steps) is counted, not used."""
    out = {}
    for cfg, rs in _configs(rows).items():
        ok = [r for r in rs if r["status"] == "ok"]
        st = {
            "label": _config_label(rs[0]),
            "n": len(rs),
            "n_ok": len(ok),
            "n_failed": sum(r["status"] == "failed" for r in rs),
            "n_diverged": sum(r["status"] == "diverged" for r in rs),
        }
        for key, _ in ERRORS:
            x = np.array([r[key] for r in ok if r.get(key) is not None], dtype=float)
            d = {}
            for q in PERCENTILES:
                d[f"p{q}"] = (float(np.percentile(x, q)), *bootstrap_ci(x, q)) if len(x) else (math.nan,) * 3
            d["max"] = float(x.max()) if len(x) else math.nan
            st[key] = d
        st["worst"] = max(ok, key=lambda r: r["max_error_um"]) if ok else None
        out[cfg] = st
    return out


def sensitivity(rows, drawn, key="max_error_um") -> dict:
    """{config: {parameter: Spearman rho}} of ``key`` against each drawn parameter."""
    from scipy.stats import spearmanr

    out = {}
    for cfg, rs in _configs(rows).items():
        ok = [r for r in rs if r["status"] == "ok" and r.get(key) is not None]
        y = np.array([r[key] for r in ok], dtype=float)
        d = {}
        for p in drawn:
            x = np.array([r.get(f"param.{p}") for r in ok], dtype=float)
            if len(ok) < 3 or np.ptp(x) == 0 or np.ptp(y) == 0:
                d[p] = math.nan
            else:
                d[p] = float(spearmanr(x, y).statistic)
        out[cfg] = d
    return out


def _drawn_params(meta):
    mc = meta["montecarlo"]
    return [k for k in mc["names"] if mc["draw"][k]["dist"] != "seed"]


def _f(v, nd=3):
    return "-" if v is None or (isinstance(v, float) and not math.isfinite(v)) else f"{v:.{nd}f}"


def _ci(t):
    v, lo, hi = t
    return f"{_f(v)} [{_f(lo)}, {_f(hi)}]"


def _dist_text(d):
    return ", ".join(f"{k} = {v:.4g}" if isinstance(v, float) else f"{k} = {v}" for k, v in d.items())


def mc_report(folder, meta) -> str:
    rows, _ = load_cases(folder, meta)
    mc = meta["montecarlo"]
    drawn = _drawn_params(meta)
    stats = config_stats(rows)
    sens = sensitivity(rows, drawn)
    n_ok = sum(r["status"] == "ok" for r in rows)
    n_div = sum(r["status"] == "diverged" for r in rows)
    steps = sum(r.get("steps") or 0 for r in rows)
    lines = [
        f"# Monte-Carlo scenario `{meta['scenario']}`",
        "",
        meta.get("description", ""),
        "",
        f"* file: `{meta['file']}`; {mc['samples']} samples, seed {mc['seed']}; {len(rows)} cases "
        f"({n_ok} ok, {n_div} diverged, {len(rows) - n_ok - n_div} failed), {steps} co-simulation steps",
        f"* wall time: {meta.get('elapsed_s', float('nan')):.1f} s elapsed, "
        f"{meta.get('executor', 'local')} executor, {meta['jobs']} worker(s); "
        f"{meta.get('sum_case_wall_time_s', 0.0):.1f} s summed over cases",
        "* per-case metrics and parameters: `cases.parquet`; traces (CSV) of the worst and the median "
        "case of each configuration (by MAX error)",
        "* a case is *diverged* when its MAX error exceeds the scan amplitude or its command is "
        "clamped in more than 5 % of its measured steps: counted per configuration, never in the "
        "percentiles (its numbers describe a run away, not the tracking)",
        f"* percentiles over the configuration's ok cases, with percentile-bootstrap 95 % intervals "
        f"({BOOTSTRAP} resamples, seed {BOOTSTRAP_SEED}); with n cases the P99 rests on n/100 "
        "cases in the tail (fewer than 100 cases: it is near the max)",
        "",
        "## Drawn parameters",
        "",
        "| parameter | distribution |",
        "|---|---|",
    ]
    for k in mc["names"]:
        lines.append(f"| `{k}` | {_dist_text(mc['draw'][k])} |")
    groups = mc.get("groups", [])
    if groups:
        lines += [
            "",
            "Correlated (their latent standard normals): "
            + "; ".join(
                ", ".join(f"`{q}`" for q in g["params"]) + f" with rho = {g['rho']:g}" for g in groups
            ),
        ]
    for key, lab in ERRORS:
        lines += [
            "",
            f"## {lab} error [um]",
            "",
            "| controller | feedforward | f (Hz) | ok | diverged | failed | P50 [95 % CI] | "
            "P95 [95 % CI] | P99 [95 % CI] | max |",
            "|---|---|---|---|---|---|---|---|---|---|",
        ]
        for st in sorted(stats.values(), key=lambda st: st["label"]):
            c, ff, f = st["label"]
            d = st[key]
            lines.append(
                f"| {c} | {ff} | {f} | {st['n_ok']} | {st['n_diverged']} | {st['n_failed']} | "
                f"{_ci(d['p50'])} | {_ci(d['p95'])} | {_ci(d['p99'])} | {_f(d['max'])} |"
            )
    lines += ["", "## Worst case of each configuration (MAX error)", ""]
    for st in sorted(stats.values(), key=lambda st: st["label"]):
        w = st["worst"]
        if w is None:
            continue
        ps = ", ".join(
            f"{p.split('.', 1)[1]}={w.get('param.' + p):.4g}"
            for p in drawn
            if w.get("param." + p) is not None
        )
        lines.append(
            f"* {' / '.join(st['label'])}: `{w['id']}` MAX {_f(w['max_error_um'])} um, "
            f"RMS {_f(w['rms_error_um'])} um; {ps}"
        )
    lines += [
        "",
        "## Sensitivity: Spearman rank correlation of the MAX error with each drawn parameter",
        "",
        "| configuration | " + " | ".join(p.split(".", 1)[1] for p in drawn) + " |",
        "|---|" + "---|" * len(drawn),
    ]
    for cfg, st in sorted(stats.items(), key=lambda kv: kv[1]["label"]):
        lines.append(
            f"| {' / '.join(st['label'])} | "
            + " | ".join(
                (f"**{v:+.2f}**" if abs(v) >= 0.5 else f"{v:+.2f}") if math.isfinite(v) else "-"
                for v in (sens[cfg][p] for p in drawn)
            )
            + " |"
        )
    lines += [
        "",
        "|rho| >= 0.5 in bold.  A rank correlation measures a monotonic dependence of the "
        "error on one parameter with the others varying; parameters drawn as one (rho = 1) show "
        "the same value.",
        "",
    ]
    failed = [r for r in rows if r["status"] != "ok"]
    lines += ["## Failed cases and diverged cases", ""]
    if not failed:
        lines += ["None.", ""]
    else:
        lines += [
            f"{len(failed) - n_div} failed and {n_div} diverged case(s) (all in `cases.parquet`, "
            "status, error and diverged columns):",
            "",
            "| case | drawn parameters | message |",
            "|---|---|---|",
        ]
        for r in failed[:100]:
            ps = ", ".join(
                f"{p.split('.', 1)[1]}={r.get('param.' + p):.4g}"
                for p in drawn
                if r.get("param." + p) is not None
            )
            why = r.get("error") if r["status"] == "failed" else f"diverged: {r.get('diverged')}"
            msg = " ".join(str(why or "").split())[:300].replace("|", "/")
            lines.append(f"| `{r['id']}` | {ps} | {msg} |")
        if len(failed) > 100:
            lines.append(f"| ... | {len(failed) - 100} more | |")
        lines.append("")
    pngs = sorted(Path(folder).glob("mc_*.png"))
    if pngs:
        lines += ["## Plots", ""] + [f"* [{p.stem}]({p.name})" for p in pngs] + [""]
    return "\n".join(lines) + "\n"


def mc_plots(folder, meta) -> list:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    folder = Path(folder)
    rows, _ = load_cases(folder, meta)
    drawn = _drawn_params(meta)
    stats = config_stats(rows)
    cfgs = sorted(stats, key=lambda c: stats[c]["label"])
    freqs = sorted({stats[c]["label"][2] for c in cfgs}, key=lambda s: float(s) if s else 0.0)
    by = _configs(rows)

    def ok_vals(cfg, key):
        return [r[key] for r in by[cfg] if r["status"] == "ok" and r.get(key) is not None]

    fig, axes = plt.subplots(1, len(freqs), figsize=(6 * len(freqs), 4.5), squeeze=False)
    for ax, f in zip(axes[0], freqs, strict=True):
        cs = [c for c in cfgs if stats[c]["label"][2] == f]
        data = [ok_vals(c, "max_error_um") or [math.nan] for c in cs]
        ax.boxplot(data, whis=(1, 99), showfliers=True)
        ticks = [f"{stats[c]['label'][0]}\nff {stats[c]['label'][1]}" for c in cs]
        ax.set_xticks(range(1, len(cs) + 1), ticks, fontsize=7)
        if any(v > 0 for d in data for v in d if math.isfinite(v)):
            ax.set_yscale("log")
        ax.set_ylabel("MAX error [um]")
        ax.set_title(f"{f} Hz: MAX error over the drawn plants (whiskers P1-P99)")
    fig.tight_layout()
    fig.savefig(folder / "mc_distributions.png", dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, len(freqs), figsize=(6 * len(freqs), 4.5), squeeze=False)
    for ax, f in zip(axes[0], freqs, strict=True):
        for c in (c for c in cfgs if stats[c]["label"][2] == f):
            x = np.sort(ok_vals(c, "max_error_um"))
            if len(x):
                ax.step(
                    x,
                    np.arange(1, len(x) + 1) / len(x),
                    where="post",
                    ls="-" if stats[c]["label"][1] == "on" else "--",
                    label=f"{stats[c]['label'][0]} ff {stats[c]['label'][1]}",
                )
        if ax.lines:
            ax.set_xscale("log")
            ax.legend(fontsize=7)
        ax.set_xlabel("MAX error [um]")
        ax.set_ylabel("fraction of plants")
        ax.set_title(f"{f} Hz: empirical CDF")
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(folder / "mc_cdf.png", dpi=110)
    plt.close(fig)

    if drawn:
        sens = sensitivity(rows, drawn)
        m = np.array([[sens[c][p] for p in drawn] for c in cfgs], dtype=float)
        fig, ax = plt.subplots(figsize=(1.0 + 0.45 * len(drawn), 1.2 + 0.35 * len(cfgs)))
        im = ax.imshow(np.nan_to_num(m), cmap="RdBu_r", vmin=-1, vmax=1, aspect="auto")
        ax.set_xticks(range(len(drawn)), [p.split(".", 1)[1] for p in drawn], rotation=60, fontsize=7)
        ax.set_yticks(range(len(cfgs)), [" / ".join(stats[c]["label"]) for c in cfgs], fontsize=7)
        fig.colorbar(im, ax=ax, label="Spearman rho (MAX error)")
        ax.set_title("Sensitivity of the MAX error to each drawn parameter", fontsize=9)
        fig.tight_layout()
        fig.savefig(folder / "mc_sensitivity.png", dpi=110)
        plt.close(fig)
    return sorted(folder.glob("mc_*.png"))
