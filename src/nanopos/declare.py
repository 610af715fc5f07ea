"""The declaration language of the nanopos FMUs: ports, parameters, their checks,
the checks of several parameters together, and preset tables, as data.

One declaration per FMU (``nanopos.cosim.declarations.<name>``) is read by both kinds of
FMU: the pythonfmu slave (:mod:`nanopos.cosim.slave`) registers its variables and applies
its checks, and the native twin's code generator (``fmus/native/codegen.py``) writes the C
variable table, the per-parameter checks, the constraint function and the preset tables
from it.  The Python cores apply the same :class:`Constraint` objects, so that one
declaration gives one wording everywhere.

This module imports only the standard library (no pythonfmu, no numpy): the code
generator reads a declaration without pythonfmu installed, and the physics and control
layers may use it.

* :class:`Check` - a test of one parameter's value (``positive``, ``in_range`` ...), applied
  where the value is set (fmi2Set*).
* :class:`Constraint` - a test of several parameters together, written as a small
  expression (``"a3 <= a2"``, ``"a1 <= 1e6 * (a2 + a3)"``, with ``when=`` a condition under
  which it applies), and its message with ``{expression}`` fields; applied at
  fmi2ExitInitializationMode, after the presets.  The expression language has numbers,
  parameter names, ``+ - * /``, comparisons, ``and``, ``or``, ``not`` and parentheses,
  evaluated in IEEE double arithmetic in Python and in C alike (a division by zero gives
  inf or nan, as in C).  A field ``{expr}`` prints a parameter as it is declared (an
  integer as an integer, a real as Python's ``repr``) and an expression as ``repr`` of the
  double; ``{expr!d}`` prints an integer, ``{expr:.6g}`` uses that printf/format spec.
* :class:`Presets` - tables of parameter values that a selector parameter switches in
  (e.g. GFNTSMC ``preset = 1``: the paper's set), typed once.
"""

from __future__ import annotations

import ast
import math
import re
import string

__all__ = [
    "UNITS",
    "Check",
    "positive",
    "nonneg",
    "odd",
    "one_of",
    "greater",
    "at_least",
    "in_range",
    "bounded",
    "zero_or_in_range",
    "Port",
    "Param",
    "Constraint",
    "Presets",
    "DEFAULT_EXPERIMENT",
    "AUTHOR",
    "LICENSE",
    "VERSION",
    "FEEDFORWARD_CHECKS",
    "controller_ports",
    "feedforward_model_params",
    "params_from_specs",
    "param_error",
    "check_values",
    "integer_value",
    "first_violation",
    "constraint_error",
]

#: the model information every FMU of the project states in its modelDescription
AUTHOR = "nanopos-fmu developers"
LICENSE = "MIT"
VERSION = "0.1.0"

UNITS = {
    # name: (kg, m, s, A, K, mol, cd, rad, factor)
    "V": dict(kg=1, m=2, s=-3, A=-1),
    "um": dict(m=1, factor=1e-6),
    "um/s": dict(m=1, s=-1, factor=1e-6),
    "s": dict(s=1),
    "Hz": dict(s=-1),
    "1/s": dict(s=-1),
    "rad/s": dict(s=-1, rad=1),
    "um/V": dict(kg=-1, m=-1, s=3, A=1, factor=1e-6),
    "1/V": dict(kg=-1, m=-2, s=3, A=1),
    "V/um": dict(kg=1, m=1, s=-3, A=-1, factor=1e6),
    "V*s/um": dict(kg=1, m=1, s=-2, A=-1, factor=1e6),
    "V/(um*s)": dict(kg=1, m=1, s=-4, A=-1, factor=1e6),
    "V/V": dict(),
    "V/s": dict(kg=1, m=2, s=-4, A=-1),
    "A": dict(A=1),
    "F": dict(kg=-1, m=-2, s=4, A=2),
    "1": dict(),
    "1/s2": dict(s=-2),
    "um/sqrt(Hz)": dict(),  # m s^(1/2): no integer exponents for a BaseUnit, the name only
}


