"""PidController.fmu and PpfiController.fmu through fmpy's FMU2Slave: bit for bit
with their cores, validation, error policy, FMU state."""

import math

import numpy as np
import pytest

from nanopos.control.pid import Pid
from nanopos.control.ppfi import PpfI
from nanopos.cosim.fmi_host import FmiError, FmuInstance
from nanopos.physics.reference import ScanReference

pytestmark = pytest.mark.fmu
H = 5e-5
MODELS = {"PidController": Pid, "PpfiController": PpfI}


def _inputs(n, seed):
    """A 50 Hz, +/-10 um triangle and a sensor signal that roughly follows it."""
    rng = np.random.default_rng(seed)
    ref = ScanReference(waveform=0, frequency=50.0, amplitude=10.0)
    out = []
    for k in range(n):
        y_ref, dy_ref = ref.value(k * H)
        out.append((y_ref, dy_ref, y_ref / 5 + rng.normal(0, 0.05)))
    return out


@pytest.mark.parametrize("model", sorted(MODELS))
def test_validate_has_zero_problems(fmu_dir, model):
    from fmpy.validation import validate_fmu

    assert validate_fmu(str(fmu_dir / f"{model}.fmu")) == []


CASES = [
    ("PidController", {}),
    ("PidController", {"feedforward": True, "tau_d": 1e-5, "KP": 1.2, "a1": 1.4}),
    ("PpfiController", {}),
    ("PpfiController", {"feedforward": True, "KI": 1200.0}),
    ("PpfiController", {"feedforward": True, "ppf_ref": 0.0, "ff_scale": 0.1668, "ppf_a1": 12000.0}),
]


@pytest.mark.parametrize("model,params", CASES)
def test_bit_for_bit_with_core_over_2000_steps(fmu_dir, model, params):
    core = MODELS[model].from_params(**params)
    with FmuInstance(fmu_dir / f"{model}.fmu", "bitwise", params) as f:
        assert f.get("u") == 0.0  # valid at t0 (initial = exact)
        for k, (y_ref, dy_ref, ys) in enumerate(_inputs(2000, 3)):
            f.set("y_ref", y_ref)
            f.set("dy_ref", dy_ref)
            f.set("y_s", ys)
            f.do_step(k * H, H)
            assert f.get("u") == core.step(y_ref, dy_ref, ys, H), k


@pytest.mark.parametrize(
    "model,name,value",
    [
        ("PidController", "KP", -1.0),
        ("PidController", "tau_d", -1e-3),
        ("PidController", "KI", math.nan),
        ("PpfiController", "ppf_a0", 0.0),
        ("PpfiController", "KI", -5.0),
        ("PpfiController", "d", -3.2),
    ],
)
def test_bad_parameter_is_fatal_with_a_message(fmu_dir, model, name, value):
    with pytest.raises(FmiError, match="fatal") as info:
        FmuInstance(fmu_dir / f"{model}.fmu", "bad_param", {name: value})
    assert f"{name} = {value!r}" in str(info.value)


@pytest.mark.parametrize("model", sorted(MODELS))
def test_inconsistent_bouc_wen_model_is_fatal_at_initialisation(fmu_dir, model):
    with pytest.raises(FmiError, match="fatal") as info:
        FmuInstance(fmu_dir / f"{model}.fmu", "bad_bw", {"a2": -0.6, "a3": 0.0})
    assert "a2 + a3" in str(info.value)


@pytest.mark.parametrize("model", sorted(MODELS))
def test_non_finite_input_is_discarded_and_state_kept(fmu_dir, model):
    core = MODELS[model]()
    with FmuInstance(fmu_dir / f"{model}.fmu", "bad_input") as f:
        f.set("y_ref", 1.0)
        f.do_step(0.0, H)
        core.step(1.0, 0.0, 0.0, H)
        st = f.fmu.getFMUstate()
        f.set("y_s", math.nan)
        with pytest.raises(FmiError, match="discard"):
            f.do_step(H, H)
        assert any("y_s" in m and "nan" in m for _, m in f.logs)
        # FMI 2.0: the discarded step leaves the instance in stepFailed, its values untouched;
        # the state taken before brings stepComplete back (docs/drop-in.md "One error table")
        f.fmu.setFMUstate(st)
        f.fmu.freeFMUstate(st)
        f.set("y_s", 0.1)
        f.do_step(H, H)
        assert f.get("u") == core.step(1.0, 0.0, 0.1, H)


@pytest.mark.parametrize("model", sorted(MODELS))
def test_fmu_state_roll_back(fmu_dir, model):
    ins = _inputs(300, 8)
    with FmuInstance(fmu_dir / f"{model}.fmu", "state", {"feedforward": True}) as f:

        def run(rows, k0):
            out = []
            for k, (a, b, c) in enumerate(rows, k0):
                f.set("y_ref", a)
                f.set("dy_ref", b)
                f.set("y_s", c)
                f.do_step(k * H, H)
                out.append(f.get("u"))
            return out

        run(ins[:100], 0)
        st = f.fmu.getFMUstate()
        run1 = run(ins[100:], 100)
        f.fmu.setFMUstate(st)
        run2 = run(ins[100:], 100)
        f.fmu.freeFMUstate(st)
        assert run1 == run2
