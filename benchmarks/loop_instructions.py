#!/usr/bin/env python3
"""Instructions per step of the pythonfmu closed loops under our master (callgrind).

    python benchmarks/loop_instructions.py [--controllers GfntsmcController PidController]
    python benchmarks/loop_instructions.py --fmus OTHER/build/fmus --bench-fmus OTHER/build/bench_fmus

The loops of ``cosim_speed.py`` (ScanReference + controller + PiezoAxis, 50 Hz triangle,
20 kHz, our Gauss-Seidel master, fmpy, pythonfmu's binary: the whole path an FMI call
takes), its FMI floor and its GFNTSMC loop with no checks (``cosim_speed.floor_fmus``), each run
for 3000 steps under valgrind's callgrind with collection on only from step 1000 to step
2000 (the master's progress callback): the cost of a step, setup and first steps
excluded.  Instruction counts do not depend on the load of a shared machine the way
times do (a cycle count of the same work can still differ through the caches), so this is
the repeatable side of ``cosim_speed.py``'s ratios.  ``--fmus`` / ``--bench-fmus`` count
the FMUs of another tree (e.g. a worktree of an earlier commit) with this tree's master.
Needs valgrind and a C compiler; minutes.
"""

from __future__ import annotations

import argparse
import ctypes
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))
sys.path.insert(0, str(ROOT))

from slave_loop import under_callgrind  # noqa: E402

H = 5e-5  # the loop's step [s]


def configurations(fmus_dir: Path | None, bench_dir: Path | None, controllers) -> dict:
    import build_fmus
    import cosim_speed as cs

    fmus = (
        {p.stem: p for p in Path(fmus_dir).glob("*.fmu")}
        if fmus_dir
        else {k: Path(v) for k, v in build_fmus.ensure_built().items()}
    )
    bench = {p.stem: p for p in Path(bench_dir).glob("*.fmu")} if bench_dir else cs.floor_fmus()
    out = {
        "FMI floor": {
            "ref": (bench["FloorReference"], {}),
            "ctrl": (bench["FloorController"], {}),
            "plant": (bench["FloorPlant"], {}),
        }
    }
    if "BareGfntsmcController" in bench:
        out["GfntsmcController, no checks"] = cs.bare_components(bench)
    for c in controllers:
        out[c] = cs.components_fmi(fmus, c)
    return out


def worker(args) -> int:
    """(inside valgrind) each configuration for 3000 steps; collected from step 1000 to
    step 2000 only (the master's progress callback: no setup, no first steps)."""
    import cosim_speed as cs

    from nanopos.cosim.master import cosimulate

    cg = ctypes.CDLL(args.callgrind_lib)

    def progress(k, n):
        if k == 1000:
            cg.on()
        elif k == 2000:
            cg.off()

    confs = configurations(args.fmus, args.bench_fmus, args.controllers)
    print("|".join(confs), flush=True)
    for comps in confs.values():
        cosimulate(
            comps, cs.LOOP, 0.0, 3000 * H, H, cs.RECORD, order=["ref", "ctrl", "plant"], progress=progress
        )
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--controllers", nargs="+", default=["GfntsmcController", "PidController"])
    ap.add_argument("--fmus", type=Path, help="a directory of our pythonfmu FMUs (default: this tree's)")
    ap.add_argument(
        "--bench-fmus", type=Path, help="a directory of the benchmark FMUs (default: this tree's)"
    )
    ap.add_argument("--callgrind-lib", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.callgrind_lib:
        return worker(args)
    configurations(args.fmus, args.bench_fmus, args.controllers)  # built before valgrind starts
    import cosim_speed as cs

    argv = ["--controllers", *args.controllers, "--bench-fmus", str(args.bench_fmus or cs.FLOOR_DIR)]
    if args.fmus:
        argv += ["--fmus", str(args.fmus)]
    got = under_callgrind(__file__, argv)
    if isinstance(got, str):
        print(got)
        return 1
    names, counts = got
    per = {n: counts[i] / 1000 for i, n in enumerate(names)}
    print(
        "instructions per 50 us step under our master through pythonfmu's binary (callgrind, "
        "steps 1000-2000 of 3000)\n"
    )
    for n, v in per.items():
        print(f"{n:32s} {v:10.0f}  {v / per['FMI floor']:5.2f} x floor")
    return 0


if __name__ == "__main__":
    from nanopos.cosim.fmi_host import exit_process

    exit_process(main())
