"""The user's own FMUs in a scenario.

Every FMU here is built by the test into a temporary folder (tests/helpers/foreign_fmus.py):
a pythonfmu PID under other names, a self-contained C PID in other units (m, mV) that can
also abort or hang, FMUs with a bad description, and our PiezoAxis repackaged under other
names as a user plant.
"""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest
from foreign_fmus import build_c_pid, build_pythonfmu_pid, repackage

from nanopos.experiments import own_fmu
from nanopos.experiments.scenario import ScenarioError, check_against_fmus, load_scenario

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.fmu

PORTS = '{ y_ref = "r", dy_ref = "r_dot", y_s = "meas", u = "cmd" }'


def scenario(
    tmp: Path,
    models: str,
    sweeps: str,
    fmus: str = "pythonfmu",
    name: str = "own",
    duration: float = 0.02,
    ctrl: str = "PidController",
) -> Path:
    """A short tracking scenario (a 100 Hz triangle, 400 steps) with the given [models]
    tables and [[sweep]] tables."""
    text = f'''
name = "{name}"
connections = ["ref.y_ref -> ctrl.y_ref", "ref.dy_ref -> ctrl.dy_ref", "plant.y_s -> ctrl.y_s",
               "ctrl.u -> plant.u"]
record = ["ref.y_ref", "plant.y", "ctrl.u", "plant.saturated"]

[run]
step = 5e-5
order = ["ref", "ctrl", "plant"]
duration = {duration}
transient = 0.005
fmus = "{fmus}"

{models}

[components.ref]
model = "ScanReference"
params = {{ waveform = "triangle", amplitude = 10.0, frequency = 100.0 }}

[components.ctrl]
model = "{ctrl}"

[components.plant]
model = "PiezoAxis"

[metrics]
error = ["plant.y", "ref.y_ref"]
control = "ctrl.u"
saturation = "plant.saturated"

{sweeps}
'''
    p = tmp / f"{name}.toml"
    p.write_text(text)
    return p


@pytest.fixture(scope="module")
def foreign(tmp_path_factory):
    d = tmp_path_factory.mktemp("foreign")
    return {"CPid": build_c_pid(d), "CPid_A": build_c_pid(d, "A"), "dir": d}


@pytest.fixture(scope="module")
def foreign_py(tmp_path_factory):
    return build_pythonfmu_pid(tmp_path_factory.mktemp("foreign_py"))


def _run(path, executor="local", jobs=2):
    from nanopos.experiments.campaign import run_scenario
    from nanopos.experiments.runner import fmu_paths

    sc = load_scenario(path)
    fmus = {m: str(p) for m, p in fmu_paths(build=True, kind=sc.fmus).items()}
    check_against_fmus(sc, fmus)
    final, results, meta = run_scenario(
        sc, fmus, path.parent / "out", executor=executor, jobs=jobs, bar=False
    )
    return final, {r["id"]: r for r in results}


def _trace(final, info):
    from nanopos.experiments.results import read_csv

    return read_csv(final / info["csv"])


def test_port_units_are_those_of_the_builtin_fmus(fmu_dir):
    from fmpy import read_model_description

    seen = {}
    for m in ("PidController", "PiezoAxis", "ScanReference"):
        for v in read_model_description(str(fmu_dir / "native" / f"{m}.fmu")).modelVariables:
            if v.name in own_fmu.PORT_UNITS and v.causality in ("input", "output"):
                seen[v.name] = v.unit
    assert seen == own_fmu.PORT_UNITS


def test_unit_factor():
    assert own_fmu.unit_factor("um", "m") == pytest.approx(1e-6, rel=1e-15)
    assert own_fmu.unit_factor("mV", "V") == pytest.approx(1e-3, rel=1e-15)
    assert own_fmu.unit_factor("um/s", "mm/s") == pytest.approx(1e-3, rel=1e-15)
    assert own_fmu.unit_factor("nm", "um") == pytest.approx(1e-3, rel=1e-15)
    assert own_fmu.unit_factor("V", "A") is None
    assert own_fmu.unit_factor("V", "furlong") is None
    assert own_fmu.unit_factor("furlong", "furlong") == 1.0


