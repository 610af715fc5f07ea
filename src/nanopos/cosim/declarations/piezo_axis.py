"""The declaration of PiezoAxis.fmu (both kinds: the pythonfmu script
``fmus/plant/piezo_axis_fmu.py`` and the native twin ``fmus/native/PiezoAxis/``): its ports and
parameters in value-reference order, with their checks.

Imports no pythonfmu (``nanopos.declare``): the native code generator reads it as it is.
"""

from __future__ import annotations

from ... import declare as _d
from ...physics import bench as _bench
from ...physics import hysteresis as _hyst
from ...physics import linear as _linear

_b = _d.bounded
#: the largest bound of |h|, a1/(a2 + a3), that the Bouc-Wen constraint accepts [um]
H_BOUND = 1e6


def _modes() -> list:
    out = []
    for i, m in enumerate(_linear.REFERENCE_MODES, start=1):
        out += [
            _d.Param(f"f{i}", m.f_hz, f"mode {i} natural frequency", "Hz", _b(0.0, 1e7, lo_open=True)),
            _d.Param(f"zeta{i}", m.zeta, f"mode {i} damping ratio", "1", _b(0.0, 1e2, lo_open=True)),
            _d.Param(f"g{i}", m.gain, f"mode {i} share of the DC gain", "1", _b(-1e3, 1e3)),
        ]
    return out


def _bench_params() -> list:
    """The bench effects (physics/bench.py B1-B7); every default is "off"."""
    d = _bench.BENCH_DEFAULTS
    bits = _d.in_range(0, 32)  # 0 = off, else the converter's resolution in bits
    return [
        _d.Param(
            "dac_bits", d["dac_bits"], "DAC resolution over +/-u_max (0: ideal)", check=bits, kind="integer"
        ),
        _d.Param(
            "adc_bits",
            d["adc_bits"],
            "ADC resolution over +/-adc_range (0: ideal)",
            check=bits,
            kind="integer",
        ),
        _d.Param("adc_range", d["adc_range"], "ADC input range (+/-)", "V", _d.positive),
        _d.Param(
            "amp_gain", d["amp_gain"], "amplifier voltage gain (stack V per input V)", "V/V", _d.positive
        ),
        _d.Param(
            "amp_bw", d["amp_bw"], "amplifier small-signal bandwidth, first order (0: ideal)", "Hz", _d.nonneg
        ),
        _d.Param("amp_slew", d["amp_slew"], "amplifier output slew-rate limit (0: none)", "V/s", _d.nonneg),
        _d.Param("amp_i_max", d["amp_i_max"], "amplifier output current limit (0: none)", "A", _d.nonneg),
        _d.Param("c_stack", d["c_stack"], "piezo stack capacitance (current limit, i_amp)", "F", _d.nonneg),
        _d.Param(
            "creep_gain",
            d["creep_gain"],
            "creep: added share of H at t >> creep_tau (0: off)",
            "1",
            _d.nonneg,
        ),
        _d.Param("creep_tau", d["creep_tau"], "creep time constant (0: off)", "s", _d.nonneg),
        _d.Param(
            "gain_error",
            d["gain_error"],
            "DC-gain error of the stack: drive of G times (1 + gain_error)",
            "1",
            _d.greater(-1.0),
        ),
        _d.Param("sensor_bw", d["sensor_bw"], "sensor bandwidth, first order (0: ideal)", "Hz", _d.nonneg),
        _d.Param(
            "noise_density",
            d["noise_density"],
            "sensor noise density [um/sqrt(Hz)] over its bandwidth (0: none; adds to noise_std)",
            "um/sqrt(Hz)",
            _d.nonneg,
        ),
    ]


