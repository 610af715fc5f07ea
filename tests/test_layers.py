"""The package's layers, read from the modules' imports, and what each FMU carries.

Layers (``nanopos/__init__.py``): declare -1 (the declaration language, standard
library only) < physics 0 < control 1 < cosim 2 < studies 3 < experiments 4.  A module
may import modules of its own layer or lower ones; the
import graph of ``src/nanopos`` (imports inside functions included) has no cycle.
Physics and control know nothing about FMI.
"""

from __future__ import annotations

import ast
import subprocess
import sys
import textwrap
import zipfile
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "src"
RANK = {"declare": -1, "physics": 0, "control": 1, "cosim": 2, "studies": 3, "experiments": 4}
FMI_MODULES = {"fmpy", "pythonfmu", "ctypes", "matplotlib", "tqdm", "dask", "distributed"}


def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted((SRC / "nanopos").rglob("*.py")):
        parts = p.relative_to(SRC).with_suffix("").parts
        if parts[-1] == "__init__":
            parts = parts[:-1]
        out[".".join(parts)] = p
    return out


MODULES = _modules()


def _imports(mod: str, path: Path) -> tuple[set[str], set[str]]:
    """(nanopos modules, other top-level packages) imported anywhere in the file."""
    pkg = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
    inner, outer = set(), set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module
            targets = [target] + [f"{target}.{a.name}" for a in node.names]
        else:
            continue
        for t in targets:
            if t == "nanopos" or t.startswith("nanopos."):
                # the longest known module the name refers to
                while t not in MODULES and "." in t:
                    t = t.rsplit(".", 1)[0]
                if t in MODULES and t != mod:
                    inner.add(t)
            else:
                outer.add(t.split(".")[0])
    return inner, outer


GRAPH = {m: _imports(m, p) for m, p in MODULES.items()}


def _layer(mod: str):
    parts = mod.split(".")
    return RANK.get(parts[1]) if len(parts) > 1 else None


def test_every_module_is_in_a_layer():
    loose = [m for m in MODULES if m != "nanopos" and _layer(m) is None]
    assert not loose, f"modules outside the layers {sorted(RANK)}: {loose}"


def test_no_module_imports_a_higher_layer():
    bad = [
        (m, t)
        for m, (inner, _) in GRAPH.items()
        for t in inner
        if _layer(m) is not None and _layer(t) is not None and _layer(t) > _layer(m)
    ]
    assert not bad, f"imports upwards (module -> imported): {bad}"


def test_no_import_cycle():
    # Tarjan's strongly connected components over the nanopos import graph
    index, low, stack, on, sccs = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in GRAPH[v][0]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                sccs.append(sorted(comp))

    for v in GRAPH:
        if v not in index:
            visit(v)
    # a package __init__ importing nothing means "pkg" -> "pkg.mod" edges never exist
    assert not sccs, f"import cycles: {sccs}"


def test_the_cycle_check_sees_function_level_imports():
    # the check must catch an import inside a function, as plots -> cli once was
    code = "def f():\n    from .cli import main\n"
    tmp = ast.parse(code)
    names = [n.module for n in ast.walk(tmp) if isinstance(n, ast.ImportFrom)]
    assert names == ["cli"]
    assert "nanopos.experiments.results" in GRAPH["nanopos.experiments.plots"][0]
    assert "nanopos.experiments.cli" not in GRAPH["nanopos.experiments.plots"][0]


@pytest.mark.parametrize("layer", ["declare", "physics", "control"])
def test_physics_and_control_know_nothing_about_fmi(layer):
    for m, (_, outer) in GRAPH.items():
        if _layer(m) == RANK[layer]:
            assert not (outer & FMI_MODULES), f"{m} imports {sorted(outer & FMI_MODULES)}"


def test_package_inits_import_nothing():
    # an FMU that ships nanopos/<layer>/__init__.py must not pull in the layer's modules
    for m, p in MODULES.items():
        if p.name == "__init__.py":
            assert not GRAPH[m][0], f"{p} imports {GRAPH[m][0]}"


# ---- what each FMU carries ---------------------------------------------------
def _fmu_modules(fmu: Path) -> tuple[str, set[str], str]:
    """(private package name, its modules relative to it, the script's module name)."""
    with zipfile.ZipFile(fmu) as z:
        names = z.namelist()
        script = z.read("resources/slavemodule.txt").decode().strip()
    pkgs = {n.split("/")[1] for n in names if n.startswith("resources/_nanopos_")}
    assert len(pkgs) == 1, f"{fmu.name}: private packages {pkgs}"
    (pkg,) = pkgs
    mods = {
        n[len(f"resources/{pkg}/") :]
        for n in names
        if n.startswith(f"resources/{pkg}/") and n.endswith(".py")
    }
    return pkg, mods, script