def test_pythonfmu_pid_under_other_names_reproduces_pid_controller(foreign_py, tmp_path, fmu_dir):
    """The published PID law written by someone else (other names, no nanopos import),
    swept beside PidController: the same IEEE operations in the same order on the same
    samples, so the traces are equal to the last bit."""
    shutil.copy(foreign_py, tmp_path)
    p = scenario(
        tmp_path,
        f'[models.ForeignPid]\nfmu = "ForeignPid.fmu"\nports = {PORTS}\n'
        "params = { Kp = 1.5, Ki = 6500.0, Kd = 0.0005, sens = 5.0 }",
        '[[sweep]]\n"ctrl.model" = ["PidController", "ForeignPid"]',
    )
    final, res = _run(p, jobs=2)
    assert set(res) == {"pid", "foreignpid"}, res.keys()
    a, b = res["pid"], res["foreignpid"]
    assert a["status"] == b["status"] == "ok", (a.get("error"), b.get("error"))
    ta, tb = _trace(final, a), _trace(final, b)
    assert ta.dtype.names == tb.dtype.names
    for col in ("plant.y", "ctrl.u"):
        np.testing.assert_array_equal(tb[col], ta[col])
    assert np.ptp(ta["ctrl.u"]) > 1.0  # a real tracking run, not a loop at rest
    for k in ("rms_error_um", "max_error_um", "rms_u_V"):
        if k in a:
            assert b[k] == a[k]
    meta = json.loads((final / "metrics.json").read_text())
    assert [c["models"]["ctrl"] for c in meta["cases"]] == ["PidController", "ForeignPid"]
    import hashlib

    um = meta["user_models"]["ForeignPid"]
    assert um["fmu"] == "ForeignPid.fmu" and um["ports"]["u"] == "cmd" and um["scales"] == {}
    assert um["sha256"] == hashlib.sha256((tmp_path / "ForeignPid.fmu").read_bytes()).hexdigest()


def test_c_fmu_in_other_units_and_crash_and_hang_fail_only_their_cases(foreign, tmp_path, fmu_dir):
    """One run: PidController, the C PID in m / mV (converted at its boundary), and the
    same C FMU aborting, hanging and answering fmi2Error at t = 0.01 s.  The two bad cases fail with a message
    naming the FMU, how its process ended and the time; the others complete; the CLI
    exits 3."""
    from nanopos.experiments.cli import main

    shutil.copy(foreign["CPid"], tmp_path)
    models = (
        f'[models.CPid]\nfmu = "CPid.fmu"\nports = {PORTS}\nparams = {{ fail_at = 0.01 }}\n'
        "timeout_base_s = 8.0\ntimeout_per_step_s = 1e-3\n"
    )
    sweeps = (
        '[[sweep]]\ngroup = "ok"\n"ctrl.model" = ["PidController", "CPid"]\n'
        '[[sweep]]\ngroup = "bad"\n"ctrl.model" = ["CPid"]\n"ctrl.mode" = [1, 2, 3]\n'
    )
    p = scenario(tmp_path, models, sweeps, fmus="native")
    out = tmp_path / "out"
    rc = main(["run", str(p), "--out", str(out), "--jobs", "2", "--quiet"])
    assert rc == 3
    meta = json.loads((out / "own" / "metrics.json").read_text())
    res = {c["id"]: c for c in meta["cases"]}
    ok_pid, ok_c = res["ok_pid"], res["ok_cpid"]
    assert ok_pid["status"] == ok_c["status"] == "ok", (ok_pid.get("error"), ok_c.get("error"))
    assert meta["user_models"]["CPid"]["scales"] == {"r": 1e-6, "r_dot": 1e-6, "cmd": 1e-3}
    abort, hang = res["bad_cpid_mode1"], res["bad_cpid_mode2"]
    assert abort["status"] == hang["status"] == "failed"
    assert "CPid (CPid.fmu)" in abort["error"] and "SIGABRT" in abort["error"], abort["error"]
    assert "CPid (CPid.fmu)" in hang["error"] and "timeout" in hang["error"], hang["error"]
    err = res["bad_cpid_mode3"]  # an FMI error status: reported as for any FMU
    assert err["status"] == "failed", err
    assert err["error"].startswith(
        "FmiError: FMU instance 'bad_cpid_mode3.ctrl' (CPid.fmu): fmi2DoStep(t=0.01"
    ), err["error"]
    # the time: the fmi2DoStep it was in, the first with t >= fail_at = 0.01 s (step 200)
    for c in (abort, hang):
        assert re.search(r"at t = 0\.01 s simulated \(in or after its fmi2DoStep", c["error"]), c["error"]
    # the C law in m and mV: y_ref scaled by 1e-6 and back by 1e6, cmd by 1e3 and back by
    # 1e-3: a rounding of at most one ulp each per sample, which the stable loop carries
    # (measured: 4.6e-16 of y's range, 2.0e-15 of u's over 400 steps).  1e-13 of the range
    # leaves 50x for other compilers, while a gain off by 1e-9 already moves u by more.
    ta, tb = _trace(out / "own", ok_pid), _trace(out / "own", ok_c)
    for col in ("plant.y", "ctrl.u"):
        x, y = ta[col], tb[col]
        assert np.max(np.abs(x - y)) <= 1e-13 * np.ptp(x), (col, np.max(np.abs(x - y)))
    assert ok_c["rms_error_um"] == pytest.approx(ok_pid["rms_error_um"], rel=1e-12)


