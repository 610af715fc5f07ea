"""``nanopos tune``: every controller's free parameters by the same optimiser, budget,
objective and constraints.

    nanopos tune [--models M ...] [--trials N] [--members K] [--seed S] [--jobs J] [--out DIR]
                 [--corner-time T]   # tune on triangles with jerk-limited corners (T [s])
                 [--scenario FILE]   # with --models X: a user FMU [models.X] of FILE (below)

Optimiser: optuna's TPE sampler (seeded, multivariate, with constraints), N trials per
controller; trial 0 is the controller's shipped / published parameter set, so each
search starts where its controller stands today.  One trial = one parameter set = the
same closed-loop evaluations for every controller:

* **objective** ``J = sqrt(P95_50 * P95_200)`` [um]: ``P95_f`` is the 95th percentile
  over the Monte-Carlo ensemble (``physics.bench.ensemble(K, seed)``, member 0 the
  ``bench`` preset) of the RMS tracking error of a +/-10 um triangle at f = 50 and
  200 Hz, the inverse Bouc-Wen feedforward on (the same for all); the geometric mean
  weighs a relative gain at either frequency alike;
* **constraints** (each ``<= 0`` when met; a trial is feasible when all are met):
  ``stable`` (every ensemble run bounded and every member's linear loop stable),
  ``gm`` (gain margins on the nominal plant: up >= 2, down <= 1/2), ``pm`` (phase
  margin >= 30 deg), ``chatter`` (< 1 % of the u energy above 5 kHz in every run),
  ``amp`` (the amplifier is slew-saturated -- at its current limit for a whole step --
  in at most 1 % of the measured steps of every run: the demand stays inside what it can
  deliver but for a step at a corner), ``sat`` (no step clamped at +/-u_max).

A point whose nominal linear loop is unstable is not simulated (it could only diverge);
it still counts as one trial of the budget.  Runs go through
:func:`nanopos.experiments.runner.task_pool` (the runner's worker processes) with
:func:`nanopos.studies.fair_study.evaluate`, a plain function of ``(params, case)``.

Output in DIR (default ``scenarios/tuned``): ``<Model>.toml`` (the best feasible
parameters, or the best infeasible one marked so, with J, the constraints, the budget),
``tuning.json`` (every trial), ``convergence.png`` (best feasible J against trials).
``tuning.json`` keeps the summaries of the models it holds that this run does not tune.

**A user's own controller FMU** (docs/own-fmu.md) is tuned when it is asked for by name
(``--models X --scenario FILE``) and FILE's ``[models.X]`` has a ``tune`` box of its own
parameters (``tune = { Kp = [0.15, 15.0, "log"] }``).  The same optimiser, budget,
objective, ensemble and stopping rule; trial 0 = its start values (``params``, else the
FMU's); each run is the FMU in our loop (ScanReference and PiezoAxis FMUs of the scenario's
``fmus`` kind, through the per-case child process of :mod:`.own_fmu`), measured by the same
:func:`nanopos.studies.fair_study.window_metrics`.  The constraints that need the
controller's linear model -- ``gm``, ``pm`` and the linear-loop part of ``stable`` -- cannot
be evaluated for a foreign FMU: they are left out of its feasibility and named in its
files (``not_evaluated``); ``stable`` counts its failed or diverged runs.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import numpy as np

from ..cosim.registry import core_class, make_core
from ..physics.bench import BENCH, ensemble
from ..studies.analysis import max_abs_pole
from ..studies.fair_study import (
    _REC,
    CONNECTIONS,
    _times,
    evaluate,
    loop_figures,
    member_axis,
    window_metrics,
)

__all__ = [
    "SPACES",
    "controller_params",
    "tuning_cases",
    "score",
    "tune",
    "main",
    "write_params",
    "read_params",
    "evaluate_user",
    "score_user",
    "user_target",
    "NOT_EVALUATED",
]

TUNE_FREQS = (50.0, 200.0)
#: the amplifier may be slew-saturated (at its current limit for a whole step) in at most
#: this share of the measured steps of any run (a step at a corner)
AMP_SHARE = 0.01
CHATTER_MAX = 0.01  # share of the u energy above 5 kHz
# every constraint value is scaled to its bound (1 = violated by the bound itself), so that
# the least-violating point of an infeasible search weighs them alike
MODELS = ("GfntsmcController", "LhosmcController", "PidController", "PpfiController")

_2PI = 2.0 * math.pi
#: the free parameters of each controller and their shipped / published values; the search
#: space of every one is the same relative width for all four controllers: one decade either
#: side of that value, log scale (alpha at most 1).  Names that are not controller parameters
#: are mapped by :func:`controller_params` (f_beta: beta = 1/(2 pi f_beta) [Hz]; f_phi1:
#: phi1 = 2 pi f_phi1 [Hz]; phi2_rel, phi3_rel: phi2, phi3 / phi1).
FREE = {
    "GfntsmcController": ("f_beta", "f_phi1", "alpha", "phi2_rel", "phi3_rel", "kf_r"),
    "LhosmcController": ("f_beta", "f_phi1", "k_sw", "bl", "kf_r"),
    "PidController": ("KP", "KI", "KD", "tau_d"),
    "PpfiController": ("ppf_b0", "ppf_a1", "ppf_a0", "KI"),
}
SPAN = 10.0
CAPS = {"alpha": 1.0}
#: tau_d = 0 (published: no derivative filter) is searched from 1e-6 s (< h/50: no filter)
FLOORS = {"tau_d": 1e-6}


def _spaces():
    out = {}
    for m, names in FREE.items():
        x0 = _shipped_raw(m)
        sp = {}
        for n in names:
            c = max(x0[n], FLOORS.get(n, 0.0))
            lo, hi = c / SPAN, c * SPAN
            if n in FLOORS and x0[n] < FLOORS[n]:
                lo, hi = FLOORS[n], FLOORS[n] * SPAN**2.7  # 1e-6 .. 5e-4 s
            sp[n] = (lo, min(hi, CAPS.get(n, math.inf)), True)
        out[m] = sp
    return out


def controller_params(model: str, x: dict) -> dict:
    """Search point -> controller parameters (feedforward on)."""
    p = dict(x)
    if "f_beta" in p:
        p["beta"] = 1.0 / (_2PI * p.pop("f_beta"))
    if "f_phi1" in p:
        p["phi1"] = _2PI * p.pop("f_phi1")
    if "phi2_rel" in p:
        p["phi2"] = p.pop("phi2_rel") * p["phi1"]
    if "phi3_rel" in p:
        p["phi3"] = p.pop("phi3_rel") * p["phi1"]
    p["feedforward"] = True
    return p


def _shipped_raw(model: str) -> dict:
    d = core_class(model).PARAM_DEFAULTS
    x = {}
    for k in FREE[model]:
        if k == "f_beta":
            x[k] = 1.0 / (_2PI * d["beta"])
        elif k == "f_phi1":
            x[k] = d["phi1"] / _2PI
        elif k == "phi2_rel":
            x[k] = d["phi2"] / d["phi1"]
        elif k == "phi3_rel":
            x[k] = d["phi3"] / d["phi1"]
        else:
            x[k] = float(d[k])
    return x


def shipped_point(model: str) -> dict:
    """The controller's shipped defaults as a search point (trial 0)."""
    lo_hi = SPACES[model]
    return {k: min(max(v, lo_hi[k][0]), lo_hi[k][1]) for k, v in _shipped_raw(model).items()}


