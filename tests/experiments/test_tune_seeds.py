"""Tuning decided over seeds: the held-out ensemble's disjointness, the physical
search boxes, the stopping rule, the per-seed verdicts, and a tiny campaign with resume."""

import json
import math
import re

import numpy as np
import pytest

from nanopos.experiments import fair_report, tune, tune_seeds
from nanopos.physics.bench import BENCH, ensemble, held_out_ensemble, shared_members
from nanopos.studies import fair_study


@pytest.mark.parametrize("members,seed", [(1, 0), (3, 0), (6, 0), (6, 1), (20, 7)])
def test_held_out_plants_share_nothing_with_a_tuning_ensemble(members, seed):
    held = held_out_ensemble(50, 0)
    assert len(held) == 50
    assert shared_members(ensemble(members, seed), held) == []
    assert BENCH not in held  # no member is the bench preset (a tuning ensemble's member 0)
    assert len({m["noise_seed"] for m in held}) == 50


def test_the_disjointness_check_finds_what_two_tuning_ensembles_share():
    # two "fresh" tuning ensembles of other seeds share member 0 and every noise seed: the
    # check that passes above is one that can fail
    found = shared_members(ensemble(6, 0), ensemble(6, 1))
    assert "member 0 of the second list equals member 0 of the first" in found
    assert "noise_seed 1" in found and "noise_seed 5" in found
    assert shared_members(ensemble(4, 0), ensemble(4, 0))[:1] == [
        "member 0 of the second list equals member 0 of the first"
    ]
    with pytest.raises(ValueError, match="n = 0"):
        held_out_ensemble(0)


def test_physical_coordinates_map_to_the_gains_they_name():
    w = 2 * math.pi * 100.0
    p = tune.physical_params("PidController", {"f_c": 100.0, "kp": 0.5, "kd_mode": 2.0, "r_tau": 10.0})
    assert p["KI"] * tune.G0 == pytest.approx(w) and p["KP"] * tune.G0 == pytest.approx(0.5)
    assert p["KD"] * tune.G0 * 2 * math.pi * tune.F_MODE == pytest.approx(2.0)
    q = tune.physical_params("PpfiController", {"f_c": 100.0, "r_f": 1.0, "zeta_f": 0.5, "g_ppf": 0.8})
    assert math.sqrt(q["ppf_a0"]) == pytest.approx(2 * math.pi * tune.F_MODE)
    assert q["ppf_a1"] / (2 * math.sqrt(q["ppf_a0"])) == pytest.approx(0.5)
    assert tune.G0 * q["ppf_b0"] / q["ppf_a0"] == pytest.approx(0.8)
    s = tune.physical_params(
        "LhosmcController", {"f_c": 1000.0, "r_beta": 2.0, "sw_share": 0.25, "bl": 0.5, "kf_r": 0.03}
    )
    assert s["phi1"] + s["k_sw"] / s["bl"] == pytest.approx(2 * math.pi * 1000.0)
    assert 1.0 / (2 * math.pi * s["beta"]) == pytest.approx(2000.0)
    # f_c is the loop frequency: a PID with only its integral has both -3 dB points there
    r = fair_study.loop_figures(
        "PidController",
        tune.physical_params("PidController", {"f_c": 15.0, "kp": 1e-6, "kd_mode": 1e-6, "r_tau": 10.0}),
    )
    assert r["bw_S"] == pytest.approx(15.0, rel=0.01) and r["bw_T"] == pytest.approx(15.0, rel=0.01)
    for sp in tune.PHYSICAL.values():
        assert sp["f_c"][:2] == tune.F_C  # the same loop-frequency range for every controller
        c = tune.box_centre(sp)
        assert all(lo <= c[k] <= hi for k, (lo, hi, _) in sp.items())
    with pytest.raises(ValueError, match="search space 'nat'"):
        tune.space_of("PidController", "nat")


def test_the_physical_box_holds_more_stable_pid_points_than_the_decade_box():
    native = tune.stable_share("PidController", "native", n=150, seed=3)
    phys = tune.stable_share("PidController", "physical", n=150, seed=3)
    assert native["nominal"] < 0.15 and phys["nominal"] > 2 * native["nominal"]


def test_the_stopping_rule():
    inf = math.inf
    # before 2/3 of the budget never
    assert not tune.plateau_reached([1.0] * 5, 9)
    # flat over the last third (3 of 9): stop
    assert tune.plateau_reached([2.0, 1.0, 1.0, 1.0, 1.0, 1.0], 9)
    # improved by 2 % over the last third: go on
    assert not tune.plateau_reached([2.0, 1.0, 1.0, 1.0, 1.0, 0.98], 9)
    # nothing feasible a third of the budget ago: go on
    assert not tune.plateau_reached([inf, inf, inf, 1.0, 1.0, 1.0], 9)


def _row(tag, ff, f, rms, mx, eps=0.0, member=0, chatter=0.001, div=False):
    return dict(
        tag=tag, ff=ff, eps=eps, member=member, frequency=f, rms=rms, max=mx, chatter=chatter, diverged=div
    )


