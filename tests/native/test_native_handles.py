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

import os
import re
import shutil
import subprocess
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from xml.etree import ElementTree as ET

import pytest
from native_helpers import native_fmu

ROOT = Path(__file__).resolve().parents[2]
HARNESS = Path(__file__).resolve().parent / "handles_harness.c"
COMMON = ROOT / "fmus" / "native" / "common"
SAN = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g", "-O1"]
MODELS = ["PiezoAxis", "ScanReference", "GfntsmcController", "LhosmcController", "PpfiController",
          "PidController"]
ROUNDS = 30  # lifecycles per thread and library: 4 x 30 x 6 in all, a few seconds under ASan

# a table that knows every pointer: what the glue did before it had one
ALL_KNOWN = """
#include "handles.h"
void handle_add(HandleNode *node, HandleKind kind) { node->next = 0; node->kind = (int)kind; }
int handle_remove(const void *p, HandleKind kind) { (void)kind; return p != 0; }
int handle_known(const void *p, HandleKind kind) { (void)kind; return p != 0; }
size_t handle_count(HandleKind kind) { (void)kind; return 0; }
"""


def guid(fmu: Path) -> str:
    with zipfile.ZipFile(fmu) as z:
        return ET.fromstring(z.read("modelDescription.xml")).get("guid")


def _cc(args: list[str]) -> None:
    r = subprocess.run(["gcc", *args], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr[-4000:]


def build_harness(tmp: Path) -> Path:
    exe = tmp / "handles_harness"
    _cc(["-std=c99", "-D_POSIX_C_SOURCE=200809L", "-Wall", "-Wextra", "-Werror", *SAN, "-pthread",
         f"-I{COMMON}", str(HARNESS), "-o", str(exe), "-ldl"])
    return exe


def build_sanitized(model: str, tmp: Path, replace: dict[str, str] | None = None) -> Path:
    """The model's library compiled from its FMU archive's sources/ with the sanitizers
    (``replace``: file name -> other text, for the teeth check)."""
    d = tmp / model
    with zipfile.ZipFile(native_fmu(model)) as z:
        z.extractall(d)
    src = d / "sources"
    for name, text in (replace or {}).items():
        (src / name).write_text(text)
    so = d / f"{model}_san.so"
    _cc(["-std=c99", "-Wall", "-Wextra", "-Werror", *SAN, "-fPIC", "-shared", "-I", str(src),
         *map(str, sorted(src.glob("*.c"))), "-o", str(so), "-lm"])
    return so


def run_harness(exe: Path, libs: list[tuple[Path, str]], rounds: int = ROUNDS, timeout: float = 300):
    args = [str(exe), str(rounds)] + [x for so, g in libs for x in (str(so), g)]
    return subprocess.run(["env", "-i", *args], capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def sanitized(tmp_path_factory):
    if shutil.which("gcc") is None:
        pytest.skip("no gcc")
    tmp = tmp_path_factory.mktemp("handles")
    paths = {m: native_fmu(m) for m in MODELS}
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:  # gcc runs in parallel
        exe = pool.submit(build_harness, tmp)
        jobs = [pool.submit(build_sanitized, m, tmp) for m in MODELS]
        libs = [(j.result(), guid(paths[m])) for j, m in zip(jobs, MODELS, strict=True)]
        return exe.result(), libs, tmp


def test_every_native_fmu_refuses_pointers_it_does_not_know_unread(sanitized):
    exe, libs, _ = sanitized
    r = run_harness(exe, libs)
    out = r.stdout + r.stderr
    assert "AddressSanitizer" not in out and "runtime error" not in out, out[-6000:]
    assert r.returncode == 0, out[-6000:]
    assert [line.endswith(": ok") for line in r.stdout.splitlines()[:len(MODELS)]] == [True] * len(MODELS)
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
    broken = (build_sanitized("PidController", tmp / "broken", {"handles.c": ALL_KNOWN}),
              guid(native_fmu("PidController")))
    r = run_harness(exe, [broken, libs[MODELS.index("ScanReference")]], rounds=1)
    assert r.returncode != 0
    report = [x for x in r.stderr.splitlines() if "ERROR: AddressSanitizer" in x]
    assert report, (r.stdout[-2000:], r.stderr[-3000:])
    print("\nbroken table: " + report[0])
