"""The native FMUs' own elementary functions (fmus/native/common/detmath.c, detmath.h).

* accuracy: every function against a 40-digit reference (Python's ``decimal``: ``exp``,
  ``ln``, ``sqrt``, and sin/cos by their Taylor series after a reduction by a 60-digit
  pi) on random arguments in every domain the FMUs use and around it; the largest error
  in ulp of the correctly rounded result is bounded (detmath.h states it), and the share
  of results that are not the correctly rounded double is small;
* special values (C99 Annex F): nan, +-inf, +-0, pow's cases, subnormal and overflowing
  results;
* the constants: common/detmath_tables.h is what fmus/native/detmath_tables.py writes;
* no fused multiply-add, whoever compiles the file: by Clang (zig) for a CPU with FMA with
  Clang's default contraction (``-ffp-contract=on``) and by gcc with ``-mfma
  -ffp-contract=fast`` it gives the bits of the shipped flags (``-ffp-contract=off``) on
  every sampled argument (its pragmas turn contraction off for both compilers);
* nothing of the C library: the compiled object calls none of the seven functions.
"""

from __future__ import annotations

import ctypes as C
import decimal
import math
import random
import shutil
import subprocess
import sys
from decimal import Decimal
from fractions import Fraction
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
NATIVE = ROOT / "fmus" / "native"
SRC = NATIVE / "common" / "detmath.c"
sys.path.insert(0, str(NATIVE))
import build_native  # noqa: E402
import detmath_tables  # noqa: E402

D40 = decimal.Context(prec=40)
PI60 = detmath_tables.pi()
FUNCS1 = ("det_exp", "det_log", "det_log1p", "det_sin", "det_cos")
FUNCS2 = ("det_pow", "det_hypot")


def compile_lib(out: Path, cc: list[str], flags: list[str]) -> Path:
    subprocess.run(
        [*cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-shared", "-fPIC", "-DNANOPOS_EXPORT_ALL",
         *flags, str(SRC), "-o", str(out), "-lm"],
        check=True,
        capture_output=True,
        text=True,
    )  # fmt: skip
    return out


def load(path: Path) -> C.CDLL:
    lib = C.CDLL(str(path))
    for f in FUNCS1:
        getattr(lib, f).restype = C.c_double
        getattr(lib, f).argtypes = [C.c_double]
    for f in FUNCS2:
        getattr(lib, f).restype = C.c_double
        getattr(lib, f).argtypes = [C.c_double, C.c_double]
    return lib


@pytest.fixture(scope="module")
def lib(tmp_path_factory) -> C.CDLL:
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler")
    return load(
        compile_lib(tmp_path_factory.mktemp("detmath") / "libdetmath.so", [cc], ["-ffp-contract=off"])
    )


# ---- 40-digit references --------------------------------------------------------------------
def ref_exp(x):
    return D40.exp(Decimal(x))


def ref_log(x):
    return D40.ln(Decimal(x))


def ref_log1p(x):
    return D40.ln(decimal.Context(prec=1200).add(1, Decimal(x)))  # 1 + x exact


def ref_pow(x, y):
    """x^y; a negative x only with an integer y (then |x|^y with the sign of x^y)."""
    c = decimal.Context(prec=45)
    v = c.exp(c.multiply(Decimal(y), c.ln(Decimal(abs(x)))))
    return D40.minus(v) if x < 0 and y % 2 == 1 else D40.plus(v)


def ref_hypot(x, y):
    c = decimal.Context(prec=45)
    return D40.plus(c.sqrt(c.add(c.multiply(Decimal(x), Decimal(x)), c.multiply(Decimal(y), Decimal(y)))))


def _sin_cos(x: float) -> tuple[Decimal, Decimal]:
    """sin and cos of the double x: x reduced by the 60-digit pi/2, then Taylor series."""
    c = decimal.Context(prec=60)
    half_pi = c.divide(PI60, 2)
    k = int(c.divide(Decimal(x), half_pi).to_integral_value(rounding=decimal.ROUND_HALF_EVEN))
    r = c.subtract(Decimal(x), c.multiply(k, half_pi))
    r2 = c.multiply(r, r)
    s, cs, term_s, term_c, n = Decimal(0), Decimal(0), r, Decimal(1), 0
    while c.abs(term_s) > Decimal(10) ** -50 or c.abs(term_c) > Decimal(10) ** -50:
        s, cs = c.add(s, term_s), c.add(cs, term_c)
        term_s = c.divide(c.minus(c.multiply(term_s, r2)), (2 * n + 2) * (2 * n + 3))
        term_c = c.divide(c.minus(c.multiply(term_c, r2)), (2 * n + 1) * (2 * n + 2))
        n += 1
    q = k % 4
    sin, cos = [(s, cs), (cs, c.minus(s)), (c.minus(s), c.minus(cs)), (c.minus(cs), s)][q]
    return D40.plus(sin), D40.plus(cos)