def test_mismatched_units_are_refused(foreign, tmp_path, capsys):
    shutil.copy(foreign["CPid_A"], tmp_path / "CPid.fmu")
    p = scenario(
        tmp_path, f'[models.CPid]\nfmu = "CPid.fmu"\nports = {PORTS}', '[[sweep]]\n"ctrl.model" = ["CPid"]'
    )
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p)
    e = ei.value
    assert e.key == "models.CPid.ports.u" and e.value == "cmd"
    assert "'A'" in str(e) and "'V'" in str(e) and str(p) in str(e)
    from nanopos.experiments.cli import main

    capsys.readouterr()
    assert main(["validate", str(p)]) == 2  # nothing runs: one line on stderr, exit 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith(f"error: {p}: models.CPid.ports.u = 'cmd': "), err


def _no_cs(t):
    return t.replace(
        '<CoSimulation modelIdentifier="CPid" canHandleVariableCommunicationStepSize="true"/>',
        '<ModelExchange modelIdentifier="CPid"/>',
    )


def _fixed_step(t):
    flag = "canHandleVariableCommunicationStepSize"
    t = t.replace(f'{flag}="true"', f'{flag}="false"')
    return t.replace('stepSize="5e-05"', 'stepSize="3e-05"')


BAD = {
    "missing": (None, "models.CPid.fmu", "no such file"),
    "not a zip": ("zip", "models.CPid.fmu", "not a zip archive"),
    "no description": (dict(drop=("modelDescription.xml",)), "models.CPid.fmu", "no modelDescription.xml"),
    "model exchange": (dict(edit=_no_cs), "models.CPid.fmu", "not a Co-Simulation FMU"),
    "no binary": (dict(drop=("binaries/",)), "models.CPid.fmu", "no binary for this platform"),
    "fixed step": (dict(edit=_fixed_step), "models.CPid.fmu", "whole multiple"),
    "unknown port": (dict(rename={"meas": "sensor"}), "models.CPid.ports.y_s", "no input or output 'meas'"),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_user_fmus_are_refused_before_running(foreign, tmp_path, case):
    how, key, msg = BAD[case]
    target = tmp_path / "CPid.fmu"
    if how == "zip":
        target.write_text("not an archive")
    elif isinstance(how, dict):
        repackage(foreign["CPid"], target, **how)
    p = scenario(
        tmp_path, f'[models.CPid]\nfmu = "CPid.fmu"\nports = {PORTS}', '[[sweep]]\n"ctrl.model" = ["CPid"]'
    )
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p)
    assert ei.value.key == key and msg in str(ei.value), str(ei.value)


