#!/usr/bin/env python3
"""Instructions per closed-loop step of the native FMUs, this build against another one.

    python benchmarks/step_instructions.py --against OTHER_NATIVE_DIR

For each native controller the C host of benchmarks/step_latency.py (tests/native/
step_probe.c) runs ScanReference -> controller -> PiezoAxis under valgrind's callgrind
for 1000 and for 3000 steps; (Ir(3000) - Ir(1000)) / 2000 is the count of one step
(the three doSteps and the host's get/set calls; instantiation and initialisation
cancel).  Counts repeat from run to run, unlike the times of a shared machine.
"""

from __future__ import annotations

import argparse
import re
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
import step_latency  # noqa: E402


def instructions(exe: Path, fmus: dict, controller: str, steps: int) -> int:
    comps = {
        "ref": step_latency.fmu_library(fmus["ScanReference"]),
        "ctrl": step_latency.fmu_library(fmus[controller]),
        "plant": step_latency.fmu_library(fmus["PiezoAxis"]),
    }
    vr = {c: {v.name: v.valueReference for v in md.modelVariables} for c, (md, _) in comps.items()}
    vrs = ",".join(str(vr[c][v]) for c, v in step_latency.VRS)
    args = [str(exe), str(steps), "10", repr(5e-5)]
    for c in ("ref", "ctrl", "plant"):
        args += [comps[c][1], comps[c][0].guid]
    r = subprocess.run(
        ["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null", *args, vrs],
        capture_output=True,
        text=True,
        timeout=600,
    )
    m = re.search(r"refs:\s*([\d,]+)", r.stderr)
    if r.returncode != 0 or m is None:
        raise RuntimeError(f"callgrind of {controller} failed: {r.stderr[-500:]}")
    return int(m.group(1).replace(",", ""))


def main(argv=None) -> int:
    from nanopos.experiments.runner import fmu_paths

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--against", type=Path, required=True, help="a folder of other native FMUs")
    args = ap.parse_args(argv)
    if shutil.which("valgrind") is None:
        print("valgrind is not installed (apt-get install valgrind)", file=sys.stderr)
        return 2
    this = {m: str(p) for m, p in fmu_paths(kind="native").items()}
    other = {m: str(args.against / f"{m}.fmu") for m in this}
    missing = [p for p in other.values() if not Path(p).is_file()]
    if missing:
        print(f"--against {args.against}: missing {missing}", file=sys.stderr)
        return 2
    print(
        f"instructions per loop step (ScanReference + controller + PiezoAxis), this build vs {args.against}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        exe = step_latency.build_probe(Path(tmp))
        for c in step_latency.CONTROLLERS:
            a = (instructions(exe, this, c, 3000) - instructions(exe, this, c, 1000)) / 2000
            b = (instructions(exe, other, c, 3000) - instructions(exe, other, c, 1000)) / 2000
            print(f"{c:18s} this {a:7.0f}  other {b:7.0f}  ratio {a / b:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
