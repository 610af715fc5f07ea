"""GFNTSMC integral action (ki_e, ki2_e: control/gfntsmc.py, docs/gfntsmc.md section 10)
in the native twin: closed loops against the pythonfmu twin at the bar of
tests/native/test_native_smc.py (1e-9 um on y, 1e-9 relative on the outputs; the two differ
only by the rounding of the observer's initialisation maths, measured ~1e-13), and
evidence that the integrators act (the loop moves far beyond the bar).
"""

from __future__ import annotations

import math

import pytest
from native_helpers import H, native_fmu, python_fmu
from test_native_smc import GF_OUT, NOISY, closed_loop, compare

from nanopos.cosim.fmi_host import FmiError, FmuInstance
from nanopos.physics.plant import PlantParams

pytestmark = pytest.mark.fmu
KI = 2.0 * math.pi * 100.0  # scenarios/fair.toml's ki_e
# a plant whose modes are 10 % stiffer than the design model (Sec. 4.3 eps): a DC-gain
# error for the integrators to correct
STIFF = PlantParams(eps=0.1, noise_std=2e-4, noise_seed=3)


@pytest.mark.parametrize(
    "params,f,plant",
    [
        ({"ki_e": KI}, 100.0, STIFF),
        ({"ki_e": KI, "ki2_e": KI * KI / 4.0}, 100.0, STIFF),
        ({"ki2_e": 2e4}, 50.0, NOISY),  # x_2 alone drives x_I
        ({"ki_e": 300.0, "feedforward": False, "delay_steps": 0}, 200.0, NOISY),
        ({"ki_e": KI, "design_modes": 2, "design_delay": 2}, 50.0, None),
    ],
    ids=["ki_e", "ki_e+ki2_e", "ki2_e", "no-ff-no-delay", "n=6"],
)
def test_integral_action_matches_the_twin(params, f, plant):
    rows_py, err_py = closed_loop(python_fmu("GfntsmcController"), params, 2000, f, GF_OUT, plant)
    rows_c, err_c = closed_loop(native_fmu("GfntsmcController"), params, 2000, f, GF_OUT, plant)
    assert err_py is None and err_c is None, (err_py, err_c)
    compare(rows_py, rows_c, GF_OUT)
    off, _ = closed_loop(
        native_fmu("GfntsmcController"),
        {k: v for k, v in params.items() if k not in ("ki_e", "ki2_e")},
        2000,
        f,
        GF_OUT,
        plant,
    )
    assert max(abs(a[0] - b[0]) for a, b in zip(off, rows_c, strict=True)) > 1e-4  # it acts


def test_integral_action_with_another_rate_matches_the_twin():
    """A third of the run at 1.2 h (at 2 h this loop is not stable: both twins then part
    exponentially from rounding on, with or without the integrators): the integrators
    step with the step as run."""
    hs = lambda k: H if k < 600 or k >= 1200 else 1.2 * H  # noqa: E731
    rows = [
        closed_loop(p("GfntsmcController"), {"ki_e": KI, "ki2_e": 1e4}, 1600, 100.0, GF_OUT, STIFF, h_of=hs)
        for p in (python_fmu, native_fmu)
    ]
    assert rows[0][1] is None and rows[1][1] is None, (rows[0][1], rows[1][1])
    compare(rows[0][0], rows[1][0], GF_OUT)


@pytest.mark.parametrize("name,value", [("ki_e", -1.0), ("ki2_e", -0.5)])
def test_negative_integral_gains_are_errors_naming_them(name, value):
    with pytest.raises(FmiError) as exc:
        FmuInstance(native_fmu("GfntsmcController"), "bad", {name: value})
    assert name in str(exc.value) and str(value) in str(exc.value)
