"""The child process of :mod:`.own_fmu` (``python -m nanopos.experiments.own_fmu_child DIR PPID``):
it runs the cases that have a user FMU, handed over one by one, so that a crash, abort or
hang of a foreign FMU ends this process only.  Nothing imports this module."""

from __future__ import annotations

import os
import pickle
import signal
import sys
from pathlib import Path

from . import own_fmu


def _child_main(argv):
    """The child: run each case handed over (``RUN`` lines on stdin) and answer; leave
    without interpreter finalisation at the end of stdin."""
    d, ppid = Path(argv[0]), int(argv[1])
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    from .executors import _watch_parent

    _watch_parent(ppid)
    from ..cosim import fmi_host
    from .case_run import run_one

    own_fmu._watch_do_step(str(d / "clock"))
    own_fmu._PROGRESS_OUT = sys.stdout
    for line in sys.stdin:
        if line.strip() != "RUN":
            continue
        with open(d / "case.pkl", "rb") as fh:
            ctx, case, fmus, traces = pickle.load(fh)
        result = run_one(ctx, case, fmus, traces)
        with open(d / "result.pkl.part", "wb") as fh:
            pickle.dump(result, fh)
        os.replace(d / "result.pkl.part", d / "result.pkl")
        sys.stdout.write("\nnanopos-done\n")
        sys.stdout.flush()
    fmi_host._cleanup()
    sys.stdout.flush()
    os._exit(0)


if __name__ == "__main__":  # the package's module, not this __main__ copy: one set of globals
    from nanopos.experiments.own_fmu_child import _child_main as _main

    _main(sys.argv[1:])
