"""The co-simulation master: equal to the in-process core loop, sampled-data
semantics (Gauss-Seidel) vs one extra sample of delay (Jacobi), errors that
name the FMU, the call and the time, every instance freed."""

import numpy as np
import pytest

from nanopos.cosim.fmi_host import FmiError, FmuInstance
from nanopos.cosim.loop import simulate_cores
from nanopos.cosim.master import cosimulate
from nanopos.cosim.registry import make_core
from nanopos.physics.plant import PiezoAxisPlant

pytestmark = pytest.mark.fmu
H = 5e-5
LOOP = [
    ("ref.y_ref", "ctrl.y_ref"),
    ("ref.dy_ref", "ctrl.dy_ref"),
    ("plant.y_s", "ctrl.y_s"),
    ("ctrl.u", "plant.u"),
]
REC = ["ref.y_ref", "ref.dy_ref", "plant.y", "plant.y_s", "plant.H", "ctrl.u", "plant.saturated"]
CONTROLLERS = ["PidController", "PpfiController", "GfntsmcController", "LhosmcController"]


def _fmus(fmu_dir, ctrl, ctrl_params, plant_params, ref_params):
    return {
        "ref": (fmu_dir / "ScanReference.fmu", ref_params),
        "ctrl": (fmu_dir / f"{ctrl}.fmu", ctrl_params),
        "plant": (fmu_dir / "PiezoAxis.fmu", plant_params),
    }


def _cores(ctrl, ctrl_params, plant_params, ref_params):
    return {
        "ref": ("ScanReference", ref_params),
        "ctrl": (ctrl, ctrl_params),
        "plant": ("PiezoAxis", plant_params),
    }


def _need(fmu_dir, ctrl):
    if not (fmu_dir / f"{ctrl}.fmu").is_file():
        pytest.skip(f"{ctrl}.fmu is not built (controller not in the tree yet)")


@pytest.mark.parametrize("coupling", ["gauss-seidel", "jacobi"])
@pytest.mark.parametrize("ctrl", CONTROLLERS)
def test_master_equals_core_loop_over_1000_steps(fmu_dir, ctrl, coupling):
    _need(fmu_dir, ctrl)
    # 100 Hz triangle through a plant with sensor noise and a perturbed mode, so that
    # every path (noise generator, parameters, both couplings) is exercised.
    ref = dict(frequency=100.0, amplitude=10.0)
    plant = dict(noise_std=2e-4, noise_seed=3, f1=700.0, eps=0.05)
    ctrl_p = dict(feedforward=True)
    a = cosimulate(
        _fmus(fmu_dir, ctrl, ctrl_p, plant, ref),
        LOOP,
        0.0,
        1000 * H,
        H,
        REC,
        coupling=coupling,
        order=["ref", "ctrl", "plant"],
    )
    b = simulate_cores(
        _cores(ctrl, ctrl_p, plant, ref),
        LOOP,
        0.0,
        1000 * H,
        H,
        REC,
        coupling=coupling,
        order=["ref", "ctrl", "plant"],
    )
    assert a.dtype.names == b.dtype.names and a.dtype.names[0] == "time"
    assert len(a) == 1001
    assert np.array_equal(a["time"], np.arange(1001) * H)  # t0 + k*h, not accumulated
    # 1e-12 um: the FMU runs the same core code on the same doubles; anything above
    # rounding (a different order, a lost sample) is far larger than 1e-12 um
    assert np.max(np.abs(a["plant.y"] - b["plant.y"])) <= 1e-12
    for n in REC:
        assert np.max(np.abs(a[n].astype(float) - b[n].astype(float))) <= 1e-12, n
    assert np.ptp(a["plant.y"]) > 5.0  # the loop really tracked something


