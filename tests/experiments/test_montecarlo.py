"""Monte-Carlo scenarios: reproducible draws from (seed, sample index), the
distributions and correlations as specified, the bounds of `validate`, and a small
campaign through the local pool into cases.parquet and the report."""

import json
from pathlib import Path

import numpy as np
import pytest

from nanopos.experiments.cli import main
from nanopos.experiments.scenario import LIMITS, ScenarioError, draw_sample, load_scenario

ROOT = Path(__file__).resolve().parents[2]
MC = ROOT / "scenarios" / "montecarlo.toml"
MC_CI = ROOT / "scenarios" / "montecarlo_ci.toml"


def _mc_text(draw, extra=""):
    base = MC_CI.read_text()
    head = base[: base.index("[montecarlo]")]
    return head + f"[montecarlo]\nsamples = 4\nseed = 7\n{extra}\n[montecarlo.draw]\n{draw}\n"


def _write(tmp_path, text, name="mc.toml"):
    p = tmp_path / name
    p.write_text(text)
    return p


def test_shipped_montecarlo_expands():
    sc = load_scenario(MC)
    assert sc.montecarlo["samples"] == 100
    assert len(sc.cases) == 100 * 16  # 4 controllers x feedforward x 2 frequencies per plant
    ci = load_scenario(MC_CI)
    assert len(ci.cases) == 3 * 4


def test_same_seed_same_cases_whatever_the_count():
    a = load_scenario(MC, samples=5)
    b = load_scenario(MC, samples=50)
    for ca, cb in zip(a.cases, b.cases[: len(a.cases)], strict=True):
        assert ca.id == cb.id and ca.components == cb.components
    # every configuration of one sample runs on the same plant
    plants = {json.dumps(c.components["plant"][1], sort_keys=True) for c in a.cases if c.sample == 0}
    assert len(plants) == 1
    # another seed, other plants
    raw = MC.read_text().replace("seed = 20261215", "seed = 1")
    assert draw_sample(load_scenario(MC, samples=1).montecarlo, 0) != draw_sample(
        _load_text(raw).montecarlo, 0
    )


def _load_text(text):
    import tempfile

    with tempfile.NamedTemporaryFile("w", suffix=".toml", delete=False) as fh:
        fh.write(text)
    try:
        return load_scenario(fh.name)
    finally:
        Path(fh.name).unlink()


def test_distributions_and_correlations(tmp_path):
    # 4000 draws: sample moments within ~5 standard errors (se of a mean = std/sqrt(n) = 1.6 %
    # of std; of a std ~ 1.1 %; of a correlation ~ (1 - rho^2)/sqrt(n) = 0.012 at rho = 0.5)
    draw = """"plant.f1" = { dist = "normal", mean = 700.0, std = 10.0 }
"plant.f2" = { dist = "truncnormal", mean = 2200.0, std = 100.0, low = 2150.0, high = 2400.0 }
"plant.zeta1" = { dist = "lognormal", median = 0.02, sigma = 0.3 }
"plant.d" = { dist = "uniform", low = 3.0, high = 3.4 }
"plant.a1" = { dist = "normal", rel_std = 0.05 }
"plant.noise_seed" = { dist = "seed" }
"""
    extra = ""
    text = _mc_text(draw, extra) + '[[montecarlo.correlate]]\nparams = ["plant.f1", "plant.a1"]\nrho = 0.5\n'
    sc = load_scenario(_write(tmp_path, text))
    mc = sc.montecarlo
    n = 4000
    xs = [draw_sample(mc, i) for i in range(n)]
    col = {k: np.array([x[k] for x in xs]) for k in mc["names"]}
    assert abs(col["plant.f1"].mean() - 700.0) < 5 * 10.0 / np.sqrt(n)
    assert abs(col["plant.f1"].std() - 10.0) < 0.06 * 10.0
    assert col["plant.f2"].min() >= 2150.0 and col["plant.f2"].max() <= 2400.0
    assert abs(np.median(np.log(col["plant.zeta1"])) - np.log(0.02)) < 5 * 0.3 * 1.25 / np.sqrt(n)
    assert abs(np.log(col["plant.zeta1"]).std() - 0.3) < 0.06 * 0.3
    assert col["plant.d"].min() >= 3.0 and col["plant.d"].max() <= 3.4
    assert abs(col["plant.d"].mean() - 3.2) < 5 * 0.4 / np.sqrt(12 * n)
    assert abs(col["plant.a1"].std() - 0.05 * 1.3) < 0.06 * 0.05 * 1.3  # rel_std around the default a1
    r = np.corrcoef(col["plant.f1"], col["plant.a1"])[0, 1]
    assert abs(r - 0.5) < 5 * 0.75 / np.sqrt(n)
    seeds = col["plant.noise_seed"]
    assert seeds.dtype.kind == "i" and seeds.min() >= 0 and seeds.max() < 2**31 and len(set(seeds)) > n - 5


