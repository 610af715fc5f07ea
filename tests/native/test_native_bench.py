"""The bench effects B1-B7 (src/nanopos/physics/bench.py) in the native PiezoAxis
(fmus/native/PiezoAxis/bench.c, model.c) against the pythonfmu twin: every effect
alone, all of them at the bench preset's values (physics/bench.py BENCH, the values of
scenarios/tracking_bench.toml), with sensor noise, over long random inputs with random
step sizes.

Tolerances: the amplifier chain (v_amp, i_amp, limited), the clamp count and H are
computed from u and h alone with the same operations in the same order (libm's exp, the
native twin built with it: native_helpers.native_fmu_system_libm): bit-identical.  y and y_s carry the plant's pole/residue rounding (the C roots vs
LAPACK's eigenvalues): the budget of tests/native/test_native_plant.py (2e-13 relative to
max |y|, and the issue's 1e-9 um).  The noise draws agree to ~2e-14 relative
(common/noise.c), far inside that budget; with the ADC on, y_s lands on the same
quantisation level unless y sits within ~1e-13 of a level boundary (not met here).
"""

from __future__ import annotations

import pytest
from native_helpers import native_fmu, native_fmu_system_libm, python_fmu
from test_native_plant import ISSUE_BAR, REL_BUDGET, _inputs

from nanopos.cosim.fmi_host import FmiError, FmuInstance
from nanopos.physics.bench import BENCH

pytestmark = pytest.mark.fmu
OUTS = ("y", "y_s", "H", "saturated", "v_amp", "i_amp", "limited")
EXACT = ("H", "saturated", "v_amp", "i_amp", "limited")

CASES = {
    "dac": dict(dac_bits=10),
    "adc": dict(adc_bits=12, adc_range=5.0),
    "amp-lag": dict(amp_bw=2e3, c_stack=1.6e-6),
    "amp-slew-only": dict(amp_slew=2e5),  # w = 0: the ramp-then-hold branch
    "amp-current-only": dict(amp_i_max=0.3, c_stack=1.6e-6),
    "amp-lag-and-limit": dict(amp_bw=20e3, amp_i_max=0.3, c_stack=1.6e-6, amp_gain=30.0),
    "c_stack-only": dict(c_stack=1.6e-6),  # i_amp of the ideal amplifier
    "creep": dict(creep_gain=0.02, creep_tau=0.005),
    "gain-error": dict(gain_error=0.05),
    "gain-error-negative": dict(gain_error=-0.1, hysteresis=False),
    "sensor-bw": dict(sensor_bw=3e3),
    "noise-density-nyquist": dict(noise_density=2e-4, noise_seed=7),
    "noise-density-and-std": dict(noise_density=2e-5, sensor_bw=10e3, noise_std=2e-4, noise_seed=3),
    "bench": dict(BENCH),
    "bench-noisy-tau0-eps": dict(BENCH, noise_std=2e-4, tau=0.0, eps=0.1),
}


def _run(fmu, params, rows):
    out = []
    with FmuInstance(fmu, "plant", params) as f:
        out.append([f.get(n) for n in OUTS])
        t = 0.0
        for u, dist, h in rows:
            f.set("u", u)
            f.set("disturbance", dist)
            f.do_step(t, h)
            t += h
            out.append([f.get(n) for n in OUTS])
    return out


@pytest.mark.parametrize("name", list(CASES))
def test_bench_effects_match_the_twin(name):
    params = CASES[name]
    rows = _inputs(3000, seed=len(name))
    a = _run(python_fmu("PiezoAxis"), params, rows)
    # built with the C library's exp, as the Python twin calls it (H is compared bit for bit)
    b = _run(native_fmu_system_libm("PiezoAxis"), params, rows)
    off = _run(native_fmu("PiezoAxis"), {}, rows)
    worst = ybig = 0.0
    for k, (ra, rb) in enumerate(zip(a, b, strict=True)):
        for j, n in enumerate(OUTS):
            if n in EXACT:
                assert ra[j] == rb[j], (n, k, ra[j], rb[j])
        worst = max(worst, abs(ra[0] - rb[0]), abs(ra[1] - rb[1]) * 5.0)
        ybig = max(ybig, abs(ra[0]))
    assert worst <= ISSUE_BAR and worst <= REL_BUDGET * ybig, (worst, ybig)
    # the effect acts: the run differs from the plant without it (c_stack alone changes
    # only i_amp, checked below)
    if name != "c_stack-only":
        assert max(abs(ra[1] - ro[1]) for ra, ro in zip(a, off, strict=True)) > 1e-6
    if "amp_slew" in params or "amp_i_max" in params:
        assert b[-1][OUTS.index("limited")] > 0  # the rate limit held for whole steps
    if params.get("c_stack", 0.0) > 0.0:
        assert max(abs(r[OUTS.index("i_amp")]) for r in b) > 0.0


@pytest.mark.parametrize(
    "name,value,text",
    [
        ("adc_range", 0.0, "adc_range = 0"),
        ("amp_gain", -1.0, "amp_gain = -1"),
        ("creep_tau", -1.0, "creep_tau = -1"),
        ("gain_error", -1.0, "gain_error = -1"),
        ("dac_bits", 33, "dac_bits = 33"),
    ],
)
def test_bad_bench_parameters_are_errors_naming_them(name, value, text):
    with pytest.raises(FmiError) as exc:
        FmuInstance(native_fmu("PiezoAxis"), "bad", {name: value})
    assert text in str(exc.value)


def test_bench_sources_under_address_and_undefined_sanitizers(tmp_path):
    """The shipped C sources with every bench effect (and extreme settings: 1-bit and
    32-bit converters, fast creep, gain_error -0.999) on pseudo-random inputs and steps:
    no sanitizer report, no OK with a non-finite output, bad step sizes discarded with
    the model struct unchanged (tests/native/native_bench_stress.c)."""
    import shutil
    import subprocess
    import zipfile
    from pathlib import Path

    cc = shutil.which("gcc")
    if cc is None:
        pytest.skip("no gcc")
    src = tmp_path / "sources"
    src.mkdir()
    with zipfile.ZipFile(native_fmu("PiezoAxis")) as z:
        for n in z.namelist():
            if n.startswith("sources/") and not n.endswith("/"):
                (src / Path(n).name).write_bytes(z.read(n))
    exe = tmp_path / "stress"
    subprocess.run(
        [
            cc,
            "-std=c99",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-O1",
            "-g",
            "-fsanitize=address,undefined",
            "-fno-sanitize-recover=all",
            f"-I{src}",
            *map(str, sorted(src.glob("*.c"))),
            str(Path(__file__).parent / "native_bench_stress.c"),
            "-lm",
            "-o",
            str(exe),
        ],
        check=True,
    )
    run = subprocess.run([str(exe)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    assert run.stdout.count("20000 steps") == 6, run.stdout
