"""The native sliding-mode controllers (fmus/native/GfntsmcController, LhosmcController,
common/smc.c, common/jets.c) against their Python oracle.

* ``common/jets.c`` against ``nanopos.control.jets``: bit for bit (the same operations in
  the same order), including the c_0 = 0 branches, the overflow and the singular case.
* Each native controller FMU against its pythonfmu twin, both through fmpy's FMU2Slave
  (``nanopos.cosim.fmi_host.FmuInstance``), each in a closed loop with its own copy of the Python
  plant core (``PiezoAxisPlant``; with sensor noise both copies draw the same seeded
  sequence): every output at every step, the plant output y over the run.

Tolerances.  The native FMU does in C what the Python does in floating point operation for
operation (law, observer and filter arithmetic, inverse Bouc-Wen), but its initialisation
maths uses other algorithms than numpy/scipy: matrix exponential (Pade 13 here, scipy's
expm), DARE (doubling here, scipy's Schur method), polynomial roots (Aberth here, LAPACK
eigenvalues) and numpy's BLAS dot products.  Those matrices agree to ~1e-14 relative, so the
controllers differ by rounding only; in a stable loop the difference does not grow (measured:
max |dy| <= 6e-12 um over 2000-4000 steps for every design order).  The bar is the issue's:
recorded signals equal to 1e-9 um (y), and every controller output to 1e-9 of its range over
the run (max(1, max |value|): u in V, s_j and ds_last in their own units).  A range, not the
value: ds_last = -(phi1 s + phi2 [s]^(3/5) + ...) passes a 1e-11 difference of s with gain
phi1 ~ 1e4 1/s (and an unbounded one near s = 0), so near its zero crossings its own relative
difference is large while its difference relative to its range stays ~1e-11 (measured worst
2.4e-11, the n = 3 design that saturates the amplifier).
"""

from __future__ import annotations

import ctypes
import math
import random
import re
import shutil
import subprocess
from pathlib import Path

import pytest
from native_helpers import common_test_lib, open_loop
from test_gfntsmc import H, triangle

from nanopos.control import jets
from nanopos.cosim.fmi_host import FmiError, FmuInstance
from nanopos.physics.plant import PiezoAxisPlant, PlantParams

pytestmark = pytest.mark.fmu

ROOT = Path(__file__).resolve().parents[2]
COMMON = ROOT / "fmus" / "native" / "common"
GF_OUT = ("u", *(f"s{j}" for j in range(1, 10)), "ds_last")
LH_OUT = ("u",)
Y_TOL = 1e-9  # um: the bar for recorded signals
REL_TOL = 1e-9  # controller outputs, relative to 1 + |value| (see the module docstring)


# ---- jets.c against jets.py -----------------------------------------------------------------
@pytest.fixture(scope="module")
def cjets(tmp_path_factory):
    so = common_test_lib(tmp_path_factory.mktemp("jets") / "libjets.so", ("jets.c", "detmath.c"))
    lib = ctypes.CDLL(str(so))
    D = ctypes.POINTER(ctypes.c_double)
    lib.jet_spow.argtypes = [D, ctypes.c_double, D, ctypes.c_int, ctypes.c_int]
    lib.jet_spow.restype = ctypes.c_int
    lib.jet_mul.argtypes = [D, D, D, ctypes.c_int]
    lib.jet_shift.argtypes = [D, D, ctypes.c_int]
    lib.jet_signed_pow.argtypes = [ctypes.c_double, ctypes.c_double]
    lib.jet_signed_pow.restype = ctypes.c_double
    return lib


def _arr(x, n=12):
    a = (ctypes.c_double * n)()
    for i, v in enumerate(x):
        a[i] = v
    return a


def _c_spow(lib, a, r, L, integer):
    out = _arr([])
    rc = lib.jet_spow(_arr(a), r, out, L, integer)
    return rc, list(out[:L])


def _py_spow(a, r, L, integer):
    try:
        return 0, jets.jspow(list(a), r, [0.0] * L, L, integer)
    except OverflowError:
        return 1, None
    except ArithmeticError:
        return 2, None


EXPONENTS = [(129, 13), (25, 13), (37, 13), (5, 3), (3, 1), (7, 1), (1, 1), (9, 7), (3, 5)]


