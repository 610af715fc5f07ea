"""Shared FMI plumbing for every nanopos FMU (pythonfmu, FMI 2.0 Co-Simulation).

Thin by design: a slave declares its ports and parameters with
:meth:`NanoposSlave.port` / :meth:`NanoposSlave.param`, builds its core object
in :meth:`build_core` when initialisation ends, and moves values in
:meth:`step_core`.  No physics or control maths lives here.

Error policy (pythonfmu can only return two error statuses from Python):

* **fmi2Discard** (``do_step`` returns False): a bad *input* at a step (a
  non-finite value) or a step size that is not positive and finite.  The
  state is left untouched, so the importer may fix the input and retry.
* **fmi2Fatal** (a raised exception): a bad *parameter* (non-finite, out of
  range, breaks a constraint of the control law), a fixed parameter set after
  initialisation, an unknown value reference, or an internal divergence guard.
  The instance cannot go on.

Either way a message at error level names the variable and the value.
"""

from __future__ import annotations

import copy
import ctypes
import functools
import math
import operator
import sys
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Fmi2Slave
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real

_getattr = getattr
_setattr = setattr

UNITS = {
    # name: (kg, m, s, A, K, mol, cd, rad, factor)
    "V": dict(kg=1, m=2, s=-3, A=-1),
    "um": dict(m=1, factor=1e-6),
    "um/s": dict(m=1, s=-1, factor=1e-6),
    "s": dict(s=1),
    "Hz": dict(s=-1),
    "1/s": dict(s=-1),
    "rad/s": dict(s=-1, rad=1),
    "um/V": dict(kg=-1, m=-1, s=3, A=1, factor=1e-6),
    "1/V": dict(kg=-1, m=-2, s=3, A=1),
    "V/um": dict(kg=1, m=1, s=-3, A=-1, factor=1e6),
    "V*s/um": dict(kg=1, m=1, s=-2, A=-1, factor=1e6),
    "V/(um*s)": dict(kg=1, m=1, s=-4, A=-1, factor=1e6),
    "V/V": dict(),
    "V/s": dict(kg=1, m=2, s=-4, A=-1),
    "A": dict(A=1),
    "F": dict(kg=-1, m=-2, s=4, A=2),
    "1": dict(),
}


class FmuInputError(ValueError):
    """A bad input value at a step: answered with fmi2Discard."""


class FmuFatal(ValueError):
    """Raised (after logging) to make pythonfmu answer fmi2Fatal."""


# ---- parameter checks: check(value) -> None when valid, else what is wrong ----------
# Data, not lambdas: the native twins' code generator (fmus/native/codegen.py) reads
# ``kind`` and ``args`` and the C glue applies the same test where the value is set.
class Check:
    """A declared parameter check: ``check(v)`` is None when v is valid, else what
    is wrong.  ``kind`` is one of positive, nonneg, odd, one_of, greater, at_least,
    in_range."""

    KINDS = ("positive", "nonneg", "odd", "one_of", "greater", "at_least", "in_range")

    def __init__(self, kind: str, *args):
        if kind not in self.KINDS:
            raise ValueError(f"check kind {kind!r}: must be one of {self.KINDS}")
        self.kind, self.args = kind, tuple(args)

    def __call__(self, v):
        k, a = self.kind, self.args
        if k == "positive":
            return None if v > 0 else "must be > 0"
        if k == "nonneg":
            return None if v >= 0 else "must be >= 0"
        if k == "odd":
            return None if v > 0 and v % 2 == 1 else "must be a positive odd integer"
        if k == "one_of":
            return None if v in a else f"must be one of {a}"
        if k == "greater":
            return None if v > a[0] else f"must be > {a[0]!r}"
        if k == "in_range":
            return None if a[0] <= v <= a[1] else f"must be in [{a[0]!r}, {a[1]!r}]"
        return None if v >= a[0] else f"must be >= {a[0]!r}"

    def __repr__(self):
        return f"Check({self.kind!r}{''.join(', ' + repr(x) for x in self.args)})"