def ref_sin(x):
    return _sin_cos(x)[0]


def ref_cos(x):
    return _sin_cos(x)[1]


def ulp_error(got: float, ref: Decimal) -> float:
    """|got - ref| in units of the last place of the double nearest ref."""
    nearest = float(ref)
    if nearest == 0.0 or math.isinf(nearest):
        return 0.0 if got == nearest else math.inf
    if not math.isfinite(got):
        return math.inf
    return float(abs(Decimal(got) - ref) / Decimal(math.ulp(nearest)))


def measure(fn, ref, args) -> tuple[float, float]:
    """(max ulp error, share of results that are not the correctly rounded double)."""
    worst, wrong = 0.0, 0
    for a in args:
        got = fn(*a)
        r = ref(*a)
        worst = max(worst, ulp_error(got, r))
        wrong += got != float(r)
    return worst, wrong / len(args)


def loguniform(rng, lo, hi, n, signed=False):
    out = [math.exp(rng.uniform(math.log(lo), math.log(hi))) for _ in range(n)]
    return [x * rng.choice((-1.0, 1.0)) for x in out] if signed else out


# the domains: what the FMUs compute (noted) and around it
def domains():
    rng = random.Random(20)
    n = 3000
    return {
        "det_exp": {
            # decay factors exp(-h/tau), exp(-w h), Bouc-Wen exp(nk v), the ziggurat exp(-x^2/2)
            "[-40, 1] (the FMUs)": [(rng.uniform(-40.0, 1.0),) for _ in range(n)],
            "[-1e-3, 1e-3]": [(rng.uniform(-1e-3, 1e-3),) for _ in range(n)],
            "[-708, 709.7]": [(rng.uniform(-708.0, 709.7),) for _ in range(n)],
            "subnormal results [-745, -708.5]": [(rng.uniform(-745.0, -708.5),) for _ in range(500)],
        },
        "det_log": {
            "[0.5, 2] (Bouc-Wen ratios)": [(rng.uniform(0.5, 2.0),) for _ in range(n)],
            "1 +- 1e-10": [(1.0 + rng.uniform(-1e-10, 1e-10),) for _ in range(n)],
            "[1e-300, 1e300]": [(x,) for x in loguniform(rng, 1e-300, 1e300, n)],
            "subnormal": [(rng.uniform(1.0, 2.0**52) * 2.0**-1074,) for _ in range(500)],
        },
        "det_log1p": {
            "(-1, 0] (the ziggurat's log1p(-u))": [(-rng.random(),) for _ in range(n)],
            "+-[1e-18, 1e-2]": [(x,) for x in loguniform(rng, 1e-18, 1e-2, n, signed=True)],
            "[1, 1e300]": [(x,) for x in loguniform(rng, 1.0, 1e300, 1000)],
        },
        "det_pow": {
            # the jets' |x|^r (r fractional), the root bound |a|^(1/k), the corners' t^3
            "x in [1e-6, 1e6], y in [-3, 3]": [
                (x, rng.uniform(-3.0, 3.0)) for x in loguniform(rng, 1e-6, 1e6, n)
            ],
            "x in [1e-3, 1e3], y = 1/k": [
                (x, 1.0 / rng.randint(2, 20)) for x in loguniform(rng, 1e-3, 1e3, n)
            ],
            "x in [-1e3, 1e3], y = 3": [(rng.uniform(-1e3, 1e3), 3.0) for _ in range(n)],
            "x in [0.5, 2], |y log x| up to 700": [
                (x, rng.uniform(-700.0, 700.0) / math.log(x))
                for x in (rng.uniform(0.5, 2.0) for _ in range(n))
            ],
        },
        "det_sin": {
            "[-7, 7] (the FMUs: 2 pi c, the root angles)": [(rng.uniform(-7.0, 7.0),) for _ in range(n)],
            "[-1e6, 1e6]": [(rng.uniform(-1e6, 1e6),) for _ in range(1000)],
            "[-2^26, 2^26]": [(rng.uniform(-(2.0**26), 2.0**26),) for _ in range(1000)],
        },
        "det_cos": {
            "[-7, 7] (the FMUs)": [(rng.uniform(-7.0, 7.0),) for _ in range(n)],
            "[-1e6, 1e6]": [(rng.uniform(-1e6, 1e6),) for _ in range(1000)],
            "[-2^26, 2^26]": [(rng.uniform(-(2.0**26), 2.0**26),) for _ in range(1000)],
        },
        "det_hypot": {
            # the complex roots' |z| (numerics.c)
            "[-1e6, 1e6]^2": [(rng.uniform(-1e6, 1e6), rng.uniform(-1e6, 1e6)) for _ in range(n)],
            "magnitudes 1e-300..1e300": [
                (a, b)
                for a, b in zip(
                    loguniform(rng, 1e-300, 1e300, n), loguniform(rng, 1e-300, 1e300, n), strict=True
                )
            ],
            "near-equal and far apart": [
                (x, x * rng.choice((1.0, 1e-8, 1e-20)) * rng.uniform(0.5, 2.0))
                for x in loguniform(rng, 1e-3, 1e3, n)
            ],
        },
    }


