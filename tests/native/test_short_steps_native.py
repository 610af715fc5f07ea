"""Round-off-sized and short communication steps, the native controller FMUs: the same
rule as the pythonfmu twins (tests/cosim/test_short_steps.py, nanopos.control.stepsize)
and the same commands, bit for bit, on a run with such steps."""

from __future__ import annotations

import math
import shutil
import subprocess
from pathlib import Path

import native_helpers as nh
import numpy as np
import pytest
from san_build import build_host, build_sanitized

from nanopos.cosim.fmi_host import FmuInstance

pytestmark = pytest.mark.fmu
H = 5e-5
ROUND_OFF = 2.86e-15
CONTROLLERS = ["PidController", "PpfiController", "GfntsmcController", "LhosmcController"]
WARNING = 1


def inputs(t: float) -> dict:
    w = 2 * math.pi * 50.0
    return {
        "y_ref": 10.0 * math.sin(w * t),
        "dy_ref": 10.0 * w * math.cos(w * t),
        "y_s": 10.0 * math.sin(w * (t - 2 * H)) / 5.0,
    }


def run(fmu, hs):
    f = FmuInstance(fmu, "short")
    try:
        t, us = 0.0, []
        for h in hs:
            for name, v in inputs(t).items():
                f.set(name, v)
            f.do_step(t, h)
            t += h
            us.append(f.get("u"))
        return np.array(us), list(f.logs)
    finally:
        f.free()


# design steps, the round-off step, a burst of 10 ns steps, 49.9 ns: the held steps
# between design steps
HELD_ONLY = [H] * 200 + [ROUND_OFF] + [H] * 10 + [1e-8] * 30 + [H] * 5 + [4.99e-8] + [H] * 20
# with the shortest sample (50.1 ns) and other rates (1 us, 20 us) among them
WITH_RATES = (
    [H] * 200 + [ROUND_OFF] + [H] * 10 + [1e-6] + [H] * 5 + [1e-8] * 30 + [4.99e-8, 5.01e-8, 2e-5] + [H] * 20
)
SMC = {"GfntsmcController", "LhosmcController"}
# the sliding-mode twins build their observers with other algorithms (DARE by doubling,
# the balanced matrix exponential: docs/gfntsmc.md section 9; Kalman gains apart by up to
# 6.7e-11), so their commands agree to that section's bar, not bit for bit (measured here:
# 6.7e-14 V, at the design step and at the other rates alike)
SMC_TOL = 1e-9  # V


@pytest.mark.parametrize("model", CONTROLLERS)
def test_native_held_steps_equal_python(model):
    """Held steps between design steps: both twins answer the same commands (bit for bit;
    the sliding-mode twins to their bar), every held step repeats the command before it
    exactly, one warning each."""
    un, logs_n = run(nh.native_fmu(model), HELD_ONLY)
    up, logs_p = run(nh.python_fmu(model), HELD_ONLY)
    if model in SMC:
        assert np.max(np.abs(un - up)) <= SMC_TOL
    else:
        assert np.array_equal(un, up), np.max(np.abs(un - up))
    held = [k for k, h in enumerate(HELD_ONLY) if h < 5e-8]
    assert all(un[k] == un[k - 1] and up[k] == up[k - 1] for k in held)
    for logs in (logs_n, logs_p):
        w = [m for s, m in logs if s == WARNING and "no sample" in m]
        assert len(w) == 1 and "h = 2.86e-15 s" in w[0] and "5e-08 s" in w[0], logs


@pytest.mark.parametrize("model", CONTROLLERS)
def test_native_short_steps_and_rates_equal_python(model):
    un, _ = run(nh.native_fmu(model), WITH_RATES)
    up, _ = run(nh.python_fmu(model), WITH_RATES)
    held = [k for k, h in enumerate(WITH_RATES) if h < 5e-8]
    assert all(un[k] == un[k - 1] and up[k] == up[k - 1] for k in held)
    if model in SMC:
        assert np.max(np.abs(un - up)) <= SMC_TOL
    else:
        assert np.array_equal(un, up), np.max(np.abs(un - up))


@pytest.mark.parametrize("model", CONTROLLERS)
def test_native_round_off_step_is_held(model):
    u, _ = run(nh.native_fmu(model), [H] * 300 + [ROUND_OFF])
    assert u[-1] == u[-2] and abs(u[-1]) < 10.0


C_HOST = Path(__file__).resolve().parent / "c_host" / "native_loop.c"
LOOP_VRS = [
    ("ref", "y_ref"),
    ("ref", "dy_ref"),
    ("ctrl", "y_ref"),
    ("ctrl", "dy_ref"),
    ("ctrl", "y_s"),
    ("ctrl", "u"),
    ("plant", "u"),
    ("plant", "y_s"),
    ("plant", "y"),
]


def _san_lib(model: str, tmp: Path) -> Path:
    """The model's native library from its FMU's sources/ under ASan+UBSan (san_build)."""
    return build_sanitized(nh.native_fmu(model), tmp)


@pytest.mark.parametrize("controller", ["PidController"])
def test_held_steps_under_sanitizers(tmp_path, controller):
    """The C host of tests/native/c_host/native_loop.c, host and FMUs built from the FMUs' sources
    with ASan and UBSan, stepping the loop at 10 ns: every controller step is held (the
    warning path included, the host logs everything), the command stays at its start
    value 0 V, no sanitizer report.  The PID only: the rule is one function of
    stepsize.c for all four (LhosmcController passed too, measured; its instrumented
    build takes about a minute here)."""
    if shutil.which("gcc") is None:
        pytest.skip("no gcc")
    exe = tmp_path / "native_loop"
    build_host(C_HOST, exe)
    models = {"ref": "ScanReference", "ctrl": controller, "plant": "PiezoAxis"}
    libs = {k: _san_lib(m, tmp_path) for k, m in models.items()}
    guids = {k: nh.NativeLib(nh.native_fmu(m)).guid for k, m in models.items()}
    vrs = ",".join(str(nh.NativeLib(nh.native_fmu(models[k])).vr(name)) for k, name in LOOP_VRS)
    n = 200
    r = subprocess.run(
        [
            "env",
            "-i",
            str(exe),
            str(n),
            repr(1e-8),
            str(libs["ref"]),
            guids["ref"],
            str(libs["ctrl"]),
            guids["ctrl"],
            str(libs["plant"]),
            guids["plant"],
            vrs,
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-4000:]
    assert "runtime error" not in r.stderr and "AddressSanitizer" not in r.stderr
    rows = [[float(x) for x in line.split()] for line in r.stdout.splitlines()]
    assert len(rows) == n and all(row[2] == 0.0 for row in rows)  # [t, y_ref, u, y]: u held
