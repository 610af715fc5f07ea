"""The report of ``scenarios/fair.toml``: the tuned controllers side by side, their loop
figures, effort and chatter, the robustness runs and the verdicts C1-C6 on the paper's
claims, every number computed here from the run's CSVs and the controllers' parameters.
A user's controller FMU (a ``[models.X]`` of the scenario) is one more row of every table
(``n/a`` where our linearisation is needed) and has verdict rows of its own
(:func:`_user_verdicts`; docs/own-fmu.md).

:func:`is_fair` tells a fair run (a case of group ``fair``) from the others;
:func:`make_fair_report` writes the whole report (``report.make_report`` hands it over).
Error bars: a group ``<group>_noise`` repeats ``<group>``'s bench cases with other
``plant.noise_seed`` values (:func:`noise_runs`); under each table the report gives its bench
cells as median [min-max] over the seeds and the bench verdicts per seed
(:func:`noise_verdicts`), and the loop figures and J over the tuning seeds of
``[tuned] seeds_dir``.  C5 and C6 have one rule each (:func:`c5_verdict`,
:func:`c6_verdict`), shared with ``tune_seeds``.
"""

from __future__ import annotations

import functools
import json
import math
from pathlib import Path

import numpy as np

from .records import CaseRecord
from .results import read_csv

__all__ = [
    "is_fair",
    "make_fair_report",
    "CLAIMS",
    "is_settling",
    "make_settling_report",
    "settling_time",
    "c5_verdict",
    "c6_verdict",
    "noise_runs",
    "noise_verdicts",
    "spread_cell",
    "is_freqresp",
    "make_freqresp_report",
]

NAMES = {
    "GfntsmcController": "GFNTSMC",
    "LhosmcController": "LHOSMC",
    "PpfiController": "PPF-I",
    "PidController": "PID",
}
ORDER = ("GfntsmcController", "LhosmcController", "PpfiController", "PidController")
KI = "GfntsmcController+ki"  # GFNTSMC with the integral action of fair.toml's *_ki groups
NAMES[KI] = "GFNTSMC + integral action"
ORDER_ALL = ORDER + (KI,)
FREQS = (25.0, 50.0, 100.0, 200.0)
PLANTS = ("exact", "bench")
ROBUST_PLANTS = ("exact", "mismatch", "bench")
CHATTER_MAX = 0.01  # share of u energy above 5 kHz
ROBUST_CHANGE = 0.10  # relative change of the errors called "virtually unchanged"

#: the paper's claims, as the report tests them
CLAIMS = {
    "C1": (
        "Superior tracking (Table 1, Sec. 5): GFNTSMC with its feedforward has the lowest MAX "
        "and RMS error of all controllers at every frequency 25-200 Hz. Tested against every "
        "other tuned controller with and without the same feedforward, per plant."
    ),
    "C2": (
        "High-frequency margin (Sec. 4.2): at the higher scan frequencies (100, 200 Hz) "
        "GFNTSMC's errors are less than 50 % of PPF-I's. Tested on RMS against the tuned PPF-I "
        "without feedforward (the paper's configuration) and with it."
    ),
    "C3": (
        "Robustness (Sec. 4.3): with every a_k of Eq. 1 times (1 + eps), eps = 0-20 %, the "
        "50 Hz errors stay 'virtually unchanged'. Tested: MAX and RMS within 10 % of eps = 0."
    ),
    "C4": (
        "Chatter-free (Sec. 1, Remark 2): the control is continuous for triangles. Tested: "
        "less than 1 % of the energy of u - mean(u) above 5 kHz, at every frequency, with "
        "feedforward, both plants."
    ),
    "C5": (
        "Global fast finite-time convergence (Sec. 3): the fast-terminal terms converge from "
        "large errors faster than a linear sliding law. Tested by the settling scenario "
        "(large initial error, step disturbance) where it has been run."
    ),
    "C6": (
        "The published parameter set (Sec. 4.1, n = 10) gives the reported closed loop. Tested: "
        "that set tracks the 50 Hz triangle on the exact plant with an RMS error below 1 um "
        "(the paper reports 0.57 um)."
    ),
}


def is_settling(meta) -> bool:
    return any(c.get("group") == "settle" for c in meta.get("cases", []))


#: the events of scenarios/settling.toml: (time [s], what, step size [um], end of its window [s])
SETTLE_EVENTS = (
    (0.0, "initial error 10 um", 10.0, 0.05),
    (0.05, "disturbance step +1 um", 1.0, 0.1),
    (0.1, "reference step -10 um", 10.0, 0.2),
)
SETTLE_BAND = 0.02  # share of the step


def settling_time(t, e, t0, t1, band):
    """Time from t0 until |e| stays inside ``band`` up to t1 (inf if it is outside at t1)."""
    w = (t >= t0) & (t < t1)
    tt, ee = t[w], np.abs(e[w])
    out = np.nonzero(ee > band)[0]
    if len(out) == 0:
        return 0.0
    if out[-1] == len(ee) - 1:
        return math.inf
    return float(tt[out[-1] + 1] - t0)


#: the settling bands the report gives (shares of the step): C5 is stated over all three
SETTLE_BANDS = (0.01, 0.02, 0.05)
#: C5 is decided on the events with a large error (the 10 um initial error, the -10 um step)
C5_EVENTS = tuple(k for k, ev in enumerate(SETTLE_EVENTS) if ev[2] >= 10.0)
SETTLE_TIE = 5e-5  # s: settling times this close are a tie (one communication step)
LINEAR_LAW_NAME = "GFNTSMC linear law"


def fmt_ms(v):
    return "inf" if math.isinf(v) else f"{1e3 * v:.2f}"


def c5_verdict(gf, lin):
    """C5 from settling times [s] of GFNTSMC (``gf[k][j]``: event k of :data:`SETTLE_EVENTS`,
    band j of :data:`SETTLE_BANDS`) and of its own linear law (``lin``, the same layout).

    It holds in a band when GFNTSMC settles sooner than its linear law, by more than a tie
    (:data:`SETTLE_TIE`), after every large-error event (:data:`C5_EVENTS`); C5 holds when it
    holds in every band.  Returns ``(holds, {band: holds}, the numbers)``."""
    per, parts = {}, []
    for j, b in enumerate(SETTLE_BANDS):
        good, cells = True, []
        for k in C5_EVENTS:
            g, n = gf[k][j], lin[k][j]
            good &= bool(g < n - SETTLE_TIE)
            cells.append(f"{fmt_ms(g)} vs {fmt_ms(n)}")
        per[b] = good
        parts.append(f"{100 * b:g} %: {', '.join(cells)} ms ({'faster' if good else 'not faster'})")
    return all(per.values()), per, "; ".join(parts)


