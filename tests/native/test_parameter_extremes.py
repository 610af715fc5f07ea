"""Every parameter at the ends and extremes of its declared range, in both kinds.

Generated from the declaration (the ``VARIABLES`` of each ``fmus/*/*_fmu.py``, read
with ``codegen.read_declaration``, the list both kinds are built from): for every
parameter, the values at the ends of its declared check (``in_range`` / ``bounded``
ends, the next double inside an open end, 0 and both ends of ``zero_or_in_range``,
every ``one_of`` value) and, where the check leaves a side open, the extremes of the
type (the largest double, the smallest subnormal above a bound of 0, the int32 ends).
Each value is set alone on an otherwise default instance of each kind, which then
initialises and steps ``STEPS`` times with moving inputs.  The rule (README "FMU
error policy", docs/drop-in.md "One error table"):

* ``fmi2ExitInitializationMode`` answers OK with every output finite, or refuses
  (a constraint between parameters; the refusal is not this test's subject);
* each step answers fmi2OK with every output finite, or fmi2Discard with every
  variable as before the step (the native twin: its model's bytes in the FMU state
  too); no other status;
* nothing non-finite is ever read with fmi2OK;
* both kinds answer the same: initialisation accepted by both or refused by both, the
  same number of OK steps before the same first status.

This is how an earlier fault was found and is kept fixed: native PiezoAxis with
``c_stack = 1e308`` answered fmi2Error with moved outputs and ``i_amp = inf`` read
back with fmi2OK.
"""

from __future__ import annotations

import math
import sys
from pathlib import Path

import pytest
from fmi_fuzz_engine import DISCARD, ERROR, FATAL, OK, Raw
from native_helpers import native_fmu, python_fmu

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "fmus" / "native"))
import codegen  # noqa: E402

pytestmark = pytest.mark.fmu
MODELS = [
    "PiezoAxis",
    "ScanReference",
    "GfntsmcController",
    "LhosmcController",
    "PpfiController",
    "PidController",
]
STEPS = 12  # enough for every effect to act (the bench amplifier, the noise, the observers)
H = 5e-5
MAX = sys.float_info.max
TINY = 5e-324  # the smallest subnormal
I32 = (-(2**31), 2**31 - 1)


def declaration(model: str):
    import build_fmus

    script = next(s for s in build_fmus.fmu_scripts() if build_fmus.model_name(s) == model)
    return codegen.read_declaration(script, model)[1]


def extremes(v) -> list:
    """The values at the ends of v's declared check, and the type's extremes where the
    check leaves a side open."""
    a = v.check_args
    if v.type == "Boolean":
        return [False, True]
    if v.type == "Integer":
        lo, hi = I32
        vals = {
            "none": [lo, hi],
            "positive": [1, hi],
            "nonneg": [0, hi],
            "odd": [1, hi],
            "one_of": list(a),
            "greater": [math.floor(a[0]) + 1 if a else 1, hi],
            "at_least": [math.ceil(a[0]) if a else 0, hi],
        }.get(v.check)
        if vals is None:
            vals = [math.ceil(a[0]), math.floor(a[1])] + ([0] if v.check == "zero_or_in_range" else [])
        return sorted({int(x) for x in vals})
    k = v.check
    if k == "none":
        vals = [-MAX, -TINY, 0.0, MAX]
    elif k == "positive":
        vals = [TINY, MAX]
    elif k == "nonneg":
        vals = [0.0, TINY, MAX]
    elif k == "odd":
        vals = [1.0, 2.0**53 - 1.0]  # the largest odd integer a double holds
    elif k == "one_of":
        vals = list(a)
    elif k == "greater":
        vals = [math.nextafter(a[0], math.inf), MAX]
    elif k == "at_least":
        vals = [a[0], MAX]
    elif k == "in_range":
        vals = [a[0], a[1]]
    elif k == "interval":
        vals = [
            math.nextafter(a[0], math.inf) if a[2] else a[0],
            math.nextafter(a[1], -math.inf) if a[3] else a[1],
        ]
    elif k == "zero_or_in_range":
        vals = [0.0, a[0], a[1]]
    else:  # pragma: no cover
        raise ValueError(k)
    return sorted(set(vals))


def cases():
    out = []
    for m in MODELS:
        for v in declaration(m):
            if v.causality == "parameter":
                out += [(m, v.name, x) for x in extremes(v)]
    return out


CASES = cases()

# Values at which the two kinds decide a marginal case differently, each for a reason in
# the numbers, not the policy (both answers are documented ones: the pythonfmu twin
# steps, the native one refuses initialisation).  Kept visible, not hidden: the test
# fails if one of them starts to agree (then delete it here).
KNOWN_EDGE = {
    ("PiezoAxis", "zeta2", 5e-324): "an undamped mode: the true pole's real part, -7e-320 1/s, is "
    "below the rounding of the native eigenvalue (+1.8e-13): the native stability check says unstable",
    ("PiezoAxis", "zeta3", 5e-324): "as zeta2",
    ("LhosmcController", "kf_r", 5e-324): "a measurement noise of 5e-324: the native Riccati "
    "iteration finds no stabilising solution, scipy's solver returns one",
    ("GfntsmcController", "kf_r", 5e-324): "as LhosmcController's",
}


def _same(a, b) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


def everything(raw: Raw) -> tuple[int, list]:
    """(status, every variable's value) as the FMU answers them now."""
    vals = []
    for typ, fn in (
        ("Real", raw.fmu.getReal),
        ("Integer", raw.fmu.getInteger),
        ("Boolean", raw.fmu.getBoolean),
    ):
        vrs = [v.valueReference for v in raw.md.modelVariables if v.type == typ]
        if vrs:
            st, got = raw.call(fn, vrs)
            if st != OK:
                return st, []
            vals += list(got)
    return OK, vals


