"""Step-size jitter: hosts that pass ``h = t_{k+1} - t_k`` from accumulated or multiplied
times (fmpy's ``simulate_fmu``, fmusim) differ from 5e-5 s by ulps of t.  The controllers
treat a step within ``STEP_RTOL`` (nanopos.control.stepsize) of a known step as that
step, so

* their arithmetic is bit for bit that of the constant-step run (core level, exact);
* they build no discretisation for such steps (counted);
* another rate is built once, kept, and gives what a fresh build gives (exact);
* each controller FMU under ``fmpy.simulate_fmu(output_interval=5e-5)`` and in a
  Gauss-Seidel loop with jittered steps equals our constant-step master to 1e-12;
* the FMUs warn, once per distinct step size, when h is not the design step.

Speed (the point of it) is measured by ``python benchmarks/jitter_speed.py``, not here.
"""

from __future__ import annotations

import json
import subprocess
import sys
import textwrap

import numpy as np
import pytest

from nanopos.control import stepsize
from nanopos.control.stepsize import DESIGN_STEP, STEP_RTOL, StepSnap
from nanopos.cosim.registry import make_core

H = DESIGN_STEP
CONTROLLERS = ("GfntsmcController", "LhosmcController", "PpfiController", "PidController")
REF = {"waveform": 0, "frequency": 50.0, "amplitude": 10.0}
# 1e-12 um / V: what the issue asks.  The controllers' own arithmetic is exact (0); what
# may remain is the plant and the reference evaluated at the host's times, which differ
# from k*h by ulps of t (<= 1.4e-17 s at t <= 0.1 s; the loop's slope of 2000 um/s
# turns that into ~3e-14 um, and the plant's discretisation for an h one ulp off moves
# y by ~1e-13 um at most over the run).
TOL = 1e-12


def accumulated_steps(n: int, h: float = H) -> list[float]:
    """h_k = t_{k+1} - t_k with t_{k+1} = t_k + h (fmusim, ecos-style accumulation)."""
    t, out = 0.0, []
    for _ in range(n):
        t1 = t + h
        out.append(t1 - t)
        t = t1
    return out


def multiplied_steps(n: int, h: float = H) -> list[float]:
    """h_k = (k+1)*h - k*h (fmpy's simulate_fmu)."""
    return [(k + 1) * h - k * h for k in range(n)]


def _inputs(n: int):
    """A closed-loop-like input sequence: the 50 Hz triangle and a sensor signal."""
    ref = make_core("ScanReference", **REF)
    ref.reset(0.0)
    rows = []
    for k in range(n):
        y_s = 0.19 * ref.y_ref + 0.01 * np.sin(2e3 * k * H)
        rows.append((ref.y_ref, ref.dy_ref, float(y_s)))
        ref.step(k * H, H)
    return rows


def _counting(core):
    """Count the discretisations a sliding-mode core builds from now on."""
    n = [0]
    if hasattr(core, "_build"):
        orig = core._build

        def build(h):
            n[0] += 1
            return orig(h)

        core._build = build
    return n


def test_jitter_is_real():
    """The host step sizes this is about: most steps differ from 5e-5 by ulps, in a dozen
    distinct values (issue: 1998 of 2000 steps, 13 values)."""
    for steps in (accumulated_steps(2000), multiplied_steps(2000)):
        off = [h for h in steps if h != H]
        assert len(off) > 1000
        assert 5 <= len(set(steps)) <= 40
        assert max(abs(h / H - 1) for h in steps) < 1e-11  # ulps of t <= 0.1 s


@pytest.mark.parametrize("model", CONTROLLERS)
@pytest.mark.parametrize("kind", ["accumulated", "multiplied"])
def test_core_under_jitter_is_the_constant_step_core(model, kind):
    steps = (accumulated_steps if kind == "accumulated" else multiplied_steps)(2000)
    rows = _inputs(2000)
    a, b = make_core(model), make_core(model)
    builds = _counting(b)
    ua = [a.step(*r, H) for r in rows]
    ub = [b.step(*r, h) for r, h in zip(rows, steps, strict=True)]
    assert ua == ub  # bit for bit: the jittered steps are the design step
    assert builds[0] == 0  # and no discretisation was built for them


