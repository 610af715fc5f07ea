#!/usr/bin/env python3
"""The slave base's cost per FMI call on the hot path: this tree against a git revision.

    python benchmarks/slave_guard.py [--rev REV] [--calls 100000] [--repeats 5]

Both ``nanopos`` trees (this one, and ``REV``'s ``src/nanopos`` exported with ``git archive``
under another package name) are imported into one process; one ScanReference slave of each
(its declaration ``nanopos.cosim.declarations.scan_reference``, called directly, without
pythonfmu's binary) is stepped in turn, interleaved, with the calls a master makes per step of
a reference: fmi2DoStep and fmi2GetReal of each output (it has no inputs).  It prints the
median over the repeats of the microseconds per step for each tree and their ratio.  What it
measures is the Python of the slave base only (the guard, the state machine, the checks of a
step) plus the reference's maths (the same in both), not the binary's C-to-Python calls.
``REV`` must have the declarations (commit e73a3dc or later).

The machine is shared and noisy: read the ratio, measured side by side in one run.
"""

from __future__ import annotations

import argparse
import importlib
import io
import statistics
import subprocess
import sys
import tarfile
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def _export(rev: str, dest: Path) -> str:
    """``rev``'s src/nanopos as package ``nanopos_rev`` under dest; its name."""
    data = subprocess.run(
        ["git", "-C", str(ROOT), "archive", rev, "src/nanopos"], check=True, capture_output=True
    ).stdout
    with tarfile.open(fileobj=io.BytesIO(data)) as tar:
        tar.extractall(dest, filter="data")
    (dest / "src" / "nanopos").rename(dest / "nanopos_rev")
    return "nanopos_rev"


def _slave(pkg: str, name: str):
    """A ScanReference slave of package ``pkg``, initialised (setup, enter, exit)."""
    sl = importlib.import_module(f"{pkg}.cosim.slave")
    ref = importlib.import_module(f"{pkg}.physics.reference")
    variables = importlib.import_module(f"{pkg}.cosim.declarations.scan_reference").VARIABLES

    class Bench(sl.NanoposSlave):
        def __init__(self, **kwargs):
            super().__init__(**kwargs)
            self.declare(variables)

        def build_core(self):
            core = ref.ScanReference.from_params(
                **{k: getattr(self, k) for k in ref.ScanReference.PARAM_DEFAULTS}
            )
            core.reset(0.0)
            self.core = core
            self.y_ref, self.dy_ref = core.y_ref, core.dy_ref

        def step_core(self, t, h):
            self.core.step(t, h)
            self.y_ref, self.dy_ref = self.core.y_ref, self.core.dy_ref

    s = Bench(instance_name=name)
    s.setup_experiment(0.0)
    s.enter_initialization_mode()
    s.exit_initialization_mode()
    return s


def _run(s, n: int, h: float = 5e-5) -> float:
    """Seconds per (doStep, getReal, getReal) over n steps."""
    t = s._t_next
    vr_y, vr_dy = [0], [1]
    step, get = s.do_step, s.get_real
    t0 = time.perf_counter()
    for _ in range(n):
        if not step(t, h):
            raise RuntimeError("step refused")
        get(vr_y)
        get(vr_dy)
        t += h
    return (time.perf_counter() - t0) / n


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rev", default="HEAD~1", help="the git revision to compare with (default HEAD~1)")
    ap.add_argument("--calls", type=int, default=100000, help="steps per measurement")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args(argv)
    sys.path.insert(0, str(ROOT / "src"))
    with tempfile.TemporaryDirectory(prefix="slave_guard_") as tmp:
        pkg = _export(args.rev, Path(tmp))
        sys.path.insert(0, tmp)
        here, there = _slave("nanopos", "here"), _slave(pkg, "rev")
        a, b = [], []
        _run(here, args.calls // 10)  # warm up both
        _run(there, args.calls // 10)
        for k in range(args.repeats):  # interleaved, each first in turn
            if k % 2:
                b.append(_run(there, args.calls))
                a.append(_run(here, args.calls))
            else:
                a.append(_run(here, args.calls))
                b.append(_run(there, args.calls))
    ma, mb = statistics.median(a), statistics.median(b)
    print(f"slave base, one step (fmi2DoStep + 2 fmi2GetReal), ScanReference, median of {args.repeats}:")
    print(f"  this tree      {ma * 1e6:8.3f} us")
    print(f"  {args.rev:<14} {mb * 1e6:8.3f} us")
    print(f"  ratio this / {args.rev}: {ma / mb:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
