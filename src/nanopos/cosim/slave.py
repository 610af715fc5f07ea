"""Shared FMI plumbing for every nanopos FMU (pythonfmu, FMI 2.0 Co-Simulation).

Thin by design: a slave declares its ports and parameters (a declaration of
:mod:`nanopos.cosim.declarations`, through :meth:`NanoposSlave.declare`), builds its core
object in :meth:`build_core` when initialisation ends, and moves values in
:meth:`step_core`.  No physics or control maths lives here.  One concern per module:

* :mod:`nanopos.declare` - the declaration language (ports, parameters, checks,
  constraints, presets, units);
* :mod:`nanopos.cosim.fmi_states` - the state machine, one table of allowed calls per state;
* :mod:`nanopos.cosim.fmi_errors` - the error policy and the guard of every FMI entry point
  (:func:`fmi_entry`, written once);
* :mod:`nanopos.cosim.fmu_state` - FMU states (get, set, serialise);
* :mod:`nanopos.cosim.pythonfmu_fixes` - the workarounds of pythonfmu 0.7.0's binary;
* this module - the slave base (variables, checks at fmi2Set*, lifecycle, the guarded
  step, the model description's units) and :class:`ControllerSlave`.

Every name these modules export stays importable from here.
"""

from __future__ import annotations

import functools
import itertools
import math
import operator
import sys
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Fmi2Slave
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real, String

# the declaration language (ports, parameters, checks, constraints, presets) lives in
# nanopos.declare, importable without pythonfmu; its names stay importable from here
from ..declare import (  # noqa: F401 - re-exported
    AUTHOR,
    DEFAULT_EXPERIMENT,
    LICENSE,
    UNITS,
    VERSION,
    Check,
    Constraint,
    Param,
    Port,
    Presets,
    _Decl,
    at_least,
    bounded,
    controller_ports,
    feedforward_model_params,
    first_violation,
    greater,
    in_range,
    nonneg,
    odd,
    one_of,
    param_error,
    params_from_specs,
    positive,
    zero_or_in_range,
)
from . import fmu_state as _fmu_state
from .fmi_errors import FmuFatal, FmuInputError, discard_reason, fmi_entry  # noqa: F401 - re-exported
from .fmi_states import (  # noqa: F401 - re-exported
    ALLOWED,
    CALLS,
    FATAL,
    INIT,
    INSTANTIATED,
    RUNNING,
    SET_INPUT,
    SET_PARAMETER,
    STATES,
    STEP,
    STEP_FAILED,
    T_RTOL,
    TERMINATED,
)
from .fmu_state import invalid_state as _invalid_state  # noqa: F401 - re-exported
from .fmu_state import shape as _shape  # noqa: F401 - re-exported
from .pythonfmu_fixes import SlaveMeta as _SlaveMeta
from .pythonfmu_fixes import drop_leaked_path_entry as _drop_leaked_path_entry  # noqa: F401
from .pythonfmu_fixes import (
    keep_alive_through_fatal,
    keep_one_resources_entry,
    release_interpreter_state_first_at_exit,
)

_getattr = getattr
_setattr = setattr
_GET = frozenset(ALLOWED["fmi2Get"])
_chain = itertools.chain.from_iterable


class StatelessCore:
    """Core of an FMU whose outputs depend on its inputs and time only."""

    def get_state(self):
        return None

    def set_state(self, st):
        pass

    def step_state(self):
        return ()

    def set_step_state(self, st):
        pass


def _all_finite(x) -> bool:
    """Every float in a (JSON-like) core state is finite (plain loops: it runs every step)."""
    if isinstance(x, (float, complex)):
        return x - x == 0.0  # nan for inf and nan
    if isinstance(x, dict):
        x = x.values()
    elif not isinstance(x, (list, tuple)):
        return True  # integers, strings, booleans, None
    isfinite = math.isfinite
    for v in x:
        if isinstance(v, (float, complex)):
            if v - v != 0.0:
                return False
        elif isinstance(v, (list, tuple)):
            if v and isinstance(v[0], (list, tuple)):  # e.g. complex modal states as [re, im]
                try:
                    t = sum(_chain(v))
                    if not t - t == 0.0 and not all(map(isfinite, _chain(v))):
                        return False
                    continue
                except (TypeError, OverflowError):
                    pass
            try:  # the sum is finite when every term is (and fast); else look term by term
                t = sum(v)
                if not t - t == 0.0 and not all(map(isfinite, v)):
                    return False
            except (TypeError, OverflowError):  # mixed, or integers beyond the float range
                if not _all_finite(v):
                    return False
        elif isinstance(v, dict) and not _all_finite(v):
            return False
    return True


