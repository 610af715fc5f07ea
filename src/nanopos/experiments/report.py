"""``report.md`` generated from a results folder's ``metrics.json``.

Everything in the report is computed from the metrics, except the paper's
Table 1, which is *comparison data* held here (``PAPER_TABLE1``) and never
enters a results path.  Sections (each only when the scenario has the cases
it needs): run summary, our Table 1 beside the paper's (ratio ours/paper in
each cell), controller ranking per frequency, the fair comparison (every
controller with and without the inverse Bouc-Wen feedforward), robustness
tables, control effort, links to the plots, what is inferred, and where we
disagree with the paper (found by rules on the numbers, with the likely
reason of each).  When the folder holds ``jacobi_importers.json`` (written by
``python benchmarks/jacobi_table.py``), Table 1's configuration under the Jacobi
importers beside our Gauss-Seidel numbers; the report itself runs no importer.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

from .records import CaseRecord, classify

__all__ = ["PAPER_TABLE1", "CONTROLLERS", "make_report", "write_report", "paper_configuration"]

CONTROLLERS = ["GfntsmcController", "LhosmcController", "PpfiController", "PidController"]
LABEL = {
    "GfntsmcController": "GFNTSMC",
    "LhosmcController": "LHOSMC",
    "PpfiController": "PPF-I",
    "PidController": "PID",
}

#: The paper's Table 1 (um): comparison data only.  {(error, f_Hz): {controller: value}}
PAPER_TABLE1 = {
    ("MAX", 25): dict(zip(CONTROLLERS, (1.06, 1.84, 1.94, 3.40), strict=True)),
    ("MAX", 50): dict(zip(CONTROLLERS, (2.09, 3.26, 3.35, 6.38), strict=True)),
    ("MAX", 100): dict(zip(CONTROLLERS, (2.47, 5.05, 5.12, 13.35), strict=True)),
    ("MAX", 200): dict(zip(CONTROLLERS, (3.25, 9.15, 11.25, 40.05), strict=True)),
    ("RMS", 25): dict(zip(CONTROLLERS, (0.26, 0.35, 0.37, 1.05), strict=True)),
    ("RMS", 50): dict(zip(CONTROLLERS, (0.57, 0.60, 0.64, 2.43), strict=True)),
    ("RMS", 100): dict(zip(CONTROLLERS, (1.14, 2.23, 2.29, 4.46), strict=True)),
    ("RMS", 200): dict(zip(CONTROLLERS, (2.10, 4.12, 4.85, 13.04), strict=True)),
}
#: The paper's configuration: GFNTSMC uses the inverse Bouc-Wen feedforward (Sec. 3.1);
#: the baselines are described without it.
PAPER_FEEDFORWARD = {
    "GfntsmcController": True,
    "LhosmcController": False,
    "PpfiController": False,
    "PidController": False,
}
PAPER_FREQS = (25, 50, 100, 200)
#: The paper's robustness claim (Sec. 4.3): "the tracking errors remain virtually unchanged"
#: for eps up to 20 %; we call a change of more than this factor "changed".
UNCHANGED_FACTOR = 1.25
#: A ratio ours/paper outside [1/2, 2] is reported as a disagreement.
RATIO_BAND = 2.0


# ---- helpers ------------------------------------------------------------------
def _rec(case) -> CaseRecord:
    return case if isinstance(case, CaseRecord) else CaseRecord.from_dict(case)


def _ctrl(case):
    return _rec(case).controller


def _ff(case):
    return _rec(case).feedforward


def _freq(case):
    return _rec(case).frequency_hz


def _plant(case):
    """The plant's parameters (a dict; fair_report's tables key on the *name* of the set,
    CaseRecord.plant_set)."""
    return _rec(case).plant_params


def _ok(c):
    return c.get("status") == "ok"


def _bad(c, key=None):
    """The cell of a case that is not ok: "failed", or "diverged" with the cell's metric
    (``key``; else MAX / RMS error) -- shown, never used."""
    if c.get("status") == "diverged":
        if key is not None:
            return f"diverged ({_num(c.get(key), 1)})"
        return f"diverged ({_num(c.get('max_error_um'), 1)} / {_num(c.get('rms_error_um'), 1)})"
    return "failed"


def _num(v, nd=3):
    if v is None:
        return "-"
    if isinstance(v, float) and not math.isfinite(v):
        return "nan"
    return f"{v:.{nd}f}"


def _short(msg, n=400):
    msg = " ".join(str(msg).split())
    return msg if len(msg) <= n else msg[:n].rsplit(" ", 1)[0] + " ..."


def _cell(c, key):
    if c is None:
        return "n/a"
    if not _ok(c):
        return _bad(c, key)
    return _num(c.get(key))


def _fkey(f):
    return int(round(f)) if f is not None and abs(f - round(f)) < 1e-9 else f


def main_cases(cases):
    """The nominal tracking cases: every case outside the robustness groups, or, for a
    robustness scenario, its nominal-plant cases (eps = 0)."""
    main = [c for c in cases if c.get("group") not in ("eps", "mode")]
    if not main:
        main = [c for c in cases if c.get("group") == "eps" and _plant(c).get("eps", 0.0) == 0.0]
    return main


def paper_configuration(cases, group=None):
    """{(controller, f): case} for the paper's feedforward configuration (nominal cases)."""
    out = {}
    for c in main_cases(cases):
        if group is not None and c.get("group") != group:
            continue
        comp, m = _ctrl(c)
        if m is None or _ff(c) != PAPER_FEEDFORWARD[m]:
            continue
        out[(m, _fkey(_freq(c)))] = c
    return out


