"""Jerk-limited triangle corners of ScanReference (corner_time > 0): sharp triangle outside
the corner windows, continuous value / slope / acceleration, bounded jerk, the peak cut of
the formula, and the FMU equal to the core."""

import numpy as np
import pytest

from nanopos.physics.reference import ScanReference

F, A, T = 200.0, 10.0, 2e-4  # Hz, um, s


def _sample(ref, ts):
    return np.array([ref.value(t) for t in ts])


def test_default_is_the_sharp_triangle_bit_for_bit():
    ts = np.arange(0, 0.02, 1e-5)
    np.testing.assert_array_equal(
        _sample(ScanReference(frequency=F), ts), _sample(ScanReference(frequency=F, corner_time=0.0), ts)
    )


def test_outside_the_windows_it_is_the_sharp_triangle():
    sharp, round_ = ScanReference(frequency=F), ScanReference(frequency=F, corner_time=T)
    ts = np.arange(0, 3 / F, 1e-6)
    c = (F * ts) % 1.0
    outside = (np.abs(c - 0.25) > T * F / 2 + 1e-9) & (np.abs(c - 0.75) > T * F / 2 + 1e-9)
    a, b = _sample(sharp, ts[outside]), _sample(round_, ts[outside])
    np.testing.assert_array_equal(a[:, 1], b[:, 1])
    # values: the same formula but for the corner branch; equal up to rounding of A*4c
    np.testing.assert_allclose(a[:, 0], b[:, 0], rtol=0, atol=1e-12)


def test_slope_is_the_derivative_and_everything_is_continuous():
    ref = ScanReference(frequency=F, corner_time=T)
    tc = 0.25 / F
    dt = 1e-8
    ts = np.linspace(tc - T, tc + T, 2001)
    y, dy = _sample(ref, ts).T
    num = np.array([(ref.value(t + dt)[0] - ref.value(t - dt)[0]) / (2 * dt) for t in ts])
    # central difference of a C2 piecewise cubic: error <= jerk dt^2 / 6 plus rounding
    # (1e-12 um / 1e-8 s = 1e-4 um/s); 1e-2 um/s is far below the slope 8000 um/s
    np.testing.assert_allclose(num, dy, rtol=0, atol=1e-2)
    # the peak is cut by 4 A f T / 6 and reached at the corner with slope 0
    yc, dyc = ref.value(tc)
    assert yc == pytest.approx(A - 4 * A * F * T / 6, rel=1e-12)
    assert dyc == pytest.approx(0.0, abs=1e-9)
    # acceleration (numerical) is a triangle of peak (v2 - v1) / w, never above it
    acc = np.gradient(dy, ts)
    w = T / 2
    assert np.max(np.abs(acc)) <= 8 * A * F / w * (1 + 1e-3)
    assert np.max(np.abs(acc)) >= 8 * A * F / w * 0.99
    # no jumps: consecutive samples 1 us apart differ by at most slope * 1 us
    assert np.max(np.abs(np.diff(y))) <= 4 * A * F * (ts[1] - ts[0]) * (1 + 1e-9)


def test_corner_windows_may_not_overlap():
    ScanReference(frequency=F, corner_time=0.5 / F)
    with pytest.raises(ValueError, match="corner_time"):
        ScanReference(frequency=F, corner_time=0.5 / F * 1.01)
    with pytest.raises(ValueError, match="corner_time"):
        ScanReference(frequency=F, corner_time=-1e-4)


@pytest.mark.fmu
def test_fmu_matches_core_and_rejects_bad_corner_time(fmu_dir):
    from nanopos.cosim.fmi_host import FmiError, FmuInstance

    path = fmu_dir / "ScanReference.fmu"
    core = ScanReference(frequency=F, corner_time=T)
    with FmuInstance(path, "ref", dict(frequency=F, corner_time=T), start_time=0.0) as f:
        for k in range(400):
            f.do_step(k * 5e-5, 5e-5)
            core.step(k * 5e-5, 5e-5)
            assert (f.get("y_ref"), f.get("dy_ref")) == (core.y_ref, core.dy_ref)
    with pytest.raises(FmiError, match="corner_time"):
        FmuInstance(path, "bad", dict(frequency=F, corner_time=0.01))
