"""The fair report's error bars over noise seeds (computed from the runs, zero when the noise
is off) and C5 as one rule: the settling report's verdict, the one tune_seeds applies per seed."""

import json
import math
import re

import numpy as np
import pytest
from loop_scenarios import fair_loop

from nanopos.experiments import fair_report
from nanopos.experiments.cli import main

INF = math.inf


def _times(initial, ref_step, dist=1e-3):
    """Settling times per event of SETTLE_EVENTS, each band the same value."""
    return [[initial] * 3, [dist] * 3, [ref_step] * 3]


def test_c5_holds_only_when_the_terminal_terms_are_faster_in_every_band():
    ok, per, txt = fair_report.c5_verdict(_times(1e-3, 1e-3), _times(2e-3, 2e-3))
    assert ok and all(per.values()) and "1 %: 1.00 vs 2.00, 1.00 vs 2.00 ms (faster)" in txt
    # a tie (within one step) is not faster; one band lost fails C5 and names that band
    gf = _times(1e-3, 1e-3)
    gf[0][1] = 2e-3 - 4e-5
    ok, per, _ = fair_report.c5_verdict(gf, _times(2e-3, 2e-3))
    assert not ok and per == {0.01: True, 0.02: False, 0.05: True}
    # only the large-error events count: a slower disturbance rejection does not fail it
    assert fair_report.c5_verdict(_times(1e-3, 1e-3, dist=9e-3), _times(2e-3, 2e-3))[0]
    # never settling is slower than settling; both never settling is not faster
    assert fair_report.c5_verdict(_times(1e-3, 1e-3), _times(INF, INF))[0]
    assert not fair_report.c5_verdict(_times(INF, 1e-3), _times(INF, 2e-3))[0]


def test_settling_report_states_c5_from_its_own_times(tmp_path):
    t = np.arange(0, 0.3, 5e-5)

    def cases(tau_g, tau_lin):
        out = []
        for name, group, tau in (("g", "settle", tau_g), ("lin", "settle_linear", tau_lin)):
            y_ref = np.full_like(t, 10.0)
            # the 10 um initial error at 0 and the 10 um reference step at 0.1 s decay with tau
            y = y_ref - 10.0 * np.exp(-np.where(t < 0.1, t, t - 0.1) / tau) * (t < 0.2)
            np.savetxt(
                tmp_path / f"{name}.csv",
                np.c_[t, y_ref, y],
                delimiter=",",
                header="time,ref.y_ref,plant.y",
                comments="",
            )
            out.append(
                {
                    "id": name,
                    "models": {"ctrl": "GfntsmcController", "plant": "PiezoAxis"},
                    "params": {"ctrl": {}},
                    "status": "ok",
                    "group": group,
                    "vars": {"plant.param_set": "exact"},
                    "csv": f"{name}.csv",
                }
            )
        return {"cases": out}

    slow = fair_report.make_settling_report(tmp_path, cases(1e-3, 0.5e-3), [])
    row = next(ln for ln in slow.splitlines() if ln.startswith("| exact | **fails** |"))
    assert "1 %: 4.65 vs 2.35" in row  # tau ln(100) on the 50 us grid, GFNTSMC vs its linear law
    fast = fair_report.make_settling_report(tmp_path, cases(0.5e-3, 1e-3), [])
    assert "| exact | holds |" in fast
    # a tie after the reference step alone fails it: C5 needs both large-error events
    assert not fair_report.c5_verdict(_times(2.35e-3, 0.0), _times(4.65e-3, 0.0))[0]


def test_c6_row_is_the_verdict_of_its_one_run():
    ok, txt = fair_report.c6_verdict()
    assert fair_report._c6() == f"| C6 | exact | {'holds' if ok else '**fails**'} | {txt} |"
    assert "largest pole modulus" in txt


SWEEPS = """
[[sweep]]
group = "fair"
"ctrl.model" = ["GfntsmcController", "PidController"]
"plant.param_set" = ["bench"]
"ref.frequency" = [100.0]
"ctrl.feedforward" = [true]
[[sweep]]
group = "fair_noise"
"ctrl.model" = ["GfntsmcController", "PidController"]
"plant.param_set" = ["bench"]
"plant.noise_seed" = [2, 3]
"ref.frequency" = [100.0]
"ctrl.feedforward" = [true]
[[sweep]]
group = "robust"
"ctrl.model" = ["GfntsmcController"]
"plant.param_set" = ["bench"]
"plant.eps" = [0.0, 0.2]
"ref.frequency" = [50.0]
[[sweep]]
group = "robust_noise"
"ctrl.model" = ["GfntsmcController"]
"plant.param_set" = ["bench"]
"plant.noise_seed" = [2, 3]
"plant.eps" = [0.0, 0.2]
"ref.frequency" = [50.0]
[[sweep]]
group = "corners"
"ctrl.model" = ["PidController"]
"plant.param_set" = ["bench"]
"ref.frequency" = [100.0]
"ref.corner_time" = [0.0, 0.0005]
[[sweep]]
group = "corners_noise"
"ctrl.model" = ["PidController"]
"plant.param_set" = ["bench"]
"plant.noise_seed" = [2, 3]
"ref.frequency" = [100.0]
"ref.corner_time" = [0.0, 0.0005]
"""


