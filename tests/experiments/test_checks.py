"""``nanopos check``: runs against stored reference runs.

* the shipped checks of the experiments (checks/tracking and checks/robustness,
  the full experiments, marked slow) hold for the current FMUs;
* a PID with KP x 1.05 fails, and the output and the JUnit file name the signals and
  times that an independent comparison of the two CSVs finds;
* a per-signal tolerance just above the measured deviation makes it pass (just below
  fails); a time-shift allowance of one step passes a signal delayed by one step;
* bad input exits with 2 and says what is wrong;
* a run with the native FMUs (build/fmus/native) against a pythonfmu reference, with
  the shipped tolerance (docs/check.md), when the native FMUs are built.
"""

from __future__ import annotations

import json
import re
import shutil
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from nanopos.experiments.check import compare_signal
from nanopos.experiments.cli import main
from nanopos.experiments.results import read_csv, write_csv
from nanopos.experiments.scenario import SignalTolerance

pytestmark = pytest.mark.fmu
ROOT = Path(__file__).resolve().parents[2]

PID = """
name = "pidcheck"
connections = ["ref.y_ref -> ctrl.y_ref", "ref.dy_ref -> ctrl.dy_ref", "plant.y_s -> ctrl.y_s",
               "ctrl.u -> plant.u"]
record = ["ref.y_ref", "plant.y", "ctrl.u"]

[run]
step = 5e-5
order = ["ref", "ctrl", "plant"]
duration = 0.005

[components.ref]
model = "ScanReference"
params = {{ frequency = 200.0, amplitude = 10.0 }}

[components.ctrl]
model = "PidController"
params = {{ KP = {kp!r} }}

[components.plant]
model = "PiezoAxis"

[metrics]
error = ["plant.y", "ref.y_ref"]
control = "ctrl.u"

[check]
{check}
"""
KP = 1.5  # PidController's default
SIGNALS = ["ref.y_ref", "plant.y", "ctrl.u"]
TOL = 1e-9  # the defaults: abs 1e-9 + rel 1e-9 x |reference|


def _scenario(folder: Path, kp=KP, check="", name="pidcheck.toml") -> Path:
    p = folder / name
    p.write_text(PID.format(kp=kp, check=check))
    return p


def _check(*args, capsys=None):
    rc = main(["check", *map(str, args), "--jobs", "1", "--quiet"])
    out = capsys.readouterr() if capsys is not None else None
    return rc, out


@pytest.fixture(scope="module")
def ref(tmp_path_factory, fmu_dir):
    """A reference run of the PID case at its default KP (and the results it came from)."""
    d = tmp_path_factory.mktemp("pidref")
    sc = _scenario(d)
    rc = main(
        [
            "check",
            str(sc),
            "--reference",
            str(d / "ref"),
            "--update",
            "--out",
            str(d / "res"),
            "--jobs",
            "1",
            "--quiet",
        ]
    )
    assert rc == 0
    return d / "ref"


def _deviations(run_csv, ref_csv):
    """Independent of check.py: per signal the first and the worst sample out of the
    default tolerance (time, diff)."""
    a, b = read_csv(run_csv), read_csv(ref_csv)
    out = {}
    for s in SIGNALS:
        d = a[s] - b[s]
        bad = np.abs(d) > TOL + TOL * np.abs(b[s])
        if bad.any():
            first = int(np.flatnonzero(bad)[0])
            worst = int(np.argmax(np.abs(d) / (TOL + TOL * np.abs(b[s]))))
            out[s] = (
                float(b["time"][first]),
                float(b["time"][worst]),
                float(d[worst]),
                float(np.max(np.abs(d))),
            )
    return out