def make_settling_report(folder, meta, summary: list) -> str:
    lines = list(summary)
    bands = " / ".join(f"{100 * b:g} %" for b in SETTLE_BANDS)
    lines += [
        "## Settling times",
        "",
        f"Time from each event until |e| = |y - y_ref| stays within {bands} of the step (inf: not "
        "inside by the next event); peak |e| after the event [um]. `linear law` = GFNTSMC with "
        "alpha, phi2, phi3 = 1e-9 (fast-terminal and power terms off, the same linear reaching gain "
        "phi1). The fastest controller per event and band is named below the table.",
        "",
        "| plant | controller | " + " | ".join(f"{w} ({bands})" for _, w, _, _ in SETTLE_EVENTS) + " |",
        "|---|---|" + "---|" * len(SETTLE_EVENTS),
    ]
    rows, times, mats = [], {}, {}
    for c in meta["cases"]:
        name = LINEAR_LAW_NAME if c["group"] == "settle_linear" else NAMES.get(_model(c), _model(c))
        if c.get("status") != "ok":
            rows.append((_plant(c), name, ["failed"] * len(SETTLE_EVENTS)))
            continue
        res = read_csv(Path(folder) / c["csv"])
        t, e = res["time"], res["plant.y"] - res["ref.y_ref"]
        cells, mat = [], []
        mats[(_plant(c), name)] = mat
        for k, (t0, _, step, t1) in enumerate(SETTLE_EVENTS):
            ts = []
            for b in SETTLE_BANDS:
                v = settling_time(t, e, t0, t1, b * step)
                ts.append(v)
                times.setdefault((_plant(c), k, b), []).append((v, name))
            w = (t >= t0) & (t < t1)
            pk = float(np.max(np.abs(e[w])))
            txt = " / ".join(fmt_ms(v) for v in ts)
            cells.append(f"{txt} ms (peak {pk:.3f})")
            mat.append(ts)
        rows.append((_plant(c), name, cells))
    for pl, name, cells in sorted(rows, key=lambda r: (PLANTS.index(r[0]) if r[0] in PLANTS else 9, r[1])):
        lines.append(f"| {pl} | {name} | " + " | ".join(cells) + " |")
    if times:
        lines += ["", "Fastest per event and band (ties within 0.05 ms named together):", ""]
        for (pl, k, b), lst in sorted(times.items(), key=lambda kv: (str(kv[0][0]), kv[0][1], kv[0][2])):
            fin = [v for v, _ in lst if math.isfinite(v)]
            if not fin:
                who = "none settles"
            else:
                best = min(fin)
                who = ", ".join(n for v, n in lst if math.isfinite(v) and v <= best + SETTLE_TIE)
            lines.append(f"* {pl}, {SETTLE_EVENTS[k][1]}, {100 * b:g} % band: {who}")
    lines += _c5_section(mats)
    return "\n".join(lines) + "\n"


def _c5_section(mats) -> list:
    """The C5 verdict per plant from ``mats[(plant, name)]`` = settling times per event and band."""
    pls = sorted({pl for pl, n in mats if n == LINEAR_LAW_NAME and (pl, "GFNTSMC") in mats})
    if not pls:
        return []
    lines = [
        "",
        "## C5",
        "",
        "C5 holds in a band when GFNTSMC settles sooner than its own linear law (by more than "
        f"{1e3 * SETTLE_TIE:g} ms) after the initial error and after the reference step (the large "
        "errors); it holds when it holds in every band. Numbers: GFNTSMC vs its linear law.",
        "",
        "| plant | verdict | the numbers |",
        "|---|---|---|",
    ]
    for pl in pls:
        ok, _, txt = c5_verdict(mats[(pl, "GFNTSMC")], mats[(pl, LINEAR_LAW_NAME)])
        lines.append(f"| {pl} | {'holds' if ok else '**fails**'} | {txt} |")
    return lines


def is_robust_rc(meta) -> bool:
    return meta.get("scenario") == "robust_rc"


RC_VARIANTS = (("law", "the law"), ("ki", "integral action"), ("rc", "repetitive control"))
RC_TARGET = 0.10


def _spread(d: dict, eps) -> float:
    """Largest |x(eps) / x(0) - 1| over the eps of ``d`` (NaN when x(0) is not a number)."""
    x0 = d.get(0.0, math.nan)
    return max(abs(d[e] / x0 - 1.0) for e in eps if e in d) if x0 == x0 and x0 else math.nan


def make_robust_rc_report(folder, meta, summary: list) -> str:
    """scenarios/robust_rc.toml: RMS and MAX over eps per plant and variant, the spread of
    each (largest |x(eps) / x(0) - 1|), the nominal change against the law, and the verdict
    by C3's rule: MAX and RMS within 10 % of eps = 0, and the nominal RMS no more than 10 %
    above the law's."""
    lines = list(summary)
    rms, mx = {}, {}
    for c in meta["cases"]:
        v = c.get("vars", {})
        key = (v.get("plant.param_set", "exact"), c.get("group"))
        ok = c.get("status") == "ok"
        e = v.get("plant.eps", 0.0)
        rms.setdefault(key, {})[e] = c.get("rms_error_um") if ok else math.nan
        mx.setdefault(key, {})[e] = c.get("max_error_um") if ok else math.nan
    eps = sorted({e for d in rms.values() for e in d})
    lines += [
        "## Robustness over eps (RMS / MAX error [nm])",
        "",
        f"Target (C3's rule, the same as the fair report's): MAX and RMS within {RC_TARGET:.0%} of "
        f"eps = 0, and the nominal RMS (eps = 0) no more than {RC_TARGET:.0%} above the law's. A "
        "case that failed or diverged counts as not met. The bench ensemble and the tuned designs: "
        "`python -m nanopos.experiments.robust_rc`.",
        "",
        "| plant | variant | "
        + " | ".join(f"eps {100 * e:g} %" for e in eps)
        + " | spread RMS / MAX | nominal vs law | meets |",
        "|---|---|" + "---|" * len(eps) + "---|---|---|",
    ]
    for pl in ROBUST_PLANTS:
        for g, name in RC_VARIANTS:
            d, m = rms.get((pl, g)), mx.get((pl, g), {})
            if not d:
                continue
            s_rms, s_max = _spread(d, eps), _spread(m, eps)
            law0 = rms.get((pl, "law"), {}).get(0.0, math.nan)
            r0 = d.get(0.0, math.nan)
            nom = r0 / law0 - 1.0 if law0 == law0 and law0 else math.nan
            ok = s_rms <= RC_TARGET and s_max <= RC_TARGET and nom <= RC_TARGET
            cells = " | ".join(
                f"{1e3 * d.get(e, math.nan):.1f} / {1e3 * m.get(e, math.nan):.0f}" for e in eps
            )
            lines.append(
                f"| {pl} | {name} | {cells} | {100 * s_rms:.0f} % / {100 * s_max:.0f} % | "
                f"{100 * nom:+.0f} % | {'yes' if ok else 'no'} |"
            )
    return "\n".join(lines) + "\n"


def is_freqresp(meta) -> bool:
    return any(c.get("group") == "freqresp" for c in meta.get("cases", []))