# ---- sections -----------------------------------------------------------------
def _summary(meta):
    cases = meta["cases"]
    ok = sum(_ok(c) for c in cases)
    div = [c for c in cases if c.get("status") == "diverged"]
    wall = [c.get("wall_time_s", 0.0) for c in cases]
    steps = sum(c.get("steps", 0) for c in cases)
    lines = [
        f"# Scenario `{meta['scenario']}`",
        "",
        meta.get("description", ""),
        "",
        f"* file: `{meta['file']}`; communication step {meta['step_s'] * 1e6:g} us "
        f"({1 / meta['step_s'] / 1e3:g} kHz), coupling **{meta['coupling']}**, "
        f"order {' -> '.join(meta['order'])}; FMUs: **{meta.get('fmus', 'pythonfmu')}**"
        + {
            "native": " (the C twins, build/fmus/native)",
            "fmi3": " (the C twins as FMI 3.0 Co-Simulation FMUs, build/fmus/fmi3)",
        }.get(meta.get("fmus"), " (Python)"),
        f"* cases: {len(cases)} ({ok} ok, {len(div)} diverged, {len(cases) - ok - len(div)} failed); "
        f"{steps} co-simulation steps in all",
        f"* wall time: {meta.get('elapsed_s', float('nan')):.1f} s elapsed with {meta['jobs']} "
        f"worker(s); {sum(wall):.1f} s summed over cases"
        + (f" ({1e6 * sum(wall) / steps:.0f} us per step of the 3-FMU loop)" if steps else ""),
        "* errors `e = y - y_ref` [um] over the measured window (whole periods after the "
        "transient); control `u` [V] over the same window; saturation = steps clamped at "
        "the amplifier limit in the window.",
        "",
    ]
    failed = [c for c in cases if c.get("status") == "failed"]
    if div:
        lines += [
            "**Diverged cases** (they ran to the end, but the MAX error exceeds the scan amplitude "
            "or the command is clamped in more than 5 % of the measured steps: shown as "
            "`diverged (MAX)`, used by no ranking, ratio or finding):",
            "",
        ]
        lines += [f"* `{c['id']}`: {_short(c.get('diverged', '?'))}" for c in div]
        lines.append("")
    if failed:
        lines += ["**Failed cases** (an FMU error or a divergence guard; shown as `failed`):", ""]
        lines += [f"* `{c['id']}`: {_short(c.get('error', '?'))}" for c in failed]
        lines.append("")
    return lines


