"""ScanReference: waveforms from absolute time, exact corners without drift, FMU semantics."""

import math

import numpy as np
import pytest

from nanopos.physics.reference import WAVEFORMS, ScanReference

H = 5e-5


def test_triangle_corners_exact_after_many_periods():
    # 200 Hz: a corner every 25 samples; after 20,000 periods (100 s of scan) the
    # samples t = k*h at the corners still give exactly +/-A: time is t0 + k*h,
    # never accumulated, and c is snapped onto corners within 1e-9 cycles.
    r = ScanReference(waveform=0, frequency=200.0, amplitude=10.0)
    for period in (0, 1, 7, 1000, 19999):
        k0 = period * 100
        assert r.value((k0 + 25) * H) == (10.0, -8000.0)
        assert r.value((k0 + 75) * H) == (-10.0, 8000.0)
        assert r.value((k0 + 100) * H) == (0.0, 8000.0)


def test_accumulated_time_would_drift_but_ours_does_not():
    # the same 2e6 samples summed as t += h drift by ~1e-10 s; computed as k*h the
    # value at the last corner is exact (the test of the design choice itself)
    k = 2_000_000 + 25
    t_acc = 0.0
    for _ in range(k):
        t_acc += H
    assert abs(t_acc - k * H) > 1e-12  # accumulation really drifts
    assert ScanReference(frequency=200.0).value(k * H)[0] == 10.0


def test_triangle_values_and_slope_between_corners():
    r = ScanReference(waveform="triangle", frequency=50.0, amplitude=2.0, offset=1.0)
    t = np.arange(0, 400) * H  # one period
    y = np.array([r.value(x)[0] for x in t])
    exact = 1.0 + 2.0 * (2 / np.pi) * np.arcsin(np.sin(2 * np.pi * 50.0 * t))
    assert np.max(np.abs(y - exact)) < 1e-12  # closed form of the same triangle, rounding only
    assert r.value(0.001)[1] == pytest.approx(4 * 2.0 * 50.0, rel=1e-15)


def test_sine_staircase_ramp_and_phase():
    s = ScanReference(waveform="sine", frequency=10.0, amplitude=3.0, phase=math.pi / 2)
    assert s.value(0.0)[0] == pytest.approx(3.0, abs=1e-15)  # cos at t = 0
    st = ScanReference(waveform="staircase", frequency=10.0, amplitude=4.0, steps=5)
    levels = sorted({st.value(k * 1e-3)[0] for k in range(100)})
    assert levels == [-4.0, -2.0, 0.0, 2.0, 4.0]
    assert st.value(0.013)[1] == 0.0
    rp = ScanReference(waveform="ramp", frequency=10.0, amplitude=4.0)
    assert rp.value(0.0) == (-4.0, 80.0)
    assert rp.value(0.05)[0] == pytest.approx(0.0, abs=1e-12)


@pytest.mark.parametrize(
    "bad, word",
    [
        (dict(frequency=-50.0), "frequency"),
        (dict(frequency=0.0), "frequency"),
        (dict(amplitude=float("nan")), "amplitude"),
        (dict(waveform=7), "waveform"),
        (dict(waveform="square"), "waveform"),
        (dict(steps=1), "steps"),
    ],
)
def test_bad_parameters_name_the_parameter(bad, word):
    with pytest.raises(ValueError, match=word):
        ScanReference.from_params(**bad)


def test_step_gives_value_at_t_plus_h():
    r = ScanReference(frequency=100.0, t0=0.0)
    assert (r.y_ref, r.dy_ref) == r.value(0.0)
    r.step(3 * H, H)
    assert (r.y_ref, r.dy_ref) == r.value(4 * H)


@pytest.mark.fmu
def test_fmu_validates_and_matches_core(fmu_dir):
    from fmpy.validation import validate_fmu

    from nanopos.cosim.fmi_host import FmuInstance

    path = fmu_dir / "ScanReference.fmu"
    assert validate_fmu(str(path)) == []
    core = ScanReference(waveform=WAVEFORMS["triangle"], frequency=200.0, amplitude=10.0, offset=1.0)
    with FmuInstance(path, "ref", dict(frequency=200.0, offset=1.0), start_time=0.0) as f:
        assert (f.get("y_ref"), f.get("dy_ref")) == core.value(0.0)  # valid at t0
        for k in range(300):
            f.do_step(k * H, H)
            assert (f.get("y_ref"), f.get("dy_ref")) == core.value(k * H + H)


@pytest.mark.fmu
def test_fmu_bad_waveform_is_fatal_and_named(fmu_dir):
    from nanopos.cosim.fmi_host import FmiError, FmuInstance

    with pytest.raises(FmiError, match="waveform"):
        FmuInstance(fmu_dir / "ScanReference.fmu", "bad", dict(waveform=9))
