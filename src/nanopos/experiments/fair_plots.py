"""Figures of the fair comparison (scenarios/fair.toml, settling.toml, freqresp.toml).

* ``paper_preset_failure.png``: the published GFNTSMC set (preset 1) beside the tuned
  design: |1 + L| over frequency, the closed-loop poles (z plane), and the sliding
  variables s_j of the published set on a 50 Hz triangle until the divergence guard stops it.
* ``fig8_percent.png``: Fig. 8 as the paper plots it -- MAX and RMS error change [%] against
  eps -- per controller on each plant of the run's robustness groups.
* ``tracking_errorbars.png``: the bench RMS error over the scan frequency per controller with
  min-max bars over the sensor noise seeds of the run's ``*_noise`` groups.
* ``freqresp.png``: |S| and |T| = |1 - S| measured through the FMUs (stepped sine on the
  output disturbance) beside the linear analysis.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .fair_freqresp import H, _ss, freqresp_points, linear_S
from .records import CaseRecord

__all__ = [
    "linear_S",
    "make_fair_plots",
    "paper_preset_failure",
    "fig8_percent",
    "freqresp_points",
    "freqresp_plot",
    "tracking_errorbars",
]


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def paper_preset_failure(folder, tuned_params: dict | None = None) -> Path:
    from ..control.gfntsmc import Gfntsmc
    from ..physics.linear import linear_axis
    from ..physics.plant import PiezoAxisPlant
    from ..physics.reference import ScanReference
    from ..studies.analysis import closed_loop_matrix, loop_response, plant_ss

    plt = _plt()
    P = plant_ss(linear_axis())
    designs = [
        ("published (preset 1)", Gfntsmc(preset=1)),
        (
            "tuned" + (" (nanopos tune)" if tuned_params else " (shipped)"),
            Gfntsmc(**{k: v for k, v in (tuned_params or {}).items() if k != "feedforward"}),
        ),
    ]
    f = np.logspace(0, math.log10(0.49 / H), 1500)
    fig, ax = plt.subplots(1, 3, figsize=(15, 4.2))
    zs = []
    for (lab, c), col in zip(designs, ("C3", "C0"), strict=True):
        K = _ss(c)
        L = loop_response(K, P, f)
        ax[0].loglog(f, np.abs(1 + L), color=col, label=lab)
        z = np.linalg.eigvals(closed_loop_matrix(K, P))
        zs.extend(z)
        ax[1].plot(
            z.real,
            z.imag,
            "x" if col == "C3" else "o",
            color=col,
            ms=6,
            mfc="none",
            label=f"{lab}: max|z| = {np.max(np.abs(z)):.6f}",
        )
    ax[0].axhline(1.0, color="k", lw=0.6)
    ax[0].set_xlabel("f [Hz]")
    ax[0].set_ylabel("|1 + L(e^{j w h})| (disturbance attenuation)")
    ax[0].set_title("loop gain: the published set barely acts")
    ax[0].legend(fontsize=8)
    th = np.linspace(0, 2 * np.pi, 400)
    ax[1].plot(np.cos(th), np.sin(th), "k", lw=0.6)
    zs = np.array(zs)
    ax[1].set_xlim(max(-1.05, zs.real.min() - 0.02), 1.02)
    ym = min(1.05, np.abs(zs.imag).max() + 0.02)
    ax[1].set_ylim(-ym, ym)
    ax[1].set_xlabel("Re z")
    ax[1].set_ylabel("Im z")
    ax[1].set_title("closed-loop poles (linear law, nominal plant)")
    ax[1].legend(fontsize=7, loc="lower left")
    # the full published law on a 50 Hz triangle, exact plant, until its divergence guard
    ctrl, plant, ref = Gfntsmc(preset=1), PiezoAxisPlant(), ScanReference(frequency=50.0)
    t, S = [], []
    reason = "ran to the end"
    for k in range(int(0.01 / H)):
        try:
            u = ctrl.step(ref.y_ref, ref.dy_ref, plant.y_s, H)
        except (ArithmeticError, ValueError) as exc:
            reason = f"divergence guard at t = {k * H * 1e3:.2f} ms ({type(exc).__name__})"
            break
        t.append(k * H)
        S.append([ctrl.s[j] for j in range(ctrl.n - 1)])
        ref.step(k * H, H)
        plant.step(u, 0.0, H)
    S = np.array(S)
    for j in range(S.shape[1]):
        ax[2].semilogy(np.array(t) * 1e3, np.abs(S[:, j]) + 1e-300, lw=0.8, label=f"|s{j + 1}|")
    ax[2].set_xlabel("t [ms]")
    ax[2].set_ylabel("|s_j| (sliding variables, law units)")
    ax[2].set_title("published set, 50 Hz triangle: " + reason, fontsize=8)
    ax[2].legend(fontsize=6, ncol=3)
    fig.tight_layout()
    p = Path(folder) / "paper_preset_failure.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def fig8_percent(folder, rows: dict) -> Path | None:
    """``rows[(controller name, plant)] = [(eps, max, rms), ...]`` -> percentage changes."""
    if not rows:
        return None
    plt = _plt()
    plants = sorted(
        {pl for _, pl in rows},
        key=lambda p: ("exact", "mismatch", "bench").index(p) if p in ("exact", "mismatch", "bench") else 9,
    )
    fig, ax = plt.subplots(2, len(plants), figsize=(5 * len(plants), 6.5), squeeze=False)
    for j, pl in enumerate(plants):
        for (name, p2), pts in sorted(rows.items()):
            if p2 != pl or not pts:
                continue
            pts = sorted(pts)
            e0 = [v for v in pts if v[0] == 0.0]
            if not e0:
                continue
            _, m0, r0 = e0[0]
            eps = [100 * v[0] for v in pts]
            ax[0, j].plot(eps, [100 * (v[1] / m0 - 1) for v in pts], "o-", label=name)
            ax[1, j].plot(eps, [100 * (v[2] / r0 - 1) for v in pts], "o-", label=name)
        for i, lab in enumerate(("MAX", "RMS")):
            ax[i, j].axhspan(-10, 10, color="0.9")
            ax[i, j].set_ylabel(f"{lab} error change [%]")
            ax[i, j].set_title(f"{pl} plant: {lab} vs eps (grey: +/-10 %)", fontsize=9)
            ax[i, j].grid(alpha=0.3)
        ax[1, j].set_xlabel("eps [%] (every a_k x (1 + eps)), 50 Hz")
        ax[0, j].legend(fontsize=7)
    fig.tight_layout()
    p = Path(folder) / "fig8_percent.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def freqresp_plot(folder, meta, points: dict, linear: dict) -> Path | None:
    if not points:
        return None
    plt = _plt()
    fig, ax = plt.subplots(1, 2, figsize=(12, 4.2))
    for i, (m, pts) in enumerate(sorted(points.items())):
        col = f"C{i}"
        f = np.array([p[0] for p in pts])
        S = np.array([p[1] for p in pts])
        fl, Sl = linear[m]
        ax[0].loglog(fl, np.abs(Sl), color=col, lw=0.8, label=f"{m.replace('Controller', '')} linear")
        ax[0].loglog(f, np.abs(S), "o", color=col, mfc="none", label="FMUs, stepped sine")
        ax[1].loglog(fl, np.abs(1 - Sl), color=col, lw=0.8)
        ax[1].loglog(f, np.abs(1 - S), "o", color=col, mfc="none")
    for a_, lab in zip(ax, ("|S| = |y / d|", "|T| = |1 - S|"), strict=True):
        a_.axhline(1 / math.sqrt(2), color="k", lw=0.5, ls="--")
        a_.set_xlabel("f [Hz]")
        a_.set_ylabel(lab)
        a_.grid(alpha=0.3, which="both")
    ax[0].legend(fontsize=7, ncol=2)
    ax[0].set_title("sensitivity: measured through the FMUs vs the linear analysis")
    ax[1].set_title("complementary sensitivity (dashed: -3 dB)")
    fig.tight_layout()
    p = Path(folder) / "freqresp.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def tracking_errorbars(folder, meta) -> Path | None:
    """``tracking_errorbars.png``: the bench RMS error over the scan frequency per controller,
    feedforward on and off, the median with min-max bars over the noise seeds of the run's
    ``*_noise`` groups (``fair_report.noise_runs``); None without such groups."""
    from .fair_report import FREQS, NAMES, ORDER, noise_runs

    noise = noise_runs(folder, meta)
    keys = [k for k in noise if k[0] == "fair"]
    if not keys:
        return None
    plt = _plt()
    seeds = sorted({s for k in keys for s in noise[k]})
    held = _held_out_rms(meta)
    panels = [(True, "noise"), (False, "noise")] + ([(True, "seeds")] if held else [])
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4.2), sharey=True)
    widest = 0.0
    for ax, (ff, what) in zip(axes, panels, strict=True):
        for i, m in enumerate(ORDER):
            pts = []
            for f in FREQS:
                if what == "noise":
                    runs = noise.get(("fair", m, "bench", ff, f), {})
                    v = [c["rms_error_um"] for c in runs.values() if c.get("status") == "ok"]
                else:
                    v = held.get((m, f), [])
                if v:
                    pts.append((f, float(np.median(v)), min(v), max(v)))
                    if what == "noise":
                        widest = max(widest, (max(v) - min(v)) / float(np.median(v)))
            if not pts:
                continue
            f, med, lo, hi = (np.array(x) for x in zip(*pts, strict=True))
            fx = f * (1.0 + 0.03 * (i - 1.5))  # side by side, not on top of each other
            ax.errorbar(
                fx, med, yerr=[med - lo, hi - med], fmt="o-", capsize=3, label=NAMES[m], color=f"C{i}"
            )
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xticks(FREQS, [f"{f:g}" for f in FREQS])
        ax.minorticks_off()
        ax.set_xlabel("triangle frequency [Hz]")
        ax.set_title(
            f"bench, feedforward {'on' if ff else 'off'}: {len(seeds)} noise seeds"
            if what == "noise"
            else "feedforward on: tuning seeds x held-out plants (tune_seeds)",
            fontsize=9,
        )
        ax.grid(True, which="both", alpha=0.3)
    axes[0].set_ylabel("RMS error [um]")
    axes[0].legend(fontsize=8)
    fig.suptitle(
        "tracking RMS, median and min-max bars; the noise seeds move it by at most "
        f"{100 * widest:.1f} % of the median",
        fontsize=10,
    )
    fig.tight_layout()
    p = Path(folder) / "tracking_errorbars.png"
    fig.savefig(p, dpi=110)
    plt.close(fig)
    return p


def _held_out_rms(meta) -> dict:
    """``{(controller, f): [RMS]}`` of the held-out runs (feedforward on, not diverged) of the
    ``[tuned] seeds_dir`` campaign over its seeds and plants; empty without one."""
    import json

    from .fair_report import ORDER, _seeds_dir

    d = _seeds_dir(meta.get("file", ""))
    out = {}
    if d is None:
        return out
    for f in sorted((d / "eval").glob("seed*_*.json")):
        m = f.stem.split("_", 1)[1]
        if m not in ORDER:
            continue
        try:
            rows = json.loads(f.read_text())["rows"]
        except (OSError, ValueError, KeyError):
            continue
        for r in rows:
            if r["tag"] == "held" and r["ff"] and not r["eps"] and not r["diverged"]:
                out.setdefault((m, float(r["frequency"])), []).append(r["rms"])
    return out


def make_fair_plots(folder, meta) -> list:
    """The figures the run's groups allow (called by ``plots.make_plots``)."""
    groups = {c.get("group") for c in meta.get("cases", [])}
    out = []
    if "freqresp" in groups:
        pts = freqresp_points(folder, meta)
        fl = np.logspace(1, math.log10(0.49 / H), 800)
        lin = {}
        for c in meta["cases"]:
            m = c["models"]["ctrl"]
            if c.get("group") == "freqresp" and m not in lin:
                lin[m] = (fl, linear_S(m, c["params"]["ctrl"], fl))
        out.append(freqresp_plot(folder, meta, pts, lin))
    if "fair" in groups:
        tuned = next(
            (
                c["params"]["ctrl"]
                for c in meta["cases"]
                if c.get("group") == "fair" and c["models"].get("ctrl") == "GfntsmcController"
            ),
            None,
        )
        out.append(paper_preset_failure(folder, tuned))
        rows = {}
        for c in meta["cases"]:
            if c.get("group") not in ("robust", "robust_ki") or c.get("status") != "ok":
                continue
            name = c["models"]["ctrl"].replace("Controller", "") + (
                " + integral" if c["group"] == "robust_ki" else ""
            )
            pl = CaseRecord.from_dict(c).plant_set
            rows.setdefault((name, pl), []).append(
                (float(c["params"]["plant"].get("eps", 0.0)), c["max_error_um"], c["rms_error_um"])
            )
        out.append(fig8_percent(folder, rows))
        out.append(tracking_errorbars(folder, meta))
    return [p for p in out if p is not None]
