"""Which core class stands behind each FMU (model name -> ``module:Class``).

Every class here has ``from_params(**params)`` taking exactly the parameter
names its FMU declares (missing ones take the FMU's defaults), so that an
in-process loop of the core objects and a co-simulation of the FMUs are built
from the same scenario data.
"""

from __future__ import annotations

import importlib

COMPONENTS = {
    "PiezoAxis": "nanopos.physics.plant:PiezoAxisPlant",
    "ScanReference": "nanopos.physics.reference:ScanReference",
    "GfntsmcController": "nanopos.control.gfntsmc:Gfntsmc",
    "LhosmcController": "nanopos.control.lhosmc:Lhosmc",
    "PpfiController": "nanopos.control.ppfi:PpfI",
    "PidController": "nanopos.control.pid:Pid",
}


def core_class(model_name: str):
    try:
        target = COMPONENTS[model_name]
    except KeyError:
        raise KeyError(f"unknown component {model_name!r}; known: {sorted(COMPONENTS)}") from None
    mod, cls = target.split(":")
    return getattr(importlib.import_module(mod), cls)


def make_core(model_name: str, **params):
    return core_class(model_name).from_params(**params)
