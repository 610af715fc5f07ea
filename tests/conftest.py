"""Shared fixtures: the built FMUs (rebuilt only when the sources changed)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TESTS = Path(__file__).resolve().parent
# tests/ is grouped by layer (physics, control, cosim, native, experiments, studies); the
# shared helper modules live in tests/helpers/.  Both stay importable by module name from any
# test file (``import native_helpers``, ``from test_gfntsmc import triangle``): test file
# basenames are unique across the folders.
LAYERS = ("helpers", "physics", "control", "cosim", "native", "experiments", "studies")
for _p in [ROOT, *(TESTS / name for name in LAYERS)]:
    if str(_p) not in sys.path:
        sys.path.insert(0, str(_p))

import build_fmus  # noqa: E402


@pytest.fixture(scope="session")
def fmu_dir() -> Path:
    """Folder with every project FMU, built from the current sources."""
    build_fmus.ensure_built(build_fmus.DEFAULT_DEST)
    return build_fmus.DEFAULT_DEST


# ---- leave without the C exit handlers once pytest is done ------------------------------
# pythonfmu 0.7.0's FMU binary destroys its global interpreter state twice in the process
# exit handlers (a C++ static destructor, then its destructor function
# finalizePythonInterpreter reads the freed block; see docs/drop-in.md): about one exit in
# ten then aborts ("corrupted double-linked list", exit code 134) *after* every test has
# run and the summary is printed, which would fail CI at random.  When pytest runs as the
# program and an FMU binary is loaded, end the process with the session's exit status
# without those handlers.  NANOPOS_NORMAL_EXIT=1 turns this off.
@pytest.hookimpl(trylast=True)
def pytest_sessionfinish(session, exitstatus):
    session.config._nanopos_exitstatus = int(exitstatus)


@pytest.hookimpl(trylast=True)
def pytest_unconfigure(config):
    import os

    status = getattr(config, "_nanopos_exitstatus", None)
    as_program = os.path.basename(sys.argv[0]) in ("pytest", "py.test", "__main__.py")
    if status is None or not as_program or os.environ.get("NANOPOS_NORMAL_EXIT") == "1":
        return
    try:
        loaded = "/binaries/linux64/" in Path("/proc/self/maps").read_text()
    except OSError:
        return
    if loaded:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(status)
