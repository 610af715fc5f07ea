"""Scenario files: every shipped file validates; malformed files exit with code 2,
name file, key and value, and leave an existing results folder untouched."""

from pathlib import Path

import pytest

from nanopos.experiments.cli import main
from nanopos.experiments.scenario import ScenarioError, check_against_fmus, load_scenario

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted((ROOT / "scenarios").glob("*.toml"))

BASE = """
name = "bad"
connections = ["ref.y_ref -> ctrl.y_ref", "ref.dy_ref -> ctrl.dy_ref", "plant.y_s -> ctrl.y_s",
               "ctrl.u -> plant.u"]
record = ["ref.y_ref", "plant.y", "ctrl.u", "plant.saturated"]

[run]
step = 5e-5
coupling = "gauss-seidel"
order = ["ref", "ctrl", "plant"]
periods_of = "ref.frequency"
transient_periods = 1
measure_periods = 1

[components.ref]
model = "ScanReference"
params = { frequency = 200.0, amplitude = 10.0 }

[components.ctrl]
model = "PidController"
params = { feedforward = false }

[components.plant]
model = "PiezoAxis"
params = { eps = 0.0 }

[metrics]
error = ["plant.y", "ref.y_ref"]
control = "ctrl.u"
saturation = "plant.saturated"

[[sweep]]
"ref.frequency" = [100.0, 200.0]
"""

# (id, text replaced, replacement, key named in the message, value named in the message)
MALFORMED = [
    (
        "unknown_controller",
        'model = "PidController"',
        'model = "FooController"',
        "components.ctrl.model",
        "'FooController'",
    ),
    ("missing_step", "step = 5e-5\n", "", "run.step", "None"),
    ("step_wrong_type", "step = 5e-5", 'step = "fast"', "run.step", "'fast'"),
    ("step_not_positive", "step = 5e-5", "step = 0.0", "run.step", "0.0"),
    ("step_negative", "step = 5e-5", "step = -5e-5", "run.step", "-5e-05"),
    (
        "negative_frequency",
        '"ref.frequency" = [100.0, 200.0]',
        '"ref.frequency" = [100.0, -25.0]',
        "components.ref.params.frequency",
        "-25.0",
    ),
    ("unknown_port", '"ctrl.u -> plant.u"', '"ctrl.uu -> plant.u"', "connections[3]", "'ctrl.uu'"),
    (
        "unknown_record_port",
        'record = ["ref.y_ref",',
        'record = ["plant.z", "ref.y_ref",',
        "record[0]",
        "'plant.z'",
    ),
    (
        "unknown_component",
        '"ctrl.u -> plant.u"',
        '"ctl.u -> plant.u"',
        "connections[3]",
        "'ctl.u -> plant.u'",
    ),
    ("bad_coupling", 'coupling = "gauss-seidel"', 'coupling = "gauss"', "run.coupling", "'gauss'"),
    ("unknown_top_key", 'name = "bad"', 'name = "bad"\ndurations = 3', "durations", "3"),
    (
        "unknown_parameter",
        "params = { eps = 0.0 }",
        "params = { epsilon = 0.1 }",
        "components.plant.params.epsilon",
        "0.1",
    ),
    (
        "parameter_wrong_type",
        "feedforward = false",
        'feedforward = "yes"',
        "components.ctrl.params.feedforward",
        "'yes'",
    ),
    (
        "plant_parameter_out_of_range",
        "params = { eps = 0.0 }",
        "params = { eps = -2.0 }",
        "components.plant.params.eps",
        "-2.0",
    ),
    (
        "empty_sweep",
        '"ref.frequency" = [100.0, 200.0]',
        '"ref.frequency" = []',
        "sweep[0].'ref.frequency'",
        "[]",
    ),
    (
        "period_not_whole_steps",
        '"ref.frequency" = [100.0, 200.0]',
        '"ref.frequency" = [30.0]',
        "components.ref.params.frequency",
        "30.0",
    ),
    (
        "order_incomplete",
        'order = ["ref", "ctrl", "plant"]',
        'order = ["ref", "ctrl"]',
        "run.order",
        "['ref', 'ctrl']",
    ),
    ("measure_periods_zero", "measure_periods = 1", "measure_periods = 0", "run.measure_periods", "0"),
    ("toml_syntax", "[run]", "[run", "(syntax)", "'toml_syntax.toml'"),
]


@pytest.mark.fmu
@pytest.mark.parametrize("path", SHIPPED, ids=[p.stem for p in SHIPPED])
def test_shipped_scenarios_validate(path, fmu_dir):
    sc = load_scenario(path)
    fmus = {p.stem: p for p in fmu_dir.glob("*.fmu")}
    check_against_fmus(sc, fmus)
    assert sc.cases and all(c.t_stop > c.t_measure >= 0 for c in sc.cases)
    models = {c.components["ctrl"][0] for c in sc.cases}
    if path.stem in ("tracking", "robustness", "tracking_mismatch"):
        assert models == {"GfntsmcController", "LhosmcController", "PpfiController", "PidController"}
    for c in sc.cases:  # whole periods: the window is a whole number of steps and periods
        if c.period is None:  # a duration scenario (settling.toml): no periods to check
            continue
        n = (c.t_stop - c.t_measure) / c.period
        assert abs(n - round(n)) < 1e-9 and round(n) >= 1