_CHECKERS: dict = {}
_NUMBERS = (float, complex, int)  # bool is an int: a flag in a kept state adds 0 or 1
_INEXACT = (float, complex)


def _flat_numbers(st) -> bool:
    """``st`` is a tuple or list of numbers with a float (or complex) among them: the sum of
    it is finite when every number in it is (and overflows or is not finite otherwise)."""
    return (
        isinstance(st, (tuple, list))
        and all(isinstance(v, _NUMBERS) for v in st)
        and any(isinstance(v, _INEXACT) for v in st)
    )


def _summable(st) -> bool:
    """``st`` is checked through its sum: the empty tuple (nothing kept) or flat numbers."""
    return st == () or _flat_numbers(st)


def _finite_checker(st):
    """A function ``check(s) -> bool`` for states laid out like ``st``: True when the sum
    of every float in it is finite (then every float is).  One generated expression
    instead of a walk: it runs every step.  A non-finite sum (a non-finite float, or
    finite ones that overflow together) or another layout is for :func:`_all_finite`."""
    terms = []

    def walk(x, expr):
        if isinstance(x, (float, complex)):
            terms.append(expr)
        elif isinstance(x, dict):
            for k, v in x.items():
                walk(v, f"{expr}[{k!r}]")
        elif isinstance(x, (list, tuple)):
            if _flat_numbers(x):
                terms.append(f"sum({expr})")  # floats (complex: modal states), counters beside them
            elif all(isinstance(v, (list, tuple)) and all(isinstance(w, float) for w in v) for v in x):
                terms.append(f"sum(_chain({expr}))")
            else:
                for i, v in enumerate(x):
                    walk(v, f"{expr}[{i}]")
        # integers, strings, booleans, None: always finite

    walk(st, "s")
    src = "def check(s):\n    t = " + (" + ".join(terms) or "0.0") + "\n    return t - t == 0.0\n"
    fn = _CHECKERS.get(src)
    if fn is None:
        ns = {"_chain": _chain}
        exec(compile(src, "<nanopos state check>", "exec"), ns)  # noqa: S102 - our own source
        fn = _CHECKERS[src] = ns["check"]
    return fn


#: the doStep of a slave whose outputs checked at a step are plain attributes and whose
#: kept state is a flat tuple of numbers (a core's ``step_state``): the same checks, order
#: and answers as :meth:`NanoposSlave.do_step`, with the inputs, the outputs and the state
#: each checked through one sum (finite when every term is) instead of a loop, and any
#: anomaly (or a sum that overflows) handed to the general path, which looks term by term
#: and words the refusal.  Compiled once per layout of ports (:func:`_fast_step`).
_FAST_STEP = """
def do_step(self, current_time, step_size):
    d = self.__dict__
    tn = self._t_next
    x = current_time - tn
    a = tn if tn >= 0.0 else -tn
    if (
        self._phase is not STEP
        or not 0.0 < step_size < inf
        or not (x if x >= 0.0 else -x) <= T_RTOL * (step_size if step_size > a else a)
        or not (s := {inputs}) - s == 0.0
    ):
        refused = self._step_refusal(current_time, step_size)
        if refused is not None:
            return refused
    outs = ({outs})
    try:
        self.step_core(current_time, step_size)
    except FmuFatal:
        raise
    except Exception as exc:
        return self._after_step(current_time, step_size, outs, exc)
    new = self._keep()
    if self._state_check is sum:
        try:
            s = {checked}sum(new)
        except Exception:
            s = nan
        if s - s == 0.0:
            self._snap = new
            self._t_next = current_time + step_size
            return True
    return self._after_step(current_time, step_size, outs, None, new)
"""
_FAST_STEPS: dict = {}
_UNREAD = object()  # the kept state not read yet (NanoposSlave._after_step)


