"""No pointer is read before it is known: the handle table of the native FMUs.

Every native FMU library keeps the instances and FMU states it handed out and has not
freed (fmus/native/common/handles.c) and refuses any other pointer with fmi2Error before
reading anything at it.  The C host ``handles_harness.c`` (built with
-fsanitize=address,undefined, every native FMU rebuilt from its archive's ``sources/``
with the same flags) passes each library an instance of another native FMU, a freed
instance, a freed state, a state freed twice, a foreign 16-byte block, and more (its
header lists them), to every function that takes them, then runs four threads of
lifecycles on each library at once.  A sanitizer report aborts the host; the test wants
exit 0, no report, and every case counted.

The harness has teeth: the same host against a build whose table answers "known" for
every non-NULL pointer (the glue then reads what it is given, as before the table)
must end in a sanitizer report.
"""

from __future__ import annotations

import re
import shutil

import pytest
from native_helpers import native_fmu
from san_build import build_all, build_sanitized, guid, run_harness

MODELS = [
    "PiezoAxis",
    "ScanReference",
    "GfntsmcController",
    "LhosmcController",
    "PpfiController",
    "PidController",
]
ROUNDS = 30  # lifecycles per thread and library: 4 x 30 x 6 in all, a few seconds under ASan

# a table that knows every pointer: what the glue did before it had one
ALL_KNOWN = """
#include "handles.h"
void handle_add(HandleNode *node, HandleKind kind) { node->next = 0; node->kind = (int)kind; }
int handle_remove(const void *p, HandleKind kind) { (void)kind; return p != 0; }
int handle_known(const void *p, HandleKind kind) { (void)kind; return p != 0; }
size_t handle_count(HandleKind kind) { (void)kind; return 0; }
"""


@pytest.fixture(scope="module")
def sanitized(tmp_path_factory):
    if shutil.which("gcc") is None:
        pytest.skip("no gcc")
    tmp = tmp_path_factory.mktemp("handles")
    exe, libs = build_all([native_fmu(m) for m in MODELS], tmp)
    return exe, libs, tmp


def test_every_native_fmu_refuses_pointers_it_does_not_know_unread(sanitized):
    exe, libs, _ = sanitized
    r = run_harness(exe, libs, ROUNDS)
    out = r.stdout + r.stderr
    assert "AddressSanitizer" not in out and "runtime error" not in out, out[-6000:]
    assert r.returncode == 0, out[-6000:]
    assert [line.endswith(": ok") for line in r.stdout.splitlines()[: len(MODELS)]] == [True] * len(MODELS)
    m = re.search(r"cases (\d+) failures (\d+) outstanding (-?\d+)", r.stdout)
    assert m, r.stdout
    cases, failures, outstanding = map(int, m.groups())
    print(f"\nhandles harness: {cases} cases over {len(MODELS)} native FMUs, {failures} failures")
    # per library: 30 calls x 6 foreign instances, 5 states x 7 checks, the rest; a
    # harness that stopped early would count far fewer
    assert failures == 0 and outstanding == 0
    assert cases >= len(MODELS) * (30 * 6 + 5 * 7)


def test_the_harness_finds_reads_of_unknown_pointers(sanitized):
    """With a table that knows everything, the first freed instance is read: ASan reports
    a heap-use-after-free and the host dies (the harness is not blind)."""
    exe, libs, tmp = sanitized
    broken = (
        build_sanitized(native_fmu("PidController"), tmp / "broken", {"handles.c": ALL_KNOWN}),
        guid(native_fmu("PidController")),
    )
    r = run_harness(exe, [broken, libs[MODELS.index("ScanReference")]], rounds=1)
    assert r.returncode != 0
    report = [x for x in r.stderr.splitlines() if "ERROR: AddressSanitizer" in x]
    assert report, (r.stdout[-2000:], r.stderr[-3000:])
    print("\nbroken table: " + report[0])
