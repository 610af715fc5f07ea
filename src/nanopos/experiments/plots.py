"""The paper's figures from our runs (matplotlib, Agg backend, PNG).

``make_plots(folder, meta)`` draws whatever the scenario's cases allow:

* ``fig1b_magnitude.png``: model magnitude |G(j2 pi f)| 10 Hz - 10 kHz (log axes),
  the reference plant and every plant variant of the scenario;
* ``fig2b_hysteresis.png``: hysteresis loop y vs u, 1 Hz sine of +/-10 um output,
  open loop on the core plant (reference plant and the scenario's, if it differs);
* ``fig5_tracking.png``: tracking and error traces per frequency, all controllers
  in the paper's configuration (``fig5_tracking_ff.png``: all with feedforward);
* ``fig6_phase.png`` / ``fig7_sliding.png``: GFNTSMC diagnostics at 50 Hz, the last
  sliding variable s_{n-1} against its derivative, and s_1..s_{n-1} over time;
* ``fig8_robustness.png``: MAX / RMS error bars vs eps (and vs first-mode shift);
* ``fig9_control.png``: steady-state control actions vs eps.
"""

from __future__ import annotations

import math
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from .report import CONTROLLERS, LABEL, PAPER_FEEDFORWARD, _ctrl, _ff, _fkey, _freq, _ok, _plant  # noqa: E402

__all__ = ["make_plots", "hysteresis_loop"]

COLORS = {
    "GfntsmcController": "tab:red",
    "LhosmcController": "tab:purple",
    "PpfiController": "tab:green",
    "PidController": "tab:blue",
}


def _csv(folder, case):
    from .results import read_csv

    p = Path(folder) / case["csv"]
    return read_csv(p) if p.is_file() else None


def _save(fig, folder, name):
    fig.savefig(Path(folder) / name, dpi=110)
    plt.close(fig)


_BW = ("d", "a1", "a2", "a3")
_NOT_LINEAR = _BW + ("noise_std", "noise_seed", "hysteresis", "u_max", "sensor_gain")


def _plant_variants(meta, keep):
    """Distinct plants of the scenario, reduced to the parameters ``keep(name)`` selects."""
    defaults = meta.get("plant_defaults", {})
    seen = {}
    for c in meta["cases"]:
        p = {k: v for k, v in _plant(c).items() if keep(k) and defaults.get(k) != v}
        seen.setdefault(tuple(sorted(p.items())), p)
    return list(seen.values())


def _plant_label(p):
    return "reference plant" if not p else "plant " + ", ".join(f"{k}={v:g}" for k, v in p.items())


def fig1b(folder, meta):
    from ..physics.plant import PiezoAxisPlant

    f = np.logspace(1, 4, 800)
    fig, ax = plt.subplots(figsize=(7, 4.2))
    variants = _plant_variants(meta, lambda k: k not in _NOT_LINEAR)
    if {} not in variants:
        variants = [{}] + variants
    for p in variants:
        lin = PiezoAxisPlant.from_params(
            **{k: v for k, v in p.items() if k in PiezoAxisPlant.PARAM_DEFAULTS}
        ).linear
        mag = np.abs(lin.freqresp(f))
        lw = 2.0 if not p else 1.0
        ax.loglog(f, mag, lw=lw, label=_plant_label(p))
    ax.set_xlim(10, 1e4)
    ax.set_xlabel("frequency (Hz)")
    ax.set_ylabel("|G(j2πf)|  (um/um, H -> y)")
    ax.set_title("Fig. 1b: magnitude response of the 10th-order model (4 modes + 2/2 Padé delay)", fontsize=9)
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7)
    _save(fig, folder, "fig1b_magnitude.png")