def _table1(meta, group=None):
    cases = [c for c in meta["cases"] if group is None or c.get("group") == group]
    pc = paper_configuration(cases)
    if not pc:
        return [], {}
    lines = [
        "## Table 1: ours beside the paper's",
        "",
        "Paper configuration: GFNTSMC with the inverse Bouc-Wen feedforward, the three "
        "baselines without (as the paper describes them).  Each cell: **ours** / paper "
        "(ratio ours/paper).",
        "",
        "| error | f (Hz) | " + " | ".join(LABEL[m] for m in CONTROLLERS) + " |",
        "|---|---|" + "---|" * len(CONTROLLERS),
    ]
    ratios = {}
    have = {f for _, f in pc}
    for err, key in (("MAX", "max_error_um"), ("RMS", "rms_error_um")):
        for f in (f for f in PAPER_FREQS if f in have):
            cells = []
            for m in CONTROLLERS:
                c = pc.get((m, f))
                paper = PAPER_TABLE1[(err, f)][m]
                if c is None:
                    cells.append(f"n/a / {paper:.2f}")
                elif not _ok(c):
                    cells.append(f"{_bad(c, key)} / {paper:.2f}")
                else:
                    r = c[key] / paper
                    ratios[(err, f, m)] = r
                    cells.append(f"**{c[key]:.3f}** / {paper:.2f} ({r:.2f})")
            lines.append(f"| {err} | {f} | " + " | ".join(cells) + " |")
    lines.append("")
    return lines, ratios


def _ranking(meta):
    pc = paper_configuration(meta["cases"])
    if not pc:
        return [], []
    if not any(_ok(c) for c in pc.values()):
        return [], []
    lines = [
        "## Controller ranking per frequency (paper configuration, by RMS error)",
        "",
        "| f (Hz) | ours (best first, RMS um) | paper |",
        "|---|---|---|",
    ]
    differs = []
    for f in PAPER_FREQS:
        have = [(pc[(m, f)]["rms_error_um"], m) for m in CONTROLLERS if (m, f) in pc and _ok(pc[(m, f)])]
        if not have:
            continue
        ours = [m for _, m in sorted(have)]
        paper = sorted((m for _, m in have), key=lambda m: PAPER_TABLE1[("RMS", f)][m])
        lines.append(
            f"| {f} | "
            + " < ".join(f"{LABEL[m]} {v:.3f}" for v, m in sorted(have))
            + " | "
            + " < ".join(LABEL[m] for m in paper)
            + " |"
        )
        if ours != paper:
            differs.append((f, ours, paper))
    lines.append("")
    return lines, differs


def _fair(meta, group=None):
    cases = [c for c in main_cases(meta["cases"]) if group is None or c.get("group") == group]
    pairs = {}
    for c in cases:
        comp, m = _ctrl(c)
        if m is None:
            continue
        pairs.setdefault((m, _fkey(_freq(c))), {})[_ff(c)] = c
    if not any(len(v) == 2 for v in pairs.values()):
        return [], {}
    freqs = sorted({f for _, f in pairs})
    lines = [
        "## Fair comparison: every controller with and without the inverse Bouc-Wen feedforward",
        "",
        "MAX / RMS error [um]; `ff` = inverse Bouc-Wen feedforward on.",
        "",
        "| controller | ff | " + " | ".join(f"{f:g} Hz" for f in freqs) + " |",
        "|---|---|" + "---|" * len(freqs),
    ]
    gain = {}
    for m in CONTROLLERS:
        for ff in (True, False):
            row = []
            for f in freqs:
                c = pairs.get((m, f), {}).get(ff)
                row.append(
                    "n/a"
                    if c is None
                    else (_bad(c) if not _ok(c) else f"{c['max_error_um']:.3f} / {c['rms_error_um']:.3f}")
                )
            if all(r == "n/a" for r in row):
                continue
            lines.append(f"| {LABEL[m]} | {'on' if ff else 'off'} | " + " | ".join(row) + " |")
        for f in freqs:
            p = pairs.get((m, f), {})
            if True in p and False in p and _ok(p[True]) and _ok(p[False]):
                gain[(m, f)] = p[False]["rms_error_um"] / max(p[True]["rms_error_um"], 1e-300)
    lines.append("")
    best = {}
    for f in freqs:
        have = [
            (c["rms_error_um"], m, ff)
            for m in CONTROLLERS
            for ff, c in pairs.get((m, f), {}).items()
            if _ok(c)
        ]
        if have:
            v, m, ff = min(have)
            best[f] = (m, ff, v)
    margin = []
    for f in freqs:
        g = pairs.get(("GfntsmcController", f), {})
        others_on = [
            pairs[(m, f)][True]["rms_error_um"]
            for m in CONTROLLERS[1:]
            if True in pairs.get((m, f), {}) and _ok(pairs[(m, f)][True])
        ]
        others_paper = [
            pairs[(m, f)][False]["rms_error_um"]
            for m in CONTROLLERS[1:]
            if False in pairs.get((m, f), {}) and _ok(pairs[(m, f)][False])
        ]
        if True in g and _ok(g[True]) and others_on and others_paper:
            gv = g[True]["rms_error_um"]
            fk = _fkey(f)
            pt = PAPER_TABLE1.get(("RMS", fk))
            paper = min(pt[m] for m in CONTROLLERS[1:]) / pt["GfntsmcController"] if pt else None
            margin.append(
                f"{f:g} Hz: x{min(others_paper) / gv:.2f} (baselines without ff), "
                f"x{min(others_on) / gv:.2f} (all with ff)" + (f", paper x{paper:.2f}" if paper else "")
            )
    if margin:
        lines += [
            "GFNTSMC's margin, best other controller's RMS / GFNTSMC's RMS (GFNTSMC with ff): "
            + "; ".join(margin)
            + ".",
            "",
        ]
    if best:
        lines += [
            "Best of all eight configurations per frequency (RMS): "
            + "; ".join(
                f"{f:g} Hz: {LABEL[m]} ff {'on' if ff else 'off'} ({v:.3f} um)"
                for f, (m, ff, v) in best.items()
            ),
            "",
        ]
    return lines, gain


