"""SIGINT sent to the `nanopos run` pid alone (a supervisor's `kill -INT`,
not the terminal's process group) ends a local-pool run within 2 s, every time: exit
130, the --resume message, no process left, no temporary folder, the journal kept.
Repeated, since the failure it guards against was intermittent (1 run in 5)."""

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.fmu, pytest.mark.slow]

ROOT = Path(__file__).resolve().parents[2]
MC = ROOT / "scenarios" / "montecarlo.toml"
REPEATS = 3
SAMPLES = {"native": 100, "pythonfmu": 30}  # runs that last well beyond the signal
LIMIT_S = 2.0  # the bound (the watchdog fires at cli.DEADLINE_S = 1.2 s)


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


@pytest.mark.parametrize("kind", ["native", "pythonfmu"])
def test_sigint_to_the_pid_ends_the_run_within_2_s(tmp_path, fmu_dir, kind):
    times = []
    for r in range(REPEATS):
        tmpdir = tmp_path / f"tmp{r}"
        tmpdir.mkdir()
        out = tmp_path / f"out{r}"
        env = dict(os.environ, TMPDIR=str(tmpdir), PYTHONPATH=str(ROOT / "src"))
        cmd = [
            sys.executable,
            "-m",
            "nanopos.experiments.cli",
            "run",
            str(MC),
            "--samples",
            str(SAMPLES[kind]),
            "--fmus",
            kind,
            "--out",
            str(out),
            "--quiet",
            "--jobs",
            "2",
        ]
        p = subprocess.Popen(
            cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True
        )  # its own group: the signal reaches the pid alone
        journal = out / ".montecarlo.resume" / "journal.jsonl"
        t0 = time.time()
        while time.time() - t0 < 180:
            if journal.is_file() and len(journal.read_text().splitlines()) >= 2 + r:
                break
            if p.poll() is not None:
                pytest.fail(f"run ended early: {p.returncode} {p.stderr.read()}")
            time.sleep(0.1)
        else:
            p.kill()
            pytest.fail("no case finished in 180 s")
        workers = _descendants(p.pid)
        assert len(workers) >= 2
        t_sig = time.monotonic()
        os.kill(p.pid, signal.SIGINT)
        try:
            p.wait(30)
        except subprocess.TimeoutExpired:
            p.kill()
            pytest.fail("the run did not end within 30 s of SIGINT")
        times.append(time.monotonic() - t_sig)
        err = p.stderr.read()
        assert p.returncode == 130, err
        assert "--resume" in err and "Traceback" not in err, err
        deadline = time.monotonic() + 2.0  # reaped by init once the parent is gone
        while any(_alive(q) for q in workers) and time.monotonic() < deadline:
            time.sleep(0.05)
        assert [q for q in workers if _alive(q)] == []
        assert not list(out.glob(".montecarlo.tmp-*"))
        assert list(tmpdir.iterdir()) == []
        assert journal.is_file()
    print(f"{kind}: SIGINT to exit {', '.join(f'{t:.2f}' for t in times)} s")
    assert max(times) <= LIMIT_S, times
