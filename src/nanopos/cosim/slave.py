"""Shared FMI plumbing for every nanopos FMU (pythonfmu, FMI 2.0 Co-Simulation).

Thin by design: a slave declares its ports and parameters with
:meth:`NanoposSlave.port` / :meth:`NanoposSlave.param`, builds its core object
in :meth:`build_core` when initialisation ends, and moves values in
:meth:`step_core`.  No physics or control maths lives here.

Every Python method that pythonfmu 0.7.0's binary calls for an FMI function
(``setup_experiment``, ``enter/exit_initialization_mode``, ``do_step``,
``terminate``, ``get_*``/``set_*``, ``_get_fmu_state``/``_set_fmu_state``) goes
through one guarded path, :func:`fmi_entry` (written inline in the three calls
of every step, ``get_real``, ``set_real``, ``do_step``): the FMI 2.0 state machine
is checked first, and any exception leaves through :meth:`NanoposSlave._escape` as
:class:`FmuFatal` after a message at error level and the reference-count
compensation that the binary needs.  The
two class-level hooks it calls for fmi2SerializeFMUstate / fmi2DeSerializeFMUstate
never raise (they run without an instance to compensate for): a state that cannot
be read becomes an *invalid state* that fmi2SetFMUstate refuses with its reason.

Error policy (README "FMU error policy").  pythonfmu lets Python return three
statuses: fmi2OK, fmi2Discard (only ``do_step`` returning False) and fmi2Fatal
(any exception); fmi2Error is never reachable from Python.  Hence:

* **fmi2Discard** (``do_step`` returns False), the FMU's state untouched: a doStep
  that is not allowed in the current state, a communication point that is not
  finite or is not the end of the last step, a step size that is not finite and
  positive, a non-finite input, or a step that would give a non-finite output or
  internal state, that overflows or that the core cannot take (a ValueError, e.g.
  no discrete design for that step size, or an ArithmeticError other than a
  divergence guard, e.g. an ill-posed Bouc-Wen inversion).  The instance stays in
  stepComplete: fix the cause and step again.
* **fmi2Fatal** (a raised exception): every other refused call: a function that
  the FMI 2.0 state machine forbids in the current state, a bad parameter, a
  fixed parameter set after initialisation, an unknown value reference or one of
  the wrong type, an FMU state that is not a state of this FMU in this phase and
  structure, a divergence guard of the core (an ArithmeticError naming a
  "divergence guard": the loop diverges).  The instance is in state *fatal*
  afterwards and answers every later call with fmi2Fatal; free it (or reset it).

Every refusal logs a message at error level naming the call, the state, the
variable and the value.
"""

from __future__ import annotations

import copy
import ctypes
import functools
import hashlib
import itertools
import json
import math
import operator
import sys
from abc import ABCMeta
from xml.etree.ElementTree import Element, SubElement

from pythonfmu import Fmi2Slave
from pythonfmu.default_experiment import DefaultExperiment
from pythonfmu.enums import Fmi2Causality, Fmi2Initial, Fmi2Status, Fmi2Variability
from pythonfmu.variables import Boolean, Integer, Real, String