def _robustness(meta):
    lines, findings = [], []
    cases = meta["cases"]
    f1_nom = meta.get("plant_defaults", {}).get("f1", 716.0)
    for group, title, key, fmt in (
        ("eps", "a_k x (1 + eps)", "eps", lambda v: f"{100 * v:g} %"),
        (
            "mode",
            "first-mode frequency lowered",
            "f1",
            lambda v: f"{100 * (1 - v / f1_nom):.0f} % ({v:g} Hz)",
        ),
    ):
        gc = [c for c in cases if c.get("group") == group]
        if not gc:
            continue
        levels = sorted(
            {_plant(c).get(key, meta["plant_defaults"].get(key)) for c in gc}, reverse=(group == "mode")
        )
        combos = [
            (m, ff)
            for m in CONTROLLERS
            for ff in (True, False)
            if any(_ctrl(c)[1] == m and _ff(c) == ff for c in gc)
        ]
        lines += [
            f"## Robustness: {title} (50 Hz triangle, controllers unchanged)",
            "",
            "MAX / RMS error [um]; last column: RMS at the largest change / RMS at none.",
            "",
            "| controller | ff | " + " | ".join(fmt(v) for v in levels) + " | RMS ratio |",
            "|---|---|" + "---|" * (len(levels) + 1),
        ]
        for m, ff in combos:
            row, rms = [], []
            for v in levels:
                c = next(
                    (
                        c
                        for c in gc
                        if _ctrl(c)[1] == m
                        and _ff(c) == ff
                        and _plant(c).get(key, meta["plant_defaults"].get(key)) == v
                    ),
                    None,
                )
                row.append(
                    "n/a"
                    if c is None
                    else (_bad(c) if not _ok(c) else f"{c['max_error_um']:.3f} / {c['rms_error_um']:.3f}")
                )
                rms.append(c["rms_error_um"] if c is not None and _ok(c) else None)
            ratio = rms[-1] / rms[0] if rms[0] and rms[-1] is not None else None
            lines.append(
                f"| {LABEL[m]} | {'on' if ff else 'off'} | " + " | ".join(row) + f" | {_num(ratio, 2)} |"
            )
            if ratio is None and rms[0] is not None:
                findings.append((group, m, ff, None))
            elif ratio is not None and (ratio > UNCHANGED_FACTOR or ratio < 1 / UNCHANGED_FACTOR):
                findings.append((group, m, ff, ratio))
        lines += [
            "",
            "Control action (steady state, measured window): u RMS / peak [V], saturated steps:",
            "",
            "| controller | ff | " + " | ".join(fmt(v) for v in levels) + " |",
            "|---|---|" + "---|" * len(levels),
        ]
        for m, ff in combos:
            row = []
            for v in levels:
                c = next(
                    (
                        c
                        for c in gc
                        if _ctrl(c)[1] == m
                        and _ff(c) == ff
                        and _plant(c).get(key, meta["plant_defaults"].get(key)) == v
                    ),
                    None,
                )
                row.append(
                    "n/a"
                    if c is None
                    else (
                        _bad(c, "u_rms_V")
                        if not _ok(c)
                        else f"{c['u_rms_V']:.2f} / {c['u_peak_V']:.2f} / {c.get('saturation_count', 0)}"
                    )
                )
            lines.append(f"| {LABEL[m]} | {'on' if ff else 'off'} | " + " | ".join(row) + " |")
        lines.append("")
    return lines, findings


