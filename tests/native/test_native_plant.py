"""The native PiezoAxis FMU and the shared C maths it is built from, against the Python oracle.

Two parts:

* the common C routines (``fmus/native/common/numerics.c``, ``boucwen.c``,
  ``feedforward.c``) compiled into a test library and called through ctypes:
  bit-identical where the Python does the same operations (Bouc-Wen move,
  inverse feedforward, complex scalar arithmetic, float repr), within a stated
  error where the algorithm differs (roots, expm, DARE);
* the native ``PiezoAxis.fmu`` (built from the current sources into a temporary
  folder) against the pythonfmu ``PiezoAxis.fmu`` and the core
  :class:`nanopos.physics.plant.PiezoAxisPlant` over long random input sequences.

Sensor noise: the native FMU reproduces numpy's ``default_rng(seed)``
(``fmus/native/common/noise.c``: SeedSequence and PCG64 bit for bit, the
ziggurat's tables computed rather than copied, so each normal draw agrees to
~2e-14 relative); the comparisons run with noise off and with the noise of
``tracking_mismatch.toml``.
"""

from __future__ import annotations

import cmath
import ctypes as C
import math
import shutil
import subprocess
import sys
from fractions import Fraction
from pathlib import Path

import numpy as np
import pytest
import scipy.linalg
from fmpy.fmi1 import FMICallException
from native_helpers import common_test_lib

from nanopos.control.feedforward import InverseBoucWen
from nanopos.control.observer import DesignModel, PhaseObserver
from nanopos.cosim.fmi_host import FmiError, FmuInstance
from nanopos.physics.hysteresis import BoucWenParams, bw_move
from nanopos.physics.linear import LinearAxis
from nanopos.physics.plant import PiezoAxisPlant

ROOT = Path(__file__).resolve().parents[2]
NATIVE = ROOT / "fmus" / "native"
COMMON = NATIVE / "common"
ULP = 2.0**-52
H = 5e-5

needs_cc = pytest.mark.skipif(shutil.which("gcc") is None, reason="no C compiler (gcc) on this machine")


# ---- the common C routines through ctypes ------------------------------------------------
class Cplx(C.Structure):
    _fields_ = [("re", C.c_double), ("im", C.c_double)]


class BwParamsC(C.Structure):
    _fields_ = [(n, C.c_double) for n in ("d", "a1", "a2", "a3")]


class BwTerm(C.Structure):
    _fields_ = [("k", C.c_double), ("h_inf", C.c_double), ("nk", C.c_double)]


class BwDir(C.Structure):
    _fields_ = [("sa1", C.c_double), ("t", BwTerm * 3)]


class BwModel(C.Structure):
    _fields_ = [("p", BwParamsC), ("dir", BwDir * 2)]


class BwState(C.Structure):
    _fields_ = [("u", C.c_double), ("h", C.c_double)]


class InverseBw(C.Structure):
    _fields_ = [("m", BwModel), ("u_max", C.c_double), ("s", BwState)]


DP = C.POINTER(C.c_double)


@pytest.fixture(scope="module")
def lib(tmp_path_factory):
    """numerics.c, boucwen.c and feedforward.c as one shared library (the FMU's flags), with the
    C library's exp, log, hypot, sin, cos (-DNANOPOS_SYSTEM_LIBM, detmath.h), which the Python
    cores call too: the bit-for-bit comparisons below are of the same operations."""
    out = common_test_lib(
        tmp_path_factory.mktemp("native_common") / "libcommon.so",
        ("numerics.c", "boucwen.c", "feedforward.c", "detmath.c"),
        "-DNANOPOS_SYSTEM_LIBM",  # exp, log, hypot: the C library's, as the Python cores'
    )
    L = C.CDLL(str(out))
    for name in ("cplx_mul", "cplx_div", "cplx_div_np", "cplx_exp"):
        f = getattr(L, name)
        f.restype = Cplx
        f.argtypes = [Cplx] * (1 if name == "cplx_exp" else 2)
    L.cplx_scale.restype = Cplx
    L.cplx_scale.argtypes = [Cplx, C.c_double]
    L.num_repr.argtypes = [C.c_double, C.c_char_p, C.c_int]
    L.poly_roots.argtypes = [DP, C.c_int, C.POINTER(Cplx)]
    L.poly_eval.restype = Cplx
    L.poly_eval.argtypes = [DP, C.c_int, Cplx]
    L.bw_model_init.argtypes = [C.POINTER(BwModel), C.POINTER(BwParamsC), C.c_char_p, C.c_size_t]
    L.bw_move.restype = C.c_double
    L.bw_move.argtypes = [C.c_double, C.c_double, C.POINTER(BwModel)]
    L.ibw_init.argtypes = [C.POINTER(InverseBw), C.POINTER(BwParamsC), C.c_double, C.c_char_p, C.c_size_t]
    L.ibw_command_apply.argtypes = [C.POINTER(InverseBw), C.c_double] + [DP] * 5
    L.ibw_command.argtypes = [C.POINTER(InverseBw), C.c_double] + [DP] * 3
    L.ibw_applied.restype = C.c_double
    L.ibw_applied.argtypes = [C.POINTER(InverseBw), C.c_double]
    for name in ("mat_expm", "mat_inv"):
        getattr(L, name).argtypes = [C.c_int, DP, DP]
    L.mat_solve.argtypes = [C.c_int, DP, DP, C.c_int]
    L.zoh_discretise.argtypes = [C.c_int, C.c_int, DP, DP, C.c_double, DP, DP]
    L.dare_solve.argtypes = [C.c_int, C.c_int, DP, DP, DP, DP, DP]
    L.cmat_solve.argtypes = [C.c_int, C.POINTER(Cplx), C.POINTER(Cplx), C.c_int]
    return L


def _ptr(a: np.ndarray):
    assert a.dtype == np.float64 and a.flags.c_contiguous
    return a.ctypes.data_as(DP)


def _cx(z: complex) -> Cplx:
    return Cplx(z.real, z.imag)


def _py(c: Cplx) -> complex:
    return complex(c.re, c.im)


