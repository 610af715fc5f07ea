"""Tuning decided over optimiser seeds, judged on held-out plants.

    python -m nanopos.experiments.tune_seeds [--seeds 0 1 2 3 4] [--trials N] [--members K]
        [--held-out M] [--held-out-sub M2] [--corner-time T] [--jobs J] [--out DIR]
        [--models ...] [--report-only]

For every seed and controller: ``tune.tune`` with the **physical** search boxes
(``tune.PHYSICAL``: the same loop-frequency range for all), the **same start** for all (trial
0 = the box centre), the **same stopping rule** (``tune.plateau_reached``: after 2/3 of the
budget, stop when the best feasible J moved < 1 % over the last third), the tuning ensemble
``physics.bench.ensemble(K, 0)`` (the same plants for every seed: the seed moves the optimiser
only).  Then every chosen design is evaluated

* on the **held-out** ensemble ``physics.bench.held_out_ensemble(M, 0)`` (disjoint from the
  tuning plants: other draws, no shared member, no shared noise seed; checked here and in the
  tests): feedforward on at 50 and 200 Hz (the tuning's frequencies) on all M members; on the
  first ``M2`` of them (the compute budget) also 25 and 100 Hz, GFNTSMC at eps 5, 10, 20 %
  (50 Hz) and the other controllers with feedforward off;
* on the tuning ensemble (feedforward on), for the figure beside it;
* GFNTSMC's design and its own linear law (alpha, phi2, phi3 = 1e-9) through the settling
  scenario (``fair_figures.settling``: 10 um initial error, +1 um disturbance step, -10 um
  reference step) on every held-out and tuning member, for C5.

The verdicts C1-C5 are computed **per seed** from the held-out runs (statistic: the median
over the members; C4: the largest chatter share of any member; C5: ``fair_report.c5_verdict``
on the median settling times, per band of 1 / 2 / 5 %) and stated with the share of seeds for
which they hold; C6 (``fair_report.c6_verdict``, the published set) is one run for every seed:
that set is not tuned.  A run whose
error exceeds the scan amplitude or whose command is clamped in more than 5 % of its measured
steps is *diverged* (``records.DIVERGED_CLAMP_SHARE``) and excluded, and counted.  A controller
without a feasible design in a seed is not ranked in that seed (the report says so).

Resume: each finished (seed, controller) tuning is ``seed<S>/<Model>.json`` (written whole
via a temporary file and a rename), each finished evaluation ``eval/seed<S>_<Model>.json``
and each seed's settling runs ``settle/seed<S>.json`` (redone when the design changed);
a rerun with the same settings skips them, and an interrupted one restarts cleanly (nothing
partial is ever read).  Output beside them: ``summary.json``, ``report.md``,
``j_spread.png`` (J per controller over the seeds, box plots), ``heldout_rms.png`` (held-out
RMS per frequency with error bars over seeds and plants).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time
from pathlib import Path

import numpy as np

from ..physics.bench import ensemble, held_out_ensemble, shared_members
from ..studies.fair_study import evaluate
from . import tune as _tune
from .fair_figures import LINEAR_LAW, settling
from .fair_report import (
    CHATTER_MAX,
    FREQS,
    NAMES,
    ORDER,
    ROBUST_CHANGE,
    SETTLE_BANDS,
    SETTLE_EVENTS,
    c5_verdict,
    c6_verdict,
)
from .records import DIVERGED_CLAMP_SHARE

__all__ = [
    "main",
    "run_campaign",
    "evaluate_design",
    "settle_design",
    "verdicts_of_seed",
    "c5_of_seed",
    "spread",
    "make_report",
]
#: the frequencies run on every held-out member (the tuning's); the others, the eps runs and
#: feedforward off on the first ``--held-out-sub`` members only (the compute budget)
FULL_FREQS = (50.0, 200.0)
EPS = (0.05, 0.10, 0.20)
TUNING_ENSEMBLE_SEED = 0
HELD_OUT_SEED = 0


def _write_json(path: Path, doc, indent=1) -> None:
    tmp = path.with_name(path.name + f".tmp{os.getpid()}")
    tmp.write_text(json.dumps(doc, indent=indent, default=float))
    os.replace(tmp, path)


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def _settings_match(doc, settings: dict) -> bool:
    return doc is not None and doc.get("settings") == settings


def diverged(r: dict) -> bool:
    """The fair report's rule: failed / error above the amplitude, or clamped > 5 %."""
    if r.get("status") != "ok":
        return True
    return r["saturated"] > DIVERGED_CLAMP_SHARE * r["steps"]


