"""Clean exits of the pythonfmu FMUs under a C host.

tests/native/c_host/pythonfmu_host.c loads libpython with RTLD_GLOBAL, dlopens one FMU's
binary, runs a lifecycle, ends it in the order of one importer (the FMU Compliance
Checker's: terminate, free, dlclose; FMI++'s: terminate without free, or the library
closed from an exit handler; ...) and leaves through exit(), so every exit handler runs.

pythonfmu 0.7.0's binary released its interpreter state twice in those handlers (the
static destructor of ``pyState``, then ``finalizePythonInterpreter`` from the library's
destructor function on the destroyed pointer: a write into a freed block), and the
process then aborted with "free(): corrupted unsorted chunks" (exit 134) for most FMUs
and orders, whichever it was depended on the heap.  ``nanopos.cosim.pythonfmu_fixes.
release_interpreter_state_first_at_exit`` makes the release happen once, first: every
run below must exit 0 without a crash message (docs/drop-in.md, "A host that is not
Python").
"""

from __future__ import annotations

import re
import shutil
import subprocess
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import build_fmus
import pytest
from test_c_host import host_env, libpython

pytestmark = pytest.mark.fmu
SRC = Path(__file__).resolve().parent / "c_host" / "pythonfmu_host.c"
#: the call orders of the host (pythonfmu_host.c) that importers use: the Compliance
#: Checker's, a host that keeps its libraries, FMI++'s two; "nofree-dlclose" and
#: "noterminate" (6 FMUs x 6 orders clean too, docs/drop-in.md) are left out for time: each
#: run is an interpreter with numpy and scipy starting up, about 1 s
ORDERS = ("fmucheck", "keep", "nofree", "atexit")
N_STEPS = 100
H = 5e-05
#: what glibc, the C++ runtime and CPython print when a process dies in its exit
CRASH = re.compile(
    r"corrupted|double free|free\(\)|malloc\(\)|munmap_chunk|Segmentation|Aborted|core dumped|"
    r"terminate called|Fatal Python error|stack smashing",
    re.IGNORECASE,
)