_getattr = getattr
_setattr = setattr
_chain = itertools.chain.from_iterable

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
    "1/s2": dict(s=-2),
    "um/sqrt(Hz)": dict(),  # m s^(1/2): no integer exponents for a BaseUnit, the name only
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
    in_range (args lo, hi: lo <= v <= hi), interval (args lo, hi, lo_open, hi_open: an
    end excluded where its flag is true) and zero_or_in_range (args lo, hi: v == 0 or
    lo <= v <= hi)."""

    KINDS = ("positive", "nonneg", "odd", "one_of", "greater", "at_least", "in_range", "interval",
             "zero_or_in_range")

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
        if k == "interval":
            lo, hi, lo_open, hi_open = a
            if (lo < v if lo_open else lo <= v) and (v < hi if hi_open else v <= hi):
                return None
            return f"must be in {'(' if lo_open else '['}{lo!r}, {hi!r}{')' if hi_open else ']'}"
        if k == "zero_or_in_range":
            return None if v == 0 or a[0] <= v <= a[1] else f"must be 0 or in [{a[0]!r}, {a[1]!r}]"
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


def bounded(lo, hi, lo_open=False, hi_open=False) -> Check:
    """lo <= v <= hi, an end excluded with ``lo_open`` / ``hi_open``: the finite range of
    a parameter, chosen so that no valid parameter set can overflow the model."""
    if not (lo_open or hi_open):
        return in_range(lo, hi)
    return Check("interval", lo, hi, bool(lo_open), bool(hi_open))


def zero_or_in_range(lo, hi) -> Check:
    """v == 0 (the effect off) or lo <= v <= hi."""
    return Check("zero_or_in_range", lo, hi)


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
    from an attribute copied at each step.  ``kind``: real or integer.  ``in_core_state``:
    the value is part of the core's ``get_state()``, whose finiteness every step checks
    (see :meth:`NanoposSlave.port`)."""

    __slots__ = ("name", "causality", "start", "description", "unit", "kind", "getter", "in_core_state")

    def __init__(self, name, causality, start, description, unit=None, kind="real", getter=None,
                 in_core_state=False):
        if causality not in ("input", "output"):
            raise ValueError(f"port {name}: causality {causality!r} must be 'input' or 'output'")
        self.name, self.causality, self.start, self.description = name, causality, start, description
        self.unit, self.kind, self.getter, self.in_core_state = unit, kind, getter, in_core_state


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


# ---- the FMI 2.0 Co-Simulation state machine (FMI 2.0.4, section 4.2.4) ----------------
INSTANTIATED = "instantiated"
INIT = "initializationMode"
STEP = "stepComplete"
TERMINATED = "terminated"
FATAL = "fatal"
#: states in which the standard allows each function that reaches Python.  stepFailed
#: never arises: our fmi2Discard leaves the state as it was before the step (stepComplete).
ALLOWED = {
    "fmi2SetupExperiment": (INSTANTIATED,),
    "fmi2EnterInitializationMode": (INSTANTIATED,),
    "fmi2ExitInitializationMode": (INIT,),
    "fmi2DoStep": (STEP,),
    "fmi2Terminate": (STEP,),
    "fmi2Get": (INIT, STEP, TERMINATED),
    "fmi2GetFMUstate": (INSTANTIATED, INIT, STEP, TERMINATED),
    "fmi2SetFMUstate": (INSTANTIATED, INIT, STEP, TERMINATED),
}
#: fmi2Set*: a parameter (variability fixed, initial exact) before the end of
#: initialisation; an input from instantiation on (the standard's table lists inputs
#: for initialisation mode and stepComplete; importers such as fmpy set their start
#: values right after fmi2Instantiate, which changes nothing an input could break)
_GET = frozenset(ALLOWED["fmi2Get"])
SET_PARAMETER = (INSTANTIATED, INIT)
SET_INPUT = (INSTANTIATED, INIT, STEP)

#: doStep: |currentCommunicationPoint - (last t + h)| <= T_RTOL * max(|last t + h|, h).
#: A master that computes t0 + k*h, or adds h to its last t, lands within a few ulps
#: (2**-52 relative) of our last t + h; 1e-9 accepts that with a margin of 10**6 and
#: still refuses a skipped or repeated step (an error of h) up to t = 10**9 h.
T_RTOL = 1e-9


def fmi_entry(call: str):
    """The guarded path of one FMI function (see the module docstring): the call's name
    noted for the messages, state fatal answered, any exception through
    :meth:`NanoposSlave._escape`.  fmi2GetReal, fmi2SetReal and fmi2DoStep, called
    several times per step, run the same lines inline."""

    def deco(fn):
        @functools.wraps(fn)
        def entry(self, *args):
            self._call = call
            try:
                if self._phase is FATAL:
                    self._dead()
                return fn(self, *args)
            except BaseException as exc:  # noqa: BLE001 - nothing else may reach the binary
                self._escape(exc)
        return entry
    return deco