SPACES = _spaces()


# ---- the physical search boxes --------------------------------------
#: loop gain of the sensor-volt baselines below the modes: d / sensor_gain [V/V]
G0 = 3.2 / 5.0
#: the first mode of the reference plant [Hz]
F_MODE = 716.0
#: the one range every controller's loop frequency ``f_c`` is searched over [Hz] (log)
F_C = (20.0, 2000.0)
#: every controller's physical coordinates: ``f_c`` (its loop frequency: the linear reaching
#: slope of the SMCs, the integral crossover g0 KI / 2 pi of PID and PPF-I) over the same
#: range :data:`F_C`, and its shape coordinates as ratios / dimensionless loop gains, each a
#: decade either side of 1 or of a physically neutral value (see docs/fair.md, "Search boxes")
PHYSICAL = {
    "GfntsmcController": {
        "f_c": (*F_C, True),  # phi1 = 2 pi f_c
        "r_beta": (0.3, 30.0, True),  # surface corner 1/(2 pi beta) over f_c
        "alpha": (0.02, 1.0, True),
        "phi2_rel": (0.0005, 0.05, True),
        "phi3_rel": (0.005, 0.5, True),
        "kf_r": (0.003, 0.3, True),
    },
    "LhosmcController": {
        "f_c": (*F_C, True),  # linear slope phi1 + k_sw / bl = 2 pi f_c
        "r_beta": (0.3, 30.0, True),
        "sw_share": (0.01, 0.9, True),  # share of that slope from the switching term
        "bl": (0.1, 10.0, True),
        "kf_r": (0.003, 0.3, True),
    },
    "PidController": {
        "f_c": (*F_C, True),  # g0 KI = 2 pi f_c
        "kp": (0.03, 3.0, True),  # g0 KP: the proportional loop gain
        "kd_mode": (0.1, 10.0, True),  # derivative loop gain at the mode: g0 KD 2 pi F_MODE
        "r_tau": (1.0, 100.0, True),  # derivative filter corner 1/(2 pi tau_d) over F_MODE
    },
    "PpfiController": {
        "f_c": (*F_C, True),  # g0 KI = 2 pi f_c
        "r_f": (0.3, 3.0, True),  # PPF filter frequency sqrt(a0) / 2 pi over the 716 Hz mode
        "zeta_f": (0.1, 2.0, True),  # PPF filter damping a1 / (2 sqrt(a0))
        "g_ppf": (0.1, 0.99, True),  # damping loop's DC gain g0 b0 / a0 (< 1: positive feedback)
    },
}


