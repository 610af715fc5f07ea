"""The native ScanReference, PidController and PpfiController against their
pythonfmu twins: the same parameters and inputs through fmpy's FMU2Slave, every
output after initialisation and after every step.

Tolerance: none (bit-identical).  The C models perform the Python cores' IEEE
operations in the same order (C99 double, no -ffast-math; x86-64 SSE2, no
extended precision); the native twins compared here are built with the C library's
sin, cos, exp, pow (``native_helpers.native_fmu_system_libm``), which the Python
twins call too, so any difference is a bug, not rounding.  (The shipped FMUs compute
those functions themselves, correctly rounded where glibc's are not always, the same
bits on every platform: tests/native/test_detmath.py, test_platforms.py.)
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from native_helpers import H, compare_twins

pytestmark = pytest.mark.fmu
N = 2000  # 0.1 s at 20 kHz: five periods of the 50 Hz stimulus, the feedforward's loops closed


def _same(outs, a, b):
    assert a.shape == b.shape
    for j, name in enumerate(outs):
        diff = np.abs(a[:, j] - b[:, j])
        assert np.array_equal(a[:, j], b[:, j]), (
            f"{name}: max |dy| = {diff.max():.3g} at row {int(diff.argmax())}"
        )


@pytest.mark.parametrize(
    "params",
    [
        {},
        dict(waveform=0, frequency=123.0, amplitude=7.5, offset=0.3, phase=0.7),
        dict(waveform=1, frequency=80.0, amplitude=3.0, phase=-1.2),
        dict(waveform=2, frequency=37.0, amplitude=5.0, steps=5, offset=-2.0),
        dict(waveform=3, frequency=250.0, amplitude=1.5, steps=3),
        dict(waveform=0, frequency=200.0, amplitude=0.0),
    ],
    ids=["defaults", "triangle", "sine", "staircase", "ramp", "zero-amplitude"],
)
def test_scan_reference_matches_its_twin(params):
    _same(*compare_twins("ScanReference", params, N, system_libm=True))


def test_scan_reference_start_time_is_honoured():
    # outputs at initialisation are the values at the startTime of fmi2SetupExperiment
    outs, a, b = compare_twins(
        "ScanReference", dict(waveform=1, frequency=50.0), 200, system_libm=True, t0=0.0123
    )
    _same(outs, a, b)
    assert a[0, 0] == pytest.approx(10.0 * math.sin(2 * math.pi * 50.0 * 0.0123), abs=1e-12)


@pytest.mark.parametrize(
    "params",
    [
        {},
        dict(KP=1.2, KI=4000.0, KD=0.0002),
        dict(tau_d=2e-4),
        dict(feedforward=True),
        dict(feedforward=True, ff_scale=0.5, d=3.0, a1=1.1, a2=0.5, a3=0.1, u_max=6.0),
        dict(KP=0.0, KI=0.0, KD=0.0),
    ],
    ids=["published", "gains", "filtered-D", "feedforward", "feedforward-model", "zero-gains"],
)
def test_pid_matches_its_twin(params):
    _same(*compare_twins("PidController", params, N, system_libm=True))


@pytest.mark.parametrize(
    "params",
    [
        {},
        dict(KI=1200.0, ppf_b0=5e7),
        dict(feedforward=True),
        dict(feedforward=True, ppf_ref=0.0, ff_scale=0.1668),
        dict(feedforward=True, sensor_gain=4.0, u_max=3.0),
    ],
    ids=["published", "gains", "feedforward", "feedforward-ppf-on-y_s", "feedforward-clamp"],
)
def test_ppfi_matches_its_twin(params):
    _same(*compare_twins("PpfiController", params, N, system_libm=True))


@pytest.mark.parametrize("model", ["PidController", "PpfiController", "ScanReference"])
def test_variable_step_sizes_match(model):
    # the step size changes every few steps (PPF-I rediscretises, PID divides by h)
    hs = [H, H, 2.5e-5, 2.5e-5, 1e-4, H * (1 + 2e-16)] * 100
    _same(
        *compare_twins(
            model,
            dict(feedforward=True) if model != "ScanReference" else {},
            len(hs),
            system_libm=True,
            hs=hs,
        )
    )


@pytest.mark.parametrize(
    "params",
    [
        dict(corner_time=1e-3),
        dict(corner_time=2.5e-4, frequency=123.0, amplitude=7.5, offset=0.3, phase=0.7),
        dict(corner_time=0.01, frequency=50.0),  # the largest: T f = 1/2, windows touch
        dict(corner_time=3.3e-4, frequency=250.0, phase=-1.2),
        dict(corner_time=1e-3, waveform=1),  # not a triangle: no effect
    ],
    ids=["1ms", "offset-phase", "T=1/(2f)", "250Hz", "sine-ignores-it"],
)
def test_scan_reference_rounded_corners_match_the_twin(params):
    """corner_time (physics/reference.py): bit-identical, samples inside and on the edges
    of the corner windows (5 periods at 20 kHz)."""
    outs, a, b = compare_twins("ScanReference", params, N, system_libm=True)
    _same(outs, a, b)
    if params.get("waveform", 0) == 0:  # the rounding is really on: no corner reaches +/-A
        A = params.get("amplitude", 10.0) + params.get("offset", 0.0)
        assert a[:, 0].max() < A - 1e-3


def test_scan_reference_corner_time_too_long_is_an_error():
    from native_helpers import native_fmu

    from nanopos.cosim.fmi_host import FmiError, FmuInstance

    with pytest.raises(FmiError) as exc:
        FmuInstance(native_fmu("ScanReference"), "bad", dict(corner_time=0.011, frequency=50.0))
    assert "corner_time = 0.011 s must be <= 1/(2 frequency) = 0.01 s" in str(exc.value)