# ---- parameter checks: check(value) -> None when valid, else what is wrong ----------
# Data, not lambdas: the native twins' code generator (fmus/native/codegen.py) reads
# ``kind`` and ``args`` and the C glue applies the same test where the value is set.
class Check:
    """A declared parameter check: ``check(v)`` is None when v is valid, else what
    is wrong.  ``kind`` is one of positive, nonneg, odd, one_of, greater, at_least,
    in_range (args lo, hi: lo <= v <= hi), interval (args lo, hi, lo_open, hi_open: an
    end excluded where its flag is true) and zero_or_in_range (args lo, hi: v == 0 or
    lo <= v <= hi)."""

    KINDS = (
        "positive",
        "nonneg",
        "odd",
        "one_of",
        "greater",
        "at_least",
        "in_range",
        "interval",
        "zero_or_in_range",
    )

    def __init__(self, kind: str, *args):
        if kind not in self.KINDS:
            raise ValueError(f"check kind {kind!r}: must be one of {self.KINDS}")
        self.kind, self.args = kind, tuple(args)

    def __call__(self, v):
        k, a = self.kind, self.args
        if k == "positive":
            return None if v > 0 else "must be > 0"
        if k == "nonneg":
            return None if v >= 0 else "must be >= 0"
        if k == "odd":
            return None if v > 0 and v % 2 == 1 else "must be a positive odd integer"
        if k == "one_of":
            return None if v in a else f"must be one of {a}"
        if k == "greater":
            return None if v > a[0] else f"must be > {a[0]!r}"
        if k == "in_range":
            return None if a[0] <= v <= a[1] else f"must be in [{a[0]!r}, {a[1]!r}]"
        if k == "interval":
            lo, hi, lo_open, hi_open = a
            if (lo < v if lo_open else lo <= v) and (v < hi if hi_open else v <= hi):
                return None
            return f"must be in {'(' if lo_open else '['}{lo!r}, {hi!r}{')' if hi_open else ']'}"
        if k == "zero_or_in_range":
            return None if v == 0 or a[0] <= v <= a[1] else f"must be 0 or in [{a[0]!r}, {a[1]!r}]"
        return None if v >= a[0] else f"must be >= {a[0]!r}"

    def __repr__(self):
        return f"Check({self.kind!r}{''.join(', ' + repr(x) for x in self.args)})"


positive = Check("positive")
nonneg = Check("nonneg")
odd = Check("odd")


def one_of(*vals) -> Check:
    return Check("one_of", *vals)


def greater(x) -> Check:
    return Check("greater", x)


def at_least(x) -> Check:
    return Check("at_least", x)


def in_range(lo, hi) -> Check:
    return Check("in_range", lo, hi)


def bounded(lo, hi, lo_open=False, hi_open=False) -> Check:
    """lo <= v <= hi, an end excluded with ``lo_open`` / ``hi_open``: the finite range of
    a parameter, chosen so that no valid parameter set can overflow the model."""
    if not (lo_open or hi_open):
        return in_range(lo, hi)
    return Check("interval", lo, hi, bool(lo_open), bool(hi_open))


def zero_or_in_range(lo, hi) -> Check:
    """v == 0 (the effect off) or lo <= v <= hi."""
    return Check("zero_or_in_range", lo, hi)


# ---- the declaration of an FMU's variables, as data ------------------------------------
# One list per FMU script (module-level ``VARIABLES``): the pythonfmu slave registers it in
# this order (value references 0, 1, 2, ...) and the native twin's
# header, check table and modelDescription are generated from the same list.
class _Decl:
    # plain classes, not dataclasses: the FMU binary imports this module under a private
    # name that need not be in sys.modules, which dataclasses require
    __slots__ = ()

    def __repr__(self):
        return f"{type(self).__name__}({', '.join(f'{k}={getattr(self, k)!r}' for k in self.__slots__)})"

    def __eq__(self, other):
        return type(self) is type(other) and all(
            getattr(self, k) == getattr(other, k) for k in self.__slots__
        )

    __hash__ = None