def test_jet_signed_power_bit_for_bit_with_jets_py(cjets):
    rng = random.Random(7)
    cases = 0
    for _ in range(3000):
        L = rng.randint(1, 11)
        p, q = rng.choice(EXPONENTS)
        r, integer = jets.frac(p, q)
        a = [rng.uniform(-3, 3) * 10 ** rng.uniform(-3, 3) for _ in range(L + 1)]
        if rng.random() < 0.3:  # the c_0 = 0 branch, with m leading zeros
            m = rng.randint(1, L)
            a[:m] = [0.0] * m
        rc_c, out_c = _c_spow(cjets, a, r, L, integer)
        rc_p, out_p = _py_spow(a, r, L, integer)
        assert rc_c == rc_p, (a, r, L)
        if rc_p == 0:
            assert out_c == out_p, (a, r, L)  # exact: the same operations in the same order
            cases += 1
    assert cases > 2000


def test_jet_signed_power_branches(cjets):
    # identically zero up to the order needed
    assert _c_spow(cjets, [0.0] * 5, 25 / 13, 4, 0) == (0, [0.0] * 4)
    # c_0 = 0, m = 1, r = 25/13: coefficients below 1.92 are 0, order 2 is not finite
    assert _c_spow(cjets, [0.0, 1.0, 0.5], 25 / 13, 2, 0) == (0, [0.0, 0.0])
    assert _c_spow(cjets, [0.0, 1.0, 0.5], 25 / 13, 3, 0)[0] == 2
    with pytest.raises(ArithmeticError):
        jets.jspow([0.0, 1.0, 0.5], 25 / 13, [0.0] * 3, 3, 0)
    # odd integer exponent at c_0 = 0: an ordinary power, x^3 of (t + t^2/2)
    rc, out = _c_spow(cjets, [0.0, 1.0, 0.5, 0.0, 0.0], 3.0, 5, 3)
    assert rc == 0 and out == jets.jspow([0.0, 1.0, 0.5, 0.0, 0.0], 3.0, [0.0] * 5, 5, 3)
    assert out == [0.0, 0.0, 0.0, 1.0, 1.5]
    # an overflowing power: Python's OverflowError, JET_OVERFLOW here
    assert _c_spow(cjets, [1e200, 1.0], 129 / 13, 2, 0)[0] == 1
    assert _py_spow([1e200, 1.0], 129 / 13, 2, 0)[0] == 1


def test_jet_mul_shift_and_signed_pow_bit_for_bit(cjets):
    rng = random.Random(3)
    for _ in range(500):
        L = rng.randint(1, 10)
        a = [rng.gauss(0, 10) for _ in range(L + 1)]
        b = [rng.gauss(0, 10) for _ in range(L + 1)]
        out = _arr([])
        cjets.jet_mul(_arr(a), _arr(b), out, L)
        assert list(out[:L]) == jets.jmul(a, b, [0.0] * L, L)
        cjets.jet_shift(_arr(a), out, L)
        assert list(out[:L]) == jets.jshift(a, [0.0] * L, L)
    for x in (-2.5, -1e-300, 0.0, -0.0, 3.0, 1e10, math.nan):
        for r in (3 / 5, 9 / 7, 25 / 13):
            want = jets.signed_pow(x, r)
            got = cjets.jet_signed_pow(x, r)
            assert got == want or (math.isnan(got) and math.isnan(want)), (x, r)


# ---- the controller FMUs: native against pythonfmu -------------------------------------------
@pytest.fixture(scope="session")
def native_dir(fmu_dir):
    d = fmu_dir / "native"
    for m in ("GfntsmcController", "LhosmcController"):
        if not (d / f"{m}.fmu").exists():
            if shutil.which("gcc") is None and shutil.which("cc") is None:
                pytest.skip("no C compiler: build_fmus.py builds no native FMUs")
            pytest.fail(f"{d / m}.fmu was not built (build_fmus.py builds the native FMUs)")
    return d


def closed_loop(path, params, steps, f=50.0, outputs=GF_OUT, plant=None, h_of=None):
    """Controller FMU in a loop with a Python plant core: rows (y, *outputs) per step, and
    (step, message) of the first failing doStep (or None)."""
    plant = plant or PlantParams()
    pl = PiezoAxisPlant(plant)
    rows, err = [], None
    with FmuInstance(path, "loop", params) as fmu:
        t = 0.0
        for k in range(steps):
            h = h_of(k) if h_of else H
            yr, dyr = triangle(t, f)
            fmu.set("y_ref", yr)
            fmu.set("dy_ref", dyr)
            fmu.set("y_s", pl.y_s)
            try:
                fmu.do_step(t, h)
            except FmiError as exc:
                err = (k, str(exc))
                break
            out = [fmu.get(n) for n in outputs]
            assert all(math.isfinite(v) for v in out), (k, out)
            pl.step(out[0], 0.0, h)
            rows.append((pl.y, *out))
            t += h
    return rows, err


