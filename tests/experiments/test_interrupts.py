"""Interrupts and filesystem failures of `nanopos run` / `report` (in subprocesses):
SIGINT / SIGTERM end every worker (pool and Dask), leave no temporary results folder
and no extracted FMU, keep earlier results and exit 130 / 143; a SIGKILL of the
parent ends its workers and the next run cleans what it left; filesystem failures
exit 2 with one line naming the path and the cause."""

import json
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from nanopos.experiments.cli import main

ROOT = Path(__file__).resolve().parents[2]
MC_CI = ROOT / "scenarios" / "montecarlo_ci.toml"


def _descendants(pid):
    kids = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                ppid = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            kids.setdefault(ppid, []).append(int(d.name))
    out, todo = [], [pid]
    while todo:
        for c in kids.get(todo.pop(), []):
            out.append(c)
            todo.append(c)
    return out


def _alive(pid):
    try:
        st = (Path("/proc") / str(pid) / "stat").read_text()
    except OSError:
        return False
    return st.rsplit(")", 1)[1].split()[0] != "Z"


def _start(tmp_path, *extra, samples=300):
    tmpdir = tmp_path / "tmp"
    tmpdir.mkdir(exist_ok=True)
    env = dict(os.environ, TMPDIR=str(tmpdir), PYTHONPATH=str(ROOT / "src"))
    cmd = [
        sys.executable,
        "-m",
        "nanopos.experiments.cli",
        "run",
        str(MC_CI),
        "--samples",
        str(samples),
        "--out",
        str(tmp_path / "out"),
        "--quiet",
        *extra,
    ]
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    journal = tmp_path / "out" / ".montecarlo_ci.resume" / "journal.jsonl"
    t0 = time.time()
    while time.time() - t0 < 120:
        if journal.is_file() and len(journal.read_text().splitlines()) >= 4:
            break
        if p.poll() is not None:
            pytest.fail(f"run ended early: {p.returncode} {p.stderr.read()}")
        time.sleep(0.2)
    else:
        p.kill()
        pytest.fail("no case finished in 120 s")
    return p, tmpdir, journal


def _earlier(tmp_path):
    d = tmp_path / "out" / "montecarlo_ci"
    d.mkdir(parents=True)
    (d / "keep.txt").write_text("earlier results")
    return d / "keep.txt"


def _wait_gone(pids, timeout=15.0):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if not any(_alive(q) for q in pids):
            return []
        time.sleep(0.2)
    return [q for q in pids if _alive(q)]


@pytest.mark.fmu
@pytest.mark.slow
@pytest.mark.parametrize("sig, rc", [(signal.SIGINT, 130), (signal.SIGTERM, 143)])
@pytest.mark.parametrize("executor", ["local", "dask"])
def test_signal_ends_everything(tmp_path, sig, rc, executor):
    keep = _earlier(tmp_path)
    p, tmpdir, journal = _start(tmp_path, "--executor", executor)
    workers = _descendants(p.pid)
    assert len(workers) >= 2
    p.send_signal(sig)
    try:
        p.wait(60)
    except subprocess.TimeoutExpired:
        p.kill()
        pytest.fail("the run did not end within 60 s of the signal")
    err = p.stderr.read()
    assert p.returncode == rc, err
    assert "--resume" in err
    assert _wait_gone(workers) == []
    assert keep.read_text() == "earlier results"
    out = tmp_path / "out"
    assert not list(out.glob(".montecarlo_ci.tmp-*"))
    assert sorted(q.name for q in tmpdir.iterdir()) == []  # no extracted FMU, no run folder
    assert journal.is_file()  # what --resume continues from


@pytest.mark.fmu
@pytest.mark.slow
@pytest.mark.parametrize("executor", ["local", "dask"])
def test_parent_killed_then_next_run_cleans(tmp_path, executor):
    keep = _earlier(tmp_path)
    p, tmpdir, journal = _start(tmp_path, "--executor", executor, samples=15)
    workers = _descendants(p.pid)
    p.send_signal(signal.SIGKILL)
    p.wait(10)
    assert _wait_gone(workers) == []  # the workers noticed the parent's loss
    assert (tmpdir / f"nanopos-{p.pid}").is_dir()  # what the SIGKILL left
    assert (tmp_path / "out" / "montecarlo_ci" / "keep.txt").is_file()
    stale = tmp_path / "out" / f".montecarlo_ci.tmp-{p.pid}"
    stale.mkdir()
    env = dict(os.environ, TMPDIR=str(tmpdir), PYTHONPATH=str(ROOT / "src"))
    n_done = len(journal.read_text().splitlines()) - 1
    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "nanopos.experiments.cli",
            "run",
            str(MC_CI),
            "--samples",
            "15",
            "--out",
            str(tmp_path / "out"),
            "--quiet",
            "--resume",
        ],
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert r.returncode == 0, r.stderr
    assert not stale.exists() and not (tmpdir / f"nanopos-{p.pid}").exists()
    assert list(tmpdir.iterdir()) == []
    assert not keep.exists()  # replaced by the complete results
    meta = json.loads((tmp_path / "out" / "montecarlo_ci" / "metrics.json").read_text())
    assert meta["montecarlo"]["n_cases"] == 60 and n_done >= 3


def test_out_is_a_file(tmp_path, capsys):
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["run", str(MC_CI), "--out", str(f), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(f) in err[0] and ("exists" in err[0] or "directory" in err[0]), err
    assert main(["run", str(MC_CI), "--out", str(f / "sub"), "--quiet"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and str(f) in err[0] and "Not a directory" in err[0], err


@pytest.fixture
def results(tmp_path):
    shutil.copy(ROOT / "tests" / "data" / "metrics.json", tmp_path / "metrics.json")
    return tmp_path


def test_report_corrupt_metrics(results, capsys):
    m = results / "metrics.json"
    m.write_text(m.read_text()[:500])
    assert main(["report", str(results)]) == 2
    err = capsys.readouterr().err
    assert str(m) in err and "not valid JSON" in err and "line" in err
    meta = json.loads((ROOT / "tests" / "data" / "metrics.json").read_text())
    del meta["cases"][3]["status"]
    m.write_text(json.dumps(meta))
    assert main(["report", str(results)]) == 2
    assert "cases[3].status" in capsys.readouterr().err
    meta = json.loads((ROOT / "tests" / "data" / "metrics.json").read_text())
    meta["cases"][0]["max_error_um"] = "big"
    m.write_text(json.dumps(meta))
    assert main(["report", str(results)]) == 2
    assert "cases[0].max_error_um" in capsys.readouterr().err


def test_report_plots_without_csvs(results, capsys):
    assert main(["report", str(results), "--plots"]) == 2
    err = capsys.readouterr().err
    assert "CSV" in err and "missing" in err and str(results) in err