class _SlaveMeta(ABCMeta):
    """Metaclass of the slaves: what pythonfmu 0.7.0's ``findClass`` sees.

    At every fmi2Instantiate the binary executes the FMU script's source once more, in
    the module's namespace with fresh locals, looks at every class that lands in those
    locals, keeps (for ever) the list of each one's MRO and the ``repr`` of each MRO
    entry, then takes the slave class by name from the *module*.  Without help every
    instance left a new class object behind (about 2 kB, plus its functions).

    So the class statement run again in the module that already defines the class
    gives back a *stand-in*: a class of the same name deriving from ``Fmi2Slave``
    only (the shortest MRO the binary accepts, four entries), made once.  The binary
    finds it in the locals, then the real class in the module.  The FMU scripts import
    modules only, so that the stand-in is the one class in those locals (with another
    slave class there, e.g. an imported base, the binary must rank the real class's
    deeper MRO first: it gets the real class).

    The same function releases the module's namespace dict once more than it holds it
    (a borrowed reference passed to ``Py_DECREF``); the class objects it used to leak
    held the dict alive.  We take that one reference back here, once per execution of
    the class statement, i.e. once per ``findClass`` (one slave class per FMU script:
    ``build_fmus.model_name``).  The leak left: about 0.7 kB per fmi2Instantiate, the
    binary's own (the MRO list and reprs of ``Fmi2Slave``, ``ABC``, ``object``).
    """

    def __new__(mcls, name, bases, ns, **kwargs):
        # findClass's execution: module-level code whose globals are the namespace of the
        # module that already defines the class, with locals of their own
        frame = sys._getframe(1)
        g = frame.f_globals
        old = g.get(name)
        if (frame.f_locals is not g and isinstance(old, mcls) and old.__module__ == g.get("__name__")
                and ns.get("__qualname__") == name == old.__qualname__):
            if any(isinstance(v, type) and issubclass(v, Fmi2Slave) for v in frame.f_locals.values()):
                # another slave class in the namespace (a script importing e.g. NanoposSlave
                # by name): findClass takes the one with Fmi2Slave deepest in its MRO, so it
                # must see the real class; it leaks the MROs of both (the scripts of this
                # project import modules only)
                cell = ns.get("__classcell__")
                if cell is not None:
                    cell.cell_contents = old
                ctypes.pythonapi.Py_IncRef(ctypes.py_object(g))
                return old
            stub = old.__dict__.get("_findclass_stand_in")
            if stub is None:
                stub = super().__new__(mcls, name, (Fmi2Slave,), {"__module__": old.__module__,
                                                                 "__qualname__": name})
                type.__setattr__(old, "_findclass_stand_in", stub)
            cell = ns.get("__classcell__")  # zero-argument super() in the body: the stand-in
            if cell is not None:
                cell.cell_contents = stub
            ctypes.pythonapi.Py_IncRef(ctypes.py_object(g))
            return stub
        return super().__new__(mcls, name, bases, ns, **kwargs)

    def __repr__(cls):
        # the same short string every time: the binary's findClass takes (and never
        # releases) the repr of every class of the slave's MRO at each fmi2Instantiate
        r = cls.__dict__.get("_repr_cache")
        if r is None:
            r = f"<slave class {cls.__qualname__}>"
            type.__setattr__(cls, "_repr_cache", r)
        return r


def _all_finite(x) -> bool:
    """Every float in a (JSON-like) core state is finite (plain loops: it runs every step)."""
    if isinstance(x, float):
        return x - x == 0.0  # nan for inf and nan
    if isinstance(x, dict):
        x = x.values()
    elif not isinstance(x, (list, tuple)):
        return True  # integers, strings, booleans, None
    isfinite = math.isfinite
    for v in x:
        if isinstance(v, float):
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


def _finite_checker(st):
    """A function ``check(s) -> bool`` for states laid out like ``st``: True when the sum
    of every float in it is finite (then every float is).  One generated expression
    instead of a walk: it runs every step.  A non-finite sum (a non-finite float, or
    finite ones that overflow together) or another layout is for :func:`_all_finite`."""
    terms = []

    def walk(x, expr):
        if isinstance(x, float):
            terms.append(expr)
        elif isinstance(x, dict):
            for k, v in x.items():
                walk(v, f"{expr}[{k!r}]")
        elif isinstance(x, (list, tuple)):
            if all(isinstance(v, float) for v in x):
                terms.append(f"sum({expr})")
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


