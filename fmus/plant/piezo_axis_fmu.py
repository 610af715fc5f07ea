"""PiezoAxis.fmu: one piezo nanopositioner axis (10th order + Bouc-Wen).

Thin wrapper of :class:`nanopos.physics.plant.PiezoAxisPlant`; the equations are in
``src/nanopos/plant.py``, ``linear.py`` and ``hysteresis.py``.

Parameter ranges: besides the physical constraints, every parameter of the plant model
has a finite declared range (``bounded``) wide enough for any real stage and narrow
enough that no valid set can overflow the model (a 1e308 mode frequency or Bouc-Wen
coefficient would give inf/NaN outputs); the Bouc-Wen coefficients must also keep
h bounded: a3 <= a2 (with a2 + a3 > 0) and a1/(a2 + a3) <= 1e6 um (``check_bouc_wen``, at
fmi2ExitInitializationMode; the native twin applies the same).  ``eps`` must keep the
plant stable: for the reference modes and delay that is -0.1456 < eps < 42.39 (the
poles of the scaled denominator cross the imaginary axis there;
``tests/test_fmu_state.py`` finds the window again); fmi2ExitInitializationMode
refuses an unstable set, naming eps and the unstable poles.
"""

# Modules only, no class or function imported by name: pythonfmu's binary runs this
# file again at every fmi2Instantiate and leaks a little for every class it finds in
# the file's namespace (nanopos.cosim.slave._SlaveMeta); the slave must be the only one.
from nanopos.cosim import slave as _slave
from nanopos.physics import bench as _bench
from nanopos.physics import hysteresis as _hyst
from nanopos.physics import linear as _linear
from nanopos.physics import plant as _plant

_b = _slave.bounded
#: the largest bound of |h|, a1/(a2 + a3), that check_bouc_wen accepts [um]
H_BOUND = 1e6


def _modes() -> list:
    out = []
    for i, m in enumerate(_linear.REFERENCE_MODES, start=1):
        out += [_slave.Param(f"f{i}", m.f_hz, f"mode {i} natural frequency", "Hz",
                             _b(0.0, 1e7, lo_open=True)),
                _slave.Param(f"zeta{i}", m.zeta, f"mode {i} damping ratio", "1",
                             _b(0.0, 1e2, lo_open=True)),
                _slave.Param(f"g{i}", m.gain, f"mode {i} share of the DC gain", "1", _b(-1e3, 1e3))]
    return out


def _bench_params() -> list:
    """The bench effects (physics/bench.py B1-B7); every default is "off"."""
    d = _bench.BENCH_DEFAULTS
    bits = _slave.in_range(0, 32)  # 0 = off, else the converter's resolution in bits
    return [
        _slave.Param("dac_bits", d["dac_bits"], "DAC resolution over +/-u_max (0: ideal)", check=bits,
                     kind="integer"),
        _slave.Param("adc_bits", d["adc_bits"], "ADC resolution over +/-adc_range (0: ideal)", check=bits,
                     kind="integer"),
        _slave.Param("adc_range", d["adc_range"], "ADC input range (+/-)", "V", _slave.positive),
        _slave.Param("amp_gain", d["amp_gain"], "amplifier voltage gain (stack V per input V)", "V/V",
                     _slave.positive),
        _slave.Param("amp_bw", d["amp_bw"], "amplifier small-signal bandwidth, first order (0: ideal)", "Hz",
                     _slave.nonneg),
        _slave.Param("amp_slew", d["amp_slew"], "amplifier output slew-rate limit (0: none)", "V/s",
                     _slave.nonneg),
        _slave.Param("amp_i_max", d["amp_i_max"], "amplifier output current limit (0: none)", "A",
                     _slave.nonneg),
        _slave.Param("c_stack", d["c_stack"], "piezo stack capacitance (current limit, i_amp)", "F",
                     _slave.nonneg),
        _slave.Param("creep_gain", d["creep_gain"], "creep: added share of H at t >> creep_tau (0: off)", "1",
                     _slave.nonneg),
        _slave.Param("creep_tau", d["creep_tau"], "creep time constant (0: off)", "s", _slave.nonneg),
        _slave.Param("gain_error", d["gain_error"], "DC-gain error of the stack: drive of G times "
                     "(1 + gain_error)", "1", _slave.greater(-1.0)),
        _slave.Param("sensor_bw", d["sensor_bw"], "sensor bandwidth, first order (0: ideal)", "Hz",
                     _slave.nonneg),
        _slave.Param("noise_density", d["noise_density"], "sensor noise density [um/sqrt(Hz)] over its "
                     "bandwidth (0: none; adds to noise_std)", "um/sqrt(Hz)", _slave.nonneg),
    ]