# ---- the comparison of one signal ---------------------------------------------------------
def test_compare_signal_tolerance_edges_nan_and_shift():
    t = np.arange(6) * 1e-3
    r = np.array([0.0, 1.0, 2.0, 3.0, 2.0, 1.0])
    tol = SignalTolerance(0.25, 0.125, 0)  # binary fractions: the equality below is exact
    # |x - r| <= abs + rel |r| holds at equality (2 + 0.5 at r = 2: bound 0.5)
    ok = compare_signal("s", t, r + np.array([0, 0, 0.5, 0, 0, 0]), r, tol)
    assert ok.ok and ok.n_out == 0
    bad = compare_signal("s", t, r + np.array([0, 0, 0.5 + 2.0**-20, 0, 0, 0.875]), r, tol)
    assert not bad.ok and bad.n_out == 2 and bad.t_first == pytest.approx(2e-3)
    assert bad.t == pytest.approx(5e-3) and bad.diff == 0.875  # the larger excess
    nan = compare_signal("s", t, np.where(t == 3e-3, np.nan, r), r, tol)
    assert not nan.ok and nan.n_out == 1 and nan.t == pytest.approx(3e-3)
    # one step late: out without a shift allowance, in with shift_steps = 1 (not at t0:
    # x_0 = r_0 holds anyway)
    late = np.concatenate([[r[0]], r[:-1]])
    assert not compare_signal("s", t, late, r, tol).ok
    one = compare_signal("s", t, late, r, SignalTolerance(0.25, 0.125, 1))
    assert one.ok
    # two steps late needs 2
    late2 = np.concatenate([r[:2], r[:-2]])
    assert not compare_signal("s", t, late2, r, SignalTolerance(0.25, 0.125, 1)).ok
    assert compare_signal("s", t, late2, r, SignalTolerance(0.25, 0.125, 2)).ok


# ---- pass, fail, pass again -------------------------------------------------------------
def test_same_run_passes_with_junit(ref, tmp_path, capsys):
    sc = _scenario(tmp_path)
    junit = tmp_path / "check.xml"
    rc, out = _check(sc, "--reference", ref, "--out", tmp_path / "res", "--junit", junit, capsys=capsys)
    assert rc == 0, out.out + out.err
    assert re.search(r"^PASS case: 3 signals, 2 metrics", out.out, re.M)
    assert "1 of 1 cases hold, 0 fail" in out.out
    suite = ET.parse(junit).getroot().find("testsuite")
    assert suite.get("tests") == "1" and suite.get("failures") == "0"
    (tc,) = suite.findall("testcase")
    assert tc.get("name") == "case" and tc.find("failure") is None
    md = (tmp_path / "res" / "pidcheck" / "check.md").read_text()
    assert "1 of 1 cases hold, 0 fail" in md and "| case | ctrl.u |" in md


def test_kp_times_1_05_fails_naming_signal_and_time(ref, tmp_path, capsys):
    sc = _scenario(tmp_path, kp=KP * 1.05)
    junit = tmp_path / "check.xml"
    rc, out = _check(sc, "--reference", ref, "--out", tmp_path / "res", "--junit", junit, capsys=capsys)
    assert rc == 1, out.out + out.err
    run_dir = tmp_path / "res" / "pidcheck"
    dev = _deviations(run_dir / "case.csv", ref / "case.csv")
    # the reference input is unchanged; the command and the output move
    assert set(dev) == {"plant.y", "ctrl.u"}
    line = next(x for x in out.out.splitlines() if x.startswith("FAIL case: "))
    junit_case = ET.parse(junit).getroot().find("testsuite").find("testcase")
    fail = junit_case.find("failure")
    assert fail is not None
    md = (run_dir / "check.md").read_text()
    for s, (t_first, t_worst, d, _) in dev.items():
        expect = f"{s} at t = {t_worst:.6g} s:"
        assert expect in fail.text and expect in md
        assert f"diff {d:+.3g} > tolerance" in fail.text
        assert f"the first at t = {t_first:.6g} s" in fail.text
    # the one-line verdict and the failure message lead with the first failing signal
    first = f"plant.y at t = {dev['plant.y'][1]:.6g} s:"
    assert line.startswith(f"FAIL case: {first}") and re.search(r"\(\+\d+ more\)$", line)
    assert fail.get("message").startswith(first)
    assert "0 of 1 cases hold, 1 fail" in md and "**FAIL**" in md and "![case](check/case.png)" in md
    assert (run_dir / "check" / "case.png").stat().st_size > 10_000


