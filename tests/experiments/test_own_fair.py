"""A user's own controller FMU as one more column of the fair comparison: its rows in every
table of the fair report (tracking, loop figures, effort, robustness) and its verdict rows,
from a short fair run with the C PID of tests/helpers/foreign_fmus.py; and the verdict rules
for user controllers on made-up cases."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import pytest
from foreign_fmus import build_c_pid
from loop_scenarios import fair_loop

from nanopos.experiments import fair_report
from nanopos.experiments.cli import main
from nanopos.experiments.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]

SMALL = (
    fair_loop(
        "fair_small",
        tables="""
[tuned]
dir = "tuned"
[models.CPid]
fmu = "CPid.fmu"
ports = { y_ref = "r", dy_ref = "r_dot", y_s = "meas", u = "cmd" }
params = { Kp = 1.5, Ki = 6500.0, Kd = 0.0005, sens = 5.0 }
""",
        run='periods_of = "ref.frequency"\ntransient_periods = 1\nmin_transient = 0.0\nmeasure_periods = 1\nfmus = "native"',
    )
    + """
[[sweep]]
group = "fair"
"ctrl.model" = ["GfntsmcController", "PidController"]
"plant.param_set" = ["exact"]
"ref.frequency" = [100.0, 200.0]
"ctrl.feedforward" = [true, false]
[[sweep]]
group = "fair"
"ctrl.model" = ["CPid"]
"plant.param_set" = ["exact"]
"ref.frequency" = [100.0, 200.0]
[[sweep]]
group = "robust"
"ctrl.model" = ["GfntsmcController", "CPid"]
"plant.param_set" = ["exact"]
"plant.eps" = [0.0, 0.2]
"ref.frequency" = [100.0]
"""
)


def _tuned(d: Path):
    d.mkdir()
    (d / "PidController.toml").write_text(
        "[params]\nKP = 1.2\nKI = 5000.0\nKD = 0.0004\ntau_d = 1e-06\nfeedforward = true\n"
    )
    (d / "GfntsmcController.toml").write_text("[params]\nalpha = 0.3\nfeedforward = true\n")
    # a user model's tuned file (as `nanopos tune --models CPid` writes it): its own names
    (d / "CPid.toml").write_text('model = "CPid"\n[params]\nKp = 1.2\nKi = 5000.0\n')


def _row(rep, start):
    rows = [ln for ln in rep.splitlines() if ln.startswith(start)]
    assert len(rows) == 1, (start, rows)
    return rows[0]


def _cells(c):
    return f"{c['max_error_um']:.3f} / {c['rms_error_um']:.3f}"


@pytest.mark.fmu
def test_small_fair_run_with_a_user_controller(tmp_path, fmu_dir):
    _tuned(tmp_path / "tuned")
    build_c_pid(tmp_path)
    f = tmp_path / "fair_small.toml"
    f.write_text(SMALL)
    sc = load_scenario(f)
    cp = next(c for c in sc.cases if c.components["ctrl"][0] == "CPid")
    assert cp.components["ctrl"][1]["Kp"] == 1.2  # its tuned file applies under its own names
    out = tmp_path / "results"
    assert main(["run", str(f), "--out", str(out), "--jobs", "2", "--quiet"]) == 0
    rep = (out / "fair_small" / "report.md").read_text()
    meta = json.loads((out / "fair_small" / "metrics.json").read_text())
    r = {c["id"]: c for c in meta["cases"]}
    assert all(c["status"] == "ok" for c in r.values()), [(c["id"], c.get("error")) for c in r.values()]
    user = {f: r[f"fair_cpid_param_setexact_frequency{f}"] for f in (100, 200)}
    gff = {f: r[f"fair_gfntsmc_param_setexact_frequency{f}_feedforward1"] for f in (100, 200)}
    g0 = {f: r[f"fair_gfntsmc_param_setexact_frequency{f}_feedforward0"] for f in (100, 200)}
    # tracking: its row, ff "its own", the numbers of its cases (25 and 50 Hz not run)
    track = rep[rep.index("## Tracking") : rep.index("## Loop figures")]
    row = _row(track, "| exact | CPid (user FMU) | its own | n/a | n/a |")
    assert row.endswith(f"| {_cells(user[100])} | {_cells(user[200])} |"), row
    # tuning: no tuning.json here, and the user controller's parameters said where from
    assert "* CPid (user FMU): its parameters from `CPid.toml` of the tuned folder" in rep
    # loop figures: said why there are none
    assert "| CPid (user FMU) | n/a: foreign FMU, no linear model |" in rep
    # effort and chatter, robustness: one row each
    loops_end = rep.index("## Effort and chatter")
    _row(rep[loops_end:], "| exact | CPid (user FMU) | its own |")
    rob = _row(rep[rep.index("## Robustness") :], "| exact | CPid (user FMU) |")
    e0, e2 = (
        r["robust_cpid_param_setexact_eps0_frequency100"],
        r["robust_cpid_param_setexact_eps0.2_frequency100"],
    )
    assert _cells(e0) in rob and _cells(e2) in rob
    # the paper's C1 compares the built-ins only: PID decides it, CPid is not named there
    c1 = _row(rep, "| C1 | exact |")
    assert "CPid" not in c1
    # the user verdict rows, decided from the numbers
    beats = all(user[f][k] >= gff[f][k] for f in (100, 200) for k in ("rms_error_um", "max_error_um"))
    row = _row(rep, "| C1, GFNTSMC ff on vs CPid (user FMU) | exact |")
    assert ("| holds |" in row) == beats, row
    beats0 = all(user[f][k] >= g0[f][k] for f in (100, 200) for k in ("rms_error_um", "max_error_um"))
    row = _row(rep, "| C1, GFNTSMC ff off vs CPid (user FMU) | exact |")
    assert ("| holds |" in row) == beats0, row
    row = _row(rep, "| C2, GFNTSMC vs CPid (user FMU) | exact |")
    ratios = [gff[f]["rms_error_um"] / user[f]["rms_error_um"] for f in (100, 200)]
    for f, q in zip((100, 200), ratios, strict=True):
        assert f"{f} Hz: {100 * q:.0f} % of CPid (user FMU)'s RMS" in row, row
    assert ("| holds |" in row) == all(q < 0.5 for q in ratios), row
    row = _row(rep, "| C3 for CPid (user FMU) | exact |")
    w = max(abs(e2[k] / e0[k] - 1.0) for k in ("rms_error_um", "max_error_um"))
    assert f"{100 * w:.0f} % (bound 10 %)" in row and ("| holds |" in row) == (w <= 0.1), row
    assert re.search(
        r"^\| C4 for CPid \(user FMU\) \| exact \| (holds|\*\*fails\*\*) \| 100 Hz [0-9.]+ %", rep, re.M
    )
    assert "| C5, C6 for CPid (user FMU) | - | n/a |" in rep


def test_the_example_scenario_adds_the_user_controller_to_every_group(tmp_path):
    """scenarios/own_fmu/fair_own_pid.toml: fair.toml's cases and the same groups for CPid."""
    d = tmp_path / "own_fmu"
    d.mkdir()
    shutil.copy(ROOT / "scenarios" / "own_fmu" / "fair_own_pid.toml", d)
    shutil.copytree(ROOT / "scenarios" / "tuned", tmp_path / "tuned")
    build_c_pid(d)
    sc = load_scenario(d / "fair_own_pid.toml")
    (tmp_path / "fair.toml").write_text((ROOT / "scenarios" / "fair.toml").read_text())
    base = load_scenario(tmp_path / "fair.toml")
    own = [c for c in sc.cases if c.components["ctrl"][0] == "CPid"]
    assert {c.id for c in sc.cases} - {c.id for c in own} == {c.id for c in base.cases}
    assert sorted({c.group for c in own}) == ["corners", "fair", "robust"]
    assert len(own) == 2 * 4 + 3 * 4 + 2 * 3
    assert sc.models["CPid"].tune["Kp"] == (0.15, 15.0, True)


