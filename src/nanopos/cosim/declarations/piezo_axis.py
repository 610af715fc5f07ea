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
from ...physics import plant as _plant

#: the declared checks and constraints of the core (nanopos/physics/plant.py), which the core
#: applies itself
CHECKS = _C = _plant.PARAM_CHECKS
CONSTRAINTS = _plant.CONSTRAINTS
H_BOUND = _plant.H_BOUND


def _modes() -> list:
    out = []
    for i, m in enumerate(_linear.REFERENCE_MODES, start=1):
        out += [
            _d.Param(f"f{i}", m.f_hz, f"mode {i} natural frequency", "Hz", _C[f"f{i}"]),
            _d.Param(f"zeta{i}", m.zeta, f"mode {i} damping ratio", "1", _C[f"zeta{i}"]),
            _d.Param(f"g{i}", m.gain, f"mode {i} share of the DC gain", "1", _C[f"g{i}"]),
        ]
    return out


def _bench_params() -> list:
    """The bench effects (physics/bench.py B1-B7); every default is "off"."""
    d = _bench.BENCH_DEFAULTS
    return [
        _d.Param(
            "dac_bits",
            d["dac_bits"],
            "DAC resolution over +/-u_max (0: ideal)",
            check=_C["dac_bits"],
            kind="integer",
        ),
        _d.Param(
            "adc_bits",
            d["adc_bits"],
            "ADC resolution over +/-adc_range (0: ideal)",
            check=_C["adc_bits"],
            kind="integer",
        ),
        _d.Param("adc_range", d["adc_range"], "ADC input range (+/-)", "V", _C["adc_range"]),
        _d.Param(
            "amp_gain", d["amp_gain"], "amplifier voltage gain (stack V per input V)", "V/V", _C["amp_gain"]
        ),
        _d.Param(
            "amp_bw",
            d["amp_bw"],
            "amplifier small-signal bandwidth, first order (0: ideal)",
            "Hz",
            _C["amp_bw"],
        ),
        _d.Param(
            "amp_slew", d["amp_slew"], "amplifier output slew-rate limit (0: none)", "V/s", _C["amp_slew"]
        ),
        _d.Param(
            "amp_i_max", d["amp_i_max"], "amplifier output current limit (0: none)", "A", _C["amp_i_max"]
        ),
        _d.Param(
            "c_stack", d["c_stack"], "piezo stack capacitance (current limit, i_amp)", "F", _C["c_stack"]
        ),
        _d.Param(
            "creep_gain",
            d["creep_gain"],
            "creep: added share of H at t >> creep_tau (0: off)",
            "1",
            _C["creep_gain"],
        ),
        _d.Param("creep_tau", d["creep_tau"], "creep time constant (0: off)", "s", _C["creep_tau"]),
        _d.Param(
            "gain_error",
            d["gain_error"],
            "DC-gain error of the stack: drive of G times (1 + gain_error)",
            "1",
            _C["gain_error"],
        ),
        _d.Param(
            "sensor_bw", d["sensor_bw"], "sensor bandwidth, first order (0: ideal)", "Hz", _C["sensor_bw"]
        ),
        _d.Param(
            "noise_density",
            d["noise_density"],
            "sensor noise density [um/sqrt(Hz)] over its bandwidth (0: none; adds to noise_std)",
            "um/sqrt(Hz)",
            _C["noise_density"],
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
        _C["eps"],
    ),
    _d.Param("hysteresis", True, "Bouc-Wen hysteresis on (false: H = d*u)", kind="boolean"),
    _d.Param("noise_std", 0.0, "white sensor noise standard deviation", "V", _C["noise_std"]),
    _d.Param("noise_seed", 0, "seed of the sensor noise generator", check=_C["noise_seed"], kind="integer"),
    _d.Param(
        "tau",
        _linear.REFERENCE_DELAY,
        "delay approximated by a 2/2 Pade factor (0: none, else 1e-9 ... 1e-2 s)",
        "s",
        _C["tau"],
    ),
    *_modes(),
    _d.Param("d", _BW.d, "Bouc-Wen piezo constant", "um/V", _C["d"]),
    _d.Param("a1", _BW.a1, "Bouc-Wen alpha_1", "um/V", _C["a1"]),
    _d.Param("a2", _BW.a2, "Bouc-Wen alpha_2 (>= a3, a2 + a3 > 0)", "1/V", _C["a2"]),
    _d.Param("a3", _BW.a3, "Bouc-Wen alpha_3", "1/V", _C["a3"]),
    _d.Param("sensor_gain", 5.0, "sensor sensitivity", "um/V", _C["sensor_gain"]),
    _d.Param("u_max", 10.0, "amplifier input clamp", "V", _C["u_max"]),
    *_bench_params(),
]


PRESETS = None


#: the model name (the FMU's modelIdentifier) and its modelDescription description
MODEL = "PiezoAxis"
DESCRIPTION = (
    "One axis of a piezo-driven flexure nanopositioner: amplifier clamp, "
    "Bouc-Wen hysteresis, 4 modes + 2/2 Pade delay (10th order), capacitive sensor."
)