class Port(_Decl):
    """An input or output (outputs are initial=exact: valid at t0).  ``getter``
    (optional, ``getter(slave) -> value``) reads an output from the core instead of
    from an attribute copied at each step.  ``kind``: real or integer.  ``in_core_state``:
    the value is part of the core's ``get_state()``, whose finiteness every step checks
    (see :meth:`NanoposSlave.port`)."""

    __slots__ = ("name", "causality", "start", "description", "unit", "kind", "getter", "in_core_state")

    def __init__(
        self, name, causality, start, description, unit=None, kind="real", getter=None, in_core_state=False
    ):
        if causality not in ("input", "output"):
            raise ValueError(f"port {name}: causality {causality!r} must be 'input' or 'output'")
        self.name, self.causality, self.start, self.description = name, causality, start, description
        self.unit, self.kind, self.getter, self.in_core_state = unit, kind, getter, in_core_state


class Param(_Decl):
    """A fixed parameter with an optional declared :class:`Check`; ``kind``: real,
    integer or boolean."""

    __slots__ = ("name", "start", "description", "unit", "check", "kind")

    def __init__(self, name, start, description, unit=None, check=None, kind="real"):
        self.name, self.start, self.description, self.unit = name, start, description, unit
        self.check, self.kind = check, kind


#: (startTime, stopTime, stepSize) of every FMU's DefaultExperiment
DEFAULT_EXPERIMENT = (0.0, 0.1, 5e-5)


def controller_ports(dy_ref_use: str) -> list:
    """The ports every controller FMU has (first, so their value references are 0..3)."""
    return [
        Port("y_ref", "input", 0.0, "reference position at t_k", "um"),
        Port("dy_ref", "input", 0.0, f"reference velocity at t_k ({dy_ref_use})", "um/s"),
        Port("y_s", "input", 0.0, "sensor voltage at t_k", "V"),
        Port("u", "output", 0.0, "amplifier input command held over [t_k, t_k + h]", "V"),
    ]


#: the checks of the feedforward's parameters (every core with a feedforward model applies them)
FEEDFORWARD_CHECKS = {"sensor_gain": positive, "d": positive, "a1": nonneg, "u_max": positive}


def feedforward_model_params(d: dict) -> list:
    """The sensor gain, nominal Bouc-Wen model and clamp of the feedforward
    (defaults from the core's ``PARAM_DEFAULTS`` ``d``; checks :data:`FEEDFORWARD_CHECKS`)."""
    c = FEEDFORWARD_CHECKS
    return [
        Param(
            "sensor_gain",
            d["sensor_gain"],
            "sensor sensitivity (y_ref [um] -> volts)",
            "um/V",
            c["sensor_gain"],
        ),
        Param("d", d["d"], "nominal Bouc-Wen d of the feedforward model", "um/V", c["d"]),
        Param("a1", d["a1"], "nominal Bouc-Wen alpha_1 of the feedforward model", "um/V", c["a1"]),
        Param("a2", d["a2"], "nominal Bouc-Wen alpha_2 of the feedforward model", "1/V"),
        Param("a3", d["a3"], "nominal Bouc-Wen alpha_3 of the feedforward model", "1/V"),
        Param("u_max", d["u_max"], "amplifier clamp followed by the feedforward model", "V", c["u_max"]),
    ]


def params_from_specs(core_class, specs: dict, checks: dict) -> list:
    """Every parameter of ``core_class.PARAM_DEFAULTS`` from ``specs[name] = (description,
    unit, kind)`` and ``checks[name]``."""
    out = []
    for name, default in core_class.PARAM_DEFAULTS.items():
        desc, unit, kind = specs[name]
        default = {"boolean": bool, "integer": int}.get(kind, float)(default)
        out.append(Param(name, default, desc, unit, checks.get(name), kind))
    return out


def param_error(name: str, v, kind: str = "real", check=None) -> str | None:
    """What is wrong with value ``v`` of parameter ``name`` of that kind and declared
    :class:`Check` (None: valid), in the words every FMU and core uses."""
    if kind == "real" and not (isinstance(v, (int, float)) and not isinstance(v, bool)):
        return f"parameter {name} = {v!r} is not a number"
    if kind == "integer" and not (isinstance(v, int) and not isinstance(v, bool)):
        return f"parameter {name} = {v!r} is not an integer"
    if kind == "boolean" and not isinstance(v, (bool, int)):
        return f"parameter {name} = {v!r} is not a boolean"
    if kind == "real" and not math.isfinite(v):
        return f"parameter {name} = {v!r} is not finite"
    if check is not None:
        msg = check(v)
        if msg:
            return f"parameter {name} = {v!r}: {msg}"
    return None