_BW = _hyst.BoucWenParams()
#: the ports and parameters, in value-reference order (the native twin is generated from them)
VARIABLES = [
    _d.Port("u", "input", 0.0, "amplifier input voltage (held over the step)", "V"),
    _d.Port("disturbance", "input", 0.0, "additive output disturbance (held over the step)", "um"),
    _d.Port("y_s", "output", 0.0, "sensor voltage y/sensor_gain + noise", "V"),
    _d.Port("y", "output", 0.0, "displacement", "um"),
    _d.Port("H", "output", 0.0, "hysteresis output d*u - h (input of the linear part)", "um"),
    _d.Port("saturated", "output", 0, "number of steps whose input was clamped to +/-u_max", kind="integer"),
    _d.Port(
        "v_amp",
        "output",
        0.0,
        "amplifier output referred to its input (stack voltage / "
        "amp_gain); the clamped u when the amplifier model is off and another bench effect is on; "
        "0 when every bench effect is off (not computed)",
        "V",
    ),
    _d.Port(
        "i_amp",
        "output",
        0.0,
        "mean stack current over the last step, c_stack * amp_gain * dv_amp/dt (0 when c_stack = 0)",
        "A",
    ),
    _d.Port(
        "limited",
        "output",
        0,
        "number of steps in which the amplifier output moved "
        "at its slew/current "
        "limit for the whole step (slew saturation)",
        kind="integer",
    ),
    _d.Param(
        "eps",
        0.0,
        "robustness test: every denominator coefficient a_k times (1 + eps); "
        "must keep the plant stable (reference modes and delay: -0.1456 < eps < 42.39)",
        "1",
        _b(-1.0, 1e3, lo_open=True),
    ),
    _d.Param("hysteresis", True, "Bouc-Wen hysteresis on (false: H = d*u)", kind="boolean"),
    _d.Param("noise_std", 0.0, "white sensor noise standard deviation", "V", _b(0.0, 1e3)),
    _d.Param("noise_seed", 0, "seed of the sensor noise generator", check=_d.at_least(0), kind="integer"),
    _d.Param(
        "tau",
        _linear.REFERENCE_DELAY,
        "delay approximated by a 2/2 Pade factor (0: none, else 1e-9 ... 1e-2 s)",
        "s",
        _d.zero_or_in_range(1e-9, 1e-2),
    ),
    *_modes(),
    _d.Param("d", _BW.d, "Bouc-Wen piezo constant", "um/V", _b(0.0, 1e3, lo_open=True)),
    _d.Param("a1", _BW.a1, "Bouc-Wen alpha_1", "um/V", _b(0.0, 1e3)),
    _d.Param("a2", _BW.a2, "Bouc-Wen alpha_2 (>= a3, a2 + a3 > 0)", "1/V", _b(-1e3, 1e3)),
    _d.Param("a3", _BW.a3, "Bouc-Wen alpha_3", "1/V", _b(-1e3, 1e3)),
    _d.Param("sensor_gain", 5.0, "sensor sensitivity", "um/V", _b(1e-6, 1e6)),
    _d.Param("u_max", 10.0, "amplifier input clamp", "V", _b(0.0, 1e4, lo_open=True)),
    *_bench_params(),
]


#: The Bouc-Wen coefficients together.  Per unit of input travel v, dh/dv = s*a1 - k*h
#: with k = a2 + a3 while the input drives h away from 0 and k = a2 - a3 while it drives h
#: toward 0 (s = the sign of the move).  With a2 + a3 > 0 (the model's own check, in its own
#: words: without it these do not apply) and a3 <= a2 both regions contract or hold |h|:
#: |h| <= a1/(a2 + a3) whatever the input, and that bound must be <= H_BOUND.  With a3 > a2,
#: |h| grows like exp((a3 - a2) v) on the way back to 0 and overflows.  Both FMU kinds
#: apply these at fmi2ExitInitializationMode (the native twin: generated model_constraints).
CONSTRAINTS = [
    _d.Constraint(
        "a3 <= a2",
        "parameter a3 = {a3} must be <= a2 = {a2} (Bouc-Wen: else |h| grows "
        "exponentially on every move back toward 0 and overflows)",
        when="a2 + a3 > 0",
    ),
    _d.Constraint(
        f"a1 <= {H_BOUND!r} * (a2 + a3)",
        "parameter a1 = {a1}: a1/(a2 + a3) = {a1 / (a2 + a3)} um (the bound of |h|) must be "
        f"<= {H_BOUND!r} um",
        when="a2 + a3 > 0",
    ),
]
PRESETS = None


#: the model name (the FMU's modelIdentifier) and its modelDescription description
MODEL = "PiezoAxis"
DESCRIPTION = (
    "One axis of a piezo-driven flexure nanopositioner: amplifier clamp, "
    "Bouc-Wen hysteresis, 4 modes + 2/2 Pade delay (10th order), capacitive sensor."
)
