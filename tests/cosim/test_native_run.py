"""The native case runner (nanopos.cosim.native_run) against the master it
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


def test_restored_initial_states_give_the_masters_results(setup, monkeypatch):
    """The post-initialisation state cache: cases of two drawn plants in an order that
    mixes restored states (hits), new keys on a fresh instance beside the kept one and
    the kept instance's own first run; every result is the master's byte for byte, and
    both paths (cache on and off) were taken."""
    _, fmus, ctx = setup
    sc2 = load_scenario(ROOT / "scenarios" / "montecarlo.toml", samples=2)
    check_against_fmus(sc2, fmus)
    order = [0, 16, 1, 17, 0, 16, 5, 21, 5, 3, 19, 3]
    monkeypatch.setattr(native_run, "STATE_CACHE", True)
    h0, m0 = native_run.STATS["init_hits"], native_run.STATS["init_misses"]
    for i in order:
        a, k = _args(sc2.cases[i], fmus, ctx)
        ref = cosimulate(*a, **k)
        new = native_run.simulate_native(*a, **k)
        assert new.tobytes() == ref.tobytes(), (i, sc2.cases[i].id)
    assert native_run.STATS["init_hits"] > h0 and native_run.STATS["init_misses"] > m0
    monkeypatch.setattr(native_run, "STATE_CACHE", False)
    h1 = native_run.STATS["init_hits"]
    a, k = _args(sc2.cases[0], fmus, ctx)
    assert native_run.simulate_native(*a, **k).tobytes() == cosimulate(*a, **k).tobytes()
    assert native_run.STATS["init_hits"] == h1


def test_a_failed_case_drops_the_kept_instance(setup):
    """After a failing case (the master's error), the next good case still gives the
    master's result (the kept instance whose state is unknown was dropped)."""
    sc, fmus, ctx = setup
    a, k = _args(sc.cases[0], fmus, ctx)
    native_run.simulate_native(*a, **k)
    comps = dict(a[0])
    comps["plant"] = (comps["plant"][0], dict(comps["plant"][1], f1=-1.0))
    with pytest.raises(FmiError):
        native_run.simulate_native(comps, *a[1:], **k)
    assert native_run.simulate_native(*a, **k).tobytes() == cosimulate(*a, **k).tobytes()