def check_values(checks: dict, values: dict) -> None:
    """Raise ValueError, in the words of :func:`param_error`, for the first value of
    ``values`` that its check of ``checks`` (name -> :class:`Check`) refuses (the cores' use;
    a value that is not a number is left to the core's own conversion, which names it)."""
    for name, check in checks.items():
        if check is None or name not in values:
            continue
        v = values[name]
        if isinstance(v, float) and not math.isfinite(v):
            raise ValueError(f"parameter {name} = {v!r} is not finite")
        try:
            msg = check(v)
        except TypeError:
            continue
        if msg:
            raise ValueError(f"parameter {name} = {v!r}: {msg}")


def integer_value(name: str, v) -> int:
    """``int(v)`` for a parameter of kind integer given as any number with an integer value,
    else a ValueError in the words of :func:`param_error` (the cores' use)."""
    try:
        ok = not isinstance(v, bool) and float(v).is_integer()
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ValueError(f"parameter {name} = {v!r} is not an integer")
    return int(v)


# ---- checks of several parameters together -------------------------------------------------
_CMP = {
    ast.Lt: ("<", lambda a, b: a < b),
    ast.LtE: ("<=", lambda a, b: a <= b),
    ast.Gt: (">", lambda a, b: a > b),
    ast.GtE: (">=", lambda a, b: a >= b),
    ast.Eq: ("==", lambda a, b: a == b),
    ast.NotEq: ("!=", lambda a, b: a != b),
}
_ARITH = {ast.Add: "+", ast.Sub: "-", ast.Mult: "*", ast.Div: "/"}
_SPEC = re.compile(r"\.\d{1,2}[efg]")


def _div(a: float, b: float) -> float:
    """a / b in IEEE double arithmetic, as C computes it (no ZeroDivisionError)."""
    if b != 0.0 or math.isnan(b):
        return a / b
    if a == 0.0 or math.isnan(a):
        return math.nan
    return math.copysign(math.inf, a) * math.copysign(1.0, b)


