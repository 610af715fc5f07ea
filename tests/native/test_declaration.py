"""One declaration covers every check and preset (nanopos.declare), for both FMU kinds.

* The declaration language and every FMU's declaration import without pythonfmu, and the
  native code generator reads them so.
* :class:`Constraint` evaluates and words its message as documented (IEEE division,
  fields printed by kind), and refuses a malformed declaration with a clear error.
* A declaration changed in a copy of the tree (a parameter's range and a constraint's
  message) changes both kinds built from it: the pythonfmu FMU and the native twin refuse
  with the new words.
* The GFNTSMC constraints and preset table, declared once in the core's module, give the
  core's message in both kinds, and apply to the values after the preset.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
from native_helpers import native_fmu, python_fmu

from nanopos import declare as d

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = sorted((ROOT / "fmus").glob("*/*_fmu.py"))


def test_declarations_need_no_pythonfmu():
    """pythonfmu made unimportable: the language, every declaration and the code generator
    (the C text of every model) still work."""
    code = textwrap.dedent(f"""
        import sys
        sys.modules["pythonfmu"] = None  # any import of it fails
        sys.path[:0] = [{str(ROOT / "src")!r}, {str(ROOT / "fmus" / "native")!r}, {str(ROOT)!r}]
        import build_fmus, codegen
        for script in build_fmus.fmu_scripts():
            model = build_fmus.model_name(script)
            info, variables = codegen.read_declaration(script, model)
            h, c = codegen.generate(model, variables, "{{0}}", info["constraints"], info["presets"])
            assert "model_constraints" in c and variables, model
            print(model, len(variables), len(info["constraints"]))
        assert "pythonfmu" not in {{m.split(".")[0] for m in sys.modules if sys.modules[m] is not None}}
    """)
    run = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, cwd=ROOT)
    assert run.returncode == 0, run.stderr
    assert len(run.stdout.splitlines()) == len(SCRIPTS) == 6, run.stdout


def test_a_constraint_evaluates_and_words_its_message():
    c = d.Constraint(
        "a3 <= a2", "a3 = {a3} must be <= a2 = {a2}; ratio {a3 / a2:.3g}, n = {2 * k!d}", when="a2 + a3 > 0"
    )
    kinds = {"a2": "real", "a3": "real", "k": "integer"}
    assert c.error({"a2": 1.0, "a3": 0.5, "k": 3}, kinds) is None
    assert c.error({"a2": -2.0, "a3": 1.0, "k": 3}, kinds) is None  # when does not hold: n/a
    assert c.error({"a2": 0.1, "a3": 0.9, "k": 3}, kinds) == "a3 = 0.9 must be <= a2 = 0.1; ratio 9, n = 6"
    assert c.names() == {"a2", "a3", "k"}
    # an integer parameter prints as an integer, a real one as repr of the double
    r = d.Constraint("p / q < 1", "p/q = {p}/{q} = {p / q}")
    assert r.error({"p": 7, "q": 5}, {"p": "integer", "q": "integer"}) == "p/q = 7/5 = 1.4"
    assert r.error({"p": 7.0, "q": 5.0}, {"p": "real", "q": "real"}) == "p/q = 7.0/5.0 = 1.4"
    # division by zero as in C: inf or nan, never an exception; nan fails every comparison
    assert r.error({"p": 1, "q": 0}, None) == "p/q = 1/0 = inf"
    assert d.Constraint("x / y < 1 or x / y >= 1", "nan").error({"x": 0.0, "y": 0.0}) == "nan"
    assert d.first_violation([c, r], {"a2": 1.0, "a3": 0.5, "k": 1, "p": 3, "q": 1}) == "p/q = 3/1 = 3.0"
    with pytest.raises(ValueError, match="p/q = 3/1"):
        d.constraint_error([r], {"p": 3, "q": 1})


@pytest.mark.parametrize(
    "expr,message,why",
    [
        ("a2 + a3", "x", "is a number, not a condition"),
        ("a2 <= f(a3)", "x", "is not a number, a parameter name"),
        ("a2 <= a3 ** 2", "x", "is not a number, a parameter name"),
        ("a2 <=", "x", "constraint expression 'a2 <='"),
        ("a2 <= a3", "{a2 < 1}", "is a condition, not a number"),
        ("a2 <= a3", "{a2!r}", "only !d is allowed"),
        ("a2 <= a3", "{a2:>10}", "a spec like .6g only"),
    ],
)
def test_a_malformed_constraint_is_refused_at_once(expr, message, why):
    with pytest.raises(ValueError, match=re.escape(why)):
        d.Constraint(expr, message)


def test_presets_replace_their_parameters_only():
    p = d.Presets("preset", {1: {"alpha": 0.5, "n": 3}})
    assert p.apply({"preset": 0, "alpha": 1.0, "n": 2, "x": 7}) == {"preset": 0, "alpha": 1.0, "n": 2, "x": 7}
    assert p.apply({"preset": 1, "alpha": 1.0, "n": 2, "x": 7}) == {"preset": 1, "alpha": 0.5, "n": 3, "x": 7}


# ---- a changed declaration changes both kinds ------------------------------------------------
EDITS = [  # (old text, new text) in nanopos/physics/plant.py, where PiezoAxis's checks are declared
    ('"noise_std": _b(0.0, 1e3),', '"noise_std": _b(0.0, 5e2),'),  # its range: [0, 1e3] -> [0, 500]
    ('(Bouc-Wen: else |h| grows "', '(EDITED: else |h| grows "'),  # the a3 <= a2 message
]
EDITED_A3 = (
    "parameter a3 = 0.9 must be <= a2 = 0.1 "
    "(EDITED: else |h| grows exponentially on every move back toward 0 and overflows)"
)
CORE_PROBE = """
from nanopos.physics.plant import PiezoAxisPlant
for kw in ({"noise_std": 600.0}, {"a2": 0.1, "a3": 0.9}):
    try:
        PiezoAxisPlant.from_params(**kw)
        print("accepted")
    except ValueError as exc:
        print(exc)