def _run_deviation(ref, tmp_path):
    """The KP x 1.05 run's largest |diff| per signal and its metric ratios."""
    sc = _scenario(tmp_path, kp=KP * 1.05)
    assert _check(sc, "--reference", ref, "--out", tmp_path / "res0")[0] == 1
    run_dir = tmp_path / "res0" / "pidcheck"
    dev = _deviations(run_dir / "case.csv", ref / "case.csv")
    run_m = json.loads((run_dir / "metrics.json").read_text())["cases"][0]
    ref_m = json.loads((ref / "metrics.json").read_text())["cases"][0]["metrics"]
    ratios = {m: float(run_m[m] / ref_m[m]) for m in ("max_error_um", "rms_error_um")}
    return dev, ratios


def test_tolerance_just_above_the_deviation_passes_just_below_fails(ref, tmp_path, capsys):
    dev, ratios = _run_deviation(ref, tmp_path)
    factors = "\n".join(f"{m} = {max(1.0, r * 1.001)!r}" for m, r in ratios.items())

    def table(scale_u):
        return (
            f'[check.signal."plant.y"]\nabs = {dev["plant.y"][3] * 1.01!r}\nrel = 0.0\n'
            f'[check.signal."ctrl.u"]\nabs = {dev["ctrl.u"][3] * scale_u!r}\nrel = 0.0\n'
            f"[check.metrics]\n{factors}\n"
        )

    sc = _scenario(tmp_path, kp=KP * 1.05, check=table(1.01))
    capsys.readouterr()
    rc, out = _check(sc, "--reference", ref, "--out", tmp_path / "res", capsys=capsys)
    assert rc == 0, out.out + out.err
    sc = _scenario(tmp_path, kp=KP * 1.05, check=table(0.99))
    rc, out = _check(sc, "--reference", ref, "--out", tmp_path / "res", capsys=capsys)
    assert rc == 1 and "FAIL case: ctrl.u at t = " in out.out and "plant.y at" not in out.out


def test_metric_factor(ref, tmp_path, capsys):
    """Sample tolerances wide open, the MAX error's factor decides."""
    dev, ratios = _run_deviation(ref, tmp_path)
    r = ratios["max_error_um"]
    assert abs(r - 1.0) > 1e-3  # KP x 1.05 moves the MAX error measurably
    wide = "abs = 1.0\nrel = 0.0\n[check.metrics]\n"
    sc = _scenario(tmp_path, kp=KP * 1.05, check=wide + f"max_error_um = {max(r, 1 / r) * 1.001!r}\n")
    capsys.readouterr()
    rc, out = _check(sc, "--reference", ref, "--out", tmp_path / "res", capsys=capsys)
    assert rc == 0, out.out + out.err
    if r > 1.0:
        sc = _scenario(tmp_path, kp=KP * 1.05, check=wide + f"max_error_um = {r * 0.999!r}\n")
        rc, out = _check(sc, "--reference", ref, "--out", tmp_path / "res", capsys=capsys)
        assert rc == 1 and "FAIL case: max_error_um " in out.out and f"x{r:.4g} > allowed" in out.out
    else:  # a smaller error passes a factor below 1 only when it shrank that much
        sc = _scenario(tmp_path, kp=KP * 1.05, check=wide + f"max_error_um = {r * 0.999!r}\n")
        rc, out = _check(sc, "--reference", ref, "--out", tmp_path / "res", capsys=capsys)
        assert rc == 1 and "FAIL case: max_error_um " in out.out


def _shifted_results(ref, folder: Path, signal: str, steps: int) -> Path:
    """A results folder equal to the reference except ``signal`` delayed by ``steps``."""
    folder.mkdir()
    meta = json.loads((ref / "metrics.json").read_text())
    a = read_csv(ref / "case.csv")
    a[signal] = np.concatenate([np.full(steps, a[signal][0]), a[signal][:-steps]])
    write_csv(folder / "case.csv", a)
    (folder / "metrics.json").write_text(json.dumps(meta))
    return folder


