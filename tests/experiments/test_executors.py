"""Executors: a Dask LocalCluster of 2 worker processes and an existing cluster
(--scheduler, the FMUs shipped to the workers) give the same per-case results as
the local pool; a worker killed mid-run has its cases rerun; an interrupted run
resumes computing only the missing cases, to the same result."""

import os
import signal
from pathlib import Path

import pytest

from nanopos.experiments.campaign import run_scenario
from nanopos.experiments.runner import fmu_paths
from nanopos.experiments.scenario import check_against_fmus, load_scenario

pytestmark = [pytest.mark.fmu, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
MC_CI = ROOT / "scenarios" / "montecarlo_ci.toml"
KEYS = (
    "id",
    "status",
    "max_error_um",
    "rms_error_um",
    "mean_error_um",
    "u_rms_V",
    "u_peak_V",
    "saturation_count",
    "params",
    "drawn",
)


def _scenario(samples=None):
    sc = load_scenario(MC_CI, samples=samples)
    fmus = {m: str(p) for m, p in fmu_paths().items()}
    check_against_fmus(sc, fmus)
    return sc, fmus


def _same(a, b):
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        for k in KEYS:
            assert x.get(k) == y.get(k), (x["id"], k, x.get(k), y.get(k))  # bit-identical


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    sc, fmus = _scenario(samples=4)
    _, res, _ = run_scenario(sc, fmus, tmp_path_factory.mktemp("ref"), executor="local", jobs=2, bar=False)
    assert all(r["status"] == "ok" for r in res)
    return res


def test_dask_local_cluster_same_results(tmp_path, reference):
    sc, fmus = _scenario(samples=4)
    seen = []
    final, res, meta = run_scenario(
        sc,
        fmus,
        tmp_path,
        executor="dask",
        jobs=2,
        bar=False,
        on_executor=lambda ex: seen.append(ex.worker_pids()),
    )
    assert meta["executor"] == "dask"
    assert len(seen[0]) == 2 and os.getpid() not in seen[0]  # two worker processes
    _same(res, reference)
    assert (final / "cases.parquet").is_file()


@pytest.mark.parametrize("executor", ["dask", "local"])
def test_worker_killed_mid_run(tmp_path, reference, executor):
    sc, fmus = _scenario(samples=4)
    killed = []

    def kill_one(i, info, trace, ex):
        if not killed:
            pid = ex.worker_pids()[0]
            os.kill(pid, signal.SIGKILL)
            killed.append(pid)

    _, res, _ = run_scenario(sc, fmus, tmp_path, executor=executor, jobs=2, bar=False, on_result=kill_one)
    assert killed
    _same(res, reference)  # the lost worker's cases ran elsewhere (or on its restart), same results


def test_existing_cluster_gets_the_fmus(tmp_path, reference):
    from distributed import Client, LocalCluster

    with LocalCluster(
        n_workers=1,
        processes=True,
        threads_per_worker=1,
        dashboard_address=None,
        local_directory=str(tmp_path / "workers"),
    ) as cluster:
        sc, fmus = _scenario(samples=4)
        _, res, meta = run_scenario(
            sc, fmus, tmp_path / "out", scheduler=cluster.scheduler_address, bar=False
        )
        assert meta["scheduler"] == cluster.scheduler_address
        assert meta["jobs"] == 1  # the cluster's workers
        with Client(cluster) as c:  # the plugin's files were in the worker's own folder
            dirs = c.run(lambda dask_worker: [p.name for p in Path(dask_worker.local_directory).iterdir()])
        assert any(n.startswith("nanopos-fmus-") for names in dirs.values() for n in names)
    _same(res, reference)


@pytest.mark.parametrize("executor", ["local", "dask"])
def test_resume_computes_only_missing_cases(tmp_path, reference, executor):
    sc, fmus = _scenario(samples=4)
    n_stop = 5

    def stop(i, info, trace, ex):
        if len(done) == n_stop - 1:
            raise KeyboardInterrupt
        done.append(i)

    done = []
    with pytest.raises(KeyboardInterrupt):
        run_scenario(sc, fmus, tmp_path, executor=executor, jobs=2, bar=False, on_result=stop)
    journal = tmp_path / f".{sc.name}.resume" / "journal.jsonl"
    assert journal.is_file() and len(journal.read_text().splitlines()) == 1 + n_stop
    assert not (tmp_path / sc.name).exists()
    assert not list(tmp_path.glob(f".{sc.name}.tmp-*"))
    computed = []
    _, res, _ = run_scenario(
        sc,
        fmus,
        tmp_path,
        executor=executor,
        jobs=2,
        bar=False,
        resume=True,
        on_result=lambda i, *a: computed.append(i),
    )
    assert len(computed) == len(sc.cases) - n_stop
    _same(res, reference)
    assert not journal.parent.exists()


def test_resume_refuses_another_scenario(tmp_path):
    from nanopos.experiments.campaign import Journal, ResumeError

    Journal(tmp_path, "x", "fingerprint-a", resume=False).close()
    with pytest.raises(ResumeError, match="another version"):
        Journal(tmp_path, "x", "fingerprint-b", resume=True)


def test_cli_dask_run_equals_local(tmp_path, reference):
    from nanopos.experiments.cli import main
    from nanopos.experiments.results import read_cases_table

    assert (
        main(["run", str(MC_CI), "--samples", "4", "--executor", "dask", "--out", str(tmp_path), "--quiet"])
        == 0
    )
    rows = read_cases_table(tmp_path / "montecarlo_ci" / "cases.parquet")[0].to_pylist()
    assert [r["id"] for r in rows] == [r["id"] for r in reference]
    for r, ref in zip(rows, reference, strict=True):
        for k in ("max_error_um", "rms_error_um", "u_rms_V", "saturation_count"):
            assert r[k] == ref[k]
        assert all(r[f"param.{p}"] == v for p, v in ref["drawn"].items())


def test_traces_on_request(tmp_path):
    sc, fmus = _scenario(samples=1)
    final, res, _ = run_scenario(sc, fmus, tmp_path, jobs=2, bar=False, traces=True)
    assert sorted(p.name for p in final.glob("*.csv")) == sorted(r["csv"] for r in res)
    assert len(res) == 4


def test_failed_cases_reported_and_run_goes_on(tmp_path):
    from nanopos.experiments.cli import main
    from nanopos.experiments.results import read_cases_table

    text = MC_CI.read_text()
    a = text.index('"ctrl.model"')
    b = text.index("[montecarlo]")
    # preset 1 (the paper's GFNTSMC parameters) trips the controller's divergence guard here
    text = (
        text[:a]
        + ('"ctrl.model" = ["GfntsmcController"]\n"ctrl.preset" = [0, 1]\n"ref.frequency" = [200.0]\n\n')
        + text[b:]
    )
    p = tmp_path / "mc_fail.toml"
    p.write_text(text.replace('name = "montecarlo_ci"', 'name = "mc_fail"'))
    assert main(["run", str(p), "--samples", "2", "--out", str(tmp_path / "out"), "--quiet"]) == 3
    d = tmp_path / "out" / "mc_fail"
    rows = read_cases_table(d / "cases.parquet")[0].to_pylist()
    failed = [r for r in rows if r["status"] != "ok"]
    assert len(rows) == 4 and {r["param.ctrl.preset"] for r in failed} == {1}
    assert all(r["error"] and r["param.plant.f1"] for r in failed)
    rep = (d / "report.md").read_text()
    assert "2 failed and 0 diverged case(s)" in rep and all(f"`{r['id']}`" in rep for r in failed)
