"""The declaration of PpfiController.fmu (both kinds: the pythonfmu script
``fmus/controller/ppfi_fmu.py`` and the native twin ``fmus/native/PpfiController/``): its ports and
parameters in value-reference order, with their checks.

Imports no pythonfmu (``nanopos.declare``): the native code generator reads it as it is.
"""

from __future__ import annotations

from ... import declare as _d
from ...control import ppfi as _core

_D = _core.PpfI.PARAM_DEFAULTS
#: the declared checks of the core (nanopos/control/ppfi.py), which the core applies itself
CHECKS = _core.PARAM_CHECKS
_C = CHECKS
#: the ports and parameters, in value-reference order (the native twin is generated from them)
VARIABLES = [
    *_d.controller_ports("not used by PPF-I"),
    _d.Param("ppf_b0", _D["ppf_b0"], "PPF numerator b0 [1/s^2] (Eq. 25: 6.320e7)", "1/s2", _C["ppf_b0"]),
    _d.Param("ppf_a1", _D["ppf_a1"], "PPF denominator s coefficient (Eq. 25: 11740)", "1/s", _C["ppf_a1"]),
    _d.Param(
        "ppf_a0", _D["ppf_a0"], "PPF denominator constant [1/s^2] (Eq. 25: 4.855e7)", "1/s2", _C["ppf_a0"]
    ),
    _d.Param("KI", _D["KI"], "integral tracking gain (backward difference)", "1/s", _C["KI"]),
    _d.Param(
        "feedforward",
        _D["feedforward"],
        "exact inverse Bouc-Wen feedforward: command = "
        "inverse of H* = ff_scale*y_ref + d*u_fb, PPF on y_s - ppf_ref*y_ref/sensor_gain "
        "(false: the published law)",
        kind="boolean",
    ),
    _d.Param(
        "ff_scale", _D["ff_scale"], "weight of y_ref in the feedforward target H* (feedforward only)", "1"
    ),
    _d.Param(
        "ppf_ref",
        _D["ppf_ref"],
        "weight of the reference in the PPF input (feedforward only; 1: the PPF damps the error)",
        "1",
    ),
    *_d.feedforward_model_params(_D),
]

#: the model name (the FMU's modelIdentifier) and its modelDescription description
MODEL = "PpfiController"
DESCRIPTION = (
    "PPF-I baseline (paper Sec. 4.2): positive position feedback damping "
    "ppf_b0/(s^2 + ppf_a1 s + ppf_a0) (Tustin) plus integral tracking KI/s, on sensor "
    "volts; optional inverse Bouc-Wen feedforward."
)
