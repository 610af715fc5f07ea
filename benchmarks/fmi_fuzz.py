#!/usr/bin/env python3
"""The long FMI fuzz campaign: random call sequences against every project FMU.

    python benchmarks/fmi_fuzz.py                          # 10,000 lifecycles, seed 1, each kind
    python benchmarks/fmi_fuzz.py --lifecycles 2000 --seed 7 --batch 200
    python benchmarks/fmi_fuzz.py --fmi3                   # the FMI 3.0 twins (build/fmus/fmi3)
    python benchmarks/fmi_fuzz.py --kinds twin --sanitizers 500

Both kinds with the same seeds (``--kinds``, default all three): ``pythonfmu`` (the
FMUs of build/fmus), ``native`` (their twins, build/fmus/native: a refusal is
fmi2Error there, after which the lifecycle goes on from fmi2Reset) and ``twin`` (each
lifecycle on a pythonfmu FMU and its native twin op by op, equal statuses asserted for
every call, both reset after a refusal; docs/drop-in.md "One error table").  ``--sanitizers N``: then the
hostile-pointer harness (tests/native/handles_harness.c) with N lifecycles per thread
against every native FMU rebuilt from its sources/ under ASan+UBSan.

Lifecycles (tests/helpers/fmi_fuzz_engine.py: fmi2Instantiate, usually an initialisation, up to
40 random operations, fmi2FreeInstance; each on an FMU drawn at random, FMU states
shared across instances and FMUs of a batch) run in child processes of ``--batch``
lifecycles.  A child that dies by a signal is a *crash*, one that prints nothing for
``--stall`` seconds a *hang* (killed); either way the campaign goes on with the next
lifecycle in a new child.  Every call is judged by the FMU error policy
(docs/fmu-errors.md): a status the policy does not allow, a missing error message, a
non-finite output with fmi2OK, outputs changed by a Discard or not restored by
fmi2SetFMUstate are *policy violations*.  Printed: attempted / crashed / hung / policy
violations, calls and steps made, the first violations, wall time.  Exit status 0 only
when nothing crashed, hung or broke the policy.  ``--fmi3``: the FMI 3.0 twins of the
native FMUs instead, judged by the native policy (fmi_fuzz_engine.NativeFuzzer:
fmi3Error for a forbidden call or a bad argument, the instance unchanged; docs/fmi3.md).
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import selectors
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
ENGINE = ROOT / "tests" / "helpers" / "fmi_fuzz_engine.py"


def run_batch(fmus, seed, first, count, stall, twin=False):
    """Run lifecycles first .. first+count-1 in one child; returns (next lifecycle to run,
    outcome, violations, calls, steps) with outcome 'done', 'crash' or 'hang'."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), str(ROOT / "tests" / "helpers")])}
    p = subprocess.Popen(
        [
            sys.executable,
            str(ENGINE),
            str(seed),
            str(first),
            str(count),
            *(["--twin"] if twin else []),
            *map(str, fmus),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
        text=True,
        env=env,
    )
    sel = selectors.DefaultSelector()
    sel.register(p.stdout, selectors.EVENT_READ)
    current, viol, calls, steps = first - 1, [], 0, 0
    compared = [0, 0, {}]
    buf = ""
    outcome = None
    while outcome is None:
        if not sel.select(timeout=stall):
            p.kill()
            p.wait()
            outcome = "hang"
            break
        chunk = os.read(p.stdout.fileno(), 65536).decode("utf-8", "replace")
        if not chunk:
            p.wait()
            outcome = "done" if p.returncode == 0 and calls else "crash"
            break
        buf += chunk
        *lines, buf = buf.split("\n")
        for line in lines:
            if line.startswith("start "):
                current = int(line.split()[1])
            elif line.startswith("violation "):
                viol.append(json.loads(line[len("violation ") :]))
            elif line.startswith("twin "):
                parts = line.split(maxsplit=3)
                compared = [int(parts[1]), int(parts[2]), json.loads(parts[3])]
            elif line.startswith("done "):
                calls, steps = int(line.split()[1]), int(line.split()[2])
    sel.close()
    run_batch.compared = compared
    if outcome == "done":
        return first + count, outcome, viol, calls, steps, p.returncode
    return current + 1, outcome, viol, calls, steps, p.returncode


def campaign(kind, fmus, args) -> bool:
    """One kind's campaign; prints its summary; True when nothing crashed, hung or broke
    the policy (or, for the twin, answered differently)."""
    t0 = time.perf_counter()
    k, end = 0, args.lifecycles
    crashed, hung, violations, calls, steps = [], [], [], 0, 0
    compared, documented, known = 0, 0, collections.Counter()
    while k < end:
        n = min(args.batch, end - k)
        nxt, outcome, viol, c, s, rc = run_batch(fmus, args.seed, k, n, args.stall, twin=kind == "twin")
        violations += viol
        calls += c
        steps += s
        compared += run_batch.compared[0]
        documented += run_batch.compared[1]
        known.update(run_batch.compared[2])
        if outcome == "crash":
            crashed.append((nxt - 1, rc))
            print(f"  crash in lifecycle {nxt - 1} (exit {rc})", flush=True)
        elif outcome == "hang":
            hung.append(nxt - 1)
            print(f"  hang in lifecycle {nxt - 1}", flush=True)
        k = max(nxt, k + 1) if outcome != "done" else nxt
        print(
            f"  [{kind}] {k}/{end} lifecycles, {len(violations)} violations, "
            f"{time.perf_counter() - t0:.0f} s",
            flush=True,
        )
    dt = time.perf_counter() - t0
    names = sorted({Path(p).stem for p in fmus})
    print(f"== {kind}: FMUs {', '.join(names)}; seed {args.seed}")
    print(
        f"attempted {end} lifecycles ({calls} FMI calls judged, {steps} doStep calls; calls and steps "
        f"of crashed batches not counted)"
    )
    if kind == "twin":
        print(
            f"calls compared between the kinds: {compared}; documented differences (class-level "
            f"serialisation of pythonfmu) {documented}; known marginal edges {dict(known)}"
        )
    print(f"crashed {len(crashed)}  hung {len(hung)}  policy violations {len(violations)}  ({dt:.0f} s)")
    if violations:
        kinds = collections.Counter((v["model"], v["why"][:100]) for v in violations)
        for (model, why), cnt in kinds.most_common(10):
            print(f"  {cnt:5d}  {model}: {why}")
        print("first: " + json.dumps(violations[0])[:1500])
    for lc, rc in crashed[:10]:
        print(
            f"  crashed: lifecycle {lc}, exit {rc} (its operations again, without the batch's "
            f"earlier states: python tests/fmi_fuzz_engine.py {args.seed} {lc} 1 "
            f"{'--twin ' if kind == 'twin' else ''}<FMUs>)"
        )
    return not (crashed or hung or violations)


def sanitizers(native: dict, rounds: int) -> bool:
    """The hostile-pointer harness under ASan+UBSan against every native FMU."""
    import tempfile

    sys.path.insert(0, str(ROOT / "tests" / "helpers"))
    import san_build

    t0 = time.perf_counter()
    with tempfile.TemporaryDirectory(prefix="nanopos_san_") as tmp:
        exe, libs = san_build.build_all([native[m] for m in sorted(native)], Path(tmp))
        t1 = time.perf_counter()
        r = san_build.run_harness(exe, libs, rounds, timeout=3600)
    report = [x for x in r.stderr.splitlines() if "ERROR: AddressSanitizer" in x or "runtime error" in x]
    last = (r.stdout.strip().splitlines() or ["(no output)"])[-1]
    print(
        f"== sanitizers: {len(libs)} native FMUs rebuilt from sources/ with -fsanitize=address,undefined "
        f"({t1 - t0:.0f} s); harness, {rounds} lifecycles per thread x 4 threads per FMU: {last}; "
        f"exit {r.returncode}; sanitizer reports {len(report)} ({time.perf_counter() - t1:.0f} s)"
    )
    for line in report[:5]:
        print("  " + line)
    return r.returncode == 0 and not report


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--lifecycles", type=int, default=10_000)
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--batch", type=int, default=250, help="lifecycles per child process")
    ap.add_argument("--stall", type=float, default=120.0, help="seconds without output = a hang")
    ap.add_argument("--only", nargs="*", help="model names (default: every FMU)")
    ap.add_argument(
        "--kinds",
        nargs="*",
        choices=["pythonfmu", "native", "twin", "fmi3"],
        default=["pythonfmu", "native", "twin"],
        help="which campaigns (default all three)",
    )
    ap.add_argument(
        "--sanitizers",
        type=int,
        default=0,
        metavar="N",
        help="then the C harness under ASan+UBSan, N lifecycles per thread (0: not run)",
    )
    ap.add_argument("--dest", type=Path, default=None, help="FMU folder (default build/fmus, built if stale)")
    ap.add_argument(
        "--fmi3",
        action="store_true",
        help="the FMI 3.0 twins of the native FMUs (DEST/fmi3): the same as --kinds fmi3",
    )
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT))
    import build_fmus

    dest = args.dest or build_fmus.DEFAULT_DEST
    built = build_fmus.ensure_built(dest)
    py = {n: p for n, p in sorted(built.items()) if not args.only or n in args.only}
    native = {n: p for n, p in build_fmus.expected_native_fmus(dest).items() if n in py and p.exists()}
    ok = True
    kinds = ["fmi3"] if args.fmi3 else args.kinds
    for kind in kinds:
        if kind != "pythonfmu" and not native:
            print(f"== {kind}: no native FMUs (no C compiler): skipped")
            continue
        fmi3 = [p for n, p in sorted(build_fmus.expected_fmi3_fmus(dest).items()) if n in py and p.exists()]
        fmus = {
            "pythonfmu": list(py.values()),
            "native": list(native.values()),
            "twin": [p for n in sorted(native) for p in (py[n], native[n])],
            "fmi3": fmi3,
        }[kind]
        ok = campaign(kind, fmus, args) and ok
    if args.sanitizers and native:
        ok = sanitizers(native, args.sanitizers) and ok
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