def _cases(model, plants, freqs, ff, corner_time, tag, eps=0.0):
    ref = {"corner_time": corner_time} if corner_time > 0.0 else None
    out = []
    for i, p in enumerate(plants):
        pl = dict(p)
        if eps:
            pl["eps"] = eps
        for f in freqs:
            out.append(
                {
                    "model": model,
                    "plant": pl,
                    "frequency": f,
                    "ref": ref,
                    "member": i,
                    "tag": tag,
                    "ff": ff,
                    "eps": eps,
                }
            )
    return out


def evaluate_design(model, params, held, held_off, tuning, corner_time, pool) -> list[dict]:
    """Every run of one design (module doc); each row: tag, ff, eps, member, frequency and
    the metrics of ``fair_study.run_triangle``."""
    cases = _cases(model, held, FULL_FREQS, True, corner_time, "held")
    cases += _cases(
        model, held_off, tuple(f for f in FREQS if f not in FULL_FREQS), True, corner_time, "held"
    )
    cases += _cases(model, tuning, FREQS, True, corner_time, "tuning")
    if model == "GfntsmcController":
        for e in EPS:
            cases += _cases(model, held_off, (50.0,), True, corner_time, "held", eps=e)
    else:
        cases += _cases(model, held_off, FREQS, False, corner_time, "held")
    ps = [{**params, "feedforward": c["ff"]} for c in cases]
    rows = []
    for c, r in zip(cases, pool.map(evaluate, ps, cases), strict=True):
        row = {k: c[k] for k in ("tag", "ff", "eps", "member", "frequency")}
        row.update(
            {
                k: float(f"{v:.6g}") if isinstance(v, float) else v
                for k, v in r.items()
                if k not in ("model", "frequency")
            }
        )
        row["diverged"] = diverged(r)
        rows.append(row)
    return rows


def _settle(model, params, plant) -> list[list[float]]:
    """``fair_figures.settling``, a run that fails (divergence guard) never settles: inf."""
    try:
        return settling(model, params, plant)
    except (ArithmeticError, ValueError):
        return [[math.inf] * len(SETTLE_BANDS) for _ in SETTLE_EVENTS]


def settle_design(params, held, tuning, pool) -> list[dict]:
    """C5's runs of one GFNTSMC design: the settling scenario of ``fair_figures.settling``
    (10 um initial error, +1 um disturbance step, -10 um reference step; feedforward on) on
    every held-out and tuning member, for the design and for its own linear law (alpha,
    phi2, phi3 = 1e-9).  Each row: tag, member, law (``design`` / ``linear``), times [s] per
    event and band."""
    cases = [
        (tag, i, law, plant)
        for tag, plants in (("held", held), ("tuning", tuning))
        for i, plant in enumerate(plants)
        for law in ("design", "linear")
    ]
    ps = [{**params, **LINEAR_LAW} if law == "linear" else dict(params) for _, _, law, _ in cases]
    times = pool.map(_settle, ["GfntsmcController"] * len(cases), ps, [c[3] for c in cases])
    return [
        {"tag": tag, "member": i, "law": law, "times": t}
        for (tag, i, law, _), t in zip(cases, times, strict=True)
    ]


def c5_of_seed(rows, feasible: bool, tag: str = "held"):
    """C5 of one seed (``fair_report.c5_verdict``) on the median settling time over the
    members of ``tag``, per event and band.  Returns ``(holds, {band: holds}, the numbers)``."""
    med = {}
    for law in ("design", "linear"):
        t = np.array([r["times"] for r in rows if r["tag"] == tag and r["law"] == law], float)
        if not len(t):
            return None, {}, "no settling runs"
        med[law] = np.median(t, axis=0).tolist()
    ok, per, txt = c5_verdict(med["design"], med["linear"])
    note = "" if feasible else " (GFNTSMC has no feasible design in this seed)"
    return ok and feasible, per, f"median member, GFNTSMC vs its linear law: {txt}{note}"


def _med(rows, key, **sel):
    v = [r[key] for r in rows if not r["diverged"] and all(r[k] == val for k, val in sel.items())]
    return float(np.median(v)) if v else math.nan


def _stats(rows, key, **sel):
    v = np.array([r[key] for r in rows if not r["diverged"] and all(r[k] == val for k, val in sel.items())])
    n_div = sum(1 for r in rows if r["diverged"] and all(r[k] == val for k, val in sel.items()))
    if not len(v):
        return {"n": 0, "diverged": n_div}
    q = np.percentile(v, [0, 25, 50, 75, 100])
    return {
        "n": int(len(v)),
        "diverged": n_div,
        "min": q[0],
        "q1": q[1],
        "median": q[2],
        "q3": q[3],
        "max": q[4],
    }


