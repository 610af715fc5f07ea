#!/usr/bin/env python3
"""Co-simulation speed: closed loops under our master against the FMI floor.

    python benchmarks/cosim_speed.py [--repeats 3] [--seconds 1.0] [--no-scaling]

Measured in one run, interleaved (every repeat runs every configuration once,
in the same order), medians over the repeats:

* **FMI floor**: three pass-through FMUs with the ports of reference,
  controller and plant (``benchmarks/fmus``, same pythonfmu, same base class)
  connected like the closed loop, under our master, 20 kHz;
* the GFNTSMC loop with **no checks**: copies of the three FMU scripts (:func:`bare_scripts`:
  the same ports, cores and step glue; fmi2DoStep runs the slave's ``step_core`` and
  nothing else: not valid FMUs), what the loop would cost if every check of the slave
  base were free;
* each closed loop (ScanReference + controller + PiezoAxis; 50 Hz +/-10 um
  triangle) under our master, and as the in-process loop of the same core
  objects without FMI (``nanopos.cosim.loop.simulate_cores``).

* each closed loop on the **native** (C) FMUs under our master: with the
  master's step loop in C (``fastloop.c``, used automatically when every FMU
  is native) and with the Python step loop (``fast_loop=False``), and the
  ratio pythonfmu / native per step;
* with ``--importers``: the PID and GFNTSMC loops under libcosim and ecos
  (the runners of tests/helpers/dropin_helpers.py, in fresh processes), pythonfmu
  beside native; per-step cost from two run lengths (setup cancels out).

For each it prints microseconds per 50 us step, the real-time factor
(wall / simulated time), the ratio to the FMI floor, and where the time goes:
the controller's and the plant's own maths (their core ``step`` timed alone on
the same inputs) and the rest (master + FMI + pythonfmu).  Then scaling with
simulated time (1, 2, 4 s) and with the number of cases on 2 worker processes.

The machine is shared and noisy: read the ratios, not the absolute seconds.
"""

from __future__ import annotations

import argparse
import re
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import build_fmus  # noqa: E402

from nanopos.cosim.loop import simulate_cores  # noqa: E402
from nanopos.cosim.master import cosimulate  # noqa: E402
from nanopos.cosim.registry import make_core  # noqa: E402

H = 5e-5
CONTROLLERS = ["GfntsmcController", "LhosmcController", "PpfiController", "PidController"]
LOOP = [
    ("ref.y_ref", "ctrl.y_ref"),
    ("ref.dy_ref", "ctrl.dy_ref"),
    ("plant.y_s", "ctrl.y_s"),
    ("ctrl.u", "plant.u"),
]
RECORD = ["plant.y", "ref.y_ref", "ctrl.u"]
REF_PARAMS = {"waveform": 0, "frequency": 50.0, "amplitude": 10.0}  # 0 = triangle
FLOOR_DIR = ROOT / "build" / "bench_fmus"
BARE = "GfntsmcController (FMI, no checks)"
TARGET_RATIO = 1.5  # the GFNTSMC loop with every check against the FMI floor (docs/speed.md)


#: the FMU scripts that bare_scripts copies for the loop with no checks, and what each copy ends with
BARE_OF = {
    "ref": "fmus/reference/scan_reference_fmu.py",
    "ctrl": "fmus/controller/gfntsmc_fmu.py",
    "plant": "fmus/plant/piezo_axis_fmu.py",
}
_NO_CHECKS = """


def _step_with_no_checks(self, current_time, step_size):
    # benchmark only: the slave's step glue and nothing else (no state machine, no time,
    # input, output or state check, nothing kept for a refused step, no guard)
    self.step_core(current_time, step_size)
    return True


{cls}.do_step = _step_with_no_checks
"""


