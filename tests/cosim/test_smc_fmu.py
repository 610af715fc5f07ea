"""GfntsmcController.fmu and LhosmcController.fmu through fmpy's FMU2Slave: validation,
bit for bit with their cores in a closed loop, bad parameters answered by fmi2Fatal."""

import pytest
from test_gfntsmc import H, triangle

from nanopos.control.gfntsmc import Gfntsmc
from nanopos.control.lhosmc import Lhosmc
from nanopos.cosim.fmi_host import FmiError, FmuInstance
from nanopos.physics.plant import PiezoAxisPlant, PlantParams

pytestmark = pytest.mark.fmu

FMUS = {"GfntsmcController": Gfntsmc, "LhosmcController": Lhosmc}


@pytest.mark.parametrize("model", sorted(FMUS))
def test_validate_has_zero_problems(fmu_dir, model):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(fmu_dir / f"{model}.fmu")) == []


@pytest.mark.parametrize(
    "model,params,steps",
    [
        ("GfntsmcController", {}, 1500),
        (
            "GfntsmcController",
            {"feedforward": False, "design_delay": 1, "p8": 19, "alpha": 0.5},
            600,
        ),  # n = 3 (first-order lag), a non-default exponent, no feedforward
        ("LhosmcController", {}, 1500),
    ],
)
def test_bit_for_bit_with_the_core_in_a_closed_loop(fmu_dir, model, params, steps):
    core = FMUS[model].from_params(**params)
    plant = PiezoAxisPlant(PlantParams(noise_std=2e-4, noise_seed=4))  # noise: inputs not smooth
    with FmuInstance(fmu_dir / f"{model}.fmu", "bitwise", params) as f:
        for k in range(steps):
            yr, dyr = triangle(k * H, 100.0)
            for name, v in (("y_ref", yr), ("dy_ref", dyr), ("y_s", plant.y_s)):
                f.set(name, v)
            f.do_step(k * H, H)
            u = core.step(yr, dyr, plant.y_s, H)
            assert f.get("u") == u, k
            if model == "GfntsmcController":
                for name, v in core.diagnostics().items():
                    assert f.get(name) == v, (k, name)
            plant.step(u, 0.0, H)


def test_paper_preset_runs_until_its_divergence_guard_gives_fatal(fmu_dir):
    with FmuInstance(fmu_dir / "GfntsmcController.fmu", "paper", {"preset": 1}) as f:
        plant = PiezoAxisPlant()
        with pytest.raises(FmiError, match="fatal"):
            for k in range(400):
                yr, dyr = triangle(k * H, 50.0)
                f.set("y_ref", yr)
                f.set("dy_ref", dyr)
                f.set("y_s", plant.y_s)
                f.do_step(k * H, H)
                plant.step(f.get("u"), 0.0, H)
        assert any("divergence guard" in m for _, m in f.logs)


@pytest.mark.parametrize(
    "model,name,value,words",
    [
        ("GfntsmcController", "p8", 24, "p8 = 24"),  # single-value check at fmi2SetInteger
        ("GfntsmcController", "beta", -1e-4, "beta = -0.0001"),
        ("GfntsmcController", "preset", 3, "preset = 3"),
        ("GfntsmcController", "lam1", 7, "lam1/lam2 = 7/5"),  # constraint checked in build_core
        ("GfntsmcController", "p8", 27, "p8/q8 = 27/13"),
        ("LhosmcController", "bl", 0.0, "bl = 0.0"),
        ("LhosmcController", "design_modes", 9, "design_modes = 9"),
    ],
)
def test_bad_parameter_is_fatal_and_named(fmu_dir, model, name, value, words):
    with pytest.raises(FmiError, match="fatal") as info:
        FmuInstance(fmu_dir / f"{model}.fmu", "bad", {name: value})
    assert words in str(info.value)


def test_state_roll_back(fmu_dir):
    with FmuInstance(fmu_dir / "GfntsmcController.fmu", "state") as f:
        for k in range(100):
            f.set("y_ref", triangle(k * H, 100.0)[0])
            f.set("y_s", 0.01 * k)
            f.do_step(k * H, H)
        st = f.fmu.getFMUstate()
        run1 = []
        for k in range(100, 150):
            f.set("y_s", 0.5)
            f.do_step(k * H, H)
            run1.append(f.get("u"))
        f.fmu.setFMUstate(st)
        run2 = []
        for k in range(100, 150):
            f.set("y_s", 0.5)
            f.do_step(k * H, H)
            run2.append(f.get("u"))
        assert run1 == run2
        f.fmu.freeFMUstate(st)
