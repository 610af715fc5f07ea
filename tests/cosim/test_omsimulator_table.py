"""benchmarks/omsimulator_table.py without OMSimulator: reading its CSV results, the
communication-point grid, the window errors, the table rows, the command line and the
environment it is given (running it needs OMSimulator: docs/drop-in.md)."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[2]
H = 5e-5


@pytest.fixture(scope="module")
def ot():
    path = ROOT / "benchmarks" / "omsimulator_table.py"
    spec = importlib.util.spec_from_file_location("omsimulator_table", path)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def fake_result(path: Path, n: int = 100) -> tuple[np.ndarray, np.ndarray]:
    """A result as OMSimulator writes one: quoted names with the system prefix, one row per
    communication point (times accumulated), a point written twice (the first value
    stale), and the round-off-sized last step."""
    t = np.cumsum([0.0] + [H] * n).tolist()
    r = [10.0 * np.sin(2 * np.pi * 50.0 * x).item() for x in t]
    y = [a - 0.1 * np.cos(2 * np.pi * 50.0 * x).item() for a, x in zip(r, t, strict=True)]
    lines = ['"time","Table1.plant.y","Table1.ref.y_ref","Table1.ctrl.u"']
    for k in range(n + 1):
        if k == 40:
            lines.append(f"{t[k]!r},{99.0!r},{r[k]!r},0.5")  # written twice: the last one counts
        lines.append(f"{t[k]!r},{y[k]!r},{r[k]!r},0.5")
    lines.append(f"{t[n] + 2.86e-15!r},{y[n]!r},{r[n]!r},0.5")
    path.write_text("\n".join(lines) + "\n")
    return np.array(y), np.array(r)


def test_read_result_and_grid(ot, tmp_path):
    y, r = fake_result(tmp_path / "r.csv")
    res = ot.read_result(tmp_path / "r.csv")
    assert set(res) == {"time", "plant.y", "ref.y_ref", "ctrl.u"}
    assert len(res["time"]) == 103
    ks, rows = ot.on_grid(res["time"], H)
    assert list(ks) == list(range(101))
    assert res["plant.y"][rows[40]] == y[40]  # the second row of the point written twice
    assert ot.last_step(res["time"]) == pytest.approx(2.86e-15, rel=0.05)
    e = ot.window_errors(res, H, 40, 100)
    want = y[40:100] - r[40:100]
    assert e["max_error_um"] == np.max(np.abs(want))
    assert e["rms_error_um"] == pytest.approx(np.sqrt(np.mean(want**2)), rel=1e-15)
    assert e["points"] == e["points_expected"] == 60
    assert ot.max_dy(res, H, y) == 0.0
    assert ot.max_dy(res, H, y + 1e-3) == pytest.approx(1e-3)
    with pytest.raises(ValueError, match="no result rows at communication points 200..299"):
        ot.window_errors(res, H, 200, 300)


def test_read_result_refuses_other_files(ot, tmp_path):
    (tmp_path / "bad.csv").write_text("t,a\n0,1\n")
    with pytest.raises(ValueError, match="first column 't', expected 'time'"):
        ot.read_result(tmp_path / "bad.csv")
    (tmp_path / "empty.csv").write_text("")
    with pytest.raises(ValueError, match="empty result file"):
        ot.read_result(tmp_path / "empty.csv")


def test_table_rows(ot):
    gs = {"max_error_um": 0.5, "rms_error_um": 0.25}
    cell = {
        "controller": "PidController",
        "frequency": 50,
        "gauss_seidel": gs,
        "jacobi_master": {"max_error_um": 0.51, "rms_error_um": 0.25},
        "omsimulator_pythonfmu": {
            "max_error_um": 0.55,
            "rms_error_um": 0.3,
            "max_dy_vs_jacobi_master_um": 1.5e-12,
        },
        "omsimulator_native": {"error": "exit 134", "log": []},
        "ecos": {"max_error_um": 0.5, "rms_error_um": 0.25, "rc": -6},
    }
    cols = ot.table_columns(["ecos"], ["pythonfmu", "native"])
    assert cols == ["jacobi_master", "ecos", "omsimulator_pythonfmu", "omsimulator_native"]
    row = ot.format_row(cell, cols)
    assert row.startswith("PidController        50 Hz  GS   0.500 /  0.250")
    assert "omsimulator_pythonfmu   0.550 /  0.300 (1.100, 1.200) [vs our Jacobi 1.5e-12 um]" in row
    assert "ecos   0.500 /  0.250 (1.000, 1.000) (exit -6 after a complete result)" in row
    assert "omsimulator_native FAILED (exit 134)" in row
    del cell["ecos"]
    assert "ecos -" in ot.format_row(cell, cols)
    log = (
        "warning: ... (logStatusWarning): fmi2DoStep(t=0.09999999999999715, h=2.858824288409778e-15): "
        "step size h = 2.858824288409778e-15 s is shorter than this controller's shortest sample ..."
    )
    assert ot.held_steps(log) == [2.858824288409778e-15]
    pk = ot.format_packages(
        [
            {
                "kind": "native",
                "package": "PidLoop.ssp",
                "rc": 0,
                "rows": 2002,
                "t_end_s": 0.1,
                "held_steps_s": ot.held_steps(log),
                "max_abs_u_V": 3.2,
                "wall_s": 1.0,
                "max_dy_vs_jacobi_master_um": 0.0,
                "log": [],
            },
            {"kind": "native", "package": "PpfiLoop.ssp", "rc": 134, "log": ["[NewSystem] internal error"]},
        ]
    )
    assert "2002 rows to t = 0.1 s, steps held (no sample): 2.86e-15 s, max|u| 3.200 V" in pk[0]
    assert pk[1].endswith("exit 134: [NewSystem] internal error")


def test_command_and_environment(ot, tmp_path):
    cmd = ot.omsimulator_command(
        "/opt/oms/bin/OMSimulator", tmp_path / "a.ssp", tmp_path / "r.csv", 0.1, tmp_path / "tmp"
    )
    assert cmd[0] == "/opt/oms/bin/OMSimulator" and cmd[-1] == str(tmp_path / "a.ssp")
    assert f"--resultFile={tmp_path / 'r.csv'}" in cmd and "--stopTime=0.1" in cmd
    env = ot.python_env({"PATH": "/usr/bin"})
    lib = env["LD_PRELOAD"].split()[0]
    assert Path(lib).is_file() and "libpython" in Path(lib).name
    assert env["PYTHONHOME"] == sys.base_prefix and env["PATH"] == "/usr/bin"
    assert any(Path(p, "numpy").is_dir() for p in env["PYTHONPATH"].split(":"))


def test_main_names_a_missing_program(ot, tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        ot.main(["--omsimulator", str(tmp_path / "nowhere" / "OMSimulator")])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert f"--omsimulator '{tmp_path / 'nowhere' / 'OMSimulator'}': not an executable file" in err