def _effort(meta):
    cs = [c for c in meta["cases"] if _ok(c) and c.get("group") not in ("eps", "mode")]
    if not cs or "u_rms_V" not in cs[0]:
        return []
    lines = [
        "## Control effort",
        "",
        "u RMS / peak [V] and saturated steps in the measured window.",
        "",
        "| case | u RMS | u peak | saturated | wall time (s) |",
        "|---|---|---|---|---|",
    ]
    for c in cs:
        lines.append(
            f"| `{c['id']}` | {c['u_rms_V']:.3f} | {c['u_peak_V']:.3f} | "
            f"{c.get('saturation_count', 0)} | {c.get('wall_time_s', 0):.2f} |"
        )
    lines.append("")
    return lines


def _plots(folder):
    pngs = sorted(Path(folder).glob("*.png"))
    if not pngs:
        return []
    return ["## Plots", ""] + [f"* [{p.stem}]({p.name})" for p in pngs] + [""]


def _inferred(meta):
    defaults = meta.get("plant_defaults", {})
    diffs, amps = {}, set()
    for c in meta["cases"]:
        for k, v in _plant(c).items():
            if defaults.get(k) != v:
                diffs.setdefault(k, set()).add(v)
        for comp, m in c["models"].items():
            if m == "ScanReference":
                amps.add(c["params"][comp].get("amplitude", 10.0))
    lines = [
        "## What is inferred",
        "",
        "* **Plant** (the paper publishes no coefficients): four modes 716 / 2200 / 4500 / "
        "8000 Hz, damping 0.02 / 0.03 / 0.04 / 0.05, DC-gain shares 0.99203 / 0.005 / "
        "0.00203 / 0.00094, 50 us delay by a 2/2 Pade factor (10th order), unit DC gain, "
        "sensor 5 um/V, amplifier input clamp +/-10 V; Bouc-Wen d 3.2, a1 1.3, a2 0.6, "
        "a3 0.05 are the paper's (docs/plant-model.md in the nanopos-fmu repository).",
        f"* **Amplitude** of the references: +/-{', '.join(f'{a:g}' for a in sorted(amps))} um "
        "(inferred: the paper does not state it).",
    ]
    if diffs:
        lines.append(
            "* Plant parameters this scenario changes from the reference plant: "
            + "; ".join(
                f"`{k}` = {', '.join(f'{v:g}' for v in sorted(vs, key=float))} (reference {defaults.get(k)})"
                for k, vs in sorted(diffs.items())
            )
        )
    else:
        lines.append(
            "* The plant **equals the controllers' nominal model** (no mismatch, no sensor "
            "noise): an exact-model simulation, which favours the model-based controllers "
            "far more than a bench does."
        )
    lines += [
        "* Controller parameters: the controllers' own defaults (the paper's published "
        "numbers where it gives them; see the controllers' docs for the tuned presets).",
        "",
    ]
    return lines, diffs


