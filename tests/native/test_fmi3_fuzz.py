"""The fuzz engine (tests/fmi_fuzz_engine.py, ``NativeFuzzer``) drives the FMI 3.0 twins:
random lifecycles in a child process (a crash is a dead child), every call judged by the
native FMUs' policy; and the oracle can fail (a wrong status, a missing message).
benchmarks/fmi_fuzz.py --fmi3 runs the long campaign.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "tests" / "helpers"))

import native_helpers as nh  # noqa: E402
from fmi_fuzz_engine import DISCARD, ERROR, INST, OK, NativeFuzzer, Raw3, fuzzer_for  # noqa: E402

pytestmark = pytest.mark.fmu
# the engine is a helper module: tests/ now, tests/helpers/ after the regrouping
ENGINE = next(
    p
    for p in (ROOT / "tests" / "helpers" / "fmi_fuzz_engine.py", ROOT / "tests" / "fmi_fuzz_engine.py")
    if p.exists()
)
MODELS = [
    "GfntsmcController",
    "LhosmcController",
    "PidController",
    "PiezoAxis",
    "PpfiController",
    "ScanReference",
]
SEED = 20261219
LIFECYCLES = 150  # about 3000 calls over the six FMUs, a few seconds


def fmi3_fmus() -> dict:
    nh.native_fmu("PiezoAxis")
    return {m: ROOT / "build" / "fmus" / "fmi3" / f"{m}.fmu" for m in MODELS}


def test_random_fmi3_call_sequences_follow_the_native_policy():
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT / "src"), str(ENGINE.parent)])}
    p = subprocess.run(
        [sys.executable, str(ENGINE), str(SEED), "0", str(LIFECYCLES), *map(str, fmi3_fmus().values())],
        capture_output=True,
        text=True,
        env=env,
        timeout=600,
    )
    assert p.returncode == 0, f"the child died (status {p.returncode}): {p.stderr[-3000:]}"
    lines = p.stdout.splitlines()
    violations = [x for x in lines if x.startswith("violation ")]
    assert not violations, "\n".join(violations[:5])
    done = lines[-1].split()
    assert done[0] == "done" and int(done[1]) > 10 * LIFECYCLES and int(done[2]) > 2 * LIFECYCLES, lines[-1]


def test_the_engine_takes_the_native_policy_for_fmi3_fmus():
    assert type(fuzzer_for(fmi3_fmus())) is NativeFuzzer


START = [("setupExperiment", 1, 0.0, 0.0), ("enter", 0, 0.0, 0.0), ("exit", 0, 0.0, 0.0)]


def test_the_oracle_flags_a_wrong_status():
    class Wrong(NativeFuzzer):  # believes the instance was never initialised
        def _do_step(self, raw, orc, op):
            orc.phase = INST
            super()._do_step(raw, orc, op)

    fz = Wrong({"PidController": fmi3_fmus()["PidController"]})
    fz.run_lifecycle(0, START + [("doStep", 10, 0.0, 0.0)])  # i = 10: h = 50 us
    assert [v["why"] for v in fz.violations] == [f"fmi3DoStep: status {OK}, the policy allows [{DISCARD}]"]


def test_the_oracle_flags_a_missing_message():
    class Mute(Raw3):  # an importer that loses the log messages
        def call(self, fn, *args):
            out = super().call(fn, *args)
            self.logs.clear()
            return out

    import fmi_fuzz_engine

    fz = NativeFuzzer({"PidController": fmi3_fmus()["PidController"]})
    saved = fmi_fuzz_engine.Raw3
    fmi_fuzz_engine.Raw3 = Mute
    try:
        fz.run_lifecycle(0, START + [("badVr", 1, 0.0, 0.0)])
    finally:
        fmi_fuzz_engine.Raw3 = saved
    assert [v["why"] for v in fz.violations] == [
        f"fmi3GetFloat64: status {ERROR} without a message naming the call"
    ]
