"""report.md from a stored metrics.json: the paper's Table 1 beside ours with the
ratio in each cell, rankings, the fair comparison, disagreements from the data."""

import json
import shutil
from pathlib import Path

import pytest

from nanopos.experiments.cli import main
from nanopos.experiments.records import classify
from nanopos.experiments.report import CONTROLLERS, PAPER_FEEDFORWARD, PAPER_TABLE1, make_report

DATA = Path(__file__).resolve().parents[1] / "data"
SRC = Path(__file__).resolve().parents[2] / "src" / "nanopos"


@pytest.fixture
def folder(tmp_path):
    shutil.copy(DATA / "metrics.json", tmp_path / "metrics.json")
    return tmp_path


def _ours(meta, model, f):
    for c in meta["cases"]:
        if (
            c["models"]["ctrl"] == model
            and c["frequency"] == f
            and c["params"]["ctrl"].get("feedforward") == PAPER_FEEDFORWARD[model]
        ):
            return c
    raise KeyError((model, f))


def test_table1_beside_paper_with_ratios(folder):
    text = make_report(folder)
    meta = json.loads((folder / "metrics.json").read_text())
    table = text.split("## Table 1")[1].split("##")[0]
    for (err, f), row in PAPER_TABLE1.items():
        line = next(ln for ln in table.splitlines() if ln.startswith(f"| {err} | {f} |"))
        for m in CONTROLLERS:
            c = classify(_ours(meta, m, float(f)))
            ours = c["max_error_um" if err == "MAX" else "rms_error_um"]
            cell = f"**{ours:.3f}** / {row[m]:.2f} ({ours / row[m]:.2f})"
            if c["status"] == "diverged":  # shown, no ratio (PPF-I at 200 Hz: 11.6 um on +/-10 um)
                cell = f"diverged ({ours:.1f}) / {row[m]:.2f} |"
            assert cell in line, (err, f, m, line)
    assert "diverged (11.6) / 11.25" in table  # the one case of the stored run the rule flags


def test_sections_present(folder):
    text = make_report(folder)
    for head in (
        "## Controller ranking per frequency",
        "## Fair comparison",
        "## What is inferred",
        "## Where we disagree with the paper",
    ):
        assert head in text
    assert "+/-10 um" in text  # the inferred amplitude is stated, from the case parameters
    # the PID of the stored run is > 2x better than the paper's everywhere: reported as such
    dis = text.split("## Where we disagree")[1]
    assert "**PID**: ours is more than 2x smaller" in dis


def test_paper_numbers_never_enter_a_results_path():
    # Table 1 is comparison data of the report module only
    for path in SRC.rglob("*.py"):
        if path.name == "report.py":
            continue
        src = path.read_text()
        assert "PAPER_TABLE1" not in src and "40.05" not in src, path


def test_report_command_regenerates(folder, capsys):
    assert main(["report", str(folder)]) == 0
    assert (folder / "report.md").read_text() == make_report(folder)
    assert main(["report", str(folder / "nothing")]) == 2
