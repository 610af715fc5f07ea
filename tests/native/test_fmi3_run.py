"""``nanopos run SCENARIO --fmus fmi3``, ``[run] fmus = "fmi3"`` and ``nanopos check --fmus fmi3``:
the master drives the FMI 3.0 twins (build/fmus/fmi3), the report and the check say which
kind ran, and the metrics are the FMI 2.0 twins' (--fmus native) bit for bit.

checks/tracking200.toml: every controller, 100 steps each, a few seconds in all.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))

import native_helpers as nh  # noqa: E402

from nanopos.experiments.cli import main  # noqa: E402

pytestmark = pytest.mark.fmu
SCENARIO = ROOT / "checks" / "tracking200.toml"


@pytest.fixture(scope="module")
def built():
    nh.native_fmu("PiezoAxis")  # builds when stale; skips without a C compiler
    return ROOT / "build" / "fmus" / "fmi3"


def _metrics(run_root: Path) -> dict:
    files = list(run_root.rglob("metrics.json"))
    assert len(files) == 1, files
    return json.loads(files[0].read_text())


def _strip(meta: dict) -> list:
    """The per-case results without timings and file names."""
    out = []
    for c in meta["cases"]:
        out.append(
            {k: v for k, v in c.items() if not any(w in k for w in ("time", "csv", "file", "per_step"))}
        )
    return out


def test_run_on_fmi3_gives_the_native_metrics_and_says_so(built, tmp_path):
    """``[run] fmus = "fmi3"`` in the file (``--fmus fmi3`` is the check's below)."""
    # exit 3: PPF-I at 200 Hz without feedforward is "diverged" by the amplitude rule (its MAX
    # error 11.6 um on a +/-10 um scan; records.divergence), in both kinds alike
    assert (
        main(
            [
                "run",
                str(SCENARIO),
                "--fmus",
                "native",
                "--out",
                str(tmp_path / "nat"),
                "--jobs",
                "1",
                "--quiet",
            ]
        )
        == 3
    )
    sc = tmp_path / "tracking200.toml"
    sc.write_text(SCENARIO.read_text().replace("[run]\n", '[run]\nfmus = "fmi3"\n', 1))
    assert main(["run", str(sc), "--out", str(tmp_path / "f3"), "--jobs", "1", "--quiet"]) == 3
    nat, f3 = _metrics(tmp_path / "nat"), _metrics(tmp_path / "f3")
    assert [c["status"] for c in nat["cases"]].count("diverged") == 1
    assert all(c["status"] in ("ok", "diverged") for c in nat["cases"] + f3["cases"])
    assert f3["fmus"] == "fmi3" and nat["fmus"] == "native"
    assert len(f3["cases"]) == 4
    assert _strip(f3) == _strip(nat)
    report = next((tmp_path / "f3").rglob("report.md")).read_text()
    assert "FMUs: **fmi3** (the C twins as FMI 3.0 Co-Simulation FMUs, build/fmus/fmi3)" in report


def test_check_accepts_the_fmi3_twins(built, tmp_path, capsys):
    """The shipped reference (pythonfmu) and its tolerance hold for the FMI 3.0 twins as they
    hold for the FMI 2.0 ones (the same arithmetic bit for bit, tests/native/test_fmi3.py)."""
    capsys.readouterr()
    rc = main(
        [
            "check",
            str(SCENARIO),
            "--reference",
            str(ROOT / "checks" / "tracking200"),
            "--fmus",
            "fmi3",
            "--out",
            str(tmp_path / "chk"),
            "--jobs",
            "1",
            "--quiet",
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "a fmi3 FMU against a reference made with a pythonfmu FMU" in out
    assert "4 of 4 cases hold" in out
