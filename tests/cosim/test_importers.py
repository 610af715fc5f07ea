"""The closed loops under two independent FMI 2.0 importers from PyPI (not ours, not
fmpy): libcosim of the Open Simulation Platform (libcosimpy) and ecos (ecospy).

Both couple fixed-step in Jacobi order (every FMU steps on the outputs of the
previous communication point, inputs set from the outputs at t_0 for the first
step); our master runs the same loop in the same order and the recorded plant
position must agree to 1e-9 um over 0.1 s at 20 kHz (2000 steps).

Print the agreement figures with ``python -m pytest tests/cosim/test_importers.py -s -q``.
"""

from __future__ import annotations

import importlib.metadata

import build_fmus
import dropin_helpers as dh
import numpy as np
import pytest

from nanopos.cosim.ssp import CONTROLLERS, H, closed_loop

pytestmark = [pytest.mark.fmu]
N = 2000  # 0.1 s at 20 kHz
RECORD = ["plant.y", "ctrl.u"]
# agreement asked of an independent importer: 1e-9 um (a picometre).  What may
# legitimately differ is the time each importer passes to doStep (libcosim: integer
# nanoseconds, ecos: accumulated doubles, ours: k*h), i.e. the reference's phase by
# a few ulps; in a stable loop that stays near 1e-12 um.
TOL_Y = 1e-9

PRESENT = [c for c in CONTROLLERS if c in build_fmus.expected_fmus()]
# The published PID (KP 1.5, KI 6500, KD 5e-4) is stable with Gauss-Seidel coupling
# only: Jacobi coupling adds one sample (50 us) of loop delay and the loop grows into
# a saturated oscillation (test_published_pid_is_unstable_under_jacobi).  An unstable
# loop amplifies the importers' ulp-level time differences by ~1e5, so the absolute
# 1e-9 um comparison runs the PID with all three gains scaled by 0.6 (stable in Jacobi
# coupling, found by a sweep 1.0/0.8/0.6/0.5); the published gains are compared too,
# relative to the size of the (diverging) trajectory.
JACOBI_PID = {"KP": 1.5 * 0.6, "KI": 6500.0 * 0.6, "KD": 5e-4 * 0.6}
LOOP_PARAMS = {"PidController": JACOBI_PID}


def _version(dist):
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def _importer_available(name):
    if name == "libcosim":
        if _version("libcosimpy") is None:
            return "libcosimpy is not installed (pip install libcosimpy)"
    elif name == "ecos":
        if _version("ecospy") is None:
            return "ecospy is not installed (pip install ecospy tbb)"
    return None


def master_run(components, connections, n_steps, h, record):
    """Our master in Jacobi order, rows after each step (t_1 .. t_n)."""
    from nanopos.cosim.master import cosimulate

    res = cosimulate(components, connections, 0.0, n_steps * h, h, record, coupling="jacobi")
    rows = np.column_stack([res[r] for r in record])
    if len(rows) == n_steps + 1:  # a row at t_0 first
        rows = rows[1:]
    assert len(rows) == n_steps, (len(rows), n_steps)
    return rows


def reference_run(components, connections, n_steps=N, h=H, record=RECORD):
    try:
        import nanopos.cosim.master  # noqa: F401
    except ImportError:
        return dh.jacobi_loop(components, connections, n_steps, h, record)
    return master_run(components, connections, n_steps, h, record)


@pytest.fixture(scope="module")
def references(fmu_dir):
    """Our master's run of each closed loop (computed once per module)."""
    out = {}
    for ctrl in PRESENT:
        comps, conns = closed_loop(fmu_dir, ctrl, ctrl_params=LOOP_PARAMS.get(ctrl))
        out[ctrl] = reference_run(comps, conns)
    return out


@pytest.mark.parametrize("importer", ["libcosim", "ecos"])
@pytest.mark.parametrize("controller", PRESENT)
def test_closed_loop_agrees_with_our_master(fmu_dir, references, controller, importer):
    why = _importer_available(importer)
    if why:
        pytest.skip(why)
    comps, conns = closed_loop(fmu_dir, controller, ctrl_params=LOOP_PARAMS.get(controller))
    func = {"libcosim": "run_libcosim", "ecos": "run_ecos"}[importer]
    got = dh.in_subprocess(func, components=comps, connections=conns, n_steps=N, h=H, record=RECORD)
    ref = references[controller]
    dy = float(np.max(np.abs(got[:, 0] - ref[:, 0])))
    du = float(np.max(np.abs(got[:, 1] - ref[:, 1])))
    version = _version("libcosimpy" if importer == "libcosim" else "ecospy")
    print(
        f"\n{importer} {version} {controller}: max|dy| = {dy:.3e} um, max|du| = {du:.3e} V, "
        f"|y| max {np.max(np.abs(ref[:, 0])):.3f} um over {N} steps"
    )
    # the loop really ran: the plant followed the reference (it moved by micrometres)
    assert np.max(np.abs(ref[:, 0])) > 1.0
    assert np.all(np.isfinite(got))
    assert dy <= TOL_Y