def make_freqresp_report(folder, meta, summary: list) -> str:
    from .fair_freqresp import freqresp_points, linear_S

    pts = freqresp_points(folder, meta)
    lines = list(summary) + [
        "## Sensitivity measured through the FMUs beside the linear analysis",
        "",
        "|S| = |y/d| from a stepped sine d on the output (least squares at f over whole periods), "
        "T = 1 - S; `lin` = the linear analysis of the same controller parameters (nominal plant). "
        "Figure: `freqresp.png`.",
        "",
    ]
    for m, p in sorted(pts.items()):
        params = next(c["params"]["ctrl"] for c in meta["cases"] if c["models"]["ctrl"] == m)
        f = np.array([x[0] for x in p])
        S = np.array([x[1] for x in p])
        Sl = linear_S(m, params, f)
        lines += [
            f"### {NAMES.get(m, m)}",
            "",
            "| f (Hz) | abs S | abs S lin | abs T | abs T lin | rel. difference of S |",
            "|---|---|---|---|---|---|",
        ]
        for fi, si, sl in zip(f, S, Sl, strict=True):
            lines.append(
                f"| {fi:g} | {abs(si):.4f} | {abs(sl):.4f} | {abs(1 - si):.4f} | "
                f"{abs(1 - sl):.4f} | {abs(si - sl) / abs(sl):.2e} |"
            )
        lines.append("")
    return "\n".join(lines) + "\n"


def is_fair(meta) -> bool:
    return any(c.get("group") == "fair" for c in meta.get("cases", []))


# ---- collecting -----------------------------------------------------------------
def _model(c):
    """The case's controller model: a built-in controller, else a user model (a model the
    registry does not know: a ``[models.X]`` FMU of the scenario in the controller's place)."""
    m = CaseRecord.from_dict(c).controller[1]
    return m if m is not None else _user_model(c)


def _user_model(c):
    from ..cosim.registry import COMPONENTS

    return next((m for m in c.get("models", {}).values() if m not in COMPONENTS), None)


def _plant(c):
    """The *name* of the plant's parameter set (report._plant gives its parameters)."""
    return CaseRecord.from_dict(c).plant_set


def _ff(c):
    """True / False: our inverse Bouc-Wen feedforward on / off; None for a user controller
    (its own law: it is given y_ref, dy_ref and y_s and adds what it adds), unless the FMU
    has a Boolean parameter ``feedforward`` that the case sets."""
    rec = CaseRecord.from_dict(c)
    if rec.controller[1] is not None:
        return bool(rec.feedforward)
    comp = next((k for k, m in rec.models.items() if m == _user_model(c)), None)
    v = rec.params.get(comp, {}).get("feedforward")
    return v if isinstance(v, bool) else None


def _ffl(ff):
    return {True: "on", False: "off"}.get(ff, "its own")


def _name(m):
    """The report's name of a controller model (a user model: its name, marked so)."""
    return NAMES.get(m, f"{m} (user FMU)")


def _users(idx):
    """The user controllers of the run (every model of the index that is not built in)."""
    return sorted({k[1] for k in idx if k[0] != "ffonly" and k[1] not in ORDER_ALL and k[1] is not None})


def _order(idx):
    return ORDER_ALL + tuple(_users(idx))


def _diverged(c):
    return c is not None and c.get("status") == "diverged"


def _u_figures(folder, c, step):
    """RMS u, max per-step change of u, chatter share, limited steps, peak stack current."""
    from ..studies.fair_study import chatter_share

    res = read_csv(Path(folder) / c["csv"])
    a = int(round(c["t_measure"] / step))
    n = len(res) - 1
    u = res["ctrl.u"][a + 1 : n + 1]
    out = {
        "u_rms": float(np.sqrt(np.mean(u * u))),
        "du_max": float(np.max(np.abs(np.diff(res["ctrl.u"][a : n + 1])))),
        "chatter": chatter_share(u, step),
    }
    if "plant.limited" in res.dtype.names:
        out["limited"] = int(res["plant.limited"][n] - res["plant.limited"][a])
        out["i_peak"] = float(np.max(np.abs(res["plant.i_amp"][a + 1 : n + 1])))
    return out


def _index(folder, meta):
    idx = {}
    for c in meta["cases"]:
        if c.get("status") != "ok":
            fig = {}
        else:
            fig = _u_figures(folder, c, meta["step_s"])
        c = {**c, **fig}
        if c["group"] == "fair":
            idx[("fair", _model(c), _plant(c), _ff(c), float(c["frequency"]))] = c
        elif c["group"] == "ffonly":
            idx[("ffonly", _plant(c), float(c["frequency"]))] = c
        elif c["group"] == "robust":
            idx[("robust", _model(c), _plant(c), float(c["params"]["plant"].get("eps", 0.0)))] = c
        elif c["group"] == "robust_ki":
            idx[("robust", KI, _plant(c), float(c["params"]["plant"].get("eps", 0.0)))] = c
        elif c["group"] == "corners":
            idx[("corners", _model(c), _plant(c), float(c["params"]["ref"].get("corner_time", 0.0)))] = c
        elif c["group"] == "track_ki":
            idx[("fair", KI, _plant(c), True, float(c["frequency"]))] = c
    return idx


def _n(v, nd=3):
    if v is None:
        return "-"
    if isinstance(v, float) and not math.isfinite(v):
        return "inf" if v > 0 else "nan"
    return f"{v:.{nd}f}"


def _err(c):
    if c is None:
        return "n/a"
    if _diverged(c):
        return f"diverged ({c['max_error_um']:.1f} / {c['rms_error_um']:.1f})"
    if c.get("status") != "ok":
        return "failed"
    return f"{c['max_error_um']:.3f} / {c['rms_error_um']:.3f}"


# ---- sections -------------------------------------------------------------------
def _tuned_dir(scenario_file) -> str:
    """The ``[tuned] dir`` of the scenario file (``tuned`` if it has none or is gone)."""
    try:
        import tomllib
    except ModuleNotFoundError:
        import tomli as tomllib
    try:
        return str(tomllib.loads(Path(scenario_file).read_text()).get("tuned", {}).get("dir", "tuned"))
    except (OSError, tomllib.TOMLDecodeError):
        return "tuned"