def _bits(z: complex) -> tuple[float, float]:
    return (z.real, z.imag)


def test_complex_scalars_are_cpython_and_numpy_bit_for_bit(lib):
    rng = np.random.default_rng(3)
    for _ in range(5000):
        a = complex(*rng.normal(0, 10, 2) * 10.0 ** rng.integers(-5, 6, 2))
        b = complex(*rng.normal(0, 10, 2) * 10.0 ** rng.integers(-5, 6, 2))
        x = float(rng.normal() * 10.0 ** rng.integers(-6, 6))
        assert _bits(_py(lib.cplx_mul(_cx(a), _cx(b)))) == _bits(a * b)
        assert _bits(_py(lib.cplx_div(_cx(a), _cx(b)))) == _bits(a / b)
        assert _bits(_py(lib.cplx_div_np(_cx(a), _cx(b)))) == _bits(
            complex(np.complex128(a) / np.complex128(b))
        )
        assert _bits(_py(lib.cplx_scale(_cx(a), x))) == _bits(a * x)
        e = complex(a.real * 1e-6, a.imag)  # keep exp(re) finite
        assert _bits(_py(lib.cplx_exp(_cx(e)))) == _bits(cmath.exp(e))


def test_num_repr_is_python_repr(lib):
    rng = np.random.default_rng(4)
    vals = [
        0.0,
        -0.0,
        1.0,
        5.0,
        3.2,
        1e-05,
        1e-4,
        0.0001234,
        1e16,
        1.5e16,
        123456789012345.6,
        1e300,
        -2.5e-300,
        5e-324,
        float("inf"),
        float("-inf"),
        float("nan"),
        0.1 + 0.2,
    ]
    vals += list(rng.normal(0, 1, 300) * 10.0 ** rng.integers(-30, 30, 300))
    buf = C.create_string_buffer(64)
    for v in vals:
        lib.num_repr(float(v), buf, 64)
        assert buf.value.decode() == repr(float(v))


# -- polynomial roots
def _exact_newton_correction(p: list[float], r: complex) -> float:
    """|p(r)/p'(r)| / |r| with p(r), p'(r) evaluated exactly (rational arithmetic):
    to first order the relative distance of r from the exact root of the double
    coefficients."""
    xr, xi = Fraction(r.real), Fraction(r.imag)
    yr = yi = dr = di = Fraction(0)
    for c in p:
        dr, di = dr * xr - di * xi + yr, dr * xi + di * xr + yi
        yr, yi = yr * xr - yi * xi + Fraction(c), yr * xi + yi * xr
    den = dr * dr + di * di
    qr, qi = (yr * dr + yi * di) / den, (yi * dr - yr * di) / den
    return math.hypot(float(qr), float(qi)) / abs(r)


PLANT_CASES = [(eps, tau) for eps in (0.0, 0.05, 0.1, 0.2, -0.1) for tau in (0.0, 5e-5)]


@pytest.mark.parametrize("eps,tau", PLANT_CASES)
def test_roots_of_the_plant_polynomial(lib, eps, tau):
    """poly_roots on the scaled-time denominator: every root within 2 ulps of the
    exact root of the double coefficients (the long-double polish), and np.roots
    (backward stable companion-matrix eigenvalues) within 1e-14 relative of them
    (its forward error on these well-separated roots; measured <= 3.2e-15)."""
    den = np.ascontiguousarray(LinearAxis(tau=tau, eps=eps).den_scaled, float)
    n = len(den) - 1
    out = (Cplx * n)()
    assert lib.poly_roots(_ptr(den), len(den), out) == 0
    roots = [_py(c) for c in out]
    for r in roots:
        assert _exact_newton_correction(list(den), r) <= 2 * ULP
    ref = np.roots(den)
    for r in roots:
        assert np.min(np.abs(ref - r)) <= 1e-14 * abs(r)
    for z in ref:  # and every reference root is found
        assert min(abs(z - r) for r in roots) <= 1e-14 * abs(z)