class _Expr:
    """An expression of the constraint language, parsed once; evaluated in Python
    (:meth:`value`, :meth:`truth`) or written as C (:meth:`c`)."""

    def __init__(self, text: str):
        self.text = text
        try:
            self.tree = ast.parse(text, mode="eval").body
        except SyntaxError as exc:
            raise ValueError(f"constraint expression {text!r}: {exc.msg}") from None
        self.names = set()
        self.boolean = self._check(self.tree)

    def _check(self, n) -> bool:
        """Validate the node; True when it is a condition (comparison, and, or, not)."""
        if isinstance(n, ast.BoolOp):
            if not all(self._check(v) for v in n.values):
                raise ValueError(f"constraint expression {self.text!r}: and/or of a number")
            return True
        if isinstance(n, ast.UnaryOp) and isinstance(n.op, ast.Not):
            if not self._check(n.operand):
                raise ValueError(f"constraint expression {self.text!r}: not of a number")
            return True
        if isinstance(n, ast.Compare):
            if not all(type(op) in _CMP for op in n.ops):
                raise ValueError(f"constraint expression {self.text!r}: unsupported comparison")
            if any(self._check(v) for v in [n.left, *n.comparators]):
                raise ValueError(f"constraint expression {self.text!r}: comparison of a condition")
            return True
        if isinstance(n, ast.BinOp) and type(n.op) in _ARITH:
            if self._check(n.left) or self._check(n.right):
                raise ValueError(f"constraint expression {self.text!r}: arithmetic on a condition")
            return False
        if isinstance(n, ast.UnaryOp) and isinstance(n.op, (ast.USub, ast.UAdd)):
            if self._check(n.operand):
                raise ValueError(f"constraint expression {self.text!r}: sign of a condition")
            return False
        if isinstance(n, ast.Name):
            self.names.add(n.id)
            return False
        if isinstance(n, ast.Constant) and type(n.value) in (int, float):
            return False
        raise ValueError(
            f"constraint expression {self.text!r}: {ast.unparse(n)!r} is not a number, "
            "a parameter name, + - * /, a comparison, and, or, not"
        )

    def value(self, env: dict):
        return self._eval(self.tree, env)

    def truth(self, env: dict) -> bool:
        return bool(self._eval(self.tree, env))

    def _eval(self, n, env):
        if isinstance(n, ast.BoolOp):
            if isinstance(n.op, ast.And):
                return all(self._eval(v, env) for v in n.values)
            return any(self._eval(v, env) for v in n.values)
        if isinstance(n, ast.UnaryOp):
            x = self._eval(n.operand, env)
            return (not x) if isinstance(n.op, ast.Not) else (-x if isinstance(n.op, ast.USub) else x)
        if isinstance(n, ast.Compare):
            left = self._eval(n.left, env)
            for op, right in zip(n.ops, n.comparators, strict=True):
                r = self._eval(right, env)
                if not _CMP[type(op)][1](left, r):
                    return False
                left = r
            return True
        if isinstance(n, ast.BinOp):
            a, b = self._eval(n.left, env), self._eval(n.right, env)
            op = type(n.op)
            if op is ast.Add:
                return a + b
            if op is ast.Sub:
                return a - b
            if op is ast.Mult:
                return a * b
            return _div(a, b)
        if isinstance(n, ast.Name):
            if n.id not in env:
                raise KeyError(f"constraint expression {self.text!r}: no parameter {n.id!r}")
            return float(env[n.id])
        return float(n.value)

    def c(self, field) -> str:
        """The C expression (every operand a double; ``field(name)`` gives a parameter's lvalue)."""
        return self._c(self.tree, field)

    def _c(self, n, field) -> str:
        if isinstance(n, ast.BoolOp):
            op = " && " if isinstance(n.op, ast.And) else " || "
            return "(" + op.join(self._c(v, field) for v in n.values) + ")"
        if isinstance(n, ast.UnaryOp):
            sym = "!" if isinstance(n.op, ast.Not) else ("-" if isinstance(n.op, ast.USub) else "+")
            return f"({sym}{self._c(n.operand, field)})"
        if isinstance(n, ast.Compare):
            parts, left = [], n.left
            for op, right in zip(n.ops, n.comparators, strict=True):
                parts.append(f"({self._c(left, field)} {_CMP[type(op)][0]} {self._c(right, field)})")
                left = right
            return "(" + " && ".join(parts) + ")"
        if isinstance(n, ast.BinOp):
            return f"({self._c(n.left, field)} {_ARITH[type(n.op)]} {self._c(n.right, field)})"
        if isinstance(n, ast.Name):
            return f"((double){field(n.id)})"
        return c_double(float(n.value))


def c_double(x: float) -> str:
    """A C double literal that reads back to x."""
    if not math.isfinite(x):
        raise ValueError(f"constant {x!r} is not finite")
    text = repr(x)
    return text if any(ch in text for ch in ".en") else text + ".0"