def physical_params(model: str, x: dict) -> dict:
    """A point of the physical box -> the controller's parameters (feedforward on)."""
    w = _2PI * x["f_c"]
    if model == "GfntsmcController":
        return {
            "beta": 1.0 / (w * x["r_beta"]),
            "phi1": w,
            "alpha": x["alpha"],
            "phi2": x["phi2_rel"] * w,
            "phi3": x["phi3_rel"] * w,
            "kf_r": x["kf_r"],
            "feedforward": True,
        }
    if model == "LhosmcController":
        return {
            "beta": 1.0 / (w * x["r_beta"]),
            "phi1": w * (1.0 - x["sw_share"]),
            "k_sw": w * x["sw_share"] * x["bl"],
            "bl": x["bl"],
            "kf_r": x["kf_r"],
            "feedforward": True,
        }
    if model == "PidController":
        w1 = _2PI * F_MODE
        return {
            "KP": x["kp"] / G0,
            "KI": w / G0,
            "KD": x["kd_mode"] / (G0 * w1),
            "tau_d": 1.0 / (w1 * x["r_tau"]),
            "feedforward": True,
        }
    if model == "PpfiController":
        wf = _2PI * F_MODE * x["r_f"]
        return {
            "ppf_a0": wf * wf,
            "ppf_a1": 2.0 * x["zeta_f"] * wf,
            "ppf_b0": x["g_ppf"] * wf * wf / G0,
            "KI": w / G0,
            "feedforward": True,
        }
    raise ValueError(f"physical_params: model {model!r} not one of {', '.join(MODELS)}")


def box_centre(space: dict) -> dict:
    """The centre of a box: the geometric mean of each log range, the mean of a linear one."""
    return {k: math.sqrt(lo * hi) if lg else 0.5 * (lo + hi) for k, (lo, hi, lg) in space.items()}


def to_params(model: str, x: dict, space: str = "physical") -> dict:
    """A search point of the named space (``physical`` or ``native``) -> controller parameters."""
    if space == "physical":
        return physical_params(model, x)
    if space == "native":
        return controller_params(model, x)
    raise ValueError(f"search space {space!r}: allowed 'physical' or 'native'")


def space_of(model: str, space: str = "physical") -> dict:
    if space not in ("physical", "native"):
        raise ValueError(f"search space {space!r}: allowed 'physical' or 'native'")
    return (PHYSICAL if space == "physical" else SPACES)[model]


def stable_share(model: str, space: str = "physical", n: int = 200, seed: int = 0, members: int = 0) -> dict:
    """Share of ``n`` points drawn uniformly (log where the box is log) from the box whose
    linear loop is stable on the nominal plant (``nominal``), and (``members`` > 0) the share
    also stable on every member of the tuning ensemble ``ensemble(members, 0)`` (the tuner's
    ``stable`` constraint before simulation)."""
    rng = np.random.default_rng(seed)
    sp = space_of(model, space)
    plants = [member_axis(p) for p in ensemble(members, 0)] if members else []
    nominal = every = 0
    for _ in range(n):
        x = {
            k: float(math.exp(rng.uniform(math.log(lo), math.log(hi))) if lg else rng.uniform(lo, hi))
            for k, (lo, hi, lg) in sp.items()
        }
        core = make_core(model, **{**to_params(model, x, space), "feedforward": False})
        from ..physics.linear import linear_axis

        if max_abs_pole(core, linear_axis()) < 1.0:
            nominal += 1
            if all(max_abs_pole(core, ax, d=d) < 1.0 for ax, d in plants):
                every += 1
    out = {"model": model, "space": space, "n": n, "seed": seed, "nominal": nominal / n}
    if members:
        out.update(members=members, ensemble=every / n)
    return out


