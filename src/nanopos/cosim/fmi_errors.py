"""The error policy of the pythonfmu slaves, and the guard every FMI entry point runs.

pythonfmu lets Python return three statuses: fmi2OK, fmi2Discard (only ``do_step``
returning False) and fmi2Fatal (any exception); fmi2Error is never reachable from Python
(docs/drop-in.md, "FMU error policy").  Hence:

* **fmi2Discard** (``do_step`` returns False), the FMU's state untouched: a doStep that
  is not allowed in the current state, a communication point that is not finite or is
  not the end of the last step, a step size that is not finite and positive, a non-finite
  input, or a step that would give a non-finite output or internal state, that overflows
  or that the core cannot take (:func:`discard_reason`: a ValueError, e.g. no discrete
  design for that step size, or an ArithmeticError other than a divergence guard, e.g. an
  ill-posed Bouc-Wen inversion).  From stepComplete the instance goes to stepFailed (FMI
  2.0): terminate, get, restore an FMU state taken before (which brings stepComplete back),
  reset or free it; the native twins answer the same (docs/drop-in.md "One error table").
* **fmi2Fatal** (a raised exception): every other refused call: a function that the FMI
  2.0 state machine forbids in the current state (:mod:`nanopos.cosim.fmi_states`), a bad
  parameter, a fixed parameter set after initialisation, an unknown value reference or
  one of the wrong type, an FMU state that is not a state of this FMU in this phase and
  structure, a divergence guard of the core (an ArithmeticError naming a "divergence
  guard": the loop diverges).  The instance is in state *fatal* afterwards and answers
  every later call with fmi2Fatal; free it (or reset it).

Every refusal logs a message at error level naming the call, the state, the variable and
the value.  Every Python method that the binary calls for an FMI function goes through
:func:`fmi_entry`, written once here.
"""

from __future__ import annotations

import functools
import inspect

from .fmi_states import FATAL


class FmuInputError(ValueError):
    """A bad input value at a step: answered with fmi2Discard."""


class FmuFatal(ValueError):
    """Raised (after logging) to make pythonfmu answer fmi2Fatal."""


#: the guard, written once; compiled for the arity of each entry point (a fixed arity
#: saves the packing of ``*args``: about 0.2 us per call on the build machine, for the
#: calls of every step, fmi2SetReal, fmi2GetReal and fmi2DoStep)
_GUARD = """
def entry(self{params}):
    self._call = call
    try:
        if self._phase is FATAL:
            self._dead()
        return fn(self{params})
    except BaseException as exc:  # nothing else may reach the binary
        self._escape(exc)
"""


def _positional(fn) -> str:
    """``, a, b`` for a function (self, a, b) without defaults (its own names: callable by
    keyword as before), else ``, *args``."""
    try:
        ps = list(inspect.signature(fn).parameters.values())[1:]
    except (TypeError, ValueError):
        return ", *args"
    if all(
        p.kind is p.POSITIONAL_OR_KEYWORD
        and p.default is p.empty
        and p.name not in ("call", "fn", "FATAL", "exc")
        for p in ps
    ):
        return "".join(f", {p.name}" for p in ps)
    return ", *args"


def fmi_entry(call: str):
    """The guarded path of one FMI function: the call's name noted for the messages
    (``slave._call``), state fatal answered (``slave._dead``), any exception out through
    ``slave._escape`` (logged, the instance fatal, the binary's reference counts
    compensated, :class:`FmuFatal` raised)."""

    def deco(fn):
        ns = {"call": call, "fn": fn, "FATAL": FATAL}
        exec(
            compile(_GUARD.format(params=_positional(fn)), f"<fmi_entry {call}>", "exec"),  # noqa: S102
            ns,
        )  # our own template
        return functools.wraps(fn)(ns["entry"])

    return deco


def discard_reason(exc: Exception) -> str | None:
    """The policy for an exception of the core's step: the reason of an fmi2Discard (the
    state before the step restored), or None for fmi2Fatal (the instance cannot go on)."""
    if isinstance(exc, FmuFatal):
        return None
    if isinstance(exc, FmuInputError):
        return str(exc)
    if isinstance(exc, (OverflowError, ZeroDivisionError, FloatingPointError)):
        return f"the step overflows ({type(exc).__name__}: {exc})"
    if isinstance(exc, ArithmeticError):
        if "divergence guard" in str(exc):  # the loop diverges
            return None
        return f"the core cannot take this step ({type(exc).__name__}: {exc})"  # e.g. ill-posed
    if isinstance(exc, ValueError):  # e.g. no discrete design for this step size (numpy, scipy)
        return f"the core cannot take this step ({type(exc).__name__}: {exc})"
    return None  # an internal error
