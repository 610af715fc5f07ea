"""Diverged runs flagged: a case whose MAX error exceeds the scan
amplitude, or that is clamped in more than 5 % of its measured steps, is "diverged" in
metrics.json, cases.parquet, the report, the Monte-Carlo statistics and nanopos check,
and the verdicts leave it out and say so."""

import json
from pathlib import Path

import pytest

from nanopos.experiments import fair_report, montecarlo
from nanopos.experiments.cli import main
from nanopos.experiments.records import DIVERGED_CLAMP_SHARE, CaseRecord, classify, divergence

ROOT = Path(__file__).resolve().parents[2]


def _info(max_error=1.0, clamped=0, window=300, amplitude=10.0, status="ok"):
    return {
        "id": "c",
        "group": "g",
        "vars": {},
        "status": status,
        "models": {"ref": "ScanReference", "ctrl": "PidController", "plant": "PiezoAxis"},
        "params": {"ref": {"amplitude": amplitude}, "ctrl": {}, "plant": {}},
        "window_samples": window,
        "max_error_um": max_error,
        "rms_error_um": max_error / 2,
        "saturation_count": clamped,
    }


def test_the_two_rules_and_their_bounds():
    assert DIVERGED_CLAMP_SHARE == 0.05
    assert classify(_info())["status"] == "ok"
    assert classify(_info(max_error=10.0))["status"] == "ok"  # equal to the amplitude: not above
    d = classify(_info(max_error=10.01))
    assert d["status"] == "diverged" and "exceeds the scan amplitude 10 um" in d["diverged"]
    assert classify(_info(clamped=15))["status"] == "ok"  # 15 / 300 = 5 %: not more
    d = classify(_info(clamped=16))
    assert d["status"] == "diverged" and "clamped in 16 of 300 measured steps" in d["diverged"]
    assert classify(_info(max_error=2.0, amplitude=1.0))["status"] == "diverged"  # the case's amplitude
    assert classify(_info(max_error=1e3, status="failed"))["status"] == "failed"  # failed stays failed
    assert classify(classify(_info(clamped=100))) == classify(_info(clamped=100))  # idempotent
    assert (
        divergence(CaseRecord.from_dict({**_info(max_error=50.0), "models": {"c": "PidController"}})) is None
    )  # no scan reference: no amplitude rule


def test_monte_carlo_statistics_count_diverged_cases_and_leave_them_out():
    rows = [
        {
            "id": f"s{i:05d}_main",
            "group": "main",
            "status": s,
            "max_error_um": e,
            "rms_error_um": e and e / 2,
            "model.ctrl": "PidController",
            "param.ctrl.feedforward": False,
            "frequency": 50.0,
        }
        for i, (s, e) in enumerate([("ok", 1.0), ("ok", 2.0), ("diverged", 90.0), ("failed", None)])
    ]
    (st,) = montecarlo.config_stats(rows).values()
    assert (st["n_ok"], st["n_diverged"], st["n_failed"]) == (2, 1, 1)
    assert st["max_error_um"]["max"] == 2.0 and st["worst"]["max_error_um"] == 2.0


def test_verdicts_exclude_diverged_cases_and_say_so(monkeypatch):
    monkeypatch.setattr(fair_report, "_c6", lambda: "| C6 | - | skipped | - |")

    def case(m, status, e):
        return {
            "id": f"{m}_{status}",
            "status": status,
            "max_error_um": e,
            "rms_error_um": e / 2,
            "chatter": 0.0,
        }

    idx = {
        ("fair", "GfntsmcController", "bench", True, 200.0): case("GfntsmcController", "ok", 3.0),
        ("fair", "PidController", "bench", True, 200.0): case("PidController", "diverged", 0.5),
        ("fair", "PpfiController", "bench", False, 200.0): case("PpfiController", "diverged", 0.1),
    }
    text = "\n".join(fair_report._verdicts(idx, {}))
    c1 = next(ln for ln in text.splitlines() if ln.startswith("| C1 | bench"))
    # PID's 0.5 um (a run away that happens to cross small) would break C1: it is no data
    assert "| holds |" in c1 and "excluded as diverged (not data): PidController_diverged" in c1, c1
    c2 = next(ln for ln in text.splitlines() if ln.startswith("| C2 | bench"))
    assert "excluded as diverged (not data): PpfiController_diverged" in c2, c2


@pytest.mark.fmu
def test_a_run_away_case_is_diverged_everywhere(tmp_path, capsys, fmu_dir):
    # tracking_bench.toml's GFNTSMC at 200 Hz with feedforward: 95 um MAX error on a
    # +/-10 um scan, clamped in 290 of its 300 measured steps
    text = (ROOT / "scenarios" / "tracking_bench.toml").read_text()
    text = text.split("[[sweep]]")[0].replace('model = "PidController"', 'model = "GfntsmcController"')
    text = text.replace('name = "tracking_bench"', 'name = "runaway"')
    text += '[[sweep]]\n"ref.frequency" = [200.0]\n"ctrl.feedforward" = [true]\n'
    sc = tmp_path / "runaway.toml"
    sc.write_text(text)
    out = tmp_path / "out"
    assert main(["run", str(sc), "--out", str(out), "--jobs", "1", "--quiet"]) == 3
    err = capsys.readouterr().err
    assert "1 case(s) diverged" in err and "failed" not in err, err
    folder = out / "runaway"
    (case,) = json.loads((folder / "metrics.json").read_text())["cases"]
    assert case["status"] == "diverged" and case["max_error_um"] > 10.0 and case["saturation_count"] > 15
    assert "exceeds the scan amplitude 10 um" in case["diverged"] and "clamped in" in case["diverged"]
    from nanopos.experiments.results import read_cases_table

    t, _, _ = read_cases_table(folder / "cases.parquet")
    assert t.column("status").to_pylist() == ["diverged"] and t.column("diverged").to_pylist()[0]
    md = (folder / "report.md").read_text()
    assert "1 diverged, 0 failed" in md and "**Diverged cases**" in md and case["diverged"] in md
    # nanopos check: a reference of the run, then the run against it: it holds, and says diverged
    ref = tmp_path / "ref"
    assert main(["check", str(sc), "--reference", str(ref), "--results", str(folder), "--update"]) == 0
    capsys.readouterr()
    assert main(["check", str(sc), "--reference", str(ref), "--results", str(folder), "--no-plots"]) == 0
    said = capsys.readouterr().out
    assert "PASS frequency200_feedforward1" in said and "[diverged: MAX error" in said, said
    assert "1 diverged" in said, said
    assert "1 diverged" in (folder / "check.md").read_text()