def compare(rows_py, rows_c, outputs):
    assert len(rows_c) == len(rows_py)
    dy = max((abs(a[0] - b[0]) for a, b in zip(rows_py, rows_c, strict=False)), default=0.0)
    assert dy <= Y_TOL, dy
    for j, name in enumerate(outputs, 1):
        scale = max([1.0] + [abs(a[j]) for a in rows_py])
        for k, (a, b) in enumerate(zip(rows_py, rows_c, strict=False)):
            assert abs(a[j] - b[j]) <= REL_TOL * scale, (name, k, a[j], b[j], scale)
    return dy


def guard_of(message):
    """The quantity a divergence guard names ("H*", "s_4", "V_c (scaled)", ...)."""
    m = re.search(r"divergence guard: (.+?) = ", message)
    return m.group(1) if m else message


NOISY = PlantParams(noise_std=2e-4, noise_seed=4)  # 1 nm sensor noise: inputs not smooth


@pytest.mark.parametrize(
    "model,params,f,steps,plant",
    [
        ("GfntsmcController", {}, 50.0, 4000, None),  # tuned preset (default)
        ("GfntsmcController", {}, 200.0, 2000, NOISY),
        ("GfntsmcController", {"feedforward": False}, 100.0, 2000, None),
        ("LhosmcController", {}, 50.0, 4000, None),
        ("LhosmcController", {}, 200.0, 2000, NOISY),
        ("LhosmcController", {"feedforward": False}, 100.0, 2000, None),
        # general design order: n = 3 (lag, exponents p7/q7, p8/q8 with a non-default p8),
        # n = 4 (Pade, p6..p8), n = 6 (two modes and the Pade factor: a 4th-order inverse filter)
        (
            "GfntsmcController",
            {"design_delay": 1, "p8": 19, "alpha": 0.5, "feedforward": False},
            100.0,
            2000,
            None,
        ),
        ("GfntsmcController", {"design_delay": 2}, 50.0, 2000, None),
        ("GfntsmcController", {"design_modes": 2, "design_delay": 2, "delay_steps": 0}, 50.0, 2000, NOISY),
        ("LhosmcController", {"design_delay": 1}, 50.0, 2000, None),
        ("LhosmcController", {"design_modes": 2, "design_delay": 1, "delay_steps": 0}, 50.0, 2000, None),
        ("LhosmcController", {"design_modes": 4, "design_delay": 2}, 50.0, 2000, None),  # n = 10
    ],
)
def test_closed_loop_matches_the_pythonfmu_twin(fmu_dir, native_dir, model, params, f, steps, plant):
    outputs = GF_OUT if model == "GfntsmcController" else LH_OUT
    rows_py, err_py = closed_loop(fmu_dir / f"{model}.fmu", params, steps, f, outputs, plant)
    rows_c, err_c = closed_loop(native_dir / f"{model}.fmu", params, steps, f, outputs, plant)
    assert err_py is None and err_c is None, (err_py, err_c)
    compare(rows_py, rows_c, outputs)
    if model == "GfntsmcController":  # the sliding variables of the order: s_1..s_{n-1} move
        assert any(r[2] != 0.0 for r in rows_c)


@pytest.mark.parametrize(
    "model,params",
    [
        ("GfntsmcController", {"preset": 1}),  # the paper's Sec. 4.1 set, n = 10
        ("GfntsmcController", {"design_modes": 3}),  # n = 6 without delay model: s_4 guard
        ("GfntsmcController", {"design_modes": 2, "design_delay": 1}),
        ("LhosmcController", {"design_modes": 2}),
    ],
)
def test_diverging_designs_diverge_the_same_way(fmu_dir, native_dir, model, params):
    """Same guard, same step; the native FMU answers fmi2Error with the guard's message and
    never returns a non-finite output with fmi2OK (closed_loop checks every output)."""
    outputs = GF_OUT if model == "GfntsmcController" else LH_OUT
    rows_py, err_py = closed_loop(fmu_dir / f"{model}.fmu", params, 400, 50.0, outputs)
    rows_c, err_c = closed_loop(native_dir / f"{model}.fmu", params, 400, 50.0, outputs)
    assert err_py is not None and err_c is not None
    assert err_c[0] == err_py[0], (err_py, err_c)
    assert "divergence guard" in err_c[1] and guard_of(err_c[1]) == guard_of(err_py[1]), (err_py, err_c)
    compare(rows_py, rows_c, outputs)


