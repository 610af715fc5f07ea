"""Monte-Carlo at scale: the cases are made on demand (the submitting
process never holds the case list), the journal streams the rows of cases.parquet in
parts, the merged table equals the one written from every record at once, an
interrupted run resumes to the same table, and the native case runner's results
(state cache included) equal the master's in cases.parquet and metrics.json."""

import gc
import json
from pathlib import Path

import pyarrow.parquet as pq
import pytest

from nanopos.experiments import campaign, case_run
from nanopos.experiments.campaign import Journal, run_scenario
from nanopos.experiments.records import CaseRecord, classify
from nanopos.experiments.results import cases_table
from nanopos.experiments.runner import fmu_paths
from nanopos.experiments.scenario import Case, check_against_fmus, draw_sample, load_scenario
from nanopos.experiments.scenario_montecarlo import MonteCarloCases

ROOT = Path(__file__).resolve().parents[2]
MC_CI = ROOT / "scenarios" / "montecarlo_ci.toml"


def _live_cases() -> int:
    gc.collect()
    return sum(isinstance(o, Case) for o in gc.get_objects())


def test_the_case_list_is_never_built():
    before = _live_cases()
    sc = load_scenario(MC_CI, samples=60)
    assert isinstance(sc.cases, MonteCarloCases)
    assert len(sc.cases) == 60 * 4
    # only the sweep cases are alive after loading (every sample was drawn and checked)
    assert _live_cases() - before <= len(sc.cases.sweep_cases)
    assert len(sc.cases._draws) <= MonteCarloCases._KEEP
    assert sc.total_steps == sum(round(c.t_stop / sc.step) for c in sc.cases)
    assert _live_cases() - before <= len(sc.cases.sweep_cases)  # iterating keeps none either


def test_a_case_is_its_sample_and_sweep_case():
    sc = load_scenario(MC_CI, samples=7)
    cases = sc.cases
    n_sw = len(cases.sweep_cases)
    ids = [c.id for c in cases]
    assert len(set(ids)) == len(ids) == 7 * n_sw
    for k in (0, 5, 13, len(cases) - 1):
        c = cases[k]
        i, j = divmod(k, n_sw)
        sw = cases.sweep_cases[j]
        drawn = draw_sample(sc.montecarlo, i)
        assert c.id == f"s{i:05d}_{sw.id}" and c.sample == i and c.drawn == drawn
        for name, (model, params) in c.components.items():
            want = dict(sw.components[name][1])
            want.update({key.split(".", 1)[1]: v for key, v in drawn.items() if key.startswith(name + ".")})
            assert model == sw.components[name][0] and params == want
    assert cases[-1].id == cases[len(cases) - 1].id
    assert [c.id for c in cases[3:9]] == ids[3:9]
    with pytest.raises(IndexError):
        cases[len(cases)]


@pytest.fixture(scope="module")
def native():
    fmus = {m: str(p) for m, p in fmu_paths(kind="native").items()}
    return fmus


def _scenario(fmus, samples=3):
    sc = load_scenario(MC_CI, samples=samples)
    check_against_fmus(sc, fmus)
    return sc


def _table(folder):
    t = pq.read_table(folder / "cases.parquet")
    return t.drop(["wall_time_s"]), t.schema.metadata


@pytest.mark.fmu
def test_streamed_parts_resume_and_the_table_of_all_records(tmp_path, native, monkeypatch):
    sc = _scenario(native)
    seen = {}
    final, _, _ = run_scenario(
        sc,
        native,
        tmp_path / "a",
        jobs=1,
        bar=False,
        report=False,
        on_result=lambda i, info, trace, ex: seen.setdefault(i, info),
    )
    ref, ref_md = _table(final)
    # the table written from every record at once (the csv of the traced cases as published)
    csv = pq.read_table(final / "cases.parquet").column("csv").to_pylist()
    rows = [CaseRecord.from_dict(classify(seen[i])).to_dict() for i in range(len(sc.cases))]
    for r, c in zip(rows, csv, strict=True):
        r["csv"] = c
    assert cases_table(rows).drop(["wall_time_s"]).equals(ref)

    monkeypatch.setattr(Journal, "FLUSH", 5)  # parts of 5 cases; stop after 7 (one part + 2 in the journal)
    n_stop = 7
    done = []

    def stop(i, info, trace, ex):  # the case is journalled before on_result sees it
        if len(done) == n_stop - 1:
            raise KeyboardInterrupt
        done.append(i)

    with pytest.raises(KeyboardInterrupt):
        run_scenario(sc, native, tmp_path / "b", jobs=1, bar=False, report=False, on_result=stop)
    parts = list((tmp_path / "b" / f".{sc.name}.resume" / "parts").glob("part-*.parquet"))
    assert len(parts) == 1
    computed = []
    final_b, res_b, _ = run_scenario(
        sc,
        native,
        tmp_path / "b",
        jobs=1,
        bar=False,
        report=False,
        resume=True,
        on_result=lambda i, *a: computed.append(i),
    )
    assert len(computed) == len(sc.cases) - n_stop
    got, got_md = _table(final_b)
    assert got.equals(ref) and got_md == ref_md
    assert [r["id"] for r in res_b] == [c.id for c in sc.cases]  # the records, from the table
    assert res_b[2]["drawn"] == sc.cases[2].drawn


@pytest.mark.fmu
def test_native_runner_results_equal_the_masters(tmp_path, native, monkeypatch):
    """cases.parquet and metrics.json of the native case runner (state cache on) equal
    those of the master through fmpy, but for the wall times."""
    sc = _scenario(native, samples=2)
    monkeypatch.setattr(case_run, "FAST_NATIVE", False)
    ref, _, _ = run_scenario(sc, native, tmp_path / "ref", jobs=1, bar=False, report=False)
    monkeypatch.setattr(case_run, "FAST_NATIVE", True)
    new, _, _ = run_scenario(sc, native, tmp_path / "new", jobs=1, bar=False, report=False)
    assert _table(new)[0].equals(_table(ref)[0])

    def cases(folder):
        out = json.loads((folder / "metrics.json").read_text())["cases"]
        for c in out:
            c.pop("wall_time_s"), c.pop("us_per_step")
        return out

    assert cases(new) == cases(ref) and cases(ref)


def test_select_traced_table_is_select_traced():
    rows = [
        {"id": f"s{i // 3:05d}_c{i % 3}", "group": "mc", "status": "ok" if i % 5 else "failed"}
        | {"max_error_um": float((i * 7) % 11), "config": f"c{i % 3}", "models": {}, "params": {}}
        for i in range(30)
    ]
    assert campaign.select_traced_table(cases_table(rows)) == campaign.select_traced(rows)
