"""nanopos tune at a tiny budget (the CI variant of the committed run), the evaluation
function the executors call, and the closed-loop bandwidth figures."""

import json
import math
import pickle

import pytest

from nanopos.experiments import tune
from nanopos.physics.bench import BENCH
from nanopos.studies import fair_study


def test_integral_loop_bandwidths_match_the_first_order_formula():
    # u = KI * integral of (y_ref/5 - y_s): loop gain k = KI d / 5 [1/s] below the modes, so
    # S = s/(s + k), T = k/(s + k): both cross 1/sqrt(2) at w = k.  At 10 Hz the first mode
    # adds (10/716)^2 = 2e-4 and the ZOH / Pade phase 2 pi 10 * 75 us = 5e-3 rad: 1 % covers it
    KI = 100.0
    r = fair_study.loop_figures("PidController", dict(KP=0.0, KI=KI, KD=0.0))
    f_k = KI * 3.2 / 5.0 / (2 * math.pi)
    assert r["bw_S"] == pytest.approx(f_k, rel=0.01)
    assert r["bw_T"] == pytest.approx(f_k, rel=0.01)
    # max |S| sits at the 716 Hz mode: |L| = k / w1 / (2 zeta) = 0.356 there at -180 deg from the
    # integrator and the mode (|S| = 1/(1 - 0.356) = 1.553), less the delay's ~19 deg of extra lag
    # (ZOH + Pade, 75 us at 716 Hz), which lowers it to 1.485: the value lies between
    assert r["stable"] and 1.48 <= r["S_max"] <= 1.56
    assert r["f_S_max"] == pytest.approx(716.0, rel=0.02)


def test_evaluate_is_a_plain_picklable_deterministic_function():
    case = {"model": "PidController", "plant": dict(BENCH), "frequency": 200.0}
    fn = pickle.loads(pickle.dumps(fair_study.evaluate))
    a = fn({"feedforward": True}, case)
    b = fair_study.evaluate({"feedforward": True}, pickle.loads(pickle.dumps(case)))
    assert a == b and a["status"] in ("ok", "failed")
    # the published PID with feedforward on the bench at 200 Hz: the current limit acts
    assert a["limited"] > 0 or a["status"] == "failed"


def test_shipped_points_lie_in_their_spaces_and_map_back():
    for m, space in tune.SPACES.items():
        x = tune.shipped_point(m)
        assert set(x) == set(space)
        p = tune.controller_params(m, x)
        fair_study.loop_figures(m, p, margins=False)  # a valid controller


def test_constraints_reject_the_published_ppfi_margin():
    # PPF-I as published: gain margin 1.16 on the nominal plant, so gm > 0 (violated)
    p = tune.controller_params("PpfiController", tune.shipped_point("PpfiController"))
    lin = fair_study.loop_figures("PpfiController", p)
    sc = tune.score("PpfiController", p, [], lin, [])
    assert sc["constraints"]["gm"] == pytest.approx(2.0 - lin["gm_up"]) and lin["gm_up"] < 1.2
    assert not sc["feasible"]


def test_tiny_budget_run_writes_params_plot_and_history(tmp_path):
    rc = tune.main(
        [
            "--models",
            "PidController",
            "--trials",
            "3",
            "--members",
            "2",
            "--jobs",
            "1",
            "--out",
            str(tmp_path),
        ]
    )
    assert rc == 0
    params = tune.read_params(tmp_path / "PidController.toml")
    assert set(params) >= {"KP", "KI", "KD", "tau_d", "feedforward"}
    h = json.loads((tmp_path / "tuning.json").read_text())["summaries"][0]
    assert h["trials"] == 3 and len(h["history"]) == 3
    assert h["history"][0]["x"] == tune.shipped_point("PidController")  # trial 0: the shipped set
    assert (tmp_path / "convergence.png").stat().st_size > 1000
    assert tune.main(["--trials", "0"]) == 2