def verdicts_of_seed(evals: dict, feasible: dict, tag: str = "held") -> dict:
    """C1-C4 of one seed from its runs (``evals[model]`` = rows); ``feasible[model]``: the
    design is feasible.  Returns ``{claim: (holds: bool | None, the numbers: str)}``."""
    out = {}
    g = "GfntsmcController"
    ranked = [m for m in ORDER if m in evals and feasible.get(m)]
    if g not in evals:
        return {c: (None, "GFNTSMC not tuned") for c in ("C1", "C2", "C3", "C4")}
    gf = evals[g]
    g_note = "" if feasible.get(g) else " (GFNTSMC has no feasible design in this seed)"
    # C1: GFNTSMC + ff has the lowest median MAX and RMS of every other ranked design, ff on / off
    fails = []
    for f in FREQS:
        for key, lab in (("rms", "RMS"), ("max", "MAX")):
            gv = _med(gf, key, tag=tag, ff=True, eps=0.0, frequency=f)
            for m in ranked:
                if m == g:
                    continue
                for ff in (True, False):
                    ov = _med(evals[m], key, tag=tag, ff=ff, eps=0.0, frequency=f)
                    if ov == ov and not gv < ov:
                        fails.append(
                            f"{f:g} Hz {lab}: {NAMES[m]} ff {'on' if ff else 'off'} {ov:.3f} <= {gv:.3f}"
                        )
    c1 = feasible.get(g, False) and not fails
    out["C1"] = (c1, ("; ".join(fails[:4]) + (" ..." if len(fails) > 4 else "") or "GFNTSMC lowest") + g_note)
    # C2: RMS ratio against PPF-I (ff off / on) at 100 and 200 Hz below 0.5
    p = "PpfiController"
    if p not in evals:
        out["C2"] = (None, "PPF-I not tuned")
    elif not feasible.get(p):
        out["C2"] = (None, "not testable: PPF-I has no feasible design in this seed")
    else:
        parts, good = [], feasible.get(g, False)
        for f in (100.0, 200.0):
            gv = _med(gf, "rms", tag=tag, ff=True, eps=0.0, frequency=f)
            for ff in (False, True):
                pv = _med(evals[p], "rms", tag=tag, ff=ff, eps=0.0, frequency=f)
                if tag == "tuning" and not ff:
                    continue
                if pv != pv and any(
                    r["diverged"] for r in evals[p] if _sel(r, tag, ff, f)
                ):  # every PPF-I run diverged: no data (as in the fair report), not a failure
                    parts.append(f"{f:g} Hz ff {'on' if ff else 'off'}: PPF-I diverged (excluded)")
                    continue
                r = gv / pv if pv == pv and pv else math.nan
                good &= r < 0.5
                parts.append(f"{f:g} Hz ff {'on' if ff else 'off'} {100 * r:.0f} %")
        out["C2"] = (bool(good), ", ".join(parts) + g_note)
    # C3: GFNTSMC, eps 5-20 % at 50 Hz: per member the largest change of MAX or RMS; median member
    worst = []
    for mem in sorted({r["member"] for r in gf if r["tag"] == tag}):
        base = [
            r
            for r in gf
            if r["tag"] == tag and r["member"] == mem and r["eps"] == 0.0 and r["frequency"] == 50.0
        ]
        pert = [r for r in gf if r["tag"] == tag and r["member"] == mem and r["eps"] > 0.0]
        if not base or not pert:
            continue
        b = base[0]
        if b["diverged"] or any(r["diverged"] for r in pert):
            worst.append(math.inf)
            continue
        worst.append(max(max(abs(r["rms"] / b["rms"] - 1.0), abs(r["max"] / b["max"] - 1.0)) for r in pert))
    if worst:
        w = float(np.median(worst))
        out["C3"] = (w <= ROBUST_CHANGE, f"median member's largest change {100 * w:.0f} % (bound 10 %)")
    else:
        out["C3"] = (None, "no eps runs")
    # C4: chatter < 1 % in every held-out run of GFNTSMC + ff
    ch = [r["chatter"] for r in gf if r["tag"] == tag and r["ff"] and not r["diverged"]]
    nd = sum(1 for r in gf if r["tag"] == tag and r["ff"] and r["diverged"])
    c4 = bool(ch) and max(ch) < CHATTER_MAX and nd == 0
    out["C4"] = (
        c4,
        f"largest chatter share {100 * max(ch, default=math.nan):.2f} %" + (f"; {nd} diverged" if nd else ""),
    )
    return out