def bare_scripts(dest: Path) -> dict[str, Path]:
    """``{component: script}``: copies of the loop's FMU scripts (``BARE_OF``) written to
    ``dest``, the class renamed ``Bare<model>`` and its fmi2DoStep replaced by one that
    runs ``step_core`` only: the same ports, parameters, cores and step glue, no checks."""
    dest.mkdir(parents=True, exist_ok=True)
    out = {}
    for comp, rel in BARE_OF.items():
        src = ROOT / rel
        model = build_fmus.model_name(src)
        text, n = re.subn(rf"^class {model}\(", f"class Bare{model}(", src.read_text(), count=1, flags=re.M)
        if n != 1:
            raise ValueError(f"{rel}: no line 'class {model}(' to rename")
        script = dest / f"bare_{src.name}"
        script.write_text(
            f"# benchmark only: {rel} with no checks at fmi2DoStep (benchmarks/cosim_speed.py)\n"
            + text
            + _NO_CHECKS.format(cls=f"Bare{model}")
        )
        out[comp] = script
    return out


def floor_fmus() -> dict[str, Path]:
    """Build the FMI floor's FMUs (``benchmarks/fmus``) and the loop with no checks
    (:func:`bare_scripts`) into ``build/bench_fmus``: ``{model: fmu}``."""
    scripts = sorted((ROOT / "benchmarks" / "fmus").glob("*_fmu.py"))
    scripts += list(bare_scripts(FLOOR_DIR / "bare_src").values())
    FLOOR_DIR.mkdir(parents=True, exist_ok=True)
    build_fmus.build_all(FLOOR_DIR, scripts=scripts, quiet=True)
    return {build_fmus.model_name(s): FLOOR_DIR / f"{build_fmus.model_name(s)}.fmu" for s in scripts}


def bare_components(bench: dict) -> dict:
    """The loop with no checks, as ``cosimulate`` components (``bench``: ``floor_fmus()``)."""
    return {
        "ref": (bench["BareScanReference"], dict(REF_PARAMS)),
        "ctrl": (bench["BareGfntsmcController"], {}),
        "plant": (bench["BarePiezoAxis"], {}),
    }


def components_fmi(fmus: dict, ctrl: str) -> dict:
    return {
        "ref": (fmus["ScanReference"], dict(REF_PARAMS)),
        "ctrl": (fmus[ctrl], {}),
        "plant": (fmus["PiezoAxis"], {}),
    }


def run_fmi(components: dict, seconds: float, fast_loop=None, clock=time.perf_counter) -> float:
    t = clock()
    cosimulate(components, LOOP, 0.0, seconds, H, RECORD, order=["ref", "ctrl", "plant"], fast_loop=fast_loop)
    return clock() - t


def importer_worker(importer: str, kind: str, ctrl: str, n: int) -> None:
    """(in a fresh process) one loop under libcosim or ecos; prints the wall seconds."""
    sys.path.insert(0, str(ROOT / "tests" / "helpers"))
    import dropin_helpers as dh

    fmus = build_fmus.expected_fmus() if kind == "pythonfmu" else build_fmus.expected_native_fmus()
    comps = components_fmi({k: str(v) for k, v in fmus.items()}, ctrl)
    import numpy as np

    run = {"libcosim": dh.run_libcosim, "ecos": dh.run_ecos}[importer]
    # the runners set the loop up; their recording loops are replaced by one call that
    # makes the importer take all n steps itself (no Python per step), timed alone
    spent = []

    def libcosim_steps(ex, idx, mvars, n_steps, record):
        dh.pin_fmu_libraries()
        t = time.perf_counter()
        if not ex.step(n_steps):
            raise RuntimeError(f"libcosim: {ex.status()}")
        spent.append(time.perf_counter() - t)
        return np.empty((n_steps, 0))

    def ecos_steps(sim, n_steps, record):
        t = time.perf_counter()
        sim.step(n_steps)
        spent.append(time.perf_counter() - t)
        sim.terminate()
        return np.empty((n_steps, 0))

    dh._libcosim_record, dh._ecos_record = libcosim_steps, ecos_steps
    run(comps, LOOP, n, H, [])
    print(spent[0], flush=True)
    import os

    os._exit(0)  # pythonfmu's binary may abort in the exit handlers (docs/drop-in.md)