@pytest.mark.parametrize(
    "models, key, msg",
    [
        ('[models.PidController]\nfmu = "CPid.fmu"', "models.PidController", "is a built-in model"),
        (
            '[models.CPid]\nfmu = "CPid.fmu"\nports = ' + PORTS + "\nparams = { kp = 2.0 }",
            "models.CPid.params.kp",
            "no parameter 'kp'",
        ),
        (
            '[models.CPid]\nfmu = "CPid.fmu"\nports = ' + PORTS + "\nparams = { mode = 1.5 }",
            "models.CPid.params.mode",
            "FMI Integer",
        ),
        ('[models.CPid]\nfmu = "CPid.fmu"\nport = 1', "models.CPid.port", "unknown key"),
        (
            '[models.CPid]\nfmu = "CPid.fmu"\nports = ' + PORTS + "\ntimeout_base_s = -1",
            "models.CPid.timeout_base_s",
            ">= 0",
        ),
    ],
)
def test_bad_models_tables(foreign, tmp_path, models, key, msg):
    shutil.copy(foreign["CPid"], tmp_path)
    p = scenario(tmp_path, models, '[[sweep]]\n"ctrl.model" = ["PidController"]')
    with pytest.raises(ScenarioError) as ei:
        load_scenario(p)
    assert ei.value.key == key and msg in str(ei.value), str(ei.value)


def test_user_model_params_and_ports_checked_in_cases(foreign, tmp_path, fmu_dir):
    shutil.copy(foreign["CPid"], tmp_path)
    m = f'[models.CPid]\nfmu = "CPid.fmu"\nports = {PORTS}'
    p = scenario(tmp_path, m, '[[sweep]]\n"ctrl.model" = ["CPid"]\n"ctrl.KP" = [1.0]')
    with pytest.raises(ScenarioError, match=r"CPid has no parameter 'KP'"):
        load_scenario(p)
    p = scenario(tmp_path, '[models.CPid]\nfmu = "CPid.fmu"', '[[sweep]]\n"ctrl.model" = ["CPid"]')
    sc = load_scenario(p)  # without ports its names are taken as ours: y_ref is not one of them
    with pytest.raises(ScenarioError, match=r"CPid has no output 'y_ref'|CPid has no input 'y_ref'"):
        check_against_fmus(sc, {f.stem: str(f) for f in fmu_dir.glob("*.fmu")})
    p = scenario(tmp_path, m, '[[sweep]]\n"ctrl.model" = ["GfntsmcController", "CPid", "Nope"]')
    with pytest.raises(
        ScenarioError,
        match=r"unknown model; one of .* or the scenario's \[models\] "
        r"\['CPid'\]",
    ):
        load_scenario(p)


def test_user_plant_repackaged_piezo_axis(tmp_path, fmu_dir):
    """Our PiezoAxis under other names (u -> drive, y_s -> sense, y -> pos) with another
    parameter set, against the built-in one with the same parameters: the same binary on
    the same inputs, so the same bits."""
    names = {"u": "drive", "y_s": "sense", "y": "pos", "saturated": "sat"}
    repackage(fmu_dir / "native" / "PiezoAxis.fmu", tmp_path / "MyStage.fmu", rename=names)
    ports = "{ " + ", ".join(f'{k} = "{v}"' for k, v in names.items()) + " }"
    p = scenario(
        tmp_path,
        f'[models.MyStage]\nfmu = "MyStage.fmu"\nports = {ports}\nparams = {{ u_max = 8.0 }}',
        '[[sweep]]\n"plant.model" = ["PiezoAxis", "MyStage"]\n"plant.u_max" = [8.0]',
        fmus="native",
    )
    final, res = _run(p, jobs=2)
    a, b = res["plant_u_max8"], res["mystage_u_max8"]
    assert a["status"] == b["status"] == "ok", (a.get("error"), b.get("error"))
    ta, tb = _trace(final, a), _trace(final, b)
    for col in ("plant.y", "ctrl.u", "plant.saturated"):
        np.testing.assert_array_equal(tb[col], ta[col])


