"""Repetitive control where it must not make things worse (``python -m nanopos.studies.rc_safety``).

Every case runs the shipped GFNTSMC (the tuned law, inverse Bouc-Wen feedforward) three times
through the in-process core loop: the law alone (``rc_period = 0``), repetitive control as
shipped (the guards of ``control/gfntsmc.py``: a reference that does not repeat drops the
tables, no learning from a step with ``|e| > rc_e_max`` or a clamped command, learning only
after one whole period), and repetitive control with the guards switched off (``rc_e_max`` and
``rc_ref_tol`` at 1e9: what the learning did before the guards, apart from the one-period
start).  The cases are the ones where unguarded learning was found to run away or to hurt:

* the bench plant at 150.376 Hz (133 samples: 150 Hz itself is 133.33 samples and refused),
  five sensor-noise seeds;
* a 30 um triangle (beyond the stroke: the command clamps) on the exact plant with every a_k
  x 1.05 and x 1.10;
* references that are not periodic with ``rc_period``: a 37 Hz triangle and a 30 Hz staircase
  with ``rc_period`` of 50 Hz, and an abrupt start (a 50 Hz triangle starting at its peak) on
  the bench plant, four noise seeds.

Printed per case: RMS and MAX error over the measured window for the three variants (marked
"diverged" where |e| reached the scan amplitude), the ratio shipped / law, and whether each run
stayed bounded (|e| below the amplitude, finite).  The staircase's wrap from +A to -A is a jump
of 2A: its |e| reaches the amplitude at every wrap for the law too, so its row is read by RMS.
"""

from __future__ import annotations

import argparse
import math

from ..physics import bench
from .fair_study import run_triangle

GUARDS_OFF = {"rc_e_max": 1e9, "rc_ref_tol": 1e9}
H = 5e-5


def cases() -> list[dict]:
    """The cases of the module docstring: name, plant, scan, rc_period, periods."""
    out = []
    f133 = 1.0 / (133 * H)
    for seed in range(1, 6):
        out.append(
            {
                "name": f"bench {f133:.3f} Hz, noise seed {seed}",
                "plant": {**bench.BENCH, "noise_seed": seed},
                "f": f133,
                "rc_period": 133 * H,
                "amplitude": 10.0,
                "ref": {},
            }
        )
    for eps in (0.05, 0.10):
        out.append(
            {
                "name": f"30 um amplitude, exact eps {eps:.0%}",
                "plant": {"eps": eps},
                "f": 50.0,
                "rc_period": 0.02,
                "amplitude": 30.0,
                "ref": {},
            }
        )
    out.append(
        {
            "name": "37 Hz triangle, rc 50 Hz, exact",
            "plant": {},
            "f": 37.0,
            "rc_period": 0.02,
            "amplitude": 10.0,
            "ref": {},
        }
    )
    out.append(
        {
            "name": "37 Hz triangle, rc 50 Hz, bench",
            "plant": dict(bench.BENCH),
            "f": 37.0,
            "rc_period": 0.02,
            "amplitude": 10.0,
            "ref": {},
        }
    )
    out.append(
        {
            "name": "30 Hz staircase, rc 50 Hz, bench",
            "plant": dict(bench.BENCH),
            "f": 30.0,
            "rc_period": 0.02,
            "amplitude": 10.0,
            "ref": {"waveform": 2},
        }
    )
    for seed in range(1, 5):
        out.append(
            {
                "name": f"abrupt start at the peak, bench, seed {seed}",
                "plant": {**bench.BENCH, "noise_seed": seed},
                "f": 50.0,
                "rc_period": 0.02,
                "amplitude": 10.0,
                "ref": {"phase": math.pi / 2},
            }
        )
    return out


def run_case(c: dict, periods: int = 20) -> dict:
    """The three variants of one case (see the module docstring)."""
    res = {"name": c["name"]}
    for key, extra in (
        ("law", {"rc_period": 0.0}),
        ("rc", {"rc_period": c["rc_period"]}),
        ("unguarded", {"rc_period": c["rc_period"], **GUARDS_OFF}),
    ):
        r = run_triangle(
            "GfntsmcController",
            extra,
            c["plant"],
            c["f"],
            amplitude=c["amplitude"],
            ref_params=c["ref"],
            transient_periods=periods,
        )
        res[key] = {k: r.get(k) for k in ("status", "rms", "max", "saturated", "error")}
    return res


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m nanopos.studies.rc_safety", description=__doc__.split("\n")[0]
    )
    ap.add_argument("--periods", type=int, default=20, help="periods before the three measured (default 20)")
    ap.add_argument("--only", help="run only the cases whose name contains this text")
    a = ap.parse_args(argv)
    print(
        "| case | law RMS / MAX [um] | rc RMS / MAX | rc / law RMS | no e/reference guards RMS / MAX "
        "| bounded law / rc / no guards |"
    )
    print("|---|---|---|---|---|---|")
    for c in cases():
        if a.only and a.only not in c["name"]:
            continue
        r = run_case(c, a.periods)

        def fig(v):
            if v.get("rms") is None or not math.isfinite(v["rms"]):
                return "failed"
            return f"{v['rms']:.4f} / {v['max']:.3f}" + ("" if v["status"] == "ok" else " (diverged)")

        ratio = (
            (r["rc"]["rms"] / r["law"]["rms"]) if r["rc"].get("rms") and r["law"].get("rms") else float("nan")
        )
        ok = "/".join("yes" if r[k]["status"] == "ok" else "no" for k in ("law", "rc", "unguarded"))
        print(
            f"| {r['name']} | {fig(r['law'])} | {fig(r['rc'])} | {ratio:.3f} | {fig(r['unguarded'])} | {ok} |",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
