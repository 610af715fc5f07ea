"""The declaration of GfntsmcController.fmu (both kinds: the pythonfmu script
``fmus/controller/gfntsmc_fmu.py`` and the native twin ``fmus/native/GfntsmcController/``): its ports and
parameters in value-reference order, with their checks.

Imports no pythonfmu (``nanopos.declare``): the native code generator reads it as it is.
"""

from __future__ import annotations

from ... import declare as _d
from ...control import gfntsmc as _core

#: the declared checks, presets and constraints of the core (nanopos/control/gfntsmc.py),
#: which the core applies itself
CHECKS = _core.PARAM_CHECKS
CONSTRAINTS = _core.CONSTRAINTS
PRESETS = _core.PRESET_TABLES


def _s(j):
    return lambda slave: slave.core.s[j - 1] if slave.core is not None else 0.0


#: the ports and parameters, in value-reference order (the native twin is generated from them);
#: the diagnostics are read from the core only when an importer asks for them
VARIABLES = [
    *_d.controller_ports("higher derivatives taken as 0"),
    *[
        _d.Port(
            f"s{j}",
            "output",
            0.0,
            f"sliding variable s_{j} of the step (0 if j > n-1)",
            unit="1",
            getter=_s(j),
            in_core_state=True,
        )
        for j in range(1, 10)
    ],
    _d.Port(
        "ds_last",
        "output",
        0.0,
        "ds_{n-1}/dt demanded by the reaching law (Eq. 15)",
        unit="1/s",
        getter=lambda slave: slave.core.ds_last if slave.core is not None else 0.0,
        in_core_state=True,
    ),
    *_d.params_from_specs(_core.Gfntsmc, _core.PARAM_SPECS, CHECKS),
]

#: the model name (the FMU's modelIdentifier) and its modelDescription description
MODEL = "GfntsmcController"
DESCRIPTION = (
    "GFNTSMC (recursive non-singular fast terminal manifold, double-power reaching law, "
    "order n design model, Kalman phase observer, stable inversion of B) with inverse "
    "Bouc-Wen feedforward; presets tuned (0, default) and paper (1)."
)