def _disagreements(meta, ratios, differs, gain, robust, diffs):
    lines = ["## Where we disagree with the paper, and the likely reasons", ""]
    items = []
    exact = not diffs
    for m in CONTROLLERS:
        rs = {(e, f): r for (e, f, mm), r in ratios.items() if mm == m}
        if not rs:
            continue
        lo = {k: r for k, r in rs.items() if r < 1 / RATIO_BAND}
        hi = {k: r for k, r in rs.items() if r > RATIO_BAND}
        for which, sel, word in (("lo", lo, "smaller"), ("hi", hi, "larger")):
            if not sel:
                continue
            span = ", ".join(f"{e} {f} Hz x{r:.2f}" for (e, f), r in sorted(sel.items()))
            why = []
            if which == "lo":
                if exact and (m in ("GfntsmcController", "LhosmcController") or PAPER_FEEDFORWARD[m]):
                    why.append("the simulated plant equals the controller's model (no mismatch, no noise)")
                if m == "PidController":
                    why.append(
                        "with the published gains on this plant the PID is far better than "
                        "the paper's PID column: the paper's PID was degraded by something "
                        "it does not describe (we do not detune it to match)"
                    )
                if m == "GfntsmcController":
                    why.append(
                        "GFNTSMC runs our tuned reduced-order preset (n = 2 on the 716 Hz "
                        "mode, one-sample prediction): the paper's n = 10 numbers give no "
                        "feedback stiffness on this plant and diverge (scenario "
                        "`gfntsmc_paper_preset.toml`, docs/gfntsmc.md)"
                    )
                if m == "LhosmcController":
                    why.append(
                        "the paper gives no LHOSMC numbers ('well tuned'); ours is tuned "
                        "by the same method as our GFNTSMC preset"
                    )
            else:
                why.append(
                    "our inferred plant (modes, delay, amplitude) differs from the paper's unpublished one"
                )
                if m in ("GfntsmcController", "LhosmcController"):
                    why.append("the controller preset may be less aggressive than the paper's")
            items.append(
                f"* **{LABEL[m]}**: ours is more than {RATIO_BAND:g}x {word} than the "
                f"paper's ({span}). Likely: " + "; ".join(why) + "."
            )
    by_order = {}
    for f, ours, paper in differs:
        by_order.setdefault((tuple(ours), tuple(paper)), []).append(f)
    for (ours, paper), fs in by_order.items():
        items.append(
            f"* **Ranking** at {', '.join(f'{f:g}' for f in fs)} Hz differs: ours "
            + " < ".join(LABEL[m] for m in ours)
            + ", paper "
            + " < ".join(LABEL[m] for m in paper)
            + " (by RMS error)."
        )
    for m in CONTROLLERS:
        gs = sorted((f, g) for (mm, f), g in gain.items() if mm == m and g > 1.5)
        if m == "GfntsmcController" or not gs:
            continue
        items.append(
            f"* The inverse Bouc-Wen feedforward improves **{LABEL[m]}** "
            + ", ".join(f"{g:.1f}x at {f:g} Hz" for f, g in gs)
            + " in RMS: part of the "
            "paper's margin of GFNTSMC over the baselines comes from the feedforward "
            "GFNTSMC alone receives there, not from the sliding-mode feedback."
        )
    eps_max = max([_plant(c).get("eps", 0.0) for c in meta["cases"] if c.get("group") == "eps"] or [0.0])
    for group, m, ff, r in robust:
        what = f"a_k x {1 + eps_max:g}" if group == "eps" else "largest first-mode shift"
        if r is None:
            items.append(
                f"* Robustness ({what}): **{LABEL[m]}** (ff {'on' if ff else 'off'}) "
                "fails, while the paper reports errors virtually unchanged."
            )
        else:
            if group == "eps":
                why = (
                    f"a_k x {1 + eps_max:g} lowers the plant's DC gain to 1/{1 + eps_max:g} = "
                    f"{1 / (1 + eps_max):.2f}, so "
                    + (
                        "the feedforward computed from the nominal model is "
                        f"{100 * (1 - 1 / (1 + eps_max)):.0f} % off and the feedback must make up "
                        "the difference"
                        if ff
                        else "the loop gain drops by the same factor"
                    )
                )
            else:
                why = (
                    "the controller's nominal model (and feedforward) does not know the softer first mode"
                    if ff
                    else "the resonance moves towards the loop's crossover"
                )
            items.append(
                f"* Robustness ({what}): **{LABEL[m]}** (ff {'on' if ff else 'off'}) RMS "
                f"changes x{r:.2f} while the paper reports errors virtually unchanged. "
                f"Likely: {why}."
            )
    div = [c["id"] for c in meta["cases"] if c.get("status") == "diverged"]
    if div:
        items.append(
            f"* {len(div)} case(s) diverged (error above the scan amplitude or clamped in more "
            "than 5 % of the steps; no ratio, ranking or gain above uses them): "
            + ", ".join(f"`{i}`" for i in div)
            + "."
        )
    failed = [c["id"] for c in meta["cases"] if c.get("status") == "failed"]
    if failed:
        items.append(
            f"* {len(failed)} case(s) failed to run to the end: " + ", ".join(f"`{i}`" for i in failed) + "."
        )
    if not items:
        items.append("* No cell of this scenario falls outside the rules above.")
    lines += items
    lines += [
        "",
        f"Rules: a Table 1 cell disagrees when ours/paper is outside [1/{RATIO_BAND:g}, "
        f"{RATIO_BAND:g}]; a robustness error is 'changed' beyond x{UNCHANGED_FACTOR:g}; "
        "feedforward gains above x1.5 are listed.",
        "",
    ]
    return lines