def test_grouped_draw_is_one_factor():
    from nanopos.physics.plant import PiezoAxisPlant

    mc = load_scenario(MC, samples=1).montecarlo
    for i in range(20):
        x = draw_sample(mc, i)
        ratios = [x[f"plant.g{k}"] / PiezoAxisPlant.PARAM_DEFAULTS[f"g{k}"] for k in range(1, 5)]
        assert max(ratios) - min(ratios) < 1e-12


@pytest.mark.parametrize(
    "draw, key",
    [
        ('"plant.f1" = { dist = "gauss", std = 1.0 }', "montecarlo.draw.'plant.f1'.dist"),
        ('"plant.f1" = { dist = "normal" }', "montecarlo.draw.'plant.f1'.std"),
        ('"plant.f1" = { dist = "normal", std = 1.0, rel_std = 0.1 }', "montecarlo.draw.'plant.f1'.std"),
        ('"plant.zeta1" = { dist = "lognormal", sigma = -1.0 }', "montecarlo.draw.'plant.zeta1'.sigma"),
        ('"plant.d" = { dist = "uniform", low = 2.0, high = 1.0 }', "montecarlo.draw.'plant.d'.low"),
        ('"plant.x9" = { dist = "normal", std = 1.0 }', "montecarlo.draw.'plant.x9'"),
        ('"nope.f1" = { dist = "normal", std = 1.0 }', "montecarlo.draw.'nope.f1'"),
        ('"plant.zeta1" = { dist = "normal", mean = 0.0, std = 1.0 }', "montecarlo.draw (sample"),
    ],
)
def test_bad_draws_name_the_key(tmp_path, draw, key):
    with pytest.raises(ScenarioError) as ei:
        load_scenario(_write(tmp_path, _mc_text(draw)))
    assert key in str(ei.value), str(ei.value)


def test_samples_override_and_limits(tmp_path, capsys):
    assert main(["validate", str(MC_CI), "--samples", "5"]) == 0
    out = capsys.readouterr().out
    assert "20 cases" in out and "4000 steps" in out
    assert main(["validate", str(MC_CI), "--samples", str(LIMITS["cases"])]) == 2
    err = capsys.readouterr().err
    assert "montecarlo.samples" in err and "--force" in err
    assert main(["validate", str(MC_CI), "--samples", "0"]) == 2
    assert "--samples" in capsys.readouterr().err


def test_bounds_without_expanding(tmp_path, capsys):
    import time

    text = (ROOT / "scenarios" / "robustness.toml").read_text()
    big = ", ".join(f"{0.001 * i:.3f}" for i in range(1000))
    text = text[: text.index("[[sweep]]")] + f'[[sweep]]\n"plant.eps" = [{big}]\n"ref.amplitude" = [{big}]\n'
    p = _write(tmp_path, text, "big.toml")
    t0 = time.perf_counter()
    assert main(["validate", str(p)]) == 2
    assert time.perf_counter() - t0 < 10.0  # refused from the list lengths, not after expanding 1e6 cases
    assert "sweep" in capsys.readouterr().err