def _drop_leaked_path_entry():
    """Remove sys.path[0], the copy of the resource folder that pythonfmu 0.7.0's
    binary has just put there, and release the reference the binary keeps on it.

    The binary creates the string (``PyUnicode_FromString``) and inserts it
    (``PyList_Insert``, which takes a reference of its own) without releasing its
    creation reference: each fmi2Instantiate left one string (about 80 bytes) and
    one more sys.path entry behind.  The reference is released only when the count
    shows exactly that unowned reference (list, binary, ``s``, getrefcount's argument):
    a binary without the fault, or an entry someone else put there, is left alone."""
    s = sys.path[0]
    if sys.getrefcount(s) == 4:
        del sys.path[0]
        ctypes.pythonapi.Py_DecRef(ctypes.py_object(s))


def _shape(x):
    """The structure of a (JSON-like) state: the same shape means the same layout."""
    if isinstance(x, dict):
        return ("d", tuple(sorted((str(k), _shape(v)) for k, v in x.items())))
    if isinstance(x, (list, tuple)):
        return ("l", tuple(_shape(v) for v in x))
    if isinstance(x, bool) or x is None:
        return type(x).__name__
    if isinstance(x, (int, float)):
        return "n"
    if isinstance(x, str):
        return ("s", x)  # names inside a state (e.g. the noise generator's) must match
    return type(x).__name__


def _invalid_state(reason: str) -> dict:
    return {"__invalid__": reason}