"""


@pytest.fixture(scope="module")
def edited_piezo_axis(tmp_path_factory):
    """Both kinds of PiezoAxis built from a copy of the tree whose declaration is edited."""
    if shutil.which("gcc") is None:
        pytest.skip("no gcc")
    tree = tmp_path_factory.mktemp("edited")
    shutil.copytree(
        ROOT / "src" / "nanopos", tree / "src" / "nanopos", ignore=shutil.ignore_patterns("__pycache__")
    )
    shutil.copytree(ROOT / "fmus", tree / "fmus", ignore=shutil.ignore_patterns("__pycache__"))
    shutil.copy(ROOT / "build_fmus.py", tree)
    decl = tree / "src" / "nanopos" / "physics" / "plant.py"
    text = decl.read_text()
    for old, new in EDITS:
        assert text.count(old) == 1, old
        text = text.replace(old, new)
    decl.write_text(text)
    out = tree / "out"
    # the copy first on the path (its nanopos wins), then what this process was given
    path = os.pathsep.join([str(tree / "src"), str(tree), *filter(None, [os.environ.get("PYTHONPATH")])])
    env = {**os.environ, "PYTHONPATH": path}
    run = subprocess.run(
        [sys.executable, "build_fmus.py", "--only", "PiezoAxis", "--dest", str(out)],
        cwd=tree,
        env=env,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert run.returncode == 0, run.stdout + run.stderr
    core = subprocess.run(
        [sys.executable, "-c", CORE_PROBE], cwd=tree, env=env, capture_output=True, text=True, timeout=120
    )
    assert core.returncode == 0, core.stderr
    return {
        "python": out / "PiezoAxis.fmu",
        "native": out / "native" / "PiezoAxis.fmu",
        "core": core.stdout.splitlines(),
    }


def test_an_edited_declaration_changes_the_core(edited_piezo_axis):
    """The plant core applies the declared checks and constraints itself: the edited range
    and message are its words too (and the shipped core still accepts noise_std = 600)."""
    from nanopos.physics.plant import PiezoAxisPlant

    assert edited_piezo_axis["core"] == ["parameter noise_std = 600.0: must be in [0.0, 500.0]", EDITED_A3]
    PiezoAxisPlant.from_params(noise_std=600.0)


@pytest.mark.parametrize("kind", ["python", "native"])
def test_an_edited_range_changes_both_kinds(edited_piezo_axis, kind):
    from nanopos.cosim.fmi_host import FmiError, FmuInstance

    with pytest.raises(FmiError, match=re.escape("parameter noise_std = 600.0: must be in [0.0, 500.0]")):
        FmuInstance(edited_piezo_axis[kind], "edited", params={"noise_std": 600.0})
    # the shipped declaration still accepts it
    shipped = python_fmu("PiezoAxis") if kind == "python" else native_fmu("PiezoAxis")
    FmuInstance(shipped, "shipped", params={"noise_std": 600.0}).free()


@pytest.mark.parametrize("kind", ["python", "native"])
def test_an_edited_constraint_message_changes_both_kinds(edited_piezo_axis, kind):
    from nanopos.cosim.fmi_host import FmiError, FmuInstance

    new = f"fmi2ExitInitializationMode: invalid parameters: {EDITED_A3}"
    with pytest.raises(FmiError, match=re.escape(new)):
        FmuInstance(edited_piezo_axis[kind], "edited", params={"a2": 0.1, "a3": 0.9})


def _fmu(kind: str, model: str) -> Path:
    """The pythonfmu FMU, the FMI 2.0 native twin or the FMI 3.0 native twin of ``model``."""
    import build_fmus

    if kind == "python":
        return python_fmu(model)
    native = native_fmu(model)
    return native if kind == "native" else build_fmus.DEFAULT_DEST / "fmi3" / f"{model}.fmu"


KINDS = ["python", "native", "fmi3"]


# ---- every core applies its FMU's declared checks, in the same words ---------------------------
def _cores():
    from nanopos.control.gfntsmc import Gfntsmc
    from nanopos.control.lhosmc import Lhosmc
    from nanopos.control.pid import Pid
    from nanopos.control.ppfi import PpfI
    from nanopos.physics.plant import PiezoAxisPlant
    from nanopos.physics.reference import ScanReference

    return {
        "PidController": Pid.from_params,
        "PpfiController": PpfI.from_params,
        "PiezoAxis": PiezoAxisPlant.from_params,
        "ScanReference": ScanReference.from_params,
        "GfntsmcController": Gfntsmc.from_params,
        "LhosmcController": Lhosmc.from_params,
    }


BAD_VALUES = [  # (model, parameter, a value its declared check refuses)
    ("PidController", "KP", -1.0),
    ("PidController", "tau_d", -1e-3),
    ("PidController", "d", 0.0),
    ("PidController", "u_max", -10.0),
    ("PpfiController", "ppf_a1", 0.0),
    ("PpfiController", "ppf_b0", -1.0),
    ("PpfiController", "sensor_gain", 0.0),
    ("PiezoAxis", "tau", 0.5),
    ("PiezoAxis", "f1", -1.0),
    ("PiezoAxis", "zeta2", 0.0),
    ("PiezoAxis", "sensor_gain", 0.0),
    ("PiezoAxis", "noise_seed", -1),
    ("PiezoAxis", "dac_bits", 40),
    ("PiezoAxis", "gain_error", -1.0),
    ("PiezoAxis", "d", 0.0),
    ("ScanReference", "frequency", 0.0),
    ("ScanReference", "waveform", 7),
    ("ScanReference", "steps", 1),
    ("ScanReference", "amplitude", 2e6),
    ("LhosmcController", "k_sw", -1.0),
    ("GfntsmcController", "lam1", 4),
]


def _declared(model: str) -> dict:
    import importlib

    import build_fmus

    script = next(s for s in SCRIPTS if build_fmus.model_name(s) == model)
    m = importlib.import_module(f"nanopos.cosim.declarations.{script.stem.removesuffix('_fmu')}")
    return {v.name: v for v in m.VARIABLES if isinstance(v, d.Param)}


@pytest.mark.parametrize("model,name,value", BAD_VALUES)
def test_every_core_refuses_in_the_declared_words(model, name, value):
    """The core's error is the declared check's message (nanopos.declare.param_error), the
    one both FMU kinds give where the value is set."""
    p = _declared(model)[name]
    want = d.param_error(name, value, p.kind, p.check)
    assert want is not None
    with pytest.raises(ValueError) as exc:
        _cores()[model](**{name: value})
    assert str(exc.value) == want


@pytest.mark.parametrize("model,name,value", BAD_VALUES[::4])
@pytest.mark.parametrize("kind", KINDS)
def test_both_kinds_refuse_in_the_cores_words(model, name, value, kind):
    from nanopos.cosim.fmi_host import FmiError, FmuInstance

    with pytest.raises(ValueError) as exc:
        _cores()[model](**{name: value})
    fmu = _fmu(kind, model)
    with pytest.raises(FmiError, match=re.escape(str(exc.value))):
        FmuInstance(fmu, "bad", params={name: value})


# ---- GFNTSMC: constraints and the preset table, declared once in the core's module -----------
GF = "GfntsmcController"


def _core_message(params: dict) -> str:
    from nanopos.control.gfntsmc import Gfntsmc

    with pytest.raises(ValueError) as exc:
        Gfntsmc(**params)
    return str(exc.value)


@pytest.mark.parametrize(
    "params",
    [
        {"lam1": 7, "lam2": 5},
        {"lam3": 5, "lam4": 7},
        {"p8": 5},
        {"design_modes": 4, "design_delay": 2, "p0": 13, "q0": 1},  # n = 10 uses p0/q0
    ],
)
@pytest.mark.parametrize("kind", KINDS)
def test_gfntsmc_constraints_speak_the_cores_words_in_both_kinds(params, kind):
    """In both kinds, and in the FMI 3.0 twin, which applies the same generated checks."""
    from nanopos.cosim.fmi_host import FmiError, FmuInstance

    why = _core_message(params)
    fmu = _fmu(kind, GF)
    with pytest.raises(FmiError, match=re.escape(f"invalid parameters: {why}")):
        FmuInstance(fmu, "bad", params=params)


@pytest.mark.parametrize("kind", KINDS)
def test_gfntsmc_constraints_see_the_values_after_the_preset(kind):
    """preset 1 replaces lam1/lam2 (and the exponents) by the paper's: the broken values set
    with it are not the ones used, in the core and in both kinds."""
    from nanopos.control.gfntsmc import PAPER, Gfntsmc
    from nanopos.cosim.fmi_host import FmuInstance

    params = {"preset": 1, "lam1": 7, "lam2": 5, "p0": 13, "q0": 1}
    assert Gfntsmc(**params).n == 10 and PAPER["lam1"] / PAPER["lam2"] < 1.0
    f = FmuInstance(_fmu(kind, GF), "paper", params=params)
    try:
        assert math.isfinite(f.get("u"))
    finally:
        f.free()


def test_the_fmi3_twin_applies_the_preset_as_the_fmi2_twin():
    """preset 1 (the paper's set) gives the FMI 2.0 twin's commands in the FMI 3.0 twin, not
    the tuned design's: the generated preset table is in both builds."""
    from nanopos.cosim.fmi_host import FmuInstance

    runs = {}
    for kind, preset in (("native", 1), ("fmi3", 1), ("fmi3", 0)):
        f = FmuInstance(_fmu(kind, GF), kind, params={"preset": preset})
        try:
            out = []
            for k in range(40):
                f.set("y_ref", 1.0)
                f.set("y_s", 0.01 * k)
                f.do_step(k * 5e-5, 5e-5)
                out.append(f.get("u"))
            runs[kind, preset] = out
        finally:
            f.free()
    assert runs["fmi3", 1] == runs["native", 1]
    assert runs["fmi3", 0] != runs["fmi3", 1]


# ---- the constraint language in C and in Python, on the same values ---------------------------
HOST = r"""
#include <stdio.h>
#include <stdlib.h>
#include "model.h"
#include "vartable.h"
#include "Fake_vars.h"

typedef struct { FakeVars v; } Fake;
static void set_defaults(void *m) { FakeVars_defaults(&((Fake *)m)->v); }
static int initialize(void *m, double t0, const ModelLog *log) { (void)m; (void)t0; (void)log; return 0; }
static int do_step(void *m, double t, double h, const ModelLog *log)
{ (void)m; (void)t; (void)h; (void)log; return 0; }
const ModelInterface MODEL_INTERFACE = {"Fake", sizeof(Fake), set_defaults, initialize, do_step};

int main(void)
{
    Fake f;
    char buf[512];
    double x, y;
    int k, sel;
    set_defaults(&f);
    while (scanf("%lf %lf %d %d", &x, &y, &k, &sel) == 4) {
        const char *why;
        f.v.x = x; f.v.y = y; f.v.k = k; f.v.sel = sel;
        why = model_constraints(&f, buf, sizeof buf);
        printf("%s\n", why == NULL ? "-" : why);
    }
    return 0;
}
"""
FAKE_CONSTRAINTS = [
    d.Constraint(
        "x / y <= k",
        "x = {x}, y = {y}, x/y = {x / y}, k = {k}, x*y = {x * y:.6g}, 2k = {2 * k!d}",
        when="k >= -1000",
    ),
    d.Constraint("not (x > y) or k == 1 and -x < 3e5", "x = {x} > y = {y} with k = {k}: {x - y}"),
    d.Constraint("x * 1e300 * 1e300 != y or sel == 0", "inf: {x * 1e300 * 1e300} {y / 0} {0 * (y / 0)}"),
]


def test_constraints_in_c_agree_with_python_value_for_value(tmp_path):
    """A made-up model (x, y real; k, sel integer; a preset table switched by sel) through
    codegen and the glue: model_constraints gives Python's verdict and message, character
    for character, for 400 drawn values (ties, zeros, signed zeros, divisions by zero, huge
    and tiny magnitudes).  |values| stay below 1e16: the glue prints a 17-digit double in
    [1e16, 1e17) without an exponent where repr writes one (both read back to the same
    double)."""
    import random

    cc = shutil.which("gcc")
    if cc is None:
        pytest.skip("no gcc")
    sys.path.insert(0, str(ROOT / "fmus" / "native"))
    import codegen

    variables = [
        codegen.Variable(name, vr, typ, "parameter", "fixed", start)
        for vr, (name, typ, start) in enumerate(
            [("x", "Real", "1.0"), ("y", "Real", "2.0"), ("k", "Integer", "1"), ("sel", "Integer", "0")]
        )
    ]
    presets = d.Presets("sel", {2: {"x": 0.5, "k": 3}})
    h, c = codegen.generate("Fake", variables, "{0}", FAKE_CONSTRAINTS, presets)
    (tmp_path / "Fake_vars.h").write_text(h)
    (tmp_path / "Fake_vars.c").write_text(c)
    (tmp_path / "host.c").write_text(HOST)
    common = ROOT / "fmus" / "native" / "common"
    exe = tmp_path / "host"
    subprocess.run(
        [
            cc,
            "-std=c99",
            "-Wall",
            "-Wextra",
            "-Werror",
            f"-I{common}",
            f"-I{tmp_path}",
            str(tmp_path / "host.c"),
            str(tmp_path / "Fake_vars.c"),
            str(common / "fmi2_glue.c"),
            str(common / "glue_common.c"),
            str(common / "handles.c"),
            "-lm",
            "-o",
            str(exe),
        ],
        check=True,
    )
    rng = random.Random(19)
    pool = [
        0.0,
        -0.0,
        1.0,
        -1.0,
        2.0,
        0.5,
        3.0,
        1e-300,
        -1e-300,
        5e-324,
        123456.789,
        1e15,
        -9.999e15,
        1e16,
        12345678901234567.0,
        1e300,
        0.1,
        1 / 3,
        1e-5,
        0.0001,
    ]
    cases = []
    for _ in range(400):
        x = rng.choice(pool) if rng.random() < 0.5 else rng.uniform(-1e6, 1e6) * 10.0 ** rng.randint(-12, 14)
        y = rng.choice(pool) if rng.random() < 0.5 else rng.uniform(-1e6, 1e6) * 10.0 ** rng.randint(-12, 14)
        cases.append((x, y, rng.choice([-2000, -3, 0, 1, 2, 7, 2**30]), rng.choice([0, 1, 2])))
    stdin = "".join(f"{x!r} {y!r} {k} {sel}\n" for x, y, k, sel in cases)
    out = subprocess.run(
        [str(exe)], input=stdin, capture_output=True, text=True, timeout=60, check=True
    ).stdout.splitlines()
    kinds = {"x": "real", "y": "real", "k": "integer", "sel": "integer"}
    assert len(out) == len(cases)
    broken = 0
    for (x, y, k, sel), got in zip(cases, out, strict=True):
        values = presets.apply({"x": x, "y": y, "k": k, "sel": sel})
        want = d.first_violation(FAKE_CONSTRAINTS, values, kinds) or "-"
        assert got == want, (x, y, k, sel)
        broken += want != "-"
    assert 50 < broken < 350  # both verdicts are exercised