def _sibling_exact(folder, meta):
    """For a mismatch scenario: the exact-model tracking results beside it, if present."""
    sib = Path(folder).parent / "tracking" / "metrics.json"
    if meta["scenario"] == "tracking" or not sib.is_file():
        return []
    other = json.loads(sib.read_text())
    pe, pm = paper_configuration(other["cases"]), paper_configuration(meta["cases"])
    if not pe or not pm:
        return []
    lines = [
        "## Exact model vs this scenario (paper configuration, RMS um)",
        "",
        f"From `{sib}` beside this folder.",
        "",
        "| f (Hz) | " + " | ".join(f"{LABEL[m]} exact / here" for m in CONTROLLERS) + " |",
        "|---|" + "---|" * len(CONTROLLERS),
    ]
    for f in PAPER_FREQS:
        lines.append(
            f"| {f} | "
            + " | ".join(
                f"{_cell(pe.get((m, f)), 'rms_error_um')} / {_cell(pm.get((m, f)), 'rms_error_um')}"
                for m in CONTROLLERS
            )
            + " |"
        )
    lines.append("")
    return lines


#: written by ``python benchmarks/jacobi_table.py`` beside the results folders (or into one);
#: shown when present
JACOBI_FILE = "jacobi_importers.json"
JACOBI_IMPORTERS = ("libcosim", "ecos")


