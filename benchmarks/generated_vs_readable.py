#!/usr/bin/env python3
"""What the runtime-generated kernels of the sliding-mode cores buy, measured side by side.

    python benchmarks/generated_vs_readable.py [--repeats 7] [--steps 2000]

GFNTSMC and LHOSMC step through straight-line source generated at run time for their step
size (``control/_smc.py`` ``step_kernel``, the ``_law_kernel`` of each law); the readable
reference of the same arithmetic is ``SmcBase.step`` with the class's ``_law_ref``
(``tests/control/test_control_fast_paths.py`` holds the two equal bit for bit).  This script
times both on the same closed-loop inputs (exact plant, 50 Hz +/-10 um triangle, h = 50 us),
interleaved in one process (every repeat times both), and prints us per step (median and
minimum over the repeats) and the ratio readable / generated.  It also checks that both give
the same commands on these inputs.

The machine may be shared and noisy: read the ratio of the minima.
"""

from __future__ import annotations

import argparse
import statistics
import time

from nanopos.control._smc import SmcBase
from nanopos.cosim.registry import make_core
from nanopos.physics.plant import PiezoAxisPlant, PlantParams
from nanopos.physics.reference import ScanReference

H = 5e-5
CASES = {"GFNTSMC": "GfntsmcController", "LHOSMC": "LhosmcController"}


def inputs(model: str, n: int) -> list:
    """The (y_ref, dy_ref, y_s) a controller sees over ``n`` steps of its closed loop."""
    ctrl, ref, plant = make_core(model), ScanReference(frequency=50.0), PiezoAxisPlant(PlantParams())
    out = []
    for k in range(n):
        x = (ref.y_ref, ref.dy_ref, plant.y_s)
        out.append(x)
        u = ctrl.step(*x, H)
        ref.step(k * H, H)
        plant.step(u, 0.0, H)
    return out


def readable(model: str):
    """A core whose step is the readable reference: SmcBase.step with the class's _law_ref."""
    c = make_core(model)
    c._law = c._law_ref
    return c, (lambda *a: SmcBase.step(c, *a))


def run(step, xs) -> list:
    return [step(*x, H) for x in xs]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--steps", type=int, default=2000)
    a = ap.parse_args(argv)
    print(f"{'controller':10} {'generated us/step':>20} {'readable us/step':>20} {'ratio (min)':>12}")
    for name, model in CASES.items():
        xs = inputs(model, a.steps)
        tg, tr = [], []
        for _ in range(a.repeats):
            g = make_core(model)
            t0 = time.perf_counter()
            ug = run(g.step, xs)
            tg.append((time.perf_counter() - t0) / a.steps * 1e6)
            _, rstep = readable(model)
            t0 = time.perf_counter()
            ur = run(rstep, xs)
            tr.append((time.perf_counter() - t0) / a.steps * 1e6)
            if ug != ur:
                raise SystemExit(f"{name}: the readable and the generated paths differ")
        print(
            f"{name:10} {statistics.median(tg):11.2f} (min {min(tg):5.2f}) "
            f"{statistics.median(tr):11.2f} (min {min(tr):5.2f}) {min(tr) / min(tg):12.2f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
