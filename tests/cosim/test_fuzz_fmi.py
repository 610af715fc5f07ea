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
        p = subprocess.run(
            [sys.executable, str(script), str(fmu_dir / f"{model}.fmu"), str(EXAMPLES), str(FUZZ_SEED)],
            capture_output=True,
            text=True,
            timeout=600,
            env=env,
        )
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
    seq = [
        ("setupExperiment", 1, 0.0, 0.0),
        ("enter", 0, 0.0, 0.0),
        ("exit", 0, 0.0, 0.0),
        ("setInput", 0, 3.0, 3.0),
        ("doStep", 0, 0.0, 0.0),
        ("getState", 0, 0.0, 0.0),
    ]
    fz.run_lifecycle(0, seq)
    assert not fz.violations
    state, meta = fz.pool[-1]
    meta["outputs"] = [x + 1.0 for x in meta["outputs"]]  # what a broken restore would give
    meta["phase"] = "stepComplete"
    fz.run_lifecycle(0, seq[:3] + [("doStep", 0, 0.0, 0.0), ("setState", len(fz.pool) - 1, 0.0, 0.0)])
    assert any("differ from those when the state was taken" in v["why"] for v in fz.violations)


# ---- both kinds on the same call sequences ---------------------------------------------
TWIN_LIFECYCLES = 120  # over the six FMU pairs: about 10 s on this machine
TWIN_SEED = 20261219


def test_both_kinds_answer_every_call_alike(fmu_dir):
    """The same random lifecycles (``fmi_fuzz_engine.random_lifecycle``, the long
    campaign's generator) on each pythonfmu FMU and its native twin, op by op: both judged
    by the oracle, and equal statuses for every call (fmi2Error native = fmi2Fatal
    pythonfmu; after a refusal both start again from fmi2Reset; docs/drop-in.md "One
    error table"), in a child process."""
    import build_fmus as bf

    native = bf.expected_native_fmus(fmu_dir)
    if not native:
        pytest.skip("no C compiler: native FMUs are not built")
    pairs = [str(p) for m in MODELS for p in (fmu_dir / f"{m}.fmu", native[m])]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(TESTS.parent / "src"), str(TESTS)])}
    p = subprocess.run(
        [
            sys.executable,
            str(TESTS / "fmi_fuzz_engine.py"),
            str(TWIN_SEED),
            "0",
            str(TWIN_LIFECYCLES),
            "--twin",
            *pairs,
        ],
        capture_output=True,
        text=True,
        timeout=600,
        env=env,
    )
    assert p.returncode == 0, f"the twin host died (exit {p.returncode}): {p.stderr[-4000:]}"
    viol = [x for x in p.stdout.splitlines() if x.startswith("violation ")]
    assert not viol, "\n".join(v[:1500] for v in viol[:10])
    twin = next(x for x in p.stdout.splitlines() if x.startswith("twin ")).split(maxsplit=3)
    compared, documented = int(twin[1]), int(twin[2])
    print(
        f"\ntwin: {TWIN_LIFECYCLES} lifecycles, {compared} calls compared, {documented} documented "
        f"differences (class-level serialisation), known edges {twin[3]}"
    )
    assert compared >= 3 * TWIN_LIFECYCLES  # the lifecycles did run: most reach stepping


def test_the_twin_comparison_flags_a_status_that_differs(fmu_dir, monkeypatch):
    """A native twin answering fmi2Error where pythonfmu answers fmi2Discard (as the
    native glue did for a bad communication point before the error table) is reported."""
    import build_fmus as bf
    import fmi_fuzz_engine as fe

    native = bf.expected_native_fmus(fmu_dir)
    if not native:
        pytest.skip("no C compiler: native FMUs are not built")
    call = fe.Raw.call

    def old_glue(self, fn, *args):
        st, res = call(self, fn, *args)
        return (fe.ERROR if self.native and st == fe.DISCARD else st), res

    monkeypatch.setattr(fe.Raw, "call", old_glue)
    tw = fe.Twin({"PidController": (fmu_dir / "PidController.fmu", native["PidController"])})
    seq = [
        ("setupExperiment", 1, 0.0, 0.0),
        ("enter", 0, 0.0, 0.0),
        ("exit", 0, 0.0, 0.0),
        ("doStep", 0, 0.0, 0.0),
        ("doStep", 9, 0.0, 0.0),
    ]  # mode 9: a skipped stretch
    tw.run_lifecycle(0, seq)
    assert [d["why"] for d in tw.differences] == ["pythonfmu answered 2, native 3"]