def test_paper_preset_replaces_the_design_parameters(native_dir):
    """preset = 1 is n = 10 whatever the design parameters say: s1..s9 all move."""
    params = {"preset": 1, "design_modes": 1, "design_delay": 0, "alpha": 3.0, "beta": 1e-3}
    rows, err = closed_loop(native_dir / "GfntsmcController.fmu", params, 8)
    assert err is None and len(rows) == 8
    assert all(rows[-1][1 + j] != 0.0 for j in range(1, 10))


def test_recorded_inputs_step_for_step(fmu_dir, native_dir):
    """Open loop on one recorded input sequence (from a noisy closed loop): the controllers
    see exactly the same inputs, so u differs only by the initialisation maths (rounding)."""
    model = "GfntsmcController"
    pl = PiezoAxisPlant(NOISY)
    inputs = []
    with FmuInstance(fmu_dir / f"{model}.fmu", "rec", {}) as fmu:
        for k in range(2000):
            yr, dyr = triangle(k * H, 100.0)
            inputs.append((yr, dyr, pl.y_s))
            for n, v in zip(("y_ref", "dy_ref", "y_s"), inputs[-1], strict=False):
                fmu.set(n, v)
            fmu.do_step(k * H, H)
            pl.step(fmu.get("u"), 0.0, H)
    outs = []
    for path in (fmu_dir / f"{model}.fmu", native_dir / f"{model}.fmu"):
        rows = []
        with FmuInstance(path, "replay", {}) as fmu:
            for k, inp in enumerate(inputs):
                for n, v in zip(("y_ref", "dy_ref", "y_s"), inp, strict=False):
                    fmu.set(n, v)
                fmu.do_step(k * H, H)
                rows.append([fmu.get(n) for n in GF_OUT])
        outs.append(rows)
    du = max(abs(a[0] - b[0]) for a, b in zip(*outs, strict=False))
    # u of the same inputs: rounding of the observer gains only (measured ~1e-13 V)
    assert du <= 1e-11, du


def test_step_size_jitter_uses_the_cached_design(native_dir):
    """ulp-level jitter of h (fmpy, fmusim) gives the same results as a constant h to
    1e-12 um (the observer is not rebuilt within STEP_RTOL), and a real change of h is
    honoured (rebuilt: a different trajectory)."""
    path = native_dir / "GfntsmcController.fmu"
    jitter = [H * (1.0 + d * 2.2e-16) for d in (0, 1, -1, 2, -2, 3)]
    const, e1 = closed_loop(path, {}, 1500, h_of=lambda k: H)
    jit, e2 = closed_loop(path, {}, 1500, h_of=lambda k: jitter[k % len(jitter)])
    other, e3 = closed_loop(path, {}, 1500, h_of=lambda k: H if k < 500 else 2 * H)
    assert e1 is e2 is e3 is None
    assert max(abs(a[0] - b[0]) for a, b in zip(const, jit, strict=False)) <= 1e-12
    assert max(abs(a[0] - b[0]) for a, b in zip(const, other, strict=False)) > 1e-6


def test_jittered_h_matches_the_pythonfmu_twin(fmu_dir, native_dir):
    """Both twins keep their design within STEP_RTOL (nanopos.control.stepsize): the
    results agree to the bar."""
    jitter = [H * (1.0 + d * 2.2e-16) for d in (0, 1, -1, 2, -2, 3)]
    for model, outputs in (("GfntsmcController", GF_OUT), ("LhosmcController", LH_OUT)):
        rows = [
            closed_loop(d / f"{model}.fmu", {}, 1000, 100.0, outputs, h_of=lambda k: jitter[k % len(jitter)])
            for d in (fmu_dir, native_dir)
        ]
        assert rows[0][1] is None and rows[1][1] is None
        compare(rows[0][0], rows[1][0], outputs)


@pytest.mark.parametrize(
    "model,params,words",
    [
        ("GfntsmcController", {"lam1": 5, "lam2": 3}, "lam1/lam2 = 5/3"),
        ("GfntsmcController", {"lam3": 7, "lam4": 9}, "lam3/lam4 = 7/9"),
        ("GfntsmcController", {"p8": 27}, "p8/q8 = 27/13"),  # 2.08 not in (1, 2)
        ("GfntsmcController", {"design_delay": 1, "p7": 25}, "p7/q7 = 25/13"),  # n = 3: s_0 needs (2, 3)
        ("GfntsmcController", {"a2": -0.05, "a3": 0.05}, "a2"),  # a2 + a3 > 0
        ("LhosmcController", {"a2": -0.05, "a3": 0.05}, "a2"),
    ],
)
def test_parameter_relations_are_checked_at_initialisation(native_dir, model, params, words):
    with pytest.raises(FmiError) as exc:
        FmuInstance(native_dir / f"{model}.fmu", "bad", params)
    assert words in str(exc.value)


