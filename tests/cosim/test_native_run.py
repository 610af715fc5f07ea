"""The native case runner (nanopos.cosim.native_run, issue 24.1) against the master it
replaces for native FMUs: every case of a Monte-Carlo sample (4 controllers x
feedforward x 2 frequencies) gives the master's result array byte for byte and the
same metrics; the fast path was taken (not a fallback); a case that fails gets the
master's own error message."""

from pathlib import Path

import pytest

from nanopos.cosim import native_run
from nanopos.cosim.master import FmiError, cosimulate
from nanopos.experiments import case_run
from nanopos.experiments.case_run import case_context, run_one
from nanopos.experiments.runner import fmu_paths
from nanopos.experiments.scenario import check_against_fmus, load_scenario

pytestmark = pytest.mark.fmu
ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def setup(fmu_dir):
    fmus = {m: str(p) for m, p in fmu_paths(kind="native").items()}
    sc = load_scenario(ROOT / "scenarios" / "montecarlo.toml", samples=1)
    check_against_fmus(sc, fmus)
    return sc, fmus, case_context(sc)


def _args(case, fmus, ctx):
    comps = {n: (fmus[m], p) for n, (m, p) in case.components.items()}
    return (comps, ctx["connections"], 0.0, case.t_stop, ctx["step"], case.record), {
        "coupling": ctx["coupling"],
        "order": ctx["order"],
        "instance_prefix": f"{case.id}.",
    }


def test_every_case_bit_identical_to_the_master(setup):
    sc, fmus, ctx = setup
    assert len(sc.cases) == 16
    fast0, fall0 = native_run.STATS["fast"], native_run.STATS["fallback"]
    for case in sc.cases:
        a, k = _args(case, fmus, ctx)
        ref = cosimulate(*a, **k)
        new = native_run.simulate_native(*a, **k)
        assert new.dtype == ref.dtype
        assert new.tobytes() == ref.tobytes(), case.id  # bit for bit, every recorded signal
    assert native_run.STATS["fast"] - fast0 == len(sc.cases)  # the fast path ran, no fallback
    assert native_run.STATS["fallback"] == fall0


def test_run_one_metrics_identical(setup, monkeypatch):
    sc, fmus, ctx = setup
    for case in sc.cases[:8]:
        monkeypatch.setattr(case_run, "FAST_NATIVE", False)
        old, _ = run_one(ctx, case, fmus, False)
        monkeypatch.setattr(case_run, "FAST_NATIVE", True)
        new, _ = run_one(ctx, case, fmus, False)
        for d in (old, new):
            d.pop("wall_time_s"), d.pop("us_per_step")
        assert new == old


def test_a_failing_case_gets_the_masters_error(setup):
    sc, fmus, ctx = setup
    a, k = _args(sc.cases[0], fmus, ctx)
    comps = dict(a[0])
    comps["plant"] = (comps["plant"][0], dict(comps["plant"][1], f1=-1.0))
    a = (comps,) + a[1:]
    with pytest.raises(FmiError) as ref:
        cosimulate(*a, **k)
    fall0 = native_run.STATS["fallback"]
    with pytest.raises(FmiError) as new:
        native_run.simulate_native(*a, **k)
    assert str(new.value) == str(ref.value)
    assert native_run.STATS["fallback"] == fall0 + 1


def test_pythonfmu_fmus_are_not_taken(fmu_dir):
    fmus = fmu_paths(kind="pythonfmu")
    assert not native_run.native_loop_available([fmus["PidController"], fmus["PiezoAxis"]])
    nat = fmu_paths(kind="native")
    assert native_run.native_loop_available([nat["PidController"], nat["PiezoAxis"]])