_BW = _hyst.BoucWenParams()
#: the ports and parameters, in value-reference order (the native twin is generated from them)
VARIABLES = [
    _slave.Port("u", "input", 0.0, "amplifier input voltage (held over the step)", "V"),
    _slave.Port("disturbance", "input", 0.0, "additive output disturbance (held over the step)", "um"),
    _slave.Port("y_s", "output", 0.0, "sensor voltage y/sensor_gain + noise", "V"),
    _slave.Port("y", "output", 0.0, "displacement", "um"),
    _slave.Port("H", "output", 0.0, "hysteresis output d*u - h (input of the linear part)", "um"),
    _slave.Port("saturated", "output", 0, "number of steps whose input was clamped to +/-u_max",
                kind="integer"),
    _slave.Port("v_amp", "output", 0.0, "amplifier output referred to its input (stack voltage / "
                "amp_gain); the clamped u when the amplifier model is off and another bench effect is on; "
                "0 when every bench effect is off (not computed)", "V"),
    _slave.Port("i_amp", "output", 0.0, "mean stack current over the last step, "
                "c_stack * amp_gain * dv_amp/dt "
                "(0 when c_stack = 0)", "A"),
    _slave.Port("limited", "output", 0, "number of steps in which the amplifier output moved "
                "at its slew/current "
                "limit for the whole step (slew saturation)", kind="integer"),
    _slave.Param("eps", 0.0, "robustness test: every denominator coefficient a_k times (1 + eps); "
                 "must keep the plant stable (reference modes and delay: -0.1456 < eps < 42.39)", "1",
                 _b(-1.0, 1e3, lo_open=True)),
    _slave.Param("hysteresis", True, "Bouc-Wen hysteresis on (false: H = d*u)", kind="boolean"),
    _slave.Param("noise_std", 0.0, "white sensor noise standard deviation", "V", _b(0.0, 1e3)),
    _slave.Param("noise_seed", 0, "seed of the sensor noise generator", check=_slave.at_least(0),
                 kind="integer"),
    _slave.Param("tau", _linear.REFERENCE_DELAY, "delay approximated by a 2/2 Pade factor (0: none, "
                 "else 1e-9 ... 1e-2 s)", "s", _slave.zero_or_in_range(1e-9, 1e-2)),
    *_modes(),
    _slave.Param("d", _BW.d, "Bouc-Wen piezo constant", "um/V", _b(0.0, 1e3, lo_open=True)),
    _slave.Param("a1", _BW.a1, "Bouc-Wen alpha_1", "um/V", _b(0.0, 1e3)),
    _slave.Param("a2", _BW.a2, "Bouc-Wen alpha_2 (>= a3, a2 + a3 > 0)", "1/V", _b(-1e3, 1e3)),
    _slave.Param("a3", _BW.a3, "Bouc-Wen alpha_3", "1/V", _b(-1e3, 1e3)),
    _slave.Param("sensor_gain", 5.0, "sensor sensitivity", "um/V", _b(1e-6, 1e6)),
    _slave.Param("u_max", 10.0, "amplifier input clamp", "V", _b(0.0, 1e4, lo_open=True)),
    *_bench_params(),
]


def check_bouc_wen(a1, a2, a3):
    """What is wrong with the Bouc-Wen coefficients together (None: nothing).

    Per unit of input travel v, dh/dv = s*a1 - k*h with k = a2 + a3 while the input
    drives h away from 0 and k = a2 - a3 while it drives h toward 0 (s = the sign of the
    move).  With a2 + a3 > 0 (the model's own check, in its own words) and a3 <= a2 both
    regions contract or hold |h|: |h| <= a1/(a2 + a3) whatever the input, and that bound
    must be <= H_BOUND.  With a3 > a2, |h| grows like exp((a3 - a2) v) on the way back to
    0 and overflows.  The native twin's initialisation applies the same (model.c
    check_bouc_wen)."""
    if not a2 + a3 > 0.0:
        return None  # BoucWenParams refuses it, naming a2 + a3
    if not a3 <= a2:
        return (f"parameter a3 = {a3!r} must be <= a2 = {a2!r} (Bouc-Wen: else |h| grows "
                f"exponentially on every move back toward 0 and overflows)")
    if a1 > H_BOUND * (a2 + a3):
        return (f"parameter a1 = {a1!r}: a1/(a2 + a3) = {a1 / (a2 + a3)!r} um (the bound of |h|) "
                f"must be <= {H_BOUND!r} um")
    return None


class PiezoAxis(_slave.NanoposSlave):
    description = ("One axis of a piezo-driven flexure nanopositioner: amplifier clamp, "
                   "Bouc-Wen hysteresis, 4 modes + 2/2 Pade delay (10th order), capacitive sensor.")

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        self.declare(VARIABLES)

    def build_core(self):
        why = check_bouc_wen(self.a1, self.a2, self.a3)
        if why:
            raise ValueError(why)
        cls = _plant.PiezoAxisPlant
        self.core = cls.from_params(**{k: getattr(self, k) for k in cls.PARAM_DEFAULTS})
        self._copy_out()

    def _copy_out(self):
        c = self.core
        self.y_s, self.y, self.H, self.saturated = c.y_s, c.y, c.H, c.saturated
        self.v_amp, self.i_amp, self.limited = c.v_amp, c.i_amp, c.limited

    def step_core(self, t, h):
        self.core.step(self.u, self.disturbance, h)
        self._copy_out()
