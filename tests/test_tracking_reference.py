"""A short tracking case through the FMUs for every controller: one period of a
200 Hz, +/-10 um triangle; finite, bounded errors and equality with the stored
reference result ``tests/reference/tracking200_<ctrl>.csv``
(regenerate with ``python tests/reference/regenerate.py`` after a deliberate change)."""

import importlib.util
from pathlib import Path

import numpy as np
import pytest

from nanopos.experiments.results import read_csv

pytestmark = pytest.mark.fmu
HERE = Path(__file__).resolve().parent
_spec = importlib.util.spec_from_file_location("regenerate", HERE / "reference" / "regenerate.py")
regen = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(regen)

# 1e-9 um (1e-15 m): the case is deterministic double-precision arithmetic; a different
# numpy/BLAS may change last bits (1e-16 relative of 10 um, amplified by the loop over
# 100 steps to well under 1e-12 um), while any change of behaviour (a parameter in its
# 6th digit, one sample of delay, a changed law) moves y by more than 1e-6 um.
TOL_UM = 1e-9


@pytest.mark.parametrize("model", list(regen.CASES))
def test_one_period_200hz_matches_stored_reference(fmu_dir, model):
    if not (fmu_dir / f"{model}.fmu").is_file():
        pytest.skip(f"{model}.fmu is not built (controller not in the tree yet)")
    res = regen.run_case(fmu_dir, model)
    e = res["plant.y"] - res["ref.y_ref"]
    assert np.all(np.isfinite(e)) and np.all(np.isfinite(res["ctrl.u"]))
    # coarse sanity bound: a working tracker keeps |e| below the 20 um span of the scan
    assert np.max(np.abs(e)) < 2 * regen.AMP
    assert np.max(np.abs(res["plant.y"])) > 0.3 * regen.AMP  # and actually moves the stage
    path = regen.csv_path(model)
    assert path.is_file(), f"no stored reference {path}: run python tests/reference/regenerate.py"
    ref = read_csv(path)
    assert ref.dtype.names == res.dtype.names and len(ref) == len(res) == 101
    assert np.array_equal(ref["time"], res["time"])
    for n in ("ref.y_ref", "plant.y"):
        assert np.max(np.abs(ref[n] - res[n])) <= TOL_UM, n
    # the sensor volts and command with the same relative tolerance (V = um / 5, V ~ um / 3.2)
    for n in ("plant.y_s", "ctrl.u"):
        assert np.max(np.abs(ref[n] - res[n])) <= TOL_UM, n
