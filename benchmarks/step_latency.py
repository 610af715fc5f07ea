#!/usr/bin/env python3
"""Per-step cost distribution of each native controller's doStep, for HIL targets.

    python benchmarks/step_latency.py [--steps 200000] [--warmup 2000]
    python benchmarks/step_latency.py --steps 50000 --against OTHER_NATIVE_DIR [--rounds 3]

For each native controller (GFNTSMC, LHOSMC, PPF-I, PID) a plain C host
(tests/native/step_probe.c, compiled here with gcc -O2) runs the closed loop
ScanReference -> controller -> PiezoAxis at 20 kHz on the native FMU binaries and
times every doStep of the controller and of the plant (CLOCK_MONOTONIC); it prints
p50, p99, p99.99, max and mean in ns, and the heap allocations of the whole process
while it stepped (malloc family interposed, FMI memory callbacks counted: 0 expected,
tests/native/test_native_no_alloc.py checks it).

The figures are of this machine as it is when run (shared, not isolated, no
real-time kernel): p50 is the cost of the code; p99.99 and max include the
preemptions and cache misses the machine adds, which a HIL target with an isolated
core does not have.  The load average is printed beside them.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))
PROBE = ROOT / "tests" / "native" / "step_probe.c"
CONTROLLERS = ("GfntsmcController", "LhosmcController", "PpfiController", "PidController")
VRS = (
    ("ref", "y_ref"),
    ("ref", "dy_ref"),
    ("ctrl", "y_ref"),
    ("ctrl", "dy_ref"),
    ("ctrl", "y_s"),
    ("ctrl", "u"),
    ("plant", "u"),
    ("plant", "y_s"),
)


def build_probe(out_dir: Path) -> Path:
    """Compile tests/native/step_probe.c into ``out_dir`` (gcc, C99, -Wall -Wextra -Werror)."""
    gcc = shutil.which("gcc")
    if gcc is None:
        raise RuntimeError("no gcc: the step probe cannot be compiled")
    exe = Path(out_dir) / "step_probe"
    subprocess.run(
        [gcc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", str(PROBE), "-o", str(exe), "-ldl"],
        check=True,
        capture_output=True,
        text=True,
    )
    return exe


def fmu_library(path) -> tuple:
    """(model description, path of the linux64 shared library) of an FMU, extracted once."""
    return _fmu(path)


def _fmu(path):
    from fmpy import platform, sharedLibraryExtension

    from nanopos.cosim.fmi_host import extracted

    md, d = extracted(path)
    so = Path(d) / "binaries" / platform / (md.coSimulation.modelIdentifier + sharedLibraryExtension)
    return md, str(so)


def probe(exe: Path, fmus: dict, controller: str, steps: int, warmup: int, h: float = 5e-5) -> dict:
    """Run the probe on ``controller`` (native FMU paths in ``fmus`` by model name); returns
    ``{"setup_allocs": n, "step_allocs": (mallocs, frees, callback calls),
    "ctrl_doStep_ns": (p50, p99, p99.99, max, mean), "plant_doStep_ns": (...)}``."""
    comps = {
        "ref": _fmu(fmus["ScanReference"]),
        "ctrl": _fmu(fmus[controller]),
        "plant": _fmu(fmus["PiezoAxis"]),
    }
    vr = {c: {v.name: v.valueReference for v in md.modelVariables} for c, (md, _) in comps.items()}
    vrs = ",".join(str(vr[c][v]) for c, v in VRS)
    args = [str(exe), str(steps), str(warmup), repr(h)]
    for c in ("ref", "ctrl", "plant"):
        args += [comps[c][1], comps[c][0].guid]
    r = subprocess.run(args + [vrs], capture_output=True, text=True, timeout=600)
    if r.returncode != 0:
        raise RuntimeError(f"step_probe {controller}: exit {r.returncode}: {r.stderr.strip()}")
    out = {}
    for line in r.stdout.splitlines():
        key, *vals = line.split()
        nums = tuple(float(v) if "." in v else int(v) for v in vals)
        out[key] = nums[0] if key == "setup_allocs" else nums
    return out


def main(argv=None):
    import tempfile

    from nanopos.experiments.runner import fmu_paths

    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--steps", type=int, default=200_000, help="timed steps per controller (default 200,000)")
    ap.add_argument("--warmup", type=int, default=2000, help="untimed steps first")
    ap.add_argument(
        "--against",
        type=Path,
        default=None,
        help="a folder of other native FMUs (e.g. an older build): each controller is timed on "
        "both, alternately, ROUNDS times, and the p50 of both and their ratio are printed instead",
    )
    ap.add_argument("--rounds", type=int, default=3, help="with --against: alternations per controller")
    args = ap.parse_args(argv)
    fmus = {m: str(p) for m, p in fmu_paths(kind="native").items()}
    if args.against is not None:
        return compare(fmus, args.against, args.steps, args.warmup, args.rounds)
    load0 = os.getloadavg()
    print(
        f"native doStep cost, {args.steps} steps at 20 kHz after {args.warmup} warm-up steps, "
        f"{os.cpu_count()} CPUs, load average {load0[0]:.2f} (1 min)"
    )
    print(
        f"{'controller':18s} {'p50 ns':>8s} {'p99 ns':>8s} {'p99.99 ns':>10s} {'max ns':>9s} "
        f"{'mean ns':>8s}   plant p50/p99/p99.99 ns   heap allocations while stepping"
    )
    with tempfile.TemporaryDirectory() as tmp:
        exe = build_probe(Path(tmp))
        for c in CONTROLLERS:
            r = probe(exe, fmus, c, args.steps, args.warmup)
            p50, p99, p9999, mx, mean = r["ctrl_doStep_ns"]
            q = r["plant_doStep_ns"]
            a = r["step_allocs"]
            print(
                f"{c:18s} {p50:8d} {p99:8d} {p9999:10d} {mx:9d} {mean:8.1f}   {q[0]:6d} / {q[1]:6d} / "
                f"{q[2]:7d}      {a[0]} malloc-family, {a[1]} free, {a[2]} callback"
            )
    load1 = os.getloadavg()
    print(
        f"load average after: {load1[0]:.2f} (the tail percentiles include what other work on the "
        "machine takes from the core)"
    )
    return 0


def compare(fmus: dict, other_dir: Path, steps: int, warmup: int, rounds: int) -> int:
    """p50 of every controller's and the plant's doStep on this build and on ``other_dir``,
    run alternately (this, other, this, ...) so that both see the same machine; the median
    over the rounds of each."""
    import statistics
    import tempfile

    other = {m: str(Path(other_dir) / f"{m}.fmu") for m in fmus}
    missing = [p for p in other.values() if not Path(p).is_file()]
    if missing:
        print(f"--against {other_dir}: missing {missing}", file=sys.stderr)
        return 2
    print(
        f"doStep p50 [ns], this build vs {other_dir}, {steps} steps after {warmup}, median of {rounds} "
        f"alternating rounds, load average {os.getloadavg()[0]:.2f}"
    )
    print(
        f"{'controller':18s} {'this':>6s} {'other':>6s} {'ratio':>6s}   plant: {'this':>5s} {'other':>6s} {'ratio':>6s}"
    )
    with tempfile.TemporaryDirectory() as tmp:
        exe = build_probe(Path(tmp))
        for c in CONTROLLERS:
            got = {"this": ([], []), "other": ([], [])}
            for _ in range(rounds):
                for name, paths in (("this", fmus), ("other", other)):
                    r = probe(exe, paths, c, steps, warmup)
                    got[name][0].append(r["ctrl_doStep_ns"][0])
                    got[name][1].append(r["plant_doStep_ns"][0])
            a, b = (statistics.median(got["this"][0]), statistics.median(got["other"][0]))
            pa, pb = (statistics.median(got["this"][1]), statistics.median(got["other"][1]))
            print(f"{c:18s} {a:6.0f} {b:6.0f} {a / b:6.2f}          {pa:5.0f} {pb:6.0f} {pa / pb:6.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
