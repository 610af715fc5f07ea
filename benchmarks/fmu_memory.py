#!/usr/bin/env python3
"""Memory per fmi2Instantiate / fmi2FreeInstance cycle of every project FMU.

    python benchmarks/fmu_memory.py                  # 10,000 cycles per FMU
    python benchmarks/fmu_memory.py --cycles 2000 --only PiezoAxis

Each FMU runs in a process of its own (a crash is reported, not fatal to the others).
One cycle = fmi2Instantiate, then every tenth cycle a full life (fmi2SetupExperiment,
initialisation, 3 steps, an FMU state taken and freed, fmi2Terminate), then
fmi2FreeInstance.  The host reuses one fmpy ``FMU2Slave`` object, so that what grows is
the FMU's, not fmpy's.  Printed per FMU:

* ``RSS``: growth of the resident set over the cycles (after 50 warm-up cycles and a
  ``gc.collect()``), per cycle; everything the process keeps, C++ heap included, to the
  resolution of the pages the allocator returns;
* ``traced``: growth of the Python heap (``tracemalloc``) over ``--traced`` cycles, per
  cycle, in bytes and blocks: what pythonfmu 0.7.0's binary and the slave keep.

What remains (about 0.85 kB per cycle in the Python heap) is pythonfmu's own: the binary
takes the ``repr`` of every class of the slave's MRO at each fmi2Instantiate and never
releases it, nor the resource folder's string (docs/drop-in.md).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

CHILD = r"""
import gc, json, sys, tracemalloc
from fmpy.fmi2 import FMU2Slave
from nanopos.cosim.fmi_host import extracted

path, n, n_traced = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
md, unzip = extracted(path)
f = FMU2Slave(guid=md.guid, unzipDirectory=unzip, instanceName="mem",
              modelIdentifier=md.coSimulation.modelIdentifier)

def rss_kb():
    with open("/proc/self/statm") as fh:
        return int(fh.read().split()[1]) * 4096 / 1024

def cycle(i):
    f.instantiate()
    if i % 10 == 0:
        f.setupExperiment(startTime=0.0)
        f.enterInitializationMode()
        f.exitInitializationMode()
        for k in range(3):
            f.doStep(k * 5e-5, 5e-5)
        st = f.getFMUstate()
        f.freeFMUstate(st)
        f.terminate()
    f.fmi2FreeInstance(f.component)

for i in range(50):
    cycle(i)
gc.collect()
r0 = rss_kb()
for i in range(n):
    cycle(i)
gc.collect()
r1 = rss_kb()
tracemalloc.start()
gc.collect()
s0 = tracemalloc.take_snapshot()
for i in range(n_traced):
    cycle(i)
gc.collect()
s1 = tracemalloc.take_snapshot()
d = s1.compare_to(s0, "filename")
size = sum(x.size_diff for x in d)
blocks = sum(x.count_diff for x in d)
print(json.dumps({"rss_kb": r1 - r0, "n": n, "traced_bytes": size, "traced_blocks": blocks,
                  "n_traced": n_traced}), flush=True)
import os
os._exit(0)
"""


def measure(fmu: Path, n: int, n_traced: int, timeout: float = 3600.0) -> dict:
    env_path = str(ROOT / "src")
    p = subprocess.run(
        [sys.executable, "-c", CHILD, str(fmu), str(n), str(n_traced)],
        capture_output=True,
        text=True,
        timeout=timeout,
        env={**__import__("os").environ, "PYTHONPATH": env_path},
    )
    lines = [x for x in p.stdout.splitlines() if x.startswith("{")]
    if p.returncode != 0 or not lines:
        return {"error": f"exit {p.returncode}: {p.stderr[-500:]}"}
    return json.loads(lines[-1])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--cycles", type=int, default=10_000, help="cycles for the RSS figure")
    ap.add_argument("--traced", type=int, default=2000, help="cycles under tracemalloc")
    ap.add_argument("--only", nargs="*", help="model names")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    import build_fmus

    fmus = build_fmus.ensure_built()
    print(
        f"{'FMU':<20} {'cycles':>7} {'RSS growth':>12} {'per cycle':>10}   {'traced':>7} "
        f"{'per cycle':>10} {'blocks/cycle':>12}"
    )
    worst = 0.0
    for name, path in sorted(fmus.items()):
        if args.only and name not in args.only:
            continue
        r = measure(path, args.cycles, args.traced)
        if "error" in r:
            print(f"{name:<20} FAILED {r['error']}")
            worst = float("inf")
            continue
        per = r["rss_kb"] * 1024 / r["n"]
        tper = r["traced_bytes"] / r["n_traced"]
        worst = max(worst, per, tper)
        print(
            f"{name:<20} {r['n']:>7} {r['rss_kb'] / 1024:>9.2f} MB {per:>8.0f} B   {r['n_traced']:>7} "
            f"{tper:>8.0f} B {r['traced_blocks'] / r['n_traced']:>12.2f}",
            flush=True,
        )
    print(f"worst: {worst:.0f} B per cycle ({'under' if worst < 1024 else 'OVER'} 1 kB)")
    return 0 if worst < 1024 else 1


if __name__ == "__main__":
    sys.exit(main())
