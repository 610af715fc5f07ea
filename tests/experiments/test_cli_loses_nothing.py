"""The command line loses nothing and says one line: a deeply nested
file, an input connected twice, a run whose cases all fail, a name too long for a
folder, a FIFO, a symlink loop, a full disk and a file size limit."""

import errno
import json
import os
import resource
import subprocess
import sys
from pathlib import Path

import pytest

from nanopos.experiments.cli import main

ROOT = Path(__file__).resolve().parents[2]

BASE = """
name = "small"
connections = ["ref.y_ref -> ctrl.y_ref", "ref.dy_ref -> ctrl.dy_ref", "plant.y_s -> ctrl.y_s",
               "ctrl.u -> plant.u"]
record = ["ref.y_ref", "plant.y", "ctrl.u", "plant.saturated"]

[run]
step = 5e-5
order = ["ref", "ctrl", "plant"]
periods_of = "ref.frequency"
transient_periods = 1
measure_periods = 1

[components.ref]
model = "ScanReference"
params = { frequency = 200.0, amplitude = 10.0 }

[components.ctrl]
model = "PidController"

[components.plant]
model = "PiezoAxis"

[metrics]
error = ["plant.y", "ref.y_ref"]
control = "ctrl.u"
saturation = "plant.saturated"
"""


