"""FMU states of the pythonfmu slaves (fmi2Get/Set/Serialize/DeSerializeFMUstate).

A state is a JSON-able dict: the FMU's name and a digest of its variables, the lifecycle
phase, the times, every variable's value and the core's internal state.  A state of another
FMU, build, phase or structure is refused with its reason; one whose parameters differ
from the instance's rebuilds the core from them.  Serialisation never raises: bytes that
hold no state become an *invalid state* that fmi2SetFMUstate refuses, naming why.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math

from .fmi_states import RUNNING, STEP, STEP_FAILED, TERMINATED


def shape(x):
    """The structure of a (JSON-like) state: the same shape means the same layout."""
    if isinstance(x, dict):
        return ("d", tuple(sorted((str(k), shape(v)) for k, v in x.items())))
    if isinstance(x, (list, tuple)):
        return ("l", tuple(shape(v) for v in x))
    if isinstance(x, bool) or x is None:
        return type(x).__name__
    if isinstance(x, (int, float)):
        return "n"
    if isinstance(x, str):
        return ("s", x)  # names inside a state (e.g. the noise generator's) must match
    return type(x).__name__


def invalid_state(reason: str) -> dict:
    return {"__invalid__": reason}


def signature(slave) -> str:
    """A digest of the FMU's variables (value reference, type, causality, name), once per class."""
    cls = type(slave)
    sig = getattr(cls, "_sig_cache", None)
    if sig is None or sig[0] is not cls:
        text = "|".join(
            f"{vr}:{type(v).__name__}:{v.causality.name}:{v.name}" for vr, v in slave.vars.items()
        )
        sig = (cls, hashlib.sha256(text.encode()).hexdigest()[:16])
        cls._sig_cache = sig
    return sig[1]


def take(slave) -> dict:
    """fmi2GetFMUstate: every variable, the core's internal state, the times and the phase."""
    return {
        "__fmu__": type(slave).__name__,
        "__signature__": signature(slave),
        "__phase__": slave._phase,
        "__time__": [slave._t_start, slave._t_next],
        "__vars__": {v.name: getattr(slave, v.name) for v in slave.vars.values()},
        "__core__": copy.deepcopy(slave.core_state()),
    }


def refusal(slave, state) -> str | None:
    """Why ``state`` cannot be restored into this instance now (None: it can)."""
    me = type(slave).__name__
    if not isinstance(state, dict):
        return f"not an FMU state of {me} (a {type(state).__name__})"
    if "__invalid__" in state:
        return str(state["__invalid__"])
    if state.get("__fmu__") != me:
        return f"a state of {state.get('__fmu__')!r}, not of {me}"
    if state.get("__signature__") != signature(slave):
        return f"a state of another build of {me} (other variables)"
    phase = state.get("__phase__")
    if phase != slave._phase and not (phase in RUNNING and slave._phase in RUNNING):
        return f"a state taken in state {phase}, restored in state {slave._phase}: another lifecycle phase"
    vals = state.get("__vars__")
    if not isinstance(vals, dict) or set(vals) != set(slave.vars_by_name):
        return "its variables are not those of this FMU"
    times = state.get("__time__")
    if not (
        isinstance(times, list)
        and len(times) == 2
        and all(isinstance(t, (int, float)) and not isinstance(t, bool) and math.isfinite(t) for t in times)
    ):
        return f"its times {times!r} are not two finite numbers"
    for name, v in vals.items():
        kind = slave._kinds[name]
        if name in slave._fixed:
            msg = slave._param_error(name, kind, v)
            if msg:
                return msg
        elif kind == "integer" and not (isinstance(v, int) and not isinstance(v, bool)):
            return f"its {name} = {v!r} is not an integer"
        elif kind == "real" and not (isinstance(v, (int, float)) and not isinstance(v, bool)):
            return f"its {name} = {v!r} is not a number"
    has_core = slave._phase in (STEP, STEP_FAILED, TERMINATED)
    if has_core and shape(state.get("__core__")) != shape(slave.core_state()):
        return "another structure: its internal state has another layout than this instance's"
    if not has_core and state.get("__core__") is not None:
        return "it carries an internal state before initialisation"
    return None


def restore(slave, state) -> None:
    """fmi2SetFMUstate: ``state`` into the instance (refused through ``slave.fail``), the core
    rebuilt when the state's parameters differ from the ones it was built from."""
    why = refusal(slave, state)
    if why:
        slave.fail(f"fmi2SetFMUstate: state refused: {why}")
    vals = state["__vars__"]
    if slave._phase in RUNNING:  # the instance takes the state's phase (stepFailed -> stepComplete)
        slave._phase = STEP if state["__phase__"] == STEP else STEP_FAILED
    if slave._phase in (STEP, STEP_FAILED, TERMINATED):
        params = {n: vals[n] for n in sorted(slave._fixed)}
        if params != slave._core_params:  # the state's parameters: rebuild the core from them
            for n, v in params.items():
                setattr(slave, n, v)
            why = slave._constraint_error()
            if why:
                slave.fail(f"fmi2SetFMUstate: state refused: its parameters are invalid: {why}")
            try:
                slave.build_core()
            except Exception as exc:  # noqa: BLE001
                slave.fail(f"fmi2SetFMUstate: state refused: its parameters do not build: {exc}")
            slave._core_params = params
            if shape(state["__core__"]) != shape(slave.core_state()):
                slave.fail(
                    "fmi2SetFMUstate: state refused: its internal state does not match the "
                    "core built from its parameters"
                )
        slave.set_core_state(copy.deepcopy(state["__core__"]))
        slave._bind_kept_state()
    for name, v in vals.items():  # outputs readable at once, as they were
        setattr(slave, name, v)
    slave._t_start, slave._t_next = float(state["__time__"][0]), float(state["__time__"][1])


def to_bytes(state) -> bytes:
    """fmi2SerializeFMUstate (called by the binary on the class, without an instance): never
    raises; what cannot be written becomes an invalid state."""
    try:
        return json.dumps(state, allow_nan=True).encode("utf-8")
    except BaseException as exc:  # noqa: BLE001
        reason = f"fmi2SerializeFMUstate was given no FMU state of this FMU ({type(exc).__name__})"
        return json.dumps(invalid_state(reason)).encode("utf-8")


def from_bytes(data) -> dict:
    """fmi2DeSerializeFMUstate: never raises; bytes that are no state become an invalid
    state, which fmi2SetFMUstate refuses with its reason."""
    try:
        state = json.loads(bytes(data).decode("utf-8"))
        if isinstance(state, dict):
            return state
        return invalid_state(
            f"fmi2DeSerializeFMUstate: the bytes hold a {type(state).__name__}, not an FMU state"
        )
    except BaseException as exc:  # noqa: BLE001
        return invalid_state(
            f"fmi2DeSerializeFMUstate: the {len(data)} bytes are not a serialised "
            f"FMU state ({type(exc).__name__}: {str(exc)[:80]})"
        )
