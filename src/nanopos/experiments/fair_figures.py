"""The figures docs/fair.md quotes about the committed tuned designs (core loop, no FMI).

    python -m nanopos.experiments.fair_figures [--tuned scenarios/tuned scenarios/tuned_corners]

* the closed-loop bandwidths of every design: the -3 dB of T (where |T| falls below 1/sqrt 2)
  and of S (where |S| rises above it), which differ by a factor of 3-4 for these loops;
* the bench plant (``physics.bench.BENCH``), 25-200 Hz, feedforward on: each tuned design
  against the feedforward alone (PID with zero gains), RMS and the change in per cent: where
  the feedback adds to the feedforward and where it does not;
* the settling of ``scenarios/settling.toml`` / ``scenarios/settling_corners.toml`` (10 um initial error, +1 um output disturbance
  step at 50 ms, -10 um reference step at 100 ms) on the core loop, over the 1 / 2 / 5 %
  bands (C5 is stated over all three): GFNTSMC, its linear law (alpha, phi2, phi3 = 1e-9)
  and LHOSMC, exact and bench plant.
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np

from ..cosim.loop import simulate_cores
from ..physics.bench import BENCH
from ..studies.fair_study import loop_figures, run_triangle
from .fair_report import (
    FREQS,
    LINEAR_LAW_NAME,
    NAMES,
    SETTLE_BANDS,
    SETTLE_EVENTS,
    c5_verdict,
    fmt_ms,
    settling_time,
)
from .tune import MODELS, read_params

SETTLE_COMPONENTS = {
    "ref": (
        "ScanReference",
        {"waveform": 2, "steps": 2, "frequency": 5.0, "amplitude": 5.0, "offset": 5.0, "phase": math.pi},
    ),
    "dist": (
        "ScanReference",
        {
            "waveform": 2,
            "steps": 2,
            "frequency": 2.5,
            "amplitude": 0.5,
            "offset": 0.5,
            "phase": 0.75 * math.pi,
        },
    ),
}
SETTLE_CONNECTIONS = [
    ("ref.y_ref", "ctrl.y_ref"),
    ("ref.dy_ref", "ctrl.dy_ref"),
    ("plant.y_s", "ctrl.y_s"),
    ("ctrl.u", "plant.u"),
    ("dist.y_ref", "plant.disturbance"),
]
LINEAR_LAW = {"alpha": 1e-9, "phi2": 1e-9, "phi3": 1e-9}


def settling(model: str, params: dict, plant: dict, h: float = 5e-5) -> list[list[float]]:
    """Settling times [s] per event of :data:`SETTLE_EVENTS` and band of :data:`SETTLE_BANDS`."""
    comps = {
        **SETTLE_COMPONENTS,
        "ctrl": (model, {**params, "feedforward": True}),
        "plant": ("PiezoAxis", plant),
    }
    res = simulate_cores(
        comps,
        SETTLE_CONNECTIONS,
        0.0,
        0.3,
        h,
        ["ref.y_ref", "plant.y"],
        order=["ref", "dist", "ctrl", "plant"],
    )
    t = np.arange(len(res["plant.y"])) * h
    e = res["plant.y"] - res["ref.y_ref"]
    return [
        [settling_time(t, e, t0, t1, b * step) for b in SETTLE_BANDS] for t0, _, step, t1 in SETTLE_EVENTS
    ]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m nanopos.experiments.fair_figures", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("--tuned", nargs="+", default=["scenarios/tuned", "scenarios/tuned_corners"])
    a = ap.parse_args(argv)
    for d in a.tuned:
        d = Path(d)
        ct = 5e-4 if "corner" in d.name else 0.0
        ref = {"corner_time": ct} if ct else None
        print(f"## {d} (corner_time {ct:g} s)")
        print("| controller | -3 dB of T [Hz] | -3 dB of S [Hz] | max abs S | GM up | PM [deg] |")
        print("|---|---|---|---|---|---|")
        designs = {}
        for m in MODELS:
            f = d / f"{m}.toml"
            if not f.is_file():
                continue
            p = read_params(f)
            designs[m] = p
            r = loop_figures(m, p)
            print(
                f"| {NAMES[m]} | {r['bw_T']:.0f} | {r['bw_S']:.0f} | {r['S_max']:.2f} | {r['gm_up']:.2f} | {r['pm']:.1f} |"
            )
        ff = {"KP": 0.0, "KI": 0.0, "KD": 0.0, "tau_d": 1e-6, "feedforward": True}
        base = {f: run_triangle("PidController", ff, dict(BENCH), f, ref_params=ref) for f in FREQS}
        print("\nbench, feedforward on, RMS [um] (change against the feedforward alone):")
        print("| controller | " + " | ".join(f"{f:g} Hz" for f in FREQS) + " |")
        print("|---|" + "---|" * len(FREQS))
        print(
            "| feedforward alone | "
            + " | ".join(f"{base[f].get('rms', float('nan')):.3f}" for f in FREQS)
            + " |"
        )
        for m, p in designs.items():
            cells = []
            for f in FREQS:
                r = run_triangle(m, {**p, "feedforward": True}, dict(BENCH), f, ref_params=ref)
                if r.get("status") != "ok" or base[f].get("status") != "ok":
                    cells.append(r.get("status", "failed"))
                    continue
                cells.append(f"{r['rms']:.3f} ({100 * (r['rms'] / base[f]['rms'] - 1):+.0f} %)")
            print(f"| {NAMES[m]} | " + " | ".join(cells) + " |")
        if "GfntsmcController" in designs and "LhosmcController" in designs:
            g = designs["GfntsmcController"]
            rows = {
                "GFNTSMC": ("GfntsmcController", g),
                LINEAR_LAW_NAME: ("GfntsmcController", {**g, **LINEAR_LAW}),
                "LHOSMC": ("LhosmcController", designs["LhosmcController"]),
            }
            bands = " / ".join(f"{100 * b:g} %" for b in SETTLE_BANDS)
            print(f"\nsettling times [ms] over the {bands} bands (core loop):")
            print("| plant | controller | " + " | ".join(w for _, w, _, _ in SETTLE_EVENTS) + " |")
            print("|---|---|" + "---|" * len(SETTLE_EVENTS))
            c5 = []
            for pl_name, pl in (("exact", {}), ("bench", dict(BENCH))):
                ts = {}
                for name, (m, p) in rows.items():
                    ts[name] = settling(m, p, pl)
                    print(
                        f"| {pl_name} | {name} | "
                        + " | ".join(" / ".join(fmt_ms(v) for v in ev) for ev in ts[name])
                        + " |"
                    )
                ok, _, txt = c5_verdict(ts["GFNTSMC"], ts[LINEAR_LAW_NAME])
                c5.append(f"C5 {pl_name}: {'holds' if ok else 'fails'} ({txt})")
            print("\n" + "\n".join(c5))
        print()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