@pytest.mark.parametrize("model", ["GfntsmcController", "LhosmcController"])
def test_another_rate_is_built_once_and_kept(model):
    """Blocks at 5e-5, 1e-4 (jittered), 5e-5, 1e-4: two builds in all (the second 1e-4
    block reuses the first), each block equal to a core freshly discretised for it."""
    h2 = 1e-4
    blocks = [(H, 300), (h2, 200), (H, 300), (h2, 200)]
    rows = _inputs(1000)
    cached, fresh = make_core(model), make_core(model)
    builds = _counting(cached)
    got, want, i = [], [], 0
    for hb, n in blocks:
        fresh._build(hb)  # a new discretisation for every block (the reference)
        steps = accumulated_steps(n, hb)
        for k in range(n):
            got.append(cached.step(*rows[i], steps[k]))
            want.append(fresh.step(*rows[i], hb))
            i += 1
    assert got == want
    assert builds[0] == 1  # 1e-4 once; 5e-5 is the design step, built at construction


@pytest.mark.parametrize("model", ["PpfiController", "PidController"])
def test_baselines_at_another_rate_use_that_rate(model):
    """A step beyond the tolerance is used as given (no snapping to the design step)."""
    rows = _inputs(200)
    a, b = make_core(model), make_core(model)
    h2 = 1e-4
    ua = [a.step(*r, h2) for r in rows]
    ub = [b.step(*r, h) for r, h in zip(rows, accumulated_steps(200, h2), strict=True)]
    assert ua == ub
    c = make_core(model)
    uc = [c.step(*r, H) for r in rows]
    assert max(abs(x - y) for x, y in zip(ua, uc, strict=True)) > 1e-3  # it is another controller


def test_step_snap_rules():
    s = StepSnap(H)
    assert s(H * (1 + 0.5 * STEP_RTOL)) == H
    assert s(H * (1 + 2 * STEP_RTOL)) == H * (1 + 2 * STEP_RTOL)  # another step: kept as known
    assert s(H * (1 + 2.4 * STEP_RTOL)) == H * (1 + 2 * STEP_RTOL)
    for bad in (float("nan"), float("inf"), 0.0, -H):
        assert s(bad) == bad or (bad != bad and s(bad) != s(bad))
    assert all(np.isfinite(x) and x > 0 for x in s.steps)
    for k in range(3 * stepsize.MAX_STEPS):
        s(1e-3 * (1 + k * 1e-3))
    assert len(s.steps) == stepsize.MAX_STEPS


def test_kept_discretisations_are_bounded():
    core = make_core("LhosmcController")
    rows = _inputs(3 * stepsize.MAX_STEPS)
    for k, r in enumerate(rows):
        core.step(*r, H * (1.0 + 0.01 * (k + 1)))
    assert len(core._builds) == stepsize.MAX_STEPS
    assert core.h_design in core._builds


# ---- the FMUs -----------------------------------------------------------------------------
def _master(fmu_dir, controller, n):
    from nanopos.cosim.master import cosimulate
    from nanopos.cosim.ssp import closed_loop

    comps, conns = closed_loop(fmu_dir, controller, ref_params=REF)
    return cosimulate(
        comps,
        conns,
        0.0,
        n * H,
        H,
        ["ref.y_ref", "ref.dy_ref", "plant.y_s", "plant.y", "ctrl.u"],
        coupling="gauss-seidel",
        order=["ref", "ctrl", "plant"],
    )