class Constraint(_Decl):
    """A check of several parameters together: ``expr`` must hold (when ``when`` holds),
    else ``message`` with its ``{expression}`` fields filled in is what is wrong (see the
    module docstring).  Applied at fmi2ExitInitializationMode by both FMU kinds, after the
    presets, and by the cores that declare it."""

    __slots__ = ("expr", "message", "when")

    def __init__(self, expr: str, message: str, when: str | None = None):
        self.expr, self.message, self.when = expr, message, when
        self._parsed()  # refuse a bad declaration at once

    def _parsed(self):
        cache = _PARSED.get((self.expr, self.message, self.when))
        if cache is None:
            e = _Expr(self.expr)
            if not e.boolean:
                raise ValueError(f"constraint {self.expr!r} is a number, not a condition")
            w = _Expr(self.when) if self.when is not None else None
            if w is not None and not w.boolean:
                raise ValueError(f"constraint condition {self.when!r} is a number, not a condition")
            fields = []
            for lit, fld, spec, conv in string.Formatter().parse(self.message):
                if fld is None:
                    fields.append((lit, None, "", None))
                    continue
                if conv not in (None, "d"):
                    raise ValueError(f"constraint message field {{{fld}!{conv}}}: only !d is allowed")
                if spec and not _SPEC.fullmatch(spec):
                    raise ValueError(f"constraint message field {{{fld}:{spec}}}: a spec like .6g only")
                x = _Expr(fld)
                if x.boolean:
                    raise ValueError(f"constraint message field {{{fld}}} is a condition, not a number")
                fields.append((lit, x, spec, conv))
            cache = _PARSED[(self.expr, self.message, self.when)] = (e, w, tuple(fields))
        return cache

    def names(self) -> set:
        """The parameters the constraint reads (expression, condition and message)."""
        e, w, fields = self._parsed()
        out = set(e.names) | (w.names if w is not None else set())
        for _, x, _, _ in fields:
            if x is not None:
                out |= x.names
        return out

    def error(self, values: dict, kinds: dict | None = None) -> str | None:
        """None when the constraint holds for ``values`` (or does not apply), else the
        message.  ``kinds[name]`` (real, integer, boolean) says how a field that is a bare
        parameter name prints (default: as its Python value prints)."""
        e, w, fields = self._parsed()
        if w is not None and not w.truth(values):
            return None
        if e.truth(values):
            return None
        out = []
        for lit, x, spec, conv in fields:
            out.append(lit)
            if x is not None:
                out.append(_field_text(x, spec, conv, values, kinds))
        return "".join(out)

    def c_parts(self, field, kinds: dict) -> tuple[str, str | None, list]:
        """(C condition, C when-condition or None, message pieces): every piece
        ("text", literal) or (kind, C expression, spec) with kind real, int or spec."""
        e, w, fields = self._parsed()
        pieces = []
        for lit, x, spec, conv in fields:
            if lit:
                pieces.append(("text", lit, ""))
            if x is None:
                continue
            if spec:
                pieces.append(("spec", x.c(field), spec))
            elif conv == "d" or _bare_kind(x, kinds) in ("integer", "boolean"):
                pieces.append(("int", x.c(field), ""))
            else:
                pieces.append(("real", x.c(field), ""))
        return e.c(field), (w.c(field) if w is not None else None), pieces


_PARSED: dict = {}


def _bare_kind(x: _Expr, kinds: dict | None):
    if kinds and isinstance(x.tree, ast.Name):
        return kinds.get(x.tree.id)
    return None


def _field_text(x: _Expr, spec: str, conv, values: dict, kinds: dict | None) -> str:
    """One message field, as the C glue prints it too (vt_append_value, vt_append_format):
    nan as "nan"; an integer field that is not an int32 value as a real."""
    v = x.value(values)
    if math.isnan(v):
        return "nan"
    if spec:
        return format(v, spec)
    kind = _bare_kind(x, kinds)
    as_int = -2147483648.0 <= v <= 2147483647.0
    if as_int and (conv == "d" or kind in ("integer", "boolean")):
        return str(int(v))
    if as_int and kind is None and isinstance(x.tree, ast.Name) and isinstance(values.get(x.tree.id), int):
        return str(values[x.tree.id])
    return repr(float(v))


def first_violation(constraints, values: dict, kinds: dict | None = None) -> str | None:
    """The message of the first constraint of ``constraints`` that ``values`` break, else None."""
    for c in constraints:
        msg = c.error(values, kinds)
        if msg is not None:
            return msg
    return None


def constraint_error(constraints, values: dict, kinds: dict | None = None) -> None:
    """Raise ValueError with the message of the first broken constraint (the cores' use)."""
    msg = first_violation(constraints, values, kinds)
    if msg is not None:
        raise ValueError(msg)


# ---- preset tables ---------------------------------------------------------------------------
class Presets(_Decl):
    """Tables of parameter values switched in by the integer parameter ``selector``:
    ``tables[code]`` replaces the values of its parameters when ``selector == code``
    (a code without a table: the parameters as given).  The constraints see the values
    after the presets; the parameters themselves keep what the importer set."""

    __slots__ = ("selector", "tables")

    def __init__(self, selector: str, tables: dict):
        self.selector = selector
        self.tables = {int(k): dict(v) for k, v in tables.items()}

    def apply(self, values: dict) -> dict:
        """``values`` with the table of its selector's code applied (a new dict)."""
        out = dict(values)
        table = self.tables.get(out.get(self.selector))
        if table:
            out.update(table)
        return out
