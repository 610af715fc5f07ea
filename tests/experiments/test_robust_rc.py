"""scenarios/robust_rc.toml and experiments/robust_rc.py: the robustness table is
computed from the runs' own numbers, and the campaign's summary applies the target."""

import json
import math
from pathlib import Path

import pytest

from nanopos.experiments import robust_rc
from nanopos.experiments.cli import main

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.fmu
def test_robust_rc_report_rows_are_the_runs_numbers(tmp_path, fmu_dir):
    # the scenario cut to the exact plant, eps 0 / 20 %, through the pythonfmu FMUs
    text = (ROOT / "scenarios" / "robust_rc.toml").read_text()
    text = text.replace('["exact", "mismatch", "bench"]', '["exact"]').replace(
        "[0.0, 0.05, 0.10, 0.20]", "[0.0, 0.2]"
    )
    f = tmp_path / "robust_rc.toml"
    f.write_text(text)
    out = tmp_path / "results"
    assert main(["run", str(f), "--out", str(out), "--jobs", "2", "--quiet"]) == 0
    rep = (out / "robust_rc" / "report.md").read_text()
    meta = json.loads((out / "robust_rc" / "metrics.json").read_text())
    rms = {(c["group"], c["vars"]["plant.eps"]): c["rms_error_um"] for c in meta["cases"]}
    mx = {(c["group"], c["vars"]["plant.eps"]): c["max_error_um"] for c in meta["cases"]}
    verdicts = {}
    for g, name in robust_rc_variants():
        r0, r20, m0, m20 = rms[(g, 0.0)], rms[(g, 0.2)], mx[(g, 0.0)], mx[(g, 0.2)]
        s_rms, s_max = abs(r20 / r0 - 1.0), abs(m20 / m0 - 1.0)
        nom = r0 / rms[("law", 0.0)] - 1.0
        row = (
            f"| exact | {name} | {1e3 * r0:.1f} / {1e3 * m0:.0f} | {1e3 * r20:.1f} / {1e3 * m20:.0f} | "
            f"{100 * s_rms:.0f} % / {100 * s_max:.0f} % | {100 * nom:+.0f} % |"
        )
        assert row in rep, row
        ok = s_rms <= 0.10 and s_max <= 0.10 and nom <= 0.10  # C3's rule: MAX and RMS within 10 %
        line = next(ln for ln in rep.splitlines() if ln.startswith(f"| exact | {name} |"))
        assert line.endswith("| yes |" if ok else "| no |")
        verdicts[g] = ok
    assert not verdicts["law"]  # the law alone does not hold eps 20 % on the exact plant


def robust_rc_variants():
    from nanopos.experiments.fair_report import RC_VARIANTS

    return RC_VARIANTS


def test_campaign_summary_applies_the_target(tmp_path):
    assert (
        robust_rc.main(["--designs", "shipped", "--members", "3", "--jobs", "2", "--out", str(tmp_path)]) == 0
    )
    summ = json.loads((tmp_path / "summary.json").read_text())
    runs = json.loads((tmp_path / "runs.json").read_text())
    assert {s["variant"] for s in summ} == {"law", "ki", "rc"} and len(runs) == 3 * (12 + 3)
    for s in summ:
        r = {x["plant"]: x["rms"] for x in runs if x["variant"] == s["variant"]}
        assert s["exact_spread"] == max(
            abs(r[f"exact/eps{e:g}"] / r["exact/eps0"] - 1.0) for e in robust_rc.EPS
        )
        dev = max(abs(r[f"ensemble/{i}"] / r["ensemble/0"] - 1.0) for i in (1, 2))
        assert math.isclose(s["ensemble_dev_max"], dev, rel_tol=1e-12)
        mx = {x["plant"]: x["max"] for x in runs if x["variant"] == s["variant"]}
        assert s["exact_max_spread"] == max(
            abs(mx[f"exact/eps{e:g}"] / mx["exact/eps0"] - 1.0) for e in robust_rc.EPS
        )
        checks = [
            s["exact_spread"],
            s["mismatch_spread"],
            s["bench_spread"],
            s["ensemble_dev_max"],
            s["exact_max_spread"],
            s["mismatch_max_spread"],
            s["bench_max_spread"],
            s["ensemble_max_dev_max"],
            s["exact_nominal_change"],
            s["mismatch_nominal_change"],
            s["bench_nominal_change"],
        ]
        assert s["meets_target"] == (all(c <= 0.10 for c in checks) and not s["failed"])
    law = next(s for s in summ if s["variant"] == "law")
    assert not law["meets_target"]  # the law alone: +369 % on the exact plant
    assert "| shipped | 50 | rc |" in (tmp_path / "report.md").read_text()
    assert (tmp_path / "learning.png").stat().st_size > 10000


def test_bad_arguments_are_named(capsys):
    with pytest.raises(SystemExit):
        robust_rc.main(["--members", "1"])
    assert "--members 1" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        robust_rc.main(["--designs", "nope"])
    assert "unknown ['nope']" in capsys.readouterr().err