def nonfinite_outputs(raw: Raw) -> list[str]:
    bad = []
    for v in raw.md.modelVariables:
        if v.causality == "output" and v.type == "Real":
            st, got = raw.call(raw.fmu.getReal, [v.valueReference])
            if st == OK and not math.isfinite(got[0]):
                bad.append(f"{v.name} = {got[0]!r}")
    return bad


def model_bytes(raw: Raw) -> bytes | None:
    """The native model struct's bytes (the FMU state after the glue's header)."""
    st, s = raw.call(raw.fmu.getFMUstate)
    if st != OK:
        return None
    blob = bytes(raw.fmu.serializeFMUstate(s))
    raw.call(raw.fmu.freeFMUstate, s)
    return blob[-int.from_bytes(blob[104:112], sys.byteorder) :]


def inputs_at(raw: Raw, k: int) -> tuple[list[int], list[float]]:
    ins = [v for v in raw.md.modelVariables if v.causality == "input" and v.type == "Real"]
    return (
        [v.valueReference for v in ins],
        [float(v.start or 0.0) + 3.0 * math.sin(0.7 * k + i) for i, v in enumerate(ins)],
    )


def run_case(raw: Raw, native: bool, name: str, value) -> tuple:
    """(outcome, problems): outcome = ("refused",) at initialisation, else ("steps",
    number of OK steps, the first other status or None)."""
    f = raw.fmu
    problems = []
    var = next(v for v in raw.md.modelVariables if v.name == name)
    setter = {"Real": f.setReal, "Integer": f.setInteger, "Boolean": f.setBoolean}[var.type]
    st, _ = raw.call(f.setupExperiment, None, 0.0, None)
    assert st == OK
    assert raw.call(f.enterInitializationMode)[0] == OK
    st, _ = raw.call(setter, [var.valueReference], [value])
    if st != OK:
        problems.append(f"fmi2Set{var.type}({name} = {value!r}) refused a value in the declared range")
        return ("refused",), problems
    st, _ = raw.call(f.exitInitializationMode)
    if st != OK:
        return ("refused",), problems
    problems += [f"after initialisation: {b} with fmi2OK" for b in nonfinite_outputs(raw)]
    n_ok, first = 0, None
    for k in range(STEPS):
        vrs, us = inputs_at(raw, k)
        if vrs:
            assert raw.call(f.setReal, vrs, us)[0] == OK
        st0, before = everything(raw)
        mb = model_bytes(raw) if native else None
        st, _ = raw.call(f.doStep, k * H, H, True)
        if st == OK:
            n_ok += 1
            problems += [f"step {k}: {b} with fmi2OK" for b in nonfinite_outputs(raw)]
            continue
        first = "discard" if st == DISCARD else "diverged"
        if st != DISCARD:
            # the one other documented answer: a controller's divergence guard (the loop
            # diverges; fmi2Error native, fmi2Fatal pythonfmu, which cannot answer Error)
            guard = st == (ERROR if native else FATAL) and any(
                "divergence guard" in m for _, m in raw.logs[-3:]
            )
            if not guard:
                problems.append(
                    f"step {k}: status {st} (fmi2OK, fmi2Discard or a divergence guard "
                    f"only); log: {[m for _, m in raw.logs[-2:]]}"
                )
        else:
            st1, after = everything(raw)
            if st1 != OK or not all(_same(a, b) for a, b in zip(before, after, strict=True)):
                problems.append(f"step {k}: a Discard changed the variables")
            # the native model's bytes too, once the tables of this step size exist (the
            # first step after initialisation computes them: a cache of (parameters, h))
            if native and k > 0 and model_bytes(raw) != mb:
                problems.append(f"step {k}: a Discard changed the model's state")
        break
    return ("steps", n_ok, first), problems


@pytest.fixture(scope="module")
def instances():
    made = {}
    yield made
    for raw in made.values():
        raw.free()


def _instance(instances, model, native):
    key = (model, native)
    if key not in instances:
        instances[key] = Raw(native_fmu(model) if native else python_fmu(model), f"ext{int(native)}")
    raw = instances[key]
    assert raw.call(raw.fmu.reset)[0] == OK  # every case from the defaults
    raw.logs.clear()
    return raw


@pytest.mark.parametrize("model", MODELS)
def test_every_parameter_at_its_extremes_steps_finite_or_discards_untouched(instances, model):
    """Both kinds, every extreme of every parameter of ``model``; one test per model so
    that a failure lists all its cases."""
    problems, differ, counts = [], [], {"refused": 0, "stepped": 0, "discarded": 0}
    for m, name, value in CASES:
        if m != model:
            continue
        got = {}
        for native in (False, True):
            raw = _instance(instances, model, native)
            outcome, probs = run_case(raw, native, name, value)
            got[native] = outcome
            problems += [f"{'native' if native else 'pythonfmu'} {name} = {value!r}: {p}" for p in probs]
        edge = (model, name, value) in KNOWN_EDGE
        if (got[False] != got[True]) != edge:
            differ.append(
                f"{name} = {value!r}: pythonfmu {got[False]}, native {got[True]}"
                + (" (listed in KNOWN_EDGE, now equal: delete it there)" if edge else "")
            )
        o = got[True]
        counts["refused" if o[0] == "refused" else "discarded" if o[2] is not None else "stepped"] += 1
    n = sum(counts.values())
    print(f"\n{model}: {n} extreme values, {counts}")
    assert n > 0
    assert not problems and not differ, "\n".join(
        problems[:40] + ["the kinds answer differently:"] + differ[:40]
    )