def importer_step_cost(importer: str, kind: str, ctrl: str, n: int) -> float:
    """Seconds per step of the importer stepping the loop by itself (one call for all
    steps, nothing recorded; a fresh process)."""
    import subprocess

    p = subprocess.run(
        [sys.executable, __file__, "--worker", importer, kind, ctrl, str(n)],
        capture_output=True,
        text=True,
        timeout=1800,
    )
    if p.returncode != 0:
        raise RuntimeError(f"{importer}/{kind}/{ctrl}: exit {p.returncode}: {p.stderr[-2000:]}")
    return float(p.stdout.split()[-1]) / n


def run_cores(ctrl: str, seconds: float) -> float:
    comps = {"ref": ("ScanReference", dict(REF_PARAMS)), "ctrl": (ctrl, {}), "plant": ("PiezoAxis", {})}
    t = time.perf_counter()
    simulate_cores(comps, LOOP, 0.0, seconds, H, RECORD, order=["ref", "ctrl", "plant"])
    return time.perf_counter() - t


def component_costs(ctrl: str, seconds: float) -> dict[str, float]:
    """Seconds spent in each core's own step over one loop, each timed alone on
    the inputs it sees in the loop."""
    n = round(seconds / H)
    ref = make_core("ScanReference", **REF_PARAMS)
    c = make_core(ctrl)
    p = make_core("PiezoAxis")
    refs, ys, us = [], [], []
    for k in range(n):
        r, dr = ref.value(k * H)
        refs.append((r, dr))
        ys.append(p.y_s)
        u = c.step(r, dr, p.y_s, H)
        us.append(u)
        p.step(u, 0.0, H)
    c2, p2 = make_core(ctrl), make_core("PiezoAxis")
    t0 = time.perf_counter()
    for k in range(n):
        c2.step(refs[k][0], refs[k][1], ys[k], H)
    t1 = time.perf_counter()
    for k in range(n):
        p2.step(us[k], 0.0, H)
    t2 = time.perf_counter()
    for k in range(n):
        ref.value(k * H)
    t3 = time.perf_counter()
    return {"controller": t1 - t0, "plant": t2 - t1, "reference": t3 - t2}