def spread(values) -> dict:
    v = np.asarray([x for x in values if x is not None and math.isfinite(x)], float)
    if not len(v):
        return {"n": 0}
    q = np.percentile(v, [0, 25, 50, 75, 100])
    return {
        "n": int(len(v)),
        "min": q[0],
        "q1": q[1],
        "median": q[2],
        "q3": q[3],
        "max": q[4],
        "iqr": q[3] - q[1],
    }


def run_campaign(a, log=print) -> dict:
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    (out / "eval").mkdir(exist_ok=True)
    tuning = ensemble(a.members, TUNING_ENSEMBLE_SEED)
    held = held_out_ensemble(a.held_out, HELD_OUT_SEED)
    held_off = held[: a.held_out_sub]
    shared = shared_members(tuning, held)
    if shared:
        raise RuntimeError(f"held-out ensemble shares with the tuning ensemble: {shared[:3]}")
    settings = {
        "trials": a.trials,
        "members": a.members,
        "corner_time": a.corner_time,
        "space": "physical",
        "start": "centre",
        "stop_rule": "plateau 1 % over the last third",
        "tuning_ensemble_seed": TUNING_ENSEMBLE_SEED,
    }
    ev_settings = {
        **settings,
        "held_out": a.held_out,
        "held_out_sub": a.held_out_sub,
        "held_out_seed": HELD_OUT_SEED,
    }
    from tqdm import tqdm

    from .runner import task_pool

    todo = [(s, m) for s in a.seeds for m in a.models]
    done = {"tune": 0, "eval": 0, "settle": 0}
    t0 = time.perf_counter()
    with task_pool(a.jobs) as pool:
        bar = tqdm(todo, desc="tune", unit="design", disable=a.quiet, file=sys.stderr)
        for s, m in bar:
            bar.set_postfix_str(f"seed {s} {NAMES[m]}")
            d = out / f"seed{s}"
            d.mkdir(exist_ok=True)
            f = d / f"{m}.json"
            doc = _read_json(f)
            if not _settings_match(doc, settings):
                done["tune"] += 1
                sm = _tune.tune(
                    m,
                    a.trials,
                    a.members,
                    s,
                    pool,
                    log=None,
                    corner_time=a.corner_time,
                    space="physical",
                    start="centre",
                    ensemble_seed=TUNING_ENSEMBLE_SEED,
                    stop_rule=True,
                )
                _tune.write_params(d / f"{m}.toml", sm)
                doc = {"settings": settings, "summary": sm}
                _write_json(f, doc)
            sm = doc["summary"]
            e = out / "eval" / f"seed{s}_{m}.json"
            edoc = _read_json(e)
            if not _settings_match(edoc, ev_settings):
                rows = evaluate_design(m, sm["best"]["params"], held, held_off, tuning, a.corner_time, pool)
                _write_json(e, {"settings": ev_settings, "rows": rows}, indent=None)
                done["eval"] += 1
            if m == "GfntsmcController":
                (out / "settle").mkdir(exist_ok=True)
                st = out / "settle" / f"seed{s}.json"
                st_settings = {**ev_settings, "params": sm["best"]["params"]}
                if not _settings_match(_read_json(st), st_settings):
                    rows = settle_design(sm["best"]["params"], held, tuning, pool)
                    _write_json(st, {"settings": st_settings, "rows": rows}, indent=None)
                    done["settle"] += 1
            if log and not a.quiet:
                b = sm["best"]
                tqdm.write(
                    f"seed {s} {NAMES[m]}: J = {b['J']:.4g} um ({'feasible' if b['feasible'] else 'INFEASIBLE'}), "
                    f"{sm['trials_run']}/{sm['trials']} trials, {sm['wall_s']:.0f} s",
                    file=sys.stderr,
                )
    return {"wall_s": time.perf_counter() - t0, "settings": ev_settings, "computed": done}


def _load(out: Path, seeds, models):
    tuned, evals, settles = {}, {}, {}
    for s in seeds:
        for m in models:
            doc = _read_json(out / f"seed{s}" / f"{m}.json")
            ev = _read_json(out / "eval" / f"seed{s}_{m}.json")
            if doc and ev:
                tuned[(s, m)] = doc["summary"]
                evals[(s, m)] = ev["rows"]
        st = _read_json(out / "settle" / f"seed{s}.json")
        g = tuned.get((s, "GfntsmcController"))
        if st and g and st["settings"].get("params") == g["best"]["params"]:
            settles[s] = st["rows"]
    return tuned, evals, settles


def _fmt(st, nd=3):
    if not st or not st.get("n"):
        return "-"
    return (
        f"{st['median']:.{nd}f} [{st['q1']:.{nd}f}-{st['q3']:.{nd}f}] ({st['min']:.{nd}f}-{st['max']:.{nd}f})"
    )


