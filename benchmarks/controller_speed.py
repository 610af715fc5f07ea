#!/usr/bin/env python3
"""Per-step cost of the controller cores, side by side with an earlier commit's cores.

    python benchmarks/controller_speed.py [--repeats 7] [--steps 2000] [--before d710a9d]

The controllers of commit ``--before`` (default: the last commit before the speed work) are
extracted with ``git archive`` into a temporary folder as the package ``nanopos_before`` and
timed in the same process as the working tree's, interleaved (every repeat times every
configuration once, before then after), on the inputs each controller sees in its closed loop
with the exact plant (50 Hz +/-10 um triangle, h = 50 us).  The ``paper`` preset diverges
after ~11 steps, so it is timed on blocks of 10 steps from reset (its first step after a reset
takes the jets' singular branch).  Printed: us per step, median and minimum over the repeats,
and the speed-up of the medians.  Also checks that both give the same u on these inputs.

The machine is shared and noisy: read the ratios and the minima, not the medians alone.
"""

from __future__ import annotations

import argparse
import importlib
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

from nanopos.cosim.registry import make_core  # noqa: E402

H = 5e-5
CASES = {
    "GFNTSMC tuned": ("GfntsmcController", {}),
    "GFNTSMC paper": ("GfntsmcController", {"preset": 1}),
    "LHOSMC": ("LhosmcController", {}),
    "PPF-I": ("PpfiController", {}),
    "PPF-I ff": ("PpfiController", {"feedforward": True}),
    "PID": ("PidController", {}),
    "PID ff": ("PidController", {"feedforward": True}),
}


def load_before(commit: str, dest: Path):
    """Import ``src/nanopos`` of ``commit`` as package ``nanopos_before`` (relative imports only)."""
    tar = dest / "src.tar"
    with open(tar, "wb") as f:
        subprocess.run(["git", "-C", str(ROOT), "archive", commit, "src/nanopos"], stdout=f, check=True)
    with tarfile.open(tar) as t:
        t.extractall(dest, filter="data")
    (dest / "src" / "nanopos").rename(dest / "nanopos_before")
    sys.path.insert(0, str(dest))

    # the commit's own registry (nanopos/registry.py before the layers, cosim/registry.py after)
    try:
        registry = importlib.import_module("nanopos_before.cosim.registry")
    except ImportError:
        registry = importlib.import_module("nanopos_before.registry")

    def make(model, **kw):
        mod, cls = registry.COMPONENTS[model].replace("nanopos.", "nanopos_before.", 1).split(":")
        return getattr(importlib.import_module(mod), cls).from_params(**kw)

    return make


def loop_inputs(model, params, n):
    ref = make_core("ScanReference", waveform=0, frequency=50.0, amplitude=10.0)
    c = make_core(model, **params)
    p = make_core("PiezoAxis")
    rows = []
    for k in range(n):
        r, dr = ref.value(k * H)
        rows.append((r, dr, p.y_s))
        try:
            u = c.step(r, dr, p.y_s, H)
        except ArithmeticError:  # the paper preset's divergence guard
            rows.pop()
            break
        p.step(u, 0.0, H)
    return rows


def time_core(c, rows, block):
    """Seconds per step and the outputs; a reset (not timed) every ``block`` steps."""
    tot, us = 0.0, []
    for i in range(0, len(rows), block):
        c.reset()
        chunk = rows[i : i + block]
        step = c.step  # after reset: an instance may carry its own step
        t0 = time.perf_counter()
        for r, dr, ys in chunk:
            us.append(step(r, dr, ys, H))
        tot += time.perf_counter() - t0
    return tot / len(rows), us


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--steps", type=int, default=2000)
    ap.add_argument("--before", default="d710a9d", help="commit whose controllers are 'before'")
    a = ap.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp:
        make_before = load_before(a.before, Path(tmp))
        data = {}
        for name, (model, params) in CASES.items():
            if params.get("preset") == 1:
                rows, block = loop_inputs(model, params, 10)[:10] * (a.steps // 50), 10
            else:
                rows, block = loop_inputs(model, params, a.steps), a.steps
            data[name] = (model, params, rows, block, [], [])
        same = {}
        for _ in range(a.repeats):
            for name, (model, params, rows, block, b, af) in data.items():
                tb, ub = time_core(make_before(model, **params), rows, block)
                ta, ua = time_core(make_core(model, **params), rows, block)
                b.append(tb)
                af.append(ta)
                same[name] = ub == ua
    print(
        f"us per step, median (min) of {a.repeats} interleaved repeats; before = {a.before}, "
        "after = working tree"
    )
    print(f"{'controller':16s} {'before':>17s} {'after':>17s} {'speed-up':>9s}  same u")
    for name, (_, _, _, _, b, af) in data.items():
        mb, ma = statistics.median(b) * 1e6, statistics.median(af) * 1e6
        print(
            f"{name:16s} {mb:8.2f} ({min(b) * 1e6:6.2f}) {ma:8.2f} ({min(af) * 1e6:6.2f}) "
            f"{mb / ma:8.1f}x  {'yes' if same[name] else 'NO'}"
        )
    p = make_core("PiezoAxis")
    t0 = time.perf_counter()
    for _ in range(a.steps):
        p.step(0.1, 0.0, H)
    print(f"{'plant (for scale)':16s} {(time.perf_counter() - t0) / a.steps * 1e6:8.2f}")
    return 0 if all(same.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