def test_verdicts_of_a_seed_rank_feasible_designs_and_skip_diverged_runs():
    g = [_row("held", True, f, 0.1, 0.3) for f in tune_seeds.FREQS]
    g += [_row("held", True, 50.0, 0.105, 0.31, eps=e) for e in tune_seeds.EPS]
    p = [_row("held", ff, f, 0.5, 1.0) for f in tune_seeds.FREQS for ff in (True, False)]
    pid = [_row("held", True, f, 0.05, 0.2) for f in tune_seeds.FREQS]
    ev = {"GfntsmcController": g, "PpfiController": p, "PidController": pid}
    v = tune_seeds.verdicts_of_seed(
        ev, {"GfntsmcController": True, "PpfiController": True, "PidController": True}
    )
    assert v["C1"][0] is False and "PID" in v["C1"][1]
    assert v["C2"][0] is True and v["C3"][0] is True and v["C4"][0] is True
    # a PPF-I that diverged in every run is no data for C2 either; a GFNTSMC twice as bad fails it
    ev2 = dict(ev, PpfiController=[dict(r, diverged=not r["ff"]) for r in p])
    v2 = tune_seeds.verdicts_of_seed(ev2, {m: True for m in ev})
    assert v2["C2"][0] is True and "diverged (excluded)" in v2["C2"][1]
    ev2 = dict(ev, PpfiController=[dict(r, rms=0.15) for r in p])
    assert tune_seeds.verdicts_of_seed(ev2, {m: True for m in ev})["C2"][0] is False
    # PID without a feasible design is not ranked: C1 holds
    v = tune_seeds.verdicts_of_seed(
        ev, {"GfntsmcController": True, "PpfiController": True, "PidController": False}
    )
    assert v["C1"][0] is True
    # a diverged PID run is no data: with every PID run diverged C1 holds as well
    ev["PidController"] = [dict(r, diverged=True) for r in pid]
    v = tune_seeds.verdicts_of_seed(ev, {m: True for m in ev})
    assert v["C1"][0] is True
    # a large change under eps fails C3; a chatter share of 2 % fails C4
    ev["GfntsmcController"] = [dict(r, rms=0.2) if r["eps"] else dict(r, chatter=0.02) for r in g]
    v = tune_seeds.verdicts_of_seed(ev, {m: True for m in ev})
    assert v["C3"][0] is False and v["C4"][0] is False
    assert tune_seeds.diverged({"status": "ok", "saturated": 6, "steps": 100})
    assert not tune_seeds.diverged({"status": "ok", "saturated": 5, "steps": 100})


def test_tiny_campaign_writes_spreads_and_verdict_shares_and_resumes(tmp_path, monkeypatch, capsys):
    out = tmp_path / "camp"
    args = [
        "--seeds", "0", "1",
        "--models", "GfntsmcController", "PidController",
        "--trials", "3",
        "--members", "1",
        "--held-out", "2",
        "--held-out-sub", "1",
        "--jobs", "1",
        "--quiet",
        "--out", str(out),
    ]  # fmt: skip
    assert tune_seeds.main(args) == 0
    printed = capsys.readouterr().out
    assert "C1: holds for" in printed and "/2 seeds" in printed
    for s in (0, 1):
        for m in ("GfntsmcController", "PidController"):
            doc = json.loads((out / f"seed{s}" / f"{m}.json").read_text())
            assert doc["summary"]["seed"] == s and doc["summary"]["space"] == "physical"
            assert doc["summary"]["ensemble_seed"] == 0  # the same tuning plants for every seed
            h0 = doc["summary"]["history"][0]["x"]
            assert h0 == pytest.approx(tune.box_centre(tune.PHYSICAL[m]))  # the same start for all
            assert (out / f"seed{s}" / f"{m}.toml").is_file()
            rows = json.loads((out / "eval" / f"seed{s}_{m}.json").read_text())["rows"]
            assert {r["tag"] for r in rows} == {"held", "tuning"}
            held = [r for r in rows if r["tag"] == "held" and r["ff"] and not r["eps"]]
            assert len(held) == 2 * 2 + 1 * 2  # 50, 200 Hz on both members; 25, 100 Hz on the first
    summary = json.loads((out / "summary.json").read_text())
    assert set(summary["verdicts"]) == {"C1", "C2", "C3", "C4", "C5", "C6"}
    # C5 per seed: the settling runs of GFNTSMC and its linear law on every member, judged by
    # the settling report's rule on the median member
    c6 = list(fair_report.c6_verdict())
    for s in (0, 1):
        st = json.loads((out / "settle" / f"seed{s}.json").read_text())
        rows = st["rows"]
        assert len(rows) == (2 + 1) * 2  # (held-out + tuning members) x (design, linear law)
        g = json.loads((out / f"seed{s}" / "GfntsmcController.json").read_text())["summary"]["best"]
        assert st["settings"]["params"] == g["params"]
        med = {
            law: np.median([r["times"] for r in rows if r["tag"] == "held" and r["law"] == law], axis=0)
            for law in ("design", "linear")
        }
        want = fair_report.c5_verdict(med["design"], med["linear"])[0] and g["feasible"]
        assert summary["verdicts"]["C5"]["per_seed"][str(s)]["held"][0] == want
        assert summary["verdicts"]["C6"]["per_seed"][str(s)]["held"] == c6  # one run for all seeds
    assert set(summary["verdicts"]["C5"]["held_out_per_band"]) == {"0.01", "0.02", "0.05"}
    assert summary["verdicts"]["C1"]["held_out"].endswith("/2")
    j = summary["controllers"]["GfntsmcController"]["J"]
    if j["n"]:
        assert j["min"] <= j["median"] <= j["max"]
    rep = (out / "report.md").read_text()
    assert "held-out" in rep and "median [IQR]" in rep
    assert re.search(r"^\| C5 \| .* \| \d/2 \| \d/2 \|$", rep, re.M)
    assert re.search(r"^\| C6 \| .* \| [02]/2 \| [02]/2 \|$", rep, re.M)
    assert "C5 per band on the held-out plants" in rep
    assert (out / "j_spread.png").stat().st_size > 1000 and (out / "heldout_rms.png").stat().st_size > 1000

    # resume: nothing finished is redone ...
    def boom(*a, **k):
        raise AssertionError("a finished design was tuned again")

    monkeypatch.setattr(tune, "tune", boom)
    monkeypatch.setattr(tune_seeds, "settle_design", boom)
    assert tune_seeds.main(args) == 0
    # ... and an interrupted one (its file cut short) restarts cleanly
    monkeypatch.undo()
    f = out / "seed1" / "PidController.json"
    f.write_text(f.read_text()[:100])
    (out / "seed1" / "PidController.json.tmp999").write_text("{")  # a write cut short
    assert tune_seeds.main(args) == 0
    assert json.loads(f.read_text())["summary"]["seed"] == 1
    assert tune_seeds.main(args[:-2] + ["--out", str(out), "--held-out-sub", "5"]) == 2


