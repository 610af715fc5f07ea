"""The constants of the native FMUs' own elementary functions (common/detmath.c).

    python fmus/native/detmath_tables.py           # rewrite common/detmath_tables.h
    python fmus/native/detmath_tables.py --check   # exit 1 if the file differs

Every constant is computed here with Python's ``decimal`` at 60 significant digits
(``Decimal.exp``, ``Decimal.ln`` and a Machin series for pi, all correctly rounded at
that precision) and written as C99 hexadecimal literals, so the C compiler reads
exactly the double meant:

* a value used in double-double arithmetic is a pair (hi, lo): hi the double nearest
  the value, lo the double nearest the remainder (together ~107 bits);
* a Cody-Waite splitting of a constant c is a list of doubles whose leading ones have
  only ``bits`` significant bits (the product with an integer of at most 53 - bits bits
  is exact) and whose sum approximates c to far beyond double precision;
* the Taylor coefficients 1/n! (exp, sin, cos) and 1/n (log1p) are exact rationals
  rounded the same way;
* ``ZIG_V``, the layer area of the normal ziggurat (common/noise.c), with erfc by its
  series at 100 digits.
"""

from __future__ import annotations

import argparse
import decimal
import math
import sys
from decimal import Decimal
from fractions import Fraction
from pathlib import Path

HERE = Path(__file__).resolve().parent
OUT = HERE / "common" / "detmath_tables.h"
CTX = decimal.Context(prec=60)

EXP_TABLE_BITS = 6  # 2^(j/64), j = 0..63
LOG_TABLE_BITS = 7  # ln(1 + j/128), j = 0..127
N_FACT = 26  # 1/n!, n = 0..25
N_INV = 24  # 1/n, n = 1..23


