"""The declaration of LhosmcController.fmu (both kinds: the pythonfmu script
``fmus/controller/lhosmc_fmu.py`` and the native twin ``fmus/native/LhosmcController/``): its ports and
parameters in value-reference order, with their checks.

Imports no pythonfmu (``nanopos.declare``): the native code generator reads it as it is.
"""

from __future__ import annotations

from ... import declare as _d
from ...control import lhosmc as _core

#: the declared checks and constraints of the core (nanopos/control/lhosmc.py), which the
#: core applies itself
CHECKS = _core.PARAM_CHECKS
CONSTRAINTS = _core.CONSTRAINTS
PRESETS = None

#: the ports and parameters, in value-reference order (the native twin is generated from them)
VARIABLES = [
    *_d.controller_ports("higher derivatives taken as 0"),
    *_d.params_from_specs(_core.Lhosmc, _core.PARAM_SPECS, CHECKS),
]

#: the model name (the FMU's modelIdentifier) and its modelDescription description
MODEL = "LhosmcController"
DESCRIPTION = (
    "LHOSMC: linear high-order sliding surface (1 + beta s)^(n-1) e, equivalent control, "
    "boundary-layer switching, Kalman phase observer, stable inversion of B, inverse "
    "Bouc-Wen feedforward."
)