REFS = {
    "det_exp": ref_exp,
    "det_log": ref_log,
    "det_log1p": ref_log1p,
    "det_pow": ref_pow,
    "det_sin": ref_sin,
    "det_cos": ref_cos,
    "det_hypot": ref_hypot,
}
# the bound of each function (detmath.h): below 0.501 ulp, and the share of results that are
# not the correctly rounded double below 1e-3 (the measured share is printed by -s)
MAX_ULP = 0.501
MAX_WRONG = 1e-3


@pytest.mark.parametrize("name", list(REFS))
def test_accuracy_within_the_stated_bound(lib, name):
    fn = getattr(lib, name)
    for domain, args in domains()[name].items():
        subnormal = "subnormal results" in domain
        worst, wrong = measure(fn, REFS[name], args)
        print(f"{name} {domain}: max {worst:.4f} ulp, {wrong:.2%} not correctly rounded ({len(args)} args)")
        assert worst <= (1.0 if subnormal else MAX_ULP), (domain, worst)
        assert subnormal or wrong <= MAX_WRONG, (domain, wrong)


def test_sin_cos_beyond_the_exact_reduction_stay_in_range_and_finite(lib):
    """Beyond 2^27 pi/2 the result is not claimed accurate (detmath.h) but is a sine."""
    rng = random.Random(3)
    for x in loguniform(rng, 1e9, 1e308, 2000, signed=True):
        for f in (lib.det_sin, lib.det_cos):
            v = f(x)
            assert -1.0 <= v <= 1.0, (f, x, v)


def same(a: float, b: float) -> bool:
    """Equal as doubles, the sign of zero and nan included."""
    if math.isnan(a) or math.isnan(b):
        return math.isnan(a) and math.isnan(b)
    return a == b and math.copysign(1.0, a) == math.copysign(1.0, b)


INF, NAN = math.inf, math.nan
SPECIAL1 = {
    "det_exp": [(NAN, NAN), (INF, INF), (-INF, 0.0), (0.0, 1.0), (-0.0, 1.0), (710.0, INF), (-746.0, 0.0),
                (709.782712893384, 1.7976931348622732e308), (-745.1332191019411, 5e-324), (1.0, float(ref_exp(1.0)))],
    "det_log": [(NAN, NAN), (INF, INF), (-INF, NAN), (0.0, -INF), (-0.0, -INF), (-1.0, NAN), (1.0, 0.0),
                (5e-324, float(ref_log(5e-324))), (math.e, 1.0), (2.0, float(ref_log(2.0)))],
    "det_log1p": [(NAN, NAN), (INF, INF), (-1.0, -INF), (-2.0, NAN), (0.0, 0.0), (-0.0, -0.0),
                  (1e-300, 1e-300), (-1e-300, -1e-300), (math.e - 1.0, float(ref_log1p(math.e - 1.0)))],
    "det_sin": [(NAN, NAN), (INF, NAN), (-INF, NAN), (0.0, 0.0), (-0.0, -0.0), (1e-300, 1e-300),
                (math.pi, float(ref_sin(math.pi))), (math.pi / 2, 1.0)],
    "det_cos": [(NAN, NAN), (INF, NAN), (-INF, NAN), (0.0, 1.0), (-0.0, 1.0), (math.pi, -1.0),
                (math.pi / 2, float(ref_cos(math.pi / 2)))],
}  # fmt: skip
SPECIAL2 = {
    "det_pow": [
        ((NAN, 0.0), 1.0), ((1.0, NAN), 1.0), ((NAN, 1.0), NAN), ((2.0, NAN), NAN),
        ((0.0, -3.0), INF), ((-0.0, -3.0), -INF), ((-0.0, -2.0), INF), ((-0.0, -0.5), INF),
        ((0.0, 3.0), 0.0), ((-0.0, 3.0), -0.0), ((-0.0, 2.0), 0.0), ((-0.0, 0.5), 0.0),
        ((-1.0, INF), 1.0), ((-1.0, -INF), 1.0), ((0.5, -INF), INF), ((2.0, -INF), 0.0),
        ((0.5, INF), 0.0), ((-2.0, INF), INF), ((-INF, -3.0), -0.0), ((-INF, -2.0), 0.0),
        ((-INF, 3.0), -INF), ((-INF, 2.0), INF), ((INF, -1.0), 0.0), ((INF, 0.5), INF),
        ((-2.0, 0.5), NAN), ((-2.0, 3.0), -8.0), ((-2.0, 2.0), 4.0), ((-2.0, -1.0), -0.5),
        ((2.0, 1024.0), INF), ((2.0, -1074.0), 5e-324), ((2.0, -1080.0), 0.0), ((-2.0, 1025.0), -INF),
        ((10.0, 308.0), 1e308), ((9.0, 0.5), 3.0), ((2.0, 0.5), math.sqrt(2.0)), ((1e300, 1e300), INF),
        ((1e-300, 1e300), 0.0), ((1.0000000000000002, 1e300), INF),
    ],
    "det_hypot": [
        ((INF, NAN), INF), ((NAN, -INF), INF), ((NAN, 1.0), NAN), ((0.0, -0.0), 0.0), ((-3.0, 4.0), 5.0),
        ((1e308, 1e308), float(ref_hypot(1e308, 1e308))), ((5e-324, 5e-324), 5e-324), ((3e-320, 4e-320), 5e-320),
        ((1.7976931348623157e308, 1.0), 1.7976931348623157e308),
    ],
}  # fmt: skip