def _write(tmp_path, text, name="s.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def _one_error_line(err):
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("error: ") and "Traceback" not in err, err
    return lines[0]


# ---- D3: nesting ------------------------------------------------------------------------
@pytest.mark.parametrize("kind", ["array", "inline_table", "dotted_table"])
def test_2000_deep_nesting_is_one_line_exit_2(tmp_path, capsys, kind):
    deep = {
        "array": "x = " + "[" * 2000 + "]" * 2000,
        "inline_table": "x = " + "{a = " * 2000 + "1" + "}" * 2000,
        "dotted_table": "[" + ".".join(["a"] * 2000) + "]\nq = 1",
    }[kind]
    p = _write(tmp_path, BASE + "\n" + deep + "\n" if kind != "dotted_table" else deep + "\n" + BASE)
    for cmd in ("validate", "run"):
        rc = main([cmd, str(p), "--out", str(tmp_path / "out")] if cmd == "run" else [cmd, str(p)])
        line = _one_error_line(capsys.readouterr().err)
        assert rc == 2 and str(p) in line and "nested" in line, line
    assert not (tmp_path / "out").exists()


def test_deep_nesting_through_the_console_script_has_no_traceback(tmp_path):
    p = _write(tmp_path, "x = " + "[" * 2000 + "]" * 2000 + "\n" + BASE)
    r = subprocess.run(
        [sys.executable, "-m", "nanopos.experiments.cli", "validate", str(p)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert r.returncode == 2 and "Traceback" not in r.stderr and len(r.stderr.splitlines()) == 1, r.stderr


# ---- D4: validate refuses what run would refuse for every case --------------------------
@pytest.mark.fmu
def test_an_input_connected_twice_is_refused_by_validate(tmp_path, capsys, fmu_dir):
    p = _write(tmp_path, BASE.replace('"ctrl.u -> plant.u"]', '"ctrl.u -> plant.u", "ref.y_ref -> plant.u"]'))
    rc = main(["validate", str(p)])
    line = _one_error_line(capsys.readouterr().err)
    assert rc == 2 and "connections[4]" in line and "plant.u is connected twice" in line, line


@pytest.mark.fmu
def test_validate_makes_the_masters_checks(tmp_path, capsys, fmu_dir):
    # an Integer output into a Real input: the names and causalities are right, the
    # master's data-flow plan refuses it in every case; validate says so first
    text = BASE.replace('"ctrl.u -> plant.u"]', '"ctrl.u -> plant.u", "plant.saturated -> ctrl.y_ref"]')
    p = _write(tmp_path, text.replace('"ref.y_ref -> ctrl.y_ref", ', ""))
    rc = main(["validate", str(p)])
    line = _one_error_line(capsys.readouterr().err)
    assert rc == 2 and "connections[3]" in line and "only Real variables" in line, line


@pytest.mark.fmu
def test_a_run_whose_cases_all_fail_keeps_the_earlier_results(tmp_path, capsys, fmu_dir):
    out = tmp_path / "results"
    good = _write(tmp_path, BASE)
    assert main(["run", str(good), "--out", str(out), "--jobs", "1", "--quiet"]) == 0
    before = (out / "small" / "metrics.json").read_bytes()
    # the same scenario, every case failing (u = KP * e overflows: the controller refuses the step)
    bad = _write(tmp_path, BASE + '\n[[sweep]]\n"ctrl.KP" = [1.7e308]\n')
    capsys.readouterr()
    assert main(["run", str(bad), "--out", str(out), "--jobs", "1", "--quiet"]) == 3
    err = capsys.readouterr().err
    assert (out / "small" / "metrics.json").read_bytes() == before
    failed = json.loads((out / "small.failed" / "metrics.json").read_text())
    assert [c["status"] for c in failed["cases"]] == ["failed"]
    assert "earlier complete results" in err and str(out / "small.failed") in err, err
    # with no earlier results the failed run is where it always was
    fresh = BASE.replace('name = "small"', 'name = "fresh"')
    bad2 = _write(tmp_path, fresh + '\n[[sweep]]\n"ctrl.KP" = [1.7e308]\n')
    assert main(["run", str(bad2), "--out", str(out), "--jobs", "1", "--quiet"]) == 3
    assert (out / "fresh" / "metrics.json").is_file() and not (out / "fresh.failed").exists()


# ---- smaller items ------------------------------------------------------------------------
def test_a_300_character_name_is_refused_by_validate(tmp_path, capsys):
    p = _write(tmp_path, BASE.replace('name = "small"', f'name = "{"n" * 300}"'))
    assert main(["validate", str(p)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "name = " in line and "300 bytes long: at most 200" in line, line


def test_a_300_character_file_stem_is_refused_too(tmp_path, capsys):
    p = _write(tmp_path, BASE.replace('name = "small"\n', ""), name="s" * 240 + ".toml")
    assert main(["validate", str(p)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "240 bytes long" in line and "give a shorter name" in line, line


def test_a_fifo_is_named_as_such_and_never_read(tmp_path):
    fifo = tmp_path / "pipe.toml"
    os.mkfifo(fifo)
    # a subprocess with a timeout: opening a FIFO for reading would block for ever
    r = subprocess.run(
        [sys.executable, "-m", "nanopos.experiments.cli", "validate", str(fifo)],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert r.returncode == 2, r.stderr
    line = _one_error_line(r.stderr)
    assert str(fifo) in line and "a FIFO (named pipe), not a scenario file" in line, line


def test_a_symlink_loop_and_a_dangling_link_are_named(tmp_path, capsys):
    a, b = tmp_path / "a.toml", tmp_path / "b.toml"
    a.symlink_to(b)
    b.symlink_to(a)
    assert main(["validate", str(a)]) == 2
    line = _one_error_line(capsys.readouterr().err)
    assert "a loop of symbolic links" in line and "no such file" not in line, line
    d = tmp_path / "dangling.toml"
    d.symlink_to(tmp_path / "gone.toml")
    assert main(["validate", str(d)]) == 2
    assert "a symbolic link to a file that does not exist" in _one_error_line(capsys.readouterr().err)
    assert main(["validate", str(tmp_path)]) == 2
    assert "a directory, not a scenario file" in _one_error_line(capsys.readouterr().err)


@pytest.mark.fmu
def test_a_full_disk_names_the_file(tmp_path, capsys, monkeypatch, fmu_dir):
    # ENOSPC comes from a write, which knows no file name: the message must still name it
    import nanopos.experiments.campaign as campaign

    def full(path, trace):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(campaign, "write_csv", full)
    p = _write(tmp_path, BASE)
    rc = main(["run", str(p), "--out", str(tmp_path / "out"), "--jobs", "1", "--quiet"])
    line = _one_error_line(capsys.readouterr().err)
    want = tmp_path / "out" / ".small.resume" / "traces" / "case.csv"
    assert rc == 2 and line == f"error: {want}: No space left on device", line
    assert not (tmp_path / "out" / "small").exists()


@pytest.mark.fmu
def test_a_file_size_limit_names_the_file(tmp_path, fmu_dir):
    # ulimit -f 448 kB: the FMU binaries (<= 0.35 MB each) extract, the 0.25 s trace of 8
    # signals (5,001 rows, about 0.8 MB) does not; Python ignores SIGXFSZ, so the write
    # raises EFBIG
    text = BASE.replace(
        'periods_of = "ref.frequency"\ntransient_periods = 1\nmeasure_periods = 1',
        "duration = 0.25\ntransient = 0.05",
    ).replace(
        '"plant.saturated"]', '"plant.saturated", "plant.y_s", "ref.dy_ref", "plant.H", "plant.v_amp"]', 1
    )
    p = _write(tmp_path, text)
    lim = 448 << 10

    def limit():
        resource.setrlimit(resource.RLIMIT_FSIZE, (lim, lim))

    r = subprocess.run(
        [
            sys.executable,
            "-m",
            "nanopos.experiments.cli",
            "run",
            str(p),
            "--out",
            str(tmp_path / "out"),
            "--jobs",
            "1",
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=300,
        cwd=ROOT,
        preexec_fn=limit,
    )
    assert r.returncode == 2, r.stderr
    line = _one_error_line(r.stderr)
    want = tmp_path / "out" / ".small.resume" / "traces" / "case.csv"
    assert line == f"error: {want}: File too large", line
