"""Robustness of GFNTSMC with and without its outer loops (issue: "robustness that holds").

``python -m nanopos.experiments.robust_rc [--members 20] [--jobs 2] [--out results/robust_rc_ensemble]``

For each GFNTSMC design -- ``shipped`` (the package defaults), ``tuned``
(``scenarios/tuned``), ``tuned_corners`` (``scenarios/tuned_corners``, on 0.5 ms
jerk-limited corners) -- and each variant -- ``law`` (the law alone), ``ki`` (integral
action ``ki_e = 2 pi 100``), ``rc`` (repetitive control, ``rc_period`` = the scan period,
the other rc parameters at their defaults) -- it runs the +/-10 um triangle with the inverse
Bouc-Wen feedforward on

* the exact, mismatch and bench plants with every a_k x (1 + eps), eps = 0, 5, 10, 20 %;
* a Monte-Carlo ensemble of bench plants (``physics.bench.ensemble(members, 0)``);

measuring 3 periods after ``TRANSIENT`` periods (the learning's time: repetitive control
converges in 4-6 periods here; the other variants are periodic long before).  Every run is
``studies.fair_study.run_triangle`` (the cores of the FMUs).  The verdict per design and
frequency, by C3's rule (MAX and RMS within 10 %): the largest relative change of RMS and of
MAX over eps on each plant, the largest relative deviation of an ensemble member's RMS and
MAX from the bench plant's, and the nominal loss (RMS at eps = 0 of the variant over the
law's) -- the target is 10 % for each.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from pathlib import Path

import numpy as np
import tomllib

from ..physics import bench
from ..studies.fair_study import run_triangle
from .fair_report import RC_TARGET
from .runner import task_pool

__all__ = ["designs", "cases", "summarise", "main"]

ROOT = Path(__file__).resolve().parents[3]
TRANSIENT = 10
EPS = (0.0, 0.05, 0.10, 0.20)
KI = 2.0 * math.pi * 100.0
TARGET = RC_TARGET  # the 10 %, the same bar as the scenario report's


def designs(root: Path = ROOT) -> dict:
    """{name: (controller parameters, reference parameters, frequencies)}."""
    out = {"shipped": ({"feedforward": True}, {}, (50.0,))}
    for name, ref in (("tuned", {}), ("tuned_corners", {"corner_time": 5e-4})):
        f = root / "scenarios" / name / "GfntsmcController.toml"
        if f.exists():
            p = tomllib.loads(f.read_text())["params"]
            out[name] = ({**p, "feedforward": True}, ref, (50.0, 200.0))
    return out


def _variant(params: dict, variant: str, f: float, rc: dict | None = None) -> dict:
    if variant == "ki":
        return {**params, "ki_e": KI}
    if variant == "rc":
        return {**params, **(rc or {}), "rc_period": 1.0 / f}
    return dict(params)


def plants(members: int) -> dict:
    out = {}
    for base_name, base in (("exact", {}), ("mismatch", dict(bench.MISMATCH)), ("bench", dict(bench.BENCH))):
        for e in EPS:
            out[f"{base_name}/eps{e:g}"] = {**base, "eps": e}
    for i, m in enumerate(bench.ensemble(members, 0)):
        out[f"ensemble/{i}"] = m
    return out


def cases(members: int, root: Path = ROOT, rc: dict | None = None) -> list[tuple]:
    out = []
    for dname, (params, ref, freqs) in designs(root).items():
        for f in freqs:
            for variant in ("law", "ki", "rc"):
                for pname, pl in plants(members).items():
                    out.append((dname, f, variant, pname, _variant(params, variant, f, rc), pl, ref))
    return out


def _run(case: tuple) -> dict:
    dname, f, variant, pname, ctrl, pl, ref = case
    r = run_triangle("GfntsmcController", ctrl, pl, f, ref_params=ref, transient_periods=TRANSIENT)
    return {
        "design": dname,
        "frequency": f,
        "variant": variant,
        "plant": pname,
        **{
            k: r.get(k)
            for k in ("status", "rms", "max", "chatter", "du_max", "limited", "saturated", "error")
        },
    }


def _rel(a, b):
    return a / b - 1.0 if b and math.isfinite(a) and math.isfinite(b) else math.nan


def summarise(rows: list[dict]) -> list[dict]:
    """One row per (design, frequency, variant): the figures of the module docstring."""
    by = {}
    for r in rows:
        by.setdefault((r["design"], r["frequency"], r["variant"]), {})[r["plant"]] = r
    out = []
    for (d, f, v), g in by.items():
        rms = {k: (x["rms"] if x["status"] == "ok" else math.nan) for k, x in g.items()}
        mx = {k: (x["max"] if x["status"] == "ok" else math.nan) for k, x in g.items()}
        law = by[(d, f, "law")]
        s = {
            "design": d,
            "frequency": f,
            "variant": v,
            "failed": sorted(k for k, x in g.items() if x["status"] != "ok"),
        }
        for base in ("exact", "mismatch", "bench"):
            r0 = rms[f"{base}/eps0"]
            s[f"{base}_rms0"] = r0
            s[f"{base}_rms20"] = rms[f"{base}/eps0.2"]
            s[f"{base}_spread"] = max(abs(_rel(rms[f"{base}/eps{e:g}"], r0)) for e in EPS)
            m0 = mx[f"{base}/eps0"]
            s[f"{base}_max_spread"] = max(abs(_rel(mx[f"{base}/eps{e:g}"], m0)) for e in EPS)
            l0 = law[f"{base}/eps0"]["rms"] if law[f"{base}/eps0"]["status"] == "ok" else math.nan
            s[f"{base}_nominal_change"] = _rel(r0, l0)
        ens = [rms[k] for k in rms if k.startswith("ensemble/")]
        b = rms["ensemble/0"]
        dev = np.array([abs(_rel(x, b)) for x in ens[1:]])
        s["ensemble_rms_median"] = float(np.median(ens))
        s["ensemble_rms_max"] = float(np.max(ens))
        s["ensemble_dev_max"] = float(np.max(dev)) if len(dev) else math.nan
        s["ensemble_dev_p95"] = float(np.percentile(dev, 95)) if len(dev) else math.nan
        s["chatter_max"] = max((x["chatter"] or 0.0) for x in g.values() if x["status"] == "ok")
        s["limited_max"] = max((x["limited"] or 0) for x in g.values() if x["status"] == "ok")
        mens = [mx[k] for k in mx if k.startswith("ensemble/")]
        mdev = np.array([abs(_rel(x, mx["ensemble/0"])) for x in mens[1:]])
        s["ensemble_max_dev_max"] = float(np.max(mdev)) if len(mdev) else math.nan
        # C3's rule: MAX and RMS within 10 % (the spreads over eps and the ensemble deviations)
        checks = [s[f"{b_}_{k}"] for b_ in ("exact", "mismatch", "bench") for k in ("spread", "max_spread")]
        checks += [s["ensemble_dev_max"], s["ensemble_max_dev_max"]]
        loss = [s[f"{b_}_nominal_change"] for b_ in ("exact", "mismatch", "bench")]
        s["meets_target"] = bool(
            all(c <= TARGET for c in checks) and all(x <= TARGET for x in loss) and not s["failed"]
        )
        out.append(s)
    return out


def _pct(x):
    return "n/a" if not math.isfinite(x) else f"{100 * x:+.0f} %"


def report(summ: list[dict], members: int, seconds: float, rc: dict | None = None) -> str:
    from ..control.gfntsmc import RC_DEFAULTS

    rcp = {**{k: v for k, v in RC_DEFAULTS.items() if k != "rc_period"}, **(rc or {})}
    opts = "".join(f" --{k.replace('_', '-')} {v}" for k, v in (rc or {}).items())
    ln = [
        "# GFNTSMC robustness: the law, integral action, repetitive control",
        "",
        f"`python -m nanopos.experiments.robust_rc --members {members}{opts}` ({seconds:.0f} s). "
        f"Triangles +/-10 um, inverse Bouc-Wen feedforward on, {TRANSIENT} periods of transient "
        "then 3 measured; every a_k x (1 + eps), eps 0-20 %, on the exact, mismatch and bench "
        f"plants, and an ensemble of {members} bench plants (member 0 = the bench plant). "
        f"Target (C3's rule): every spread of RMS and of MAX, every ensemble deviation of RMS and of "
        f"MAX, and the nominal change within {TARGET:.0%}. Variants: `law`; `ki` "
        f"(ki_e = 2 pi 100 1/s); `rc` (rc_period = 1/f, "
        + ", ".join(f"{k} = {v}" for k, v in rcp.items())
        + ").",
        "",
        "| design | f [Hz] | variant | exact RMS eps 0 / 20 % [nm] | spread RMS / MAX | mismatch spread "
        "RMS / MAX | bench RMS eps 0 / 20 % [nm] | spread RMS / MAX | ensemble median / max [nm] | max dev "
        "RMS / MAX | nominal change exact / bench | chatter max | amp-limited steps max | meets |",
        "|---|---|---|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for s in summ:
        ln.append(
            f"| {s['design']} | {s['frequency']:g} | {s['variant']} | "
            f"{1e3 * s['exact_rms0']:.1f} / {1e3 * s['exact_rms20']:.1f} | "
            f"{_pct(s['exact_spread'])} / {_pct(s['exact_max_spread'])} | "
            f"{_pct(s['mismatch_spread'])} / {_pct(s['mismatch_max_spread'])} | "
            f"{1e3 * s['bench_rms0']:.1f} / {1e3 * s['bench_rms20']:.1f} | "
            f"{_pct(s['bench_spread'])} / {_pct(s['bench_max_spread'])} | "
            f"{1e3 * s['ensemble_rms_median']:.1f} / {1e3 * s['ensemble_rms_max']:.1f} | "
            f"{_pct(s['ensemble_dev_max'])} / {_pct(s['ensemble_max_dev_max'])} | "
            f"{_pct(s['exact_nominal_change'])} / {_pct(s['bench_nominal_change'])} | "
            f"{100 * s['chatter_max']:.2f} % | {s['limited_max']} | {'yes' if s['meets_target'] else 'no'}"
            + (f" (failed: {', '.join(s['failed'])})" if s["failed"] else "")
            + " |"
        )
    return "\n".join(ln) + "\n"


def learning_curves(periods: int = 20, rc: dict | None = None) -> dict:
    """RMS error per period [um] of the shipped GFNTSMC, law / ki / rc, on the exact plant at
    eps 0 and 20 % and on the bench plant at eps 0 and 20 %, 50 Hz."""
    f = 50.0
    spp = round(1.0 / (f * 5e-5))
    out = {}
    for pname, pl in (
        ("exact", {}),
        ("exact eps 20 %", {"eps": 0.2}),
        ("bench", dict(bench.BENCH)),
        ("bench eps 20 %", {**bench.BENCH, "eps": 0.2}),
    ):
        for variant in ("law", "ki", "rc"):
            r = run_triangle(
                "GfntsmcController",
                _variant({"feedforward": True}, variant, f, rc),
                pl,
                f,
                transient_periods=periods - 3,
                keep=True,
            )
            e = r["result"]["plant.y"] - r["result"]["ref.y_ref"]
            e = e[: periods * spp].reshape(periods, spp)
            out[(pname, variant)] = np.sqrt(np.mean(e * e, axis=1))
    return out


def plot_learning(curves: dict, path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = sorted({p for p, _ in curves}, key=lambda p: [k[0] for k in curves].index(p))
    fig, axes = plt.subplots(1, len(names), figsize=(4 * len(names), 3.4), sharey=True)
    for ax, pname in zip(axes, names, strict=True):
        labels = {"law": "law", "ki": "integral action", "rc": "repetitive control"}
        for variant, style in (("law", "-"), ("ki", "--"), ("rc", "-")):
            y = 1e3 * curves[(pname, variant)]
            ax.semilogy(
                np.arange(1, len(y) + 1),
                y,
                style,
                marker="o" if variant == "rc" else None,
                ms=3,
                label=labels[variant],
            )
        ax.axvspan(len(y) - 2.5, len(y) + 0.5, color="0.9", zorder=0)
        ax.set_title(pname, fontsize=10)
        ax.set_xlabel("period (50 Hz)")
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("RMS error per period [nm]")
    axes[0].legend(fontsize=8)
    fig.suptitle("shipped GFNTSMC + ff: error per period (shaded: the three measured periods)", fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m nanopos.experiments.robust_rc", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("--members", type=int, default=20)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", type=Path, default=ROOT / "results" / "robust_rc_ensemble")
    ap.add_argument("--designs", nargs="*", default=None, help="subset of shipped, tuned, tuned_corners")
    ap.add_argument("--rc-gain", type=float, help="rc_gain of the rc variant (default: the FMU default)")
    ap.add_argument("--rc-lead", type=int, help="rc_lead of the rc variant")
    ap.add_argument("--rc-order", type=int, help="rc_order of the rc variant")
    a = ap.parse_args(argv)
    rc = {
        k: v
        for k, v in (("rc_gain", a.rc_gain), ("rc_lead", a.rc_lead), ("rc_order", a.rc_order))
        if v is not None
    }
    if a.members < 2:
        ap.error(f"--members {a.members}: needs at least 2 (member 0 is the bench plant)")
    cs = cases(a.members, rc=rc)
    if a.designs:
        unknown = set(a.designs) - {c[0] for c in cs}
        if unknown:
            ap.error(f"--designs: unknown {sorted(unknown)}; known: {sorted({c[0] for c in cs})}")
        cs = [c for c in cs if c[0] in a.designs]
    t0 = time.perf_counter()
    with task_pool(a.jobs) as pool:
        rows = list(pool.map(_run, cs))
    dt = time.perf_counter() - t0
    summ = summarise(rows)
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "runs.json").write_text(json.dumps(rows, indent=1, default=float))
    (a.out / "summary.json").write_text(json.dumps(summ, indent=1, default=float))
    text = report(summ, a.members, dt, rc)
    if not a.designs or "shipped" in a.designs:
        plot_learning(learning_curves(TRANSIENT + 3, rc), a.out / "learning.png")
        text += (
            "\n![error per period](learning.png)\n\n`learning.png`: RMS error per period of the "
            "shipped GFNTSMC, law / integral action / repetitive control, from the start of the scan "
            "(the shaded periods are the measured ones).\n"
        )
    (a.out / "report.md").write_text(text)
    print(text)
    print(f"wrote {a.out}/report.md, summary.json, runs.json ({len(rows)} runs, {dt:.0f} s)")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