def test_dask_ships_a_user_fmu(foreign, tmp_path, fmu_dir):
    """The Dask executor sends the user FMU's bytes to its workers with ours (by hash):
    the C PID case runs there and equals the local run."""
    pytest.importorskip("distributed")
    shutil.copy(foreign["CPid"], tmp_path)
    p = scenario(
        tmp_path,
        f'[models.CPid]\nfmu = "CPid.fmu"\nports = {PORTS}',
        '[[sweep]]\n"ctrl.model" = ["CPid"]',
        fmus="native",
        name="own_dask",
    )
    final, res = _run(p, executor="dask", jobs=1)
    info = res["cpid"]
    assert info["status"] == "ok", info.get("error")
    local = tmp_path / "local"
    local.mkdir()
    shutil.copy(p, local)
    shutil.copy(foreign["CPid"], local)
    final2, res2 = _run(local / p.name, jobs=1)
    np.testing.assert_array_equal(_trace(final, info)["plant.y"], _trace(final2, res2["cpid"])["plant.y"])


def test_example_scenario_validates_runs_and_checks(tmp_path, fmu_dir):
    """scenarios/own_fmu/own_pid.toml with the C PID built beside it: ``nanopos validate``,
    ``nanopos check --update`` then ``nanopos check`` against that reference (exit 0), and
    the user controller's errors equal PidController's (same law, other units)."""
    from foreign_fmus import build_c_pid

    from nanopos.experiments.cli import main

    shutil.copy(ROOT / "scenarios" / "own_fmu" / "own_pid.toml", tmp_path)
    build_c_pid(tmp_path)
    p = tmp_path / "own_pid.toml"
    assert main(["validate", str(p)]) == 0
    ref, out = tmp_path / "ref", tmp_path / "out"
    assert (
        main(
            ["check", str(p), "--reference", str(ref), "--update", "--out", str(out), "--quiet", "--no-plots"]
        )
        == 0
    )
    meta = json.loads((out / "own_pid" / "metrics.json").read_text())
    res = {c["id"]: c for c in meta["cases"]}
    assert sorted(res) == ["cpid_frequency100", "cpid_frequency50", "pid_frequency100", "pid_frequency50"]
    for f in ("50", "100"):
        a, b = res[f"pid_frequency{f}"], res[f"cpid_frequency{f}"]
        assert a["status"] == b["status"] == "ok"
        assert b["rms_error_um"] == pytest.approx(a["rms_error_um"], rel=1e-12)  # see the C test above
    assert main(["check", str(p), "--reference", str(ref), "--out", str(out), "--quiet", "--no-plots"]) == 0


def test_montecarlo_draws_a_user_models_parameter(foreign, tmp_path, fmu_dir):
    """[montecarlo.draw] on the C PID's own parameter name (Kp) and on the plant: the same
    seed and table over PidController's KP draws the same values, and each sample of the
    C PID reproduces PidController's (tolerance: the C test above)."""
    shutil.copy(foreign["CPid"], tmp_path)
    rows = {}
    for ctrl, kp in (("CPid", "Kp"), ("PidController", "KP")):
        mc = (
            f"[montecarlo]\nsamples = 2\nseed = 7\n[montecarlo.draw]\n"
            f'"ctrl.{kp}" = {{ dist = "uniform", low = 1.2, high = 1.8 }}\n'
            f'"plant.f1" = {{ dist = "truncnormal", rel_std = 0.03, clip = 3.0 }}\n'
        )
        p = scenario(
            tmp_path,
            f'[models.CPid]\nfmu = "CPid.fmu"\nports = {PORTS}\n',
            mc,
            fmus="native",
            name=f"mc_{ctrl}",
            ctrl=ctrl,
        )
        _, res = _run(p, jobs=2)
        rows[ctrl] = sorted(res.values(), key=lambda r: r["sample"])
    for a, b in zip(rows["PidController"], rows["CPid"], strict=True):
        assert a["status"] == b["status"] == "ok", (a.get("error"), b.get("error"))
        assert b["drawn"]["ctrl.Kp"] == a["drawn"]["ctrl.KP"]
        assert b["rms_error_um"] == pytest.approx(a["rms_error_um"], rel=1e-12)
    assert len({r["drawn"]["ctrl.Kp"] for r in rows["CPid"]}) == 2