@pytest.mark.parametrize(
    "model,name,value",
    [
        ("GfntsmcController", "preset", 3),
        ("GfntsmcController", "alpha", 0.0),
        ("GfntsmcController", "q3", 4),
        ("GfntsmcController", "kf_r", -1.0),
        ("GfntsmcController", "design_modes", 5),
        ("LhosmcController", "bl", 0.0),
        ("LhosmcController", "k_sw", -1.0),
        ("LhosmcController", "delay_steps", 2),
    ],
)
def test_bad_parameter_values_are_errors_naming_them(native_dir, model, name, value):
    with pytest.raises(FmiError) as exc:
        FmuInstance(native_dir / f"{model}.fmu", "bad", {name: value})
    assert name in str(exc.value) and str(value).rstrip("0").rstrip(".") in str(exc.value)


# ---- the C sources the FMU ships, under the sanitizers and valgrind ------------------------
def _stress_binary(native_dir, model, tmp_path, flags):
    import zipfile

    cc = shutil.which("gcc")
    if cc is None:
        pytest.skip("no gcc")
    src = tmp_path / "sources"
    with zipfile.ZipFile(native_dir / f"{model}.fmu") as z:
        for n in z.namelist():
            if n.startswith("sources/") and not n.endswith("/"):
                (src / Path(n).name).parent.mkdir(parents=True, exist_ok=True)
                (src / Path(n).name).write_bytes(z.read(n))
    exe = tmp_path / "stress"
    subprocess.run(
        [
            cc,
            "-std=c99",
            "-Wall",
            "-Wextra",
            "-Werror",
            *flags,
            f"-I{src}",
            *map(str, sorted(src.glob("*.c"))),
            str(ROOT / "tests" / "native" / "native_smc_stress.c"),
            "-lm",
            "-o",
            str(exe),
        ],
        check=True,
    )
    return exe


