"""scenarios/fair.toml: the [tuned] table and swept plant presets, and the fair report with
its verdicts, on a reduced copy of the scenario."""

import re
from pathlib import Path

import pytest
from loop_scenarios import fair_loop

from nanopos.experiments.cli import main
from nanopos.experiments.scenario import ScenarioError, load_scenario
from nanopos.physics.bench import BENCH

ROOT = Path(__file__).resolve().parents[2]


def _tuned_dir(d: Path):
    d.mkdir()
    (d / "PidController.toml").write_text(
        "[params]\nKP = 1.2\nKI = 5000.0\nKD = 0.0004\ntau_d = 1e-06\nfeedforward = true\n"
    )
    (d / "GfntsmcController.toml").write_text("[params]\nalpha = 0.3\nfeedforward = true\n")


def test_tuned_params_lie_under_the_sweep_and_presets_resolve(tmp_path):
    _tuned_dir(tmp_path / "tuned")
    f = tmp_path / "fair.toml"
    f.write_text((ROOT / "scenarios" / "fair.toml").read_text())
    sc = load_scenario(f)
    noise = 9 * (4 * 4 * 2 + 4 + 4 * 4 + 4 * 3)  # the *_noise groups: bench, nine more noise seeds
    assert len(sc.cases) == 4 * 2 * 4 * 2 + 2 * 4 + 4 * 3 * 4 + 3 * 4 + 2 * 4 + 4 * 2 * 3 + noise
    by = {c.id: c for c in sc.cases}
    nz = by["fair_noise_pid_param_setbench_noise_seed7_frequency50_feedforward1"].components["plant"][1]
    assert nz == {**BENCH, "noise_seed": 7}
    c = by["fair_pid_param_setbench_frequency50_feedforward0"]
    ctrl, plant = c.components["ctrl"][1], c.components["plant"][1]
    assert ctrl["KP"] == 1.2 and ctrl["feedforward"] is False  # the sweep wins over the file
    assert plant == BENCH
    assert by["fair_pid_param_setexact_frequency50_feedforward1"].components["plant"][1] == {}
    ff = by["ffonly_pid_KP0_KI0_KD0_feedforward1_param_setbench_frequency200"].components["ctrl"][1]
    assert (ff["KP"], ff["KI"], ff["KD"], ff["tau_d"]) == (0.0, 0.0, 0.0, 1e-06)
    assert by["fair_gfntsmc_param_setexact_frequency25_feedforward1"].components["ctrl"][1]["alpha"] == 0.3
    assert "alpha" not in by["fair_lhosmc_param_setexact_frequency25_feedforward1"].components["ctrl"][1]
    rob = by["robust_pid_feedforward1_param_setbench_eps0.2_frequency50"].components["plant"][1]
    assert rob["eps"] == 0.2 and rob["amp_i_max"] == BENCH["amp_i_max"]


def test_bad_tuned_table_is_named(tmp_path):
    f = tmp_path / "fair.toml"
    f.write_text((ROOT / "scenarios" / "fair.toml").read_text())
    with pytest.raises(ScenarioError, match=r"tuned.dir = 'tuned': no such directory"):
        load_scenario(f)


REDUCED = (
    fair_loop("fair", tables='[tuned]\ndir = "tuned"')
    + """
[[sweep]]
group = "fair"
"ctrl.model" = ["GfntsmcController", "PidController"]
"plant.param_set" = ["exact", "bench"]
"ref.frequency" = [100.0]
"ctrl.feedforward" = [true]
[[sweep]]
group = "robust"
"ctrl.model" = ["GfntsmcController"]
"ctrl.feedforward" = [true]
"plant.param_set" = ["exact"]
"plant.eps" = [0.0, 0.2]
"ref.frequency" = [50.0]
"""
)


