"""Table 1's configuration under the Jacobi importers with the ``jacobi`` setting (plant
tau = 0, nanopos.cosim.ssp.COUPLING_SETS), beside our Gauss-Seidel numbers.

* ``benchmarks/jacobi_table.py`` (the script that makes the numbers): a CI-sized run of
  two cells under libcosim and ecos; every cell within 10 % of our Gauss-Seidel master,
  each importer equal to our own Jacobi master with tau = 0 to 1e-9 um, and its
  Gauss-Seidel numbers those of the committed tracking run (tests/data/metrics.json).
  The whole table (16 cells x 2 importers, ~1 min) is the ``slow`` tests, one per controller.
* the report shows the file when it is in the results folder, says when its
  Gauss-Seidel numbers are not the folder's, survives a corrupt file, and runs no
  importer.
"""

from __future__ import annotations

import importlib.util
import json
import math
import shutil
from pathlib import Path

import pytest

from nanopos.experiments.report import JACOBI_FILE, make_report, paper_configuration

ROOT = Path(__file__).resolve().parents[2]
DATA = Path(__file__).resolve().parents[1] / "data"
# the 10 % the issue expects; measured: at most 2.6 % (GFNTSMC MAX at 100 Hz), RMS 0.8 %
CELL_TOL = 0.10
# importer vs our Jacobi master, same loop and parameters: only the time each passes to
# doStep differs (docs/drop-in.md: 1e-13 .. 2e-11 um); asked of importers: 1e-9 um
AGREE_UM = 1e-9


