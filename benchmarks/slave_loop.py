#!/usr/bin/env python3
"""The Python of a closed loop's three slaves per step, without pythonfmu's binary.

    python benchmarks/slave_loop.py [--controller gfntsmc] [--steps 2000] [--repeats 9]
    python benchmarks/slave_loop.py --instructions [--steps 300]   # under valgrind

The slaves of the FMU scripts (ScanReference, a controller, PiezoAxis) and of the FMI-floor
scripts (benchmarks/fmus) are instantiated in this process and called the way our master
calls them each step (fmi2DoStep, fmi2GetReal, fmi2SetReal of the loop's ports), so what is
measured is the slave base and the cores, not the binary's C-to-Python calls (the same for
every FMU).  Configurations, interleaved over the repeats, medians printed:

* ``floor``: the three pass-through slaves of the FMI floor;
* ``loop``: the three slaves of the loop, as built (fmi2DoStep through the generated path,
  ``nanopos.cosim.slave._fast_step``);
* ``loop, general doStep``: the same slaves served by ``NanoposSlave.do_step`` (the path
  of a slave the generated one does not cover);
* ``loop, general, via get_state``: that, with the state a refused step restores kept
  through the cores' ``get_state`` / ``set_state`` (the path before ``step_state``);
* ``loop, no checks`` (GFNTSMC only): the copies of the three FMU scripts that
  ``cosim_speed.bare_scripts`` writes: the same ports, cores and step glue, fmi2DoStep with
  no check, no kept state and no guard (not valid FMUs: what the loop would cost if every
  check were free);
* ``cores``: the three cores stepped in the same order, no slave.

Microseconds of CPU time per step (the machine is shared and noisy: read the differences
measured side by side), or with ``--instructions`` instructions per step counted by
valgrind's callgrind, which do not depend on the load (needs valgrind and a C compiler;
slow: minutes).
"""

from __future__ import annotations

import argparse
import ctypes
import glob
import importlib.util
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
H = 5e-5
REF = {"waveform": 0, "frequency": 50.0, "amplitude": 10.0}
SCRIPTS = {
    "ref": ("fmus/reference/scan_reference_fmu.py", "ScanReference"),
    "plant": ("fmus/plant/piezo_axis_fmu.py", "PiezoAxis"),
    "fref": ("benchmarks/fmus/floor_reference_fmu.py", "FloorReference"),
    "fctrl": ("benchmarks/fmus/floor_controller_fmu.py", "FloorController"),
    "fplant": ("benchmarks/fmus/floor_plant_fmu.py", "FloorPlant"),
}
CONTROLLERS = {
    "gfntsmc": "GfntsmcController",
    "lhosmc": "LhosmcController",
    "pid": "PidController",
    "ppfi": "PpfiController",
}
CALLGRIND_C = """#include <valgrind/callgrind.h>
void on(void) { CALLGRIND_ZERO_STATS; CALLGRIND_TOGGLE_COLLECT; }
void off(void) { CALLGRIND_TOGGLE_COLLECT; CALLGRIND_DUMP_STATS; }
"""


def _class(path: str, name: str):
    spec = importlib.util.spec_from_file_location(f"slave_loop_{name}", ROOT / path)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    return getattr(mod, name)


def _slave(cls, params: dict):
    s = cls(instance_name="bench", resources=None, visible=False, logger=None)
    by_name = {v.name: v for v in s.vars.values()}
    s.setup_experiment(0.0, None, None)
    s.enter_initialization_mode()
    for k, v in params.items():
        var = by_name[k]
        (s.set_integer if type(var).__name__ == "Integer" else s.set_real)([var.value_reference], [v])
    s.exit_initialization_mode()
    return s


def _vr(s, *names):
    return [s.vars_by_name[n].value_reference for n in names]


def _general(slaves):
    for s in slaves:
        s.__dict__.pop("do_step", None)  # the class's do_step: the general path


def _via_get_state(slaves):
    _general(slaves)
    for s in slaves:
        s._keep, s._put = s.core.get_state, s.core.set_state
        s._snap, s._state_check = s._keep(), None