def test_expansion_of_sweeps():
    sc = load_scenario(ROOT / "scenarios" / "robustness.toml")
    groups = {}
    for c in sc.cases:
        groups.setdefault(c.group, []).append(c)
    assert sorted(groups) == ["eps", "mode"] and len(groups["eps"]) == 32 == len(groups["mode"])
    assert {c.components["plant"][1]["eps"] for c in groups["eps"]} == {0.0, 0.05, 0.1, 0.2}
    assert len({c.id for c in sc.cases}) == len(sc.cases)
    t = load_scenario(ROOT / "scenarios" / "tracking.toml")
    c = next(c for c in t.cases if c.vars["ref.frequency"] == 200.0)
    # 200 Hz: 2 periods < 40 ms min transient -> 8 whole periods of transient, 3 measured
    assert c.t_measure == pytest.approx(0.040) and c.t_stop == pytest.approx(0.055)
    assert c.components["ref"][1]["waveform"] == 0  # "triangle" -> its Integer code


@pytest.mark.fmu
@pytest.mark.parametrize("name, old, new, key, value", MALFORMED, ids=[m[0] for m in MALFORMED])
def test_malformed_exit_2_name_file_key_value_and_keep_results(
    tmp_path, capsys, fmu_dir, name, old, new, key, value
):
    assert old in BASE
    path = tmp_path / f"{name}.toml"
    path.write_text(BASE.replace(old, new, 1))
    out = tmp_path / "results"
    for stem in ("bad", name):  # an earlier run's results must survive
        (out / stem).mkdir(parents=True)
        (out / stem / "metrics.json").write_text("earlier results\n")
    before = sorted(p.relative_to(out) for p in out.rglob("*"))
    rc = main(["run", str(path), "--out", str(out), "--quiet"])
    err = capsys.readouterr().err
    assert rc == 2, err
    assert str(path) in err and key in err and value in err, err
    assert sorted(p.relative_to(out) for p in out.rglob("*")) == before
    assert (out / "bad" / "metrics.json").read_text() == "earlier results\n"


def test_valid_base_is_valid(tmp_path, fmu_dir):
    # the malformed files differ from this one by one edit each
    path = tmp_path / "ok.toml"
    path.write_text(BASE)
    sc = load_scenario(path)
    check_against_fmus(sc, {p.stem: p for p in fmu_dir.glob("*.fmu")})
    assert len(sc.cases) == 2


def test_scenario_error_carries_file_key_value(tmp_path):
    path = tmp_path / "x.toml"
    path.write_text(BASE.replace("step = 5e-5", "step = -1.0"))
    with pytest.raises(ScenarioError) as ei:
        load_scenario(path)
    assert (ei.value.file, ei.value.key, ei.value.value) == (str(path), "run.step", -1.0)


@pytest.mark.fmu
def test_console_script_runs_and_exits_2(tmp_path, fmu_dir):
    import subprocess
    import sys

    path = tmp_path / "bad.toml"
    path.write_text(BASE.replace("step = 5e-5", "step = 0"))
    p = subprocess.run(
        [sys.executable, "-m", "nanopos.experiments.cli", "run", str(path), "--out", str(tmp_path / "r")],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert p.returncode == 2 and "run.step" in p.stderr
    assert not (tmp_path / "r").exists()


@pytest.mark.fmu
@pytest.mark.slow
def test_run_writes_results_folder(tmp_path, fmu_dir):
    # a 2-case run end to end: CSVs, metrics.json, plots, report; replaces old results
    import json

    path = tmp_path / "mini.toml"
    path.write_text(BASE.replace('name = "bad"', 'name = "mini"'))
    out = tmp_path / "results"
    (out / "mini").mkdir(parents=True)
    (out / "mini" / "stale.txt").write_text("old")
    assert main(["run", str(path), "--out", str(out), "--jobs", "2", "--quiet"]) == 0
    d = out / "mini"
    meta = json.loads((d / "metrics.json").read_text())
    assert len(meta["cases"]) == 2 and all(c["status"] == "ok" for c in meta["cases"])
    for c in meta["cases"]:
        assert (d / c["csv"]).is_file() and 0 < c["rms_error_um"] < c["max_error_um"] < 20
    assert (d / "report.md").is_file() and (d / "fig5_tracking.png").is_file()
    assert not (d / "stale.txt").exists()
    assert [p.name for p in out.iterdir()] == ["mini"]  # no temp folders left


@pytest.mark.fmu
def test_failed_case_is_reported_and_exit_3(tmp_path, fmu_dir):
    # a PID gain that makes u = KP*e overflow once the error passes about 1 V: the
    # controller refuses that step with fmi2Discard (it never outputs inf); the case is
    # recorded as failed with the FMU's message, the run goes on
    import json

    text = BASE.replace('name = "bad"', 'name = "failing"').replace(
        '"ref.frequency" = [100.0, 200.0]', '"ctrl.KP" = [1.7e308]'
    )
    path = tmp_path / "failing.toml"
    path.write_text(text)
    out = tmp_path / "results"
    assert main(["run", str(path), "--out", str(out), "--jobs", "1", "--quiet"]) == 3
    meta = json.loads((out / "failing" / "metrics.json").read_text())
    (case,) = meta["cases"]
    assert case["status"] == "failed"
    assert "(PidController.fmu)" in case["error"] and ".ctrl'" in case["error"]
    assert "fmi2DoStep" in case["error"] and "output u would be -inf" in case["error"]
    assert "failed" in (out / "failing" / "report.md").read_text()


def test_case_ids_keep_the_sign_of_an_exponent():
    from nanopos.experiments.scenario import _case_id

    assert _case_id("", {"ctrl.KP": 1.7e308}) == "KP1.7e308"
    assert _case_id("", {"ctrl.KP": 1.7e-308}) == "KP1.7e-308"
    assert _case_id("g", {"ctrl.model": "PidController", "ref.frequency": 50.0}) == "g_pid_frequency50"