def _script():
    spec = importlib.util.spec_from_file_location("jacobi_table", ROOT / "benchmarks" / "jacobi_table.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def _check(data):
    committed = json.loads((DATA / "metrics.json").read_text())
    ours = paper_configuration(committed["cases"])
    for c in data["cells"]:
        gs = c["gauss_seidel"]
        ref = ours[(c["controller"], c["frequency"])]
        # the script's Gauss-Seidel numbers are our Table 1's
        assert abs(gs["rms_error_um"] - ref["rms_error_um"]) <= 1e-9
        assert abs(gs["max_error_um"] - ref["max_error_um"]) <= 1e-9
        for imp in ("libcosim", "ecos"):
            e = c[imp]
            assert e["max_dy_vs_jacobi_master_um"] <= AGREE_UM, (c["case"], imp)
            assert abs(e["max_ratio"] - 1.0) <= CELL_TOL, (c["case"], imp, e["max_ratio"])
            assert abs(e["rms_ratio"] - 1.0) <= CELL_TOL, (c["case"], imp, e["rms_ratio"])
            assert e["max_ratio"] == pytest.approx(
                c["jacobi_master"]["max_error_um"] / gs["max_error_um"], rel=1e-6
            )


@pytest.mark.fmu
def test_jacobi_table_ci_cells(tmp_path):
    """Two cells: GFNTSMC at 100 Hz (the largest difference) and the published PID at
    50 Hz (unstable under Jacobi with the default plant, test_importers.py)."""
    mod = _script()
    data = mod.run(
        ROOT / "scenarios" / "tracking.toml", ["GfntsmcController"], [100], ["libcosim", "ecos"], 600
    )
    data["cells"] += mod.run(
        ROOT / "scenarios" / "tracking.toml", ["PidController"], [50], ["libcosim", "ecos"], 600
    )["cells"]
    assert [(c["controller"], c["frequency"]) for c in data["cells"]] == [
        ("GfntsmcController", 100),
        ("PidController", 50),
    ]
    _check(data)
    pid = data["cells"][1]
    assert pid["libcosim"]["max_error_um"] < 1.0  # tracks (70 um with the default plant)


@pytest.mark.fmu
@pytest.mark.slow
@pytest.mark.parametrize(
    "controller", ["GfntsmcController", "LhosmcController", "PpfiController", "PidController"]
)
def test_jacobi_table_whole(tmp_path, controller):
    """The whole table, one controller's row (4 cells x 2 importers) per test, through the
    script's command line (so that parallel test workers share the table)."""
    out = tmp_path / JACOBI_FILE
    mod = _script()
    assert mod.main(["--out", str(out), "--controllers", controller]) == 0
    data = json.loads(out.read_text())
    assert [(c["controller"], c["frequency"]) for c in data["cells"]] == [
        (controller, f) for f in (25, 50, 100, 200)
    ]
    _check(data)


def test_jacobi_table_rows_cover_the_script_default():
    """The four rows above are the script's whole default table."""
    assert sorted(_script().CONTROLLERS) == sorted(
        ["GfntsmcController", "LhosmcController", "PpfiController", "PidController"]
    )


# ---- the report -------------------------------------------------------------------------------
def _synthetic(meta, scale=1.0):
    """A file whose Gauss-Seidel numbers are the folder's (times ``scale``)."""
    cells = []
    for (m, f), c in sorted(paper_configuration(meta["cases"]).items()):
        gs = {"max_error_um": c["max_error_um"] * scale, "rms_error_um": c["rms_error_um"] * scale}
        imp = {
            "max_error_um": gs["max_error_um"] * 1.02,
            "rms_error_um": gs["rms_error_um"] * 1.001,
            "max_ratio": 1.02,
            "rms_ratio": 1.001,
            "max_dy_vs_jacobi_master_um": 2e-11,
        }
        cells.append(
            {
                "controller": m,
                "feedforward": True,
                "frequency": f,
                "case": c["id"],
                "gauss_seidel": gs,
                "jacobi_master": gs,
                "libcosim": imp,
                "ecos": dict(imp),
            }
        )
    return {
        "generated_by": "python benchmarks/jacobi_table.py",
        "scenario_name": meta["scenario"],
        "cells": cells,
    }


@pytest.fixture
def folder(tmp_path):
    shutil.copy(DATA / "metrics.json", tmp_path / "metrics.json")
    return tmp_path


def test_report_without_the_file_has_no_section(folder):
    assert "Jacobi masters" not in make_report(folder)


def test_report_shows_the_file(folder):
    meta = json.loads((folder / "metrics.json").read_text())
    (folder / JACOBI_FILE).write_text(json.dumps(_synthetic(meta)))
    rep = make_report(folder)
    sec = rep.split("## Table 1 under Jacobi masters", 1)[1].split("\n## ", 1)[0]
    assert "libcosim and ecos" in sec and "the report runs no importer" in sec
    g = paper_configuration(meta["cases"])[("GfntsmcController", 50)]
    assert f"**{g['max_error_um']:.3f}** / {g['max_error_um'] * 1.02:.3f} (1.020)" in sec
    assert "Largest |importer / ours - 1| over the cells: **0.020**" in sec
    assert "2/2 Pade factor" in sec
    assert "Note" not in sec
    assert sec.count("| MAX |") == 4 and sec.count("| RMS |") == 4


def test_report_says_when_the_file_is_not_this_folders(folder):
    meta = json.loads((folder / "metrics.json").read_text())
    (folder / JACOBI_FILE).write_text(json.dumps(_synthetic(meta, scale=1.5)))
    assert "it was made with other code or parameters" in make_report(folder)


def test_report_survives_a_corrupt_file(folder):
    (folder / JACOBI_FILE).write_text("{not json")
    rep = make_report(folder)
    assert "could not be read" in rep and "benchmarks/jacobi_table.py" in rep
    (folder / JACOBI_FILE).write_text(json.dumps({"cells": [{"controller": "PidController"}]}))
    assert "could not be read" in make_report(folder)


def test_report_runs_no_importer():
    src = (ROOT / "src" / "nanopos" / "experiments" / "report.py").read_text()
    for name in ("libcosimpy", "ecospy", "dropin_helpers", "cosimulate", "subprocess"):
        assert name not in src


def test_report_finds_the_file_beside_the_folder_for_its_scenario_only(tmp_path):
    folder = tmp_path / "tracking"
    folder.mkdir()
    shutil.copy(DATA / "metrics.json", folder / "metrics.json")
    meta = json.loads((folder / "metrics.json").read_text())
    data = _synthetic(meta)
    (tmp_path / JACOBI_FILE).write_text(json.dumps(data))
    assert "beside this folder" in make_report(folder)
    data["scenario_name"] = "tracking_mismatch"  # another scenario's file: not this report's
    (tmp_path / JACOBI_FILE).write_text(json.dumps(data))
    assert "Jacobi masters" not in make_report(folder)


def test_jacobi_setting_in_process_keeps_table1():
    """The same claim without importers, on the cores (nanopos.cosim.loop, equal to the
    FMUs to 1e-12 um: test_master.py): Jacobi with plant tau = 0 within 10 % of
    Gauss-Seidel with the default plant in every cell, and the default plant under
    Jacobi still the documented unstable published PID."""
    from nanopos.cosim.loop import simulate_cores
    from nanopos.cosim.ssp import LOOP_CONNECTIONS, coupling_plant_params
    from nanopos.experiments.report import PAPER_FEEDFORWARD

    h, rec = 5e-5, ["ref.y_ref", "plant.y"]
    for m, ff in PAPER_FEEDFORWARD.items():
        for f in (25.0, 50.0, 100.0, 200.0):
            n_t = max(2, math.ceil(0.04 * f - 1e-9))  # tracking.toml: 2 periods, at least 40 ms
            spp = round(1 / f / h)
            n, a = (n_t + 3) * spp, n_t * spp
            err = {}
            for key, coupling, plant in (
                ("gauss-seidel", "gauss-seidel", {}),
                ("jacobi", "jacobi", coupling_plant_params("jacobi")),
                ("jacobi-default", "jacobi", {}),
            ):
                comps = {
                    "ref": ("ScanReference", {"waveform": 0, "amplitude": 10.0, "frequency": f}),
                    "ctrl": (m, {"feedforward": ff}),
                    "plant": ("PiezoAxis", plant),
                }
                r = simulate_cores(
                    comps,
                    list(LOOP_CONNECTIONS),
                    0.0,
                    n * h,
                    h,
                    rec,
                    coupling=coupling,
                    order=["ref", "ctrl", "plant"],
                )
                e = r["plant.y"][a:n] - r["ref.y_ref"][a:n]
                err[key] = (float(abs(e).max()), float((e * e).mean() ** 0.5))
            for i in (0, 1):
                assert abs(err["jacobi"][i] / err["gauss-seidel"][i] - 1) <= CELL_TOL, (m, f, err)
            if m == "PidController":
                assert err["jacobi-default"][0] > 20.0  # the runaway (70 um), unchanged