positive = Check("positive")
nonneg = Check("nonneg")
odd = Check("odd")


def one_of(*vals) -> Check:
    return Check("one_of", *vals)


def greater(x) -> Check:
    return Check("greater", x)


def at_least(x) -> Check:
    return Check("at_least", x)


def in_range(lo, hi) -> Check:
    return Check("in_range", lo, hi)


# ---- the declaration of an FMU's variables, as data ------------------------------------
# One list per FMU script (module-level ``VARIABLES``): the pythonfmu slave registers it in
# this order (value references 0, 1, 2, ...) and the native twin's
# header, check table and modelDescription are generated from the same list.
class _Decl:
    # plain classes, not dataclasses: the FMU binary imports this module under a private
    # name that need not be in sys.modules, which dataclasses require
    __slots__ = ()

    def __repr__(self):
        return f"{type(self).__name__}({', '.join(f'{k}={getattr(self, k)!r}' for k in self.__slots__)})"

    def __eq__(self, other):
        return type(self) is type(other) and all(getattr(self, k) == getattr(other, k)
                                                 for k in self.__slots__)

    __hash__ = None


class Port(_Decl):
    """An input or output (outputs are initial=exact: valid at t0).  ``getter``
    (optional, ``getter(slave) -> value``) reads an output from the core instead of
    from an attribute copied at each step.  ``kind``: real or integer."""

    __slots__ = ("name", "causality", "start", "description", "unit", "kind", "getter")

    def __init__(self, name, causality, start, description, unit=None, kind="real", getter=None):
        if causality not in ("input", "output"):
            raise ValueError(f"port {name}: causality {causality!r} must be 'input' or 'output'")
        self.name, self.causality, self.start, self.description = name, causality, start, description
        self.unit, self.kind, self.getter = unit, kind, getter


class Param(_Decl):
    """A fixed parameter with an optional declared :class:`Check`; ``kind``: real,
    integer or boolean."""

    __slots__ = ("name", "start", "description", "unit", "check", "kind")

    def __init__(self, name, start, description, unit=None, check=None, kind="real"):
        self.name, self.start, self.description, self.unit = name, start, description, unit
        self.check, self.kind = check, kind


#: (startTime, stopTime, stepSize) of every FMU's DefaultExperiment
DEFAULT_EXPERIMENT = (0.0, 0.1, 5e-5)


class StatelessCore:
    """Core of an FMU whose outputs depend on its inputs and time only."""

    def get_state(self):
        return None

    def set_state(self, st):
        pass


