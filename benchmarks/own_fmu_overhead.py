#!/usr/bin/env python3
"""What running an FMU as a user model costs per case (docs/own-fmu.md).

    python benchmarks/own_fmu_overhead.py [--cases 6] [--duration 0.02] [--fmus native] [--repeats 3]

The project's own PidController.fmu is declared a second time as a user model (``[models.MyPid]``,
the same file): its cases run in a child process per case with a timeout, the built-in ones in
the worker.  The child is started on the first user case and kept (one per worker
process): the first repeat shows its start, spread over ``--cases``.  Both sets go through the local pool in this process (``--jobs 1``), interleaved over the
repeats; timed: the executor's run of the cases, traces included (no files, no report).
Printed: wall time per case (median and minimum over the repeats) of each, the difference
(the child's start, pickling and reading back) and whether the traces are equal (they must be:
the same FMU on the same inputs).  The machine is shared and noisy: read the minima.
"""

from __future__ import annotations

import argparse
import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "src"))

SCENARIO = """
name = "{name}"
connections = ["ref.y_ref -> ctrl.y_ref", "ref.dy_ref -> ctrl.dy_ref", "plant.y_s -> ctrl.y_s",
               "ctrl.u -> plant.u"]
record = ["ref.y_ref", "plant.y", "ctrl.u"]
{models}
[run]
step = 5e-5
order = ["ref", "ctrl", "plant"]
duration = {duration}
transient = 0.0
fmus = "{fmus}"

[components.ref]
model = "ScanReference"
params = {{ waveform = "triangle", amplitude = 10.0 }}

[components.ctrl]
model = "{ctrl}"

[components.plant]
model = "PiezoAxis"

[metrics]
error = ["plant.y", "ref.y_ref"]
control = "ctrl.u"

[[sweep]]
"ref.frequency" = [{freqs}]
"""


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--cases", type=int, default=6)
    ap.add_argument("--duration", type=float, default=0.02)
    ap.add_argument("--fmus", default="native", choices=["native", "pythonfmu"])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    from nanopos.experiments.case_run import case_context
    from nanopos.experiments.executors import LocalPool
    from nanopos.experiments.own_fmu import add_user_fmus
    from nanopos.experiments.runner import fmu_paths
    from nanopos.experiments.scenario import check_against_fmus, load_scenario

    fmus = {m: str(p) for m, p in fmu_paths(build=True, kind=args.fmus).items()}
    freqs = ", ".join(str(50.0 + 10.0 * i) for i in range(args.cases))
    times = {"built-in": [], "user model": []}
    equal = True
    with tempfile.TemporaryDirectory(prefix="own_fmu_bench_") as tmp:
        tmp = Path(tmp)
        shutil.copy(fmus["PidController"], tmp / "MyPid.fmu")
        files = {
            "built-in": SCENARIO.format(
                name="builtin",
                models="",
                duration=args.duration,
                fmus=args.fmus,
                ctrl="PidController",
                freqs=freqs,
            ),
            "user model": SCENARIO.format(
                name="user",
                models='[models.MyPid]\nfmu = "MyPid.fmu"\n',
                duration=args.duration,
                fmus=args.fmus,
                ctrl="MyPid",
                freqs=freqs,
            ),
        }
        finals = {}
        for _ in range(args.repeats):
            for label, text in files.items():
                p = tmp / f"{label.replace(' ', '_')}.toml"
                p.write_text(text)
                sc = load_scenario(p)
                check_against_fmus(sc, fmus)
                got = {}
                pool = LocalPool(add_user_fmus(sc, fmus), 1)
                t0 = time.perf_counter()
                pool.run(
                    case_context(sc),
                    dict(enumerate(sc.cases)),
                    True,
                    lambda i, info, trace, got=got: got.__setitem__(i, (info, trace)),
                )
                times[label].append((time.perf_counter() - t0) / len(sc.cases))
                pool.close()
                bad = [info["id"] for info, _ in got.values() if info["status"] != "ok"]
                if bad:
                    print(f"{label}: failed cases {bad}", file=sys.stderr)
                    return 1
                finals[label] = [got[i][1] for i in range(len(sc.cases))]
            for ta, tb in zip(finals["built-in"], finals["user model"], strict=True):
                equal &= all((ta[c] == tb[c]).all() for c in ("plant.y", "ctrl.u"))
    steps = round(args.duration / 5e-5)
    print(
        f"{args.cases} cases of {steps} steps, {args.fmus} FMUs, --jobs 1, {args.repeats} repeats "
        f"(wall time per case, s: the executor's run / cases)"
    )
    for label, ts in times.items():
        print(
            f"  {label:11s} median {statistics.median(ts):.3f}  min {min(ts):.3f}  "
            f"(each repeat: {', '.join(f'{t:.3f}' for t in ts)})"
        )
    print("  (the first repeat of the user model includes the start of this process's child, once)")
    d_med = statistics.median(times["user model"]) - statistics.median(times["built-in"])
    d_min = min(times["user model"]) - min(times["built-in"])
    print(f"  isolation cost per case: median {d_med:.3f} s, of the minima {d_min:.3f} s")
    print(f"  traces equal (plant.y, ctrl.u): {equal}")
    return 0 if equal else 1


if __name__ == "__main__":
    sys.exit(main())