def hysteresis_loop(plant_params=None, freq=1.0, y_amp=10.0, h=5e-5):
    """Open-loop 1 Hz sine through the core plant with the input amplitude that
    gives +/-y_amp um; returns (u, y) over the second cycle and the amplitude [V]."""
    from ..physics.hysteresis import BoucWen, BoucWenParams
    from ..physics.plant import PiezoAxisPlant

    plant_params = dict(plant_params or {})
    plant_params.pop("noise_std", None)
    p = {**PiezoAxisPlant.PARAM_DEFAULTS, **plant_params}
    bwp = BoucWenParams(p["d"], p["a1"], p["a2"], p["a3"])
    dc = 1.0 / (1.0 + p.get("eps", 0.0))

    def peak(A):  # quasi-static: G(j2pi*1Hz) = DC gain to 1e-5
        bw = BoucWen(bwp)
        th = np.linspace(0, 4 * np.pi, 4001)
        return max(dc * bw.apply(A * math.sin(t)) for t in th[2000:])

    a, b = y_amp / p["d"], 3 * y_amp / p["d"]
    for _ in range(60):  # bisection: peak(A) increases with A
        m = 0.5 * (a + b)
        if peak(m) < y_amp:
            a = m
        else:
            b = m
    A = 0.5 * (a + b)
    plant = PiezoAxisPlant.from_params(
        **{k: v for k, v in plant_params.items() if k in PiezoAxisPlant.PARAM_DEFAULTS}
    )
    n = int(round(2.0 / freq / h))
    u = A * np.sin(2 * np.pi * freq * h * np.arange(n))
    y = np.empty(n)
    for k in range(n):
        plant.step(u[k], 0.0, h)
        y[k] = plant.y
    half = n // 2
    return u[half:], y[half:], A


def fig2b(folder, meta):
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    variants = _plant_variants(meta, lambda k: k in _BW)
    shown = [{}] + [p for p in variants if p]
    for p in shown[:3]:
        u, y, A = hysteresis_loop(p)
        ax.plot(u, y, label=f"{_plant_label(p)}\n(u amplitude {A:.2f} V)")
    ax.plot([-4, 4], [-12.8, 12.8], "k:", lw=0.8, label="d*u (no hysteresis)")
    ax.set_xlabel("amplifier input u (V)")
    ax.set_ylabel("displacement y (um)")
    ax.set_title("Fig. 2b: hysteresis loop, 1 Hz sine, ±10 um (open loop, model)", fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=7, loc="lower right")
    _save(fig, folder, "fig2b_hysteresis.png")


def _tracking_cases(meta, all_ff=False):
    out = {}
    for c in meta["cases"]:
        _, m = _ctrl(c)
        if m is None or c.get("group") in ("eps", "mode") or not _ok(c):
            continue
        if _ff(c) if all_ff else _ff(c) == PAPER_FEEDFORWARD[m]:
            out.setdefault(_fkey(_freq(c)), {})[m] = c
    return out


ERR_LINTHRESH = 0.02  # um: Fig. 5 error panels are linear below, logarithmic above


def fig5(folder, meta, all_ff=False):
    tc = _tracking_cases(meta, all_ff)
    if not tc:
        return
    freqs = sorted(tc)
    fig, axes = plt.subplots(2, len(freqs), figsize=(3.6 * len(freqs), 6.2), squeeze=False)
    for j, f in enumerate(freqs):
        a1, a2 = axes[0, j], axes[1, j]
        ref_drawn = False
        for m in CONTROLLERS:
            c = tc[f].get(m)
            if c is None:
                continue
            r = _csv(folder, c)
            if r is None:
                continue
            T = 1.0 / f
            sel = r["time"] >= r["time"][-1] - 2 * T  # last two periods
            t = (r["time"][sel] - r["time"][sel][0]) * 1e3
            if not ref_drawn:
                a1.plot(t, r["ref.y_ref"][sel], "k--", lw=1.0, label="reference")
                ref_drawn = True
            lab = f"{LABEL[m]}{' +ff' if _ff(c) else ''}"
            z = 10 - CONTROLLERS.index(m)  # GFNTSMC on top: its small error is not hidden
            a1.plot(t, r["plant.y"][sel], color=COLORS[m], lw=0.9, label=lab, zorder=z)
            a2.plot(t, r["plant.y"][sel] - r["ref.y_ref"][sel], color=COLORS[m], lw=0.9, label=lab, zorder=z)
        a1.set_title(f"{f:g} Hz triangle")
        a1.set_ylabel("y (um)")
        # symmetric log scale: the smallest error stays readable beside the largest
        a2.set_yscale("symlog", linthresh=ERR_LINTHRESH)
        a2.set_ylabel(f"error y - y_ref (um, symlog, linear below {ERR_LINTHRESH:g})")
        a2.set_xlabel("time in the last two periods (ms)")
        for a in (a1, a2):
            a.grid(True, alpha=0.3)
        if j == 0:
            a1.legend(fontsize=7, loc="lower left")
            a2.legend(fontsize=7, loc="lower left")
    what = (
        "every controller with inverse Bouc-Wen feedforward"
        if all_ff
        else "paper configuration (GFNTSMC with feedforward, baselines without)"
    )
    fig.suptitle(f"Fig. 5: tracking (top) and error (bottom), {what}; no offsets between traces", fontsize=10)
    fig.tight_layout()
    _save(fig, folder, "fig5_tracking_ff.png" if all_ff else "fig5_tracking.png")


