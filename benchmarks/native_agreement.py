#!/usr/bin/env python3
"""Native FMUs versus pythonfmu FMUs on every case of the scenario files of
tests/native/test_native_agreement.py (SCENARIOS), at the cases' full durations (the test runs
200 steps each).

    python benchmarks/native_agreement.py [--steps N] [--only tracking ...]

Prints, per case, max |dy| over every recorded signal and step (sensor noise on in
both kinds: the same generator, see the test's docstring), or how both kinds
failed; exits 1 when a case differs by more than 1e-9 or fails in one kind only.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests" / "helpers"), str(ROOT / "tests" / "native"), str(ROOT / "src")]

from test_native_agreement import SCENARIOS, TOL, compare_case  # noqa: E402

from nanopos.experiments.scenario import load_scenario  # noqa: E402


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=None, help="steps per case (default: the full case)")
    ap.add_argument("--only", nargs="*", default=SCENARIOS, help="scenario names")
    args = ap.parse_args(argv)
    bad, worst, n = 0, 0.0, 0
    t0 = time.perf_counter()
    for name in args.only:
        sc = load_scenario(ROOT / "scenarios" / f"{name}.toml")
        for i, case in enumerate(sc.cases):
            try:
                dy, ea, eb = compare_case(sc, i, args.steps)
            except AssertionError as exc:
                print(f"{name:22s} {case.id:40s} FAILED IN ONE KIND ONLY: {exc}")
                bad += 1
                continue
            n += 1
            if ea is not None:
                same = type(ea) is type(eb)
                print(
                    f"{name:22s} {case.id:40s} both failed ({'same' if same else 'different'} error type)"
                    f"\n{'':24s}pythonfmu: {str(ea)[:160]}\n{'':24s}native:    {str(eb)[:160]}"
                )
                continue
            worst = max(worst, dy)
            flag = "" if dy <= TOL else "  > 1e-9"
            bad += dy > TOL
            print(f"{name:22s} {case.id:40s} max |dy| = {dy:.3g}{flag}")
    print(
        f"{n} cases compared in {time.perf_counter() - t0:.0f} s; worst max |dy| = {worst:.3g}; "
        f"{bad} over 1e-9 or failing in one kind only"
    )
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
