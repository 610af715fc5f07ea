"""The declaration of ScanReference.fmu (both kinds: the pythonfmu script
``fmus/reference/scan_reference_fmu.py`` and the native twin ``fmus/native/ScanReference/``): its ports and
parameters in value-reference order, with their checks.

Imports no pythonfmu (``nanopos.declare``): the native code generator reads it as it is.
"""

from __future__ import annotations

from ... import declare as _d
from ...physics import reference as _ref

WAVEFORMS = _ref.WAVEFORMS
_CODES = ", ".join(f"{v} {k}" for k, v in WAVEFORMS.items())
_D = _ref.ScanReference.PARAM_DEFAULTS
#: the declared checks of the core (nanopos/physics/reference.py), which the core applies itself
CHECKS = _C = _ref.PARAM_CHECKS
#: the ports and parameters, in value-reference order (the native twin is generated from them)
VARIABLES = [
    _d.Port("y_ref", "output", 0.0, "reference position", "um"),
    _d.Port("dy_ref", "output", 0.0, "reference velocity (slope of the segment starting here)", "um/s"),
    _d.Param(
        "waveform",
        _D["waveform"],
        f"waveform code: {_CODES}",
        check=_C["waveform"],
        kind="integer",
    ),
    _d.Param(
        "frequency",
        _D["frequency"],
        "fundamental frequency (at most 1 MHz)",
        "Hz",
        _C["frequency"],
    ),
    _d.Param(
        "amplitude",
        _D["amplitude"],
        "half the peak-to-peak span (at most 1e6 um)",
        "um",
        _C["amplitude"],
    ),
    _d.Param(
        "offset",
        _D["offset"],
        "constant added to the waveform (|offset| <= 1e6 um)",
        "um",
        _C["offset"],
    ),
    _d.Param("phase", _D["phase"], "phase advance [rad] (|phase| <= 1e6)", "1", _C["phase"]),
    _d.Param("steps", _D["steps"], "number of staircase levels", check=_C["steps"], kind="integer"),
    _d.Param(
        "corner_time",
        _D["corner_time"],
        "triangle only: corners rounded over this time "
        "(jerk-limited, acceleration a triangle; 0: sharp; <= 1/(2 frequency))",
        "s",
        _C["corner_time"],
    ),
]

#: the declared constraints of the core (nanopos/physics/reference.py)
CONSTRAINTS = _ref.CONSTRAINTS
PRESETS = None

#: the model name (the FMU's modelIdentifier) and its modelDescription description
MODEL = "ScanReference"
DESCRIPTION = "Scan reference for a nanopositioner axis: triangle, sine, raster staircase or ramp."
