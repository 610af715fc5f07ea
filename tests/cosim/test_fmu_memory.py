"""Memory per fmi2Instantiate / fmi2FreeInstance cycle stays under 1 kB for every FMU.

Before: 7-16 kB per cycle (pythonfmu 0.7.0's binary executes the FMU script again at
every fmi2Instantiate and keeps the MRO list of every class in its namespace: a new
slave class per instance; ``nanopos.cosim.slave._SlaveMeta``).  Measured in a process
of its own per FMU by benchmarks/fmu_memory.py's child (every tenth cycle a full life):
the Python heap growth under ``tracemalloc`` (exact, byte for byte) must stay below
1024 B per cycle; what remains (about 0.85 kB) is the binary's own (the reprs of the
MRO, docs/drop-in.md).  The resident set is checked with a looser bound, 4 kB per
cycle: it moves by whole pages and allocator arenas (128 kB and more), i.e. by up to a
few hundred bytes per cycle over a few hundred cycles, without any leak.
``python benchmarks/fmu_memory.py`` prints the figures over 10,000 cycles.
"""

from __future__ import annotations

import sys
from pathlib import Path

import build_fmus
import pytest

sys.path.insert(0, str(Path(__file__).resolve().parents[2] / "benchmarks"))
import fmu_memory  # noqa: E402

pytestmark = pytest.mark.fmu
MODELS = sorted(build_fmus.expected_fmus())


@pytest.mark.parametrize("model", MODELS)
def test_instantiate_free_cycle_keeps_under_1_kb(fmu_dir, model):
    r = fmu_memory.measure(fmu_dir / f"{model}.fmu", n=400, n_traced=300, timeout=600)
    assert "error" not in r, r
    traced = r["traced_bytes"] / r["n_traced"]
    rss = r["rss_kb"] * 1024 / r["n"]
    print(
        f"\n{model}: traced {traced:.0f} B/cycle ({r['traced_blocks'] / r['n_traced']:.1f} blocks), "
        f"RSS {rss:.0f} B/cycle"
    )
    assert traced < 1024, r
    assert rss < 4096, r


def test_a_script_importing_a_slave_class_by_name_still_instantiates(tmp_path):
    """The benchmark's floor FMUs import NanoposSlave by name: findClass then sees two
    slave classes and must still pick the FMU's own, at every fmi2Instantiate."""
    from nanopos.cosim.fmi_host import FmuInstance

    root = Path(__file__).resolve().parents[2]
    script = root / "benchmarks" / "fmus" / "floor_reference_fmu.py"
    assert "import NanoposSlave" in script.read_text()
    (fmu,) = build_fmus.build_all(tmp_path, scripts=[script], quiet=True)
    for i in range(3):
        with FmuInstance(fmu, f"floor{i}") as f:
            f.do_step(0.0, 5e-5)
            assert f.get("y_ref") == 0.0
