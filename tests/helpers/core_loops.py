"""Closed loops of a controller core on the reference plant, shared by the tests of
GFNTSMC's options (tests/control/test_integral_action.py, tests/control/test_repetitive_control.py)."""

from __future__ import annotations

import numpy as np

from nanopos.physics.plant import PiezoAxisPlant, PlantParams
from nanopos.physics.reference import ScanReference

H = 5e-5


def closed_loop_u(ctrl, n: int = 2000, f: float = 100.0, seed: int = 4, eps: float = 0.0) -> np.ndarray:
    """The commands of ``ctrl`` (a core) over ``n`` steps closing the loop on the reference
    plant with 2e-4 V sensor noise (seed ``seed``), a triangle of ``f`` Hz."""
    ref = ScanReference(frequency=f)
    plant = PiezoAxisPlant(PlantParams(noise_std=2e-4, noise_seed=seed, eps=eps))
    out = []
    for k in range(n):
        u = ctrl.step(ref.y_ref, ref.dy_ref, plant.y_s, H)
        ref.step(k * H, H)
        plant.step(u, 0.0, H)
        out.append(u)
    return np.array(out)


def assert_fmu_equals_core(fmu_path, core, params: dict, n: int, f: float) -> None:
    """The FMU with ``params`` and the core, fed the same closed loop, give the same u at
    every step, bit for bit."""
    from nanopos.cosim.fmi_host import FmuInstance

    plant = PiezoAxisPlant(PlantParams(noise_std=2e-4, noise_seed=4))
    ref = ScanReference(frequency=f)
    with FmuInstance(fmu_path, "twin", params) as fmu:
        for k in range(n):
            for name, v in (("y_ref", ref.y_ref), ("dy_ref", ref.dy_ref), ("y_s", plant.y_s)):
                fmu.set(name, v)
            fmu.do_step(k * H, H)
            u = core.step(ref.y_ref, ref.dy_ref, plant.y_s, H)
            assert fmu.get("u") == u, k
            ref.step(k * H, H)
            plant.step(u, 0.0, H)