class NanoposSlave(Fmi2Slave):
    """Base slave: declared ports/parameters, units, validation, state."""

    author = "nanopos-fmu developers"
    license = "MIT"
    version = "0.1.0"

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        t0, t1, dt = DEFAULT_EXPERIMENT
        self.default_experiment = DefaultExperiment(start_time=t0, stop_time=t1, step_size=dt)
        self._units: dict[str, str] = {}
        self._fixed: set[str] = set()
        self._checks: dict[str, object] = {}
        self._inputs: list[str] = []
        self._plain: set[str] = set()
        self._get_plans: dict = {}
        self._set_plans: dict = {}
        self._initialised = False
        self.core = None

    # ---- declarations --------------------------------------------------------
    def declare(self, variables):
        """Register every Port and Param of ``variables`` in order (a script's
        ``VARIABLES``; call it from the FMU class's own ``__init__``: pythonfmu 0.7.0's
        binary crashes at the second fmi2Instantiate of a class that inherits the
        registering ``__init__``)."""
        for v in variables:
            if isinstance(v, Port):
                getter = functools.partial(v.getter, self) if v.getter is not None else None
                self.port(v.name, v.causality, v.start, v.description, v.unit, v.kind, getter)
            elif isinstance(v, Param):
                self.param(v.name, v.start, v.description, v.unit, v.check, v.kind)
            else:
                raise TypeError(f"{v!r} is neither a Port nor a Param")

    def _register(self, var, unit, getter=None):
        # C-level bound accessors (faster than pythonfmu's default lambdas)
        var.getter = getter or functools.partial(_getattr, self, var.name)
        if getter is None:
            self._plain.add(var.name)  # a plain attribute: read/written directly
        self.register_variable(var)
        self._get_plans.clear()  # accessor plans of the hot path, rebuilt on first use
        self._set_plans.clear()
        if unit:
            if unit not in UNITS:
                raise KeyError(f"unit {unit!r} is not in UNITS")
            self._units[var.name] = unit

    def port(self, name, causality, start, description, unit=None, kind="real", getter=None):
        """Declare an input or output (outputs are initial=exact: valid at t0).

        ``getter`` (optional, no arguments) reads an output straight from the
        core instead of from an attribute copied at each step.
        """
        setattr(self, name, start)
        cz = Fmi2Causality.input if causality == "input" else Fmi2Causality.output
        extra = {}
        if cz == Fmi2Causality.output:
            extra["initial"] = Fmi2Initial.exact
        if kind == "real":
            var = Real(name, causality=cz, variability=Fmi2Variability.continuous,
                       description=description, start=start, **extra)
        elif kind == "integer":
            var = Integer(name, causality=cz, variability=Fmi2Variability.discrete,
                          description=description, start=start, **extra)
        else:
            raise ValueError(f"port kind {kind!r}")
        if cz == Fmi2Causality.input:
            self._inputs.append(name)
            var.setter = self._input_setter(name)
        self._register(var, unit, getter)

    def _input_setter(self, name):
        # checked at the step: a bad input gives fmi2Discard
        return functools.partial(_setattr, self, name)

    def param(self, name, start, description, unit=None, check=None, kind="real"):
        """Declare a fixed parameter with an optional check(value) -> error text."""
        setattr(self, name, start)
        if kind == "real":
            var = Real(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                       description=description, start=start)
        elif kind == "integer":
            var = Integer(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                          description=description, start=start)
        elif kind == "boolean":
            var = Boolean(name, causality=Fmi2Causality.parameter, variability=Fmi2Variability.fixed,
                          description=description, start=start)
        else:
            raise ValueError(f"param kind {kind!r}")
        self._fixed.add(name)
        self._checks[name] = check
        var.setter = self._param_setter(name, kind)
        self._register(var, unit)

    def _param_setter(self, name, kind):
        def setter(v):
            if self._initialised:
                self.fail(f"parameter {name} is fixed: cannot set it to {v!r} after initialisation")
            if kind == "real" and not math.isfinite(v):
                self.fail(f"parameter {name} = {v!r} is not finite")
            check = self._checks.get(name)
            if check is not None:
                msg = check(v)
                if msg:
                    self.fail(f"parameter {name} = {v!r}: {msg}")
            setattr(self, name, v)
        return setter

    # ---- errors --------------------------------------------------------------
    def fail(self, msg: str):
        """Log at error level and raise (pythonfmu answers fmi2Fatal)."""
        self.log(f"[{self.instance_name}] {msg}", Fmi2Status.error)
        self._keep_alive_through_fatal()
        raise FmuFatal(msg)

    def _keep_alive_through_fatal(self):
        """Work around a reference-count bug of pythonfmu 0.7.0's binary.

        When a Python exception reaches it, the binary releases its references to
        the slave instance, the slave class and the log queue, and releases them
        again when the instance is freed.  Without one extra reference each, the
        objects are freed while still in use and the host process crashes later
        (in the garbage collector).  The cost is one leaked instance per fatal
        error, which ends that instance anyway.
        """
        for obj in (self, type(self), self.log_queue):
            ctypes.pythonapi.Py_IncRef(ctypes.py_object(obj))

    def _guard(self, what, fn):
        """Run fn; any exception other than our own becomes a logged fatal error."""
        try:
            return fn()
        except FmuFatal:
            raise
        except Exception as exc:  # noqa: BLE001
            self.fail(f"{what}: {type(exc).__name__}: {exc}")

    def _vars_for(self, vrs):
        for vr in vrs:
            if vr not in self.vars:
                self.fail(f"unknown value reference {vr}")

    # fmi2GetReal / fmi2SetReal run several times per step, always with the same value
    # references: each distinct tuple of references gets a plan (a list of bound
    # accessors) the first time, validated then; later calls only look the plan up.
    def _plan(self, kind, key):
        """Validate one tuple of value references and build the function that
        serves it: ``get() -> list`` or ``set(values)``."""
        settable = (Fmi2Causality.input, Fmi2Causality.parameter)
        vars_ = []
        for vr in key:
            var = self.vars.get(vr)
            if var is None:
                self.fail(f"unknown value reference {vr}")
            if not isinstance(var, Real):
                self.fail(f"fmi2{kind}Real: value reference {vr} ({var.name}) is not a Real variable")
            if kind == "Set" and (var.causality not in settable or var.setter is None):
                self.fail(f"fmi2SetReal: {var.name} (value reference {vr}) is not settable "
                          f"(causality {var.causality.name})")
            vars_.append(var)
        names = tuple(v.name for v in vars_)
        plain = all(n in self._plain for n in names)
        if kind == "Get":
            if plain and len(names) == 1:
                one = operator.attrgetter(names[0])
                fn = lambda: [one(self)]  # noqa: E731
            elif plain:
                many = operator.attrgetter(*names)
                fn = lambda: list(many(self))  # noqa: E731
            else:
                getters = [v.getter for v in vars_]
                fn = lambda: [g() for g in getters]  # noqa: E731
            self._get_plans[key] = fn
        else:
            if all(v.causality == Fmi2Causality.input for v in vars_) and plain:
                update = self.__dict__.update  # inputs are plain attributes, checked at the step
                fn = lambda values: update(zip(names, values, strict=True))  # noqa: E731
            else:
                setters = [v.setter for v in vars_]

                def fn(values):
                    for setter, v in zip(setters, values, strict=True):
                        setter(v)
            self._set_plans[key] = fn
        return fn

    def set_real(self, vrs, values):
        key = tuple(vrs)
        fn = self._set_plans.get(key) or self._plan("Set", key)
        try:
            fn(values)
        except FmuFatal:
            raise
        except Exception as exc:  # noqa: BLE001 - a setter that breaks
            self.fail(f"fmi2SetReal({list(vrs)}): {type(exc).__name__}: {exc}")

    def get_real(self, vrs):
        key = tuple(vrs)
        fn = self._get_plans.get(key) or self._plan("Get", key)
        try:
            return fn()
        except Exception as exc:  # noqa: BLE001
            self.fail(f"fmi2GetReal({list(vrs)}): {type(exc).__name__}: {exc}")

    def set_integer(self, vrs, values):
        self._vars_for(vrs)
        self._guard("fmi2SetInteger", lambda: super(NanoposSlave, self).set_integer(vrs, values))

    def set_boolean(self, vrs, values):
        self._vars_for(vrs)
        self._guard("fmi2SetBoolean", lambda: super(NanoposSlave, self).set_boolean(vrs, values))

    def set_string(self, vrs, values):
        self._vars_for(vrs)
        self._guard("fmi2SetString", lambda: super(NanoposSlave, self).set_string(vrs, values))

    def get_integer(self, vrs):
        self._vars_for(vrs)
        return self._guard("fmi2GetInteger", lambda: super(NanoposSlave, self).get_integer(vrs))

    def get_boolean(self, vrs):
        self._vars_for(vrs)
        return self._guard("fmi2GetBoolean", lambda: super(NanoposSlave, self).get_boolean(vrs))

    def get_string(self, vrs):
        self._vars_for(vrs)
        return self._guard("fmi2GetString", lambda: super(NanoposSlave, self).get_string(vrs))

    # ---- lifecycle -----------------------------------------------------------
    def build_core(self):  # pragma: no cover - abstract
        raise NotImplementedError

    def step_core(self, t: float, h: float):  # pragma: no cover - abstract
        raise NotImplementedError

    def exit_initialization_mode(self):
        try:
            self.build_core()
        except FmuFatal:
            raise
        except Exception as exc:  # noqa: BLE001 - every failure must go through fail()
            self.fail(f"invalid parameters: {exc}")
        self._initialised = True

    def do_step(self, current_time, step_size):
        if not 0.0 < step_size < math.inf:  # also false for NaN
            self.log(f"[{self.instance_name}] step size = {step_size!r} s must be finite and > 0",
                     Fmi2Status.error)
            return False
        isfinite = math.isfinite
        for name in self._inputs:
            v = _getattr(self, name)
            if not isfinite(v):
                self.log(f"[{self.instance_name}] input {name} = {v!r} is not finite "
                         f"(t = {current_time!r} s)", Fmi2Status.error)
                return False
        if self.core is None:
            self.fail("do_step before initialisation")
        try:
            self.step_core(current_time, step_size)
        except FmuInputError as exc:
            self.log(f"[{self.instance_name}] {exc} (t = {current_time!r} s)", Fmi2Status.error)
            return False
        except FmuFatal:
            raise
        except Exception as exc:  # noqa: BLE001 - divergence guards, internal errors
            self.fail(f"{type(exc).__name__}: {exc} (t = {current_time!r} s)")
        return True

    # ---- FMU state: every port/parameter plus the core's internal state ------
    def core_state(self):
        return self.core.get_state() if self.core is not None else None

    def set_core_state(self, st):
        if st is not None:
            self.core.set_state(st)

    def _get_fmu_state(self):
        state = {name: getattr(self, name) for name in
                 (v.name for v in self.vars.values())}
        state["__core__"] = copy.deepcopy(self.core_state())
        state["__initialised__"] = self._initialised
        return state

    def _set_fmu_state(self, state):
        for name, value in state.items():
            if not name.startswith("__"):
                setattr(self, name, value)
        self._initialised = state["__initialised__"]
        if self._initialised and self.core is None:
            self.build_core()
        self.set_core_state(copy.deepcopy(state["__core__"]))

    # ---- model description: units ------------------------------------------
    def to_xml(self, model_options=None):
        root = super().to_xml(model_options or {})
        used = sorted(set(self._units.values()))
        if used:
            ud = Element("UnitDefinitions")
            for u in used:
                ue = SubElement(ud, "Unit", name=u)
                base = {k: str(v) for k, v in UNITS[u].items()}
                if base:
                    SubElement(ue, "BaseUnit", **base)
            idx = [i for i, c in enumerate(root) if c.tag == "CoSimulation"][0]
            root.insert(idx + 1, ud)
        mv = root.find("ModelVariables")
        for sv in mv:
            unit = self._units.get(sv.get("name"))
            if unit:
                sv.find("Real").set("unit", unit)
        return root


