#!/usr/bin/env python3
"""Table 1 under Jacobi masters (libcosim, ecos) with the ``jacobi`` setting, beside our
Gauss-Seidel numbers.

    python benchmarks/jacobi_table.py [--out results/jacobi_importers.json]
                                      [--controllers GfntsmcController ...] [--freqs 25 50 ...]

Cases: the paper configuration of ``scenarios/tracking.toml`` (GFNTSMC with the inverse
Bouc-Wen feedforward, LHOSMC, PPF-I and PID without; 25/50/100/200 Hz triangles,
+/-10 um), each with the scenario's windows (2 periods and at least 40 ms discarded,
3 periods measured).  Per case:

* ``gauss_seidel``: our master, Gauss-Seidel (ref -> ctrl -> plant), the default plant
  (tau = 50 us, the 2/2 Pade factor): the numbers of our Table 1;
* ``jacobi_master``: our master, Jacobi, plant ``tau = 0`` (the SSP packages' default
  set ``jacobi``, nanopos.cosim.ssp.COUPLING_SETS);
* ``libcosim``, ``ecos``: the same Jacobi loop under the two importers (each run in a
  fresh process, tests/helpers/dropin_helpers.py), plant ``tau = 0``.

Errors ``e = y - y_ref`` [um] over the measured window: MAX and RMS; ``ratio`` = importer /
Gauss-Seidel.  Writes the JSON that ``nanopos report results/tracking``
(src/nanopos/experiments/report.py) shows when it finds it in that folder or beside it
(the default place: ``nanopos run`` replaces the folder, not its neighbours), and prints
the table.  Takes a few minutes
(32 importer runs).  The report never runs importers itself.
"""

from __future__ import annotations

import argparse
import importlib.metadata
import json
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests" / "helpers"))

import build_fmus  # noqa: E402
import dropin_helpers as dh  # noqa: E402

from nanopos.cosim.master import cosimulate  # noqa: E402
from nanopos.cosim.ssp import COUPLING_SETS, coupling_plant_params  # noqa: E402
from nanopos.experiments.report import CONTROLLERS, PAPER_FEEDFORWARD  # noqa: E402
from nanopos.experiments.scenario import load_scenario  # noqa: E402

FILE = "jacobi_importers.json"
RECORD = ["plant.y", "ref.y_ref"]


def _errors(y, r):
    e = np.asarray(y) - np.asarray(r)
    return {"max_error_um": float(np.max(np.abs(e))), "rms_error_um": float(np.sqrt(np.mean(e * e)))}


def _version(dist):
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def paper_cases(scenario, controllers, freqs):
    sc = load_scenario(scenario)
    out = []
    for c in sc.cases:
        m = c.components["ctrl"][0]
        if m not in controllers or c.group != "tracking":
            continue
        if bool(c.components["ctrl"][1].get("feedforward", False)) != PAPER_FEEDFORWARD[m]:
            continue
        f = round(1.0 / c.period)
        if f in freqs:
            out.append((m, f, c))
    return sc, sorted(out, key=lambda x: (CONTROLLERS.index(x[0]), x[1]))


def run(scenario, controllers, freqs, importers, timeout):
    fmus = build_fmus.ensure_built(build_fmus.DEFAULT_DEST)
    sc, cases = paper_cases(scenario, controllers, freqs)
    conns = [tuple(c) for c in sc.connections]
    h = sc.step
    cells = []
    for model, f, case in cases:
        n = int(round(case.t_stop / h))
        a = int(round(case.t_measure / h))
        base = {k: (fmus[m], dict(p)) for k, (m, p) in case.components.items()}
        cell = {
            "controller": model,
            "feedforward": PAPER_FEEDFORWARD[model],
            "frequency": f,
            "case": case.id,
            "window_s": [case.t_measure, case.t_stop],
        }
        gs = cosimulate(
            base, conns, 0.0, case.t_stop, h, RECORD, coupling="gauss-seidel", order=["ref", "ctrl", "plant"]
        )
        cell["gauss_seidel"] = _errors(gs["plant.y"][a:n], gs["ref.y_ref"][a:n])
        jac = dict(base)
        jac["plant"] = (base["plant"][0], coupling_plant_params("jacobi", base["plant"][1]))
        jm = cosimulate(jac, conns, 0.0, case.t_stop, h, RECORD, coupling="jacobi")
        cell["jacobi_master"] = _errors(jm["plant.y"][a:n], jm["ref.y_ref"][a:n])
        for imp in importers:
            t0 = time.perf_counter()
            # importer rows: after the k-th step, i.e. master rows 1..n
            rows = dh.in_subprocess(
                f"run_{imp}",
                timeout=timeout,
                components=jac,
                connections=conns,
                n_steps=n,
                h=h,
                record=RECORD,
            )
            e = _errors(rows[a - 1 : n - 1, 0], rows[a - 1 : n - 1, 1])
            e["max_dy_vs_jacobi_master_um"] = float(np.max(np.abs(rows[:, 0] - jm["plant.y"][1:])))
            e["wall_s"] = time.perf_counter() - t0
            for k in ("max_error_um", "rms_error_um"):
                e[k.replace("_error_um", "_ratio")] = e[k] / cell["gauss_seidel"][k]
            cell[imp] = e
        cells.append(cell)
        print(_row(cell, importers), flush=True)
    return {
        "generated_by": "python benchmarks/jacobi_table.py",
        "scenario": str(scenario),
        "scenario_name": sc.name,
        "step_s": h,
        "setting": {"coupling": "jacobi", "sets": COUPLING_SETS},
        "importers": {"libcosim": _version("libcosimpy"), "ecos": _version("ecospy")},
        "cells": cells,
    }


def _row(c, importers):
    gs = c["gauss_seidel"]
    parts = [
        f"{c['controller']:18s} {c['frequency']:4d} Hz  GS {gs['max_error_um']:7.3f} / "
        f"{gs['rms_error_um']:6.3f}"
    ]
    for imp in importers:
        e = c[imp]
        parts.append(
            f"{imp} {e['max_error_um']:7.3f} / {e['rms_error_um']:6.3f} "
            f"({e['max_ratio']:.3f}, {e['rms_ratio']:.3f}; vs our Jacobi "
            f"{e['max_dy_vs_jacobi_master_um']:.1e} um)"
        )
    return "  ".join(parts)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default=str(ROOT / "scenarios" / "tracking.toml"))
    ap.add_argument("--out", default=str(ROOT / "results" / FILE))
    ap.add_argument("--controllers", nargs="+", default=CONTROLLERS)
    ap.add_argument("--freqs", nargs="+", type=int, default=[25, 50, 100, 200])
    ap.add_argument("--importers", nargs="+", default=["libcosim", "ecos"], choices=["libcosim", "ecos"])
    ap.add_argument("--timeout", type=float, default=900.0)
    a = ap.parse_args(argv)
    data = run(a.scenario, a.controllers, a.freqs, a.importers, a.timeout)
    out = Path(a.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(data, indent=1) + "\n")
    worst = max(
        abs(c[i][k] - 1.0) for c in data["cells"] for i in a.importers for k in ("max_ratio", "rms_ratio")
    )
    print(f"wrote {out}; largest |importer/Gauss-Seidel - 1| over the cells: {worst:.3f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