@pytest.mark.parametrize("name", list(SPECIAL1) + list(SPECIAL2))
def test_special_values(lib, name):
    fn = getattr(lib, name)
    cases = [((x,), want) for x, want in SPECIAL1[name]] if name in SPECIAL1 else SPECIAL2[name]
    bad = [(args, fn(*args), want) for args, want in cases if not same(fn(*args), want)]
    assert not bad, bad


def test_the_tables_are_what_the_generator_writes():
    assert detmath_tables.OUT.read_text() == detmath_tables.render()


def test_the_tables_hold_the_constants_they_name():
    """A few entries against math (the generator's 60-digit values round to these)."""
    t = detmath_tables.constants()
    assert sum(t["PIO2_CW"][:2]) == pytest.approx(math.pi / 2, abs=1e-15)
    assert float(sum(Fraction(p) for p in t["PIO2_CW"])) == math.pi / 2
    # the last part is rounded: ~2^-108 * 2^-53
    assert abs(sum(Fraction(p) for p in t["PIO2_CW"]) - Fraction(PI60) / 2) < Fraction(1, 2**155)
    assert str(PI60).startswith(
        "3.1415926535897932384626433832795028841971693993751058209749"
    )  # (OEIS A000796)
    assert t["EXP2_J64"][2 * 32] == math.sqrt(2.0)
    assert t["LOG_C128"][2 * 64] == math.log(1.5)
    assert t["INV_FACT"][2 * 5] == 1.0 / 120.0
    assert t["TWO_PI"][0] == 2 * math.pi


def test_the_object_calls_no_libm_function_of_the_seven(lib, tmp_path):
    cc = shutil.which("gcc") or shutil.which("cc")
    obj = tmp_path / "detmath.o"
    subprocess.run([cc, "-std=c99", "-O2", "-ffp-contract=off", "-c", str(SRC), "-o", str(obj)], check=True)
    out = subprocess.run(
        ["nm", "--undefined-only", str(obj)], capture_output=True, text=True, check=True
    ).stdout
    undefined = {line.split()[-1] for line in out.splitlines() if line.strip()}
    assert not undefined & {"exp", "log", "log1p", "pow", "sin", "cos", "hypot", "expm1", "log2", "fma"}, (
        undefined
    )


# ---- contraction ------------------------------------------------------------------------------
def _fma_cpu() -> bool:
    try:
        return " fma " in Path("/proc/cpuinfo").read_text().replace("\n", " ")
    except OSError:
        return False


def _sample_args():
    rng = random.Random(7)
    one = [rng.uniform(-30.0, 30.0) for _ in range(4000)] + [rng.uniform(0.01, 5.0) for _ in range(4000)]
    two = [(rng.uniform(0.01, 50.0), rng.uniform(-3.0, 3.0)) for _ in range(4000)]
    return one, two