def tuning_cases(
    model: str, members: int, seed: int, freqs=TUNE_FREQS, corner_time: float = 0.0
) -> list[dict]:
    plants = ensemble(members, seed)
    ref = {"corner_time": corner_time} if corner_time > 0.0 else None
    return [
        {"model": model, "plant": p, "frequency": f, "member": i, "ref": ref}
        for i, p in enumerate(plants)
        for f in freqs
    ]


def _run_figures(runs: list[dict]):
    """What a trial's closed-loop runs give, for built-in and user controllers alike: the
    successful runs, the number failed, P95 per frequency, J and the run constraints."""
    ok = [r for r in runs if r.get("status") == "ok"]
    p95 = {}
    for f in TUNE_FREQS:
        v = [r["rms"] if r.get("status") == "ok" else 100.0 for r in runs if r["frequency"] == f]
        p95[f] = float(np.percentile(v, 95)) if v else 100.0
    J = math.sqrt(p95[TUNE_FREQS[0]] * p95[TUNE_FREQS[1]])
    cons = {
        "chatter": (max((r["chatter"] for r in ok), default=1.0) - CHATTER_MAX) / CHATTER_MAX
        if runs
        else 1.0,
        "amp": (max((r["limited"] / r["steps"] for r in ok), default=1.0) - AMP_SHARE) / AMP_SHARE
        if runs
        else 1.0,
        "sat": max((r["saturated"] / r["steps"] for r in ok), default=1.0) / AMP_SHARE if runs else 1.0,
    }
    return ok, len(runs) - len(ok), p95, J, cons


def score(model: str, params: dict, runs: list[dict], lin: dict, plants: list[dict]) -> dict:
    """Objective and constraint values of one trial (module doc)."""
    ok, failed, p95, J, run_cons = _run_figures(runs)
    member_unstable = 0
    for p in plants:
        ax, d = member_axis(p)
        if max_abs_pole(make_core(model, **{**params, "feedforward": False}), ax, d=d) >= 1.0:
            member_unstable += 1
    gm_up, gm_low, pm = lin.get("gm_up", 0.0), lin.get("gm_low", 1.0), lin.get("pm", -180.0)
    if not math.isfinite(pm):
        pm = -180.0 if not lin.get("stable") else 90.0  # no gain crossover: |L| < 1 everywhere
    cons = {
        "stable": float(failed + member_unstable + (0 if lin.get("stable") else 1)),
        "gm": max(0.0, 2.0 - gm_up) + max(0.0, gm_low - 0.5),
        "pm": (30.0 - pm) / 30.0,
        **run_cons,
    }
    return _scored(J, p95, cons, ok)


def _scored(J, p95, cons: dict, ok: list[dict]) -> dict:
    """What :func:`score` and :func:`score_user` return: J, the P95s, the constraints, whether
    all hold and the worst RMS per tuning frequency of the runs ``ok``."""
    return {
        "J": J,
        "p95": p95,
        "constraints": cons,
        "feasible": all(v <= 0.0 for v in cons.values()),
        "worst_rms": {
            f: max((r["rms"] for r in ok if r["frequency"] == f), default=math.inf) for f in TUNE_FREQS
        },
    }


#: the constraints a user FMU cannot be held to: they need the controller's linear model
NOT_EVALUATED = ("gm", "pm", "stable (linear loops)")


def score_user(runs: list[dict]) -> dict:
    """:func:`score` for a user FMU: the same J and run constraints; ``stable`` counts its
    failed or diverged runs (:data:`NOT_EVALUATED`: no linear model to check)."""
    ok, failed, p95, J, run_cons = _run_figures(runs)
    return _scored(J, p95, {"stable": float(failed), **run_cons}, ok)