def _jacobi_importers(folder, meta=None):
    """Table 1's configuration under the Jacobi importers (plant tau = 0) beside our
    Gauss-Seidel numbers, from ``JACOBI_FILE`` in the folder (the report runs no importer)."""
    # in the folder, or beside it (where the script writes it by default: ``nanopos run``
    # replaces the folder) for the scenario the file was made from
    here, beside = Path(folder) / JACOBI_FILE, Path(folder).parent / JACOBI_FILE
    p = here if here.is_file() else beside
    if not p.is_file():
        return []
    head = ["## Table 1 under Jacobi masters (libcosim, ecos; plant tau = 0)", ""]
    where = "in this folder" if p == here else "beside this folder"
    try:
        data = json.loads(p.read_text())
        if p == beside and (meta is None or data.get("scenario_name") != meta.get("scenario")):
            return []
        cells = {(c["controller"], _fkey(c["frequency"])): c for c in data["cells"]}
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as exc:
        return head + [
            f"`{p.name}` {where} could not be read ({type(exc).__name__}: {exc}); "
            "write it again with `python benchmarks/jacobi_table.py`.",
            "",
        ]
    imps = [i for i in JACOBI_IMPORTERS if any(i in c for c in cells.values())]
    freqs = sorted({f for _, f in cells})
    lines = head + [
        f"From `{p.name}` {where}, written by `{data.get('generated_by', '?')}` "
        "(the report runs no importer).  The paper configuration (GFNTSMC with the inverse "
        "Bouc-Wen feedforward, the baselines without) in Jacobi order under "
        + " and ".join(imps)
        + ", with the SSP packages' default parameter set `jacobi`: the "
        "plant's delay `tau = 0`, because the Jacobi coupling itself gives the command to the "
        "plant one 50 us step later.  Each cell: **ours, Gauss-Seidel, tau = 50 us** / "
        + " / ".join(imps)
        + " (importer / ours).",
        "",
        "| error | f (Hz) | " + " | ".join(LABEL[m] for m in CONTROLLERS) + " |",
        "|---|---|" + "---|" * len(CONTROLLERS),
    ]
    worst = 0.0
    for err, key, rk in (("MAX", "max_error_um", "max_ratio"), ("RMS", "rms_error_um", "rms_ratio")):
        for f in freqs:
            row = []
            for m in CONTROLLERS:
                c = cells.get((m, f))
                if c is None or "gauss_seidel" not in c:
                    row.append("n/a")
                    continue
                parts = [f"**{_num(c['gauss_seidel'][key])}**"]
                for i in imps:
                    e = c.get(i)
                    if e is None:
                        parts.append("n/a")
                        continue
                    worst = max(worst, abs(e[rk] - 1.0))
                    parts.append(f"{_num(e[key])} ({e[rk]:.3f})")
                row.append(" / ".join(parts))
            lines.append(f"| {err} | {f} | " + " | ".join(row) + " |")
    agree = [c[i]["max_dy_vs_jacobi_master_um"] for c in cells.values() for i in imps if i in c]
    # the file's Gauss-Seidel numbers against this folder's own (same cases, same code?)
    stale = []
    for (m, f), c in sorted(cells.items()):
        here = paper_configuration(meta["cases"]).get((m, f)) if meta else None
        if here is not None and _ok(here) and "gauss_seidel" in c:
            d = abs(here["rms_error_um"] - c["gauss_seidel"]["rms_error_um"])
            if d > 1e-9 * max(1.0, here["rms_error_um"]):
                stale.append(f"{LABEL[m]} {f} Hz")
    if stale:
        lines += [
            "",
            f"**Note**: the file's Gauss-Seidel RMS differs from this folder's metrics for "
            f"{', '.join(stale)}: it was made with other code or parameters; run "
            "`python benchmarks/jacobi_table.py` again.",
        ]
    lines += [
        "",
        f"Largest |importer / ours - 1| over the cells: **{worst:.3f}** (expected within 0.10)"
        + (
            f"; each importer run equals our own Jacobi master with tau = 0 to {max(agree):.1e} um."
            if agree
            else "."
        ),
        "",
        "What remains is the difference between the plant's 2/2 Pade factor and a pure "
        "delay of one sample: both are all-pass with the delay's phase below a few kHz "
        "(phase error 4e-6 rad at 1 kHz, 0.011 rad at 5 kHz), but at the held "
        "command's harmonics near the 20 kHz sampling rate (the triangle's corners) "
        "the Pade factor is far from a delay (0.23 rad off at 10 kHz), so the response "
        "between samples and the peak errors at the corners differ slightly; the RMS "
        "errors agree more closely than the MAX errors.",
        "",
    ]
    return lines


def make_report(folder) -> str:
    folder = Path(folder)
    meta = json.loads((folder / "metrics.json").read_text())
    # a folder written before the diverged status existed is reported by today's rule
    meta["cases"] = [classify(c) for c in meta["cases"]]
    from .fair_report import (
        is_fair,
        is_freqresp,
        is_robust_rc,
        is_settling,
        make_fair_report,
        make_freqresp_report,
        make_robust_rc_report,
        make_settling_report,
    )

    if is_fair(meta):  # scenarios/fair.toml: its own sections (experiments/fair_report.py)
        return make_fair_report(folder, meta, _summary(meta))
    if is_settling(meta):  # scenarios/settling.toml
        return make_settling_report(folder, meta, _summary(meta))
    if is_robust_rc(meta):  # scenarios/robust_rc.toml
        return make_robust_rc_report(folder, meta, _summary(meta))
    if is_freqresp(meta):  # scenarios/freqresp.toml
        return make_freqresp_report(folder, meta, _summary(meta))
    lines = _summary(meta)
    t1, ratios = _table1(meta)
    lines += t1
    rk, differs = _ranking(meta)
    lines += rk
    fair, gain = _fair(meta)
    lines += fair
    lines += _sibling_exact(folder, meta)
    lines += _jacobi_importers(folder, meta)
    rob, robust = _robustness(meta)
    lines += rob
    if not rob:
        lines += _effort(meta)
    lines += _plots(folder)
    inf, diffs = _inferred(meta)
    lines += inf
    lines += _disagreements(meta, ratios, differs, gain, robust, diffs)
    return "\n".join(lines) + "\n"


def write_report(folder) -> Path:
    p = Path(folder) / "report.md"
    p.write_text(make_report(folder))
    return p