def controller_ports(dy_ref_use: str) -> list:
    """The ports every controller FMU has (first, so their value references are 0..3)."""
    return [Port("y_ref", "input", 0.0, "reference position at t_k", "um"),
            Port("dy_ref", "input", 0.0, f"reference velocity at t_k ({dy_ref_use})", "um/s"),
            Port("y_s", "input", 0.0, "sensor voltage at t_k", "V"),
            Port("u", "output", 0.0, "amplifier input command held over [t_k, t_k + h]", "V")]


def feedforward_model_params(d: dict) -> list:
    """The sensor gain, nominal Bouc-Wen model and clamp of the feedforward
    (defaults from the core's ``PARAM_DEFAULTS`` ``d``)."""
    return [Param("sensor_gain", d["sensor_gain"], "sensor sensitivity (y_ref [um] -> volts)", "um/V",
                  positive),
            Param("d", d["d"], "nominal Bouc-Wen d of the feedforward model", "um/V", positive),
            Param("a1", d["a1"], "nominal Bouc-Wen alpha_1 of the feedforward model", "um/V", nonneg),
            Param("a2", d["a2"], "nominal Bouc-Wen alpha_2 of the feedforward model", "1/V"),
            Param("a3", d["a3"], "nominal Bouc-Wen alpha_3 of the feedforward model", "1/V"),
            Param("u_max", d["u_max"], "amplifier clamp followed by the feedforward model", "V",
                  positive)]