def _gfntsmc_case(meta):
    best = None
    for c in meta["cases"]:
        _, m = _ctrl(c)
        if m == "GfntsmcController" and _ok(c) and c.get("group") not in ("eps", "mode") and _ff(c):
            if best is None or abs(_freq(c) - 50) < abs(_freq(best) - 50):
                best = c
    return best


def _s_signals(r):
    names = [n for n in r.dtype.names if n.startswith("ctrl.s") and n[6:].isdigit()]
    names.sort(key=lambda n: int(n[6:]))
    used = [n for n in names if np.any(r[n] != 0.0)]
    return used


def fig6_7(folder, meta):
    c = _gfntsmc_case(meta)
    if c is None:
        return
    r = _csv(folder, c)
    if r is None or "ctrl.ds_last" not in r.dtype.names:
        return
    used = _s_signals(r)
    if not used:
        return
    last = used[-1]
    n = int(last[6:]) + 1
    f = _freq(c)
    T = 1.0 / f
    sel = r["time"] >= r["time"][-1] - 2 * T
    fig, ax = plt.subplots(figsize=(5.5, 4.5))
    # realised trajectory: the recorded s_{n-1} samples differenced (for this plot
    # only; the controller itself never differentiates a measurement)
    s_rec = r[last]
    ds_real = np.gradient(s_rec, r["time"])
    ax.plot(
        s_rec[sel],
        ds_real[sel],
        lw=0.5,
        color="tab:blue",
        marker=".",
        ms=2,
        label=f"realised, per 50 us sample (difference of the recorded s_{n - 1})",
    )
    ax.plot(
        s_rec[sel],
        r["ctrl.ds_last"][sel],
        lw=0.8,
        color="tab:red",
        ls="--",
        label="demanded by the reaching law (Eq. 15)",
    )
    ax.plot([0], [0], "ko", ms=4)
    ax.legend(fontsize=7)
    ax.set_xlabel(f"s_{n - 1}")
    ax.set_ylabel(f"ds_{n - 1}/dt (1/s x units of s)")
    ax.set_title(
        f"Fig. 6: phase portrait of s_{n - 1}, design order n = {n}\n(the paper's n = 10 "
        f"shows s_9); GFNTSMC + ff, {f:g} Hz, last two periods",
        fontsize=9,
    )
    ax.grid(True, alpha=0.3)
    fig.tight_layout()
    _save(fig, folder, "fig6_phase.png")

    fig, (a1, a2) = plt.subplots(2, 1, figsize=(7, 6), sharex=True)
    t = (r["time"][sel] - r["time"][sel][0]) * 1e3
    for nm in used:
        a1.plot(t, r[nm][sel], lw=0.9, label=nm.replace("ctrl.", ""))
    a1.set_ylabel("sliding variables")
    a1.legend(fontsize=7)
    a1.grid(True, alpha=0.3)
    which = "sliding variable s_1" if n == 2 else f"sliding variables s_1..s_{n - 1}"
    a1.set_title(f"Fig. 7: {which} (design order n = {n}), GFNTSMC + ff, {f:g} Hz", fontsize=10)
    a2.plot(t, r["ctrl.ds_last"][sel], color="tab:red", lw=0.9)
    a2.set_ylabel(f"demanded ds_{n - 1}/dt")
    a2.set_title(
        f"ds_{n - 1}/dt demanded by the reaching law (Eq. 15), not a measured derivative", fontsize=9
    )
    a2.set_xlabel("time in the last two periods (ms)")
    a2.grid(True, alpha=0.3)
    fig.tight_layout()
    _save(fig, folder, "fig7_sliding.png")


def _group_table(meta, group, key):
    d = {}
    for c in meta["cases"]:
        if c.get("group") != group:
            continue
        _, m = _ctrl(c)
        if m is None or _ff(c) != PAPER_FEEDFORWARD[m]:
            continue
        v = _plant(c).get(key, meta.get("plant_defaults", {}).get(key))
        d.setdefault(m, {})[v] = c
    return d


