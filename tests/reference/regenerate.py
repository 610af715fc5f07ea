#!/usr/bin/env python3
"""Regenerate the stored reference results ``tests/reference/tracking200_<ctrl>.csv``.

One period of a 200 Hz, +/-10 um triangle (100 steps of 50 us) through the FMUs:
ScanReference -> controller -> PiezoAxis, Gauss-Seidel, every controller FMU that
is built, with its default parameters (feedforward as the paper uses it: on for
GFNTSMC, off for the baselines).  Run it after a deliberate change of behaviour:

    python tests/reference/regenerate.py            # builds build/fmus if stale

``tests/test_tracking_reference.py`` runs the same cases (``CASES``, ``run_case``)
and compares with these files.
"""

from __future__ import annotations

import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]

FREQ, AMP, H = 200.0, 10.0, 5e-5
T_STOP = 1.0 / FREQ  # one period
CASES = {  # controller model -> feedforward (the paper's configuration)
    "GfntsmcController": True,
    "LhosmcController": False,
    "PpfiController": False,
    "PidController": False,
}
RECORD = ["ref.y_ref", "plant.y", "plant.y_s", "ctrl.u"]
CONNECTIONS = [("ref.y_ref", "ctrl.y_ref"), ("ref.dy_ref", "ctrl.dy_ref"),
               ("plant.y_s", "ctrl.y_s"), ("ctrl.u", "plant.u")]


def csv_path(model: str) -> Path:
    return HERE / f"tracking200_{model}.csv"


def run_case(fmu_dir: Path, model: str):
    from nanopos.cosim.master import cosimulate

    comps = {"ref": (fmu_dir / "ScanReference.fmu", {"frequency": FREQ, "amplitude": AMP}),
             "ctrl": (fmu_dir / f"{model}.fmu", {"feedforward": CASES[model]}),
             "plant": (fmu_dir / "PiezoAxis.fmu", {})}
    return cosimulate(comps, CONNECTIONS, 0.0, T_STOP, H, RECORD, order=["ref", "ctrl", "plant"])


def main() -> int:
    sys.path.insert(0, str(ROOT))
    import build_fmus

    from nanopos.experiments.results import write_csv

    fmus = build_fmus.ensure_built(build_fmus.DEFAULT_DEST)
    for model in CASES:
        if model not in fmus or not fmus[model].is_file():
            print(f"skip {model}: no FMU")
            continue
        res = run_case(build_fmus.DEFAULT_DEST, model)
        write_csv(csv_path(model), res)
        print(f"wrote {csv_path(model)}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