def evaluate_user(job: dict, params: dict, case: dict) -> dict:
    """:func:`nanopos.studies.fair_study.evaluate` for a user FMU (``job`` from
    :func:`user_target`): the same triangle, plant and window, run through the FMUs in the
    per-case child process; a crash, hang or FMI error of the FMU is a failed run."""
    from .case_run import run_one
    from .scenario_cases import Case

    h, f = job["step"], case["frequency"]
    amp = case.get("amplitude", 10.0)
    n, a = _times(f, h, case.get("transient_periods", 2))
    ref = {"waveform": 0, "frequency": f, "amplitude": amp, **(case.get("ref") or {})}
    comps = {
        "ref": ("ScanReference", ref),
        "ctrl": (job["model"], dict(params)),
        "plant": ("PiezoAxis", dict(case["plant"])),
    }
    cid = f"tune_{job['model']}_m{case.get('member', 0)}_f{f:g}"
    c = Case(cid, "tune", {}, comps, n * h, a * h, 1.0 / f, list(_REC))
    info, res = run_one(job["ctx"], c, job["fmus"], traces=True)
    out = {"model": job["model"], "frequency": f}
    if res is None or info.get("status") != "ok":
        out.update(status="failed", error=info.get("error", "failed"))
        return out
    out.update(window_metrics(res, n, a, amp, h))
    return out


def user_target(scenario, model: str, fmus: dict | None = None) -> dict:
    """What tuning the user model ``model`` of the scenario file ``scenario`` needs: its
    box, trial 0 (its start values, clipped into the box) and the job of
    :func:`evaluate_user`.  A model that cannot be tuned is a one-line
    :class:`~.scenario_errors.ScenarioError` (file, key, value, what is allowed)."""
    from ..studies.analysis import H_DEFAULT
    from . import own_fmu
    from .scenario import load_scenario
    from .scenario_errors import ScenarioError

    sc = load_scenario(scenario)
    f = str(sc.path)
    if model not in sc.models:
        raise ScenarioError(
            f,
            "models",
            model,
            f"no [models.{model}] table; the scenario's user models: {sorted(sc.models)}, "
            f"built-in controllers: {list(MODELS)}",
        )
    um = sc.models[model]
    if not um.tune:
        raise ScenarioError(
            f,
            f"models.{model}.tune",
            None,
            'missing: the box to search, e.g. tune = { Kp = [0.1, 10.0, "log"] } (its own parameters)',
        )
    view = own_fmu.variables_view(um)
    for port, caus in (("y_ref", "input"), ("dy_ref", "input"), ("y_s", "input"), ("u", "output")):
        v = view.get(port)
        if v is None or v.causality != caus or v.type != "Real":
            raise ScenarioError(
                f,
                f"models.{model}.ports.{port}",
                um.ports.get(port, port),
                f"a tuned controller needs a Real {caus} for the loop's {port!r} "
                "(the loop of docs/own-fmu.md: y_ref, dy_ref, y_s in, u out)",
            )
    if um.step_size is not None and not own_fmu.whole_multiple(H_DEFAULT, um.step_size):
        raise ScenarioError(
            f,
            f"models.{model}.fmu",
            um.fmu_name,
            f"a fixed-step FMU with stepSize {um.step_size!r} s: the tuning step "
            f"{H_DEFAULT!r} s must be a whole multiple of it",
        )
    if fmus is None:
        from .runner import fmu_paths

        fmus = {m: str(p) for m, p in fmu_paths(build=True, kind=sc.fmus).items()}
    start = {}
    for p, (lo, hi, lg) in um.tune.items():
        v = um.params.get(p, um.variables[p].start)
        try:
            v = float(v)
        except (TypeError, ValueError):
            v = math.sqrt(lo * hi) if lg else 0.5 * (lo + hi)
        start[p] = min(max(v, lo), hi)
    ctx = {
        "step": H_DEFAULT,
        "connections": [tuple(c) for c in CONNECTIONS],
        "coupling": "gauss-seidel",
        "order": ["ref", "ctrl", "plant"],
        "metrics": {"error": ["plant.y", "ref.y_ref"], "control": "ctrl.u", "saturation": "plant.saturated"},
        **own_fmu.context(sc),
    }
    job = {"model": model, "step": H_DEFAULT, "ctx": ctx, "fmus": own_fmu.add_user_fmus(sc, dict(fmus))}
    return {
        "space": dict(um.tune),
        "start": start,
        "job": job,
        "fmu": str((getattr(sc, "raw", None) or {}).get("models", {}).get(model, {}).get("fmu", um.fmu_name)),
        "sha256": um.sha256,
        "scenario": f,
    }


def _trial_user(x, cases, pool, job):
    params = dict(x)
    runs = list(pool.map(evaluate_user, [job] * len(cases), [params] * len(cases), cases))
    sc = score_user(runs)
    sc["lin"] = {}
    return params, sc, len(runs)