def test_the_fair_report_carries_the_campaigns_error_bars(tmp_path):
    from pathlib import Path

    from nanopos.experiments import fair_report
    from nanopos.experiments.scenario import ScenarioError, load_scenario

    root = Path(__file__).resolve().parents[2]
    f = tmp_path / "fair_corners.toml"
    f.write_text((root / "scenarios" / "fair_corners.toml").read_text())
    (tmp_path / "tuned_corners").mkdir()
    (tmp_path / "tuned_corners" / "PidController.toml").write_text("[params]\nKP = 1.0\n")
    load_scenario(f)  # seeds_dir is a key of [tuned]
    meta = {"file": str(f)}
    lines = fair_report._seeds(meta)
    assert lines[0].startswith("## Error bars") and any("no `" in ln and "tune_seeds" in ln for ln in lines)
    d = tmp_path / "tuned_seeds_corners"
    d.mkdir()
    (d / "report.md").write_text("# title\n\n## J per controller\n\n| a | b |\n|---|---|\n| 1 [0-2] | x |\n")
    lines = fair_report._seeds(meta)
    assert "### J per controller" in lines and "| 1 [0-2] | x |" in lines and "# title" not in lines
    f.write_text(f.read_text().replace('seeds_dir = "tuned_seeds_corners"', "seeds_dir = 3"))
    with pytest.raises(ScenarioError, match="tuned.seeds_dir = 3"):
        load_scenario(f)


def test_settling_report_gives_the_three_bands_and_the_fastest(tmp_path):
    import numpy as np

    from nanopos.experiments import fair_report

    t = np.arange(0, 0.3, 5e-5)

    def csv(name, tau):
        # |e| = 10 um exp(-t / tau) after t = 0 (y_ref = 10): inside a band b of the step from
        # tau ln(1 / b) on
        y_ref = np.full_like(t, 10.0)
        y = y_ref - 10.0 * np.exp(-t / tau)
        np.savetxt(
            tmp_path / name, np.c_[t, y_ref, y], delimiter=",", header="time,ref.y_ref,plant.y", comments=""
        )
        return name

    cases = [
        {
            "id": name,
            "models": {"ctrl": model, "plant": "PiezoAxis"},
            "params": {"ctrl": {}},
            "status": "ok",
            "group": group,
            "vars": {"plant.param_set": "exact"},
            "csv": csv(name + ".csv", tau),
        }
        for name, model, group, tau in (
            ("g", "GfntsmcController", "settle", 1e-3),
            ("lin", "GfntsmcController", "settle_linear", 0.5e-3),
        )
    ]
    text = fair_report.make_settling_report(tmp_path, {"cases": cases}, [])
    # 1 / 2 / 5 % of the step: tau ln(100), ln(50), ln(20), on the 50 us grid
    row = next(ln for ln in text.splitlines() if ln.startswith("| exact | GFNTSMC |"))
    assert "4.65 / 3.95 / 3.00 ms" in row
    assert "* exact, initial error 10 um, 2 % band: GFNTSMC linear law" in text
