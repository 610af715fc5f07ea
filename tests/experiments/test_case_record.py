"""The typed case record of metrics.json (records.CaseRecord), the one folder-publish
helper and the one run_scenario."""

import json
from pathlib import Path

import pytest

from nanopos.experiments import check, fair_report, report
from nanopos.experiments.publish import publish, staging
from nanopos.experiments.records import CaseRecord
from nanopos.experiments.results import MetricsError, load_metrics

ROOT = Path(__file__).resolve().parents[2]
DATA = ROOT / "tests" / "data" / "metrics.json"


def test_every_case_of_a_metrics_file_reads_and_writes_back_unchanged():
    cases = json.loads(DATA.read_text())["cases"]
    for c in cases:
        out = CaseRecord.from_dict(c).to_dict()
        assert out == c and list(out) == list(c)  # same keys, same order, same values
    extra = dict(cases[0], future_key=[1, 2])
    assert CaseRecord.from_dict(extra).to_dict() == extra  # a key it does not know is kept


def test_plant_params_and_plant_set_are_two_questions():
    c = dict(json.loads(DATA.read_text())["cases"][0])
    c["params"] = {**c["params"], "plant": {"eps": 0.1}}
    c["vars"] = {**c["vars"], "plant.param_set": "bench"}
    r = CaseRecord.from_dict(c)
    assert r.plant_params == {"eps": 0.1} and r.plant_set == "bench"
    # the reports ask the record: report._plant the parameters, fair_report._plant the name
    assert report._plant(c) == {"eps": 0.1} and fair_report._plant(c) == "bench"
    assert report._ff(c) is fair_report._ff(c) is r.feedforward
    assert r.controller == ("ctrl", "GfntsmcController") and r.scan_amplitude_um == 10.0
    assert CaseRecord.from_dict({**c, "vars": {}}).plant_set == "exact"


@pytest.mark.parametrize(
    "change, key",
    [
        ({"status": "fine"}, "cases[0].status"),
        ({"max_error_um": "1.0"}, "cases[0].max_error_um"),
        ({"models": []}, "cases[0].models"),
    ],
)
def test_a_bad_case_is_named_by_key(tmp_path, change, key):
    meta = json.loads(DATA.read_text())
    meta["cases"][0].update(change)
    (tmp_path / "metrics.json").write_text(json.dumps(meta))
    with pytest.raises(MetricsError, match=key.replace("[", r"\[").replace("]", r"\]")):
        load_metrics(tmp_path)


def test_publish_replaces_only_with_a_complete_folder(tmp_path):
    final = tmp_path / "run"
    final.mkdir()
    (final / "a").write_text("earlier")
    with pytest.raises(RuntimeError), staging(final) as tmp:
        (tmp / "a").write_text("half")
        raise RuntimeError("interrupted")
    assert (final / "a").read_text() == "earlier" and not list(tmp_path.glob(".run.*"))
    with staging(final) as tmp:
        (tmp / "a").write_text("new")
        publish(tmp, final)
    assert (final / "a").read_text() == "new" and not list(tmp_path.glob(".run.*"))


def test_publish_puts_the_earlier_folder_back_when_the_rename_fails(tmp_path):
    final = tmp_path / "run"
    final.mkdir()
    (final / "a").write_text("earlier")
    with pytest.raises(FileNotFoundError):
        publish(tmp_path / ".run.tmp-gone", final)
    assert (final / "a").read_text() == "earlier"


def test_nanopos_check_runs_through_the_one_run_scenario(monkeypatch, tmp_path):
    import nanopos.experiments.campaign as campaign

    seen = {}

    def fake(sc, fmus, out_root, **kw):
        seen.update(kw)
        return Path(out_root) / "x", [], {}

    monkeypatch.setattr(campaign, "run_scenario", fake)
    monkeypatch.setattr(check, "_fmu_provenance", lambda fmus, models: {"m": 1})
    monkeypatch.setattr(check, "sha256", lambda p: "h")

    class Sc:
        path, cases = "s.toml", []

    assert check.run_scenario(Sc, {}, "pythonfmu", tmp_path, 1, False) == tmp_path / "x"
    assert seen["report"] is False and seen["traces"] is True
    assert seen["extra_meta"] == {"fmus": {"m": 1}, "scenario_sha256": "h"}


def test_a_cases_parquet_row_is_the_same_record(tmp_path):
    from nanopos.experiments.results import read_cases_table, write_cases_table

    cases = json.loads(DATA.read_text())["cases"]
    write_cases_table(tmp_path / "cases.parquet", cases)
    t, _, _ = read_cases_table(tmp_path / "cases.parquet")
    for c, row in zip(cases, t.to_pylist(), strict=True):
        a, b = CaseRecord.from_dict(c), CaseRecord.from_row(row)
        assert (b.id, b.controller, b.feedforward, b.frequency_hz, b.scan_amplitude_um, b.status) == (
            a.id,
            a.controller,
            a.feedforward,
            a.frequency_hz,
            a.scan_amplitude_um,
            a.status,
        )
        assert b.max_error_um == a.max_error_um and b.plant_params == a.plant_params