def _trial(model, x, cases, plants, pool, space="native"):
    params = to_params(model, x, space)
    try:
        lin = loop_figures(model, params)
    except (ValueError, np.linalg.LinAlgError) as exc:
        return (
            params,
            {"J": 1e3, "constraints": {"stable": 1.0}, "feasible": False, "error": str(exc), "p95": {}},
            0,
        )
    runs = []
    if lin["stable"]:
        runs = list(pool.map(evaluate, [params] * len(cases), cases))
    # an unstable nominal loop is not simulated: its "stable" value grows with max|z| - 1 so
    # that the sampler learns how far from stability it was
    sc = (
        score(model, params, runs, lin, plants)
        if runs
        else {
            "J": 1e3,
            "p95": {},
            "feasible": False,
            "constraints": {
                "stable": 1.0 + 100.0 * (lin["max_abs_z"] - 1.0),
                "gm": 1.0,
                "pm": 1.0,
                "chatter": 1.0,
                "amp": 1.0,
                "sat": 1.0,
            },
        }
    )
    sc["lin"] = {k: v for k, v in lin.items() if isinstance(v, (int, float, bool))}
    return params, sc, len(runs)


#: the stopping rule, the same for every controller: after at least 2/3 of the budget, stop
#: when the best feasible J improved by less than this share over the last third of the budget
PLATEAU = 0.01