def pi() -> Decimal:
    """pi = 16 atan(1/5) - 4 atan(1/239) (Machin), at CTX's precision plus guard digits."""
    c = decimal.Context(prec=CTX.prec + 10)

    def atan_inv(n: int) -> Decimal:
        x = c.divide(Decimal(1), Decimal(n))
        x2 = c.multiply(x, x)
        total, term, k = Decimal(0), x, 1
        while term != 0 and abs(term) > Decimal(10) ** -(c.prec + 5):
            step = c.divide(term, Decimal(k))
            total = c.add(total, step) if (k // 2) % 2 == 0 else c.subtract(total, step)
            term = c.multiply(term, x2)
            k += 2
        return total

    return CTX.plus(c.subtract(c.multiply(16, atan_inv(5)), c.multiply(4, atan_inv(239))))


def ln2() -> Decimal:
    return CTX.ln(Decimal(2))


def dd(v: Decimal) -> tuple[float, float]:
    """(hi, lo): hi the double nearest v, lo the double nearest v - hi."""
    hi = float(v)
    lo = float(CTX.subtract(v, Decimal(hi)))
    return hi, lo


def cody_waite(v: Decimal, bits: int, exact_parts: int) -> list[float]:
    """``exact_parts`` doubles of ``bits`` significant bits each (truncated), then one
    double nearest what is left (exact rationals: ``fractions.Fraction``)."""
    parts, rest = [], Fraction(v)
    for _ in range(exact_parts):
        _m, e = math.frexp(float(rest))
        scale = Fraction(2) ** (bits - e)
        chunk = Fraction(math.floor(rest * scale)) / scale
        parts.append(float(chunk))
        assert Fraction(parts[-1]) == chunk, "a Cody-Waite chunk is not exact in double"
        rest -= chunk
    parts.append(float(rest))
    return parts


ZIG_R = 3.6541528853610088  # the ziggurat's tail start (common/noise.c)


def erfc(x: Decimal) -> Decimal:
    """1 - erf(x), erf by its Maclaurin series 2/sqrt(pi) sum (-1)^n x^(2n+1) / (n! (2n+1))
    at 40 guard digits (the series cancels ~e^(x^2) for the x used here, x < 3)."""
    c = decimal.Context(prec=CTX.prec + 40)
    x2 = c.multiply(x, x)
    total, term, n = Decimal(0), x, 0  # term = (-1)^n x^(2n+1) / n!
    while c.abs(term) > Decimal(10) ** -(c.prec + 5):
        total = c.add(total, c.divide(term, 2 * n + 1))
        n += 1
        term = c.divide(c.minus(c.multiply(term, x2)), n)
    sqrt_pi = c.sqrt(pi())
    return CTX.plus(c.subtract(1, c.divide(c.multiply(2, total), sqrt_pi)))


def ziggurat_area() -> Decimal:
    """v = r f(r) + int_r^inf f, f(x) = exp(-x^2/2): r f(r) + sqrt(pi/2) erfc(r / sqrt 2)."""
    r = Decimal(ZIG_R)
    c = decimal.Context(prec=CTX.prec + 10)
    f = c.exp(c.minus(c.divide(c.multiply(r, r), 2)))
    tail = c.multiply(c.sqrt(c.divide(pi(), 2)), erfc(c.divide(r, c.sqrt(Decimal(2)))))
    return CTX.plus(c.add(c.multiply(r, f), tail))


def constants() -> dict[str, list[float]]:
    L2, PI = ln2(), pi()
    t: dict[str, list[float]] = {}
    # log: e * LN2_HI exact for |e| < 2^11 (42 bits); exp: k * LN2_64 exact for |k| < 2^17
    t["LN2_CW"] = cody_waite(L2, 42, 1)
    t["LN2_64_CW"] = cody_waite(CTX.divide(L2, 64), 36, 2)
    t["INV_LN2_64"] = [float(CTX.divide(64, L2))]
    # sin/cos: k * PIO2_i exact for |k| < 2^27 (26-bit chunks)
    t["PIO2_CW"] = cody_waite(CTX.divide(PI, 2), 26, 4)
    # beyond 2^27 pi/2: first an exact fmod by the double nearest 2 pi
    t["TWO_PI"] = [float(CTX.multiply(2, PI))]
    t["TWO_OVER_PI"] = [float(CTX.divide(2, PI))]
    t["EXP2_J64"] = [
        x for j in range(1 << EXP_TABLE_BITS) for x in dd(CTX.exp(CTX.multiply(Decimal(j) / 64, L2)))
    ]
    t["LOG_C128"] = [x for j in range(1 << LOG_TABLE_BITS) for x in dd(CTX.ln(1 + Decimal(j) / 128))]
    t["INV_FACT"] = [x for n in range(N_FACT) for x in dd(CTX.divide(1, math.factorial(n)))]
    # the area of every layer of the ziggurat of common/noise.c
    t["ZIG_V"] = list(dd(ziggurat_area()))
    t["INV_N"] = [x for n in range(N_INV) for x in (dd(CTX.divide(1, n)) if n else (0.0, 0.0))]
    return t


def render() -> str:
    lines = [
        "/* Generated by fmus/native/detmath_tables.py (Python decimal, 60 digits): do not edit.",
        " * The constants of detmath.c: double-double pairs (hi, lo) and Cody-Waite splittings. */",
        "#ifndef NANOPOS_DETMATH_TABLES_H",
        "#define NANOPOS_DETMATH_TABLES_H",
        "",
    ]
    for name, values in constants().items():
        lines.append(f"static const double {name}[{len(values)}] = {{")
        for i in range(0, len(values), 2):
            lines.append("    " + ", ".join(float.hex(v) for v in values[i : i + 2]) + ",")
        lines.append("};")
    lines += ["", "#endif", ""]
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="exit 1 if common/detmath_tables.h differs")
    args = ap.parse_args(argv)
    text = render()
    if args.check:
        if not OUT.exists() or OUT.read_text() != text:
            print(
                f"{OUT.relative_to(HERE.parents[1])} differs from what detmath_tables.py writes",
                file=sys.stderr,
            )
            return 1
        return 0
    OUT.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