def _base():
    import importlib.util

    spec = importlib.util.spec_from_file_location("ts", ROOT / "tests" / "experiments" / "test_scenarios.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod.BASE


@pytest.mark.parametrize(
    "old, new, key",
    [
        (
            'periods_of = "ref.frequency"\ntransient_periods = 1\nmeasure_periods = 1',
            "duration = 1e9",
            "run.duration",
        ),
        ("measure_periods = 1", "measure_periods = 100000000000", "run.measure_periods"),
        ("measure_periods = 1", "measure_periods = 60000", "run.measure_periods"),  # 1.2e7 steps at 200 Hz
        ("measure_periods = 1", "measure_periods = 1\nmin_transient = 1e5", "run.min_transient"),
    ],
)
def test_unbounded_runs_refused_unless_forced(tmp_path, capsys, old, new, key):
    text = _base().replace(old, new)
    assert old in _base()
    p = _write(tmp_path, text, "long.toml")
    assert main(["validate", str(p)]) == 2
    err = capsys.readouterr().err
    assert key in err and "--force" in err, err


def test_int32_parameters(tmp_path, capsys):
    for v, ok in (
        (2**31 - 1, True),
        (2**31, False),
        (2**32, False),
        (2**63 - 1, False),
        (-(2**31) - 1, False),
    ):
        text = _base().replace("params = { eps = 0.0 }", f"params = {{ eps = 0.0, noise_seed = {v} }}")
        p = _write(tmp_path, text, "seed.toml")
        assert main(["validate", str(p)]) == (0 if ok else 2), v
        err = capsys.readouterr().err
        if not ok:
            assert "components.plant.params.noise_seed" in err and "int32" in err, err


@pytest.mark.fmu
@pytest.mark.slow
def test_campaign_local_pool(tmp_path):
    from nanopos.experiments.results import load_metrics, read_cases_table

    out = tmp_path / "res"
    assert main(["run", str(MC_CI), "--out", str(out), "--quiet"]) == 0
    d = out / "montecarlo_ci"
    t, drawn, _ = read_cases_table(d / "cases.parquet")
    rows = t.to_pylist()
    assert len(rows) == 12 and all(r["status"] == "ok" for r in rows)
    assert "plant.f1" in drawn and "param.plant.f1" in t.column_names
    meta = load_metrics(d)
    traced = meta["montecarlo"]["traced"]
    assert len(traced) == 4  # configurations
    csvs = sorted(p.name for p in d.glob("*.csv"))
    want = sorted({f"{v}.csv" for t in traced.values() for v in t.values()})
    assert csvs == want  # only the worst and median traces
    worst = {
        cfg: max((r for r in rows if r["id"].endswith(cfg)), key=lambda r: r["max_error_um"])["id"]
        for cfg in traced
    }
    assert {cfg: t["worst"] for cfg, t in traced.items()} == worst
    rep = (d / "report.md").read_text()
    for s in ("P50 [95 % CI]", "Worst case", "Sensitivity", "Failed cases"):
        assert s in rep
    for png in ("mc_distributions.png", "mc_cdf.png", "mc_sensitivity.png"):
        assert (d / png).is_file()
    assert not list(out.glob(".*"))  # no journal, no temporary folder


def test_sweeps_get_cases_parquet_too(tmp_path):
    import shutil

    from nanopos.experiments.results import read_cases_table, write_cases_table

    shutil.copy(ROOT / "tests" / "data" / "metrics.json", tmp_path / "metrics.json")
    meta = json.loads((tmp_path / "metrics.json").read_text())
    write_cases_table(tmp_path / "cases.parquet", meta["cases"])
    t, drawn, _ = read_cases_table(tmp_path / "cases.parquet")
    assert t.num_rows == len(meta["cases"]) and drawn == []
    assert t.column("max_error_um").to_pylist() == [c.get("max_error_um") for c in meta["cases"]]
