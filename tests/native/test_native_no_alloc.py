"""Real-time readiness: the native stepping loop allocates nothing.

* A C host (tests/native/step_probe.c) interposes the whole malloc family for the
  process (the dlopened FMU libraries included) and counts the FMI memory callbacks:
  for every native controller in the closed loop with the native plant and reference,
  zero allocations and zero frees while 20,000 steps run; the same counters see the
  allocations of instantiation (so they count).
* Statically: no native FMU library imports an allocator (malloc family, new); every
  byte goes through the importer's callbacks, which the C host counts.
* The case runner (nanopos.cosim.native_run) hands the FMUs counting C callbacks:
  none is called while fastloop.c steps a whole Monte-Carlo case.
"""

import sys
from pathlib import Path

import pytest

from nanopos.cosim import native_run
from nanopos.experiments.case_run import case_context, run_one
from nanopos.experiments.runner import fmu_paths
from nanopos.experiments.scenario import check_against_fmus, load_scenario

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "benchmarks"))
from step_latency import CONTROLLERS, build_probe, fmu_library, probe  # noqa: E402

ALLOCATORS = {
    "malloc",
    "calloc",
    "realloc",
    "free",
    "posix_memalign",
    "aligned_alloc",
    "memalign",
    "valloc",
    "pvalloc",
    "reallocarray",
    "strdup",
    "strndup",
    "_Znwm",
    "_Znam",
}

pytestmark = pytest.mark.fmu


@pytest.fixture(scope="module")
def native(fmu_dir):
    return {m: str(p) for m, p in fmu_paths(kind="native").items()}


@pytest.fixture(scope="module")
def exe(tmp_path_factory):
    try:
        return build_probe(tmp_path_factory.mktemp("probe"))
    except RuntimeError as exc:
        pytest.skip(str(exc))


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_no_heap_allocation_while_stepping(exe, native, controller):
    r = probe(exe, native, controller, steps=20_000, warmup=100)
    assert r["setup_allocs"] > 0  # the interposed counters do see allocations
    assert r["step_allocs"] == (0, 0, 0)
    assert r["ctrl_doStep_ns"][0] > 0


def test_no_native_library_imports_an_allocator(native):
    import shutil
    import subprocess

    if shutil.which("nm") is None:
        pytest.skip("no nm")
    for model, path in sorted(native.items()):
        _, so = fmu_library(path)
        out = subprocess.run(["nm", "-D", "--undefined-only", so], capture_output=True, text=True, check=True)
        imported = {ln.split()[-1].split("@")[0] for ln in out.stdout.splitlines() if ln.strip()}
        assert imported, model  # nm did list its imports (memcpy, sqrt, ...)
        assert not imported & ALLOCATORS, (model, sorted(imported & ALLOCATORS))


def test_case_runner_loop_allocates_nothing(native):
    sc = load_scenario(ROOT / "scenarios" / "montecarlo.toml", samples=1)
    check_against_fmus(sc, native)
    ctx = case_context(sc)
    before = native_run.alloc_counts(Path(native["PiezoAxis"]).parent)
    for case in sc.cases[::5]:  # each controller, both frequencies
        native_run.STATS["loop_allocs"] = None
        info, _ = run_one(ctx, case, native, False)
        assert info["status"] == "ok"
        assert native_run.STATS["loop_allocs"] == 0
    after = native_run.alloc_counts(Path(native["PiezoAxis"]).parent)
    assert after[0] > before[0] and after[1] > before[1]  # instantiate / free went through them
