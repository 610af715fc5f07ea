#!/usr/bin/env python3
"""Per-step cost of the controllers at a constant step and under step-size jitter.

    python benchmarks/jitter_speed.py [--repeats 5] [--steps 2000] [--before 33d5804] [--no-fmu]

Jitter: the step sizes fmpy's ``simulate_fmu`` passes, ``h_k = (k+1)*h - k*h`` for
h = 50 us (1998 of 2000 differ from 5e-5 by ulps, 13 distinct values).  Printed, per
controller, us per step (median over the repeats, minimum in brackets):

* the cores of this tree at constant h and jittered h, and their ratio (asked: ~1x);
* the cores of commit ``--before`` (default: the last commit before the step-size
  tolerance; extracted with ``git archive`` as the package ``nanopos_before``) under the
  same jitter: what the issue measured (30-45x);
* with the FMUs built (``python build_fmus.py``): ``fmi2SetReal`` + ``fmi2DoStep`` of each
  controller FMU through ``nanopos.cosim.fmi_host.FmuInstance``, constant vs jittered h.

Then the sensitivity ``K`` of the closed loop (exact plant, 50 Hz triangle, 0.1 s) to a
relative change ``delta`` of the controller's step (controller discretised for
``h*(1 + delta)``, plant and reference at h): ``max|dy|/delta`` [um] and
``max|du|/delta`` [V] for delta = 1e-8: the factor between the step tolerance and what it
could change against a controller rebuilt for the host's exact h
(``nanopos.control.stepsize``).

Inputs: each controller's own closed-loop samples (exact plant, 50 Hz +/-10 um triangle).
The machine is shared: read the ratios and the minima.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT / "benchmarks"))

from nanopos.cosim.registry import make_core  # noqa: E402

H = 5e-5
CONTROLLERS = ("GfntsmcController", "LhosmcController", "PpfiController", "PidController")
LABEL = {
    "GfntsmcController": "GFNTSMC",
    "LhosmcController": "LHOSMC",
    "PpfiController": "PPF-I",
    "PidController": "PID",
}
REF = {"waveform": 0, "frequency": 50.0, "amplitude": 10.0}


def jittered(n):
    return [(k + 1) * H - k * H for k in range(n)]


def loop_inputs(model, n, h_ctrl=H):
    """(y_ref, dy_ref, y_s) the controller sees in its closed loop, and y, u (controller
    stepped with h_ctrl, plant and reference with H)."""
    ctrl, plant, ref = make_core(model), make_core("PiezoAxis"), make_core("ScanReference", **REF)
    ref.reset(0.0)
    rows, ys, us = [], [], []
    for k in range(n):
        r = (ref.y_ref, ref.dy_ref, plant.y_s)
        rows.append(r)
        u = ctrl.step(*r, h_ctrl)
        plant.step(u, 0.0, H)
        ref.step(k * H, H)
        ys.append(plant.y)
        us.append(u)
    return rows, ys, us


def time_core(factory, rows, steps):
    core = factory()
    step = core.step
    t0 = time.perf_counter()
    for r, h in zip(rows, steps, strict=True):
        step(r[0], r[1], r[2], h)
    return (time.perf_counter() - t0) / len(rows) * 1e6


def time_fmu(path, rows, steps):
    from nanopos.cosim.fmi_host import FmuInstance

    with FmuInstance(path, "ctrl") as f:
        vrs = [f.vr(n) for n in ("y_ref", "dy_ref", "y_s")]
        set_real, do_step = f.fmu.setReal, f.fmu.doStep
        t, t0 = 0.0, time.perf_counter()
        for r, h in zip(rows, steps, strict=True):
            set_real(vrs, list(r))
            do_step(t, h)
            t += h
        return (time.perf_counter() - t0) / len(rows) * 1e6


def fmt(vals):
    return f"{statistics.median(vals):7.1f} ({min(vals):6.1f})"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--before", default="33d5804", help="commit whose cores rebuild on every new h")
    ap.add_argument("--no-fmu", action="store_true")
    a = ap.parse_args(argv)
    n = a.steps
    steps_c, steps_j = [H] * n, jittered(n)
    print(
        f"{n} steps; jittered: {sum(h != H for h in steps_j)} differ from 5e-5, "
        f"{len(set(steps_j))} distinct values; {a.repeats} repeats; us per step, median (min)"
    )

    before = None
    with tempfile.TemporaryDirectory() as tmp:
        try:
            from controller_speed import load_before

            before = load_before(a.before, Path(tmp))
        except Exception as exc:  # noqa: BLE001 - a benchmark without git history still runs
            print(f"(no 'before' column: {type(exc).__name__}: {exc})")
        fmus = ROOT / "build" / "fmus"
        use_fmu = not a.no_fmu and all((fmus / f"{c}.fmu").exists() for c in CONTROLLERS)
        head = (
            f"{'controller':10s} | {'core, const h':>16s} | {'core, jittered':>16s} | ratio | "
            f"{'before, jittered':>16s} | ratio"
        )
        if use_fmu:
            head += f" | {'FMU, const h':>16s} | {'FMU, jittered':>16s} | ratio"
        print(head)
        for model in CONTROLLERS:
            rows = loop_inputs(model, n)[0]
            res = {k: [] for k in ("c", "j", "bc", "bj", "fc", "fj")}
            for _ in range(a.repeats):
                res["c"].append(time_core(lambda m=model: make_core(m), rows, steps_c))
                res["j"].append(time_core(lambda m=model: make_core(m), rows, steps_j))
                if before is not None:
                    res["bc"].append(time_core(lambda m=model: before(m), rows, steps_c))
                    res["bj"].append(time_core(lambda m=model: before(m), rows, steps_j))
                if use_fmu:
                    res["fc"].append(time_fmu(fmus / f"{model}.fmu", rows, steps_c))
                    res["fj"].append(time_fmu(fmus / f"{model}.fmu", rows, steps_j))
            med = {k: statistics.median(v) for k, v in res.items() if v}
            line = f"{LABEL[model]:10s} | {fmt(res['c'])} | {fmt(res['j'])} | {med['j'] / med['c']:4.2f}x | "
            line += (
                f"{fmt(res['bj'])} | {med['bj'] / med['bc']:4.1f}x"
                if before is not None
                else f"{'-':>16s} |    -"
            )
            if use_fmu:
                line += f" | {fmt(res['fc'])} | {fmt(res['fj'])} | {med['fj'] / med['fc']:4.2f}x"
            print(line, flush=True)

    delta = 1e-8
    print(f"\nsensitivity to the controller's step (delta = {delta:g}, 0.1 s closed loop, exact plant):")
    for model in CONTROLLERS:
        _, y0, u0 = loop_inputs(model, 2000)
        _, y1, u1 = loop_inputs(model, 2000, H * (1 + delta))
        ky = max(abs(p - q) for p, q in zip(y0, y1, strict=True)) / delta
        ku = max(abs(p - q) for p, q in zip(u0, u1, strict=True)) / delta
        print(f"  {LABEL[model]:8s} K_y = {ky:5.2f} um, K_u = {ku:5.2f} V")
    return 0


if __name__ == "__main__":
    sys.exit(main())