def fig8(folder, meta):
    panels = [(g, k) for g, k in (("eps", "eps"), ("mode", "f1")) if _group_table(meta, g, k)]
    if not panels:
        return
    f1n = meta.get("plant_defaults", {}).get("f1", 716.0)
    fig, axes = plt.subplots(2, len(panels), figsize=(6.5 * len(panels), 6.5), squeeze=False)
    for j, (g, k) in enumerate(panels):
        tab = _group_table(meta, g, k)
        levels = sorted({v for m in tab for v in tab[m]}, reverse=(g == "mode"))
        x = np.arange(len(levels))
        ms = [m for m in CONTROLLERS if m in tab]
        w = 0.8 / max(len(ms), 1)
        for row, (metric, lab) in enumerate((("max_error_um", "MAX"), ("rms_error_um", "RMS"))):
            ax = axes[row, j]
            for i, m in enumerate(ms):
                vals = [tab[m][v][metric] if v in tab[m] and _ok(tab[m][v]) else np.nan for v in levels]
                ax.bar(
                    x + (i - (len(ms) - 1) / 2) * w,
                    vals,
                    w,
                    color=COLORS[m],
                    label=f"{LABEL[m]}{' +ff' if PAPER_FEEDFORWARD[m] else ''}",
                )
            ax.set_xticks(x)
            ax.set_xticklabels(
                [
                    f"{100 * v:g} %"
                    if g == "eps"
                    else (f"-{100 * (1 - v / f1n):.0f} %" if v != f1n else "0 %") + f"\n{v:g} Hz"
                    for v in levels
                ]
            )
            ax.set_ylabel(f"{lab} error (um)")
            ax.set_yscale("log")
            ax.grid(True, axis="y", alpha=0.3, which="both")
            ax.set_xlabel("a_k x (1 + eps)" if g == "eps" else "first-mode frequency change")
            if row == 0:
                ax.set_title(
                    "Fig. 8: errors vs a_k x (1 + eps), 50 Hz triangle (log scale)"
                    if g == "eps"
                    else "errors vs first-mode frequency (added mass), 50 Hz",
                    fontsize=9,
                )
    handles, labels = axes[0, 0].get_legend_handles_labels()
    fig.legend(
        handles,
        labels,
        loc="lower center",
        ncol=len(labels),
        fontsize=8,
        title="paper configuration, controllers unchanged",
        title_fontsize=8,
    )
    fig.tight_layout(rect=(0, 0.08, 1, 1))
    _save(fig, folder, "fig8_robustness.png")


def fig9(folder, meta):
    tab = _group_table(meta, "eps", "eps")
    if not tab:
        return
    ms = [m for m in CONTROLLERS if m in tab]
    fig, axes = plt.subplots(len(ms), 1, figsize=(7, 2.2 * len(ms) + 0.6), sharex=True, squeeze=False)
    for ax, m in zip(axes[:, 0], ms, strict=True):
        for v in sorted(tab[m]):
            c = tab[m][v]
            if not _ok(c):
                continue
            r = _csv(folder, c)
            if r is None:
                continue
            T = 1.0 / _freq(c)
            sel = r["time"] >= r["time"][-1] - T
            t = (r["time"][sel] - r["time"][sel][0]) * 1e3
            ax.plot(t, r["ctrl.u"][sel], lw=0.9, label=f"eps = {100 * v:g} %")
        ax.set_ylabel(f"{LABEL[m]}{' +ff' if PAPER_FEEDFORWARD[m] else ''}\nu (V)")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7, ncol=4, loc="upper right")
    axes[-1, 0].set_xlabel("time in the last period (ms)")
    axes[0, 0].set_title("Fig. 9: steady-state control actions, 50 Hz triangle, a_k x (1 + eps)")
    fig.tight_layout()
    _save(fig, folder, "fig9_control.png")


def make_plots(folder, meta) -> list[Path]:
    """Draw every figure the scenario's cases allow; returns the PNG paths."""
    folder = Path(folder)
    fig1b(folder, meta)
    has_tracking = bool(_tracking_cases(meta))
    if has_tracking:
        fig2b(folder, meta)
        fig5(folder, meta)
        fig5(folder, meta, all_ff=True)
        fig6_7(folder, meta)
    fig8(folder, meta)
    fig9(folder, meta)
    from .fair_plots import make_fair_plots

    make_fair_plots(folder, meta)  # fair.toml's own figures (nothing for other scenarios)
    return sorted(folder.glob("*.png"))