def make_loops(classes):
    def loop(floor: bool, patch=None, bare=False):
        def run(n: int, clock) -> float:
            if floor:
                r, c, p = (_slave(classes[k], {}) for k in ("fref", "fctrl", "fplant"))
            elif bare:
                r, c, p = (
                    _slave(classes["bref"], REF),
                    _slave(classes["bctrl"], {}),
                    _slave(classes["bplant"], {}),
                )
            else:
                r, c, p = (
                    _slave(classes["ref"], REF),
                    _slave(classes["ctrl"], {}),
                    _slave(classes["plant"], {}),
                )
            if patch:
                patch((r, c, p))
            rout, cin, cout = _vr(r, "y_ref", "dy_ref"), _vr(c, "y_ref", "dy_ref", "y_s"), _vr(c, "u")
            pin, pout = _vr(p, "u"), _vr(p, "y_s", "y")
            rd, rg, cs, cd, cg, ps, pd, pg = (
                r.do_step,
                r.get_real,
                c.set_real,
                c.do_step,
                c.get_real,
                p.set_real,
                p.do_step,
                p.get_real,
            )
            y = pg(pout)
            t0 = clock()
            for k in range(n):
                t = k * H
                rd(t, H)
                ro = rg(rout)
                cs(cin, [ro[0], ro[1], y[0]])
                cd(t, H)
                u = cg(cout)
                ps(pin, u)
                pd(t, H)
                y = pg(pout)
            return clock() - t0

        return run

    def cores(n: int, clock) -> float:
        r, c, p = _slave(classes["ref"], REF), _slave(classes["ctrl"], {}), _slave(classes["plant"], {})
        cr, cc, cp = r.core, c.core, p.core
        ys = cp.y_s
        t0 = clock()
        for k in range(n):
            t = k * H
            cr.step(t, H)
            u = cc.step(cr.y_ref, cr.dy_ref, ys, H)
            cp.step(u, 0.0, H)
            ys = cp.y_s
        return clock() - t0

    out = {
        "floor": loop(True),
        "loop": loop(False),
        "loop, general doStep": loop(False, _general),
        "loop, general, via get_state": loop(False, _via_get_state),
    }
    if "bctrl" in classes:
        out["loop, no checks"] = loop(False, bare=True)
    out["cores"] = cores
    return out


def summary(res: dict, unit: str) -> str:
    """What the checks, the generated doStep and the kept state cost, side by side."""
    lines = [
        f"\ngeneral doStep - generated: {res['loop, general doStep'] - res['loop']:.2f}{unit}; "
        f"state via get_state - via step_state (general doStep): "
        f"{res['loop, general, via get_state'] - res['loop, general doStep']:.2f}{unit}"
    ]
    if "loop, no checks" in res:
        bare = res["loop, no checks"]
        lines.append(
            f"every check (loop - no checks): {res['loop'] - bare:.2f}{unit}; the slaves without "
            f"checks beyond their cores (no checks - cores): {bare - res['cores']:.2f}{unit}; with every "
            f"check free the loop would be {bare / res['floor']:.2f} x floor"
        )
    return "\n".join(lines)


def under_callgrind(script: str, argv: list[str]) -> tuple[list[str], list[int]] | str:
    """Run ``script argv --callgrind-lib LIB`` under valgrind's callgrind with collection
    off at the start; the script prints the names of what it measures on its first line,
    ``|``-separated, and switches collection on and off around each through LIB's ``on`` /
    ``off`` (one dump each).  Returns (names, instructions of each dump), or why not."""
    if shutil.which("valgrind") is None or shutil.which("cc") is None:
        return "needs valgrind and a C compiler"
    with tempfile.TemporaryDirectory() as tmp:
        src, lib = Path(tmp) / "cg.c", Path(tmp) / "libcg.so"
        src.write_text(CALLGRIND_C)
        subprocess.run(["cc", "-O2", "-shared", "-fPIC", "-o", str(lib), str(src)], check=True)
        out = Path(tmp) / "cg.out"
        cmd = ["valgrind", "--tool=callgrind", "--collect-atstart=no", f"--callgrind-out-file={out}"]
        p = subprocess.run(
            [*cmd, sys.executable, script, *argv, "--callgrind-lib", str(lib)], capture_output=True, text=True
        )
        if p.returncode != 0:
            return p.stderr[-3000:]
        names = p.stdout.split("\n")[0].split("|")
        dumps = sorted(glob.glob(f"{out}.*"), key=lambda f: int(f.rsplit(".", 1)[1]))
        counts = []
        for f in dumps:
            m = re.search(r"^(?:totals|summary):\s+(\d+)", Path(f).read_text(), re.M)
            counts.append(int(m.group(1)))
    if len(counts) != len(names):
        return f"expected {len(names)} callgrind dumps, got {len(counts)}"
    return names, counts