def _case(model, ff, f, rms, mx, status="ok", group="fair", eps=None, chatter=0.001):
    ctrl = {"feedforward": ff} if ff is not None else {"Kp": 1.0}
    plant = {} if eps is None else {"eps": eps}
    return {
        "id": f"{group}_{model}_{ff}_{f}_{eps}",
        "group": group,
        "models": {"ref": "ScanReference", "ctrl": model, "plant": "PiezoAxis"},
        "params": {"ref": {}, "ctrl": ctrl, "plant": plant},
        "vars": {"plant.param_set": "exact"},
        "frequency": f,
        "status": status,
        "rms_error_um": rms,
        "max_error_um": mx,
        "chatter": chatter,
    }


def _index(cases):
    idx = {}
    for c in cases:
        if c["group"] == "fair":
            idx[("fair", fair_report._model(c), "exact", fair_report._ff(c), c["frequency"])] = c
        else:
            idx[("robust", fair_report._model(c), "exact", c["params"]["plant"]["eps"])] = c
    return idx


def test_user_verdict_rules_on_made_up_cases():
    g = "GfntsmcController"
    cases = [
        _case(g, True, 100.0, 0.10, 0.20),
        _case(g, True, 200.0, 0.30, 0.60),
        _case("MyCtrl", None, 100.0, 0.50, 0.90),
        _case("MyCtrl", None, 200.0, 0.25, 0.70, chatter=0.02),  # lower RMS than GFNTSMC, chatters
        _case("Other", None, 100.0, 0.40, 0.80),
        _case("Other", None, 200.0, 40.0, 80.0, status="diverged"),
    ]
    idx = _index(cases)
    assert fair_report._users(idx) == ["MyCtrl", "Other"]
    lines = fair_report._user_verdicts(idx, {})
    c1 = _row("\n".join(lines), "| C1, GFNTSMC ff on vs MyCtrl (user FMU) | exact |")
    assert "**fails**" in c1 and "200 Hz RMS: MyCtrl (user FMU) 0.250 < 0.300" in c1, c1
    assert "MAX" not in c1  # GFNTSMC's MAX is lower at both frequencies
    c1 = _row("\n".join(lines), "| C1, GFNTSMC ff on vs Other (user FMU) | exact |")
    assert "| holds |" in c1 and "excluded as diverged (not data): fair_Other_None_200.0_None" in c1, c1
    c2 = _row("\n".join(lines), "| C2, GFNTSMC vs MyCtrl (user FMU) | exact |")
    assert "100 Hz: 20 % of" in c2 and "200 Hz: 120 % of" in c2 and "**fails**" in c2, c2
    c4 = _row("\n".join(lines), "| C4 for MyCtrl (user FMU) | exact |")
    assert "**fails**" in c4 and "200 Hz 2.00 %" in c4, c4
    c4 = _row("\n".join(lines), "| C4 for Other (user FMU) | exact |")
    assert "**fails**" in c4 and "200 Hz diverged" in c4, c4  # C4 asks every run to be chatter-free
    # no GFNTSMC ff off runs: no such C1 row; no robust runs: no C3 row
    assert not any(ln.startswith(("| C1, GFNTSMC ff off", "| C3 for")) for ln in lines)
    # a run without user controllers has no such table
    assert fair_report._user_verdicts(_index(cases[:2]), {}) == []
    # C3 of a user controller from the robustness table's worst change
    rob = _index(
        [
            _case("MyCtrl", None, 50.0, 0.50, 1.0, group="robust", eps=0.0),
            _case("MyCtrl", None, 50.0, 0.56, 1.02, group="robust", eps=0.2),
        ]
    )
    table, worst = fair_report._robust(rob)
    assert worst[("MyCtrl", "exact")] == pytest.approx(0.12)
    c3 = _row("\n".join(fair_report._user_verdicts({**idx, **rob}, worst)), "| C3 for MyCtrl (user FMU) |")
    assert "**fails**" in c3 and "12 % (bound 10 %)" in c3, c3