def test_gauss_seidel_is_the_sampled_data_loop(fmu_dir):
    # at t_k the controller reads y_s(t_k), y_ref(t_k); its u_k is held by the plant
    # over [t_k, t_k+h] (row k+1 of ctrl.u).  Replay the recorded inputs through fresh
    # cores: both must be reproduced exactly.
    res = cosimulate(
        _fmus(fmu_dir, "PidController", {}, {}, dict(frequency=200.0)),
        LOOP,
        0.0,
        400 * H,
        H,
        REC,
        order=["ref", "ctrl", "plant"],
    )
    ctrl = make_core("PidController")
    plant = PiezoAxisPlant.from_params()
    for k in range(400):
        u = ctrl.step(res["ref.y_ref"][k], res["ref.dy_ref"][k], res["plant.y_s"][k], H)
        assert u == res["ctrl.u"][k + 1]
        plant.step(u, 0.0, H)
        assert plant.y == res["plant.y"][k + 1]


def test_jacobi_adds_one_sample_of_delay(fmu_dir):
    # open loop (y_s not connected): the controller's u sequence is the same in both
    # couplings; with Jacobi the plant applies it one sample later, so y is exactly
    # the Gauss-Seidel response shifted by one step.
    conns = [c for c in LOOP if c[0] != "plant.y_s"]
    comps = _fmus(fmu_dir, "PidController", {}, {}, dict(frequency=100.0))
    gs = cosimulate(comps, conns, 0.0, 300 * H, H, REC, "gauss-seidel", ["ref", "ctrl", "plant"])
    ja = cosimulate(comps, conns, 0.0, 300 * H, H, REC, "jacobi")
    assert np.array_equal(gs["ctrl.u"], ja["ctrl.u"])
    assert np.array_equal(ja["plant.y"][1:], gs["plant.y"][:-1])
    assert np.ptp(gs["plant.y"]) > 1.0


def test_source_position_in_order_does_not_matter(fmu_dir):
    comps = _fmus(fmu_dir, "PidController", {}, {}, dict(frequency=200.0))
    a = cosimulate(comps, LOOP, 0.0, 200 * H, H, REC, order=["ref", "ctrl", "plant"])
    b = cosimulate(comps, LOOP, 0.0, 200 * H, H, REC, order=["ctrl", "plant", "ref"])
    assert np.array_equal(a["plant.y"], b["plant.y"])


def test_plant_first_order_gives_the_one_step_delay_too(fmu_dir):
    comps = _fmus(fmu_dir, "PidController", {}, {}, dict(frequency=200.0))
    a = cosimulate(comps, LOOP, 0.0, 200 * H, H, REC, order=["plant", "ctrl", "ref"])
    b = cosimulate(comps, LOOP, 0.0, 200 * H, H, REC, coupling="jacobi")
    c = cosimulate(comps, LOOP, 0.0, 200 * H, H, REC, order=["ref", "ctrl", "plant"])
    # plant before controller: the controller reads the plant's new y_s(t_{k+1}) but the
    # plant held u_{k-1}: a different loop from both Jacobi and the sampled-data order
    assert not np.array_equal(a["plant.y"], c["plant.y"])
    assert not np.array_equal(b["plant.y"], c["plant.y"])


class _Count:
    def __init__(self, monkeypatch):
        self.freed = []
        orig = FmuInstance.free

        def free(inst):
            if inst._live:
                self.freed.append(inst.name)
            orig(inst)

        monkeypatch.setattr(FmuInstance, "free", free)