def test_time_shift_allowance(ref, tmp_path, capsys):
    res = _shifted_results(ref, tmp_path / "late", "ref.y_ref", 1)
    sc = _scenario(tmp_path)
    rc, out = _check(sc, "--reference", ref, "--results", res, capsys=capsys)
    assert rc == 1 and "FAIL case: ref.y_ref at t = " in out.out
    sc = _scenario(tmp_path, check='[check.signal."ref.y_ref"]\nshift_steps = 1\n')
    rc, out = _check(sc, "--reference", ref, "--results", res, capsys=capsys)
    assert rc == 0, out.out + out.err
    # two steps late is not within one
    res2 = _shifted_results(ref, tmp_path / "later", "ref.y_ref", 2)
    rc, out = _check(sc, "--reference", ref, "--results", res2, capsys=capsys)
    assert rc == 1 and "best within +/-1 steps" in out.out


def test_missing_and_new_cases_fail(ref, tmp_path, capsys):
    res = _shifted_results(ref, tmp_path / "renamed", "ref.y_ref", 1)
    meta = json.loads((res / "metrics.json").read_text())
    meta["cases"][0]["id"] = "other"
    (res / "metrics.json").write_text(json.dumps(meta))
    rc, out = _check(_scenario(tmp_path), "--reference", ref, "--results", res, capsys=capsys)
    assert rc == 1
    assert "FAIL case: the run has no case case" in out.out
    assert "FAIL other: no reference for this case" in out.out
    # a case that failed to run fails its check with the run's error
    meta["cases"][0].update(id="case", status="failed", error="FmiError: doStep returned fmi2Discard")
    (res / "metrics.json").write_text(json.dumps(meta))
    rc, out = _check(_scenario(tmp_path), "--reference", ref, "--results", res, capsys=capsys)
    assert rc == 1
    assert "FAIL case: the case failed to run: FmiError: doStep returned fmi2Discard" in out.out


# ---- bad input ----------------------------------------------------------------------------
@pytest.mark.parametrize(
    "what, check, extra, message",
    [
        ("no reference", "", ["--reference", "{tmp}/nothing"], "no metrics.json"),
        ("no results", "", ["--reference", "{ref}", "--results", "{tmp}/nothing"], "--results"),
        ("unknown key", "tolerance = 1.0", ["--reference", "{ref}"], "check.tolerance"),
        ("negative abs", "abs = -1e-9", ["--reference", "{ref}"], "check.abs = -1e-09"),
        (
            "shift not an integer",
            '[check.signal."plant.y"]\nshift_steps = 1.5',
            ["--reference", "{ref}"],
            'check.signal."plant.y".shift_steps = 1.5',
        ),
        ("signal not recorded", 'signals = ["plant.H"]', ["--reference", "{ref}"], "check.signals[0]"),
        (
            "metric unknown",
            "[check.metrics]\nmean_error_um = 1.1",
            ["--reference", "{ref}"],
            "check.metrics.mean_error_um",
        ),
        ("bad fmus kind", "", ["--reference", "{ref}", "--fmus", "wasm"], "--fmus 'wasm'"),
        ("jobs", "", ["--reference", "{ref}", "--jobs", "0"], "--jobs = 0"),
    ],
)
def test_bad_input_exits_2(ref, tmp_path, capsys, what, check, extra, message):
    sc = _scenario(tmp_path, check=check)
    args = [a.format(tmp=tmp_path, ref=ref) for a in extra]
    rc = main(
        ["check", str(sc), *args, "--out", str(tmp_path / "res"), "--quiet"]
        + ([] if "--jobs" in args else ["--jobs", "1"])
    )
    err = capsys.readouterr().err
    assert rc == 2, what
    assert err.startswith("error: ") and message in err, err
    assert not (tmp_path / "res").exists()  # nothing ran


def test_missing_reference_option_exits_2(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["check", str(_scenario(tmp_path))])
    assert exc.value.code == 2 and "--reference" in capsys.readouterr().err