@pytest.fixture(scope="module")
def exit_host(tmp_path_factory, fmu_dir):
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("no gcc on this machine: the C host cannot be compiled")
    lib = libpython()
    if lib is None:
        pytest.skip("this Python has no shared libpython: no C host can load a pythonfmu FMU")
    tmp = tmp_path_factory.mktemp("pythonfmu_exit")
    exe = tmp / "pythonfmu_host"
    out = subprocess.run(
        [gcc, "-O2", "-Wall", "-Wextra", "-Werror", "-o", str(exe), str(SRC), "-ldl"],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    dirs = {}
    for model, fmu in sorted(build_fmus.expected_fmus(fmu_dir).items()):
        d = tmp / model
        with zipfile.ZipFile(fmu) as zf:
            zf.extractall(d)
        dirs[model] = d
    for model, fmu in sorted(build_fmus.expected_native_fmus(fmu_dir).items()):
        if fmu.exists():
            d = tmp / "native" / model
            with zipfile.ZipFile(fmu) as zf:
                zf.extractall(d)
            dirs[f"native/{model}"] = d
    return exe, lib, dirs


def pythonfmu_models(exit_host):
    return sorted(m for m in exit_host[2] if not m.startswith("native/"))


def run(exit_host, model, order):
    exe, lib, dirs = exit_host
    return subprocess.run(
        [str(exe), str(lib), str(dirs[model]), order, str(N_STEPS), repr(H)],
        capture_output=True,
        text=True,
        timeout=120,
        env=host_env(),
    )


def test_every_pythonfmu_fmu_exits_cleanly_in_every_call_order(exit_host):
    """12 runs, two processes at a time; every failure is listed, not only the
    first."""
    models = pythonfmu_models(exit_host)
    # every FMU in fmuCheck's order, two of them (a controller with numpy/scipy and the
    # plant) in every order: 12 runs (before the fix 28 of 36 runs of every pair aborted)
    cases = [(m, ORDERS[0]) for m in models]
    cases += [(m, o) for m in ("GfntsmcController", "PiezoAxis") for o in ORDERS[1:]]
    assert len(models) == 6  # the plant, the reference and the four controllers
    with ThreadPoolExecutor(max_workers=2) as pool:
        outs = list(pool.map(lambda c: run(exit_host, *c), cases))
    bad = []
    for (model, order), out in zip(cases, outs, strict=True):
        done = "lifecycle done" in out.stdout
        crash = [line for line in out.stderr.splitlines() if CRASH.search(line)]
        if out.returncode != 0 or not done or crash:
            tail = (crash or out.stderr.splitlines() or [""])[-1]
            bad.append(f"{model} {order}: exit {out.returncode}, lifecycle done: {done}: {tail}")
    print(f"\n{len(cases)} runs, {len(bad)} not clean")
    assert not bad, "\n".join(bad)


def test_fmipp_terminate_then_destructor_native_answers_error(exit_host):
    """FMI++'s FMUCoSimulation (FMI 2.0) ``terminate()`` terminates and frees the instance
    and keeps the pointer; its destructor then terminates and frees it again.  The native
    FMUs refuse the freed instance without reading it (fmi2Error) and the process ends
    cleanly; every other order too."""
    native = sorted(m for m in exit_host[2] if m.startswith("native/"))
    if not native:
        pytest.skip("no native FMUs built (no C compiler)")
    bad = []
    for model in native:
        for order in (*ORDERS, "nofree-dlclose", "noterminate", "fmipp"):
            out = run(exit_host, model, order)
            crash = [line for line in out.stderr.splitlines() if CRASH.search(line)]
            if out.returncode != 0 or "lifecycle done" not in out.stdout or crash:
                bad.append(f"{model} {order}: exit {out.returncode}: {(crash or [''])[-1]}")
            if order == "fmipp" and "freed instance: status 3" not in out.stdout:
                bad.append(f"{model} fmipp: the second fmi2Terminate did not answer fmi2Error")
    assert not bad, "\n".join(bad)


@pytest.mark.xfail(
    strict=True,
    reason="pythonfmu 0.7.0's fmi2Terminate reads the freed component (component->slave) "
    "before any Python runs: a host that terminates a freed instance (FMI++ after an "
    "explicit terminate()) gets a segmentation fault; docs/drop-in.md 'Process exit'",
)
def test_fmipp_terminate_then_destructor_pythonfmu(exit_host):
    out = run(exit_host, "PidController", "fmipp")
    assert out.returncode == 0, out.stderr[-300:]


def test_the_host_reports_a_refused_call(exit_host):
    """The host can fail: an unknown order is refused with status 2 (and the test above
    reads its exit status, not a constant)."""
    out = run(exit_host, "PidController", "no-such-order")
    assert out.returncode == 2 and "unknown ORDER" in out.stderr, out.stderr


def test_the_release_is_registered_once_per_loaded_binary(fmu_dir, tmp_path):
    """In this process (fmpy): the instance registered its binary's release at exit, once
    per binary; a folder whose binary this process has not loaded registers nothing."""
    import ctypes
    import os
    import sys

    from fmpy import extract, read_model_description
    from fmpy.fmi2 import FMU2Slave

    fmu = fmu_dir / "PidController.fmu"
    md = read_model_description(str(fmu))
    d = Path(extract(str(fmu), unzipdir=str(tmp_path / "pid")))
    # pythonfmu's binary (the project's front, under the model identifier, loads it)
    so = d / "binaries" / "linux64" / f"{md.coSimulation.modelIdentifier}.pythonfmu.so"
    s = FMU2Slave(
        guid=md.guid,
        unzipDirectory=str(d),
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName="exit",
    )
    s.instantiate()
    try:
        handle = ctypes.CDLL(str(so), mode=os.RTLD_NOW | os.RTLD_NOLOAD)._handle
        fixes = [
            m
            for name, m in list(sys.modules.items())
            if name.startswith("_nanopos_pid_") and name.endswith(".cosim.pythonfmu_fixes")
        ]
        assert fixes, "the FMU's private package is not imported"
        assert any(handle in f._RELEASED_AT_EXIT for f in fixes)
        f = fixes[0]
        assert f.release_interpreter_state_first_at_exit(str(d / "resources")) is False  # once
        other = tmp_path / "other"
        with zipfile.ZipFile(fmu) as zf:
            zf.extractall(other)  # the same binary, another file: not loaded here
        assert f.release_interpreter_state_first_at_exit(str(other / "resources")) is False
        assert f.release_interpreter_state_first_at_exit(None) is False
        assert f.release_interpreter_state_first_at_exit("resources") is False  # not a path
    finally:
        s.freeInstance()