def test_bad_status_names_fmu_call_and_time_and_frees_all(fmu_dir, monkeypatch):
    cnt = _Count(monkeypatch)
    # a PID whose gain KP = 1.7e308 makes u = KP*e + ... overflow once the tracking error
    # e = y_ref/5 passes about 1 V of a 50 Hz, 10 um triangle: the controller refuses that
    # step with fmi2Discard (it never outputs inf); the step is found from the cores
    KP = 1.7e308
    comps = {"ref": (fmu_dir / "ScanReference.fmu", {}), "ctrl": (fmu_dir / "PidController.fmu", dict(KP=KP))}
    ref, pid = make_core("ScanReference"), make_core("PidController", KP=KP)
    k = 0
    while np.isfinite(pid.step(*ref.value(k * H), 0.0, H)):
        k += 1
    assert 20 < k < 100  # the overflow comes at a step of its own, not at the first
    with pytest.raises(FmiError) as ei:
        cosimulate(
            comps, [("ref.y_ref", "ctrl.y_ref"), ("ref.dy_ref", "ctrl.dy_ref")], 0.0, 0.01, H, ["ctrl.u"]
        )
    msg = str(ei.value)
    assert "'ctrl'" in msg and "PidController.fmu" in msg and "fmi2DoStep" in msg
    assert "Discard" in msg and "output u would be inf" in msg
    t_fail = float(msg.split("at t = ")[1].split(" s")[0])
    assert abs(t_fail - k * H) < 1e-9  # the step that overflowed, to printed precision
    assert sorted(cnt.freed) == ["ctrl", "ref"]


def test_failing_instantiation_frees_the_others(fmu_dir, monkeypatch):
    cnt = _Count(monkeypatch)
    comps = {"ref": (fmu_dir / "ScanReference.fmu", {}), "plant": (fmu_dir / "PiezoAxis.fmu", dict(eps=-2.0))}
    with pytest.raises(FmiError, match="eps"):
        cosimulate(comps, [("ref.y_ref", "plant.u")], 0.0, 0.001, H, ["plant.y"])
    assert "ref" in cnt.freed


@pytest.mark.parametrize(
    "conns, record, kw, word",
    [
        ([("ref.y_ref", "plant.uu")], ["plant.y"], {}, "no variable 'uu'"),
        ([("ref.y_ref", "plantx.u")], ["plant.y"], {}, "no component 'plantx'"),
        ([("plant.u", "ref.y_ref")], ["plant.y"], {}, "causality"),
        ([("ref.y_ref", "plant.u"), ("ref.dy_ref", "plant.u")], ["plant.y"], {}, "connected twice"),
        ([("ref.y_ref", "plant.u")], ["plant.z"], {}, "no variable 'z'"),
        ([("ref.y_ref", "plant.u")], ["plant.y"], dict(coupling="gs"), "coupling"),
        ([("ref.y_ref", "plant.u")], ["plant.y"], dict(order=["plant"]), "order"),
        ([("ref.y_ref", "plant.u")], ["plant.y"], dict(h=0.0), "step"),
        ([("ref.y_ref", "plant.u")], ["plant.y"], dict(h=3e-5), "whole number"),
    ],
)
def test_bad_arguments_fail_before_any_instance(fmu_dir, monkeypatch, conns, record, kw, word):
    cnt = _Count(monkeypatch)
    comps = {"ref": (fmu_dir / "ScanReference.fmu", {}), "plant": (fmu_dir / "PiezoAxis.fmu", {})}
    h = kw.pop("h", H)
    with pytest.raises(ValueError, match=word):
        cosimulate(comps, conns, 0.0, 0.001, h, record, **kw)
    assert cnt.freed == []


def test_result_works_with_fmpy_utilities(fmu_dir, tmp_path):
    from fmpy.util import read_csv as fmpy_read_csv
    from fmpy.util import write_csv as fmpy_write_csv

    from nanopos.experiments.results import read_csv, write_csv

    comps = _fmus(fmu_dir, "PidController", {}, {}, dict(frequency=200.0))
    res = cosimulate(comps, LOOP, 0.0, 50 * H, H, REC, order=["ref", "ctrl", "plant"])
    fmpy_write_csv(tmp_path / "fmpy.csv", res)
    write_csv(tmp_path / "ours.csv", res)
    a, b = fmpy_read_csv(tmp_path / "fmpy.csv"), read_csv(tmp_path / "ours.csv")
    assert a.dtype.names == b.dtype.names == res.dtype.names
    for n in res.dtype.names:  # both layouts round-trip the doubles exactly
        assert np.array_equal(a[n].astype(float), res[n].astype(float))
        assert np.array_equal(b[n], res[n].astype(float))
    fmpy_read_csv(tmp_path / "ours.csv")  # fmpy reads our CSV too