@pytest.mark.parametrize("model", ["GfntsmcController", "LhosmcController"])
def test_shipped_sources_under_address_and_undefined_sanitizers(native_dir, model, tmp_path):
    """Every design order, the paper preset, jittered and changed h, bad step sizes and the
    divergence guards: no sanitizer report, no OK with a non-finite output, a failing step
    leaves the model struct unchanged (native_smc_stress.c)."""
    exe = _stress_binary(
        native_dir,
        model,
        tmp_path,
        ["-O1", "-g", "-fsanitize=address,undefined", "-fno-sanitize-recover=all"],
    )
    run = subprocess.run([str(exe)], capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stdout + run.stderr
    assert "ran to the end" in run.stdout and "divergence guard" in run.stdout  # both paths taken


@pytest.mark.parametrize("model", ["GfntsmcController", "LhosmcController"])
def test_shipped_sources_under_valgrind(native_dir, model, tmp_path):
    vg = shutil.which("valgrind")
    if vg is None:
        pytest.skip("valgrind not installed")
    exe = _stress_binary(native_dir, model, tmp_path, ["-O2", "-g"])
    run = subprocess.run(
        [vg, "-q", "--error-exitcode=9", "--leak-check=full", str(exe)],
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stdout + run.stderr


# ---- every parameter honoured, FMU state --------------------------------------------------
OFF_DEFAULT = {
    "GfntsmcController": {
        "alpha": 0.3,
        "beta": 1.0 / (2.0 * math.pi * 1800.0),
        "p8": 23,
        "q8": 13,
        "phi1": 2.0 * math.pi * 1300.0,
        "phi2": 60.0,
        "phi3": 300.0,
        "lam1": 1,
        "lam2": 3,
        "lam3": 5,
        "lam4": 3,
    },
    "LhosmcController": {"beta": 1.0 / (2.0 * math.pi * 1800.0), "phi1": 7000.0, "k_sw": 1500.0, "bl": 0.5},
}
OFF_COMMON = {
    "e_scale": 0.5,
    "kf_qv": 0.02,
    "kf_qw": 0.004,
    "kf_r": 0.05,
    "sensor_gain": 4.8,
    "d": 3.0,
    "a1": 1.2,
    "a2": 0.5,
    "a3": 0.07,
    "u_max": 8.0,
}


@pytest.mark.parametrize("model", ["GfntsmcController", "LhosmcController"])
def test_every_parameter_off_its_default_matches_the_twin(fmu_dir, native_dir, model):
    """Law, observer, sensor, Bouc-Wen model and clamp parameters all changed at once (a
    parameter the native FMU ignored would change the trajectory far beyond the bar); the
    plant saturates at the 200 Hz corners (u_max = 8 V in the controller's model copy)."""
    params = {**OFF_DEFAULT[model], **OFF_COMMON}
    outputs = GF_OUT if model == "GfntsmcController" else LH_OUT
    rows_py, err_py = closed_loop(fmu_dir / f"{model}.fmu", params, 2000, 200.0, outputs, NOISY)
    rows_c, err_c = closed_loop(native_dir / f"{model}.fmu", params, 2000, 200.0, outputs, NOISY)
    assert err_py is None and err_c is None, (err_py, err_c)
    compare(rows_py, rows_c, outputs)
    base, _ = closed_loop(native_dir / f"{model}.fmu", {}, 2000, 200.0, outputs, NOISY)
    assert max(abs(a[1] - b[1]) for a, b in zip(base, rows_c, strict=False)) > 1e-3  # the parameters act


@pytest.mark.parametrize("model", ["GfntsmcController", "LhosmcController"])
def test_fmu_state_round_trip_is_bit_exact(native_dir, model):
    """get/serialize the FMU state mid-run, run on, restore (deserialised): the same outputs
    bit for bit (the observer, the inverse filter -- n = 6, a 4th-order 1/B~ --, the
    Bouc-Wen copy and the step-size cache are all in the state)."""
    outputs = GF_OUT if model == "GfntsmcController" else LH_OUT
    with FmuInstance(
        native_dir / f"{model}.fmu", "state", {"design_modes": 2, "design_delay": 2, "delay_steps": 0}
    ) as f:

        def run(k0, steps):  # a tracking sensor with an error
            return open_loop(
                f, k0, steps, 100.0, lambda k, yr: (yr + 0.05 * math.sin(0.01 * k)) / 5.0, outputs
            )

        run(0, 500)
        fmu = f.fmu
        st = fmu.getFMUstate()
        blob = fmu.serializeFMUstate(st)
        fmu.freeFMUstate(st)
        first = run(500, 300)
        st2 = fmu.deSerializeFMUstate(blob)
        fmu.setFMUstate(st2)
        fmu.freeFMUstate(st2)
        again = run(500, 300)
    assert first == again


# ---- the laws at chosen phase states, against _law_ref ---------------------------------------
_LAW_LIBS: dict = {}


def _law_lib(native_dir, model, tmp_path):
    """The shipped sources with the law shim, compiled once per model and test session."""
    if model not in _LAW_LIBS:
        _LAW_LIBS[model] = _build_law_lib(native_dir, model, tmp_path)
    return _LAW_LIBS[model]


def _build_law_lib(native_dir, model, tmp_path):
    import zipfile

    cc = shutil.which("gcc")
    if cc is None:
        pytest.skip("no gcc")
    src = tmp_path / "sources"
    src.mkdir()
    with zipfile.ZipFile(native_dir / f"{model}.fmu") as z:
        for n in z.namelist():
            if n.startswith("sources/") and not n.endswith("/"):
                (src / Path(n).name).write_bytes(z.read(n))
    law = "gf_law" if model == "GfntsmcController" else "lh_law"
    so = tmp_path / "liblaw.so"
    c_files = [str(p) for p in sorted(src.glob("*.c")) if p.name != "model.c"]
    subprocess.run(
        [
            cc,
            "-std=c99",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-O2",
            "-DNANOPOS_SYSTEM_LIBM",  # pow, exp: the C library's, as law_ref's (detmath.h)
            "-fPIC",
            "-shared",
            f"-DLAW={law}",
            f"-DMODEL_STRUCT={model}",
            f"-I{src}",
            *c_files,
            str(ROOT / "tests" / "native" / "native_smc_law.c"),
            "-lm",
            "-o",
            str(so),
        ],
        check=True,
    )
    lib = ctypes.CDLL(str(so))
    D = ctypes.POINTER(ctypes.c_double)
    lib.shim_new.restype = ctypes.c_void_p
    lib.shim_set.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_double]
    lib.shim_init.argtypes = [ctypes.c_void_p]
    lib.shim_n.argtypes = [ctypes.c_void_p]
    lib.shim_law.argtypes = [ctypes.c_void_p, D, ctypes.c_double, ctypes.c_double, D, D, D, ctypes.c_char_p]
    lib.shim_a.argtypes = [ctypes.c_void_p, D]
    return lib


def _c_design_a(lib, m, n):
    out = _arr([])
    lib.shim_a(m, out)
    return list(out[:n])


LAW_DESIGNS = {
    "GfntsmcController": [
        {},
        {"design_delay": 1},
        {"design_delay": 2},
        {"design_modes": 2, "design_delay": 1},
        {"design_modes": 2, "design_delay": 2},
        {"design_modes": 4, "design_delay": 2},
        {"preset": 1},
        {"p8": 23, "q8": 13, "alpha": 1.5},
        {"design_delay": 1, "p7": 33, "q7": 13},
        {"e_scale": 0.3, "lam1": 1, "lam2": 3, "lam3": 5, "lam4": 3},
    ],
    "LhosmcController": [
        {},
        {"design_delay": 2},
        {"design_modes": 4, "design_delay": 2},
        {"e_scale": 0.3, "bl": 0.2, "k_sw": 3000.0},
        {"k_sw": 0.0},
    ],
}


@pytest.mark.parametrize("model", sorted(LAW_DESIGNS))
def test_law_bit_for_bit_with_law_ref(native_dir, model, tmp_path):
    """The C law against the Python reference arithmetic at random phase states, n = 2..10:
    V~, every s_j and ds_last equal bit for bit (the same operations in the same order, libm's
    pow as Python's float power), the guards at the same states.  Special states: e = 0
    (c_0 = 0: the non-singular branch of the signed power), e = e' = 0, huge errors."""
    from nanopos.control.gfntsmc import Gfntsmc
    from nanopos.control.lhosmc import Lhosmc

    lib = _law_lib(native_dir, model, tmp_path)
    cls = Gfntsmc if model == "GfntsmcController" else Lhosmc
    rng = random.Random(11)
    n_ok = n_guard = 0
    for params in LAW_DESIGNS[model]:
        core = cls.from_params(**params)
        m = lib.shim_new()
        # every parameter as the core has it (independent of how the defaults reach the C:
        # the pythonfmu modelDescription writes phi3 with 15 digits, an ulp off the core's)
        for k, v in {**cls.PARAM_DEFAULTS, **params}.items():
            assert lib.shim_set(m, k.encode(), float(v)) == 0
        assert lib.shim_init(m) == 0
        n = lib.shim_n(m)
        assert n == core.n
        # the design model's a~_k agree to an ulp (numpy's convolve sums some products with
        # FMA, test_design_model_coefficients); the law is compared on the same a~_k
        core._a = _c_design_a(lib, m, n)
        for trial in range(400):
            scale = 10 ** rng.uniform(-4, 2.5)
            z = [rng.gauss(0, 1) * scale for _ in range(n)]
            yd, dyd = rng.uniform(-10, 10), rng.uniform(-4e4, 4e4)
            if trial % 5 == 1:
                z[0] = yd  # e = 0
            if trial % 10 == 1:
                z[1] = core.T * dyd  # e = e' = 0
            if trial % 40 == 3:
                z[0] = yd + 1e101  # beyond the guard's bound
            core.s = [0.0] * 9
            core.ds_last = 0.0
            try:
                V_py = core._law_ref(list(z), yd, dyd)
                err_py = None
            except ArithmeticError as exc:
                err_py = str(exc)
            zc = _arr(z)
            V, dsl = ctypes.c_double(0.0), ctypes.c_double(0.0)
            s = (ctypes.c_double * 9)()
            msg = ctypes.create_string_buffer(256)
            rc = lib.shim_law(m, zc, yd, dyd, ctypes.byref(V), s, ctypes.byref(dsl), msg)
            if err_py is not None:
                assert rc != 0, (params, z, err_py)
                if "guard" in err_py:
                    assert guard_of(msg.value.decode()) == guard_of(err_py)
                n_guard += 1
                continue
            assert rc == 0, (params, z, msg.value)
            assert V.value == V_py, (params, z)
            assert list(s) == core.s and dsl.value == core.ds_last, (params, z)
            n_ok += 1
    assert n_ok > 1000 and n_guard > 0  # both paths covered


@pytest.mark.parametrize("model", sorted(LAW_DESIGNS))
def test_design_model_coefficients(native_dir, model, tmp_path):
    """a~_k of every design (modes 1..4, delay 0..2) against observer.DesignModel: equal
    but for an ulp in a few of them.  numpy's polymul (np.convolve) sums the partially
    overlapping products with a fused multiply-add and the fully overlapping ones plainly
    (its BLAS dot); the C sums plainly, as numerics.h's poly_mul documents."""
    from nanopos.control.gfntsmc import Gfntsmc
    from nanopos.control.lhosmc import Lhosmc

    lib = _law_lib(native_dir, model, tmp_path)
    cls = Gfntsmc if model == "GfntsmcController" else Lhosmc
    worst = 0.0
    for dm in (1, 2, 3, 4):
        for dd in (0, 1, 2):
            params = {"design_modes": dm, "design_delay": dd}
            core = cls.from_params(**params)
            m = lib.shim_new()
            for k, v in params.items():
                lib.shim_set(m, k.encode(), float(v))
            assert lib.shim_init(m) == 0
            a_c = _c_design_a(lib, m, core.n)
            for x, y in zip(a_c, core._a, strict=False):
                worst = max(worst, abs(x - y) / abs(y))
    assert worst <= 4.5e-16, worst  # 2 ulp (measured: 1.8e-16, one ulp)


@pytest.mark.parametrize("model", sorted(LAW_DESIGNS))
def test_observer_and_inverse_filter_match_the_python_design(native_dir, model, tmp_path):
    """F, G, C, the Kalman gain M (DARE), the inverse filter Phi, Gam, Cbar, Dbar and B~ of
    every design (modes 1..4 x delay 0..2 x delay_steps 0/1) at three step sizes, against
    PhaseObserver / InverseFilter / DesignModel, relative to each matrix's largest entry.
    The algorithms differ (expm of the balanced matrix here, scipy's Al-Mohy-Higham; DARE by
    doubling vs scipy's Schur method; Aberth roots vs LAPACK eigenvalues)."""
    import numpy as np

    from nanopos.control.gfntsmc import Gfntsmc
    from nanopos.control.lhosmc import Lhosmc

    lib = _law_lib(native_dir, model, tmp_path)
    lib.shim_observer.argtypes = [
        ctypes.c_void_p,
        ctypes.c_double,
        ctypes.POINTER(ctypes.c_int),
        ctypes.POINTER(ctypes.c_int),
        ctypes.POINTER(ctypes.c_double),
    ]
    cls = Gfntsmc if model == "GfntsmcController" else Lhosmc
    worst = {}
    for dm in (1, 2, 3, 4):
        for dd in (0, 1, 2):
            for ds in (0, 1):
                params = {"design_modes": dm, "design_delay": dd, "delay_steps": ds}
                core = cls.from_params(**params)
                m = lib.shim_new()
                for k, v in {**cls.PARAM_DEFAULTS, **params}.items():
                    assert lib.shim_set(m, k.encode(), float(v)) == 0
                assert lib.shim_init(m) == 0
                for h in (5e-5, 2.5e-5, 1e-4):
                    core._build(h)
                    N, mf = ctypes.c_int(0), ctypes.c_int(0)
                    out = (ctypes.c_double * 400)()
                    assert lib.shim_observer(m, h, ctypes.byref(N), ctypes.byref(mf), out) > 0
                    N, mf = N.value, mf.value
                    o, f = core.obs, core.filt
                    assert N == o.N and mf == f.m
                    vals = list(out)
                    parts = [
                        ("F", o.F.ravel(), N * N),
                        ("G", o.G, N),
                        ("C", o.C, N),
                        ("M", o.M, N),
                        ("Phi", f.Phi.ravel(), mf * mf),
                        ("Gam", f.Gam, mf),
                        ("Cbar", f.Cbar, mf),
                        ("Dbar", np.array([f.Dbar]), 1),
                        ("btil", core.model.btil, mf + 1),
                    ]
                    k = 0
                    for name, ref, size in parts:
                        got = np.array(vals[k : k + size])
                        k += size
                        ref = np.asarray(ref, float)
                        if size:
                            err = float(np.max(np.abs(got - ref)) / max(np.max(np.abs(ref)), 1e-300))
                            worst[name] = max(worst.get(name, 0.0), err)
    # The Kalman gain: scipy's solve_discrete_are is itself off the exact solution by up to
    # 1.4e-11 relative on these designs (checked against a long-double Riccati iteration run
    # to convergence), the doubling DARE here by 1.4e-13; measured difference 6.7e-11.
    assert worst.pop("M") <= 1e-10, worst
    # The step-averaged output of the 6th-order inverse filter (Dbar, Cbar) at h = 25 us:
    # B~ comes from the roots of B (2.5e-15 apart, Aberth vs LAPACK) and scipy's expm is off
    # by 4.7e-14 on an identical B~ (C: 7.7e-15, against a 50-digit Taylor series); measured
    # difference 1.2e-13.
    assert max(worst.pop("Dbar"), worst.pop("Cbar")) <= 1e-12, worst
    # everything else: measured 6.1e-15
    assert all(v <= 1e-13 for v in worst.values()), worst