def _gs_loop(fmu_dir, controller, times, steps):
    """Gauss-Seidel (ref -> ctrl -> plant) over the FMUs, ``doStep(times[k], steps[k])``."""
    from nanopos.cosim.fmi_host import FmuInstance
    from nanopos.cosim.ssp import closed_loop

    comps, _ = closed_loop(fmu_dir, controller, ref_params=REF)
    inst = {k: FmuInstance(p, k, params) for k, (p, params) in comps.items()}
    ref, ctrl, plant = inst["ref"], inst["ctrl"], inst["plant"]
    try:
        y, u = [plant.get("y")], [ctrl.get("u")]
        for t, h in zip(times, steps, strict=True):
            ctrl.set("y_ref", ref.get("y_ref"))
            ctrl.set("dy_ref", ref.get("dy_ref"))
            ctrl.set("y_s", plant.get("y_s"))
            ctrl.do_step(t, h)
            plant.set("u", ctrl.get("u"))
            plant.do_step(t, h)
            ref.do_step(t, h)
            y.append(plant.get("y"))
            u.append(ctrl.get("u"))
        warnings = [m for s, m in ctrl.logs if s == 1]
        return np.array(y), np.array(u), warnings
    finally:
        for f in inst.values():
            f.free()


@pytest.mark.fmu
@pytest.mark.parametrize("controller", CONTROLLERS)
def test_fmu_loop_with_jittered_steps_equals_the_constant_step_loop(fmu_dir, controller):
    """Multiplied times (t_k = k*h, fmpy): against our master itself.  Accumulated times
    (t_{k+1} = t_k + h, fmusim): t_k drifts from k*h (2.8e-15 s after 2000 steps), which
    moves the reference's phase (5.7e-12 um on the 2000 um/s slope) whatever the step
    sizes; so the constant-step loop of that case is the same loop at the same t_k with
    h = 5e-5 exactly."""
    n = 2000
    m = _master(fmu_dir, controller, n)
    mult = multiplied_steps(n)
    acc = accumulated_steps(n)
    acc_t = list(np.cumsum([0.0] + acc[:-1]))  # the accumulated times (same additions)
    t = 0.0
    for k in range(n):
        assert acc_t[k] == t
        t += H
    y_c, u_c, _ = _gs_loop(fmu_dir, controller, acc_t, [H] * n)
    cases = (
        ("multiplied", [k * H for k in range(n)], mult, m["plant.y"], m["ctrl.u"]),
        ("accumulated", acc_t, acc, y_c, u_c),
    )
    for kind, times, steps, y_ref, u_ref in cases:
        y, u, warnings = _gs_loop(fmu_dir, controller, times, steps)
        dy = float(np.max(np.abs(y - y_ref)))
        du = float(np.max(np.abs(u - u_ref)))
        print(
            f"\n{controller} {kind}: {sum(h != H for h in steps)} of {n} steps off 5e-5 "
            f"({len(set(steps))} values): max|dy| {dy:.1e} um, max|du| {du:.1e} V"
        )
        assert dy <= TOL and du <= TOL
        assert warnings == []  # ulp-level differences are the design step: nothing to say


# One subprocess (fmpy.simulate_fmu of the four controllers) with fmpy's defaults
# (debug_logging=False: pythonfmu's binary then drops the FMU's log messages, so the
# controllers also write their step-size warning to stderr, merged into stdout here);
# the inputs are our master's constant-step samples.
_SIMULATE = textwrap.dedent("""
    import json, sys
    import numpy as np
    import fmpy
    spec = json.loads(sys.stdin.read())
    out = {}
    for ctrl, d in spec.items():
        t = np.array(d["t"])
        sig = np.zeros(len(t), dtype=[("time", float), ("y_ref", float), ("dy_ref", float), ("y_s", float)])
        sig["time"], sig["y_ref"], sig["dy_ref"], sig["y_s"] = t, d["y_ref"], d["dy_ref"], d["y_s"]
        kw = dict(output_interval=d["interval"]) if d["interval"] else {}
        print("=== " + ctrl + " " + str(d["interval"]), flush=True)
        r = fmpy.simulate_fmu(d["fmu"], stop_time=d["stop"], input=sig, output=["u"], **kw)
        out[ctrl] = {"time": r["time"].tolist(), "u": r["u"].tolist()}
        print("", flush=True)
    print("RESULT " + json.dumps(out), flush=True)
""")