def _run(tmp_path, name, plant_params=""):
    f = tmp_path / f"{name}.toml"
    f.write_text(fair_loop(name, ctrl="params = { feedforward = true }", plant=plant_params) + SWEEPS)
    out = tmp_path / "results"
    assert main(["run", str(f), "--out", str(out), "--jobs", "1", "--quiet", "--fmus", "native"]) == 0
    d = out / name
    return (d / "report.md").read_text(), json.loads((d / "metrics.json").read_text()), d


def _rms_row(rep, name):
    head = rep.index("Error bars of the table above: MAX / RMS")
    return next(ln for ln in rep[head:].splitlines() if ln.startswith(f"| {name} | on |"))


@pytest.mark.fmu
def test_noise_error_bars_are_the_spread_of_the_runs_and_zero_without_noise(tmp_path, fmu_dir):
    rep, meta, d = _run(tmp_path, "noisy")
    rms = sorted(
        c["rms_error_um"]
        for c in meta["cases"]
        if c["models"]["ctrl"] == "GfntsmcController" and c["group"] in ("fair", "fair_noise")
    )
    assert len(rms) == 3  # the main case (the bench preset's noise seed 1) and seeds 2, 3
    assert "3 noise seeds (1, 2, 3)" in rep
    cell = f"{np.median(rms):.3f} [{rms[0]:.3f}-{rms[-1]:.3f}]"
    assert cell in _rms_row(rep, "GFNTSMC")
    assert rms[0] < rms[-1]  # another noise seed is another run
    # the bench verdicts per noise seed come from each seed's runs alone
    per = fair_report.noise_verdicts(fair_report.noise_runs(d, meta))
    assert sorted(per) == [1, 2, 3] and all(("C1", "bench") in v for v in per.values())
    n = sum(v[("C1", "bench")] == "holds" for v in per.values())
    assert re.search(rf"^\| C1 \| bench \| {n}/3 seeds \|", rep, re.M)
    assert (d / "tracking_errorbars.png").stat().st_size > 1000
    # robustness: the cells over the three seeds and the largest change over eps per seed
    rob = {
        (c["params"]["plant"]["noise_seed"], c["params"]["plant"]["eps"]): c
        for c in meta["cases"]
        if c["group"] in ("robust", "robust_noise")
    }
    change = [
        100 * max(abs(rob[(s, 0.2)][k] / rob[(s, 0.0)][k] - 1) for k in ("rms_error_um", "max_error_um"))
        for s in (1, 2, 3)
    ]
    row = next(
        ln for ln in rep.split("largest change [%] |", 1)[1].splitlines() if ln.startswith("| GFNTSMC |")
    )
    assert row.endswith(f"| {fair_report.spread_cell(change, 0)} |")
    r20 = [rob[(s, 0.2)]["rms_error_um"] for s in (1, 2, 3)]
    assert f"/ {fair_report.spread_cell(r20)} |" in row
    # corners: PID's cells over the three seeds
    cor = [
        c["rms_error_um"]
        for c in meta["cases"]
        if c["group"].startswith("corners") and c["params"]["ref"].get("corner_time") == 0.0005
    ]
    head = rep.index("\n| controller | corner 0 ms | corner 0.5 ms |")  # the error bars' table
    row = rep[head:].splitlines()[3]
    assert row.startswith("| PID |") and row.endswith(f"/ {fair_report.spread_cell(cor)} |")

    # the same runs with the sensor noise off: the seeds change nothing, the spread is zero
    rep0, meta0, _ = _run(tmp_path, "quiet", "params = { noise_std = 0.0, noise_density = 0.0 }")
    m = re.search(r"(\S+) \[(\S+)-(\S+)\] / (\S+) \[(\S+)-(\S+)\]", _rms_row(rep0, "GFNTSMC"))
    assert m and m.group(5) == m.group(6) and m.group(2) == m.group(3)
    rms0 = {
        c["rms_error_um"]
        for c in meta0["cases"]
        if c["models"]["ctrl"] == "GfntsmcController" and c["group"] in ("fair", "fair_noise")
    }
    assert len(rms0) == 1