def plateau_reached(best_js: list[float], budget: int, rel: float = PLATEAU) -> bool:
    """The stopping rule on the running best feasible J (inf while none is feasible): at
    least 2/3 of ``budget`` trials done, a feasible point already a third of the budget ago,
    and the best J improved by less than ``rel`` since then."""
    k, w = len(best_js), max(1, budget // 3)
    if k < budget - w or k <= w:
        return False
    then, now = best_js[k - 1 - w], best_js[-1]
    return math.isfinite(then) and now >= then * (1.0 - rel)


def tune(
    model: str,
    trials: int,
    members: int,
    seed: int,
    pool,
    log=print,
    corner_time: float = 0.0,
    space: str = "native",
    start: str = "shipped",
    ensemble_seed: int | None = None,
    stop_rule: bool = False,
    user: dict | None = None,
) -> dict:
    """One controller's search (module doc); returns the summary written to the files.

    ``space``: ``native`` (a decade either side of each shipped parameter, the committed
    runs) or ``physical`` (:data:`PHYSICAL`); ``start``: ``shipped`` (trial 0 = the shipped
    set) or ``centre`` (trial 0 = the box centre); ``ensemble_seed``: the tuning ensemble's
    seed (default: ``seed``, as the committed runs); ``stop_rule``: stop early by
    :func:`plateau_reached`; ``user``: a user FMU's target (:func:`user_target`): its box,
    trial 0 = its start values, its runs through the FMUs."""
    import warnings

    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=FutureWarning, module="optuna")
    if start not in ("shipped", "centre") and user is None:
        raise ValueError(f"start policy {start!r}: allowed 'shipped' or 'centre'")
    es = seed if ensemble_seed is None else ensemble_seed
    cases = tuning_cases(model, members, es, corner_time=corner_time)
    plants = ensemble(members, es)
    if user is not None:
        space_name, space, start = "user", user["space"], "start values"
    else:
        space_name, space = space, space_of(model, space)

    def constraints(trial):
        return trial.user_attrs["constraints"]

    sampler = optuna.samplers.TPESampler(
        seed=seed,
        multivariate=True,
        constraints_func=constraints,
        n_startup_trials=min(10, max(1, trials // 5)),
    )
    study = optuna.create_study(direction="minimize", sampler=sampler)
    if user is not None:
        study.enqueue_trial(user["start"])
    elif start == "shipped" and space_name == "native":
        study.enqueue_trial(shipped_point(model))
    elif start == "centre":
        study.enqueue_trial(box_centre(space))
    else:
        raise ValueError("start policy 'shipped' is defined on the native space only")
    history, n_runs, best_js, stopped = [], 0, [], None
    t0 = time.perf_counter()
    for k in range(trials):
        tr = study.ask()
        x = {n: tr.suggest_float(n, lo, hi, log=lg) for n, (lo, hi, lg) in space.items()}
        if user is not None:
            params, sc, nr = _trial_user(x, cases, pool, user["job"])
        else:
            params, sc, nr = _trial(model, x, cases, plants, pool, space_name)
        n_runs += nr
        cons = sc["constraints"]
        tr.set_user_attr("constraints", [cons[c] for c in sorted(cons)])
        study.tell(tr, min(sc["J"], 1e3))
        history.append({"trial": k, "x": x, "params": params, **sc})
        best = _best(history)
        best_js.append(best["J"] if best else math.inf)
        if stop_rule and plateau_reached(best_js, trials):
            stopped = k + 1
            if log:
                log(
                    f"{model}: stopped after {k + 1}/{trials} trials (best J moved < 1 % over the last third)"
                )
            break
        if log and (k % 10 == 0 or k == trials - 1):
            log(
                f"{model} trial {k + 1}/{trials}: J = {sc['J']:.4g} um "
                f"({'feasible' if sc['feasible'] else 'infeasible'}); best feasible "
                f"{best['J']:.4g} um"
                if best
                else f"{model} trial {k + 1}/{trials}: none feasible yet"
            )
    wall = time.perf_counter() - t0
    best = _best(history)

    # no feasible point: the least-violating one among the simulated and stable ones first
    def violation(h):
        c = h["constraints"]
        return (c.get("stable", 1.0) > 0.0, sum(min(max(0.0, v), 10.0) for v in c.values()), h["J"])

    chosen = best or min(history, key=violation)
    extra = {}
    if user is not None:
        extra = {
            "not_evaluated": list(NOT_EVALUATED),
            "fmu": user["fmu"],
            "sha256": user["sha256"],
            "scenario": user["scenario"],
            "box": {k: list(v) for k, v in user["space"].items()},
        }
    return {
        "model": model,
        "trials": trials,
        "members": members,
        "seed": seed,
        "corner_time": corner_time,
        "space": space_name,
        "start": start,
        "ensemble_seed": es,
        "stopped_after": stopped,
        "trials_run": len(history),
        "frequencies": list(TUNE_FREQS),
        "closed_loop_runs": n_runs,
        "wall_s": wall,
        "feasible": best is not None,
        "best": chosen,
        "history": history,
        **extra,
    }


def _best(history):
    feas = [h for h in history if h["feasible"]]
    return min(feas, key=lambda h: h["J"]) if feas else None


def _toml_value(v):
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, int):
        return str(v)
    return repr(float(v))


def write_params(path: Path, summary: dict) -> None:
    """``<Model>.toml``: ``[params]`` of the chosen trial, with what it scored."""
    b = summary["best"]
    lines = [
        f"# {summary['model']} tuned by `nanopos tune` (optuna TPE, seed {summary['seed']}):",
        f"# {summary['trials']} trials, {summary['closed_loop_runs']} closed-loop runs, "
        f"ensemble of {summary['members']} bench plants x {summary['frequencies']} Hz, "
        f"{summary['wall_s']:.0f} s"
        + (
            f", triangle corners rounded over {summary['corner_time']:g} s"
            if summary.get("corner_time")
            else ""
        ),
        f"# J = sqrt(P95_50 P95_200) = {b['J']:.5g} um; P95 RMS "
        + ", ".join(f"{f:g} Hz {v:.4g} um" for f, v in b.get("p95", {}).items()),
        "# constraints (<= 0 met): " + ", ".join(f"{k} {v:.3g}" for k, v in b["constraints"].items()),
        f"# feasible: {'yes' if b['feasible'] else 'NO (best infeasible point: least violation)'}",
        *(
            [
                f"# a user FMU ({summary['fmu']}, sha256 {summary['sha256'][:16]}...), box "
                + ", ".join(
                    f"{k} {lo:g}..{hi:g}{' log' if lg else ''}" for k, (lo, hi, lg) in summary["box"].items()
                ),
                "# not evaluated (foreign FMU, no linear model): " + ", ".join(summary["not_evaluated"]),
            ]
            if summary.get("not_evaluated")
            else []
        ),
        f"model = {summary['model']!r}".replace("'", '"'),
        f"feasible = {_toml_value(bool(b['feasible']))}",
        f"J_um = {b['J']!r}",
        "",
        "[params]",
    ]
    for k, v in b["params"].items():
        lines.append(f"{k} = {_toml_value(v)}")
    path.write_text("\n".join(lines) + "\n")


def read_params(path) -> dict:
    """The ``[params]`` table of a file written by :func:`write_params`."""
    try:
        import tomllib
    except ModuleNotFoundError:
        import tomli as tomllib
    return dict(tomllib.loads(Path(path).read_text())["params"])


def plot_convergence(path: Path, summaries: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.2))
    for i, s in enumerate(summaries):
        best, best_st, ys, ys_st = math.inf, math.inf, [], []
        for h in s["history"]:
            if h["feasible"]:
                best = min(best, h["J"])
            if h["constraints"].get("stable", 1.0) <= 0.0:
                best_st = min(best_st, h["J"])
            ys.append(best)
            ys_st.append(best_st)
        k = np.arange(1, len(ys) + 1)
        name = s["model"].replace("Controller", "")
        ax.step(k, ys, where="post", color=f"C{i}", label=f"{name}: feasible")
        ax.step(
            k,
            ys_st,
            where="post",
            color=f"C{i}",
            ls=":",
            lw=1.0,
            label=f"{name}: stable, other constraints ignored",
        )
    ax.set_yscale("log")
    ax.set_xlabel("trial (closed-loop evaluations of one parameter set)")
    ax.set_ylabel("best J = sqrt(P95 RMS 50 Hz x 200 Hz) [um]")
    ax.set_title("nanopos tune: equal budget, same objective and constraints")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def _merge_previous(path: Path, summaries: list, wall: float):
    """This run's summaries after those of ``path`` (an earlier tuning.json) for the models
    this run did not tune, so that tuning one more model into a folder keeps the others;
    the wall time is then the sum of the summaries' own."""
    try:
        old = json.loads(path.read_text())["summaries"]
    except (OSError, ValueError, KeyError, TypeError):
        return summaries, wall
    now = {s["model"] for s in summaries}
    kept = [s for s in old if isinstance(s, dict) and s.get("model") not in now]
    if not kept:
        return summaries, wall
    merged = kept + summaries
    return merged, float(sum(s.get("wall_s", 0.0) for s in merged))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="nanopos tune", description=__doc__.split("\n\n")[0])
    ap.add_argument(
        "--models",
        nargs="+",
        default=list(MODELS),
        metavar="MODEL",
        help=f"built-in controllers ({', '.join(MODELS)}; default all) or, with --scenario, "
        "user models [models.X] of that file that have a tune table",
    )
    ap.add_argument(
        "--scenario",
        metavar="FILE",
        help="the scenario file that declares the user models named in --models",
    )
    ap.add_argument("--trials", type=int, default=150)
    ap.add_argument("--members", type=int, default=6)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--jobs", type=int, default=2)
    ap.add_argument("--out", default="scenarios/tuned")
    ap.add_argument(
        "--corner-time",
        type=float,
        default=0.0,
        help="tune on jerk-limited triangles (ScanReference corner_time [s]; default 0: sharp)",
    )
    a = ap.parse_args(argv)
    if a.trials < 1 or a.members < 1 or a.jobs < 1 or not a.corner_time >= 0.0:
        print("error: --trials, --members and --jobs must be >= 1", file=sys.stderr)
        return 2
    from .runner import task_pool
    from .scenario_errors import ScenarioError

    targets = {}
    for m in a.models:
        if m in MODELS:
            continue
        if a.scenario is None:
            print(
                f"error: --models {m}: not a built-in controller (allowed: {', '.join(MODELS)}); a user "
                f"model is tuned with --scenario FILE whose [models.{m}] has a tune table",
                file=sys.stderr,
            )
            return 2
        try:
            targets[m] = user_target(a.scenario, m)
        except ScenarioError as exc:
            print(f"error: {exc}", file=sys.stderr)
            return 2
    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    summaries = []
    t0 = time.perf_counter()
    with task_pool(a.jobs) as pool:
        for m in a.models:
            s = tune(m, a.trials, a.members, a.seed, pool, corner_time=a.corner_time, user=targets.get(m))
            write_params(out / f"{m}.toml", s)
            summaries.append(s)
    wall = time.perf_counter() - t0
    summaries, wall = _merge_previous(out / "tuning.json", summaries, wall)
    (out / "tuning.json").write_text(
        json.dumps(
            {"wall_s": wall, "jobs": a.jobs, "bench": BENCH, "summaries": summaries}, indent=1, default=float
        )
    )
    plot_convergence(out / "convergence.png", summaries)
    for s in summaries:
        b = s["best"]
        print(
            f"{s['model']}: J = {b['J']:.4g} um ({'feasible' if b['feasible'] else 'INFEASIBLE'}), "
            f"{s['trials']} trials, {s['closed_loop_runs']} runs, {s['wall_s']:.0f} s"
        )
    print(f"total {wall:.0f} s -> {out}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