def _simulate_fmu(spec):
    p = subprocess.run(
        [sys.executable, "-c", _SIMULATE],
        input=json.dumps(spec),
        stdout=subprocess.PIPE,
        text=True,
        timeout=600,
        stderr=subprocess.STDOUT,
    )
    lines = [ln for ln in p.stdout.splitlines() if ln.startswith("RESULT ")]
    # pythonfmu 0.7.0 may abort at interpreter exit after the work is done (docs/drop-in.md)
    assert lines, f"no result; exit {p.returncode}\noutput: {p.stdout[-3000:]}"
    return json.loads(lines[-1][len("RESULT ") :]), p.stdout


def _logs_of(stdout, controller):
    part = stdout.split("=== " + controller + " ", 1)[1]
    return part.split("\n=== ", 1)[0].split("RESULT ", 1)[0]


@pytest.mark.fmu
def test_simulate_fmu_at_20khz_equals_the_constant_step_master(fmu_dir):
    n = 2000
    spec, masters = {}, {}
    for c in CONTROLLERS:
        m = masters[c] = _master(fmu_dir, c, n)
        spec[c] = {
            "fmu": str(fmu_dir / f"{c}.fmu"),
            "t": m["time"].tolist(),
            "y_ref": m["ref.y_ref"].tolist(),
            "dy_ref": m["ref.dy_ref"].tolist(),
            "y_s": m["plant.y_s"].tolist(),
            "stop": n * H,
            "interval": H,
        }
    res, stdout = _simulate_fmu(spec)
    for c in CONTROLLERS:
        r, m = res[c], masters[c]
        assert len(r["u"]) == n + 1
        assert max(abs(a - b) for a, b in zip(r["time"], m["time"], strict=True)) < 1e-15
        du = float(np.max(np.abs(np.array(r["u"]) - m["ctrl.u"])))
        print(f"\nsimulate_fmu {c}, output_interval=5e-5: max|u - u_master| = {du:.1e} V")
        assert du <= TOL
        assert "differs from this controller's design step" not in _logs_of(stdout, c)


@pytest.mark.fmu
def test_simulate_fmu_default_interval_warns_once_naming_the_step(fmu_dir):
    """fmpy's default output_interval for 0.1 s is 1e-4 s: the FMU says so, once (the
    jittered variants of 1e-4 are one step size), and still runs."""
    n = 400
    spec = {}
    for c in ("GfntsmcController", "PidController"):
        m = _master(fmu_dir, c, n)
        spec[c] = {
            "fmu": str(fmu_dir / f"{c}.fmu"),
            "t": m["time"].tolist(),
            "y_ref": m["ref.y_ref"].tolist(),
            "dy_ref": m["ref.dy_ref"].tolist(),
            "y_s": m["plant.y_s"].tolist(),
            "stop": 0.1,
            "interval": None,
        }
    res, stdout = _simulate_fmu(spec)
    for c in spec:
        logs = _logs_of(stdout, c)
        assert logs.count("differs from this controller's design step") == 1, logs
        assert "step size h = 0.0001" in logs and "output_interval=5e-05" in logs
        assert len(res[c]["u"]) == 1001  # 0.1 s at 1e-4: it ran
        assert np.all(np.isfinite(res[c]["u"]))


@pytest.mark.fmu
def test_step_size_warnings_are_rate_limited(fmu_dir):
    from nanopos.cosim.fmi_host import FmuInstance

    with FmuInstance(fmu_dir / "LhosmcController.fmu", "ctrl") as f:
        t = 0.0
        for k in range(40):
            h = H * (1.0 + 0.1 * (k % 10 + 1))  # 10 distinct rates, 4 times each
            f.do_step(t, h)
            t += h
        for k in range(200):  # then 200 more distinct rates: nothing more to say
            h = H * (2.5 + 1e-3 * k)
            f.do_step(t, h)
            t += h
        warned = [m for s, m in f.logs if s == 1]
    assert len(warned) == 5  # 4 step sizes named, then one line that more are not reported
    assert all("differs from this controller's design step" in m for m in warned[:4])
    assert "not reported" in warned[4]
