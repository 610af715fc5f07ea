"""The feedforward claims of docs/baselines.md, on the core loop (no FMI): 50 Hz,
+/-10 um triangle, reference plant with hysteresis.  Orderings, not numbers: each
asserted factor is well inside what the study measures (stated per line)."""

import pytest

from nanopos.control.pid import Pid
from nanopos.control.ppfi import PPF_FF_SCALE, PpfI
from nanopos.studies.baseline_study import exact_plant_params, run_triangle


@pytest.fixture(scope="module")
def rms():
    runs = {
        "pid": Pid(),
        "pid_ff": Pid(feedforward=True),
        "ppfi": PpfI(),
        "ppfi_ff": PpfI(feedforward=True),
        "ppfi_scaled": PpfI(feedforward=True, ppf_ref=0.0, ff_scale=PPF_FF_SCALE),
        "ppfi_full": PpfI(feedforward=True, ppf_ref=0.0, ff_scale=1.0),
    }
    return {k: run_triangle(c, exact_plant_params(), 50.0)["rms"] for k, c in runs.items()}


def test_pid_feedforward_cancels_most_of_the_hysteresis_error(rms):
    assert rms["pid_ff"] < rms["pid"] / 3  # measured 5.5x


def test_ppfi_feedforward_variants_rank_as_documented(rms):
    assert rms["ppfi_ff"] < rms["ppfi_scaled"] / 1.5  # PPF on the error: measured 2.0x better
    assert rms["ppfi_scaled"] < rms["ppfi"] / 1.3  # scaled: measured 1.7x better than none
    assert rms["ppfi_full"] > rms["ppfi"] * 1.3  # full feedforward counts the drive twice: 1.8x worse
