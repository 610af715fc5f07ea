"""The slave base split by concern (nanopos.cosim.slave and the modules it re-exports).

* The state machine is one table of allowed calls per state; read per call it gives the
  states of the FMI 2.0.4 Co-Simulation table (section 4.2.4) for the functions that reach
  Python, and state fatal allows nothing.
* The pythonfmu 0.7.0 workarounds live in one module: no other module of the slave base
  touches reference counts (ctypes) or the caller's frame.
* ``nanopos.cosim.slave`` still exports every name it exported before the split.
* The guard is written once: every FMI entry point of the slave is wrapped by it.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
COSIM = ROOT / "src" / "nanopos" / "cosim"


def test_one_table_of_allowed_calls_per_state():
    from nanopos.cosim import fmi_states as st

    assert st.CALLS[st.FATAL] == frozenset()
    expected = {  # FMI 2.0.4 Co-Simulation: the states in which each function may be called
        "fmi2SetupExperiment": (st.INSTANTIATED,),
        "fmi2EnterInitializationMode": (st.INSTANTIATED,),
        "fmi2ExitInitializationMode": (st.INIT,),
        "fmi2DoStep": (st.STEP,),
        # stepFailed (after an fmi2Discard of fmi2DoStep): terminate, get, FMU states
        "fmi2Terminate": (st.STEP, st.STEP_FAILED),
        "fmi2Get": (st.INIT, st.STEP, st.STEP_FAILED, st.TERMINATED),
        "fmi2GetFMUstate": (st.INSTANTIATED, st.INIT, st.STEP, st.STEP_FAILED, st.TERMINATED),
        "fmi2SetFMUstate": (st.INSTANTIATED, st.INIT, st.STEP, st.STEP_FAILED, st.TERMINATED),
    }
    assert st.ALLOWED == expected
    assert st.SET_PARAMETER == (st.INSTANTIATED, st.INIT)
    assert st.SET_INPUT == (st.INSTANTIATED, st.INIT, st.STEP)
    calls = set().union(*st.CALLS.values())
    assert calls == set(expected) | {st.SET_PARAMETER_CALL, st.SET_INPUT_CALL}


def _imports(path: Path) -> set[str]:
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and not node.level and node.module:
            out.add(node.module.split(".")[0])
    return out


@pytest.mark.parametrize("module", ["slave", "fmi_states", "fmi_errors", "fmu_state"])
def test_the_pythonfmu_workarounds_live_in_one_module(module):
    text = (COSIM / f"{module}.py").read_text()
    assert "ctypes" not in _imports(COSIM / f"{module}.py")
    assert "_getframe" not in text and "Py_IncRef" not in text and "Py_DecRef" not in text
    fixes = (COSIM / "pythonfmu_fixes.py").read_text()
    assert "ctypes" in _imports(COSIM / "pythonfmu_fixes.py") and "_getframe" in fixes


# the names nanopos.cosim.slave exported before the split (other modules and branches import them)
BEFORE = """ALLOWED ControllerSlave DEFAULT_EXPERIMENT FATAL FmuFatal FmuInputError INIT INSTANTIATED
NanoposSlave Param Port SET_INPUT SET_PARAMETER STEP StatelessCore TERMINATED T_RTOL UNITS Check
_CHECKERS _Decl _GET _SlaveMeta _all_finite _chain _drop_leaked_path_entry _finite_checker _getattr
_invalid_state _setattr _shape at_least bounded controller_ports feedforward_model_params
fmi_entry greater in_range nonneg odd one_of params_from_specs positive zero_or_in_range""".split()


def test_slave_still_exports_its_names():
    from nanopos.cosim import slave

    missing = [n for n in BEFORE if not hasattr(slave, n)]
    assert not missing


def test_every_fmi_entry_point_is_guarded():
    from nanopos.cosim import slave

    for name in (
        "set_real",
        "get_real",
        "do_step",
        "set_integer",
        "set_boolean",
        "set_string",
        "get_integer",
        "get_boolean",
        "get_string",
        "setup_experiment",
        "enter_initialization_mode",
        "exit_initialization_mode",
        "terminate",
        "_get_fmu_state",
        "_set_fmu_state",
    ):
        fn = getattr(slave.NanoposSlave, name)
        assert fn.__code__.co_filename.startswith("<fmi_entry "), name
        assert fn.__wrapped__.__name__ == name


def test_the_guard_benchmark_runs():
    """benchmarks/slave_guard.py (the cost of the slave base per step, this tree against a
    revision) runs and prints its ratio; a few steps only, no timing is asserted."""
    import subprocess
    import sys

    run = subprocess.run(
        [
            sys.executable,
            str(ROOT / "benchmarks" / "slave_guard.py"),
            "--rev",
            "HEAD",
            "--calls",
            "200",
            "--repeats",
            "2",
        ],
        capture_output=True,
        text=True,
        timeout=120,
        cwd=ROOT,
    )
    assert run.returncode == 0, run.stderr
    assert "ratio this / HEAD:" in run.stdout, run.stdout
