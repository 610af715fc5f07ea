"""``nanopos tune`` of a user's own controller FMU: a tiny budget on the pythonfmu PID under
other names (tests/helpers/foreign_fmus.py), its objective against the built-in PID's at the
same point, the files it writes, and the one-line refusals of a bad ``tune`` table or call."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import pytest
from foreign_fmus import build_c_pid, build_pythonfmu_pid
from loop_scenarios import loop_toml

from nanopos.experiments import tune
from nanopos.experiments.scenario import ScenarioError, load_scenario
from nanopos.physics.bench import ensemble
from nanopos.studies import fair_study

PORTS = '{ y_ref = "r", dy_ref = "r_dot", y_s = "meas", u = "cmd" }'
BOX = '{ Kp = [0.15, 15.0, "log"], Ki = [650.0, 65000.0, "log"], Kd = [5e-5, 5e-3, "log"] }'


def _scenario(d: Path, fmu: str, tune_line: str, name: str = "ForeignPid") -> Path:
    model = f"""
[models.{name}]
fmu = "{fmu}"
ports = {PORTS}
params = {{ Kp = 1.5, Ki = 6500.0, Kd = 0.0005, sens = 5.0 }}
{tune_line}
"""
    text = loop_toml(
        "tune_own",
        run='duration = 0.01\nfmus = "native"',
        tables=model,
        ref='params = { waveform = "triangle", amplitude = 10.0, frequency = 100.0 }',
        metrics=False,
    )
    p = d / "tune_own.toml"
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def foreign_py(tmp_path_factory):
    return build_pythonfmu_pid(tmp_path_factory.mktemp("foreign_py"))


@pytest.fixture(scope="module")
def foreign_c(tmp_path_factory):
    return build_c_pid(tmp_path_factory.mktemp("foreign_c"))


@pytest.mark.fmu
def test_tiny_budget_tune_of_a_user_pid(foreign_py, tmp_path, fmu_dir):
    """3 trials, one bench plant: the user FMU's files beside a built-in's in one folder; its
    trial 0 is its start values and scores the J that the built-in PID (the same law, no
    derivative filter, no feedforward) scores at that point on the core loop."""
    shutil.copy(foreign_py, tmp_path)
    sc = _scenario(tmp_path, "ForeignPid.fmu", f"tune = {BOX}")
    out = tmp_path / "tuned"
    common = ["--trials", "3", "--members", "1", "--jobs", "1", "--out", str(out)]
    assert tune.main(["--models", "PidController", *common]) == 0
    assert tune.main(["--scenario", str(sc), "--models", "ForeignPid", *common]) == 0
    params = tune.read_params(out / "ForeignPid.toml")
    assert set(params) == {"Kp", "Ki", "Kd"}  # its own names, nothing of ours (no feedforward)
    for k, (lo, hi, _) in {"Kp": (0.15, 15.0, 1), "Ki": (650.0, 65000.0, 1), "Kd": (5e-5, 5e-3, 1)}.items():
        assert lo <= params[k] <= hi
    head = (out / "ForeignPid.toml").read_text()
    assert "# not evaluated (foreign FMU, no linear model): gm, pm, stable (linear loops)" in head
    assert "ForeignPid.fmu" in head
    data = json.loads((out / "tuning.json").read_text())
    assert [s["model"] for s in data["summaries"]] == ["PidController", "ForeignPid"]  # kept, added
    s = data["summaries"][1]
    assert s["trials"] == 3 and len(s["history"]) == 3 and s["closed_loop_runs"] == 3 * 2
    assert s["not_evaluated"] == list(tune.NOT_EVALUATED) and s["space"] == "user"
    h0 = s["history"][0]
    assert h0["x"] == {"Kp": 1.5, "Ki": 6500.0, "Kd": 0.0005}  # trial 0: its start values
    assert set(h0["constraints"]) == {"stable", "chatter", "amp", "sat"}
    # the same objective as a built-in: PidController at that point on the core loop
    runs = [
        fair_study.evaluate({"KP": 1.5, "KI": 6500.0, "KD": 0.0005, "tau_d": 0.0}, c)
        for c in tune.tuning_cases("PidController", 1, 0)
    ]
    ref = tune.score_user(runs)
    # the native PiezoAxis and ScanReference against the Python cores: the same maths, not
    # the same compiler (measured: RMS equal to 2e-15 relative)
    assert h0["J"] == pytest.approx(ref["J"], rel=1e-9) and math.isfinite(ref["J"])
    for k, v in ref["constraints"].items():
        assert h0["constraints"][k] == pytest.approx(v, rel=1e-9, abs=1e-12), k
    assert (out / "convergence.png").stat().st_size > 1000
    # the fair report's tuning table: its row, and the constraints it was not held to
    from nanopos.experiments import fair_report

    fair = tmp_path / "fair.toml"
    fair.write_text('[tuned]\ndir = "tuned"\n')
    table = "\n".join(fair_report._tuning({"file": str(fair), "cases": []}))
    row = next(ln for ln in table.splitlines() if ln.startswith("| ForeignPid (user FMU) |"))
    assert "not evaluated (foreign FMU, no linear model): gm, pm, stable (linear loops)" in row, row
    assert "other budget" not in row and f"| {s['best']['J']:.4g} |" in row, row
    assert "| PID |" in table


def test_user_runs_fail_as_runs(foreign_c, tmp_path, fmu_dir):
    """A user FMU that aborts mid-run fails its tuning runs (the per-case child process), and
    score_user counts them against `stable`: the tuner goes on."""
    shutil.copy(foreign_c, tmp_path)
    sc = _scenario(tmp_path, "CPid.fmu", 'tune = { Kp = [0.15, 15.0, "log"] }', name="CPid")
    target = tune.user_target(sc, "CPid")
    case = {"plant": ensemble(1, 0)[0], "frequency": 50.0, "member": 0}
    ok = tune.evaluate_user(target["job"], {"Kp": 1.5}, case)
    bad = tune.evaluate_user(target["job"], {"Kp": 1.5, "mode": 1, "fail_at": 0.01}, case)
    assert ok["status"] == "ok" and bad["status"] == "failed"
    assert "SIGABRT" in bad["error"] and "CPid (CPid.fmu)" in bad["error"], bad["error"]
    sc_ = tune.score_user([ok, {**bad, "frequency": 200.0}])
    assert sc_["constraints"]["stable"] == 1.0 and not sc_["feasible"]


@pytest.mark.parametrize(
    "line, key, msg",
    [
        ("tune = { nope = [1.0, 2.0] }", "models.ForeignPid.tune.nope", "has no parameter 'nope'"),
        ("tune = { r = [1.0, 2.0] }", "models.ForeignPid.tune.r", "has no parameter 'r'"),  # an input
        ("tune = { Kp = [2.0, 1.0] }", "models.ForeignPid.tune.Kp", "low 2.0 must be below high 1.0"),
        ('tune = { Kp = [0.0, 1.0, "log"] }', "models.ForeignPid.tune.Kp", "a log range needs low > 0"),
        ('tune = { Kp = [0.1, 1.0, "ln"] }', "models.ForeignPid.tune.Kp", 'must be "log" or "linear"'),
        ("tune = { Kp = 1.0 }", "models.ForeignPid.tune.Kp", "must be [low, high]"),
        ('tune = { Kp = [0.1, "x"] }', "models.ForeignPid.tune.Kp", "finite numbers"),
        ("tune = [1.0]", "models.ForeignPid.tune", "must be a table"),
    ],
)
def test_bad_tune_tables_are_refused(foreign_py, tmp_path, line, key, msg):
    shutil.copy(foreign_py, tmp_path)
    p = _scenario(tmp_path, "ForeignPid.fmu", line)
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p)
    assert ei.value.key == key and msg in str(ei.value) and str(p) in str(ei.value), str(ei.value)


def test_an_integer_parameter_is_not_tuned(foreign_c, tmp_path):
    shutil.copy(foreign_c, tmp_path)
    p = _scenario(tmp_path, "CPid.fmu", "tune = { mode = [0.0, 3.0] }", name="CPid")
    with pytest.raises(
        ScenarioError, match=r"models.CPid.tune.mode = \[0.0, 3.0\]: CPid.mode is an FMI Integer"
    ):
        load_scenario(p)


def test_tune_calls_that_cannot_run_exit_2_with_one_line(foreign_py, tmp_path, capsys):
    shutil.copy(foreign_py, tmp_path)
    with_box = _scenario(tmp_path, "ForeignPid.fmu", f"tune = {BOX}")
    out = ["--trials", "1", "--out", str(tmp_path / "o")]
    cases = [
        (["--models", "ForeignPid", *out], "error: --models ForeignPid: not a built-in controller"),
        (
            ["--scenario", str(with_box), "--models", "Nope", *out],
            f"error: {with_box}: models = 'Nope': no [models.Nope] table; the scenario's user models: "
            "['ForeignPid']",
        ),
    ]
    for argv, start in cases:
        capsys.readouterr()
        assert tune.main(argv) == 2
        err = capsys.readouterr().err
        assert err.startswith(start) and err.count("\n") == 1, err
    no_box = _scenario(tmp_path, "ForeignPid.fmu", "")  # declared, but no tune table: not tuned
    capsys.readouterr()
    assert tune.main(["--scenario", str(no_box), "--models", "ForeignPid", *out]) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {no_box}: models.ForeignPid.tune = None: missing: the box to search"), err
    assert not (tmp_path / "o").exists()  # nothing ran, nothing written