def params_from_specs(core_class, specs: dict, checks: dict) -> list:
    """Every parameter of ``core_class.PARAM_DEFAULTS`` from ``specs[name] = (description,
    unit, kind)`` and ``checks[name]``."""
    out = []
    for name, default in core_class.PARAM_DEFAULTS.items():
        desc, unit, kind = specs[name]
        default = {"boolean": bool, "integer": int}.get(kind, float)(default)
        out.append(Param(name, default, desc, unit, checks.get(name), kind))
    return out


class ControllerSlave(NanoposSlave):
    """Shell shared by the controller FMUs: the common ports, parameters declared
    from the core class, the core built from them, one ``step`` per ``doStep``.

    Inputs ``y_ref`` [um], ``dy_ref`` [um/s], ``y_s`` [V] are the samples at
    ``t``; the output ``u`` [V] is the command held over ``[t, t + h]``.
    """

    core_class = None  # the controller core (``from_params``, ``step``, ``PARAM_DEFAULTS``)

    def build_core(self):
        cls = self.core_class
        self.core = cls.from_params(**{k: getattr(self, k) for k in cls.PARAM_DEFAULTS})
        self.u = 0.0

    def step_core(self, t, h):
        if h != self._step_checked:
            self._check_step(t, h)
        self.u = self.core.step(self.y_ref, self.dy_ref, self.y_s, h)

    _step_checked = None  # the last step size compared with the design step
    MAX_STEP_WARNINGS = 4  # distinct step sizes reported (then one line saying that more follow)

    def _check_step(self, t, h):
        """Warn (once per distinct step size, at most ``MAX_STEP_WARNINGS``) when ``h``
        is not the core's design step up to its relative tolerance (``h_design``,
        ``step_rtol``: nanopos.control.stepsize).  The step still runs: another rate is
        legal FMI, but it is another sampled-data controller than the designed one."""
        self._step_checked = h
        design = getattr(self.core, "h_design", None)
        rtol = getattr(self.core, "step_rtol", None)
        if design is None or rtol is None or abs(h - design) <= rtol * design:
            return
        warned = self.__dict__.setdefault("_steps_warned", [])
        if len(warned) > self.MAX_STEP_WARNINGS:  # already said that more are not reported
            return
        if any(abs(h - w) <= rtol * w for w in warned):
            return
        warned.append(h)
        if len(warned) > self.MAX_STEP_WARNINGS:
            msg = ("fmi2DoStep: further step sizes other than the design step "
                   f"{design!r} s are not reported")
        else:
            msg = (f"fmi2DoStep(t={t!r}, h={h!r}): step size h = {h!r} s ({1.0 / h:.6g} Hz) differs "
                   f"from this controller's design step {design!r} s ({1.0 / design:.6g} Hz) by "
                   f"more than {rtol:g} relative; it runs, as a controller sampled every {h!r} s "
                   f"(gains as designed for {design!r} s), which is not the designed loop. "
                   f"fmpy.simulate_fmu steps at output_interval: pass output_interval={design!r}")
        self.log(f"[{self.instance_name}] {msg}", Fmi2Status.warning)
        # pythonfmu's binary passes messages to the importer's logger only when the importer
        # instantiated with loggingOn (fmpy.simulate_fmu does not, unless debug_logging=True):
        # say it on the process's stderr too, so that a user of the defaults sees it
        err = sys.stderr
        if err is not None:
            try:
                err.write(f"{self.instance_name}: warning: {msg}\n")
                err.flush()
            except (OSError, ValueError):  # a closed or broken stream: the log above remains
                pass
