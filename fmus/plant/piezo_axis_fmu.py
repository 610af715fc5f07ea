"""PiezoAxis.fmu: one piezo nanopositioner axis (10th order + Bouc-Wen).

Thin wrapper of :class:`nanopos.physics.plant.PiezoAxisPlant`; the equations are in
``src/nanopos/plant.py``, ``linear.py`` and ``hysteresis.py``.
"""

from nanopos.cosim.slave import NanoposSlave, Param, Port, at_least, greater, in_range, nonneg, positive
from nanopos.physics import bench as _bench
from nanopos.physics.hysteresis import BoucWenParams
from nanopos.physics.linear import REFERENCE_DELAY, REFERENCE_MODES
from nanopos.physics.plant import PiezoAxisPlant


def _modes() -> list:
    out = []
    for i, m in enumerate(REFERENCE_MODES, start=1):
        out += [Param(f"f{i}", m.f_hz, f"mode {i} natural frequency", "Hz", positive),
                Param(f"zeta{i}", m.zeta, f"mode {i} damping ratio", "1", positive),
                Param(f"g{i}", m.gain, f"mode {i} share of the DC gain", "1")]
    return out


def _bench_params() -> list:
    """The bench effects (physics/bench.py B1-B7); every default is "off"."""
    d = _bench.BENCH_DEFAULTS
    bits = in_range(0, 32)  # 0 = off, else the converter's resolution in bits
    return [
        Param("dac_bits", d["dac_bits"], "DAC resolution over +/-u_max (0: ideal)", check=bits,
              kind="integer"),
        Param("adc_bits", d["adc_bits"], "ADC resolution over +/-adc_range (0: ideal)", check=bits,
              kind="integer"),
        Param("adc_range", d["adc_range"], "ADC input range (+/-)", "V", positive),
        Param("amp_gain", d["amp_gain"], "amplifier voltage gain (stack V per input V)", "V/V", positive),
        Param("amp_bw", d["amp_bw"], "amplifier small-signal bandwidth, first order (0: ideal)", "Hz",
              nonneg),
        Param("amp_slew", d["amp_slew"], "amplifier output slew-rate limit (0: none)", "V/s", nonneg),
        Param("amp_i_max", d["amp_i_max"], "amplifier output current limit (0: none)", "A", nonneg),
        Param("c_stack", d["c_stack"], "piezo stack capacitance (current limit, i_amp)", "F", nonneg),
        Param("creep_gain", d["creep_gain"], "creep: added share of H at t >> creep_tau (0: off)", "1",
              nonneg),
        Param("creep_tau", d["creep_tau"], "creep time constant (0: off)", "s", nonneg),
        Param("gain_error", d["gain_error"], "DC-gain error of the stack: drive of G times "
              "(1 + gain_error)", "1", greater(-1.0)),
        Param("sensor_bw", d["sensor_bw"], "sensor bandwidth, first order (0: ideal)", "Hz", nonneg),
        Param("noise_density", d["noise_density"], "sensor noise density [um/sqrt(Hz)] over its "
              "bandwidth (0: none; adds to noise_std)", None, nonneg),
    ]


_BW = BoucWenParams()
#: the ports and parameters, in value-reference order (the native twin is generated from them)
VARIABLES = [
    Port("u", "input", 0.0, "amplifier input voltage (held over the step)", "V"),
    Port("disturbance", "input", 0.0, "additive output disturbance (held over the step)", "um"),
    Port("y_s", "output", 0.0, "sensor voltage y/sensor_gain + noise", "V"),
    Port("y", "output", 0.0, "displacement", "um"),
    Port("H", "output", 0.0, "hysteresis output d*u - h (input of the linear part)", "um"),
    Port("saturated", "output", 0, "number of steps whose input was clamped to +/-u_max", kind="integer"),
    Port("v_amp", "output", 0.0, "amplifier output referred to its input (stack voltage / amp_gain); "
         "the clamped u when the amplifier model is off and another bench effect is on; 0 when every "
         "bench effect is off (not computed)", "V"),
    Port("i_amp", "output", 0.0, "mean stack current over the last step, c_stack * amp_gain * dv_amp/dt "
         "(0 when c_stack = 0)", "A"),
    Port("limited", "output", 0, "number of steps in which the amplifier output moved at its slew/current "
         "limit for the whole step (slew saturation)", kind="integer"),
    Param("eps", 0.0, "robustness test: every denominator coefficient a_k times (1 + eps)", "1",
          greater(-1.0)),
    Param("hysteresis", True, "Bouc-Wen hysteresis on (false: H = d*u)", kind="boolean"),
    Param("noise_std", 0.0, "white sensor noise standard deviation", "V", nonneg),
    Param("noise_seed", 0, "seed of the sensor noise generator", check=at_least(0), kind="integer"),
    Param("tau", REFERENCE_DELAY, "delay approximated by a 2/2 Pade factor (0: none)", "s", nonneg),
    *_modes(),
    Param("d", _BW.d, "Bouc-Wen piezo constant", "um/V", positive),
    Param("a1", _BW.a1, "Bouc-Wen alpha_1", "um/V", nonneg),
    Param("a2", _BW.a2, "Bouc-Wen alpha_2", "1/V"),
    Param("a3", _BW.a3, "Bouc-Wen alpha_3", "1/V"),
    Param("sensor_gain", 5.0, "sensor sensitivity", "um/V", positive),
    Param("u_max", 10.0, "amplifier input clamp", "V", positive),
    *_bench_params(),
]


class PiezoAxis(NanoposSlave):
    description = ("One axis of a piezo-driven flexure nanopositioner: amplifier clamp, "
                   "Bouc-Wen hysteresis, 4 modes + 2/2 Pade delay (10th order), capacitive sensor.")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare(VARIABLES)

    def build_core(self):
        self.core = PiezoAxisPlant.from_params(
            **{k: getattr(self, k) for k in PiezoAxisPlant.PARAM_DEFAULTS})
        self._copy_out()

    def _copy_out(self):
        c = self.core
        self.y_s, self.y, self.H, self.saturated = c.y_s, c.y, c.H, c.saturated
        self.v_amp, self.i_amp, self.limited = c.v_amp, c.i_amp, c.limited

    def step_core(self, t, h):
        self.core.step(self.u, self.disturbance, h)
        self._copy_out()