@pytest.mark.fmu
def test_reduced_fair_run_reports_verdicts_from_its_numbers(tmp_path, fmu_dir):
    _tuned_dir(tmp_path / "tuned")
    f = tmp_path / "fair.toml"
    f.write_text(REDUCED)
    out = tmp_path / "results"
    assert main(["run", str(f), "--out", str(out), "--jobs", "2", "--quiet"]) == 0
    rep = (out / "fair" / "report.md").read_text()
    for k in ("C1", "C2", "C3", "C4", "C5", "C6"):
        assert re.search(rf"^\| {k} \|", rep, re.M), k
    assert "## Loop figures" in rep and "## Effort and chatter" in rep
    # C1 on the exact plant at 100 Hz compares exactly the two runs of the table
    import json

    meta = json.loads((out / "fair" / "metrics.json").read_text())
    r = {c["id"]: c for c in meta["cases"]}
    g = r["fair_gfntsmc_param_setexact_frequency100_feedforward1"]
    p = r["fair_pid_param_setexact_frequency100_feedforward1"]
    assert f"| exact | GFNTSMC | on | n/a | n/a | {g['max_error_um']:.3f} / {g['rms_error_um']:.3f}" in rep
    holds = p["rms_error_um"] >= g["rms_error_um"] and p["max_error_um"] >= g["max_error_um"]
    line = next(ln for ln in rep.splitlines() if ln.startswith("| C1 | exact |"))
    assert ("| holds |" in line) == holds


def test_settling_time_is_the_last_exit_from_the_band():
    import numpy as np

    from nanopos.experiments.fair_report import settling_time

    t = np.arange(0, 0.05, 5e-5)
    e = 10.0 * np.exp(-t / 1e-3)  # leaves the 0.2 band for good at 1e-3 ln(50) = 3.91 ms
    ts = settling_time(t, e, 0.0, 0.05, 0.2)
    assert abs(ts - 1e-3 * np.log(50.0)) <= 5e-5  # one sample
    e2 = e.copy()
    e2[t > 0.02] = 0.5  # outside the band again at the end: never settles
    assert settling_time(t, e2, 0.0, 0.05, 0.2) == float("inf")
    assert settling_time(t, np.zeros_like(t), 0.0, 0.05, 0.2) == 0.0


def test_settling_scenario_loads_with_tuned_params(tmp_path):
    _tuned_dir(tmp_path / "tuned")
    f = tmp_path / "settling.toml"
    f.write_text((ROOT / "scenarios" / "settling.toml").read_text())
    sc = load_scenario(f)
    by = {c.id: c for c in sc.cases}
    lin = by["settle_linear_gfntsmc_alpha1e-09_phi21e-09_phi31e-09_param_setbench"].components["ctrl"][1]
    assert lin["alpha"] == 1e-9  # the sweep's linear law wins over the tuned alpha = 0.3
    assert by["settle_gfntsmc_param_setexact"].components["ctrl"][1]["alpha"] == 0.3


@pytest.mark.fmu
def test_sensitivity_measured_through_the_fmus_equals_the_linear_analysis(tmp_path, fmu_dir):
    # a linear controller (PID) on the plant without hysteresis is an LTI loop: the stepped
    # sine through the FMUs must give the analysis's S to rounding (the projection over whole
    # periods is exact for a sinusoid; the transient has decayed to < 1e-9 after 0.04 s)
    import json

    import numpy as np

    from nanopos.experiments.fair_plots import freqresp_points, linear_S

    _tuned_dir(tmp_path / "tuned")
    txt = (ROOT / "scenarios" / "freqresp.toml").read_text()
    txt = re.sub(r'"ctrl.model" = \[.*\]', '"ctrl.model" = ["PidController"]', txt)
    txt = re.sub(r'"dist.frequency" = \[.*\]', '"dist.frequency" = [200.0, 1250.0]', txt)
    f = tmp_path / "freqresp.toml"
    f.write_text(txt)
    out = tmp_path / "results"
    assert main(["run", str(f), "--out", str(out), "--jobs", "2", "--quiet"]) == 0
    meta = json.loads((out / "freqresp" / "metrics.json").read_text())
    pts = freqresp_points(out / "freqresp", meta)["PidController"]
    params = meta["cases"][0]["params"]["ctrl"]
    Sl = linear_S("PidController", params, np.array([p[0] for p in pts]))
    for (fi, S), sl in zip(pts, Sl, strict=True):
        assert abs(S - sl) <= 1e-8 * abs(sl), fi
    assert "rel. difference of S" in (out / "freqresp" / "report.md").read_text()