def test_reference_of_another_scenario_or_signal_is_bad_input(ref, tmp_path, capsys):
    other = _scenario(tmp_path, name="x.toml")
    other.write_text(other.read_text().replace('name = "pidcheck"', 'name = "other"'))
    rc = main(["check", str(other), "--reference", str(ref), "--quiet"])
    assert rc == 2 and "made from scenario 'pidcheck', not 'other'" in capsys.readouterr().err
    # [check] signals asks for a signal the reference did not store
    thin = tmp_path / "thin"
    shutil.copytree(ref, thin)
    a = read_csv(thin / "case.csv")
    write_csv(thin / "case.csv", a[["time", "plant.y"]])
    rc = main(
        ["check", str(_scenario(tmp_path, check='signals = ["ctrl.u"]')), "--reference", str(thin), "--quiet"]
    )
    assert rc == 2 and "has no signal 'ctrl.u'" in capsys.readouterr().err


@pytest.mark.parametrize("damage", ["truncated row", "not numbers", "no time column"])
def test_damaged_reference_csv_is_bad_input(ref, tmp_path, capsys, damage):
    bad = tmp_path / "bad"
    shutil.copytree(ref, bad)
    lines = (bad / "case.csv").read_text().splitlines()
    if damage == "truncated row":
        lines[5] = lines[5].rsplit(",", 1)[0]
    elif damage == "not numbers":
        lines[5] = "a,b,c,d"
    else:
        lines[0] = lines[0].replace('"time"', '"t"')
    (bad / "case.csv").write_text("\n".join(lines) + "\n")
    res = ref.parent / "res" / "pidcheck"
    rc = main(["check", str(_scenario(tmp_path)), "--reference", str(bad), "--results", str(res)])
    err = capsys.readouterr().err
    assert rc == 2 and f"{bad / 'case.csv'}:" in err, err


def test_update_refuses_a_failed_run(tmp_path, capsys, fmu_dir):
    res = tmp_path / "res" / "pidcheck"
    res.mkdir(parents=True)
    (res / "metrics.json").write_text(
        json.dumps({"cases": [{"id": "case", "status": "failed", "error": "FmiError: boom"}]})
    )
    rc = main(
        [
            "check",
            str(_scenario(tmp_path)),
            "--reference",
            str(tmp_path / "ref"),
            "--update",
            "--results",
            str(res),
        ]
    )
    assert rc == 2 and "failed to run" in capsys.readouterr().err and not (tmp_path / "ref").exists()


def test_reference_provenance(ref):
    meta = json.loads((ref / "metrics.json").read_text())
    prov = meta["reference"]
    assert prov["tool"]["nanopos"] and prov["scenario_sha256"]
    assert set(prov["fmus"]) == {"ScanReference", "PidController", "PiezoAxis"}
    assert all(len(f["sha256"]) == 64 and f["kind"] == "pythonfmu" for f in prov["fmus"].values())
    assert meta["cases"][0]["signals"] == SIGNALS
    # the CSV keeps every double: %.17g reads back to the run's values exactly
    res = ref.parent / "res" / "pidcheck" / "case.csv"
    a, b = read_csv(res), read_csv(ref / "case.csv")
    assert all(np.array_equal(a[n], b[n]) for n in b.dtype.names)


# ---- the shipped checks ----------------------------------------------------------------------


