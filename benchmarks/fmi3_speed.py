#!/usr/bin/env python3
"""Cost per step of the closed loop on the FMI 3.0 twins against the FMI 2.0 twins, side by side.

    python benchmarks/fmi3_speed.py [--steps 20000] [--repeats 5]

ScanReference -> controller -> PiezoAxis (Gauss-Seidel, 50 us) through our master, on
build/fmus/native (FMI 2.0) and build/fmus/fmi3 (FMI 3.0), with the C step loop
(fastloop.c) and with the Python one; the runs alternate (FMI 2.0, FMI 3.0, ...) so that
the load of a shared machine hits both alike.  Each is run for N and 2N steps: printed are
the median over the repeats of the cost per step (the difference over N), the FMI 3.0 /
FMI 2.0 ratio, the setup (instantiation and initialisation, through fmpy's FMU2Slave /
FMU3Slave), and that the results are bit-identical.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(ROOT))

from nanopos.cosim.master import cosimulate  # noqa: E402

H = 5e-5


def loop(kind: str, ctrl: str, steps: int, fast: bool):
    d = ROOT / "build" / "fmus" / kind
    comps = {
        "ref": (d / "ScanReference.fmu", {}),
        "ctrl": (d / f"{ctrl}.fmu", {}),
        "plant": (d / "PiezoAxis.fmu", {}),
    }
    conns = [
        ("ref.y_ref", "ctrl.y_ref"),
        ("ref.dy_ref", "ctrl.dy_ref"),
        ("plant.y_s", "ctrl.y_s"),
        ("ctrl.u", "plant.u"),
    ]
    t = time.perf_counter()
    r = cosimulate(
        comps, conns, 0.0, steps * H, H, ["plant.y", "ctrl.u"], order=["ref", "ctrl", "plant"], fast_loop=fast
    )
    return r, time.perf_counter() - t


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--controller", default="GfntsmcController")
    args = ap.parse_args(argv)
    import build_fmus

    build_fmus.ensure_built()
    print(
        f"{args.controller} loop, {args.steps} and {2 * args.steps} steps of 50 us, "
        f"median of {args.repeats} alternating runs"
    )
    print(
        "per step = (wall(2N) - wall(N)) / N; setup = wall(N) - N * per step (instantiation, initialisation)"
    )
    print(
        f"{'step loop':>10} {'FMI 2.0 us/step':>16} {'FMI 3.0 us/step':>16} {'ratio':>7} "
        f"{'FMI 2.0 setup ms':>17} {'FMI 3.0 setup ms':>17}  bit-identical"
    )
    n = args.steps
    for fast, name in ((True, "C"), (False, "Python")):
        per = {"native": [], "fmi3": []}
        setup = {"native": [], "fmi3": []}
        same = True
        for _ in range(args.repeats):
            for kind in ("native", "fmi3"):
                r1, t1 = loop(kind, args.controller, n, fast)
                r2, t2 = loop(kind, args.controller, 2 * n, fast)
                per[kind].append((t2 - t1) / n)
                setup[kind].append(t1 - n * (t2 - t1) / n)
                if kind == "native":
                    ref = r2
                else:
                    same &= all(np.array_equal(ref[c], r2[c]) for c in ref.dtype.names)
        a, b = (1e6 * statistics.median(per[k]) for k in ("native", "fmi3"))
        sa, sb = (1e3 * statistics.median(setup[k]) for k in ("native", "fmi3"))
        print(f"{name:>10} {a:16.2f} {b:16.2f} {b / a:7.2f} {sa:17.1f} {sb:17.1f}  {same}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