def _case(args):
    fmus, ctrl, seconds = args
    return run_fmi(components_fmi(fmus, ctrl), seconds)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seconds", type=float, default=1.0, help="simulated seconds per run")
    ap.add_argument("--no-scaling", action="store_true")
    ap.add_argument("--importers", action="store_true", help="also libcosim and ecos (slow: minutes)")
    ap.add_argument("--worker", nargs=4, metavar=("IMPORTER", "KIND", "CTRL", "N"), help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.worker:
        importer_worker(args.worker[0], args.worker[1], args.worker[2], int(args.worker[3]))
    fmus = {k: Path(v) for k, v in build_fmus.ensure_built().items()}
    native = {k: Path(v) for k, v in build_fmus.expected_native_fmus().items()}
    if native and not all(p.exists() for p in native.values()):
        print("some native FMUs are missing (python build_fmus.py says why): native rows skipped")
        native = {}
    floor = floor_fmus()
    floor_comps = {
        "ref": (floor["FloorReference"], {}),
        "ctrl": (floor["FloorController"], {}),
        "plant": (floor["FloorPlant"], {}),
    }
    bare_comps = bare_components(floor)
    steps = round(args.seconds / H)
    wall: dict[str, list[float]] = {"FMI floor": [], BARE: []}
    for c in CONTROLLERS:
        wall[f"{c} (FMI)"] = []
        wall[f"{c} (cores)"] = []
        if native:
            wall[f"{c} (native, C loop)"] = []
            wall[f"{c} (native, Python loop)"] = []
    for _ in range(args.repeats):  # interleaved repeats
        wall["FMI floor"].append(run_fmi(floor_comps, args.seconds))
        wall[BARE].append(run_fmi(bare_comps, args.seconds))
        for c in CONTROLLERS:
            wall[f"{c} (FMI)"].append(run_fmi(components_fmi(fmus, c), args.seconds))
            wall[f"{c} (cores)"].append(run_cores(c, args.seconds))
            if native:
                wall[f"{c} (native, C loop)"].append(run_fmi(components_fmi(native, c), args.seconds, True))
                wall[f"{c} (native, Python loop)"].append(
                    run_fmi(components_fmi(native, c), args.seconds, False)
                )
    med = {k: statistics.median(v) for k, v in wall.items()}
    floor_t = med["FMI floor"]
    print(
        f"{steps} steps of {H * 1e6:.0f} us ({args.seconds:g} s simulated), median of "
        f"{args.repeats} interleaved repeats\n"
    )
    print(f"{'configuration':34s} {'us/step':>9s} {'RTF':>7s} {'/floor':>7s}")
    for k, v in med.items():
        print(f"{k:34s} {v / steps * 1e6:9.1f} {v / args.seconds:7.3f} {v / floor_t:7.2f}")
    g = med["GfntsmcController (FMI)"] / floor_t
    print(
        f"\nGFNTSMC loop / FMI floor: {g:.2f} (target <= {TARGET_RATIO}: "
        f"{'met' if g <= TARGET_RATIO else 'not met'}; setup included, see the marginal ratio below)"
    )
    print(
        f"the same loop with no checks / FMI floor: {med[BARE] / floor_t:.2f} (every check free); "
        f"the checks: {(med['GfntsmcController (FMI)'] - med[BARE]) / steps * 1e6:.1f} us/step"
    )

    if native:
        print("\npythonfmu FMUs / native FMUs under our master, per step (issue target: >= 10x)")
        print(
            f"{'loop':22s} {'pythonfmu':>10s} {'native C':>10s} {'ratio':>7s} {'native Py':>10s} "
            f"{'ratio':>7s}"
        )
        for c in CONTROLLERS:
            p_, n_, q_ = (med[f"{c} (FMI)"], med[f"{c} (native, C loop)"], med[f"{c} (native, Python loop)"])
            print(
                f"{c:22s} {p_ / steps * 1e6:10.2f} {n_ / steps * 1e6:10.2f} {p_ / n_:7.1f} "
                f"{q_ / steps * 1e6:10.2f} {p_ / q_:7.1f}"
            )
    if native:
        print(
            "\nmarginal CPU time per step, (T(3 s) - T(1 s)) / 40000 steps (CPU time of the calling "
            "thread: "
            "no instantiation or setup, which the table above includes, and no waiting for the "
            "shared cores), median of the repeats"
        )
        print(f"{'loop':22s} {'pythonfmu':>10s} {'native C':>10s} {'ratio':>7s} {'/floor':>7s}")
        cpu = time.thread_time
        loops = {"floor": (floor_comps, None), "bare": (bare_comps, None)}
        for c in ("PidController", "GfntsmcController"):
            loops[(c, "py")] = (components_fmi(fmus, c), None)
            loops[(c, "nat")] = (components_fmi(native, c), True)
        d = {k: [] for k in loops}
        for _ in range(args.repeats):  # interleaved, like the table above
            for k, (comps, fast) in loops.items():
                d[k].append(run_fmi(comps, 3.0, fast, cpu) - run_fmi(comps, 1.0, fast, cpu))
        marg = {k: statistics.median(v) / round(2.0 / H) for k, v in d.items()}
        print(f"{'FMI floor':22s} {marg['floor'] * 1e6:10.2f}")
        for c in ("PidController", "GfntsmcController"):
            py, nat = marg[(c, "py")], marg[(c, "nat")]
            print(f"{c:22s} {py * 1e6:10.2f} {nat * 1e6:10.3f} {py / nat:7.1f} {py / marg['floor']:7.2f}")
        print(
            f"{'GFNTSMC, no checks':22s} {marg['bare'] * 1e6:10.2f} {'':>10s} {'':>7s} {marg['bare'] / marg['floor']:7.2f}"
        )
        g = marg[("GfntsmcController", "py")] / marg["floor"]
        print(
            f"GFNTSMC loop / FMI floor, marginal: {g:.2f} (target <= {TARGET_RATIO}: "
            f"{'met' if g <= TARGET_RATIO else 'not met'}); with no checks: "
            f"{marg['bare'] / marg['floor']:.2f}; the checks: "
            f"{(marg[('GfntsmcController', 'py')] - marg['bare']) * 1e6:.2f} us/step"
        )
    if native and args.importers:
        print(
            "\nunder other importers (us/step, the importer stepping the loop by itself in one call: "
            "2000 steps pythonfmu / 20000 native; issue target >= 50x)"
        )
        print(f"{'importer':10s} {'loop':22s} {'pythonfmu':>10s} {'native':>10s} {'ratio':>7s}")
        for imp in ("libcosim", "ecos"):
            for c in ("PidController", "GfntsmcController"):
                try:
                    p_ = importer_step_cost(imp, "pythonfmu", c, 2000)
                    n_ = importer_step_cost(imp, "native", c, 20000)
                except RuntimeError as exc:
                    print(f"{imp:10s} {c:22s} failed: {exc}")
                    continue
                print(f"{imp:10s} {c:22s} {p_ * 1e6:10.1f} {n_ * 1e6:10.2f} {p_ / n_:7.0f}")

    print(
        "\nwhere the time goes under the master (us/step): core maths timed alone, "
        "rest = master + FMI + pythonfmu"
    )
    print(
        f"{'loop':22s} {'total':>8s} {'ctrl':>8s} {'plant':>8s} {'ref':>8s} {'rest':>8s} {'maths/floor':>12s}"
    )
    for c in CONTROLLERS:
        cost = component_costs(c, args.seconds)
        tot = med[f"{c} (FMI)"]
        maths = cost["controller"] + cost["plant"] + cost["reference"]
        us = {k: v / steps * 1e6 for k, v in cost.items()}
        print(
            f"{c:22s} {tot / steps * 1e6:8.1f} {us['controller']:8.1f} {us['plant']:8.1f} "
            f"{us['reference']:8.1f} {(tot - maths) / steps * 1e6:8.1f} {maths / floor_t:12.2f}"
        )

    if not args.no_scaling:
        print("\nscaling with simulated time (GfntsmcController loop under the master)")
        base = None
        for s in (1.0, 2.0, 4.0):
            w = run_fmi(components_fmi(fmus, "GfntsmcController"), s)
            base = base or w
            print(f"  {s:3.0f} s simulated: wall {w:6.2f} s  ratio to 1 s {w / base:5.2f}  RTF {w / s:5.3f}")
        print("\nscaling with the number of cases (1 s each, PidController loop, 2 worker processes)")
        base = None
        with ProcessPoolExecutor(max_workers=2) as pool:
            list(pool.map(_case, [(fmus, "PidController", 0.05)] * 2))  # warm the workers
            for n in (1, 2, 4, 8):
                t = time.perf_counter()
                list(pool.map(_case, [(fmus, "PidController", 1.0)] * n))
                w = time.perf_counter() - t
                base = base or w
                print(
                    f"  {n} case(s): wall {w:6.2f} s  ratio to 1 case {w / base:5.2f}  "
                    f"per case {w / n:5.2f} s"
                )
    return 0


if __name__ == "__main__":
    from nanopos.cosim.fmi_host import exit_process

    exit_process(main())
