"""PiezoAxis.fmu: one piezo nanopositioner axis (10th order + Bouc-Wen).

Thin wrapper of :class:`nanopos.physics.plant.PiezoAxisPlant`; the equations are in
``src/nanopos/plant.py``, ``linear.py`` and ``hysteresis.py``.
"""

from nanopos.cosim.slave import NanoposSlave, Param, Port, at_least, greater, nonneg, positive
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


_BW = BoucWenParams()
#: the ports and parameters, in value-reference order (the native twin is generated from them)
VARIABLES = [
    Port("u", "input", 0.0, "amplifier input voltage (held over the step)", "V"),
    Port("disturbance", "input", 0.0, "additive output disturbance (held over the step)", "um"),
    Port("y_s", "output", 0.0, "sensor voltage y/sensor_gain + noise", "V"),
    Port("y", "output", 0.0, "displacement", "um"),
    Port("H", "output", 0.0, "hysteresis output d*u - h (input of the linear part)", "um"),
    Port("saturated", "output", 0, "number of steps whose input was clamped to +/-u_max", kind="integer"),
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

    def step_core(self, t, h):
        self.core.step(self.u, self.disturbance, h)
        self._copy_out()
