"""The FMI 2.0 Co-Simulation state machine of the pythonfmu slaves (FMI 2.0.4, 4.2.4).

One table, :data:`CALLS`: the FMI functions that reach Python allowed in each state (as
the Reference-FMUs' ``fmi2Functions.c`` masks).  :data:`ALLOWED` reads it the other way
round (function -> states, in the order of :data:`STATES`, for the messages).  An
fmi2Discard of fmi2DoStep in stepComplete leaves the FMU's values untouched and the instance
in stepFailed (FMI 2.0: then terminate, get, an FMU state restored, reset), as the native
twins do (docs/drop-in.md "One error table").  Imports nothing.
"""

from __future__ import annotations

INSTANTIATED = "instantiated"
INIT = "initializationMode"
STEP = "stepComplete"
TERMINATED = "terminated"
STEP_FAILED = "stepFailed"
FATAL = "fatal"
#: the states, in lifecycle order
STATES = (INSTANTIATED, INIT, STEP, STEP_FAILED, TERMINATED, FATAL)
#: phases whose FMU states restore into one another (the instance takes the state's):
#: a state taken before a refused step brings a stepFailed instance back (FMI 2.0)
RUNNING = (STEP, STEP_FAILED)

#: fmi2Set* is two rows: a parameter (variability fixed, initial exact) before the end of
#: initialisation; an input from instantiation on (the standard's table lists inputs for
#: initialisation mode and stepComplete; importers such as fmpy set their start values
#: right after fmi2Instantiate, which changes nothing an input could break)
SET_PARAMETER_CALL = "fmi2Set(parameter)"
SET_INPUT_CALL = "fmi2Set(input)"

#: the functions allowed in each state; in state fatal none (every call answers fmi2Fatal)
CALLS = {
    INSTANTIATED: frozenset(
        {
            "fmi2SetupExperiment",
            "fmi2EnterInitializationMode",
            "fmi2GetFMUstate",
            "fmi2SetFMUstate",
            SET_PARAMETER_CALL,
            SET_INPUT_CALL,
        }
    ),
    INIT: frozenset(
        {
            "fmi2ExitInitializationMode",
            "fmi2Get",
            "fmi2GetFMUstate",
            "fmi2SetFMUstate",
            SET_PARAMETER_CALL,
            SET_INPUT_CALL,
        }
    ),
    STEP: frozenset(
        {"fmi2DoStep", "fmi2Terminate", "fmi2Get", "fmi2GetFMUstate", "fmi2SetFMUstate", SET_INPUT_CALL}
    ),
    STEP_FAILED: frozenset({"fmi2Terminate", "fmi2Get", "fmi2GetFMUstate", "fmi2SetFMUstate"}),
    TERMINATED: frozenset({"fmi2Get", "fmi2GetFMUstate", "fmi2SetFMUstate"}),
    FATAL: frozenset(),
}


def allowed_in(call: str) -> tuple:
    """The states in which ``call`` is allowed, in lifecycle order."""
    return tuple(s for s in STATES if call in CALLS[s])


#: function -> the states that allow it
ALLOWED = {
    call: allowed_in(call)
    for call in (
        "fmi2SetupExperiment",
        "fmi2EnterInitializationMode",
        "fmi2ExitInitializationMode",
        "fmi2DoStep",
        "fmi2Terminate",
        "fmi2Get",
        "fmi2GetFMUstate",
        "fmi2SetFMUstate",
    )
}
SET_PARAMETER = allowed_in(SET_PARAMETER_CALL)
SET_INPUT = allowed_in(SET_INPUT_CALL)

#: doStep: |currentCommunicationPoint - (last t + h)| <= T_RTOL * max(|last t + h|, h).
#: A master that computes t0 + k*h, or adds h to its last t, lands within a few ulps
#: (2**-52 relative) of our last t + h; 1e-9 accepts that with a margin of 10**6 and
#: still refuses a skipped or repeated step (an error of h) up to t = 10**9 h.
T_RTOL = 1e-9
