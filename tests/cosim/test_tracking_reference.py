"""A short tracking case through the FMUs for every controller: one period of a
200 Hz, +/-10 um triangle (``checks/tracking200.toml``); finite, bounded errors and
``nanopos check`` against the stored reference run ``checks/tracking200/``
(after a deliberate change of behaviour: ``nanopos check checks/tracking200.toml
--reference checks/tracking200 --update``).

The check's tolerance is the scenario's ``[check]`` table: 1e-9 (um, V) absolute on
``ref.y_ref``, ``plant.y``, ``plant.y_s`` and ``ctrl.u``, every sample, no time shift
(why that size: the comment above the table)."""

import json
from pathlib import Path

import numpy as np
import pytest

from nanopos.experiments.cli import main
from nanopos.experiments.results import read_csv

pytestmark = pytest.mark.fmu
ROOT = Path(__file__).resolve().parents[2]
SCENARIO = ROOT / "checks" / "tracking200.toml"
REFERENCE = ROOT / "checks" / "tracking200"
AMP = 10.0  # um, the scenario's triangle amplitude
CONTROLLERS = {"GfntsmcController", "LhosmcController", "PpfiController", "PidController"}


@pytest.fixture(scope="module")
def checked(fmu_dir, tmp_path_factory):
    """The check's exit code, its JUnit file and the run's folder."""
    out = tmp_path_factory.mktemp("tracking200")
    rc = main(
        [
            "check",
            str(SCENARIO),
            "--reference",
            str(REFERENCE),
            "--out",
            str(out),
            "--jobs",
            "1",
            "--quiet",
            "--junit",
            str(out / "junit.xml"),
        ]
    )
    return rc, out / "junit.xml", out / "tracking200"


def test_matches_stored_reference(checked, capsys):
    rc, junit, run = checked
    assert rc == 0, (run / "check.md").read_text()
    text = junit.read_text()
    assert 'tests="4" failures="0"' in text
    meta = json.loads((REFERENCE / "metrics.json").read_text())
    assert {c["models"]["ctrl"] for c in meta["cases"]} == CONTROLLERS
    assert all(
        c["signals"] == ["ref.y_ref", "plant.y", "plant.y_s", "ctrl.u"] and c["steps"] == 100
        for c in meta["cases"]
    )


@pytest.mark.parametrize("ctrl", sorted(CONTROLLERS))
def test_one_period_200hz_tracks(checked, ctrl):
    _, _, run = checked
    cases = json.loads((run / "metrics.json").read_text())["cases"]
    case = next(c for c in cases if c["models"]["ctrl"] == ctrl)
    if case["status"] == "diverged":
        # the amplitude rule (records.divergence): a MAX error above the scan amplitude is
        # "diverged" even for a loop that lags without running away, as PPF-I at 200 Hz does
        # without feedforward (Table 1 has 11.25 um for it too); never for being clamped here
        assert ctrl == "PpfiController", case
        assert "exceeds the scan amplitude" in case["diverged"] and "clamped" not in case["diverged"]
    else:
        assert case["status"] == "ok", case
    res = read_csv(run / case["csv"])
    assert len(res) == 101
    e = res["plant.y"] - res["ref.y_ref"]
    assert np.all(np.isfinite(e)) and np.all(np.isfinite(res["ctrl.u"]))
    # coarse sanity bound: a working tracker keeps |e| below the 20 um span of the scan
    assert np.max(np.abs(e)) < 2 * AMP
    assert np.max(np.abs(res["plant.y"])) > 0.3 * AMP  # and actually moves the stage
