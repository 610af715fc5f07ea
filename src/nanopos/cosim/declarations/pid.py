"""The declaration of PidController.fmu (both kinds: the pythonfmu script
``fmus/controller/pid_fmu.py`` and the native twin ``fmus/native/PidController/``): its ports and
parameters in value-reference order, with their checks.

Imports no pythonfmu (``nanopos.declare``): the native code generator reads it as it is.
"""

from __future__ import annotations

from ... import declare as _d
from ...control import pid as _core

_D = _core.Pid.PARAM_DEFAULTS
#: the declared checks of the core (nanopos/control/pid.py), which the core applies itself
CHECKS = _core.PARAM_CHECKS
_C = CHECKS
#: the ports and parameters, in value-reference order (the native twin is generated from them)
VARIABLES = [
    *_d.controller_ports("not used by the PID"),
    _d.Param("KP", _D["KP"], "proportional gain", "V/V", _C["KP"]),
    _d.Param("KI", _D["KI"], "integral gain (backward difference)", "1/s", _C["KI"]),
    _d.Param("KD", _D["KD"], "derivative gain (backward difference)", "s", _C["KD"]),
    _d.Param(
        "tau_d",
        _D["tau_d"],
        "derivative filter time constant, KD*s/(tau_d*s + 1); 0 = unfiltered, as published",
        "s",
        _C["tau_d"],
    ),
    _d.Param(
        "feedforward",
        _D["feedforward"],
        "exact inverse Bouc-Wen feedforward: command = "
        "inverse of H* = ff_scale*y_ref + d*u_fb (false: u = u_fb, as published)",
        kind="boolean",
    ),
    _d.Param("ff_scale", _D["ff_scale"], "weight of y_ref in the feedforward target H*", "1"),
    *_d.feedforward_model_params(_D),
]

#: the model name (the FMU's modelIdentifier) and its modelDescription description
MODEL = "PidController"
DESCRIPTION = (
    "PID baseline (paper Sec. 4.2) on the error y_ref/sensor_gain - y_s in sensor volts, "
    "backward-difference I and D, optional derivative filter and inverse Bouc-Wen "
    "feedforward."
)