def _fast_step(inputs, plain_outputs, checked_plain):
    """The generated doStep (``_FAST_STEP``) for these port names, guarded by
    :func:`fmi_entry` (cached: one per layout)."""
    key = (tuple(inputs), tuple(plain_outputs), tuple(checked_plain))
    fn = _FAST_STEPS.get(key)
    if fn is None:
        src = _FAST_STEP.format(
            inputs=" + ".join(f"d[{n!r}]" for n in inputs) or "0.0",
            outs="".join(f"d[{n!r}], " for n in plain_outputs),
            checked="".join(f"d[{n!r}] + " for n in checked_plain),
        )
        ns = {"STEP": STEP, "T_RTOL": T_RTOL, "inf": math.inf, "nan": math.nan, "FmuFatal": FmuFatal}
        exec(compile(src, "<nanopos fast doStep>", "exec"), ns)  # noqa: S102 - our own source
        fn = _FAST_STEPS[key] = fmi_entry("fmi2DoStep")(ns["do_step"])
    return fn


class NanoposSlave(Fmi2Slave, metaclass=_SlaveMeta):
    """Base slave: declared ports/parameters, units, validation, state machine, state."""

    author = AUTHOR
    license = LICENSE
    version = VERSION

    def __init__(self, **kwargs):
        super().__init__(**kwargs)
        t0, t1, dt = DEFAULT_EXPERIMENT
        self.default_experiment = DefaultExperiment(start_time=t0, stop_time=t1, step_size=dt)
        self._units: dict[str, str] = {}
        self._fixed: set[str] = set()
        self._checks: dict[str, object] = {}
        self._constraints: tuple = ()  # declared constraints (nanopos.declare.Constraint)
        self._presets = None  # declared preset tables (nanopos.declare.Presets)
        self._kinds: dict[str, str] = {}
        self._inputs: list[str] = []
        self._outputs: list[str] = []
        self._checked_outputs: list[str] = []  # outputs read for the finiteness check of a step
        self._plain_outputs: list[str] = []  # outputs kept as attributes (saved for a refused step)
        self._plain: set[str] = set()
        self._get_plans: dict = {}
        self._set_plans: dict = {}
        self._phase = INSTANTIATED
        self._call = "fmi2Instantiate"  # the FMI function being answered (for messages)
        self._fatal_reason = ""
        self._describing = False  # to_xml reads the start values before any FMI call
        self._t_start = 0.0
        self._t_next = 0.0  # the communication point the next doStep must give
        self._core_params: dict | None = None  # the parameters the core was built from
        self._snap = None  # the core's state after the last step (what a refused step restores)
        self._state_check = None  # the finiteness check of that state (_finite_checker)
        self._keep = self._put = None  # read / restore that state (_bind_kept_state)
        self.core = None
        keep_one_resources_entry(kwargs.get("resources"))  # pythonfmu_fixes
        release_interpreter_state_first_at_exit(kwargs.get("resources"))  # pythonfmu_fixes

    # ---- declarations --------------------------------------------------------
    def declare(self, variables, constraints=(), presets=None):
        """Register every Port and Param of ``variables`` in order (a script's
        ``VARIABLES``; call it from the FMU class's own ``__init__``: pythonfmu 0.7.0's
        binary crashes at the second fmi2Instantiate of a class that inherits the
        registering ``__init__``), with the declared :class:`Constraint` s and
        :class:`Presets` (nanopos.declare) checked at fmi2ExitInitializationMode."""
        self._constraints = tuple(constraints)
        self._presets = presets
        for v in variables:
            if isinstance(v, Port):
                getter = functools.partial(v.getter, self) if v.getter is not None else None
                self.port(
                    v.name, v.causality, v.start, v.description, v.unit, v.kind, getter, v.in_core_state
                )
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

    def port(
        self, name, causality, start, description, unit=None, kind="real", getter=None, in_core_state=False
    ):
        """Declare an input or output (outputs are initial=exact: valid at t0).

        ``getter`` (optional, no arguments) reads an output straight from the
        core instead of from an attribute copied at each step.  ``in_core_state``:
        the value is part of the core's kept state (``step_state()``, else ``get_state()``:
        :meth:`_bind_kept_state`), whose finiteness every step checks anyway (the output
        is then not read again for that check).
        """
        setattr(self, name, start)
        cz = Fmi2Causality.input if causality == "input" else Fmi2Causality.output
        extra = {}
        if cz == Fmi2Causality.output:
            extra["initial"] = Fmi2Initial.exact
        if kind == "real":
            var = Real(
                name,
                causality=cz,
                variability=Fmi2Variability.continuous,
                description=description,
                start=start,
                **extra,
            )
        elif kind == "integer":
            var = Integer(
                name,
                causality=cz,
                variability=Fmi2Variability.discrete,
                description=description,
                start=start,
                **extra,
            )
        else:
            raise ValueError(f"port kind {kind!r}")
        if cz == Fmi2Causality.input:
            self._inputs.append(name)
            var.setter = self._input_setter(name)
        else:
            self._outputs.append(name)
            if not in_core_state:
                self._checked_outputs.append(name)
            if getter is None:
                self._plain_outputs.append(name)
        self._kinds[name] = kind
        self._register(var, unit, getter)

    def _input_setter(self, name):
        # checked at the step: a bad input gives fmi2Discard
        return functools.partial(_setattr, self, name)

    def param(self, name, start, description, unit=None, check=None, kind="real"):
        """Declare a fixed parameter with an optional check(value) -> error text."""
        setattr(self, name, start)
        if kind == "real":
            var = Real(
                name,
                causality=Fmi2Causality.parameter,
                variability=Fmi2Variability.fixed,
                description=description,
                start=start,
            )
        elif kind == "integer":
            var = Integer(
                name,
                causality=Fmi2Causality.parameter,
                variability=Fmi2Variability.fixed,
                description=description,
                start=start,
            )
        elif kind == "boolean":
            var = Boolean(
                name,
                causality=Fmi2Causality.parameter,
                variability=Fmi2Variability.fixed,
                description=description,
                start=start,
            )
        else:
            raise ValueError(f"param kind {kind!r}")
        self._fixed.add(name)
        self._checks[name] = check
        self._kinds[name] = kind
        var.setter = self._param_setter(name, kind)
        self._register(var, unit)

    def _param_error(self, name, kind, v):
        """What is wrong with value v of parameter ``name`` (None: valid)."""
        return param_error(name, v, kind, self._checks.get(name))

    def _constraint_error(self) -> str | None:
        """The first declared constraint the parameters break (after the presets), else None."""
        if not self._constraints:
            return None
        values = {n: getattr(self, n) for n in self._fixed}
        if self._presets is not None:
            values = self._presets.apply(values)
        return first_violation(self._constraints, values, self._kinds)

    def _param_setter(self, name, kind):
        def setter(v):
            if self._phase not in SET_PARAMETER:
                self.fail(
                    f"parameter {name} is fixed: cannot set it to {v!r} in state {self._phase} "
                    f"(only before fmi2ExitInitializationMode)"
                )
            msg = self._param_error(name, kind, v)
            if msg:
                self.fail(msg)
            setattr(self, name, bool(v) if kind == "boolean" else v)

        return setter

    # ---- errors --------------------------------------------------------------
    def fail(self, msg: str):
        """Log at error level, enter state fatal and raise (pythonfmu answers fmi2Fatal).

        Only the guarded path (:func:`fmi_entry`) compensates the binary's reference
        counts, once per exception that reaches it."""
        if not msg.startswith("fmi2"):  # name the call the message answers
            msg = f"{self._call}: {msg}"
        if self._phase != FATAL:
            self._fatal_reason = msg
        self._phase = FATAL
        self._error(msg)
        raise FmuFatal(msg)

    def _error(self, msg: str):
        self.log(f"[{self.instance_name}] {msg}", Fmi2Status.error)

    def _discard(self, msg: str) -> bool:
        """Log at error level and answer fmi2Discard (do_step only), state untouched."""
        self._error(msg)
        return False

    def _escape(self, exc):
        """The only way out of our code into pythonfmu's binary when something went wrong:
        an exception other than our own is logged (and the instance enters state fatal),
        the binary's reference counts are compensated once, FmuFatal is raised."""
        if not isinstance(exc, FmuFatal):
            text = f"{self._call}: {type(exc).__name__}: {exc}"
            try:
                self.fail(text)
            except FmuFatal:
                pass
            exc = FmuFatal(text)
        self._keep_alive_through_fatal()
        raise exc

    def _dead(self):
        self.fail(
            f"{self._call}: not allowed in state fatal (an earlier call failed: "
            f"{self._fatal_reason}); free or reset the instance"
        )

    def _keep_alive_through_fatal(self):
        keep_alive_through_fatal(self)  # pythonfmu_fixes

    def _refuse(self, call: str, allowed):
        self.fail(f"{call}: not allowed in state {self._phase} (allowed in: {', '.join(allowed)})")

    def _check_phase(self, call: str, key: str | None = None):
        allowed = ALLOWED[key or call]
        if self._phase not in allowed and not self._describing:
            self._refuse(call, allowed)

    # fmi2GetReal / fmi2SetReal run several times per step, always with the same value
    # references: each distinct tuple of references gets a plan (a list of bound
    # accessors) the first time, validated then; later calls only look the plan up.
    def _plan(self, kind, key):
        """Validate one tuple of value references and build the function that
        serves it: ``get() -> list`` or ``(allowed states, set(values))``."""
        settable = (Fmi2Causality.input, Fmi2Causality.parameter)
        vars_ = []
        for vr in key:
            var = self.vars.get(vr)
            if var is None:
                self.fail(f"fmi2{kind}Real: unknown value reference {vr}")
            if not isinstance(var, Real):
                self.fail(f"fmi2{kind}Real: value reference {vr} ({var.name}) is not a Real variable")
            if kind == "Set" and (var.causality not in settable or var.setter is None):
                self.fail(
                    f"fmi2SetReal: {var.name} (value reference {vr}) is not settable "
                    f"(causality {var.causality.name})"
                )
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
                fn = lambda: [float(g()) for g in getters]  # noqa: E731
            self._get_plans[key] = fn
            return fn
        inputs = all(v.causality == Fmi2Causality.input for v in vars_)
        params = all(v.causality == Fmi2Causality.parameter for v in vars_)
        allowed = SET_INPUT if inputs else (SET_PARAMETER if params else ())
        if inputs and plain:
            update = self.__dict__.update  # inputs are plain attributes, checked at the step
            fn = lambda values: update(zip(names, values, strict=True))  # noqa: E731
        else:
            setters = [v.setter for v in vars_]

            def fn(values):
                for setter, v in zip(setters, values, strict=True):
                    setter(v)

        plan = (allowed or (INIT,), fn, names)
        self._set_plans[key] = plan
        return plan

    @fmi_entry("fmi2SetReal")
    def set_real(self, vrs, values):
        key = tuple(vrs)
        allowed, fn, names = self._set_plans.get(key) or self._plan("Set", key)
        if self._phase not in allowed:
            what = ", ".join(f"{n} = {v!r}" for n, v in zip(names, values, strict=False))
            self.fail(
                f"fmi2SetReal({what}): not allowed in state {self._phase} (allowed in: "
                f"{', '.join(allowed)}; a parameter is fixed after initialisation)"
            )
        fn(values)

    @fmi_entry("fmi2GetReal")
    def get_real(self, vrs):
        if self._phase not in _GET and not self._describing:
            self._refuse("fmi2GetReal", _GET)
        key = tuple(vrs)
        fn = self._get_plans.get(key) or self._plan("Get", key)
        return fn()

    def _typed_vars(self, call, vrs, cls):
        out = []
        for vr in vrs:
            var = self.vars.get(vr)
            if var is None:
                self.fail(f"{call}: unknown value reference {vr}")
            if not isinstance(var, cls):
                self.fail(f"{call}: value reference {vr} ({var.name}) is not a {cls.__name__} variable")
            out.append(var)
        return out

    def _set_typed(self, call, vrs, values, cls):
        vars_ = self._typed_vars(call, vrs, cls)
        for var, v in zip(vars_, values, strict=True):
            if var.causality == Fmi2Causality.parameter:
                allowed = SET_PARAMETER
            elif var.causality == Fmi2Causality.input:
                allowed = SET_INPUT
            else:
                self.fail(
                    f"{call}: {var.name} (value reference {var.value_reference}) is not settable "
                    f"(causality {var.causality.name})"
                )
            if self._phase not in allowed:
                self.fail(
                    f"{call}({var.name} = {v!r}): not allowed in state {self._phase} "
                    f"(allowed in: {', '.join(allowed)})"
                )
            if var.setter is None:
                self.fail(f"{call}: {var.name} is not settable")
            var.setter(v)

    def _get_typed(self, call, vrs, cls, conv):
        if self._phase not in ALLOWED["fmi2Get"] and not self._describing:
            self._refuse(call, ALLOWED["fmi2Get"])
        return [conv(v.getter()) for v in self._typed_vars(call, vrs, cls)]

    @fmi_entry("fmi2SetInteger")
    def set_integer(self, vrs, values):
        self._set_typed("fmi2SetInteger", vrs, values, Integer)

    @fmi_entry("fmi2SetBoolean")
    def set_boolean(self, vrs, values):
        self._set_typed("fmi2SetBoolean", vrs, values, Boolean)

    @fmi_entry("fmi2SetString")
    def set_string(self, vrs, values):
        self._set_typed("fmi2SetString", vrs, values, String)

    @fmi_entry("fmi2GetInteger")
    def get_integer(self, vrs):
        return self._get_typed("fmi2GetInteger", vrs, Integer, int)

    @fmi_entry("fmi2GetBoolean")
    def get_boolean(self, vrs):
        return self._get_typed("fmi2GetBoolean", vrs, Boolean, bool)

    @fmi_entry("fmi2GetString")
    def get_string(self, vrs):
        return self._get_typed("fmi2GetString", vrs, String, str)

    # ---- lifecycle -----------------------------------------------------------
    def build_core(self):  # pragma: no cover - abstract
        raise NotImplementedError

    def step_core(self, t: float, h: float):  # pragma: no cover - abstract
        raise NotImplementedError

    def on_setup_experiment(self, start_time: float):
        """Hook: the start time given by fmi2SetupExperiment (default: nothing to do)."""

    def _param_values(self) -> dict:
        return {n: getattr(self, n) for n in sorted(self._fixed)}

    @functools.cached_property
    def _checked_plain(self):
        """The outputs a step checks that are plain attributes."""
        return [n for n in self._checked_outputs if n in self._plain]

    @functools.cached_property
    def _checked_getters(self):
        """(name, getter) of the outputs a step checks that are read through a getter."""
        return [(n, self.vars_by_name[n].getter) for n in self._checked_outputs if n not in self._plain]

    def _nonfinite_output(self):
        """(name, value) of the first output that is not finite, else None."""
        for n in self._checked_plain:
            v = getattr(self, n)
            if not math.isfinite(v):
                return n, v
        for n, g in self._checked_getters:
            v = g()
            if not math.isfinite(v):
                return n, v
        return None

    @functools.cached_property
    def vars_by_name(self):
        return {v.name: v for v in self.vars.values()}

    @fmi_entry("fmi2SetupExperiment")
    def setup_experiment(self, start_time, stop_time=None, tolerance=None):
        self._check_phase("fmi2SetupExperiment")
        if not math.isfinite(start_time):
            self.fail(f"fmi2SetupExperiment: startTime = {start_time!r} s is not finite")
        if stop_time is not None and not (math.isfinite(stop_time) and stop_time >= start_time):
            self.fail(
                f"fmi2SetupExperiment: stopTime = {stop_time!r} s must be finite and >= "
                f"startTime = {start_time!r} s"
            )
        if tolerance is not None and not (tolerance > 0.0):
            self.fail(f"fmi2SetupExperiment: tolerance = {tolerance!r} must be > 0")
        self._t_start = float(start_time)
        self.on_setup_experiment(self._t_start)

    @fmi_entry("fmi2EnterInitializationMode")
    def enter_initialization_mode(self):
        self._check_phase("fmi2EnterInitializationMode")
        self._phase = INIT

    @fmi_entry("fmi2ExitInitializationMode")
    def exit_initialization_mode(self):
        self._check_phase("fmi2ExitInitializationMode")
        why = self._constraint_error()
        if why:
            self.fail(f"fmi2ExitInitializationMode: invalid parameters: {why}")
        try:
            self.build_core()
        except FmuFatal:
            raise
        except Exception as exc:  # noqa: BLE001 - every failure must go through fail()
            self.fail(f"fmi2ExitInitializationMode: invalid parameters: {exc}")
        self._core_params = self._param_values()
        bad = self._nonfinite_output()
        if bad:
            self.fail(
                f"fmi2ExitInitializationMode: output {bad[0]} = {bad[1]!r} at t0 is not finite: "
                f"the parameters overflow"
            )
        self._t_next = self._t_start
        self._bind_kept_state()
        self._phase = STEP

    def _bind_kept_state(self):
        """Choose how a step keeps the core's state for the next refused step, and keep it.

        A core whose class defines ``step_state()`` (a tuple of every value a step can
        change: cheap, read after every step) and ``set_step_state(st)`` beside its
        ``get_state`` is kept through them; any other core through ``get_state`` /
        ``set_state`` (a subclass that adds to ``get_state`` without its own
        ``step_state`` too).  Called when the core is (re)built or its state restored."""
        core = self.core
        cls = type(core)
        own = next((c for c in cls.__mro__ if "get_state" in c.__dict__), None)
        if own is not None and "step_state" in own.__dict__ and "set_step_state" in own.__dict__:
            self._keep, self._put = core.step_state, core.set_step_state
        else:
            self._keep, self._put = core.get_state, core.set_state
        self._snap = self._keep()
        self._state_check = None
        self._bind_fast_step()

    def _bind_fast_step(self):
        """Serve fmi2DoStep through the generated path (:func:`_fast_step`) when every
        output a step checks is a plain attribute and the kept state is a flat tuple of
        numbers; else through :meth:`do_step`.  The generated path is this instance's own
        attribute: the binary looks ``do_step`` up at every call."""
        fast = (
            not self._checked_getters
            and type(self._snap) is tuple
            and _summable(self._snap)
            and type(self).do_step is NanoposSlave.do_step
        )
        if fast:
            fn = _fast_step(self._inputs, self._plain_outputs, self._checked_plain)
            self.do_step = fn.__get__(self)
        else:
            self.__dict__.pop("do_step", None)

    @fmi_entry("fmi2Terminate")
    def terminate(self):
        self._check_phase("fmi2Terminate")
        self._phase = TERMINATED

    @fmi_entry("fmi2DoStep")
    def do_step(self, current_time, step_size):
        # the general path (a slave whose ports or kept state the generated one does not
        # cover: _bind_fast_step); messages are built only for a refusal
        refused = self._step_refusal(current_time, step_size)
        if refused is not None:
            return refused
        d = self.__dict__
        outs = tuple([d[n] for n in self._plain_outputs])  # outputs kept as attributes, restored if refused
        try:
            self.step_core(current_time, step_size)
        except FmuFatal:
            raise
        except Exception as exc:  # noqa: BLE001 - the error policy decides (fmi_errors)
            return self._after_step(current_time, step_size, outs, exc)
        return self._after_step(current_time, step_size, outs)

    def _step_refusal(self, current_time, step_size):
        """The checks before a step, in order (state, t, h, t against the last step, the
        inputs): the refusal (fmi2Discard) of the first that fails, else None."""
        if self._phase is not STEP:
            return self._step_refused(
                current_time, step_size, f"not allowed in state {self._phase} (allowed in: {STEP})"
            )
        if not current_time - current_time == 0.0:  # nan for inf and nan
            return self._step_refused(
                current_time, step_size, f"current communication point t = {current_time!r} s is not finite"
            )
        if not 0.0 < step_size < math.inf:  # also false for NaN
            return self._step_refused(
                current_time, step_size, f"step size = {step_size!r} s must be finite and > 0"
            )
        tn = self._t_next
        d = current_time - tn
        if (d if d >= 0.0 else -d) > T_RTOL * (step_size if step_size > abs(tn) else abs(tn)):
            return self._step_refused(
                current_time,
                step_size,
                f"current communication point t = "
                f"{current_time!r} s must be the end of the last step, {tn!r} s "
                f"(relative tolerance {T_RTOL:g})",
            )
        d = self.__dict__
        for name in self._inputs:
            v = d[name]
            if not v - v == 0.0:
                return self._step_refused(
                    current_time, step_size, f"input {name} = {v!r} is not finite (t = {current_time!r} s)"
                )
        return None

    def _after_step(self, current_time, step_size, outs, exc=None, new=_UNREAD):
        """After the core's step (``exc``: what it raised): the outputs and the kept state
        (``new``: already read) checked term by term; the step accepted (True), or the
        state and the outputs ``outs`` from before it restored and the step refused."""
        why = None
        if exc is not None:
            why = discard_reason(exc)
            if why is None:  # a divergence guard (the loop diverges) or an internal error
                self.fail(
                    f"{self._where(current_time, step_size)}: {type(exc).__name__}: {exc} "
                    f"(t = {current_time!r} s)"
                )
        d = self.__dict__
        if why is None:
            for n in self._checked_plain:  # the outputs kept as attributes, then the others
                v = d[n]
                if not v - v == 0.0:
                    bad = (n, v)
                    break
            else:
                bad = self._nonfinite_output() if self._checked_getters else None
            if bad is None:
                if new is _UNREAD:
                    new = self._keep()
                chk = self._state_check
                if chk is None:
                    chk = self._state_check = sum if _summable(new) else _finite_checker(new)
                try:
                    if chk is sum:  # a flat tuple of numbers (a core's step_state): its sum
                        t = sum(new)
                        ok = t - t == 0.0
                    else:
                        ok = chk(new)
                except Exception:  # noqa: BLE001 - another layout: look again, term by term
                    ok = False
                    self._state_check = None
                if ok or _all_finite(new):
                    self._snap = new  # the state after this step: restored if the next is refused
                    self._t_next = current_time + step_size
                    return True
                why = "the internal state would not be finite"
            else:
                why = f"output {bad[0]} would be {bad[1]!r}"
        try:
            self._put(self._snap)
            self._snap = self._keep()
        except Exception as exc:  # noqa: BLE001
            self.fail(
                f"{self._where(current_time, step_size)}: {why}; the state before the step could "
                f"not be restored: {type(exc).__name__}: {exc}"
            )
        for n, v in zip(self._plain_outputs, outs, strict=True):
            _setattr(self, n, v)
        return self._step_refused(
            current_time, step_size, f"{why} (t = {current_time!r} s): step refused, state untouched"
        )

    @staticmethod
    def _where(t, h):
        return f"fmi2DoStep(t = {t!r} s, h = {h!r} s)"

    def _step_refused(self, t, h, why):
        if self._phase is STEP:  # FMI 2.0: fmi2Discard -> stepFailed (values untouched)
            self._phase = STEP_FAILED
        return self._discard(f"[{self._where(t, h)}] {why}")

    # ---- FMU state: every port/parameter, the core's internal state, times, phase ----
    def core_state(self):
        return self.core.get_state() if self.core is not None else None

    def set_core_state(self, st):
        if st is not None:
            self.core.set_state(st)

    @classmethod
    def _signature(cls, self) -> str:
        return _fmu_state.signature(self)

    @fmi_entry("fmi2GetFMUstate")
    def _get_fmu_state(self):
        self._check_phase("fmi2GetFMUstate")
        return _fmu_state.take(self)

    def _state_error(self, state) -> str | None:
        """Why ``state`` cannot be restored into this instance now (None: it can)."""
        return _fmu_state.refusal(self, state)

    @fmi_entry("fmi2SetFMUstate")
    def _set_fmu_state(self, state):
        self._check_phase("fmi2SetFMUstate")
        _fmu_state.restore(self, state)

    # serialisation: called by the binary on the class, without an instance: never raise
    _fmu_state_to_bytes = staticmethod(_fmu_state.to_bytes)
    _fmu_state_from_bytes = staticmethod(_fmu_state.from_bytes)

    # ---- model description: units ------------------------------------------
    def to_xml(self, model_options=None):
        self._describing = True  # the builder reads start values through get_*
        try:
            root = super().to_xml(model_options or {})
        finally:
            self._describing = False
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
        # outputs change in fmi2DoStep only (never with an input set at the same
        # communication point): no output depends directly on an input, dependencies=""
        # (without the attribute it would depend on every input: an algebraic loop to
        # importers; tests/cosim/test_output_dependencies.py)
        for unk in root.iterfind("ModelStructure/Outputs/Unknown"):
            unk.set("dependencies", "")
        return root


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
        self._held_warned = False  # the first step that is no sample is reported (step_core)

    def step_core(self, t, h):
        core = self.core
        if h < core.h_min:  # no sample (nanopos.control.stepsize): u and the core's state held
            hold = getattr(core, "hold", None)
            if hold is not None:
                hold(h)  # the PID: the time goes to the next sample interval
            if not self.__dict__.get("_held_warned"):
                self._held_warned = True
                self.log(
                    f"[{self.instance_name}] fmi2DoStep(t={t!r}, h={h!r}): step size h = {h!r} s is "
                    f"shorter than this controller's shortest sample interval {core.h_min:g} s "
                    f"({core.h_min / core.h_design:g} of its design step {core.h_design!r} s): no "
                    f"sample, u = {self.u!r} V and the state held (further such steps are not reported)",
                    Fmi2Status.warning,
                )
            return
        if h != self._step_checked:
            self._check_step(t, h)
        self.u = core.step(self.y_ref, self.dy_ref, self.y_s, h)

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
            msg = f"fmi2DoStep: further step sizes other than the design step {design!r} s are not reported"
        else:
            msg = (
                f"fmi2DoStep(t={t!r}, h={h!r}): step size h = {h!r} s ({1.0 / h:.6g} Hz) differs "
                f"from this controller's design step {design!r} s ({1.0 / design:.6g} Hz) by "
                f"more than {rtol:g} relative; it runs, as a controller sampled every {h!r} s "
                f"(gains as designed for {design!r} s), which is not the designed loop. "
                f"fmpy.simulate_fmu steps at output_interval: pass output_interval={design!r}"
            )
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