def instructions(args) -> int:
    """Re-run this script under callgrind, collecting only the timed loops; print the counts."""
    got = under_callgrind(__file__, ["--controller", args.controller, "--steps", str(args.steps)])
    if isinstance(got, str):
        print(got)
        return 1
    names, counts = got
    print(f"{args.steps} steps, {CONTROLLERS[args.controller]} loop, instructions per step (callgrind)\n")
    res = {k: v / args.steps for k, v in zip(names, counts, strict=True)}
    for k, v in res.items():
        print(f"{k:28s} {v:10.0f}  {v / res['floor']:5.2f} x floor")
    print(summary(res, ""))
    return 0


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[1])
    ap.add_argument("--controller", choices=sorted(CONTROLLERS), default="gfntsmc")
    ap.add_argument("--steps", type=int, default=None, help="steps per run (2000; 300 with --instructions)")
    ap.add_argument("--repeats", type=int, default=9)
    ap.add_argument("--instructions", action="store_true", help="count instructions under valgrind")
    ap.add_argument("--callgrind-lib", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.steps is None:
        args.steps = 300 if args.instructions or args.callgrind_lib else 2000
    if args.instructions:
        return instructions(args)
    classes = {k: _class(*v) for k, v in SCRIPTS.items()}
    classes["ctrl"] = _class(f"fmus/controller/{args.controller}_fmu.py", CONTROLLERS[args.controller])
    if args.controller == "gfntsmc":  # the loop with no checks (cosim_speed.bare_scripts)
        sys.path.insert(0, str(ROOT / "benchmarks"))
        import cosim_speed

        with tempfile.TemporaryDirectory(prefix="slave_loop_") as tmp:
            bare = cosim_speed.bare_scripts(Path(tmp))
            for comp, key in (("ref", "bref"), ("ctrl", "bctrl"), ("plant", "bplant")):
                classes[key] = _class(str(bare[comp]), cosim_speed.build_fmus.model_name(bare[comp]))
    loops = make_loops(classes)
    for f in loops.values():
        f(50, time.thread_time)  # warm: the checks' layouts, the interpreter's specialisation
    if args.callgrind_lib:  # (inside valgrind) one collected run of each configuration
        cg = ctypes.CDLL(args.callgrind_lib)
        calls = [0]

        def toggle() -> float:  # the loops' clock: collect between its two readings only
            calls[0] += 1
            (cg.on if calls[0] % 2 else cg.off)()
            return 0.0

        print("|".join(loops))
        for f in loops.values():
            f(args.steps, toggle)
        return 0
    res = {k: [] for k in loops}
    for _ in range(args.repeats):
        for k, f in loops.items():
            res[k].append(f(args.steps, time.thread_time) / args.steps * 1e6)
    med = {k: statistics.median(v) for k, v in res.items()}
    print(
        f"{args.steps} steps, {CONTROLLERS[args.controller]} loop, CPU us per step, median of "
        f"{args.repeats} interleaved repeats\n"
    )
    for k, v in med.items():
        print(f"{k:28s} {v:8.2f}  {v / med['floor']:5.2f} x floor")
    print(summary(med, " us"))
    return 0


if __name__ == "__main__":
    sys.path.insert(0, str(ROOT / "src"))
    sys.exit(main())