class NanoposSlave(Fmi2Slave, metaclass=_SlaveMeta):
    """Base slave: declared ports/parameters, units, validation, state machine, state."""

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
        self.core = None
        # pythonfmu's binary puts the resource folder in front of sys.path at every
        # fmi2Instantiate: keep one entry per folder (a host that instantiates 10,000
        # times would otherwise search 10,000 folders at each later import)
        res = kwargs.get("resources")
        if res and sys.path[:1] == [res] and res in sys.path[1:]:
            _drop_leaked_path_entry()

    # ---- declarations --------------------------------------------------------
    def declare(self, variables):
        """Register every Port and Param of ``variables`` in order (a script's
        ``VARIABLES``; call it from the FMU class's own ``__init__``: pythonfmu 0.7.0's
        binary crashes at the second fmi2Instantiate of a class that inherits the
        registering ``__init__``)."""
        for v in variables:
            if isinstance(v, Port):
                getter = functools.partial(v.getter, self) if v.getter is not None else None
                self.port(v.name, v.causality, v.start, v.description, v.unit, v.kind, getter,
                          v.in_core_state)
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

    def port(self, name, causality, start, description, unit=None, kind="real", getter=None,
             in_core_state=False):
        """Declare an input or output (outputs are initial=exact: valid at t0).

        ``getter`` (optional, no arguments) reads an output straight from the
        core instead of from an attribute copied at each step.  ``in_core_state``:
        the value is part of the core's ``get_state()``, whose finiteness every step
        checks anyway (the output is then not read again for that check).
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
        self._kinds[name] = kind
        var.setter = self._param_setter(name, kind)
        self._register(var, unit)

    def _param_error(self, name, kind, v):
        """What is wrong with value v of parameter ``name`` (None: valid)."""
        if kind == "real" and not (isinstance(v, (int, float)) and not isinstance(v, bool)):
            return f"parameter {name} = {v!r} is not a number"
        if kind == "integer" and not (isinstance(v, int) and not isinstance(v, bool)):
            return f"parameter {name} = {v!r} is not an integer"
        if kind == "boolean" and not isinstance(v, (bool, int)):
            return f"parameter {name} = {v!r} is not a boolean"
        if kind == "real" and not math.isfinite(v):
            return f"parameter {name} = {v!r} is not finite"
        check = self._checks.get(name)
        if check is not None:
            msg = check(v)
            if msg:
                return f"parameter {name} = {v!r}: {msg}"
        return None

    def _param_setter(self, name, kind):
        def setter(v):
            if self._phase not in SET_PARAMETER:
                self.fail(f"parameter {name} is fixed: cannot set it to {v!r} in state {self._phase} "
                          f"(only before fmi2ExitInitializationMode)")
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
        self.fail(f"{self._call}: not allowed in state fatal (an earlier call failed: "
                  f"{self._fatal_reason}); free or reset the instance")

    def _keep_alive_through_fatal(self):
        """Work around a reference-count bug of pythonfmu 0.7.0's binary.

        When a Python exception reaches it, the binary releases its references to
        the slave instance, the slave class and the log queue (``cleanPyObject``),
        and releases them again when the instance is freed.  One extra reference
        each per exception that reaches it keeps the counts right: the objects are
        freed with the instance, not while still in use (the host process would
        crash later, in the garbage collector)."""
        for obj in (self, type(self), self.log_queue):
            ctypes.pythonapi.Py_IncRef(ctypes.py_object(obj))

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

    def set_real(self, vrs, values):  # guarded inline: the lines of fmi_entry
        self._call = "fmi2SetReal"
        try:
            key = tuple(vrs)
            allowed, fn, names = self._set_plans.get(key) or self._plan("Set", key)
            if self._phase not in allowed:
                if self._phase is FATAL:
                    self._dead()
                what = ", ".join(f"{n} = {v!r}" for n, v in zip(names, values, strict=False))
                self.fail(f"fmi2SetReal({what}): not allowed in state {self._phase} (allowed in: "
                          f"{', '.join(allowed)}; a parameter is fixed after initialisation)")
            fn(values)
        except BaseException as exc:  # noqa: BLE001
            self._escape(exc)

    def get_real(self, vrs):  # guarded inline: the lines of fmi_entry
        self._call = "fmi2GetReal"
        try:
            if self._phase not in _GET and not self._describing:
                if self._phase is FATAL:
                    self._dead()
                self._refuse("fmi2GetReal", _GET)
            key = tuple(vrs)
            fn = self._get_plans.get(key) or self._plan("Get", key)
            return fn()
        except BaseException as exc:  # noqa: BLE001
            self._escape(exc)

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
                self.fail(f"{call}: {var.name} (value reference {var.value_reference}) is not settable "
                          f"(causality {var.causality.name})")
            if self._phase not in allowed:
                self.fail(f"{call}({var.name} = {v!r}): not allowed in state {self._phase} "
                          f"(allowed in: {', '.join(allowed)})")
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
            self.fail(f"fmi2SetupExperiment: stopTime = {stop_time!r} s must be finite and >= "
                      f"startTime = {start_time!r} s")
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
        try:
            self.build_core()
        except FmuFatal:
            raise
        except Exception as exc:  # noqa: BLE001 - every failure must go through fail()
            self.fail(f"fmi2ExitInitializationMode: invalid parameters: {exc}")
        self._core_params = self._param_values()
        bad = self._nonfinite_output()
        if bad:
            self.fail(f"fmi2ExitInitializationMode: output {bad[0]} = {bad[1]!r} at t0 is not finite: "
                      f"the parameters overflow")
        self._t_next = self._t_start
        self._snap = self.core.get_state()
        self._state_check = None
        self._phase = STEP

    @fmi_entry("fmi2Terminate")
    def terminate(self):
        self._check_phase("fmi2Terminate")
        self._phase = TERMINATED

    def do_step(self, current_time, step_size):  # guarded inline: the lines of fmi_entry
        self._call = "fmi2DoStep"
        try:
            # the checks first, cheap; messages are built only for a refusal (the hot path)
            if self._phase is not STEP:
                if self._phase is FATAL:
                    self._dead()
                return self._step_refused(current_time, step_size,
                                          f"not allowed in state {self._phase} (allowed in: {STEP})")
            if not current_time - current_time == 0.0:  # nan for inf and nan
                return self._step_refused(current_time, step_size, f"current communication point t = "
                                          f"{current_time!r} s is not finite")
            if not 0.0 < step_size < math.inf:  # also false for NaN
                return self._step_refused(current_time, step_size,
                                          f"step size = {step_size!r} s must be finite and > 0")
            tn = self._t_next
            d = current_time - tn
            if (d if d >= 0.0 else -d) > T_RTOL * (step_size if step_size > abs(tn) else abs(tn)):
                return self._step_refused(current_time, step_size, f"current communication point t = "
                                          f"{current_time!r} s must be the end of the last step, {tn!r} s "
                                          f"(relative tolerance {T_RTOL:g})")
            d = self.__dict__
            for name in self._inputs:
                v = d[name]
                if not v - v == 0.0:
                    return self._step_refused(current_time, step_size, f"input {name} = {v!r} is not finite "
                                              f"(t = {current_time!r} s)")
            core = self.core
            plain_outs = self._plain_outputs
            outs = [d[n] for n in plain_outs]  # outputs kept as attributes, restored if refused
            why = None
            try:
                self.step_core(current_time, step_size)
            except FmuInputError as exc:
                why = str(exc)
            except (OverflowError, ZeroDivisionError, FloatingPointError) as exc:
                why = f"the step overflows ({type(exc).__name__}: {exc})"
            except FmuFatal:
                raise
            except ArithmeticError as exc:
                if "divergence guard" in str(exc):  # the loop diverges: the instance cannot go on
                    self.fail(f"{self._where(current_time, step_size)}: {type(exc).__name__}: {exc} "
                              f"(t = {current_time!r} s)")
                why = f"the core cannot take this step ({type(exc).__name__}: {exc})"  # e.g. ill-posed
            except ValueError as exc:  # e.g. no discrete design for this step size (numpy, scipy)
                why = f"the core cannot take this step ({type(exc).__name__}: {exc})"
            except Exception as exc:  # noqa: BLE001 - internal errors
                self.fail(f"{self._where(current_time, step_size)}: {type(exc).__name__}: {exc} "
                          f"(t = {current_time!r} s)")
            if why is None:
                for n in self._checked_plain:  # the outputs kept as attributes, then the others
                    v = d[n]
                    if not v - v == 0.0:
                        bad = (n, v)
                        break
                else:
                    bad = self._nonfinite_output() if self._checked_getters else None
                if bad is None:
                    new = core.get_state()
                    chk = self._state_check
                    if chk is None:
                        chk = self._state_check = _finite_checker(new)
                    try:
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
                core.set_state(self._snap)
                self._snap = core.get_state()
            except Exception as exc:  # noqa: BLE001
                self.fail(f"{self._where(current_time, step_size)}: {why}; the state before the step could "
                          f"not be restored: {type(exc).__name__}: {exc}")
            for n, v in zip(plain_outs, outs, strict=True):
                _setattr(self, n, v)
            return self._step_refused(current_time, step_size,
                                      f"{why} (t = {current_time!r} s): step refused, state untouched")
        except BaseException as exc:  # noqa: BLE001
            self._escape(exc)

    @staticmethod
    def _where(t, h):
        return f"fmi2DoStep(t = {t!r} s, h = {h!r} s)"

    def _step_refused(self, t, h, why):
        return self._discard(f"[{self._where(t, h)}] {why}")

    # ---- FMU state: every port/parameter, the core's internal state, times, phase ----
    def core_state(self):
        return self.core.get_state() if self.core is not None else None

    def set_core_state(self, st):
        if st is not None:
            self.core.set_state(st)

    @classmethod
    def _signature(cls, self) -> str:
        sig = getattr(cls, "_sig_cache", None)
        if sig is None or sig[0] is not cls:
            text = "|".join(f"{vr}:{type(v).__name__}:{v.causality.name}:{v.name}"
                            for vr, v in self.vars.items())
            sig = (cls, hashlib.sha256(text.encode()).hexdigest()[:16])
            cls._sig_cache = sig
        return sig[1]

    @fmi_entry("fmi2GetFMUstate")
    def _get_fmu_state(self):
        self._check_phase("fmi2GetFMUstate")
        return {
            "__fmu__": type(self).__name__,
            "__signature__": self._signature(self),
            "__phase__": self._phase,
            "__time__": [self._t_start, self._t_next],
            "__vars__": {v.name: _getattr(self, v.name) for v in self.vars.values()},
            "__core__": copy.deepcopy(self.core_state()),
        }

    def _state_error(self, state) -> str | None:
        """Why ``state`` cannot be restored into this instance now (None: it can)."""
        me = type(self).__name__
        if not isinstance(state, dict):
            return f"not an FMU state of {me} (a {type(state).__name__})"
        if "__invalid__" in state:
            return str(state["__invalid__"])
        if state.get("__fmu__") != me:
            return f"a state of {state.get('__fmu__')!r}, not of {me}"
        if state.get("__signature__") != self._signature(self):
            return f"a state of another build of {me} (other variables)"
        phase = state.get("__phase__")
        if phase != self._phase:
            return (f"a state taken in state {phase}, restored in state {self._phase}: "
                    f"another lifecycle phase")
        vals = state.get("__vars__")
        if not isinstance(vals, dict) or set(vals) != set(self.vars_by_name):
            return "its variables are not those of this FMU"
        times = state.get("__time__")
        if not (isinstance(times, list) and len(times) == 2
                and all(isinstance(t, (int, float)) and not isinstance(t, bool) and math.isfinite(t)
                        for t in times)):
            return f"its times {times!r} are not two finite numbers"
        for name, v in vals.items():
            kind = self._kinds[name]
            if name in self._fixed:
                msg = self._param_error(name, kind, v)
                if msg:
                    return msg
            elif kind == "integer" and not (isinstance(v, int) and not isinstance(v, bool)):
                return f"its {name} = {v!r} is not an integer"
            elif kind == "real" and not (isinstance(v, (int, float)) and not isinstance(v, bool)):
                return f"its {name} = {v!r} is not a number"
        has_core = self._phase in (STEP, TERMINATED)
        if has_core and _shape(state.get("__core__")) != _shape(self.core_state()):
            return "another structure: its internal state has another layout than this instance's"
        if not has_core and state.get("__core__") is not None:
            return "it carries an internal state before initialisation"
        return None

    @fmi_entry("fmi2SetFMUstate")
    def _set_fmu_state(self, state):
        self._check_phase("fmi2SetFMUstate")
        why = self._state_error(state)
        if why:
            self.fail(f"fmi2SetFMUstate: state refused: {why}")
        vals = state["__vars__"]
        if self._phase in (STEP, TERMINATED):
            params = {n: vals[n] for n in sorted(self._fixed)}
            if params != self._core_params:  # the state's parameters: rebuild the core from them
                for n, v in params.items():
                    setattr(self, n, v)
                try:
                    self.build_core()
                except Exception as exc:  # noqa: BLE001
                    self.fail(f"fmi2SetFMUstate: state refused: its parameters do not build: {exc}")
                self._core_params = params
                if _shape(state["__core__"]) != _shape(self.core_state()):
                    self.fail("fmi2SetFMUstate: state refused: its internal state does not match the "
                              "core built from its parameters")
            self.set_core_state(copy.deepcopy(state["__core__"]))
            self._snap = self.core.get_state()
            self._state_check = None
        for name, v in vals.items():  # outputs readable at once, as they were
            setattr(self, name, v)
        self._t_start, self._t_next = float(state["__time__"][0]), float(state["__time__"][1])

    # serialisation: called by the binary on the class, without an instance: never raise
    @staticmethod
    def _fmu_state_to_bytes(state) -> bytes:
        try:
            return json.dumps(state, allow_nan=True).encode("utf-8")
        except BaseException as exc:  # noqa: BLE001
            reason = f"fmi2SerializeFMUstate was given no FMU state of this FMU ({type(exc).__name__})"
            return json.dumps(_invalid_state(reason)).encode("utf-8")

    @staticmethod
    def _fmu_state_from_bytes(data) -> dict:
        try:
            state = json.loads(bytes(data).decode("utf-8"))
            if isinstance(state, dict):
                return state
            return _invalid_state(f"fmi2DeSerializeFMUstate: the bytes hold a {type(state).__name__}, "
                                  f"not an FMU state")
        except BaseException as exc:  # noqa: BLE001
            return _invalid_state(f"fmi2DeSerializeFMUstate: the {len(data)} bytes are not a serialised "
                                  f"FMU state ({type(exc).__name__}: {str(exc)[:80]})")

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