def _freq_rows(models, seeds, evals, tag: str, key: str) -> list[str]:
    """One table row per controller: ``key`` (rms, max) of its feedforward-on runs on the
    ``tag`` plants (held, tuning) over the seeds, a cell per scan frequency."""
    out = []
    for m in models:
        cells = []
        for f in FREQS:
            rows = [r for s in seeds if (s, m) in evals for r in evals[(s, m)] if _sel(r, tag, True, f)]
            cells.append(_fmt(_stats(rows, key)))
        out.append(f"| {NAMES[m]} | " + " | ".join(cells) + " |")
    return out


def make_report(out: Path, seeds, models, wall_s=None, shares=None) -> dict:
    """``summary.json``, ``report.md`` and the plots from the files of a campaign."""
    out = Path(out)
    tuned, evals, settles = _load(out, seeds, models)
    seeds = [s for s in seeds if any((s, m) in tuned for m in models)]
    models = [m for m in ORDER if m in models and any((s, m) in tuned for s in seeds)]
    if not seeds:
        raise RuntimeError(f"{out}: no finished (seed, controller) in this folder")
    any_s = tuned[(seeds[0], models[0])]
    ev_first = _read_json(out / "eval" / f"seed{seeds[0]}_{models[0]}.json")["settings"]
    summary = {"seeds": seeds, "models": models, "settings": ev_first, "wall_s": wall_s, "controllers": {}}
    lines = [
        "# Tuning over optimiser seeds, verdicts on held-out plants",
        "",
        f"`python -m nanopos.experiments.tune_seeds --seeds {' '.join(map(str, seeds))} --trials "
        f"{any_s['trials']} --members {any_s['members']} --held-out {ev_first['held_out']} --held-out-sub "
        f"{ev_first['held_out_sub']}"
        + (f" --corner-time {any_s['corner_time']:g}" if any_s.get("corner_time") else "")
        + "`"
        + (f" ({wall_s:.0f} s)" if wall_s else ""),
        "",
        f"Search: the physical boxes of `tune.PHYSICAL` (loop frequency f_c {_tune.F_C[0]:g}-{_tune.F_C[1]:g} Hz "
        "for every controller), trial 0 = the box centre for all, optuna TPE seeded per row, at most "
        f"{any_s['trials']} trials, stopped when the best feasible J moved < 1 % over the last third of "
        f"the budget. Tuning ensemble: `ensemble({any_s['members']}, {TUNING_ENSEMBLE_SEED})` "
        f"(the same for every seed). Held-out: `held_out_ensemble({ev_first['held_out']}, {HELD_OUT_SEED})`, "
        "disjoint from it (no shared member, noise seed or drawn value); 50 and 200 Hz on every "
        f"member, 25 and 100 Hz, eps and feedforward off on its first {ev_first['held_out_sub']} members. "
        "Cells: median [IQR] (min-max).",
        "",
        "## J per controller over the seeds (tuning ensemble, um)",
        "",
        "| controller | feasible seeds | J: median [IQR] (min-max) | trials run | held-out J | "
        "held-out / tuning J | stable trials (share) |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in models:
        rows = [(s, tuned[(s, m)]) for s in seeds if (s, m) in tuned]
        feas = [s for s, t in rows if t["best"]["feasible"]]
        Js = [t["best"]["J"] for s, t in rows if t["best"]["feasible"]]
        hJ = []
        ratio = []
        hJ_seed = {}
        for s, t in rows:
            ev = evals[(s, m)]
            p = {f: _pct95(ev, f) for f in _tune.TUNE_FREQS}
            jh = math.sqrt(p[50.0] * p[200.0])
            hJ_seed[s] = jh
            if t["best"]["feasible"]:
                hJ.append(jh)
                ratio.append(jh / t["best"]["J"])
        stable = [
            sum(1 for h in t["history"] if h["constraints"].get("stable", 1.0) <= 0.0) / len(t["history"])
            for s, t in rows
        ]
        runs = [t["trials_run"] for s, t in rows]
        summary["controllers"][m] = {
            "feasible_seeds": feas,
            "J": spread(Js),
            "J_per_seed": {s: t["best"]["J"] for s, t in rows},
            "feasible_per_seed": {s: t["best"]["feasible"] for s, t in rows},
            "J_held_out": spread(hJ),
            "J_held_out_per_seed": hJ_seed,
            "held_over_tuning": spread(ratio),
            "stable_share": spread(stable),
            "trials_run": runs,
            "params_per_seed": {s: t["best"]["params"] for s, t in rows},
        }
        lines.append(
            f"| {NAMES[m]} | {len(feas)}/{len(rows)} | {_fmt(spread(Js))} | {min(runs)}-{max(runs)} | "
            f"{_fmt(spread(hJ))} | {_fmt(spread(ratio), 2)} | {_fmt(spread(stable), 2)} |"
        )
    no_feas = [NAMES[m] for m in models if not summary["controllers"][m]["feasible_seeds"]]
    lines += [
        "",
        "Held-out J: the same J = sqrt(P95 RMS 50 Hz x P95 RMS 200 Hz) on the held-out ensemble. "
        + (
            f"**No feasible design in any seed: {', '.join(no_feas)}** (not ranked). "
            if no_feas
            else "Every controller has a feasible design in at least one seed. "
        )
        + "A controller is ranked in a seed only with a feasible design there.",
        "",
        "Ranking by J per seed (feasible designs only; tuning plants / held-out plants):",
        "",
    ]
    summary["ranking"] = {}
    for s in seeds:
        rk = {}
        for key in ("J_per_seed", "J_held_out_per_seed"):
            js = [
                (summary["controllers"][m][key][s], m)
                for m in models
                if summary["controllers"][m]["feasible_per_seed"].get(s)
                and s in summary["controllers"][m][key]
            ]
            rk[key] = [m for _, m in sorted(js)]
        summary["ranking"][s] = rk
        lines.append(
            f"* seed {s}: "
            + (" < ".join(NAMES[m] for m in rk["J_per_seed"]) or "none feasible")
            + " / "
            + (" < ".join(NAMES[m] for m in rk["J_held_out_per_seed"]) or "none feasible")
        )
    firsts = [summary["ranking"][s]["J_held_out_per_seed"][:1] for s in seeds]
    lines += [
        "",
        "First place on the held-out plants: "
        + ", ".join(f"{NAMES[m]} {sum(1 for f in firsts if f == [m])}/{len(seeds)}" for m in models)
        + ".",
        "",
    ]
    if shares:
        lines += [
            "## Stable share of each search box (uniform draws, linear loop)",
            "",
            "Share of uniform draws (log axes) from each box whose linear loop is stable on the nominal "
            "plant: `native` = a decade either side of each shipped parameter (the committed "
            "`nanopos tune` runs), `physical` = `tune.PHYSICAL` (this campaign). Stable trials of the "
            "campaign's searches: the J table above.",
            "",
            "| controller | native box | physical box | draws |",
            "|---|---|---|---|",
        ]
        for m in models:
            sh = shares.get(m, {})
            n, p = sh.get("native", {}), sh.get("physical", {})
            lines.append(
                f"| {NAMES[m]} | {100 * n.get('nominal', math.nan):.0f} % | "
                f"{100 * p.get('nominal', math.nan):.0f} % | {p.get('n', '-')} |"
            )
        lines += [""]
    # tracking tables with error bars
    lines += [
        "## Held-out tracking, feedforward on: RMS error [um] over seeds x plants",
        "",
        "| controller | " + " | ".join(f"{f:g} Hz" for f in FREQS) + " | diverged runs |",
        "|---|" + "---|" * (len(FREQS) + 1),
    ]
    track = {}
    for m in models:
        cells, ndiv = [], 0
        for f in FREQS:
            rows = [r for s in seeds if (s, m) in evals for r in evals[(s, m)] if _sel(r, "held", True, f)]
            st = _stats(rows, "rms")
            ndiv += st["diverged"]
            track[(m, f)] = st
            cells.append(_fmt(st))
        lines.append(f"| {NAMES[m]} | " + " | ".join(cells) + f" | {ndiv} |")
    lines += [
        "",
        "The same on the tuning ensemble (feedforward on, RMS um), beside it:",
        "",
        "| controller | " + " | ".join(f"{f:g} Hz" for f in FREQS) + " |",
        "|---|" + "---|" * len(FREQS),
    ]
    lines += _freq_rows(models, seeds, evals, "tuning", "rms")
    lines += [
        "",
        "## Held-out MAX error [um], feedforward on",
        "",
        "| controller | " + " | ".join(f"{f:g} Hz" for f in FREQS) + " |",
        "|---|" + "---|" * len(FREQS),
    ]
    lines += _freq_rows(models, seeds, evals, "held", "max")
    # verdicts per seed
    lines += [
        "",
        "## Verdicts per seed (held-out ensemble; tuning ensemble beside)",
        "",
        "C1-C4 as in `scenarios/fair.toml`'s report, with the median over the held-out members as the "
        "statistic (C4: every member). C5 as in the settling report (`fair_report.c5_verdict`: GFNTSMC "
        "settles sooner than its own linear law after the 10 um initial error and the -10 um reference "
        f"step, in each of the {' / '.join(f'{100 * b:g} %' for b in SETTLE_BANDS)} bands) on the median "
        "settling time over the members, every held-out member. C6 (the published set) is one run "
        "for all seeds: that set is not tuned.",
        "",
        "| claim | "
        + " | ".join(f"seed {s}" for s in seeds)
        + " | holds (held-out) | holds (tuning ensemble) |",
        "|---|" + "---|" * (len(seeds) + 2),
    ]
    per = {}
    for s in seeds:
        ev = {m: evals[(s, m)] for m in models if (s, m) in evals}
        fe = {m: tuned[(s, m)]["best"]["feasible"] for m in models if (s, m) in tuned}
        per[s] = (verdicts_of_seed(ev, fe, "held"), verdicts_of_seed(ev, fe, "tuning"))
    summary["verdicts"] = {}
    for s in seeds:
        fe = (
            tuned[(s, "GfntsmcController")]["best"]["feasible"]
            if (s, "GfntsmcController") in tuned
            else False
        )
        for i, tag in enumerate(("held", "tuning")):
            per[s][i]["C5"] = c5_of_seed(settles[s], fe, tag)[::2] if s in settles else (None, "not run")
            per[s][i]["C6"] = c6_verdict()
    for c in ("C1", "C2", "C3", "C4", "C5", "C6"):
        held = [per[s][0][c][0] for s in seeds]
        tun = [per[s][1][c][0] for s in seeds]
        n_h = sum(1 for v in held if v)
        n_t = sum(1 for v in tun if v)
        word = {True: "holds", False: "**fails**", None: "n/a"}
        cells = [
            f"{word[per[s][0][c][0]]}: " + ("one run for all seeds (below)" if c == "C6" else per[s][0][c][1])
            for s in seeds
        ]
        na = sum(1 for v in held if v is None)
        lines.append(
            f"| {c} | "
            + " | ".join(cells)
            + f" | {n_h}/{len(seeds)}{f' ({na} not testable)' if na else ''} | {n_t}/{len(seeds)} |"
        )
        summary["verdicts"][c] = {
            "held_out": f"{n_h}/{len(seeds)}",
            "tuning": f"{n_t}/{len(seeds)}",
            "per_seed": {s: {"held": per[s][0][c], "tuning": per[s][1][c]} for s in seeds},
        }
    bands = {
        b: sum(1 for s in seeds if s in settles and c5_of_seed(settles[s], True, "held")[1].get(b))
        for b in SETTLE_BANDS
    }
    summary["verdicts"]["C5"]["held_out_per_band"] = {b: f"{n}/{len(seeds)}" for b, n in bands.items()}
    lines += [
        "",
        "C5 per band on the held-out plants (GFNTSMC faster than its linear law after both large "
        "errors, median member): "
        + ", ".join(f"{100 * b:g} % band {n}/{len(seeds)} seeds" for b, n in bands.items())
        + ". C6 is the same run for every seed (the published set, exact plant, no tuning and no noise): "
        + c6_verdict()[1]
        + ".",
        "",
    ]
    lines += ["## Tuned designs per seed", ""]
    for m in models:
        lines.append(f"* {NAMES[m]}:")
        for s in seeds:
            if (s, m) in tuned:
                b = tuned[(s, m)]["best"]
                ps = ", ".join(f"{k} {v:.4g}" for k, v in b["params"].items() if k != "feedforward")
                lines.append(
                    f"  * seed {s}: J {b['J']:.4g} um{'' if b['feasible'] else ' (INFEASIBLE)'}; {ps}"
                )
    lines += [
        "",
        "Figures: `j_spread.png` (J over the seeds), `heldout_rms.png` (held-out RMS with error bars).",
        "",
    ]
    (out / "report.md").write_text("\n".join(lines) + "\n")
    _write_json(out / "summary.json", summary)
    _plots(out, summary, track, models)
    return summary


def _sel(r, tag, ff, f):
    return r["tag"] == tag and r["ff"] == ff and r["eps"] == 0.0 and r["frequency"] == f


def _pct95(rows, f):
    v = [r["rms"] if not r["diverged"] else 100.0 for r in rows if _sel(r, "held", True, f)]
    return float(np.percentile(v, 95)) if v else math.nan


def _plots(out, summary, track, models):
    import matplotlib
    import matplotlib.ticker

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    data, labels = [], []
    for m in models:
        c = summary["controllers"][m]
        js = [v for s, v in c["J_per_seed"].items() if c["feasible_per_seed"][s]]
        data.append(js or [math.nan])
        labels.append(f"{NAMES[m]} ({len(js)}/{len(c['J_per_seed'])} feasible)")
    ax.boxplot(data, whis=(0, 100))
    for i, js in enumerate(data, 1):
        ax.plot([i] * len(js), js, "o", ms=4, alpha=0.7)
    ax.set_xticks(range(1, len(labels) + 1), labels, fontsize=7)
    ax.set_ylabel("best feasible J [um] (tuning ensemble)")
    ax.set_title("J over optimiser seeds (whiskers: min-max)")
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "j_spread.png", dpi=110)
    plt.close(fig)

    fig, ax = plt.subplots(figsize=(6.5, 3.8))
    for i, m in enumerate(models):
        st = [track[(m, f)] for f in FREQS]
        fx = np.array(FREQS) * (1.0 + 0.04 * (i - 1.5))
        med = np.array([s.get("median", math.nan) for s in st])
        lo = med - np.array([s.get("q1", math.nan) for s in st])
        hi = np.array([s.get("q3", math.nan) for s in st]) - med
        ax.errorbar(fx, med, yerr=[lo, hi], fmt="o-", capsize=3, label=NAMES[m], color=f"C{i}")
        ax.plot(fx, [s.get("max", math.nan) for s in st], "v", color=f"C{i}", ms=4, alpha=0.6)
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xticks(FREQS, [f"{f:g}" for f in FREQS])
    ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
    ax.set_xlabel("triangle frequency [Hz]")
    ax.set_ylabel("held-out RMS error [um]")
    ax.set_title("median, IQR (bars) and max (triangles) over seeds x plants")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "heldout_rms.png", dpi=110)
    plt.close(fig)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m nanopos.experiments.tune_seeds", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3, 4])
    ap.add_argument("--models", nargs="+", default=list(ORDER), choices=list(ORDER))
    ap.add_argument("--trials", type=int, default=60)
    ap.add_argument("--members", type=int, default=4)
    ap.add_argument("--held-out", type=int, default=50)
    ap.add_argument("--held-out-sub", type=int, default=10)
    ap.add_argument("--corner-time", type=float, default=5e-4)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default="results/tune_seeds")
    ap.add_argument("--shares", type=int, default=0, help="also measure each box's stable share with N draws")
    ap.add_argument("--report-only", action="store_true", help="only rewrite the report from the folder")
    ap.add_argument("--quiet", action="store_true")
    a = ap.parse_args(argv)
    bad = [
        (n, v, lo)
        for n, v, lo in (
            ("--trials", a.trials, 3),
            ("--members", a.members, 1),
            ("--held-out", a.held_out, 1),
            ("--jobs", a.jobs, 1),
            ("--held-out-sub", a.held_out_sub, 0),
        )
        if v < lo
    ]
    if bad or a.held_out_sub > a.held_out or not a.corner_time >= 0.0 or min(a.seeds) < 0:
        n, v, lo = bad[0] if bad else ("--held-out-sub / --corner-time / --seeds", "", "")
        print(
            f"error: tune_seeds: {n} = {v}; allowed >= {lo}"
            if bad
            else f"error: tune_seeds: {n}: held-out-sub <= held-out, corner-time >= 0, seeds >= 0",
            file=sys.stderr,
        )
        return 2
    out = Path(a.out)
    wall = None
    if not a.report_only:
        r = run_campaign(a)
        wall = r["wall_s"]
        prev = _read_json(out / "summary.json")
        if not r["computed"]["tune"] and not r["computed"]["eval"] and prev and prev.get("wall_s"):
            wall += prev["wall_s"]  # a finished campaign resumed (e.g. C5's runs added): its total
    shares = None
    sf = out / "stable_shares.json"
    if a.shares:
        shares = {
            m: {sp: _tune.stable_share(m, sp, n=a.shares) for sp in ("native", "physical")} for m in a.models
        }
        _write_json(sf, shares)
    elif sf.is_file():
        shares = _read_json(sf)
    if wall is None:
        prev = _read_json(out / "summary.json")
        wall = prev.get("wall_s") if prev else None
    s = make_report(out, a.seeds, a.models, wall, shares)
    for c, v in s["verdicts"].items():
        print(
            f"{c}: holds for {v['held_out']} seeds on the held-out plants ({v['tuning']} on the tuning plants)"
        )
    for m, c in s["controllers"].items():
        print(f"{NAMES[m]}: J {_fmt(c['J'])} um, feasible in {len(c['feasible_seeds'])} seeds")
    print(f"-> {out / 'report.md'}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
