"""PiezoAxis.fmu: one piezo nanopositioner axis (10th order + Bouc-Wen).

Thin wrapper of :class:`nanopos.physics.plant.PiezoAxisPlant`; the equations are in
``src/nanopos/plant.py``, ``linear.py`` and ``hysteresis.py``.
"""

from nanopos.cosim.slave import NanoposSlave, nonneg, positive
from nanopos.physics import bench as _bench
from nanopos.physics.hysteresis import BoucWenParams
from nanopos.physics.linear import REFERENCE_DELAY, REFERENCE_MODES
from nanopos.physics.plant import PiezoAxisPlant


class PiezoAxis(NanoposSlave):
    description = ("One axis of a piezo-driven flexure nanopositioner: amplifier clamp, "
                   "Bouc-Wen hysteresis, 4 modes + 2/2 Pade delay (10th order), capacitive sensor.")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.port("u", "input", 0.0, "amplifier input voltage (held over the step)", "V")
        self.port("disturbance", "input", 0.0, "additive output disturbance (held over the step)", "um")
        self.port("y_s", "output", 0.0, "sensor voltage y/sensor_gain + noise", "V")
        self.port("y", "output", 0.0, "displacement", "um")
        self.port("H", "output", 0.0, "hysteresis output d*u - h (input of the linear part)", "um")
        self.port("saturated", "output", 0, "number of steps whose input was clamped to +/-u_max",
                  kind="integer")
        self.port("v_amp", "output", 0.0, "amplifier output referred to its input (stack voltage / "
                  "amp_gain; equals the clamped u when the amplifier model is off)", "V")
        self.port("i_amp", "output", 0.0, "mean stack current over the last step, c_stack * amp_gain "
                  "* dv_amp/dt (0 when c_stack = 0)", "A")
        self.port("limited", "output", 0, "number of steps in which the amplifier output moved at "
                  "its slew/current limit for the whole step (slew saturation)", kind="integer")
        self.param("eps", 0.0, "robustness test: every denominator coefficient a_k times (1 + eps)",
                   "1", lambda v: None if v > -1 else "must be > -1")
        self.param("hysteresis", True, "Bouc-Wen hysteresis on (false: H = d*u)", kind="boolean")
        self.param("noise_std", 0.0, "white sensor noise standard deviation", "V", nonneg)
        self.param("noise_seed", 0, "seed of the sensor noise generator", kind="integer",
                   check=lambda v: None if v >= 0 else "must be >= 0")
        self.param("tau", REFERENCE_DELAY, "delay approximated by a 2/2 Pade factor (0: none)", "s",
                   nonneg)
        for i, m in enumerate(REFERENCE_MODES, start=1):
            self.param(f"f{i}", m.f_hz, f"mode {i} natural frequency", "Hz", positive)
            self.param(f"zeta{i}", m.zeta, f"mode {i} damping ratio", "1", positive)
            self.param(f"g{i}", m.gain, f"mode {i} share of the DC gain", "1")
        bw = BoucWenParams()
        self.param("d", bw.d, "Bouc-Wen piezo constant", "um/V", positive)
        self.param("a1", bw.a1, "Bouc-Wen alpha_1", "um/V", nonneg)
        self.param("a2", bw.a2, "Bouc-Wen alpha_2", "1/V")
        self.param("a3", bw.a3, "Bouc-Wen alpha_3", "1/V")
        self.param("sensor_gain", 5.0, "sensor sensitivity", "um/V", positive)
        self.param("u_max", 10.0, "amplifier input clamp", "V", positive)
        # bench effects (physics/bench.py B1-B7); every default is "off"
        d = _bench.BENCH_DEFAULTS
        bits = lambda v: None if 0 <= v <= 32 else "must be in [0, 32] (0: off)"  # noqa: E731
        self.param("dac_bits", d["dac_bits"], "DAC resolution over +/-u_max (0: ideal)",
                   kind="integer", check=bits)
        self.param("adc_bits", d["adc_bits"], "ADC resolution over +/-adc_range (0: ideal)",
                   kind="integer", check=bits)
        self.param("adc_range", d["adc_range"], "ADC input range (+/-)", "V", positive)
        self.param("amp_gain", d["amp_gain"], "amplifier voltage gain (stack V per input V)", "V/V",
                   positive)
        self.param("amp_bw", d["amp_bw"], "amplifier small-signal bandwidth, first order (0: ideal)",
                   "Hz", nonneg)
        self.param("amp_slew", d["amp_slew"], "amplifier output slew-rate limit (0: none)", "V/s",
                   nonneg)
        self.param("amp_i_max", d["amp_i_max"], "amplifier output current limit (0: none)", "A",
                   nonneg)
        self.param("c_stack", d["c_stack"], "piezo stack capacitance (current limit, i_amp)", "F",
                   nonneg)
        self.param("creep_gain", d["creep_gain"], "creep: added share of H at t >> creep_tau (0: off)",
                   "1", nonneg)
        self.param("creep_tau", d["creep_tau"], "creep time constant (0: off)", "s", nonneg)
        self.param("gain_error", d["gain_error"], "DC-gain error of the stack: drive of G times "
                   "(1 + gain_error)", "1", lambda v: None if v > -1 else "must be > -1")
        self.param("sensor_bw", d["sensor_bw"], "sensor bandwidth, first order (0: ideal)", "Hz",
                   nonneg)
        self.param("noise_density", d["noise_density"], "sensor noise density [um/sqrt(Hz)] over its "
                   "bandwidth (0: none; adds to noise_std)", None, nonneg)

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