@pytest.mark.slow
@pytest.mark.parametrize("name", ["tracking", "robustness"])
def test_shipped_experiment_checks(fmu_dir, tmp_path, capsys, name):
    rc = main(
        [
            "check",
            str(ROOT / "scenarios" / f"{name}.toml"),
            "--reference",
            str(ROOT / "checks" / name),
            "--out",
            str(tmp_path),
            "--jobs",
            "2",
            "--quiet",
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0, out
    n = len(json.loads((ROOT / "checks" / name / "metrics.json").read_text())["cases"])
    assert f"{n} of {n} cases hold" in out


# ---- native FMUs against a pythonfmu reference -------------------------------------------
NATIVE = ROOT / "build" / "fmus" / "native"


def test_native_run_against_pythonfmu_reference(fmu_dir, tmp_path, capsys):
    """The shipped tolerance of checks/tracking200.toml (abs 1e-9, rel 0) holds for the native
    twins against the pythonfmu reference: they compute the same arithmetic up to libm's last
    bits (measured: <= 1.1e-13 in y and u over these 100 steps, docs/check.md)."""
    if not NATIVE.is_dir():
        pytest.skip(f"no native FMUs: {NATIVE} does not exist (built on the native branch)")
    have = {p.stem for p in NATIVE.glob("*.fmu")}
    need = {"ScanReference", "PiezoAxis"}
    ctrls = [
        m for m in ("GfntsmcController", "LhosmcController", "PpfiController", "PidController") if m in have
    ]
    if not need <= have or not ctrls:
        pytest.skip(f"{NATIVE} lacks {sorted(need - have) or 'every controller'} (has {sorted(have)})")
    sc_file = ROOT / "checks" / "tracking200.toml"
    ref = ROOT / "checks" / "tracking200"
    if len(ctrls) < 4:  # the native controllers there are: a pythonfmu reference of those cases
        text = sc_file.read_text()
        sweeps = "".join(
            f'\n[[sweep]]\ngroup = "{"paper" if m == "GfntsmcController" else "baseline"}"\n'
            f'"ctrl.model" = ["{m}"]\n'
            f'"ctrl.feedforward" = [{str(m == "GfntsmcController").lower()}]\n'
            for m in ctrls
        )
        head, tail = text.split("[[sweep]]", 1)
        sc_file = tmp_path / "tracking200.toml"
        sc_file.write_text(head + sweeps + "\n[check]" + tail.split("[check]", 1)[1])
        ref = tmp_path / "ref"
        assert (
            main(
                [
                    "check",
                    str(sc_file),
                    "--reference",
                    str(ref),
                    "--update",
                    "--out",
                    str(tmp_path / "py"),
                    "--jobs",
                    "1",
                    "--quiet",
                ]
            )
            == 0
        )
    capsys.readouterr()
    rc = main(
        [
            "check",
            str(sc_file),
            "--reference",
            str(ref),
            "--fmus",
            "native",
            "--out",
            str(tmp_path / "nat"),
            "--jobs",
            "1",
            "--quiet",
        ]
    )
    out = capsys.readouterr().out
    assert rc == 0, out
    assert "a native FMU against a reference made with a pythonfmu FMU" in out


def test_exit_code_through_the_command(ref, tmp_path):
    """What a CI job sees: the ``nanopos`` command's exit status and its FAIL line."""
    import os
    import subprocess
    import sys

    sc = _scenario(tmp_path, kp=KP * 1.05)
    env = dict(os.environ, PYTHONPATH=str(ROOT / "src"))
    p = subprocess.run(
        [
            sys.executable,
            "-m",
            "nanopos.experiments.cli",
            "check",
            str(sc),
            "--reference",
            str(ref),
            "--out",
            str(tmp_path / "res"),
            "--jobs",
            "1",
            "--quiet",
            "--no-plots",
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=300,
    )
    assert p.returncode == 1, p.stdout + p.stderr
    assert "FAIL case: plant.y at t = " in p.stdout and "0 of 1 cases hold, 1 fail" in p.stdout
    assert not (tmp_path / "res" / "pidcheck" / "check").exists()  # --no-plots


def test_update_is_reproducible_and_gz_reads_back(ref, tmp_path):
    """The same run written twice as csv.gz gives the same bytes (a reference only changes
    in git when its numbers do), and the compressed reference checks like the plain one."""
    run = ref.parent / "res" / "pidcheck"
    sc = _scenario(tmp_path, check='store = "csv.gz"')
    for d in ("a", "b"):
        assert (
            main(["check", str(sc), "--reference", str(tmp_path / d), "--update", "--results", str(run)]) == 0
        )
    a, b = (tmp_path / "a" / "case.csv.gz").read_bytes(), (tmp_path / "b" / "case.csv.gz").read_bytes()
    assert a == b
    assert main(["check", str(sc), "--reference", str(tmp_path / "a"), "--results", str(run)]) == 0
