"""``nanopos tune``: every controller's free parameters by the same optimiser, budget,
objective and constraints.

    nanopos tune [--models M ...] [--trials N] [--members K] [--seed S] [--jobs J] [--out DIR]
                 [--corner-time T]   # tune on triangles with jerk-limited corners (T [s])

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
from ..studies.fair_study import evaluate, loop_figures, member_axis

__all__ = [
    "SPACES",
    "controller_params",
    "tuning_cases",
    "score",
    "tune",
    "main",
    "write_params",
    "read_params",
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


def score(model: str, params: dict, runs: list[dict], lin: dict, plants: list[dict]) -> dict:
    """Objective and constraint values of one trial (module doc)."""
    ok = [r for r in runs if r.get("status") == "ok"]
    failed = len(runs) - len(ok)
    member_unstable = 0
    for p in plants:
        ax, d = member_axis(p)
        if max_abs_pole(make_core(model, **{**params, "feedforward": False}), ax, d=d) >= 1.0:
            member_unstable += 1
    p95 = {}
    for f in TUNE_FREQS:
        v = [r["rms"] if r.get("status") == "ok" else 100.0 for r in runs if r["frequency"] == f]
        p95[f] = float(np.percentile(v, 95)) if v else 100.0
    J = math.sqrt(p95[TUNE_FREQS[0]] * p95[TUNE_FREQS[1]])
    gm_up, gm_low, pm = lin.get("gm_up", 0.0), lin.get("gm_low", 1.0), lin.get("pm", -180.0)
    if not math.isfinite(pm):
        pm = -180.0 if not lin.get("stable") else 90.0  # no gain crossover: |L| < 1 everywhere
    cons = {
        "stable": float(failed + member_unstable + (0 if lin.get("stable") else 1)),
        "gm": max(0.0, 2.0 - gm_up) + max(0.0, gm_low - 0.5),
        "pm": (30.0 - pm) / 30.0,
        "chatter": (max((r["chatter"] for r in ok), default=1.0) - CHATTER_MAX) / CHATTER_MAX
        if runs
        else 1.0,
        "amp": (max((r["limited"] / r["steps"] for r in ok), default=1.0) - AMP_SHARE) / AMP_SHARE
        if runs
        else 1.0,
        "sat": max((r["saturated"] / r["steps"] for r in ok), default=1.0) / AMP_SHARE if runs else 1.0,
    }
    return {
        "J": J,
        "p95": p95,
        "constraints": cons,
        "feasible": all(v <= 0.0 for v in cons.values()),
        "worst_rms": {
            f: max((r["rms"] for r in ok if r["frequency"] == f), default=math.inf) for f in TUNE_FREQS
        },
    }


def _trial(model, x, cases, plants, pool):
    params = controller_params(model, x)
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


def tune(model: str, trials: int, members: int, seed: int, pool, log=print, corner_time: float = 0.0) -> dict:
    """One controller's search (module doc); returns the summary written to the files."""
    import warnings

    import optuna

    optuna.logging.set_verbosity(optuna.logging.WARNING)
    warnings.filterwarnings("ignore", category=FutureWarning, module="optuna")
    cases = tuning_cases(model, members, seed, corner_time=corner_time)
    plants = ensemble(members, seed)
    space = SPACES[model]

    def constraints(trial):
        return trial.user_attrs["constraints"]

    sampler = optuna.samplers.TPESampler(
        seed=seed,
        multivariate=True,
        constraints_func=constraints,
        n_startup_trials=min(10, max(1, trials // 5)),
    )
    study = optuna.create_study(direction="minimize", sampler=sampler)
    study.enqueue_trial(shipped_point(model))
    history, n_runs = [], 0
    t0 = time.perf_counter()
    for k in range(trials):
        tr = study.ask()
        x = {n: tr.suggest_float(n, lo, hi, log=lg) for n, (lo, hi, lg) in space.items()}
        params, sc, nr = _trial(model, x, cases, plants, pool)
        n_runs += nr
        cons = sc["constraints"]
        tr.set_user_attr("constraints", [cons[c] for c in sorted(cons)])
        study.tell(tr, min(sc["J"], 1e3))
        history.append({"trial": k, "x": x, "params": params, **sc})
        best = _best(history)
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
    return {
        "model": model,
        "trials": trials,
        "members": members,
        "seed": seed,
        "corner_time": corner_time,
        "frequencies": list(TUNE_FREQS),
        "closed_loop_runs": n_runs,
        "wall_s": wall,
        "feasible": best is not None,
        "best": chosen,
        "history": history,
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


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="nanopos tune", description=__doc__.split("\n\n")[0])
    ap.add_argument("--models", nargs="+", default=list(MODELS), choices=list(MODELS))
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

    out = Path(a.out)
    out.mkdir(parents=True, exist_ok=True)
    summaries = []
    t0 = time.perf_counter()
    with task_pool(a.jobs) as pool:
        for m in a.models:
            s = tune(m, a.trials, a.members, a.seed, pool, corner_time=a.corner_time)
            write_params(out / f"{m}.toml", s)
            summaries.append(s)
    wall = time.perf_counter() - t0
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
