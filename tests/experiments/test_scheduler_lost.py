"""The Dask scheduler dies mid-run.  `nanopos run --scheduler ADDR` exits 4
with one line naming the scheduler (no ClosedClientError traceback) and the finished
cases stay in the journal (what `--resume` continues from: tests/test_executors.py)."""

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.fmu, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
MC = ROOT / "scenarios" / "montecarlo.toml"


def _port():
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _wait_for(path, text, p, timeout=120):
    t0 = time.time()
    while time.time() - t0 < timeout:
        if path.is_file() and text in path.read_text():
            return
        if p.poll() is not None:
            pytest.fail(f"{p.args} ended: {path.read_text() if path.is_file() else ''}")
        time.sleep(0.2)
    pytest.fail(f"no {text!r} in {path} within {timeout} s")


def _cluster(tmp_path, env, tag=1):
    port = _port()
    addr = f"tcp://127.0.0.1:{port}"
    slog, wlog = tmp_path / f"scheduler{tag}.log", tmp_path / f"worker{tag}.log"
    sched = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "distributed.cli.dask_scheduler",
            "--host",
            "127.0.0.1",
            "--port",
            str(port),
            "--no-dashboard",
        ],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=open(slog, "w"),
        start_new_session=True,
    )
    _wait_for(slog, "Scheduler at", sched)
    worker = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "distributed.cli.dask_worker",
            addr,
            "--nworkers",
            "1",
            "--nthreads",
            "1",
            "--no-dashboard",
            "--local-directory",
            str(tmp_path / "w"),
        ],
        env=env,
        stdout=subprocess.DEVNULL,
        stderr=open(wlog, "w"),
        start_new_session=True,
    )
    _wait_for(wlog, "Registered to", worker)
    return addr, sched, worker


def _stop(*procs):
    for p in procs:
        if p.poll() is None:
            os.killpg(p.pid, signal.SIGKILL)
            p.wait(10)


def test_scheduler_killed_mid_run_one_line_exit_4(tmp_path, fmu_dir):
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"), TMPDIR=str(tmp_path))
    out = tmp_path / "out"
    addr, sched, worker = _cluster(tmp_path, env)
    try:
        cmd = [
            sys.executable,
            "-m",
            "nanopos.experiments.cli",
            "run",
            str(MC),
            "--samples",
            "60",
            "--fmus",
            "native",
            "--out",
            str(out),
            "--quiet",
            "--scheduler",
            addr,
        ]
        run = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        journal = out / ".montecarlo.resume" / "journal.jsonl"
        t_start = t0 = time.time()
        while not (journal.is_file() and len(journal.read_text().splitlines()) >= 3):
            if run.poll() is not None or time.time() - t0 > 180:
                run.kill()
                pytest.fail(f"no case done: {run.returncode} {run.stderr.read()}")
            time.sleep(0.1)
        os.killpg(sched.pid, signal.SIGKILL)
        t_kill = time.time()
        try:
            run.wait(120)  # the client's reconnect attempts (distributed's connect timeout) come first
        except subprocess.TimeoutExpired:
            run.kill()
            pytest.fail("the run did not end within 120 s of the scheduler's death")
        err = run.stderr.read()
        print(f"first cases after {t_kill - t_start:.1f} s; exit {time.time() - t_kill:.1f} s after the kill")
        assert run.returncode == 4, err
        lines = [ln for ln in err.splitlines() if ln.strip()]
        assert len(lines) == 1, err
        assert lines[0].startswith("error: the Dask scheduler " + addr) and "--resume" in lines[0]
        assert "Traceback" not in err and "ClosedClientError" not in err
        done = len(journal.read_text().splitlines()) - 1
        assert done >= 2
    finally:
        _stop(worker, sched)