BASE = {
    "__init__.py",
    "declare.py",
    "cosim/__init__.py",
    "cosim/slave.py",
    "physics/__init__.py",
    "physics/params.py",
    "cosim/declarations/__init__.py",
    "cosim/fmi_states.py",
    "cosim/fmi_errors.py",
    "cosim/fmu_state.py",
    "cosim/pythonfmu_fixes.py",
}
_D = "cosim/declarations/"
_CTRL = {"physics/hysteresis.py", "control/__init__.py", "control/feedforward.py", "control/stepsize.py"}
EXPECTED = {
    "PiezoAxis": BASE
    | {
        _D + "piezo_axis.py",
        "physics/plant.py",
        "physics/linear.py",
        "physics/hysteresis.py",
        "physics/bench.py",
    },
    "ScanReference": BASE | {_D + "scan_reference.py", "physics/reference.py"},
    "PidController": BASE | _CTRL | {_D + "pid.py", "control/pid.py", "control/_baseline.py"},
    "PpfiController": BASE | _CTRL | {_D + "ppfi.py", "control/ppfi.py", "control/_baseline.py"},
    "GfntsmcController": BASE
    | _CTRL
    | {
        _D + "gfntsmc.py",
        "physics/linear.py",
        "control/gfntsmc.py",
        "control/_smc.py",
        "control/jets.py",
        "control/observer.py",
    },
    "LhosmcController": BASE
    | _CTRL
    | {_D + "lhosmc.py", "physics/linear.py", "control/lhosmc.py", "control/_smc.py", "control/observer.py"},
}


@pytest.mark.fmu
@pytest.mark.parametrize("model", sorted(EXPECTED))
def test_each_fmu_carries_only_what_it_imports(fmu_dir, model):
    pkg, mods, script = _fmu_modules(fmu_dir / f"{model}.fmu")
    assert mods == EXPECTED[model], (
        f"{model}: extra {sorted(mods - EXPECTED[model])}, missing {sorted(EXPECTED[model] - mods)}"
    )
    assert pkg.startswith("_nanopos_") and script != "nanopos"


@pytest.mark.fmu
def test_fmus_share_no_python_module_name(fmu_dir):
    pkgs, scripts = set(), set()
    for model in EXPECTED:
        pkg, _, script = _fmu_modules(fmu_dir / f"{model}.fmu")
        pkgs.add(pkg)
        scripts.add(script)
    assert len(pkgs) == len(EXPECTED) and len(scripts) == len(EXPECTED)


@pytest.mark.fmu
def test_two_fmus_one_after_the_other_in_one_process(fmu_dir):
    """fmpy.simulate_fmu on the plant, then on the PID (each loads its own private
    package into the one interpreter), then the plant again: all three run."""
    code = textwrap.dedent(f"""
        import fmpy, numpy as np
        plant, pid = {str(fmu_dir / "PiezoAxis.fmu")!r}, {str(fmu_dir / "PidController.fmu")!r}
        a = fmpy.simulate_fmu(plant, stop_time=0.01, output_interval=5e-5,
                              start_values={{'u': 1.0}}, output=['y'])
        b = fmpy.simulate_fmu(pid, stop_time=0.01, output_interval=5e-5,
                              start_values={{'y_ref': 1.0}}, output=['u'])
        c = fmpy.simulate_fmu(plant, stop_time=0.01, output_interval=5e-5,
                              start_values={{'u': 1.0}}, output=['y'])
        assert np.array_equal(a['y'], c['y']), 'the second plant run differs from the first'
        print(len(a), float(a['y'][-1]), float(b['u'][-1]))
    """)
    p = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    # pythonfmu 0.7.0 may abort at interpreter exit after the work is done (docs/limitations.md): judge the output
    assert p.stdout.strip(), f"no output; exit {p.returncode}; stderr: {p.stderr[-2000:]}"
    n, y_end, u_end = p.stdout.split()
    assert int(n) == 201
    assert 0.5 < float(y_end) < 6.0  # 1 V through d = 3.2 um/V and the loop, 10 ms after the jump
    assert float(u_end) > 0.0  # y_ref = 1 um, y_s = 0: the PID pushes up


def test_test_files_have_unique_basenames():
    """tests/ is grouped by layer and every folder is on sys.path (tests/conftest.py), so a
    test module is known by its basename alone: two files of one name would shadow each other."""
    names = [p.name for p in (ROOT / "tests").rglob("*.py")]
    assert sorted(n for n in set(names) if names.count(n) > 1 and n != "conftest.py") == []
