"""scenario.py split into schema, cases, [check] and [montecarlo] parts: every problem of
a file at once, each naming file, key, value and the allowed range."""

from pathlib import Path

import pytest

from nanopos.experiments.cli import main
from nanopos.experiments.scenario import ScenarioError, ScenarioErrors, load_scenario

ROOT = Path(__file__).resolve().parents[2]
GOOD = (ROOT / "scenarios" / "tracking.toml").read_text()


def _bad(tmp_path, *edits):
    text = GOOD
    for old, new in edits:
        assert old in text, old
        text = text.replace(old, new, 1)
    p = tmp_path / "bad.toml"
    p.write_text(text)
    return p


# (old text, new text, key named, value named, allowed range named), in the order the
# loader reads the tables
FIVE = [
    ("[run]", "durations = 3\n\n[run]", "durations", "3", "unknown key; allowed:"),
    (
        'model = "ScanReference"',
        'model = "NoSuchReference"',
        "components.ref.model",
        "'NoSuchReference'",
        "unknown model; one of",
    ),
    (
        '"ctrl.u -> plant.u",',
        '"ctrl.u -> plant.u", "ref.y_ref -> plant.u",',
        "connections[4]",
        "'ref.y_ref -> plant.u'",
        "is connected twice",
    ),
    ("step = 5e-5", "step = 0.0", "run.step", "0.0", "must be a number > 0"),
    ('coupling = "gauss-seidel"', 'coupling = "gauss"', "run.coupling", "'gauss'", "must be one of"),
]


def test_every_problem_of_a_file_at_once(tmp_path):
    p = _bad(tmp_path, *[(o, n) for o, n, *_ in FIVE])
    with pytest.raises(ScenarioErrors) as ei:
        load_scenario(p)
    probs = ei.value.problems
    assert [e.key for e in probs] == [k for _, _, k, _, _ in FIVE]
    for e, (_, _, key, value, allowed) in zip(probs, FIVE, strict=True):
        assert isinstance(e, ScenarioError) and e.file == str(p)
        assert f"{p}: {key} = {value}: " in str(e) and allowed in str(e), str(e)
    # a broken component is named once: the connections, record and order that name it
    # are not reported again as naming an unknown component
    assert not any("unknown component" in str(e) for e in probs)
    assert ei.value.key == "durations" and isinstance(ei.value, ScenarioError)  # the first one


def test_validate_prints_one_line_per_problem(tmp_path, capsys):
    p = _bad(tmp_path, *[(o, n) for o, n, *_ in FIVE])
    assert main(["validate", str(p)]) == 2
    lines = capsys.readouterr().err.splitlines()
    assert len(lines) == len(FIVE), lines
    for ln, (_, _, key, value, _) in zip(lines, FIVE, strict=True):
        assert ln.startswith(f"error: {p}: {key} = {value}: "), ln


def test_a_single_problem_is_a_plain_scenario_error(tmp_path):
    p = _bad(tmp_path, FIVE[3][:2])
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p)
    assert type(ei.value) is ScenarioError and ei.value.key == "run.step" and ei.value.value == 0.0


def test_the_public_names_of_scenario_stay():
    import nanopos.experiments.scenario as s

    for n in (
        "ScenarioError",
        "Scenario",
        "Case",
        "load_scenario",
        "check_against_fmus",
        "CheckSpec",
        "SignalTolerance",
        "CHECK_DEFAULTS",
        "LIMITS",
        "DISTRIBUTIONS",
        "draw_sample",
        "FMU_KINDS",
        "INT32",
        "RunSpec",
        "_case_id",
    ):
        assert hasattr(s, n), n
    from nanopos.experiments import scenario_cases, scenario_check, scenario_montecarlo, scenario_schema

    assert s.Case is scenario_cases.Case and s.CheckSpec is scenario_check.CheckSpec
    assert s.draw_sample is scenario_montecarlo.draw_sample and s.LIMITS is scenario_schema.LIMITS


def test_every_bad_draw_and_every_unknown_key_at_once(tmp_path):
    text = (ROOT / "scenarios" / "montecarlo_ci.toml").read_text()
    for old, new in (
        ('"plant.f1" = { dist = "truncnormal"', '"plant.f1" = { dist = "gaussian"'),
        (
            '"plant.zeta1" = { dist = "lognormal", sigma = 0.25 }',
            '"plant.zeta1" = { dist = "lognormal", sigma = -0.25 }',
        ),
        ("[montecarlo.draw]", '[montecarlo.draw]\n"plant.nope" = { dist = "normal", std = 1 }'),
        ("[metrics]", "[metrics]\nerrors = 1\nsaturations = 2"),
    ):
        assert old in text, old
        text = text.replace(old, new, 1)
    p = tmp_path / "mc.toml"
    p.write_text(text)
    with pytest.raises(ScenarioErrors) as ei:
        load_scenario(p)
    keys = [e.key for e in ei.value.problems]
    assert keys == [
        "metrics.errors",
        "metrics.saturations",
        "montecarlo.draw.'plant.nope'",
        "montecarlo.draw.'plant.f1'.dist",
        "montecarlo.draw.'plant.zeta1'.sigma",
    ], keys