def test_roots_of_random_polynomials(lib):
    rng = np.random.default_rng(5)
    for trial in range(200):
        n = int(rng.integers(1, 13))
        zs = list(rng.normal(0, 3, n // 2) + 1j * rng.uniform(0.5, 4, n // 2))
        zs = zs + [z.conjugate() for z in zs] + list(rng.uniform(-5, 5, n % 2))
        p = np.ascontiguousarray(np.real(np.poly(zs)) * rng.uniform(0.5, 2.0), float)
        out = (Cplx * (len(p) - 1))()
        assert lib.poly_roots(_ptr(p), len(p), out) == 0, trial
        roots = [_py(c) for c in out]
        ref = np.roots(p)
        for z in ref:  # random roots are less well conditioned: 1e-9 relative
            assert min(abs(z - r) for r in roots) <= 1e-9 * max(1.0, abs(z)), (trial, p)


def test_poly_roots_refuses_bad_input(lib):
    out = (Cplx * 4)()
    assert lib.poly_roots(_ptr(np.array([1.0, float("nan"), 2.0])), 3, out) != 0
    assert lib.poly_roots(_ptr(np.array([0.0, 1.0, 2.0])), 3, out) != 0
    assert lib.poly_roots(_ptr(np.array([1.0])), 1, out) != 0


# -- dense linear algebra
def test_solve_and_inverse(lib):
    rng = np.random.default_rng(6)
    for n in (1, 2, 5, 11, 24):
        A = rng.normal(size=(n, n)) + n * np.eye(n)
        B = rng.normal(size=(n, 3))
        X = np.ascontiguousarray(B.copy())
        assert lib.mat_solve(n, _ptr(np.ascontiguousarray(A)), _ptr(X), 3) == 0
        # LU with partial pivoting: residual at roundoff times the size of the problem
        assert np.abs(A @ X - B).max() <= 50 * n * ULP * np.abs(A).max() * np.abs(X).max()
        Ai = np.zeros((n, n))
        assert lib.mat_inv(n, _ptr(np.ascontiguousarray(A)), _ptr(Ai)) == 0
        assert np.abs(Ai @ A - np.eye(n)).max() <= 1e-12
        Ac = A + 1j * rng.normal(size=(n, n))
        Bc = rng.normal(size=(n, 2)) + 1j * rng.normal(size=(n, 2))
        ca = (Cplx * (n * n))(*[_cx(z) for z in Ac.ravel()])
        cb = (Cplx * (n * 2))(*[_cx(z) for z in Bc.ravel()])
        assert lib.cmat_solve(n, ca, cb, 2) == 0
        Xc = np.array([_py(c) for c in cb]).reshape(n, 2)
        assert np.abs(Ac @ Xc - Bc).max() <= 1e-12 * np.abs(Bc).max() * n
    S = np.ascontiguousarray(np.array([[1.0, 2.0], [2.0, 4.0]]))
    assert lib.mat_solve(2, _ptr(S), _ptr(np.ones((2, 1))), 1) != 0


def test_expm_matches_scipy(lib):
    """Both are scaling and squaring with Pade 13 (scipy: Al-Mohy/Higham 2009,
    here Higham 2005); the difference is roundoff grown by the squarings, which
    scales with the norm: within 10 eps ||A||_1 of max(1, |exp(A)|) (norms
    1e-3 .. 1.5e3; measured <= 1.2e-13 at the largest)."""
    rng = np.random.default_rng(7)
    for n in (1, 2, 4, 8, 11, 22):
        for scale in (1e-3, 0.1, 1.0, 10.0, 300.0):
            A = rng.normal(size=(n, n)) * scale / math.sqrt(n)
            A -= np.eye(n) * scale * 0.5  # mostly stable, like the models
            E = np.zeros((n, n))
            assert lib.mat_expm(n, _ptr(np.ascontiguousarray(A)), _ptr(E)) == 0
            ref = scipy.linalg.expm(A)
            tol = 10 * ULP * max(1.0, np.abs(A).sum(axis=0).max()) * max(1.0, np.abs(ref).max())
            assert np.abs(E - ref).max() <= tol, (n, scale)
    bad = np.array([[float("inf")]])
    assert lib.mat_expm(1, _ptr(bad), _ptr(np.zeros((1, 1)))) != 0


def test_zoh_of_the_plant_realisation(lib):
    """zoh_discretise on LinearAxis.ss(): the Python's discretise(h) to 1e-13 of
    the largest entry (the same augmented-matrix exponential; measured <= 7e-15)."""
    ax = LinearAxis(eps=0.1)
    A, B, _, _ = ax.ss()
    n = len(B)
    for h in (1e-6, 5e-5, 2e-4, 1e-3):
        Phi, Gam = np.zeros((n, n)), np.zeros(n)
        assert (
            lib.zoh_discretise(
                n, 1, _ptr(np.ascontiguousarray(A)), _ptr(np.ascontiguousarray(B)), h, _ptr(Phi), _ptr(Gam)
            )
            == 0
        )
        P0, G0 = ax.discretise(h)
        assert np.abs(Phi - P0).max() <= 1e-13 * max(1.0, np.abs(P0).max())
        assert np.abs(Gam - G0).max() <= 1e-13 * np.abs(G0).max()


@pytest.mark.parametrize("n_modes,delay,delay_steps", [(1, 0, 0), (2, 1, 1), (4, 2, 1), (3, 2, 0)])
def test_dare_matches_scipy_on_the_observer(lib, n_modes, delay, delay_steps):
    """The Kalman observer's DARE (control/observer.py) solved by doubling vs
    scipy.linalg.solve_discrete_are (Schur method): X and the gain M = P C / S
    (what the controller uses) within 1e-11 of their largest entry (measured
    <= 8e-13: both solve to the problem's conditioning), and the C solution's
    DARE residual within 1e-13 of |X| (measured <= 2e-15, scipy's <= 2.6e-13)."""
    model = DesignModel(n_modes, delay, 1e-4)
    obs = PhaseObserver(model, 5e-5, delay_steps, qv=1.0, qw=0.1, r=1e-3)
    N = obs.N
    Amat = np.ascontiguousarray(obs.F.T)
    Bmat = np.ascontiguousarray(obs.C[:, None])
    Gv = obs.G if not delay_steps else obs.F[:, model.n + 1]
    Q = np.outer(Gv, Gv) * 1.0
    Q[model.n, model.n] += 0.01
    Q = np.ascontiguousarray(Q)
    R = np.array([[1e-6]])
    X = np.zeros((N, N))
    assert lib.dare_solve(N, 1, _ptr(Amat), _ptr(Bmat), _ptr(Q), _ptr(R), _ptr(X)) == 0
    ref = scipy.linalg.solve_discrete_are(Amat, Bmat, Q, R)
    assert np.abs(X - ref).max() <= 1e-11 * np.abs(ref).max()
    M = X @ obs.C / (obs.C @ X @ obs.C + 1e-6)
    M_ref = ref @ obs.C / (obs.C @ ref @ obs.C + 1e-6)
    assert np.abs(M - M_ref).max() <= 1e-11 * np.abs(M_ref).max()
    AXB = Amat.T @ X @ Bmat
    residual = Amat.T @ X @ Amat - X - AXB @ np.linalg.solve(R + Bmat.T @ X @ Bmat, AXB.T) + Q
    assert np.abs(residual).max() <= 1e-13 * np.abs(X).max()


# -- Bouc-Wen
BW_CASES = [
    BoucWenParams(),
    BoucWenParams(a2=0.3, a3=0.3),
    BoucWenParams(a2=0.05, a3=0.05),
    BoucWenParams(a1=0.0),
    BoucWenParams(a2=-0.2, a3=0.3),
    BoucWenParams(d=2.0, a1=0.7, a2=0.1, a3=0.9),
]


def _bw_model(lib, p: BoucWenParams) -> BwModel:
    m = BwModel()
    msg = C.create_string_buffer(256)
    assert lib.bw_model_init(C.byref(m), C.byref(BwParamsC(p.d, p.a1, p.a2, p.a3)), msg, 256) == 0
    return m


@pytest.mark.parametrize("p", BW_CASES, ids=str)
def test_bw_move_bit_for_bit(lib, p):
    """Random moves, including from h = 0, zero moves and zero crossings (the
    a2 == a3 cases have a zero rate constant on one side)."""
    m = _bw_model(lib, p)
    rng = np.random.default_rng(8)
    for _ in range(20000):
        h0 = 0.0 if rng.random() < 0.2 else float(rng.normal(0, 1.5))
        du = 0.0 if rng.random() < 0.05 else float(rng.normal(0, 3))
        assert lib.bw_move(h0, du, C.byref(m)) == bw_move(h0, du, p), (h0, du)


@pytest.mark.parametrize("h0,du", [(-0.5, 2.0), (0.5, -2.0), (0.0, 1.0), (-1e-300, 1e-3)])
def test_bw_move_a2_equal_a3_crossing(lib, h0, du):
    p = BoucWenParams(a2=0.3, a3=0.3)
    got = lib.bw_move(h0, du, C.byref(_bw_model(lib, p)))
    assert math.isfinite(got) and got == bw_move(h0, du, p)


@pytest.mark.parametrize(
    "kw,text",
    [
        (dict(d=0.0), "Bouc-Wen parameter d = 0.0 must be > 0"),
        (dict(a1=-1.0), "Bouc-Wen parameter a1 = -1.0 must be >= 0"),
        (dict(a2=-0.6, a3=0.0), "Bouc-Wen parameters a2 + a3 = -0.6 must be > 0 (otherwise h is unbounded)"),
        (dict(d=float("inf")), "Bouc-Wen parameter d = inf is not finite"),
    ],
)
def test_bw_params_refused_like_python(lib, kw, text):
    vals = {"d": 3.2, "a1": 1.3, "a2": 0.6, "a3": 0.05, **kw}
    with pytest.raises(ValueError) as exc:
        BoucWenParams(**vals)
    msg = C.create_string_buffer(256)
    assert lib.bw_model_init(C.byref(BwModel()), C.byref(BwParamsC(**vals)), msg, 256) != 0
    assert msg.value.decode() == str(exc.value) == text


@pytest.mark.parametrize(
    "p,u_max",
    [
        (BoucWenParams(), 10.0),
        (BoucWenParams(a2=0.3, a3=0.3), 3.0),
        (BoucWenParams(d=2.5, a1=1.0), 5.0),
        (BoucWenParams(a1=0.0), 10.0),
    ],
    ids=str,
)
def test_feedforward_bit_for_bit(lib, p, u_max):
    """ibw_command_apply vs InverseBoucWen.command_apply: u, the clamped u, H and
    the model state, every call; ibw_command leaves the state alone."""
    f = InverseBw()
    msg = C.create_string_buffer(256)
    assert lib.ibw_init(C.byref(f), C.byref(BwParamsC(p.d, p.a1, p.a2, p.a3)), u_max, msg, 256) == 0
    py = InverseBoucWen(p, u_max)
    rng = np.random.default_rng(9)
    out = [C.c_double() for _ in range(5)]
    for k in range(20000):
        target = float(rng.normal(0, 8))
        if k % 7 == 3:  # command without applying, then an explicit applied(u)
            assert lib.ibw_command(C.byref(f), target, C.byref(out[0]), None, None) == 0
            assert out[0].value == py.command(target)
            assert lib.ibw_applied(C.byref(f), out[0].value) == py.applied(out[0].value)
        else:
            assert lib.ibw_command_apply(C.byref(f), target, *[C.byref(o) for o in out]) == 0
            assert (out[0].value, out[1].value, out[2].value) == py.command_apply(target)
        assert (f.s.u, f.s.h) == (py.bw.u, py.bw.h)


def test_feedforward_ill_posed_is_reported(lib):
    """d below the steepest dh/du: the Python raises ArithmeticError; C answers
    IBW_ILL_POSED with the slope and h of the message and keeps its state."""
    p = BoucWenParams(d=0.5, a1=1.3)
    f = InverseBw()
    msg = C.create_string_buffer(256)
    assert lib.ibw_init(C.byref(f), C.byref(BwParamsC(p.d, p.a1, p.a2, p.a3)), 10.0, msg, 256) == 0
    py = InverseBoucWen(p, 10.0)
    with pytest.raises(ArithmeticError, match="ill-posed") as exc:
        py.command_apply(1e-3)
    slope, h = C.c_double(), C.c_double()
    rc = lib.ibw_command_apply(C.byref(f), 1e-3, None, None, None, C.byref(slope), C.byref(h))
    assert rc == 1
    assert f"dH/du = {slope.value!r} <= 0 (h = {h.value!r})" in str(exc.value)
    assert (f.s.u, f.s.h) == (0.0, 0.0)


# ---- the native PiezoAxis FMU ------------------------------------------------------------------
@pytest.fixture(scope="module")
def native_plant(fmu_dir, tmp_path_factory):
    """native PiezoAxis.fmu built from the current sources (next to the pythonfmu one), with the
    C library's elementary functions (build_native.py --system-libm), as the Python twin calls
    them; the shipped one is compared in tests/native/test_native_agreement.py."""
    if shutil.which("gcc") is None:
        pytest.skip("no C compiler (gcc) on this machine")
    dest = tmp_path_factory.mktemp("native_fmus")
    r = subprocess.run(
        [
            sys.executable,
            str(NATIVE / "build_native.py"),
            "--src",
            str(fmu_dir),
            "--dest",
            str(dest),
            "--only",
            "PiezoAxis",
            "--platforms",
            "linux64",
            "--system-libm",  # the C library's exp, ...: the Python twin's (H is compared bit for bit)
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    return dest / "PiezoAxis.fmu"


@pytest.fixture(scope="module")
def python_plant(fmu_dir):
    return fmu_dir / "PiezoAxis.fmu"


def _inputs(n: int, seed: int, u_std: float = 6.0, jitter: bool = True):
    """Random held inputs: u jumps (30 % of the steps, some beyond the clamp),
    sparse disturbance steps, h mostly 5e-5 with ulp jitter and random h."""
    rng = np.random.default_rng(seed)
    u = 0.0
    rows = []
    for _ in range(n):
        if rng.random() < 0.3:
            u = float(rng.normal(0, u_std))
        dist = float(rng.normal(0, 0.05)) if rng.random() < 0.1 else 0.0
        r = rng.random()
        if not jitter or r < 0.6:
            h = H
        elif r < 0.9:  # what an importer computing t_{k+1} - t_k passes
            h = H * (1.0 + ULP * float(rng.integers(-4, 5)))
        else:
            h = float(rng.uniform(1e-6, 2e-4))
        rows.append((u, dist, h))
    return rows


# the budget of |dy| between the twins: the poles and residues differ by ~ 4e-15
# relative (C roots vs LAPACK eigenvalues: test_roots_of_the_plant_polynomial);
# the modal recursion carries a pole error over ~1/zeta time constants, so y
# differs by ~ 4e-15 / zeta_min ~ 2e-13 relative to max |y|.  The issue's bar is
# 1e-9 um absolute; both are asserted.
REL_BUDGET = 2e-13
ISSUE_BAR = 1e-9

CASES = [
    dict(),
    dict(eps=0.05),
    dict(eps=0.1),
    dict(eps=0.2),
    dict(eps=-0.1),
    dict(tau=0.0),
    dict(hysteresis=False),
    dict(eps=0.1, tau=0.0, hysteresis=False),
    dict(f1=650.0, zeta1=0.03, g1=0.9, f3=5000.0, eps=-0.1),
    dict(d=2.5, a1=1.0, a2=0.3, a3=0.3, u_max=6.0, sensor_gain=4.0),
]


def _compare(fa: FmuInstance, step_b, rows):
    """Step native instance fa and the oracle (step_b(u, dist, h) -> (y, y_s, H, saturated))."""
    t = 0.0
    worst = ybig = 0.0
    for k, (u, dist, h) in enumerate(rows):
        fa.set("u", u)
        fa.set("disturbance", dist)
        fa.do_step(t, h)
        y, ys, Hb, sat = step_b(u, dist, h)
        t += h
        ya, ysa = fa.get("y"), fa.get("y_s")
        assert fa.get("H") == Hb, k  # the Bouc-Wen jump and the clamp are bit-identical
        assert fa.get("saturated") == sat, k
        worst = max(worst, abs(ya - y), abs(ysa - ys) * 5.0)
        ybig = max(ybig, abs(y))
    return worst, ybig


@pytest.mark.parametrize(
    "params", CASES, ids=lambda p: ",".join(f"{k}={v}" for k, v in p.items()) or "default"
)
def test_native_vs_pythonfmu(native_plant, python_plant, params):
    rows = _inputs(3000, seed=len(str(params)))
    fa = FmuInstance(native_plant, "native", params)
    fb = FmuInstance(python_plant, "python", params)
    try:

        def step_b(u, dist, h, t=[0.0]):  # noqa: B006 - t: the closure's own clock, one list per call of the test
            fb.set("u", u)
            fb.set("disturbance", dist)
            fb.do_step(t[0], h)
            t[0] += h
            return fb.get("y"), fb.get("y_s"), fb.get("H"), fb.get("saturated")

        worst, ybig = _compare(fa, step_b, rows)
    finally:
        fa.free()
        fb.free()
    assert ybig > 10.0  # the inputs exercise the plant
    assert worst <= ISSUE_BAR
    assert worst <= REL_BUDGET * ybig, (worst, ybig)


@pytest.mark.parametrize("params", [CASES[0], CASES[4], CASES[7], CASES[9]], ids=str)
def test_native_vs_core_long_run(native_plant, params):
    """60000 random steps (3 s at 20 kHz) against PiezoAxisPlant, which the
    pythonfmu FMU reproduces bit for bit (test_plant_fmu)."""
    rows = _inputs(60000, seed=17)
    core = PiezoAxisPlant.from_params(**params)

    def step_b(u, dist, h):
        core.step(u, dist, h)
        return core.y, core.y_s, core.H, core.saturated

    fa = FmuInstance(native_plant, "native", params)
    try:
        worst, ybig = _compare(fa, step_b, rows)
    finally:
        fa.free()
    assert worst <= ISSUE_BAR
    assert worst <= REL_BUDGET * ybig, (worst, ybig)


def test_step_size_cache_tolerance(native_plant):
    """h within 1e-12 relative of the cached h reuses the discretisation (the
    documented tolerance), a larger change rebuilds it: stepping 1000 times with
    h (1 + 1e-13) equals stepping with h exactly, with h (1 + 1e-9) it does not."""

    def run(hh):
        f = FmuInstance(native_plant, "cache", {})
        try:
            f.set("u", 3.0)
            f.do_step(0.0, H)
            for k in range(1, 1000):
                f.do_step(k * H, hh)
            return f.get("y")
        finally:
            f.free()

    y0 = run(H)
    assert run(H * (1 + 1e-13)) == y0
    assert run(H * (1 + 1e-9)) != y0


def _native_log_text(f: FmuInstance) -> str:
    return " | ".join(m for _, m in f.logs)


@pytest.mark.parametrize(
    "params,text",
    [
        (dict(a2=-0.6, a3=0.0), "Bouc-Wen parameters a2 + a3 = -0.6 must be > 0"),
        (dict(a1=1.0, a2=0.5, a3=-0.5), "a2 + a3 = 0.0 must be > 0"),
        (dict(eps=-0.5), "eps = -0.5 makes the plant unstable"),
        (dict(f2=716.0, zeta2=0.02), "repeated poles"),
    ],
)
def test_parameters_refused_at_initialisation(native_plant, python_plant, params, text):
    """What only initialisation can check (combinations, stability, overflow):
    fmi2ExitInitializationMode fails with a message naming the parameter and value."""
    with pytest.raises(FmiError) as exc:
        FmuInstance(native_plant, "bad", params)
    assert "exitInitializationMode" in str(exc.value)
    assert text in str(exc.value)
    if "unstable" in text or "a2 + a3" in text:  # the Python twin refuses the same values
        with pytest.raises(FmiError) as exc_py:
            FmuInstance(python_plant, "bad", params)
        assert text in str(exc_py.value)


@pytest.mark.parametrize(
    "params,text",
    [
        (dict(f4=1e200), "parameter f4 = 1e+200: must be in (0.0, 10000000.0]"),
        (dict(tau=1e-300), "parameter tau = 1e-300: must be 0 or in [1e-09, 0.01]"),
        (dict(d=1e308, u_max=1e10), "parameter d = 1e+308: must be in (0.0, 1000.0]"),
    ],
)
def test_overflowing_parameters_are_refused_where_set(native_plant, python_plant, params, text):
    """Values that would overflow the model at initialisation (a 1e200 Hz mode, a
    1e-300 s delay, H = d u_max beyond the doubles) lie outside the declared ranges:
    both twins refuse them at fmi2SetReal, in the same words."""
    for plant in (native_plant, python_plant):
        with pytest.raises(FmiError) as exc:
            FmuInstance(plant, "bad", params)
        assert text in str(exc.value), (plant, str(exc.value))


@pytest.mark.parametrize(
    "name,value,text",
    [
        ("f1", -1.0, "f1"),
        ("zeta3", 0.0, "zeta3"),
        ("eps", -1.0, "eps"),
        ("tau", -1e-6, "tau"),
        ("noise_std", -0.1, "noise_std"),
        ("sensor_gain", 0.0, "sensor_gain"),
        ("u_max", -1.0, "u_max"),
        ("d", 0.0, "d"),
        ("a1", -0.1, "a1"),
        ("g2", float("nan"), "g2"),
        ("noise_seed", -3, "noise_seed"),
    ],
)
def test_parameters_refused_when_set(native_plant, name, value, text):
    with pytest.raises(FmiError) as exc:
        FmuInstance(native_plant, "bad", {name: value})
    msg = str(exc.value)
    assert text in msg and (repr(value) in msg or str(value) in msg), msg


def _model_bytes(serialized: bytes) -> bytes:
    """The model struct's bytes of a serialized native FMU state: the glue's header
    (which records the step status) carries the model size as a uint64 at offset 104
    (fmi2_glue.c StateHeader: magic[8], model[48], guid[48], model_size)."""
    size = int.from_bytes(serialized[104:112], sys.byteorder)
    assert 0 < size < len(serialized)
    return serialized[-size:]


def test_non_finite_output_is_discarded_and_state_kept(native_plant):
    """Valid parameters cannot overflow (declared ranges), a finite input can: after 20
    steps an output disturbance of 1e308 um with sensor_gain = 1e-6 um/V makes y_s =
    y / sensor_gain overflow: that step answers fmi2Discard with a message naming the
    step and leaves every output and the model's whole state as it was (its bytes in
    the serialized FMU state are identical)."""
    f = FmuInstance(native_plant, "ovf", dict(sensor_gain=1e-6))
    fmu = f.fmu
    try:
        f.set("u", 5.0)
        t = 0.0
        for k in range(200):
            if k == 20:
                f.set("disturbance", 1e308)
            before = bytes(fmu.serializeFMUstate(fmu.getFMUstate()))
            outs = (f.get("y"), f.get("y_s"), f.get("H"), f.get("saturated"))
            n = len(f.logs)
            try:
                fmu.fmi2DoStep(fmu.component, t, H, 1)
            except FMICallException as exc:
                status = exc.status
                break
            t += H
        else:
            pytest.fail("no step overflowed")
        assert status == 2  # fmi2Discard
        assert k > 0 and abs(outs[0]) > 0.0
        assert any("non-finite" in m for _, m in f.logs[n:])
        assert (f.get("y"), f.get("y_s"), f.get("H"), f.get("saturated")) == outs
        assert _model_bytes(bytes(fmu.serializeFMUstate(fmu.getFMUstate()))) == _model_bytes(before)
        assert all(math.isfinite(x) for x in outs[:3])
    finally:
        f.free()


def test_million_steps_stay_finite(native_plant):
    """1e6 steps (50 s at 20 kHz) with the input switching between the clamps and
    random levels: every output finite, |H| within d u_max + a1/(a2+a3), y bounded."""
    f = FmuInstance(native_plant, "long", dict(eps=0.2))
    rng = np.random.default_rng(21)
    vr = [f.vr(n) for n in ("y", "y_s", "H")]
    vu = f.vr("u")
    get, set_, step = f.fmu.getReal, f.fmu.setReal, f.fmu.doStep
    worst = 0.0
    try:
        t = 0.0
        for k in range(1_000_000):
            if k % 97 == 0:
                set_([vu], [float(rng.uniform(-15, 15))])
            step(t, H)
            t += H
            if k % 1000 == 999:
                y, ys, Hv = get(vr)
                assert all(math.isfinite(x) for x in (y, ys, Hv)), k
                assert abs(Hv) <= 3.2 * 10.0 + 1.3 / 0.65 + 1e-12
                worst = max(worst, abs(y))
        assert f.get("saturated") > 0
    finally:
        f.free()
    assert worst < 1e3


MISMATCH = dict(d=2.88, a1=1.43, a2=0.54, a3=0.055, f1=694.52, zeta1=0.03, noise_std=2e-4, noise_seed=1)


@pytest.mark.parametrize("params", [MISMATCH, dict(noise_std=1e-3, noise_seed=123456789, eps=0.1)], ids=str)
def test_native_vs_pythonfmu_with_noise(native_plant, python_plant, params):
    """The plant of tracking_mismatch.toml (sensor noise on) and another seed:
    the same noise draws in both kinds, so y_s agrees like y does (the noise
    samples themselves to ~2e-14 relative, i.e. < 1e-16 V here)."""
    rows = _inputs(3000, seed=5)
    fa = FmuInstance(native_plant, "native", params)
    fb = FmuInstance(python_plant, "python", params)
    try:
        assert fa.get("y_s") == pytest.approx(fb.get("y_s"), rel=1e-13, abs=0.0)  # the draw at t0
        assert fa.get("y_s") != 0.0

        def step_b(u, dist, h, t=[0.0]):  # noqa: B006 - t: the closure's own clock, one list per call of the test
            fb.set("u", u)
            fb.set("disturbance", dist)
            fb.do_step(t[0], h)
            t[0] += h
            return fb.get("y"), fb.get("y_s"), fb.get("H"), fb.get("saturated")

        worst, ybig = _compare(fa, step_b, rows)
    finally:
        fa.free()
        fb.free()
    assert worst <= ISSUE_BAR
    assert worst <= REL_BUDGET * ybig, (worst, ybig)


class NzU128(C.Structure):
    _fields_ = [("hi", C.c_uint64), ("lo", C.c_uint64)]


class NoisePcg(C.Structure):
    _fields_ = [("state", NzU128), ("inc", NzU128)]


class NoiseTables(C.Structure):
    _fields_ = [("ki", C.c_uint64 * 256), ("wi", C.c_double * 256), ("fi", C.c_double * 256)]


@pytest.fixture(scope="module")
def noise_lib(tmp_path_factory):
    out = common_test_lib(tmp_path_factory.mktemp("native_noise") / "libnoise.so", ("noise.c", "detmath.c"))
    L = C.CDLL(str(out))
    L.noise_seed.argtypes = [C.POINTER(NoisePcg), C.c_uint64]
    L.noise_tables.argtypes = [C.POINTER(NoiseTables)]
    L.noise_next64.restype = C.c_uint64
    L.noise_next64.argtypes = [C.POINTER(NoisePcg)]
    L.noise_normal.restype = C.c_double
    L.noise_normal.argtypes = [C.POINTER(NoisePcg), C.POINTER(NoiseTables)]
    return L


@pytest.mark.parametrize("seed", [0, 1, 5, 123456789, 2**31 - 1, 2**40 + 3])
def test_noise_generator_is_numpys(noise_lib, seed):
    """SeedSequence + PCG64: state, increment and raw 64-bit outputs bit for bit;
    standard normals: every draw within 5e-14 relative of numpy's (the ziggurat
    tables are computed here in double-double; measured 1.7e-14) and no draw
    taking another branch (a different accept/reject decision would shift every
    later draw and show as an O(1) difference)."""
    g = NoisePcg()
    noise_lib.noise_seed(C.byref(g), seed)
    st = np.random.default_rng(seed).bit_generator.state["state"]
    assert (g.state.hi << 64 | g.state.lo) == st["state"]
    assert (g.inc.hi << 64 | g.inc.lo) == st["inc"]
    raw = np.random.default_rng(seed).bit_generator.random_raw(2000)
    assert [noise_lib.noise_next64(C.byref(g)) for _ in range(2000)] == [int(x) for x in raw]
    tab = NoiseTables()
    noise_lib.noise_tables(C.byref(tab))
    noise_lib.noise_seed(C.byref(g), seed)
    n = 100000
    ref = np.random.default_rng(seed).standard_normal(n)
    got = np.array([noise_lib.noise_normal(C.byref(g), C.byref(tab)) for _ in range(n)])
    assert np.all(np.abs(got - ref) <= 5e-14 * np.abs(ref))
    assert np.sum(np.abs(ref) > 3.6541528853610088) > 0  # the tail branch was taken too


def test_close_modes_keep_unit_dc_gain(native_plant):
    """Two modes 4 Hz apart (f2 = 720 Hz next to f1 = 716 Hz): each pole pair
    is paired with its own conjugate, so the modal form keeps the transfer
    function's DC gain of 1: with hysteresis off a held u settles at d*u.
    (The Python twin's LinearAxis pairs a lower root with the nearest other
    root here, not its conjugate, and its modal DC gain is 1.96: this case is
    left out of the twin comparisons.)"""
    f = FmuInstance(native_plant, "close", dict(f2=720.0, zeta2=0.02, hysteresis=False))
    try:
        f.set("u", 1.0)
        for k in range(40000):  # 2 s, > 100 time constants of 1/(zeta w) = 11 ms
            f.do_step(k * H, H)
        assert f.get("y") == pytest.approx(3.2, abs=1e-9)
    finally:
        f.free()


# ---- closed loops with the plant's sensor noise on ---------------------------------------------
MISMATCH_STEPS = 400

# run in a child process: in the same process as this module's other pythonfmu
# instances (including the refused ones), the pythonfmu runtime crashed the host at
# the 11th..17th case, every time, in fmi2Instantiate of a pythonfmu controller
# (gdb: PySlaveInstance's constructor inside the pythonfmu binary); alone, in a
# fresh process, the 32 cases run
_MISMATCH_RUNNER = r"""
import json, sys
from pathlib import Path
import numpy as np
from nanopos.cosim.master import cosimulate
from nanopos.experiments.scenario import load_scenario
root, fmu_dir, plant, n_steps = Path(sys.argv[1]), Path(sys.argv[2]), sys.argv[3], int(sys.argv[4])
sc = load_scenario(root / "scenarios" / "tracking_mismatch.toml")
res = {}
for case in sc.cases:
    out = {}
    for kind in ("pythonfmu", "native"):
        comps = {}
        for c, (m, p) in case.components.items():
            if kind == "pythonfmu":
                path = fmu_dir / (m + ".fmu")
            else:
                path = Path(plant) if m == "PiezoAxis" else fmu_dir / "native" / (m + ".fmu")
            comps[c] = (str(path), dict(p))
        out[kind] = cosimulate(comps, sc.connections, 0.0, min(case.t_stop, n_steps * sc.step), sc.step,
                               case.record, coupling=sc.coupling, order=sc.order, instance_prefix=kind + ".")
    a, b = out["pythonfmu"], out["native"]
    res[case.id] = dict(rows=[len(a), len(b)], noise=case.components["plant"][1].get("noise_std", 0.0),
                        dy={n: float(np.max(np.abs(a[n] - b[n]))) for n in a.dtype.names},
                        noise_seen=float(np.std(a["plant.y_s"] - a["plant.y"] / 5.0)))
print(json.dumps(res))
# the process loaded pythonfmu binaries: leave without their exit handlers (docs/limitations.md: about one exit in ten aborts with "corrupted double-linked list" after the work)
from nanopos.cosim.fmi_host import exit_process
exit_process(0)
"""


@pytest.fixture(scope="module")
def mismatch_runs(fmu_dir, native_plant):
    for m in ("GfntsmcController", "LhosmcController", "PpfiController", "PidController", "ScanReference"):
        if not (fmu_dir / "native" / f"{m}.fmu").exists():
            pytest.skip(f"native {m}.fmu not built")
    import json
    import os

    env = dict(
        os.environ,
        PYTHONPATH=os.pathsep.join([str(ROOT / "src"), str(ROOT / "tests" / "helpers"), str(ROOT)]),
    )
    r = subprocess.run(
        [
            sys.executable,
            "-c",
            _MISMATCH_RUNNER,
            str(ROOT),
            str(fmu_dir),
            str(native_plant),
            str(MISMATCH_STEPS),
        ],
        capture_output=True,
        text=True,
        env=env,
        timeout=1800,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return json.loads(r.stdout.strip().splitlines()[-1])


def _mismatch_ids():
    from nanopos.experiments.scenario import load_scenario

    return [c.id for c in load_scenario(ROOT / "scenarios" / "tracking_mismatch.toml").cases]


@pytest.mark.fmu
@pytest.mark.parametrize("case_id", _mismatch_ids())
def test_tracking_mismatch_with_noise_agrees(mismatch_runs, case_id):
    """Every case of tracking_mismatch.toml with its sensor noise ON (2e-4 V,
    seed 1), through our master on the native and on the pythonfmu FMUs, 400
    steps: every recorded signal within the issue's 1e-9 (the noise draws are
    numpy's in both kinds; measured <= 2e-13 over up to 2000 steps, <= 1.3e-11
    over the full durations)."""
    r = mismatch_runs[case_id]
    assert r["noise"] > 0.0 and r["noise_seen"] > 1e-4  # the noise is on and in y_s
    assert r["rows"][0] == r["rows"][1] > 100
    for name, dy in r["dy"].items():
        assert dy <= ISSUE_BAR, (name, dy)


def test_random_plants_vs_core(native_plant):
    """60 random plants (every mode's frequency, damping and gain, tau, eps,
    hysteresis, noise) against PiezoAxisPlant over 2000 random steps each.
    What the Python refuses the native refuses too.  Plants where the Python's
    own modal form disagrees with its transfer function are not compared: its
    LinearAxis pairs a lower root with the nearest other root instead of its
    conjugate when another pole is nearer (see test_close_modes_keep_unit_dc_gain);
    at least 20 plants must be compared.  Budget: the issue's 1e-9 um, and 2e-12
    of max |y| (the root error grows for clustered, strongly damped poles;
    measured <= 7.7e-13 on 61 such plants)."""
    rng = np.random.default_rng(42)
    compared = 0
    for trial in range(60):
        kw = {f"f{i}": float(rng.uniform(300, 10000)) for i in range(1, 5)}
        kw.update({f"zeta{i}": float(rng.uniform(0.005, 0.5)) for i in range(1, 5)})
        kw.update(
            g1=float(rng.uniform(-0.5, 1.5)),
            g2=float(rng.uniform(-0.5, 1)),
            g3=float(rng.uniform(0, 1)),
            g4=float(rng.choice([0.0, 0.01])),
            tau=float(rng.choice([0.0, rng.uniform(1e-6, 2e-4)])),
            eps=float(rng.uniform(-0.3, 0.5)),
            hysteresis=bool(rng.random() < 0.5),
            noise_std=float(rng.choice([0.0, 1e-3])),
            noise_seed=int(rng.integers(0, 1000)),
        )
        try:
            core = PiezoAxisPlant.from_params(**kw)
        except ValueError:
            with pytest.raises(FmiError):
                FmuInstance(native_plant, "refused", kw)
            continue
        f = np.array([0.0, 100.0, 1000.0, 5000.0])
        if np.abs(core.linear.freqresp(f) - core.linear.freqresp_ss(f)).max() > 1e-6:
            continue  # the oracle's pairing defect
        fa = FmuInstance(native_plant, "random", kw)

        def step_b(u, dist, h, core=core):  # this iteration's core
            core.step(u, dist, h)
            return core.y, core.y_s, core.H, core.saturated

        try:
            worst, ybig = _compare(fa, step_b, _inputs(2000, seed=trial))
        finally:
            fa.free()
        assert worst <= ISSUE_BAR, (worst, kw)
        assert worst <= 2e-12 * ybig, (worst, ybig, kw)
        compared += 1
    assert compared >= 20


def test_state_round_trip_with_noise_is_bit_exact(native_plant):
    """Mid-run FMU state (modal states, Bouc-Wen state, noise generator, step-size
    cache): restored in the same instance and deserialized into another, the next
    500 steps repeat bit for bit."""
    params = dict(MISMATCH, eps=0.05)
    rows = _inputs(1000, seed=3)

    def steps(f, part, t0):
        out, t = [], t0
        for u, dist, h in part:
            f.set("u", u)
            f.set("disturbance", dist)
            f.do_step(t, h)
            t += h
            out.append((f.get("y"), f.get("y_s"), f.get("H"), f.get("saturated")))
        return out, t

    a = FmuInstance(native_plant, "a", params)
    b = FmuInstance(native_plant, "b", params)
    try:
        _, t = steps(a, rows[:500], 0.0)
        st = a.fmu.getFMUstate()
        blob = a.fmu.serializeFMUstate(st)
        first, _ = steps(a, rows[500:], t)
        a.fmu.setFMUstate(st)
        again, _ = steps(a, rows[500:], t)
        b.fmu.setFMUstate(b.fmu.deSerializeFMUstate(blob))
        other, _ = steps(b, rows[500:], t)
        assert first == again == other
        assert len({r[1] for r in first}) == len(first)  # noise makes every y_s distinct
    finally:
        a.free()
        b.free()
