"""PiezoAxis.fmu: one piezo nanopositioner axis (10th order + Bouc-Wen).

Thin wrapper of :class:`nanopos.physics.plant.PiezoAxisPlant`; the equations are in
``src/nanopos/plant.py``, ``linear.py`` and ``hysteresis.py``.

Parameter ranges: besides the physical constraints, every parameter has a finite
range (``bounded``) wide enough for any real stage and narrow enough that no
valid set can overflow the model (a 1e308 mode frequency or Bouc-Wen
coefficient would give inf/NaN outputs); the Bouc-Wen coefficients must also keep
h bounded: a2 > |a3| and a1/(a2 - |a3|) <= 1e6 um.  ``eps`` must keep the plant stable:
for the reference modes and delay that is -0.1456 < eps < 42.39 (the poles of
the scaled denominator cross the imaginary axis there; ``tests/test_fmu_state.py``
finds the window again); fmi2ExitInitializationMode refuses an unstable set,
naming eps and the unstable poles.
"""

# Modules only, no class or function imported by name: pythonfmu's binary runs this
# file again at every fmi2Instantiate and leaks a little for every class it finds in
# the file's namespace (nanopos.cosim.slave._SlaveMeta); the slave must be the only one.
from nanopos.cosim import slave as _slave
from nanopos.physics import hysteresis as _hyst
from nanopos.physics import linear as _linear
from nanopos.physics import plant as _plant

_b = _slave.bounded


class PiezoAxis(_slave.NanoposSlave):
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
        self.param("eps", 0.0, "robustness test: every denominator coefficient a_k times (1 + eps); "
                   "must keep the plant stable (reference modes and delay: -0.1456 < eps < 42.39)",
                   "1", _b(-1.0, 1e3, lo_open=True))
        self.param("hysteresis", True, "Bouc-Wen hysteresis on (false: H = d*u)", kind="boolean")
        self.param("noise_std", 0.0, "white sensor noise standard deviation", "V", _b(0.0, 1e3))
        self.param("noise_seed", 0, "seed of the sensor noise generator", kind="integer",
                   check=lambda v: None if v >= 0 else "must be >= 0")
        self.param("tau", _linear.REFERENCE_DELAY, "delay approximated by a 2/2 Pade factor (0: none, "
                   "else 1e-9 ... 1e-2 s)", "s",
                   lambda v: None if v == 0.0 or 1e-9 <= v <= 1e-2 else "must be 0 or in [1e-09, 0.01]")
        for i, m in enumerate(_linear.REFERENCE_MODES, start=1):
            self.param(f"f{i}", m.f_hz, f"mode {i} natural frequency", "Hz", _b(0.0, 1e7, lo_open=True))
            self.param(f"zeta{i}", m.zeta, f"mode {i} damping ratio", "1", _b(0.0, 1e2, lo_open=True))
            self.param(f"g{i}", m.gain, f"mode {i} share of the DC gain", "1", _b(-1e3, 1e3))
        bw = _hyst.BoucWenParams()
        self.param("d", bw.d, "Bouc-Wen piezo constant", "um/V", _b(0.0, 1e3, lo_open=True))
        self.param("a1", bw.a1, "Bouc-Wen alpha_1", "um/V", _b(0.0, 1e3))
        self.param("a2", bw.a2, "Bouc-Wen alpha_2", "1/V", _b(-1e3, 1e3))
        self.param("a3", bw.a3, "Bouc-Wen alpha_3", "1/V", _b(-1e3, 1e3))
        self.param("sensor_gain", 5.0, "sensor sensitivity", "um/V", _b(1e-6, 1e6))
        self.param("u_max", 10.0, "amplifier input clamp", "V", _b(0.0, 1e4, lo_open=True))

    def build_core(self):
        # every region of the Bouc-Wen ODE dh/dv = s*a1 - (a2 +/- a3)*h contracts, toward
        # |h| <= a1/(a2 - |a3|) <= 1e6 um: h stays bounded whatever the input
        # (a2 + a3 > 0 alone lets |h| grow like exp((|a3| - a2) v) and overflow)
        if not self.a2 > abs(self.a3):
            raise ValueError(f"Bouc-Wen a2 = {self.a2!r} must exceed |a3| = {abs(self.a3)!r} "
                             f"(else h grows exponentially and overflows)")
        if self.a1 > 1e6 * (self.a2 - abs(self.a3)):
            raise ValueError(f"Bouc-Wen a1/(a2 - |a3|) = {self.a1 / (self.a2 - abs(self.a3)):g} um "
                             f"(the bound of |h|) must be <= 1e6 um")
        cls = _plant.PiezoAxisPlant
        self.core = cls.from_params(**{k: getattr(self, k) for k in cls.PARAM_DEFAULTS})
        self._copy_out()

    def _copy_out(self):
        c = self.core
        self.y_s, self.y, self.H, self.saturated = c.y_s, c.y, c.H, c.saturated

    def step_core(self, t, h):
        self.core.step(self.u, self.disturbance, h)
        self._copy_out()
