"""Property-based fuzz of random FMI 2.0 call sequences against every project FMU.

hypothesis draws lifecycles (fmi2Instantiate, usually an initialisation with a few
parameters, then up to 30 random operations: steps with good and bad times and step
sizes, inputs and parameters with special values, gets, states taken, restored,
serialised, truncated, garbled, freed, terminate, reset; fmi2FreeInstance) and
``tests/helpers/fmi_fuzz_engine.py`` judges every call by the FMU error policy.  Each FMU's
batch runs in a process of its own: a crash of the host is a failed test with the
signal, a hang a failed test at the timeout, a policy violation a failed test with
hypothesis' smallest failing lifecycle.  Seeded (``FUZZ_SEED``), 80 lifecycles
per FMU here; benchmarks/fmi_fuzz.py runs the long campaign.
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
from pathlib import Path

import build_fmus
import pytest
from fmi_fuzz_engine import FATAL, OK, Fuzzer, Raw

pytestmark = pytest.mark.fmu
MODELS = sorted(build_fmus.expected_fmus())
TESTS = Path(__file__).resolve().parents[1] / "helpers"
FUZZ_SEED = 20261215
EXAMPLES = 80  # lifecycles per FMU: 480 in all, a few seconds per FMU on this machine

CHILD = textwrap.dedent("""
    import os, sys, traceback
    sys.path.insert(0, {tests!r})
    from hypothesis import HealthCheck, given, seed, settings, strategies as st
    from fmi_fuzz_engine import OPS, SPECIAL, Fuzzer
    from nanopos.cosim.fmi_host import extracted

    path, n, sd = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    md, _ = extracted(path)
    fz = Fuzzer({{md.coSimulation.modelIdentifier: path}})
    values = st.one_of(st.sampled_from(SPECIAL), st.floats(allow_nan=True, allow_infinity=True),
                       st.floats(-20.0, 20.0))
    op = st.tuples(st.sampled_from(OPS), st.integers(0, 10**6), values, values)
    param = st.tuples(st.just("setParam"), st.integers(0, 10**6), values, values)

    @seed(sd)
    @settings(max_examples=n, deadline=None, database=None, suppress_health_check=list(HealthCheck))
    @given(st.booleans(), st.lists(param, max_size=2), st.lists(op, min_size=3, max_size=30))
    def lifecycle(init, params, ops):
        seq = []
        if init:
            seq = [("setupExperiment", 1, 0.0, 0.0), ("enter", 0, 0.0, 0.0), *params, ("exit", 0, 0.0, 0.0)]
        n0 = len(fz.violations)
        fz.run_lifecycle(0, seq + ops)
        assert not fz.violations[n0:], fz.violations[n0:]

    try:
        lifecycle()
    except BaseException:
        traceback.print_exc()
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(1)
    print(f"ok {{fz.lifecycle}} lifecycles {{fz.calls}} calls {{fz.steps}} steps", flush=True)
    os._exit(0)  # pythonfmu's binaries may abort in the exit handlers (docs/drop-in.md)
""")


@pytest.mark.parametrize("model", MODELS)
def test_random_fmi_call_sequences_follow_the_policy(fmu_dir, model, tmp_path):
    script = tmp_path / "fuzz_child.py"
    script.write_text(CHILD.format(tests=str(TESTS)))
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS.parents[1] / "src"), str(TESTS)])}
    try:
        p = subprocess.run([sys.executable, str(script), str(fmu_dir / f"{model}.fmu"), str(EXAMPLES),
                            str(FUZZ_SEED)], capture_output=True, text=True, timeout=600, env=env)
    except subprocess.TimeoutExpired as exc:
        pytest.fail(f"{model}: the fuzz batch hung (no end after 600 s): {str(exc.stdout)[-2000:]}")
    tail = (p.stdout[-3000:] + "\n" + p.stderr[-6000:]).strip()
    assert p.returncode >= 0, f"{model}: the host crashed (signal {-p.returncode}): {tail}"
    assert p.returncode == 0, f"{model}: policy violation: {tail}"
    line = [x for x in p.stdout.splitlines() if x.startswith("ok ")][-1]
    print(f"\n{model}: {line}")
    assert int(line.split()[1]) >= EXAMPLES  # the batch ran (shrinking would add more)


# ---- the oracle has teeth ------------------------------------------------------------------
def test_the_oracle_flags_a_wrong_status_and_a_missing_message(fmu_dir):
    fz = Fuzzer({"PidController": fmu_dir / "PidController.fmu"})
    raw = Raw(fmu_dir / "PidController.fmu", "oracle")
    try:
        fz.expect(("x", 0, 0.0, 0.0), FATAL, {OK}, raw, len(raw.logs), "fmi2GetReal")
        assert len(fz.violations) == 1 and "policy allows" in fz.violations[0]["why"]
        fz.expect(("x", 0, 0.0, 0.0), FATAL, {FATAL}, raw, len(raw.logs), "fmi2GetReal")
        assert len(fz.violations) == 2 and "without an error message" in fz.violations[1]["why"]
        # a real refused call, judged right: no violation
        st, _ = raw.call(raw.fmu.getReal, [0])  # before initialisation: forbidden
        fz.expect(("getReal", 0, 0.0, 0.0), st, {FATAL}, raw, 0, "fmi2GetReal")
        assert len(fz.violations) == 2
    finally:
        raw.free()


def test_the_oracle_flags_changed_outputs_after_a_restore(fmu_dir):
    """A state whose recorded outputs are wrong must be reported."""
    fz = Fuzzer({"PiezoAxis": fmu_dir / "PiezoAxis.fmu"})
    seq = [("setupExperiment", 1, 0.0, 0.0), ("enter", 0, 0.0, 0.0), ("exit", 0, 0.0, 0.0),
           ("setInput", 0, 3.0, 3.0), ("doStep", 0, 0.0, 0.0), ("getState", 0, 0.0, 0.0)]
    fz.run_lifecycle(0, seq)
    assert not fz.violations
    state, meta = fz.pool[-1]
    meta["outputs"] = [x + 1.0 for x in meta["outputs"]]  # what a broken restore would give
    meta["phase"] = "stepComplete"
    fz.run_lifecycle(0, seq[:3] + [("doStep", 0, 0.0, 0.0), ("setState", len(fz.pool) - 1, 0.0, 0.0)])
    assert any("differ from those when the state was taken" in v["why"] for v in fz.violations)
