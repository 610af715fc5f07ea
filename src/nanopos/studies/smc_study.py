"""Study of the sliding-mode controllers (GFNTSMC tuned / paper, LHOSMC): the figures of
docs/gfntsmc.md, printed from the code (no FMI).

Same private core loop and plants as :mod:`nanopos.studies.baseline_study` (so the numbers
compare with the PID / PPF-I table): +/-10 um triangles, h = 50 us, error ``y - y_ref`` [um]
over 0.08 s after 0.1 s of settling; ``exact`` = the reference plant, ``bench`` = Bouc-Wen
parameters all +10 % (``bench-``: all -10 %), first mode -3 % / +50 % damping, 1 nm sensor noise.

    python -m nanopos.studies.smc_study            # everything (a few minutes on 2 cores)
    python -m nanopos.studies.smc_study --quick    # 50 Hz only
"""

from __future__ import annotations

import argparse
import math
import time

import numpy as np

from ..control.gfntsmc import PAPER, Gfntsmc
from ..control.lhosmc import Lhosmc
from ..physics.linear import linear_axis
from ..physics.plant import PiezoAxisPlant
from . import analysis
from .baseline_study import bench_plant_params, exact_plant_params, run_triangle

H = 5e-5


def _linear_with_ff(**kw):
    lin = Gfntsmc(**kw)._linear_copy()
    lin.feedforward = True
    return lin


def CONTROLLERS():
    """(label, factory) of the sliding-mode runs in the report."""
    return [
        ("GFNTSMC tuned", lambda: Gfntsmc()),
        ("GFNTSMC tuned lin", _linear_with_ff),
        ("LHOSMC", lambda: Lhosmc()),
        ("GFNTSMC paper", lambda: Gfntsmc(preset=1)),
        ("GFNTSMC paper e[V]", lambda: Gfntsmc(**{**PAPER, "e_scale": 5.0})),
        ("GFNTSMC paper lin", lambda: _linear_with_ff(preset=1)),
    ]


def safe_run(ctrl, pp, f):
    try:
        return run_triangle(ctrl, pp, f)
    except ArithmeticError as exc:
        return {"max": math.inf, "rms": math.inf, "u_peak": math.inf, "error": str(exc)}


def paper_divergence(f: float = 50.0):
    """Step, time and error at which the paper preset's divergence guard trips."""
    from ..physics.reference import ScanReference

    ref = ScanReference(waveform=0, frequency=f, amplitude=10.0)
    c, pl = Gfntsmc(preset=1), PiezoAxisPlant()
    for k in range(int(0.2 / H)):
        yr, dyr = ref.value(k * H)
        try:
            u = c.step(yr, dyr, pl.y_s, H)
        except ArithmeticError as exc:
            return k, k * H, pl.y - yr, str(exc), c.s[:]
        pl.step(u, 0.0, H)
    return None


def cost_per_step(make, n: int = 4000) -> float:
    """CPU time [us] of one ``step`` on a noisy small-signal input (no divergence): the best of
    3 means over n steps (process time: the machine is shared)."""
    c = make()
    rng = np.random.default_rng(0)
    ys = rng.normal(0.0, 2e-4, n).tolist()
    best = math.inf
    for _ in range(3):
        t0 = time.process_time()
        for k in range(n):
            c.step(0.0, 0.0, ys[k], H)
        best = min(best, (time.process_time() - t0) / n * 1e6)
    return best


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="50 Hz only")
    args = ap.parse_args(argv)
    freqs = (50.0,) if args.quick else (25.0, 50.0, 100.0, 200.0)

    print("Linear versions (alpha = 0, phi2 = phi3 = 0, sat linearised), reference 0, no feedforward:")
    print(analysis.HEADER)
    for label, ctrl in (
        ("GFNTSMC tuned", Gfntsmc()),
        ("LHOSMC", Lhosmc()),
        ("GFNTSMC paper", Gfntsmc(preset=1)),
    ):
        for _, r in analysis.controller_table(ctrl, label):
            print(analysis.format_row(label, r))
    pp = Gfntsmc(preset=1)
    print(
        f"\npaper preset: n = {pp.n}; linear error polynomial (1 + beta s)^9 (s + phi1) has constant "
        f"term phi1/beta^9 = {pp.phi[0] / pp.beta**9:.3g} 1/s^10 against the plant's a_0 = "
        f"{linear_axis().a[0]:.3g}; observer poles max|z| = {max(abs(pp.obs.poles())):.6f}"
    )
    div = paper_divergence()
    if div:
        k, t, e, msg, s = div
        print(
            f"paper preset, 50 Hz triangle, e in um: guard trips at step {k} (t = {t * 1e3:.2f} ms), "
            f"e = {e:.3f} um: {msg}"
        )
        print("  sliding variables one step before: " + " ".join(f"{v:.3g}" for v in s))

    print("\nTriangles +/-10 um, h = 50 us, error y - y_ref [um] over 0.08 s after 0.1 s: MAX / RMS")
    plants = [
        ("exact", exact_plant_params()),
        ("bench", bench_plant_params()),
        ("bench-", bench_plant_params(bw_scale=0.9)),
    ]
    print(f"{'controller':<19} {'plant':<6} " + " ".join(f"{int(f):>4} Hz MAX/RMS " for f in freqs))
    for label, make in CONTROLLERS():
        for pname, ppar in plants:
            cells = []
            for f in freqs:
                r = safe_run(make(), ppar, f)
                cells.append("diverged" if "error" in r else f"{r['max']:7.3f}/{r['rms']:6.3f}")
            print(f"{label:<19} {pname:<6} " + " ".join(f"{c:>16}" for c in cells))

    print("\nRobustness: every a_k times (1 + eps), 50 Hz, exact Bouc-Wen: MAX/RMS [um]")
    print(f"{'controller':<19} " + " ".join(f"{'eps ' + format(e, '.2f'):>16}" for e in (0, 0.05, 0.1, 0.2)))
    for label, make in CONTROLLERS()[:3]:
        cells = []
        for eps in (0.0, 0.05, 0.10, 0.20):
            r = safe_run(make(), exact_plant_params(eps), 50.0)
            cells.append("diverged" if "error" in r else f"{r['max']:7.3f}/{r['rms']:6.3f}")
        print(f"{label:<19} " + " ".join(f"{c:>16}" for c in cells))

    print("\nChatter: share of the energy of u above 5 kHz, 50 Hz triangle, whole periods, DC removed")
    for label, make in CONTROLLERS()[:3]:
        cells = []
        for pname, ppar in plants[:2]:
            r = run_triangle(make(), ppar, 50.0, record=True)
            u = r["u"][int(round(0.1 / H)) :]
            E = np.abs(np.fft.rfft(u - u.mean())) ** 2
            fr = np.fft.rfftfreq(len(u), H)
            cells.append(f"{pname} {100 * E[fr > 5000].sum() / E[fr > 0].sum():.2f} %")
        print(f"{label:<19} " + "  ".join(cells))

    print("\nCost per step (pure Python, CPU time, best of 3 x 4000 steps):")
    for label, make in (
        ("GFNTSMC tuned (n=2)", Gfntsmc),
        ("LHOSMC (n=2)", Lhosmc),
        ("GFNTSMC paper (n=10)", lambda: Gfntsmc(preset=1)),
        ("GFNTSMC n=10 linear", lambda: Gfntsmc(preset=1)._linear_copy()),
        ("GFNTSMC tuned, no ff", lambda: Gfntsmc(feedforward=False)),
    ):
        print(f"  {label:<22} {cost_per_step(make):6.1f} us")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