@pytest.mark.parametrize("importer", ["libcosim", "ecos"])
def test_importer_sets_parameters(fmu_dir, importer):
    """A non-default parameter reaches the FMU through the importer: the plant with half
    the sensor gain reads twice the sensor voltage (bit-for-bit the same as ours)."""
    why = _importer_available(importer)
    if why:
        pytest.skip(why)
    comps = {
        "ref": (fmu_dir / "ScanReference.fmu", {"amplitude": 4.0, "frequency": 100.0}),
        "plant": (fmu_dir / "PiezoAxis.fmu", {"sensor_gain": 2.5, "eps": 0.1}),
    }
    # open loop: the reference drives the amplifier input directly
    conns = [("ref.y_ref", "plant.u")]
    func = {"libcosim": "run_libcosim", "ecos": "run_ecos"}[importer]
    rec = ["plant.y", "plant.y_s"]
    got = dh.in_subprocess(func, components=comps, connections=conns, n_steps=400, h=H, record=rec)
    ref = dh.jacobi_loop(comps, conns, 400, H, rec)
    assert np.max(np.abs(got - ref)) <= TOL_Y
    # y_s = y / sensor_gain: one rounded division apart at most (a few ulps, 1e-12 relative)
    assert np.allclose(got[:, 1], got[:, 0] / 2.5, rtol=1e-12, atol=0)


def test_published_pid_is_unstable_under_jacobi(fmu_dir):
    """Why the importer comparison scales the PID: with the published gains the loop
    tracks in Gauss-Seidel order (error of a few um) and runs away in Jacobi order."""
    from nanopos.cosim.master import cosimulate

    comps, conns = closed_loop(fmu_dir, "PidController")
    rec = ["plant.y", "ref.y_ref"]
    err = {}
    for coupling in ("gauss-seidel", "jacobi"):
        r = cosimulate(comps, conns, 0.0, N * H, H, rec, coupling=coupling)
        err[coupling] = float(np.max(np.abs(r["plant.y"] - r["ref.y_ref"])[N // 2 :]))
    print(f"\npublished PID, max |e| over the 2nd half: {err}")
    # thresholds far from both measured values (0.94 and 70.5 um): a tracking loop stays
    # within half the +/-10 um amplitude, an unstable one leaves twice the amplitude
    assert err["gauss-seidel"] < 5.0
    assert err["jacobi"] > 20.0
    comps, conns = closed_loop(fmu_dir, "PidController", ctrl_params=JACOBI_PID)
    r = cosimulate(comps, conns, 0.0, N * H, H, rec, coupling="jacobi")
    assert float(np.max(np.abs(r["plant.y"] - r["ref.y_ref"])[N // 2 :])) < 5.0  # scaled: tracks


@pytest.mark.parametrize("importer", ["libcosim", "ecos"])
def test_published_pid_differs_only_by_time_rounding(fmu_dir, importer):
    """The published PID under an importer, Jacobi: the only input that differs from our
    master is the reference, by time rounding (libcosim: integer ns; ecos: accumulated
    time), and the diverging loop amplifies it in proportion to its own size."""
    why = _importer_available(importer)
    if why:
        pytest.skip(why)
    comps, conns = closed_loop(fmu_dir, "PidController")
    rec = ["plant.y", "ref.y_ref"]
    func = {"libcosim": "run_libcosim", "ecos": "run_ecos"}[importer]
    got = dh.in_subprocess(func, components=comps, connections=conns, n_steps=N, h=H, record=rec)
    ref = reference_run(comps, conns, record=rec)
    d_ref = float(np.max(np.abs(got[:, 1] - ref[:, 1])))
    rel = float(np.max(np.abs(got[:, 0] - ref[:, 0])) / np.max(np.abs(ref[:, 0])))
    print(f"\n{importer} published PID: max|dy_ref| = {d_ref:.2e} um, max|dy|/max|y| = {rel:.2e}")
    # time error of 2000 accumulated additions of 5e-5 s: < 2000 * ulp(0.1 s) = 2.8e-14 s;
    # times the triangle's slope 2000 um/s: < 6e-11 um
    assert d_ref < 1e-10
    # an unstable loop grows any difference with itself; 1e-9 relative is 1e-9 um per um
    assert rel < 1e-9