def _outputs(lib):
    one, two = _sample_args()
    rows = []
    for f in FUNCS1:
        fn = getattr(lib, f)
        rows += [fn(abs(x)) if f in ("det_log",) else fn(x) for x in one]
    for f in FUNCS2:
        rows += [getattr(lib, f)(x, y) for x, y in two]
    return [float.hex(v) for v in rows]


@pytest.mark.skipif(not _fma_cpu(), reason="this CPU has no FMA: contraction cannot change a bit here")
def test_clang_with_fma_and_its_default_contraction_gives_the_shipped_bits(lib, tmp_path):
    zig = build_native.zig_cc()
    if zig is None:
        pytest.skip("the ziglang wheel is not installed")
    # a CPU with FMA and Clang's default (-ffp-contract=on): the file's pragma keeps it off
    clang = load(
        compile_lib(tmp_path / "clang_fma.so", [*zig, "-target", "x86_64-linux-gnu", "-mcpu=haswell"], [])
    )
    assert _outputs(clang) == _outputs(lib)


@pytest.mark.skipif(not _fma_cpu(), reason="this CPU has no FMA: contraction cannot change a bit here")
def test_gcc_contracting_across_statements_with_fma_gives_the_shipped_bits(lib, tmp_path):
    """gcc -mfma -ffp-contract=fast would fuse multiply-adds in this file (266, and 1,026 of
    these 48,000 results would differ, without its ``#pragma GCC optimize("fp-contract=off")``):
    the file keeps contraction off for itself, so the results are the shipped ones, and
    the object holds no fused multiply-add at all."""
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("no gcc")
    so = compile_lib(tmp_path / "fused.so", [gcc], ["-std=gnu99", "-mfma", "-ffp-contract=fast"])
    dis = subprocess.run(["objdump", "-d", str(so)], capture_output=True, text=True, check=True).stdout
    assert not [
        line for line in dis.splitlines() if "vfmadd" in line or "vfnmadd" in line or "vfmsub" in line
    ]
    assert _outputs(load(so)) == _outputs(lib)


# ---- double-double: the ziggurat's tables, no long double anywhere ------------------------------
class _NoiseTables(C.Structure):
    _fields_ = [("ki", C.c_uint64 * 256), ("wi", C.c_double * 256), ("fi", C.c_double * 256)]


def test_the_ziggurat_tables_are_the_correctly_rounded_ones(tmp_path):
    """noise.c's tables, computed in double-double, against the same recurrence in 70-digit
    decimal: every wi and fi the double nearest the exact value, every ki its floor (the
    long double code they replace had 14 entries off by one ulp)."""
    cc = shutil.which("gcc") or shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler")
    so = tmp_path / "libnoise.so"
    common = NATIVE / "common"
    subprocess.run(
        [cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-ffp-contract=off", "-shared", "-fPIC",
         "-DNANOPOS_EXPORT_ALL", str(common / "noise.c"), str(SRC), "-o", str(so), "-lm"],
        check=True,
    )  # fmt: skip
    lib = C.CDLL(str(so))
    t = _NoiseTables()
    lib.noise_tables(C.byref(t))
    c = decimal.Context(prec=70)
    v, r, m = detmath_tables.ziggurat_area(), Decimal(detmath_tables.ZIG_R), Decimal(2**52)

    def f(x):
        return c.exp(c.minus(c.divide(c.multiply(x, x), 2)))

    q = c.divide(v, f(r))
    assert t.wi[0] == float(c.divide(q, m)) and t.ki[0] == int(c.multiply(c.divide(r, q), m))
    dn, tn = r, r
    assert t.fi[255] == float(f(dn)) and t.wi[255] == float(c.divide(dn, m))
    for i in range(254, 0, -1):
        dn = c.sqrt(c.multiply(-2, c.ln(c.add(c.divide(v, dn), f(dn)))))
        assert t.ki[i + 1] == int(c.multiply(c.divide(dn, tn), m)), i
        tn = dn
        assert t.fi[i] == float(f(dn)), i
        assert t.wi[i] == float(c.divide(dn, m)), i
    assert t.fi[0] == 1.0 and t.ki[1] == 0


def test_no_long_double_in_the_native_sources():
    """Its width (80 bits on x86, 64 on arm64 and with MSVC) and, on Windows, the x87
    precision the host process sets would make the platforms differ."""
    import re

    found = []
    for f in sorted(NATIVE.rglob("*.[ch]")):
        code = re.sub(r"/\*.*?\*/|//[^\n]*", "", f.read_text(), flags=re.S)
        if re.search(r"\blong\s+double\b|\b(expl|logl|sqrtl|fabsl|erfcl|powl)\s*\(", code):
            found.append(f.relative_to(ROOT).as_posix())
    assert not found, found
