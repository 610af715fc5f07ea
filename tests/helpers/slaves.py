"""The slaves of the FMU scripts in this process (the same Python pythonfmu's binary calls,
without the binary): their classes loaded from the scripts, instances set up to stepping."""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
SCRIPTS = {
    "ScanReference": "fmus/reference/scan_reference_fmu.py",
    "PiezoAxis": "fmus/plant/piezo_axis_fmu.py",
    "GfntsmcController": "fmus/controller/gfntsmc_fmu.py",
    "LhosmcController": "fmus/controller/lhosmc_fmu.py",
    "PidController": "fmus/controller/pid_fmu.py",
    "PpfiController": "fmus/controller/ppfi_fmu.py",
    "FloorReference": "benchmarks/fmus/floor_reference_fmu.py",
    "FloorController": "benchmarks/fmus/floor_controller_fmu.py",
    "FloorPlant": "benchmarks/fmus/floor_plant_fmu.py",
}
_CLASSES: dict = {}


def slave_class(model: str):
    """The slave class of ``model``'s script (loaded once per process)."""
    cls = _CLASSES.get(model)
    if cls is None:
        spec = importlib.util.spec_from_file_location(f"slaves_{model}", ROOT / SCRIPTS[model])
        mod = importlib.util.module_from_spec(spec)
        sys.modules[spec.name] = mod
        spec.loader.exec_module(mod)
        cls = _CLASSES[model] = getattr(mod, model)
    return cls


def make_slave(model: str, params: dict | None = None):
    """An instance of ``model``'s slave, its parameters set, initialised: ready to step."""
    s = slave_class(model)(instance_name=f"test-{model}", resources=None, visible=False, logger=None)
    by_name = {v.name: v for v in s.vars.values()}
    s.setup_experiment(0.0, None, None)
    s.enter_initialization_mode()
    for k, v in (params or {}).items():
        var = by_name[k]
        kind = type(var).__name__
        setter = {"Real": s.set_real, "Integer": s.set_integer, "Boolean": s.set_boolean}[kind]
        setter([var.value_reference], [float(v) if kind == "Real" else v])
    s.exit_initialization_mode()
    return s