def _tuning(meta):
    d = Path(meta["file"]).parent / _tuned_dir(meta["file"])
    lines = [
        "## Tuning (`nanopos tune`)",
        "",
        "Every controller's free parameters by the same optimiser (optuna TPE, seeded), the same "
        "number of trials, the same objective J = sqrt(P95 RMS at 50 Hz x P95 RMS at 200 Hz) over "
        "an ensemble of bench plants (feedforward on) and the same constraints (stable on every "
        "member, gain margins >= 2 / <= 1/2 and phase margin >= 30 deg on the nominal plant, "
        "chatter < 1 %, the amplifier slew-saturated in <= 1 % of the steps, no saturation); "
        "see `src/nanopos/experiments/tune.py`.",
        "",
    ]
    tj = d / "tuning.json"
    if not tj.is_file():
        return lines + [
            f"(no `{tj}`: the tuned files were not made by a full run)",
            *_untuned_users(meta, d, []),
            "",
        ]
    data = json.loads(tj.read_text())
    ct = data["summaries"][0].get("corner_time", 0.0)
    lines += [
        f"Budget: {data['summaries'][0]['trials']} trials per controller, ensemble of "
        f"{data['summaries'][0]['members']} bench plants x {data['summaries'][0]['frequencies']} Hz; "
        f"{data['wall_s']:.0f} s in all on {data['jobs']} worker processes"
        + (f"; tuned on triangles with corners rounded over {1e3 * ct:g} ms" if ct else "")
        + ". Convergence: "
        f"`{d / 'convergence.png'}`.",
        "",
        "| controller | feasible | J [um] | P95 RMS 50 Hz | P95 RMS 200 Hz | closed-loop runs | "
        "violated constraints of the chosen point | time (s) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    s0 = data["summaries"][0]
    for s in data["summaries"]:
        b = s["best"]
        viol = ", ".join(f"{k} {v:.3g}" for k, v in b["constraints"].items() if v > 0) or "none"
        viol += _tuning_notes(s, s0)
        p95 = b.get("p95", {})
        lines.append(
            f"| {_name(s['model'])} | {'yes' if b['feasible'] else '**no**'} | {b['J']:.4g} | "
            f"{_n(p95.get('50.0'))} | {_n(p95.get('200.0'))} | {s['closed_loop_runs']} | {viol} | "
            f"{s['wall_s']:.0f} |"
        )
    lines += _untuned_users(meta, d, data["summaries"], row=True)
    return lines + [""]


def _untuned_users(meta, d, summaries, row=False) -> list:
    """A line (a table row with ``row``) for each user controller of the fair runs that the
    tuning file has no summary of: it ran with the ``<X>.toml`` of the tuned folder ``d``
    if there is one, else with its start values and the scenario's parameters."""
    tuned = {s.get("model") for s in summaries}
    users = sorted({_model(c) for c in meta.get("cases", []) if c.get("group") == "fair"} - set(ORDER_ALL))
    out = []
    for m in users:
        if m is None or m in tuned:
            continue
        if (Path(d) / f"{m}.toml").is_file():
            what = (
                f"its parameters from `{m}.toml` of the tuned folder; no summary of its tuning in tuning.json"
            )
        else:
            what = (
                "not tuned by `nanopos tune`: it ran with its start values and the scenario's "
                f"parameters (docs/own-fmu.md: a `tune` box and `nanopos tune --models {m}`)"
            )
        out.append(f"| {_name(m)} | {what} |" + " - |" * 6 if row else f"* {_name(m)}: {what}.")
    return out


def _tuning_notes(s, s0) -> str:
    """What the tuning table says beside a summary: constraints a user FMU could not be held
    to, and a budget unlike the first controller's (the table's "Budget" line)."""
    out = ""
    if s.get("not_evaluated"):
        out += "; not evaluated (foreign FMU, no linear model): " + ", ".join(s["not_evaluated"])

    def budget(x):
        return x.get("trials"), x.get("members"), x.get("frequencies"), x.get("corner_time") or 0.0

    if budget(s) != budget(s0):
        out += (
            f"; **other budget**: {s['trials']} trials, {s['members']} plants, "
            f"{s.get('corner_time', 0.0):g} s corners"
        )
    return out


def _seeds_dir(scenario_file):
    """The ``[tuned] seeds_dir`` of the scenario file (a ``tune_seeds`` campaign), or None."""
    try:
        import tomllib
    except ModuleNotFoundError:
        import tomli as tomllib
    try:
        d = tomllib.loads(Path(scenario_file).read_text()).get("tuned", {}).get("seeds_dir")
    except (OSError, tomllib.TOMLDecodeError):
        return None
    return Path(scenario_file).parent / d if d else None


def _seeds(meta):
    """The spread over tuning seeds and held-out plants: the tables of the campaign named by
    ``[tuned] seeds_dir`` (``python -m nanopos.experiments.tune_seeds``), when it is there."""
    d = _seeds_dir(meta.get("file", ""))
    if d is None:
        return []
    rep = d / "report.md"
    head = [
        "## Error bars: over tuning seeds and held-out plants",
        "",
        "The tables above are one design per controller on one plant each (their bench cells with "
        "the spread over the sensor's noise seeds beside them, where the run has the `*_noise` "
        "groups). The spread that decides the verdicts is the campaign's: every controller tuned "
        f"with several optimiser seeds and judged on held-out bench plants (`{d}`).",
        "",
    ]
    if not rep.is_file():
        return head + [f"(no `{rep}`: run `python -m nanopos.experiments.tune_seeds --out {d}`)", ""]
    body = rep.read_text().splitlines()
    out = []
    for ln in body[1:]:  # its title is replaced by the heading above
        out.append("#" + ln if ln.startswith("## ") else ln)
    return head + out + [""]


def _tracking(idx):
    lines = [
        "## Tracking: MAX / RMS error [um]",
        "",
        "Tuned parameters for every controller; `ff` = the same inverse Bouc-Wen feedforward "
        "(`its own`: a user FMU, given y_ref, dy_ref and y_s, with whatever feedforward it has).",
        "",
        "| plant | controller | ff | " + " | ".join(f"{f:g} Hz" for f in FREQS) + " |",
        "|---|---|---|" + "---|" * len(FREQS),
    ]
    for pl in PLANTS:
        for m in _order(idx):
            for ff in (True, False, None):
                if not any(("fair", m, pl, ff, f) in idx for f in FREQS):
                    continue
                cells = [_err(idx.get(("fair", m, pl, ff, f))) for f in FREQS]
                lines.append(f"| {pl} | {_name(m)} | {_ffl(ff)} | " + " | ".join(cells) + " |")
        cells = [_err(idx.get(("ffonly", pl, f))) for f in FREQS]
        lines.append(f"| {pl} | feedforward only (no feedback) | on | " + " | ".join(cells) + " |")
    return lines + [""]


def _loops(meta, idx):
    from ..studies.fair_study import loop_figures

    lines = [
        "## Loop figures (linear feedback, nominal plant)",
        "",
        "Closed-loop bandwidth as the lowest frequency where |T| falls below -3 dB and where |S| "
        "rises above -3 dB; max |S| and the |T| peak with where they are; gain margins as the "
        "plant-gain factors up / down that destabilise; phase margin.",
        "",
        "| controller | -3 dB of T (Hz) | -3 dB of S (Hz) | max abs S | peak abs T | GM up | GM down | "
        "PM (deg) |",
        "|---|---|---|---|---|---|---|---|",
    ]
    figs = {}
    for m in ORDER:
        c = idx.get(("fair", m, "exact", True, 50.0))
        if c is None:
            continue
        p = c["params"]["ctrl"]
        r = loop_figures(m, p)
        figs[m] = r
        lines.append(
            f"| {NAMES[m]} | {r['bw_T']:.0f} | {r['bw_S']:.0f} | {r['S_max']:.2f} @ "
            f"{r['f_S_max']:.0f} Hz | {r['T_peak']:.2f} @ {r['f_T_peak']:.0f} Hz | "
            f"{_n(r['gm_up'], 2)} | {_n(r['gm_low'], 2)} | {_n(r['pm'], 1)} |"
        )
    lines += _loops_users(idx)
    return lines + [""], figs


def _loops_users(idx):
    """The user controllers' rows of the loop table: the figures come from our cores'
    linearisation, which a foreign FMU does not have."""
    rows = []
    for m in _users(idx):
        if any(k[0] == "fair" and k[1] == m for k in idx):
            rows.append(f"| {_name(m)} | n/a: foreign FMU, no linear model |" + " n/a |" * 6)
    return rows


def _effort(idx):
    lines = [
        "## Effort and chatter",
        "",
        "Per case: RMS u [V] / max per-step change of u [V] / chatter share (energy of u - mean "
        "above 5 kHz) / slew-saturated steps of the amplifier (bench) in the measured window.",
        "",
        "| plant | controller | ff | " + " | ".join(f"{f:g} Hz" for f in FREQS) + " |",
        "|---|---|---|" + "---|" * len(FREQS),
    ]

    def cell(c):
        if c is None:
            return "n/a"
        if c.get("status") != "ok":
            return "diverged" if _diverged(c) else "failed"
        s = f"{c['u_rms']:.2f} / {c['du_max']:.3f} / {100 * c['chatter']:.2f} %"
        if "limited" in c and c["params"]["plant"].get("amp_i_max", 0.0) > 0:
            s += f" / {c['limited']}"
        return s

    for pl in PLANTS:
        for m in _order(idx):
            for ff in (True, False, None):
                if not any(("fair", m, pl, ff, f) in idx for f in FREQS):
                    continue
                lines.append(
                    f"| {pl} | {_name(m)} | {_ffl(ff)} | "
                    + " | ".join(cell(idx.get(("fair", m, pl, ff, f))) for f in FREQS)
                    + " |"
                )
    return lines + [""]


def _robust(idx):
    keys = sorted({(k[1], k[2]) for k in idx if k[0] == "robust"})
    if not keys:
        return [], {}
    epss = sorted({k[3] for k in idx if k[0] == "robust"})
    lines = [
        "## Robustness: every a_k x (1 + eps), 50 Hz, feedforward on",
        "",
        "MAX / RMS [um] and the change of RMS against eps = 0.",
        "",
        "| plant | controller | " + " | ".join(f"eps {100 * e:g} %" for e in epss) + " |",
        "|---|---|" + "---|" * len(epss),
    ]
    worst = {}
    order = _order(idx)
    for m, pl in sorted(keys, key=lambda k: (ROBUST_PLANTS.index(k[1]), order.index(k[0]))):
        c0 = idx.get(("robust", m, pl, 0.0))
        cells, w = [], 0.0
        for e in epss:
            c = idx.get(("robust", m, pl, e))
            s = _err(c)
            if c0 and c and c.get("status") == "ok" and c0.get("status") == "ok":
                ch_r = c["rms_error_um"] / c0["rms_error_um"] - 1.0
                ch_m = c["max_error_um"] / c0["max_error_um"] - 1.0
                w = max(w, abs(ch_r), abs(ch_m))
                s += f" ({100 * ch_r:+.0f} %)"
            elif c is not None and c.get("status") != "ok":
                w = math.inf
            cells.append(s)
        worst[(m, pl)] = w
        lines.append(f"| {pl} | {_name(m)} | " + " | ".join(cells) + " |")
    return lines + [""], worst


def _corners(idx):
    keys = sorted({k[1:] for k in idx if k[0] == "corners"})
    if not keys:
        return []
    cts = sorted({k[2] for k in keys})
    lines = [
        "## Jerk-limited corners (200 Hz, feedforward on)",
        "",
        "MAX / RMS error [um] against the (rounded) reference, max per-step change of u [V], "
        "chatter share, slew-saturated steps (bench); `corner_time` = the time over which each "
        "corner is rounded (0: the sharp triangle).",
        "",
        "| plant | controller | " + " | ".join(f"corner {1e3 * c:g} ms" for c in cts) + " |",
        "|---|---|" + "---|" * len(cts),
    ]
    for pl in PLANTS:
        for m in ORDER + tuple(_users(idx)):
            cells = []
            for ct in cts:
                c = idx.get(("corners", m, pl, ct))
                if c is None or c.get("status") != "ok":
                    cells.append(_err(c))
                    continue
                s = f"{_err(c)}; du {c['du_max']:.3f}; {100 * c['chatter']:.2f} %"
                if c["params"]["plant"].get("amp_i_max", 0.0) > 0:
                    s += f"; sat. {c.get('limited', 0)}"
                cells.append(s)
            if any(cl != "n/a" for cl in cells):
                lines.append(f"| {pl} | {_name(m)} | " + " | ".join(cells) + " |")
    return lines + [""]


# ---- error bars over noise seeds ------------------------------------------------
NOISE = "_noise"  # suffix of a group that repeats another group on the bench over noise seeds


def _noise_seed(c) -> int:
    return int(c["params"]["plant"].get("noise_seed", 0))


def noise_runs(folder, meta, idx=None) -> dict:
    """``{key of _index: {noise seed: case}}`` for every case a ``<group>_noise`` group repeats
    with other ``plant.noise_seed`` values: the main group's case under its own seed beside
    the repeats under theirs (a repeat of the main case's seed is the same run: counted once).
    Empty when the run has no such group."""
    by_seed = {}
    for c in meta["cases"]:
        g = c.get("group", "")
        if g.endswith(NOISE):
            by_seed.setdefault(_noise_seed(c), []).append({**c, "group": g[: -len(NOISE)]})
    if not by_seed:
        return {}
    idx = _index(folder, meta) if idx is None else idx
    out = {}
    for s, cs in sorted(by_seed.items()):
        for key, c in _index(folder, {**meta, "cases": cs}).items():
            runs = out.setdefault(key, {})
            if not runs and idx.get(key) is not None:
                runs[_noise_seed(idx[key])] = idx[key]
            runs.setdefault(s, c)
    return out


def spread_cell(values, nd=3) -> str:
    """``median [min-max]`` of the finite values (``-`` when there is none)."""
    v = [x for x in values if x is not None and math.isfinite(x)]
    if not v:
        return "-"
    return f"{np.median(v):.{nd}f} [{min(v):.{nd}f}-{max(v):.{nd}f}]"


def _noisy(runs, fn, nd=3) -> str:
    """A spread cell of ``fn(case)`` over the runs that are ok; the others counted."""
    if not runs:
        return "n/a"
    ok = [c for c in runs.values() if c.get("status") == "ok"]
    bad = len(runs) - len(ok)
    cell = spread_cell([fn(c) for c in ok], nd) if ok else "-"
    return cell + (f" ({bad} diverged or failed)" if bad else "")


def _seed_list(noise) -> str:
    seeds = sorted({s for r in noise.values() for s in r})
    return f"{len(seeds)} noise seeds ({', '.join(map(str, seeds))})"


def _noise_head(noise, what) -> list:
    base = sorted({_noise_seed(next(iter(r.values()))) for r in noise.values()})
    return [
        f"Error bars of the table above: {what} on the bench plant, median [min-max] over the "
        f"{_seed_list(noise)} of its sensor (`plant.noise_seed`; the table above: seed "
        f"{', '.join(map(str, base))}): the spread covers the sensor noise only, on one design and "
        "one plant.",
        "",
    ]


def _noise_tracking(noise) -> list:
    keys = [k for k in noise if k[0] in ("fair", "ffonly")]
    if not keys:
        return []
    lines = _noise_head(noise, "MAX / RMS error [um]") + [
        "| controller | ff | " + " | ".join(f"{f:g} Hz" for f in FREQS) + " |",
        "|---|---|" + "---|" * len(FREQS),
    ]
    rows = [(m, ff, ("fair", m, "bench", ff)) for m in ORDER_ALL for ff in (True, False)]
    rows.append(("ffonly", True, ("ffonly", "bench")))
    for m, ff, k in rows:
        if not any(k + (f,) in noise for f in FREQS):
            continue
        cells = [
            _noisy(noise.get(k + (f,)), lambda c: c["max_error_um"])
            + " / "
            + _noisy(noise.get(k + (f,)), lambda c: c["rms_error_um"])
            for f in FREQS
        ]
        name = "feedforward only (no feedback)" if m == "ffonly" else NAMES[m]
        lines.append(f"| {name} | {'on' if ff else 'off'} | " + " | ".join(cells) + " |")
    return lines + [""]


def _noise_effort(noise) -> list:
    if not any(k[0] == "fair" for k in noise):
        return []
    lines = _noise_head(
        noise, "RMS u [V] / max per-step change of u [V] / chatter [%] / slew-saturated steps"
    ) + [
        "| controller | ff | " + " | ".join(f"{f:g} Hz" for f in FREQS) + " |",
        "|---|---|" + "---|" * len(FREQS),
    ]
    for m in ORDER_ALL:
        for ff in (True, False):
            if not any(("fair", m, "bench", ff, f) in noise for f in FREQS):
                continue
            cells = []
            for f in FREQS:
                r = noise.get(("fair", m, "bench", ff, f))
                cells.append(
                    " / ".join(
                        (
                            _noisy(r, lambda c: c["u_rms"], 2),
                            _noisy(r, lambda c: c["du_max"]),
                            _noisy(r, lambda c: 100 * c["chatter"], 2),
                            _noisy(r, lambda c: float(c.get("limited", 0)), 0),
                        )
                    )
                )
            lines.append(f"| {NAMES[m]} | {'on' if ff else 'off'} | " + " | ".join(cells) + " |")
    return lines + [""]


def _per_seed(noise, prefix) -> dict:
    """``{noise seed: an _index of that seed's runs}`` for the keys of group ``prefix``."""
    out = {}
    for k, runs in noise.items():
        if k[0] == prefix:
            for s, c in runs.items():
                out.setdefault(s, {})[k] = c
    return out


def _noise_robust(noise) -> list:
    keys = sorted({(k[1], k[2]) for k in noise if k[0] == "robust"}, key=lambda k: ORDER_ALL.index(k[0]))
    if not keys:
        return []
    epss = sorted({k[3] for k in noise if k[0] == "robust"})
    worst = {s: _robust(ix)[1] for s, ix in _per_seed(noise, "robust").items()}
    lines = _noise_head(noise, "MAX / RMS error [um]; the largest change of MAX or RMS over eps per seed") + [
        "| controller | " + " | ".join(f"eps {100 * e:g} %" for e in epss) + " | largest change [%] |",
        "|---|" + "---|" * (len(epss) + 1),
    ]
    for m, pl in keys:
        cells = [_noisy_max_rms(noise.get(("robust", m, pl, e))) for e in epss]
        w = [100 * worst[s][(m, pl)] for s in worst if (m, pl) in worst[s]]
        lines.append(f"| {NAMES[m]} | " + " | ".join(cells) + f" | {spread_cell(w, 0)} |")
    return lines + [""]


def _noisy_max_rms(runs) -> str:
    """``MAX / RMS`` of one case over its noise seeds, each as :func:`_noisy` writes it."""
    return _noisy(runs, lambda c: c["max_error_um"]) + " / " + _noisy(runs, lambda c: c["rms_error_um"])


def _noise_corners(noise) -> list:
    keys = sorted({k[1:3] for k in noise if k[0] == "corners"}, key=lambda k: ORDER.index(k[0]))
    if not keys:
        return []
    cts = sorted({k[3] for k in noise if k[0] == "corners"})
    lines = _noise_head(noise, "MAX / RMS error [um]") + [
        "| controller | " + " | ".join(f"corner {1e3 * c:g} ms" for c in cts) + " |",
        "|---|" + "---|" * len(cts),
    ]
    for m, pl in keys:
        cells = [_noisy_max_rms(noise.get(("corners", m, pl, ct))) for ct in cts]
        lines.append(f"| {NAMES[m]} | " + " | ".join(cells) + " |")
    return lines + [""]


def verdict_cells(lines) -> dict:
    """``{(claim, plant): "holds" | "fails" | ...}`` from the rows of the verdicts table."""
    out = {}
    for ln in lines:
        parts = [p.strip() for p in ln.split("|")]
        if len(parts) > 4 and parts[1].startswith("C") and parts[2] in ROBUST_PLANTS:
            out[(parts[1], parts[2])] = parts[3].strip("*")
    return out


def noise_verdicts(noise) -> dict:
    """``{noise seed: {(claim, "bench"): verdict}}``: the verdicts table's bench rows, computed
    by :func:`_verdicts` from each noise seed's runs alone."""
    per = {}
    for s in sorted({s for r in noise.values() for s in r}):
        ix = {k: r[s] for k, r in noise.items() if s in r}
        cells = verdict_cells(_verdicts(ix, _robust(ix)[1]))
        per[s] = {k: v for k, v in cells.items() if k[1] == "bench" and v in ("holds", "fails")}
    return per


def _noise_verdict_table(noise) -> list:
    if not noise:
        return []
    per = noise_verdicts(noise)
    claims = sorted({k for v in per.values() for k in v})
    if not claims:
        return []
    lines = [
        "Error bars of the verdicts: each bench verdict computed from one noise seed's runs at a "
        f"time, over the {_seed_list(noise)}; the share of seeds for which it holds. The spread "
        "covers the sensor noise only (one design per controller, the bench plant).",
        "",
        "| claim | plant | holds for | fails for the seeds |",
        "|---|---|---|---|",
    ]
    for k in claims:
        vs = {s: v[k] for s, v in per.items() if k in v}
        fails = [str(s) for s, v in vs.items() if v != "holds"]
        n = sum(1 for v in vs.values() if v == "holds")
        lines.append(f"| {k[0]} | {k[1]} | {n}/{len(vs)} seeds | {', '.join(fails) or 'none'} |")
    return lines + [""]


def _loops_over_seeds(meta) -> list:
    """The loop figures of every design of the ``[tuned] seeds_dir`` campaign, median
    [min-max] over its tuning seeds (no noise in a linear analysis: the spread there is the
    tuning seeds')."""
    d = _seeds_dir(meta.get("file", ""))
    if d is None or not d.is_dir():
        return []
    from ..studies.fair_study import loop_figures

    figs = {}
    for f in sorted(d.glob("seed*/*.json")):
        try:
            doc = json.loads(f.read_text())
            m, params = f.stem, doc["summary"]["best"]["params"]
        except (OSError, ValueError, KeyError):
            continue
        if m in ORDER:
            figs.setdefault(m, []).append(loop_figures(m, params))
    if not figs:
        return []
    n = max(len(v) for v in figs.values())
    cols = (("bw_T", 0), ("bw_S", 0), ("S_max", 2), ("gm_up", 2), ("pm", 1))
    lines = [
        f"Error bars of the table above: the same figures of the designs tuned with {n} optimiser "
        f"seeds (`{d}`), median [min-max] over the seeds: the spread covers the tuning seed (a "
        "linear analysis on the nominal plant has no noise).",
        "",
        "| controller | seeds | -3 dB of T (Hz) | -3 dB of S (Hz) | max abs S | GM up | PM (deg) |",
        "|---|---|---|---|---|---|---|",
    ]
    for m in ORDER:
        if m in figs:
            cells = [spread_cell([r[k] for r in figs[m]], nd) for k, nd in cols]
            lines.append(f"| {NAMES[m]} | {len(figs[m])} | " + " | ".join(cells) + " |")
    return lines + [""]


def _tuning_over_seeds(meta) -> list:
    """The best J of the ``[tuned] seeds_dir`` campaign, median [min-max] over its seeds."""
    d = _seeds_dir(meta.get("file", ""))
    summ = d / "summary.json" if d is not None else None
    if summ is None or not summ.is_file():
        return []
    try:
        ctl = json.loads(summ.read_text())["controllers"]
    except (OSError, ValueError, KeyError):
        return []
    cells = []
    for m in ORDER:
        if m in ctl:
            c = ctl[m]
            js = [v for s, v in c["J_per_seed"].items() if c["feasible_per_seed"].get(s)]
            cells.append(f"{NAMES[m]} {spread_cell(js)} ({len(js)}/{len(c['J_per_seed'])} feasible)")
    return [
        "Error bars of the table above: the best feasible J [um] of the campaign of "
        f"`{d}` (smaller budget, its own tuning plants), median [min-max] over its optimiser "
        "seeds: " + "; ".join(cells) + ". The spread covers the optimiser seed; the table above is "
        "one seed.",
        "",
    ]


def _c4_parts(runs) -> tuple[list[str], bool]:
    """C4 over ``runs`` ((frequency, run or None) in table order, absent runs skipped): the
    chatter per run as the verdict table writes it, and whether every run is below
    ``CHATTER_MAX`` (a failed or diverged run fails it)."""
    parts, good = [], True
    for f, o in runs:
        if o is None:
            continue
        if o.get("status") == "ok":
            good &= o["chatter"] < CHATTER_MAX
            parts.append(f"{f:g} Hz {100 * o['chatter']:.2f} %")
        else:
            good = False
            parts.append(f"{f:g} Hz {'diverged' if _diverged(o) else 'failed'}")
    return parts, good


def _verdicts(idx, worst_robust):
    lines = ["## Verdicts on the paper's claims", ""]
    for k, v in CLAIMS.items():
        lines.append(f"* **{k}**: {v}")
    lines += ["", "| claim | plant | verdict | the numbers |", "|---|---|---|---|"]

    def ok(c):
        return c is not None and c.get("status") == "ok"

    def excluded(ids):
        return (f"; excluded as diverged (not data): {', '.join(sorted(set(ids)))}") if ids else ""

    for pl in ROBUST_PLANTS:
        # C1
        fails, compared, div = [], 0, []
        for f in FREQS:
            g = idx.get(("fair", "GfntsmcController", pl, True, f))
            if g is None:
                continue  # not in this run
            compared += 1
            if not ok(g):
                fails.append(f"{f:g} Hz: GFNTSMC {'diverged' if _diverged(g) else 'failed'}")
                continue
            for m in ORDER[1:]:
                for ff in (True, False):
                    o = idx.get(("fair", m, pl, ff, f))
                    if _diverged(o):
                        div.append(o["id"])
                    if ok(o):
                        for key, lab in (("rms_error_um", "RMS"), ("max_error_um", "MAX")):
                            if o[key] < g[key]:
                                fails.append(
                                    f"{f:g} Hz {lab}: {NAMES[m]} ff {'on' if ff else 'off'} "
                                    f"{o[key]:.3f} < {g[key]:.3f}"
                                )
        best = "GFNTSMC lowest everywhere"
        if not compared:
            lines.append(f"| C1 | {pl} | not run | - |")
        else:
            lines.append(
                f"| C1 | {pl} | {'holds' if not fails else '**fails**'} | "
                f"{'; '.join(fails[:6]) + (' ...' if len(fails) > 6 else '') or best}"
                f"{excluded(div)} |"
            )
        # C2
        parts, good, div = [], True, []
        for f in (100.0, 200.0):
            g = idx.get(("fair", "GfntsmcController", pl, True, f))
            for ff in (False, True):
                p = idx.get(("fair", "PpfiController", pl, ff, f))
                if g is None or p is None:
                    continue  # not in this run
                if ok(g) and ok(p):
                    r = g["rms_error_um"] / p["rms_error_um"]
                    good &= r < 0.5
                    parts.append(f"{f:g} Hz vs PPF-I ff {'on' if ff else 'off'}: {100 * r:.0f} %")
                elif ok(g) and _diverged(p):
                    div.append(p["id"])
                else:
                    good = False
                    parts.append(f"{f:g} Hz: a run failed")
        lines.append(
            f"| C2 | {pl} | {('holds' if good else '**fails**') if parts else 'not run'} | "
            f"{'; '.join(parts) or '-'}{excluded(div)} |"
        )
        # C3
        w = worst_robust.get(("GfntsmcController", pl))
        if w is None:
            lines.append(f"| C3 | {pl} | not run | - |")
        else:
            lines.append(
                f"| C3 | {pl} | {'holds' if w <= ROBUST_CHANGE else '**fails**'} | largest change "
                f"of MAX or RMS over eps 5-20 %: {_n(100 * w, 0)} % (bound 10 %) |"
            )
        w = worst_robust.get((KI, pl))
        if w is not None:
            c0 = idx.get(("robust", KI, pl, 0.0))
            g0 = idx.get(("robust", "GfntsmcController", pl, 0.0))
            loss = (c0["rms_error_um"] / g0["rms_error_um"] - 1.0) if ok(c0) and ok(g0) else math.nan
            good = w <= ROBUST_CHANGE and loss <= ROBUST_CHANGE
            lines.append(
                f"| C3 with integral action | {pl} | {'holds' if good else '**fails**'} | "
                f"largest change over eps 5-20 %: {_n(100 * w, 0)} %; nominal RMS "
                f"{_n(100 * loss, 1)} % against GFNTSMC without it (bounds 10 %) |"
            )
        # C4
        parts, good = _c4_parts([(f, idx.get(("fair", "GfntsmcController", pl, True, f))) for f in FREQS])
        lines.append(
            f"| C4 | {pl} | {('holds' if good else '**fails**') if parts else 'not run'} | "
            f"{', '.join(parts) or '-'} |"
        )
    lines.append("| C5 | - | not tested in this run | the settling scenario is not part of fair.toml |")
    lines.append(_c6())
    return lines + [""]


def _c6():
    good, what = c6_verdict()
    return f"| C6 | exact | {'holds' if good else '**fails**'} | {what} |"


@functools.cache
def c6_verdict():
    """C6 from its own run: ``(holds, the numbers)``.  The published set is not tuned, so the
    verdict depends on no tuning seed (nor on a noise seed: the exact plant has no noise)."""
    from ..control.gfntsmc import Gfntsmc
    from ..physics.linear import linear_axis
    from ..studies.analysis import max_abs_pole
    from ..studies.fair_study import run_triangle

    z = max_abs_pole(Gfntsmc(preset=1), linear_axis())
    r = run_triangle("GfntsmcController", {"preset": 1}, {}, 50.0)
    good = r.get("status") == "ok" and r["rms"] < 1.0
    what = (
        f"50 Hz RMS {r['rms']:.3f} um"
        if r.get("status") == "ok"
        else f"50 Hz run: {r.get('error', 'failed')}"
    )
    return good, (
        f"the published set on the exact plant (core loop): {what}; its linear loop's largest pole "
        f"modulus {z:.6f}"
    )


def _user_verdicts(idx, worst_robust):
    """The user controllers put to the claims' tests (none: no lines).  C1-C6 above are the
    paper's claims as it states them (GFNTSMC against LHOSMC, PPF-I and PID): a user
    controller does not change those verdicts; here each user controller takes the place of
    the others in the comparative claims (C1, C2) and is held to the properties (C3, C4)."""
    users = _users(idx)
    if not users:
        return []
    lines = [
        "### The user controllers against the claims",
        "",
        "The verdicts above test the paper's claims as it states them: GFNTSMC against LHOSMC, "
        "PPF-I and PID. Each user controller (a foreign FMU) is put to the same tests here, with the "
        "same rules: in C1 and C2 it takes the place of the other controllers (C1: does GFNTSMC with "
        "its feedforward, the paper's configuration, have lower MAX and RMS at every frequency; "
        "`C1, GFNTSMC ff off` is the like-for-like comparison with a user controller that has no "
        "feedforward of ours; C2: is GFNTSMC's RMS below 50 % of the user controller's at 100 and "
        "200 Hz), and C3 and C4 are asked of its own runs. C5 and C6 are statements about "
        "GFNTSMC's law and its published parameter set: nothing a user controller is compared on. "
        "A diverged user run is excluded as not data (named); a failed one fails the row.",
        "",
        "| claim | plant | verdict | the numbers |",
        "|---|---|---|---|",
    ]

    def ok(c):
        return c is not None and c.get("status") == "ok"

    def bad(c):
        return "diverged" if _diverged(c) else "failed"

    for m in users:
        nm = _name(m)
        ffs = [ff for ff in (True, False, None) if any(k[:2] == ("fair", m) and k[3] is ff for k in idx)]
        for pl in ROBUST_PLANTS:
            for gff in (True, False):  # C1 against GFNTSMC with / without its feedforward
                fails, comp, div = [], 0, []
                for f in FREQS:
                    g = idx.get(("fair", "GfntsmcController", pl, gff, f))
                    for ff in ffs:
                        o = idx.get(("fair", m, pl, ff, f))
                        if g is None or o is None:
                            continue
                        comp += 1
                        if not ok(g):
                            fails.append(f"{f:g} Hz: GFNTSMC {bad(g)}")
                        elif _diverged(o):
                            div.append(o["id"])
                        elif not ok(o):
                            fails.append(f"{f:g} Hz: {nm} failed")
                        else:
                            for key, lab in (("rms_error_um", "RMS"), ("max_error_um", "MAX")):
                                if o[key] < g[key]:
                                    fails.append(f"{f:g} Hz {lab}: {nm} {o[key]:.3f} < {g[key]:.3f}")
                if comp:
                    what = "; ".join(fails[:6]) + (" ..." if len(fails) > 6 else "")
                    lines.append(
                        f"| C1, GFNTSMC ff {'on' if gff else 'off'} vs {nm} | {pl} | "
                        f"{'holds' if not fails else '**fails**'} | "
                        f"{what or f'GFNTSMC lower than {nm} everywhere'}"
                        + (f"; excluded as diverged (not data): {', '.join(sorted(div))}" if div else "")
                        + " |"
                    )
            parts, good = [], True
            for f in (100.0, 200.0):
                g = idx.get(("fair", "GfntsmcController", pl, True, f))
                for ff in ffs:
                    o = idx.get(("fair", m, pl, ff, f))
                    if g is None or o is None:
                        continue
                    if ok(g) and ok(o):
                        r = g["rms_error_um"] / o["rms_error_um"]
                        good &= r < 0.5
                        parts.append(f"{f:g} Hz: {100 * r:.0f} % of {nm}'s RMS")
                    elif ok(g) and _diverged(o):
                        parts.append(f"{f:g} Hz: {nm} diverged (excluded, not data)")
                    else:
                        good = False
                        parts.append(f"{f:g} Hz: a run failed")
            if parts:
                lines.append(
                    f"| C2, GFNTSMC vs {nm} | {pl} | {'holds' if good else '**fails**'} | "
                    f"{'; '.join(parts)} |"
                )
            w = worst_robust.get((m, pl))
            if w is not None:
                lines.append(
                    f"| C3 for {nm} | {pl} | {'holds' if w <= ROBUST_CHANGE else '**fails**'} | "
                    f"largest change of MAX or RMS over eps 5-20 %: {_n(100 * w, 0)} % (bound 10 %) |"
                )
            parts, good = _c4_parts([(f, idx.get(("fair", m, pl, ff, f))) for f in FREQS for ff in ffs])
            if parts:
                lines.append(
                    f"| C4 for {nm} | {pl} | {'holds' if good else '**fails**'} | {', '.join(parts)} |"
                )
        lines.append(f"| C5, C6 for {nm} | - | n/a | claims about GFNTSMC's law and its published set |")
    return lines + [""]


def make_fair_report(folder, meta, summary: list) -> str:
    """The report text; ``summary``: the header lines of ``report.make_report``."""
    idx = _index(folder, meta)
    noise = noise_runs(folder, meta, idx)
    lines = list(summary)
    lines += _tuning(meta)
    lines += _tuning_over_seeds(meta)
    lines += _tracking(idx)
    lines += _noise_tracking(noise)
    loops, _ = _loops(meta, idx)
    lines += loops
    lines += _loops_over_seeds(meta)
    lines += _effort(idx)
    lines += _noise_effort(noise)
    rob, worst = _robust(idx)
    lines += rob
    lines += _noise_robust(noise)
    lines += _corners(idx)
    lines += _noise_corners(noise)
    lines += _verdicts(idx, worst)
    lines += _user_verdicts(idx, worst)
    lines += _noise_verdict_table(noise)
    lines += _seeds(meta)
    lines += ["## Figures", ""]
    for png, what in (
        (
            "paper_preset_failure.png",
            "the published GFNTSMC set beside the tuned one: "
            "|1 + L|, closed-loop poles, and its sliding variables until the divergence guard",
        ),
        (
            "fig8_percent.png",
            "Fig. 8 as percentage change of MAX and RMS against eps, per plant (exact, mismatch, bench)",
        ),
        (
            "tracking_errorbars.png",
            "bench RMS error over the scan frequency per controller, min-max bars over the noise seeds",
        ),
        ("fig5_tracking.png", "tracking errors (the generic Fig. 5 of every run)"),
    ):
        if (Path(folder) / png).is_file():
            lines.append(f"* `{png}`: {what}")
    return "\n".join(lines) + "\n"
