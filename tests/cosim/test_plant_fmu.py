"""PiezoAxis.fmu through fmpy's FMU2Slave: bit-for-bit with the core, validation,
independence of instances, bad input answered by an FMI error status."""

import math

import numpy as np
import pytest

from nanopos.cosim.fmi_host import FmiError, FmuInstance
from nanopos.physics.hysteresis import BoucWenParams
from nanopos.physics.linear import REFERENCE_MODES, Mode
from nanopos.physics.plant import PiezoAxisPlant, PlantParams

pytestmark = pytest.mark.fmu
H = 5e-5


@pytest.fixture
def plant_fmu(fmu_dir):
    return fmu_dir / "PiezoAxis.fmu"


def test_validate_has_zero_problems(plant_fmu):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(plant_fmu)) == []


def test_bit_for_bit_with_core_over_2000_steps(plant_fmu):
    rng = np.random.default_rng(11)
    u = np.cumsum(rng.normal(0, 0.8, 2000)).clip(-12, 12)  # reaches the clamp too
    dist = rng.normal(0, 0.01, 2000)
    params = dict(eps=0.05, noise_std=2e-4, noise_seed=5, f1=700.0, zeta1=0.03)
    modes = (Mode(700.0, 0.03, REFERENCE_MODES[0].gain),) + REFERENCE_MODES[1:]
    core = PiezoAxisPlant(PlantParams(modes=modes, eps=0.05, noise_std=2e-4, noise_seed=5))
    with FmuInstance(plant_fmu, "bitwise", params) as f:
        for k in range(2000):
            f.set("u", u[k])
            f.set("disturbance", dist[k])
            f.do_step(k * H, H)
            core.step(u[k], dist[k], H)
            for name in ("y", "y_s", "H"):
                assert f.get(name) == getattr(core, name), (k, name)
        assert f.get("saturated") == core.saturated > 0


def test_two_instances_stay_independent(plant_fmu):
    a = FmuInstance(plant_fmu, "a", dict(eps=0.2))
    b = FmuInstance(plant_fmu, "b", dict(hysteresis=False, d=2.0))
    ca = PiezoAxisPlant(PlantParams(eps=0.2))
    cb = PiezoAxisPlant(PlantParams(hysteresis=False, bouc_wen=BoucWenParams(d=2.0)))
    try:
        for k in range(500):
            for f, c, u in ((a, ca, 1.0), (b, cb, -2.0)):
                f.set("u", u)
                f.do_step(k * H, H)
                c.step(u, 0.0, H)
                assert f.get("y") == c.y
    finally:
        a.free()
        b.free()


def test_any_positive_step_is_exact(plant_fmu):
    with FmuInstance(plant_fmu, "steps") as f:
        core = PiezoAxisPlant()
        t = 0.0
        for h in (1e-6, 5e-5, 1e-3, 3.3e-5):
            f.set("u", 2.0)
            f.do_step(t, h)
            core.step(2.0, 0.0, h)
            t += h
            assert f.get("y") == core.y


def _log_names(f, *words):
    text = " ".join(m for s, m in f.logs)
    return all(w in text for w in words)


@pytest.mark.parametrize("name,value", [("u", math.nan), ("u", math.inf), ("disturbance", -math.inf)])
def test_non_finite_input_is_discarded_with_a_message(plant_fmu, name, value):
    with FmuInstance(plant_fmu, "bad_input") as f:
        st = f.fmu.getFMUstate()
        f.set(name, value)
        with pytest.raises(FmiError, match="discard"):
            f.do_step(0.0, H)
        assert _log_names(f, name, repr(value))
        # the state is untouched (FMI 2.0: the instance is in stepFailed): the state taken
        # before brings stepComplete back, and a corrected input steps on normally
        f.fmu.setFMUstate(st)
        f.fmu.freeFMUstate(st)
        f.set(name, 0.0)
        f.do_step(0.0, H)
        assert f.get("y") == 0.0


@pytest.mark.parametrize("h", [0.0, -5e-5, math.nan])
def test_bad_step_size_is_discarded(plant_fmu, h):
    with FmuInstance(plant_fmu, "bad_step") as f:
        with pytest.raises(FmiError, match="discard"):
            f.do_step(0.0, h)
        assert _log_names(f, "step size", repr(h))


@pytest.mark.parametrize(
    "name,value", [("eps", math.nan), ("noise_std", -1e-3), ("f1", 0.0), ("eps", -0.995), ("u_max", -1.0)]
)
def test_bad_parameter_is_fatal_with_a_message(plant_fmu, name, value):
    with pytest.raises(FmiError, match="fatal") as info:
        FmuInstance(plant_fmu, "bad_param", {name: value})
    # the FMU's own error-level message names the parameter and the value
    assert f"{name} = {value!r}" in str(info.value)
    # the host survives and goes on with a fresh instance
    with FmuInstance(plant_fmu, "after") as g:
        g.do_step(0.0, H)


def test_fixed_parameter_after_init_is_refused(plant_fmu):
    with FmuInstance(plant_fmu, "fixed") as f:
        with pytest.raises(FmiError, match="fatal"):
            f.set("eps", 0.1)
        assert _log_names(f, "eps", "fixed")


def test_reset_and_state_roll_back(plant_fmu):
    with FmuInstance(plant_fmu, "state", dict(noise_std=1e-4)) as f:
        f.set("u", 1.5)
        for k in range(50):
            f.do_step(k * H, H)
        st = f.fmu.getFMUstate()
        run1 = []
        for k in range(50, 150):
            f.do_step(k * H, H)
            run1.append(f.get("y_s"))
        f.fmu.setFMUstate(st)
        run2 = []
        for k in range(50, 150):
            f.do_step(k * H, H)
            run2.append(f.get("y_s"))
        assert run1 == run2
        f.fmu.freeFMUstate(st)


def test_host_survives_many_fatal_errors(plant_fmu, tmp_path):
    """pythonfmu 0.7.0 over-releases objects on every fatal error; our base class
    compensates.  Run in a subprocess so that a crash is seen as a failure."""
    import subprocess
    import sys
    import textwrap

    script = tmp_path / "many_fatal.py"
    script.write_text(
        textwrap.dedent(f"""
        import gc, math
        from nanopos.cosim.fmi_host import FmiError, FmuInstance, exit_process
        for i in range(40):
            try:
                FmuInstance({str(plant_fmu)!r}, "x", {{"eps": math.nan if i % 2 else -0.995}})
            except FmiError:
                pass
            gc.collect()
        f = FmuInstance({str(plant_fmu)!r}, "alive")
        f.do_step(0.0, 5e-5)
        f.free()
        gc.collect()
        print("alive")
        exit_process(0)  # pythonfmu's own exit handlers abort ~1 exit in 10 (docs/drop-in.md)
    """)
    )
    out = subprocess.run([sys.executable, str(script)], capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert "alive" in out.stdout
