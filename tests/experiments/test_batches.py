"""Cases travel in batches sized from the measured per-case cost, and a
Dask worker runs native FMUs on the native case runner (the compiled loop is shipped
with the FMUs) with the local results, bit for bit."""

from pathlib import Path

import pytest

from nanopos.experiments.case_run import case_context
from nanopos.experiments.executors import Batches, DaskExecutor, LocalPool
from nanopos.experiments.runner import fmu_paths
from nanopos.experiments.scenario import check_against_fmus, load_scenario

ROOT = Path(__file__).resolve().parents[2]


def _drain(b):
    sizes, seen = [], []
    while True:
        x = b.next()
        if not x:
            return sizes, seen
        sizes.append(len(x))
        seen += [i for i, _ in x]


def test_batch_sizes_follow_the_measured_cost():
    b = Batches({i: None for i in range(10_000)}, workers=2)
    assert len(b.next()) == 1  # nothing measured yet: one case
    b.observe(1, 0.002)  # 2 ms per case: 0.5 s of work is 250 cases
    sizes, seen = _drain(b)
    assert sizes[0] == 250 and max(sizes) == 250
    assert sizes[-1] == 1 and sizes == sorted(sizes, reverse=True)  # shorter towards the end
    assert seen == list(range(1, 10_000))  # every case once, in order
    slow = Batches({i: None for i in range(100)}, workers=2)
    slow.next()
    slow.observe(1, 0.3)  # a pythonfmu-sized case: alone
    assert {len(slow.next()) for _ in range(5)} == {1}
    cheap = Batches({i: None for i in range(100_000)}, workers=64)
    cheap.next()
    cheap.observe(1, 1e-5)
    assert len(cheap.next()) == Batches.MAX_SIZE
    one = Batches({i: None for i in range(10)}, workers=2, target_s=0)  # batch_s = 0: today's tasks
    one.next()
    one.observe(1, 0.002)
    assert _drain(one)[0] == [1] * 9


def _worker_stats():
    from nanopos.cosim import native_run

    return dict(native_run.STATS)


@pytest.mark.fmu
@pytest.mark.slow
def test_dask_worker_runs_native_cases_on_the_case_runner(fmu_dir):
    fmus = {m: str(p) for m, p in fmu_paths(kind="native").items()}
    sc = load_scenario(ROOT / "scenarios" / "montecarlo.toml", samples=1)
    check_against_fmus(sc, fmus)
    ctx, cases = case_context(sc), dict(enumerate(sc.cases))
    local, remote = {}, {}
    LocalPool(fmus, 1).run(ctx, cases, False, lambda i, info, tr: local.__setitem__(i, info))
    ex = DaskExecutor(fmus, jobs=1)
    try:
        ex.run(ctx, cases, False, lambda i, info, tr: remote.__setitem__(i, info))
        stats = list(ex.client.run(_worker_stats).values())
    finally:
        ex.close()
    assert stats[0]["fast"] == len(cases) and stats[0]["fallback"] == 0
    for i in cases:
        a, b = dict(local[i]), dict(remote[i])
        for d in (a, b):
            d.pop("wall_time_s"), d.pop("us_per_step")
        assert a == b, i
