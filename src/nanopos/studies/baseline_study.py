"""Tracking study of the linear baselines (PID, PPF-I) in a private core loop.

No FMI: at each step k, ``y_ref, dy_ref`` of a +/-10 um triangle at
``t_k = k*h`` (:class:`nanopos.physics.reference.ScanReference`), ``u =
ctrl.step(y_ref, dy_ref, plant.y_s, h)``, ``plant.step(u, 0, h)``.  The error
``e = y - y_ref`` [um] (true displacement, not the noisy sensor) is measured
over whole periods after a settling time: MAX = max |e|, RMS = sqrt(mean e^2).

Plants: ``exact`` is the reference plant (the controllers' nominal model);
``bench`` differs from it as a real bench does: Bouc-Wen parameters d, a1, a2,
a3 all +10 %, first mode -3 % in frequency and +50 % in damping, 0.2 mV RMS
white sensor noise (1 nm), fixed seed.

    python -m nanopos.studies.baseline_study            # the full table (about a minute)
    python -m nanopos.studies.baseline_study --quick    # 50 Hz only
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from ..physics.hysteresis import BoucWenParams
from ..physics.plant import PiezoAxisPlant, PlantParams
from ..physics.reference import ScanReference
from .analysis import bench_modes

__all__ = ["run_triangle", "bench_plant_params", "exact_plant_params", "CONTROLLERS", "main"]

H = 5e-5
SETTLE = 0.1  # s: >= 25 time constants of the slowest tracking pole (PPF-I: 312 Hz, zeta 0.13)
MEASURE = 0.08  # s: whole periods at 25/50/100/200 Hz (2/4/8/16)


def exact_plant_params(eps: float = 0.0) -> PlantParams:
    return PlantParams(eps=eps)


def bench_plant_params(bw_scale: float = 1.10, noise_std: float = 2e-4, seed: int = 1) -> PlantParams:
    bw = BoucWenParams().with_scale(d=bw_scale, a1=bw_scale, a2=bw_scale, a3=bw_scale)
    return PlantParams(modes=bench_modes(), bouc_wen=bw, noise_std=noise_std, noise_seed=seed)


def run_triangle(
    ctrl,
    plant_params: PlantParams,
    f: float,
    amplitude: float = 10.0,
    h: float = H,
    settle: float = SETTLE,
    measure: float = MEASURE,
    record: bool = False,
) -> dict:
    """Close ``ctrl`` around a fresh plant on a triangle; errors over [settle, settle + measure]."""
    ref = ScanReference(waveform=0, frequency=f, amplitude=amplitude)
    plant = PiezoAxisPlant(plant_params)
    ctrl.reset()
    n0 = int(round(settle / h))
    n = n0 + int(round(measure / h))
    err = np.empty(n - n0)
    us = np.empty(n) if record else None
    umax = 0.0
    for k in range(n):
        y_ref, dy_ref = ref.value(k * h)
        u = ctrl.step(y_ref, dy_ref, plant.y_s, h)
        if not math.isfinite(u):
            return {
                "max": math.inf,
                "rms": math.inf,
                "u_peak": math.inf,
                "saturated": plant.saturated,
                "diverged_at": k * h,
            }
        plant.step(u, 0.0, h)
        if record:
            us[k] = u
        if k >= n0:
            umax = max(umax, abs(u))
            # the plant's y is at t_{k+1}: compare with the reference there
            err[k - n0] = plant.y - ref.value((k + 1) * h)[0]
    out = {
        "max": float(np.max(np.abs(err))),
        "rms": float(np.sqrt(np.mean(err**2))),
        "u_peak": umax,
        "saturated": plant.saturated,
    }
    if record:
        out["u"] = us
        out["e"] = err
    return out


def CONTROLLERS():
    """The baselines as run in the report: (label, factory)."""
    from ..control.pid import Pid
    from ..control.ppfi import PPF_FF_SCALE, PpfI

    return [
        ("PID", lambda: Pid()),
        ("PID+ff", lambda: Pid(feedforward=True)),
        ("PPF-I", lambda: PpfI()),
        ("PPF-I+ff", lambda: PpfI(feedforward=True)),
        ("PPF-I+ff scaled", lambda: PpfI(feedforward=True, ppf_ref=0.0, ff_scale=PPF_FF_SCALE)),
        ("PPF-I+ff full", lambda: PpfI(feedforward=True, ppf_ref=0.0, ff_scale=1.0)),
        ("PPF-I+ff bw-only", lambda: PpfI(feedforward=True, ppf_ref=0.0, ff_scale=0.0)),
    ]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="50 Hz only")
    args = ap.parse_args(argv)
    freqs = (50.0,) if args.quick else (25.0, 50.0, 100.0, 200.0)
    plants = [
        ("exact", exact_plant_params()),
        ("bench", bench_plant_params()),
        ("bench-", bench_plant_params(bw_scale=0.9)),
    ]
    print("Triangles +/-10 um, h = 50 us, error y - y_ref [um] over 0.08 s after 0.1 s: MAX / RMS")
    head = f"{'controller':<17} {'plant':<6} " + " ".join(f"{int(f):>4} Hz MAX/RMS " for f in freqs)
    print(head + "  u_peak [V]")
    for label, make in CONTROLLERS():
        for pname, pp in plants:
            cells, upk = [], 0.0
            for f in freqs:
                r = run_triangle(make(), pp, f)
                cells.append(f"{r['max']:7.3f}/{r['rms']:6.3f}")
                upk = max(upk, r["u_peak"])
            print(f"{label:<17} {pname:<6} " + " ".join(f"{c:>16}" for c in cells) + f"  {upk:6.2f}")
    print("\nRobustness: every a_k times (1 + eps), 50 Hz, exact Bouc-Wen: MAX/RMS [um]")
    print(f"{'controller':<17} " + " ".join(f"{'eps ' + format(e, '.2f'):>16}" for e in (0, 0.05, 0.1, 0.2)))
    for label, make in CONTROLLERS():
        cells = []
        for eps in (0.0, 0.05, 0.10, 0.20):
            r = run_triangle(make(), exact_plant_params(eps), 50.0)
            cells.append(f"{r['max']:7.3f}/{r['rms']:6.3f}")
        print(f"{label:<17} " + " ".join(f"{c:>16}" for c in cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
