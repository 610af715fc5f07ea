"""Random FMI 2.0 call sequences against the project's FMUs, judged by the FMU error policy.

One *lifecycle* = fmi2Instantiate, a sequence of operations, fmi2FreeInstance.  An
operation is a tuple ``(name, i, x, y)``: ``name`` one of :data:`OPS`, ``i`` an integer
that picks a variable, a state, a variant, and ``x``, ``y`` two floats (values, times,
step sizes).  The same tuples come from ``random.Random`` (benchmarks/fmi_fuzz.py, the
long campaign) or from hypothesis strategies (tests/cosim/test_fuzz_fmi.py), and run in a
process of their own: a crash of the host is then a dead child, counted by the parent.

The oracle (:class:`Oracle`) follows each instance through the FMI 2.0 state machine
(instantiated, initializationMode, stepComplete, stepFailed, terminated, fatal) and
states, for every call, which statuses the policy allows (docs/fmu-errors.md,
docs/drop-in.md "One error table"; "Fatal" below is fmi2Error for a native twin, whose
lifecycle goes on from fmi2Reset after it, and every fmi2Discard of fmi2DoStep in
stepComplete leads to stepFailed, where a state taken in stepComplete brings it back):

* a call the state machine forbids: fmi2Fatal (fmi2DoStep: fmi2Discard), then every
  later call fmi2Fatal until fmi2Reset or fmi2FreeInstance;
* fmi2DoStep in stepComplete: fmi2Discard for a communication point that is not
  finite or not the end of the last step (relative tolerance 1e-9), a step size that
  is not finite and positive, a non-finite input; otherwise OK, or Discard (a step that
  would give a non-finite output), or fatal naming a divergence guard;
* fmi2Set* of an input: OK from instantiation on; of an output: Fatal; of a parameter:
  Fatal after initialisation, before it OK or Fatal (the oracle does not know every
  constraint), Fatal for a non-finite Real;
* fmi2SetFMUstate: Fatal for a state of another FMU or of another phase (stepComplete
  and stepFailed restore into one another), OK or Fatal (another structure) for a state
  of the same FMU and phase.

:class:`Twin` runs both kinds of one FMU op by op and compares their statuses.

Checked besides the status: a message at error level naming the call for every status
other than OK; no non-finite output with fmi2OK; outputs unchanged by a Discard;
outputs after fmi2SetFMUstate equal to those when the state was taken.
"""

from __future__ import annotations

import ctypes
import gc
import math
import random
import sys

from fmpy.fmi2 import (
    FMU2Slave,
    fmi2CallbackAllocateMemoryTYPE,
    fmi2CallbackFreeMemoryTYPE,
    fmi2CallbackFunctions,
    fmi2CallbackLoggerTYPE,
)

from nanopos.cosim.fmi_host import extracted

try:
    from fmpy import calloc, free
except ImportError:  # pragma: no cover
    from fmpy.fmi2 import calloc, free

OK, WARNING, DISCARD, ERROR, FATAL = 0, 1, 2, 3, 4
H = 5e-5
INST, INIT, STEP, TERM, DEAD = "instantiated", "initializationMode", "stepComplete", "terminated", "fatal"
FAILED = "stepFailed"
RUNNING = (STEP, FAILED)  # phases whose FMU states restore into one another
NATIVE_TOOL = "nanopos-fmu fmus/native/build_native.py"  # the native twins' generationTool

#: operations, repeated to weight them (stepping and inputs dominate a real run)
OPS = (
    ["doStep"] * 10
    + ["setInput"] * 6
    + ["getReal"] * 3
    + ["setParam"] * 3
    + ["getInteger", "getBoolean"]
    + ["setupExperiment", "enter", "exit"] * 2
    + ["terminate", "reset"]
    + ["getState"] * 2
    + ["setState"] * 2
    + ["serialize", "deserialize", "freeState"]
    + ["badVr", "setOutput", "setInteger", "setBoolean"]
)

#: values worth trying beside random floats
SPECIAL = [
    0.0,
    -0.0,
    1.0,
    -1.0,
    0.5,
    3.0,
    1e-3,
    12.0,
    5e-324,
    -5e-324,
    1e-310,
    2.2250738585072014e-308,
    1e-300,
    1e300,
    -1e308,
    1e308,
    1.7976931348623157e308,
    math.inf,
    -math.inf,
    math.nan,
    5e-5,
    1e-6,
]


class Raw:
    """One instance through fmpy's FMU2Slave: every call returns its status; logs kept."""

    def __init__(self, path, name):
        self.md, unzip = extracted(path)
        self.model = self.md.coSimulation.modelIdentifier
        #: the kind: a native twin refuses with fmi2Error, a pythonfmu FMU with fmi2Fatal (its
        #: binary cannot answer Error); docs/drop-in.md "One error table"
        self.native = (self.md.generationTool or "").startswith(NATIVE_TOOL)
        self.refused = ERROR if self.native else FATAL
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.logs: list[tuple[int, str]] = []

        def logger(env, inst, status, category, message):
            self.logs.append((int(status), message.decode("utf-8", "replace")))

        cb = fmi2CallbackFunctions()
        cb.logger = fmi2CallbackLoggerTYPE(logger)
        cb.allocateMemory = fmi2CallbackAllocateMemoryTYPE(calloc)
        cb.freeMemory = fmi2CallbackFreeMemoryTYPE(free)
        self._cb = cb
        self.fmu = FMU2Slave(
            guid=self.md.guid, unzipDirectory=unzip, modelIdentifier=self.model, instanceName=name
        )
        self.fmu.instantiate(callbacks=cb, loggingOn=True)
        self.live = True

    def call(self, fn, *args):
        """(status, result) of one FMI call."""
        try:
            return OK, fn(*args)
        except Exception as exc:  # fmpy's FMICallException carries the status
            st = getattr(exc, "status", None)
            if st is None:
                raise
            return int(st), None

    def free(self):
        if self.live:
            self.live = False
            self.fmu.fmi2FreeInstance(self.fmu.component)  # the library stays loaded


class Oracle:
    """What the policy allows for each call, following one instance's state."""

    def __init__(self, raw: Raw):
        self.raw = raw
        vs = raw.md.modelVariables
        self.inputs = [v for v in vs if v.causality == "input"]
        self.outputs = [v for v in vs if v.causality == "output"]
        self.params = [v for v in vs if v.causality == "parameter"]
        self.reals = [v for v in vs if v.type == "Real"]
        self.ints = [v for v in vs if v.type == "Integer"]
        self.bools = [v for v in vs if v.type == "Boolean"]
        self.reset()

    def reset(self):
        self.phase = INST
        self.t_next = 0.0
        self.t_start = 0.0
        self.inputs_finite = True
        self.input_values = {v.name: float(v.start or 0.0) for v in self.inputs}


class Fuzzer:
    """Runs lifecycles; ``violations`` collects what broke the policy."""

    def __init__(self, fmus: dict, max_states: int = 6):
        self.fmus = dict(fmus)  # model name -> path
        self.names = sorted(self.fmus)
        self.pool: list[tuple[object, dict]] = []  # (state, meta) shared by all instances
        self.blobs: list[tuple[bytes, dict]] = []
        self.max_states = max_states
        self.violations: list[dict] = []
        self.calls = 0
        self.steps = 0
        self.lifecycle = 0
        self.last_status = None

    # ---- bookkeeping ----------------------------------------------------------
    def violate(self, op, why, raw=None, logs=None):
        self.violations.append(
            {
                "lifecycle": self.lifecycle,
                "op": repr(op)[:200],
                "why": why,
                "logs": [m[:300] for _, m in (logs or [])][-4:],
                "model": raw.model if raw else None,
            }
        )

    def expect(self, op, st, allowed, raw, n_logs, call_name, need_words=None):
        logs = raw.logs[n_logs:]
        self.calls += 1
        self.last_status = st
        if st not in allowed:
            self.violate(op, f"{call_name}: status {st}, the policy allows {sorted(allowed)}", raw, logs)
            return
        if st != OK:
            # pythonfmu logs every refusal at error level; the native glue logs a Discard at
            # its own level (fmi2Discard), every other refusal at fmi2Error
            errs = [m for s, m in logs if s >= (DISCARD if raw.native and st == DISCARD else ERROR)]
            if not any(call_name in m for m in errs):
                self.violate(
                    op, f"{call_name}: status {st} without an error message naming the call", raw, logs
                )
            elif need_words and st == raw.refused and not any(w in m for m in errs for w in need_words):
                self.violate(op, f"{call_name}: fatal without a message naming {need_words}", raw, logs)

    def _outputs(self, raw, orc):
        """Output values (as the FMU answers them) or None if not readable now."""
        out = []
        for v in orc.outputs:
            fn = raw.fmu.getReal if v.type == "Real" else raw.fmu.getInteger
            st, val = raw.call(fn, [v.valueReference])
            if st != OK:
                return None
            out.append(val[0])
        return out

    def _check_outputs(self, op, raw, orc, what):
        """Every output finite with fmi2OK (in stepComplete / terminated)."""
        n = len(raw.logs)
        vals = self._outputs(raw, orc)
        if vals is None:
            self.violate(
                op, f"outputs not readable with OK in state {orc.phase} after {what}", raw, raw.logs[n:]
            )
            orc.phase = DEAD
            return None
        for v, x in zip(orc.outputs, vals, strict=False):
            if isinstance(x, float) and not math.isfinite(x):
                self.violate(op, f"output {v.name} = {x!r} with fmi2OK after {what}", raw)
        return vals

    # ---- one lifecycle --------------------------------------------------------
    def run_lifecycle(self, model_index: int, ops):
        name = self.names[model_index % len(self.names)]
        raw = Raw(self.fmus[name], f"fz{self.lifecycle}")
        orc = Oracle(raw)
        try:
            for op in ops:
                self.apply(raw, orc, op)
                if raw.native and orc.phase == DEAD:
                    # the glue goes on after a refusal, the oracle follows pythonfmu's fatal:
                    # start again from fmi2Reset (which must answer OK) and go on
                    self.apply(raw, orc, ("reset", 0, 0.0, 0.0))
        finally:
            raw.free()
            self.lifecycle += 1
        if self.lifecycle % 16 == 0:
            gc.collect()  # a reference-count fault surfaces here, in this lifecycle's process

    def _add_state(self, state, meta, raw):
        self.pool.append((state, meta))
        while len(self.pool) > self.max_states:
            old, _ = self.pool.pop(0)
            if old is not None:
                raw.call(raw.fmu.freeFMUstate, old)  # any live instance releases a state

    def apply(self, raw: Raw, orc: Oracle, op):
        kind, i, x, y = op
        f = raw.fmu
        n = len(raw.logs)
        dead = orc.phase == DEAD
        R = raw.refused
        fat = {R}
        self.last_status = None
        if kind == "setupExperiment":
            t0 = x if i % 3 == 0 else 0.0
            st, _ = raw.call(f.setupExperiment, None, t0, None)
            ok = orc.phase == INST and math.isfinite(t0)
            self.expect(op, st, {OK} if ok else fat, raw, n, "fmi2SetupExperiment")
            if st == OK:
                orc.t_start = orc.t_next = t0
            elif not dead:
                orc.phase = DEAD
        elif kind == "enter":
            st, _ = raw.call(f.enterInitializationMode)
            self.expect(op, st, {OK} if orc.phase == INST else fat, raw, n, "fmi2EnterInitializationMode")
            orc.phase = INIT if st == OK else DEAD
        elif kind == "exit":
            st, _ = raw.call(f.exitInitializationMode)
            self.expect(op, st, {OK, R} if orc.phase == INIT else fat, raw, n, "fmi2ExitInitializationMode")
            if st == OK:
                orc.phase = STEP
                orc.t_next = orc.t_start
                self._check_outputs(op, raw, orc, "fmi2ExitInitializationMode")
            else:
                orc.phase = DEAD
        elif kind == "terminate":
            st, _ = raw.call(f.terminate)
            self.expect(op, st, {OK} if orc.phase in RUNNING else fat, raw, n, "fmi2Terminate")
            orc.phase = TERM if st == OK else DEAD
        elif kind == "reset":
            st, _ = raw.call(f.reset)
            self.expect(op, st, {OK}, raw, n, "fmi2Reset")
            orc.reset()
        elif kind == "doStep":
            self._do_step(raw, orc, op)
        elif kind in ("setInput", "setParam", "setOutput", "setInteger", "setBoolean"):
            self._set(raw, orc, op)
        elif kind in ("getReal", "getInteger", "getBoolean", "badVr"):
            self._get(raw, orc, op)
        elif kind == "getState":
            st, state = raw.call(f.getFMUstate)
            self.expect(op, st, fat if dead else {OK}, raw, n, "fmi2GetFMUstate")
            if st == OK:
                outs = self._outputs(raw, orc) if orc.phase in (STEP, FAILED, TERM) else None
                self._add_state(
                    state,
                    {
                        "model": raw.model,
                        "phase": orc.phase,
                        "t_next": orc.t_next,
                        "t_start": orc.t_start,
                        "outputs": outs,
                        "owner": raw,
                        "inputs_finite": orc.inputs_finite,
                    },
                    raw,
                )
            elif not dead:
                orc.phase = DEAD
        elif kind == "setState":
            if not self.pool:
                return
            state, meta = self.pool[i % len(self.pool)]
            st, _ = raw.call(f.setFMUstate, state)
            phase = meta.get("phase")
            same = meta.get("model") == raw.model and (
                phase == orc.phase or (phase in RUNNING and orc.phase in RUNNING)
            )
            allowed = fat if dead or not same else {OK, R}
            self.expect(op, st, allowed, raw, n, "fmi2SetFMUstate")
            if st == OK:
                if orc.phase in RUNNING:
                    orc.phase = phase  # the instance takes the state's running phase
                orc.t_next, orc.t_start = meta["t_next"], meta["t_start"]
                orc.inputs_finite = meta["inputs_finite"]
                if meta["outputs"] is not None:
                    now = self._outputs(raw, orc)
                    want = meta["outputs"]
                    if now is None or any(not _same(a, b) for a, b in zip(now, want, strict=False)):
                        self.violate(
                            op,
                            f"outputs after fmi2SetFMUstate {now} differ from those when "
                            f"the state was taken {meta['outputs']}",
                            raw,
                        )
            else:
                orc.phase = DEAD
        elif kind == "serialize":
            if not self.pool:
                return
            state, meta = self.pool[i % len(self.pool)]
            st, blob = raw.call(f.serializeFMUstate, state)
            # pythonfmu: class level, always OK; native: a state this library does not hold
            # (of another FMU, freed, a placeholder) is refused, by fmi2SerializedFMUstateSize
            # (fmpy asks the size first) or fmi2SerializeFMUstate
            self.expect(op, st, {OK, R} if raw.native else {OK}, raw, n, "fmi2Serialize")
            if st == OK:
                self.blobs.append((bytes(blob), dict(meta)))
                del self.blobs[:-6]
        elif kind == "deserialize":
            if not self.blobs:
                blob, meta = b"", {"model": None}
            else:
                blob, meta = self.blobs[i % len(self.blobs)]
                meta = dict(meta)
            variant = (i // 7) % 5
            if variant == 1:  # truncated
                blob, meta = blob[: len(blob) // 2], {"model": None}
            elif variant == 2:  # garbage
                rnd = random.Random(i)
                blob, meta = bytes(rnd.randrange(256) for _ in range(1 + i % 200)), {"model": None}
            elif variant == 3:  # valid JSON, not a state
                blob, meta = b'{"__fmu__": "' + raw.model.encode() + b'", "x": [1, 2]}', {"model": None}
            st, state = raw.call(f.deSerializeFMUstate, blob)
            # pythonfmu: class level, always OK (fmi2SetFMUstate refuses the bytes); native:
            # bytes that are no state of this FMU are refused here
            self.expect(
                op,
                st,
                {OK, R} if raw.native and meta.get("model") != raw.model else {OK},
                raw,
                n,
                "fmi2DeSerializeFMUstate",
            )
            if st == OK:
                meta["owner"] = raw
                meta.setdefault("phase", None)
                self._add_state(state, meta, raw)
        elif kind == "freeState":
            if not self.pool:
                return
            state, meta = self.pool.pop(i % len(self.pool))
            st, _ = raw.call(f.freeFMUstate, state if state is not None else ctypes.c_void_p())
            # native: only a state of this library is freed (another FMU's is refused, unread)
            mine = meta.get("model") == raw.model or state is None
            self.expect(op, st, {OK} if mine or not raw.native else {R}, raw, n, "fmi2FreeFMUstate")
        else:  # pragma: no cover
            raise ValueError(kind)

    def _do_step(self, raw, orc, op):
        _, i, x, y = op
        f = raw.fmu
        R = raw.refused
        mode = i % 10
        tn = orc.t_next
        h = H if (i // 10) % 3 else y
        if mode <= 5:
            t = tn
        elif mode == 6:
            t = x
        elif mode == 7:
            t = tn - abs(h if math.isfinite(h) else H)  # backwards
        elif mode == 8:
            t = tn * (1.0 + 1e-12) if tn else 1e-300  # within the tolerance: valid
        else:
            t = tn + 10 * H  # a skipped stretch
        valid_time = math.isfinite(t) and abs(t - tn) <= 1e-9 * max(abs(tn), h if h > 0 else 0.0)
        valid = orc.phase == STEP and valid_time and 0.0 < h < math.inf and orc.inputs_finite
        before = self._outputs(raw, orc) if orc.phase == STEP else None
        was = orc.phase
        n = len(raw.logs)
        st, _ = raw.call(f.doStep, t, h, True)
        self.steps += 1
        if orc.phase == DEAD:
            allowed = {R}
        elif orc.phase != STEP:
            allowed = {DISCARD}
        elif valid:
            allowed = {OK, DISCARD, R}
        elif (
            math.isfinite(t)
            and 0.0 < h < math.inf
            and orc.inputs_finite
            and abs(t - tn) <= 1e-8 * max(abs(tn), h)
        ):
            allowed = {OK, DISCARD, R}  # at the edge of the tolerance: either answer is right
        else:
            allowed = {DISCARD}
        self.expect(
            op,
            st,
            allowed,
            raw,
            n,
            "fmi2DoStep",
            need_words=("divergence guard",) if orc.phase == STEP else None,
        )
        if st == OK:
            orc.t_next = t + h
            self._check_outputs(op, raw, orc, f"fmi2DoStep(t={t!r}, h={h!r})")
        elif st == DISCARD and was == STEP:
            orc.phase = FAILED  # FMI 2.0: fmi2Discard -> stepFailed, the values untouched
        if st == DISCARD and before is not None:
            after = self._outputs(raw, orc)
            if after is None or any(not _same(a, b) for a, b in zip(after, before, strict=False)):
                self.violate(op, f"a Discard changed the outputs: {before} -> {after}", raw)
        elif st == R:
            orc.phase = DEAD

    def _set(self, raw, orc, op):
        kind, i, x, y = op
        f = raw.fmu
        R = raw.refused
        n = len(raw.logs)
        if kind == "setInput":
            if not orc.inputs:
                return
            v = orc.inputs[i % len(orc.inputs)]
            val = x if (i // 5) % 3 == 0 else float(y if math.isfinite(y) and abs(y) < 1e3 else 1.0)
        elif kind == "setParam":
            ps = [p for p in orc.params if p.type == "Real"]
            v = ps[i % len(ps)]
            val = x if (i // 3) % 2 == 0 else float(v.start) * (1.0 + 0.01 * (i % 7))
        elif kind == "setOutput":
            outs = [o for o in orc.outputs if o.type == "Real"]
            v = outs[i % len(outs)]
            val = x
        elif kind == "setInteger":
            if not orc.ints:
                return
            v = orc.ints[i % len(orc.ints)]
            val = int(v.start or 0) if i % 2 else (i % 9) - 2
        else:
            if not orc.bools:
                return
            v = orc.bools[i % len(orc.bools)]
            val = bool(i % 2)
        call = {"Real": "fmi2SetReal", "Integer": "fmi2SetInteger", "Boolean": "fmi2SetBoolean"}[v.type]
        fn = {"Real": f.setReal, "Integer": f.setInteger, "Boolean": f.setBoolean}[v.type]
        st, _ = raw.call(fn, [v.valueReference], [val])
        if orc.phase == DEAD or v.causality == "output":
            allowed = {R}
        elif v.causality == "input":
            allowed = {OK} if orc.phase in (INST, INIT, STEP) else {R}
        else:  # parameter: before the end of initialisation, if the value is valid
            allowed = {OK, R} if orc.phase in (INST, INIT) else {R}
            if v.type == "Real" and not math.isfinite(val):
                allowed = {R}
        self.expect(op, st, allowed, raw, n, call)
        if st == OK and v.causality == "input":
            orc.input_values[v.name] = val
            orc.inputs_finite = all(math.isfinite(a) for a in orc.input_values.values())
        elif st != OK:
            orc.phase = DEAD

    def _get(self, raw, orc, op):
        kind, i, x, y = op
        f = raw.fmu
        R = raw.refused
        n = len(raw.logs)
        readable = orc.phase in (INIT, STEP, FAILED, TERM)
        if kind == "badVr":
            vr = 10_000 + i % 1000
            st, _ = raw.call(f.getReal if i % 2 else f.setReal, [vr], *([] if i % 2 else [[1.0]]))
            self.expect(op, st, {R}, raw, n, "fmi2GetReal" if i % 2 else "fmi2SetReal")
            orc.phase = DEAD
            return
        pool = {"getReal": orc.reals, "getInteger": orc.ints, "getBoolean": orc.bools}[kind]
        if not pool:
            return
        vs = [pool[(i + k) % len(pool)] for k in range(1 + i % 3)]
        fn = {"getReal": f.getReal, "getInteger": f.getInteger, "getBoolean": f.getBoolean}[kind]
        st, vals = raw.call(fn, [v.valueReference for v in vs])
        self.expect(
            op,
            st,
            {OK} if readable and orc.phase != DEAD else {R},
            raw,
            n,
            "fmi2" + kind[0].upper() + kind[1:],
        )
        if st != OK:
            orc.phase = DEAD
        elif orc.phase in (STEP, FAILED, TERM):
            for v, a in zip(vs, vals, strict=False):
                if v.causality == "output" and isinstance(a, float) and not math.isfinite(a):
                    self.violate(op, f"output {v.name} = {a!r} with fmi2OK", raw)


# ---- the FMI 3.0 twins of the native FMUs (build/fmus/fmi3) -----------------------------
class _Fmi3Calls:
    """The calls the engine makes, by their FMI 2.0 names, on an ``fmpy.fmi3.FMU3Slave``:
    setupExperiment keeps the start time for fmi3EnterInitializationMode (FMI 3.0 has no
    such call: it is no FMI call here), the rest map one to one."""

    def __init__(self, fmu):
        self.fmu = fmu
        self.t0 = 0.0

    def setupExperiment(self, tolerance, startTime, stopTime):  # noqa: N802, N803 (fmpy's names)
        self.t0 = startTime

    def enterInitializationMode(self):  # noqa: N802
        return self.fmu.enterInitializationMode(startTime=self.t0)

    def exitInitializationMode(self):  # noqa: N802
        return self.fmu.exitInitializationMode()

    def terminate(self):
        return self.fmu.terminate()

    def reset(self):
        self.t0 = 0.0
        return self.fmu.reset()

    def doStep(self, t, h, no_set=True):  # noqa: N802
        return self.fmu.doStep(t, h, no_set)

    def getReal(self, vr):  # noqa: N802
        return self.fmu.getFloat64(vr)

    def setReal(self, vr, values):  # noqa: N802
        return self.fmu.setFloat64(vr, values)

    def getInteger(self, vr):  # noqa: N802
        return self.fmu.getInt32(vr)

    def setInteger(self, vr, values):  # noqa: N802
        return self.fmu.setInt32(vr, values)

    def getBoolean(self, vr):  # noqa: N802
        return self.fmu.getBoolean(vr)

    def setBoolean(self, vr, values):  # noqa: N802
        return self.fmu.setBoolean(vr, values)

    def getFMUstate(self):  # noqa: N802
        return self.fmu.getFMUState()

    def setFMUstate(self, state):  # noqa: N802
        return self.fmu.setFMUState(state)

    def freeFMUstate(self, state):  # noqa: N802
        return self.fmu.freeFMUState(state)

    def serializeFMUstate(self, state):  # noqa: N802
        return self.fmu.serializeFMUState(state)

    def deSerializeFMUstate(self, blob):  # noqa: N802
        return self.fmu.deserializeFMUState(blob)


#: the FMI 3.0 function behind each call the engine names (the messages name these)
FMI3_NAMES = {
    "fmi2EnterInitializationMode": "fmi3EnterInitializationMode",
    "fmi2ExitInitializationMode": "fmi3ExitInitializationMode",
    "fmi2Terminate": "fmi3Terminate",
    "fmi2Reset": "fmi3Reset",
    "fmi2DoStep": "fmi3DoStep",
    "fmi2GetReal": "fmi3GetFloat64",
    "fmi2SetReal": "fmi3SetFloat64",
    "fmi2GetInteger": "fmi3GetInt32",
    "fmi2SetInteger": "fmi3SetInt32",
    "fmi2GetBoolean": "fmi3GetBoolean",
    "fmi2SetBoolean": "fmi3SetBoolean",
    "fmi2GetFMUstate": "fmi3GetFMUState",
    "fmi2SetFMUstate": "fmi3SetFMUState",
    "fmi2FreeFMUstate": "fmi3FreeFMUState",
    "fmi2SerializeFMUstate": "fmi3Serialize",
    "fmi2DeSerializeFMUstate": "fmi3DeserializeFMUState",
}
_FMI3_TYPES = {"Float64": "Real", "Int32": "Integer", "Boolean": "Boolean"}


class Raw3(Raw):
    """One instance of an FMI 3.0 FMU through fmpy's FMU3Slave (fmi3InstantiateCoSimulation,
    no event mode); ``fmu`` answers the engine's calls (``_Fmi3Calls``)."""

    def __init__(self, path, name):
        import copy

        from fmpy.fmi3 import FMU3Slave

        md, unzip = extracted(path)
        self.md = copy.copy(md)  # the oracle speaks FMI 2.0 type names (copies: md is shared)
        self.md.modelVariables = [copy.copy(v) for v in md.modelVariables]
        for v in self.md.modelVariables:
            v.type = _FMI3_TYPES.get(v.type, v.type)
        self.model = self.md.coSimulation.modelIdentifier
        self.vars = {v.name: v for v in self.md.modelVariables}
        self.logs: list[tuple[int, str]] = []

        def log_message(env, status, category, message):
            self.logs.append((int(status), message.decode("utf-8", "replace")))

        self.slave = FMU3Slave(
            guid=self.md.guid, unzipDirectory=unzip, modelIdentifier=self.model, instanceName=name
        )
        self.slave.instantiate(loggingOn=True, logMessage=log_message)
        self.fmu = _Fmi3Calls(self.slave)
        self.live = True

    def free(self):
        if self.live:
            self.live = False
            self.slave.fmi3FreeInstance(self.slave.component)  # the library stays loaded


STEP_FAILED, ERRORED = "stepFailed", "error"


class NativeFuzzer(Fuzzer):
    """Random call sequences against the FMI 3.0 twins, judged by the native FMUs' policy
    (docs/fmi3.md, the refusals of docs/drop-in.md): a call the state machine forbids or a bad
    argument answers fmi3Error, logs the call, and changes nothing (the instance stays in its
    state, never "dead"); fmi3DoStep answers fmi3Error for a communication point that is not
    the end of the last step or a step size that is not finite and positive, fmi3Discard for a
    non-finite input (the outputs unchanged, then only reads, states, terminate and reset); a
    valid step fmi3OK, or fmi3Discard (the model refuses it, outputs unchanged) or fmi3Error
    (the model fails: the error state); fmi3SetFMUState of a state of this model restores
    it, its phase included (the outputs those when it was taken), another model's is refused."""

    def run_lifecycle(self, model_index: int, ops):
        name = self.names[model_index % len(self.names)]
        raw = Raw3(self.fmus[name], f"fz{self.lifecycle}")
        orc = Oracle(raw)
        try:
            for op in ops:
                self.apply(raw, orc, op)
        finally:
            raw.free()
            self.lifecycle += 1

    def expect(self, op, st, allowed, raw, n_logs, call_name, need_words=None):
        """The status is one the policy allows; every status but fmi3OK comes with a message
        naming the call at its own level or worse (a discard is logged at fmi3Discard)."""
        call_name = FMI3_NAMES.get(call_name, call_name)
        logs = raw.logs[n_logs:]
        self.calls += 1
        if st not in allowed:
            self.violate(op, f"{call_name}: status {st}, the policy allows {sorted(allowed)}", raw, logs)
        elif st != OK and not any(call_name in m for s, m in logs if s >= min(st, ERROR)):
            self.violate(op, f"{call_name}: status {st} without a message naming the call", raw, logs)

    def _check_outputs(self, op, raw, orc, what):
        phase = orc.phase
        vals = super()._check_outputs(op, raw, orc, what)
        if orc.phase == DEAD:  # no "dead" state here: the failure is recorded, the phase stays
            orc.phase = phase
        return vals

    def apply(self, raw: Raw, orc: Oracle, op):  # noqa: C901 (one branch per operation, as Fuzzer.apply)
        kind, i, x, y = op
        f = raw.fmu
        n = len(raw.logs)
        err = {ERROR}
        readable = (INIT, STEP, STEP_FAILED, TERM, ERRORED)
        if kind == "setupExperiment":  # no FMI 3.0 call: the start time of the next initialisation
            t0 = x if i % 3 == 0 else 0.0
            f.setupExperiment(None, t0, None)
            orc.t_pending = t0
        elif kind == "enter":
            t0 = getattr(orc, "t_pending", 0.0)
            st, _ = raw.call(f.enterInitializationMode)
            self.expect(
                op,
                st,
                {OK} if orc.phase == INST and math.isfinite(t0) else err,
                raw,
                n,
                "fmi2EnterInitializationMode",
            )
            if st == OK:
                orc.phase, orc.t_start, orc.t_next = INIT, t0, t0
        elif kind == "exit":
            st, _ = raw.call(f.exitInitializationMode)
            self.expect(
                op, st, {OK, ERROR} if orc.phase == INIT else err, raw, n, "fmi2ExitInitializationMode"
            )
            if st == OK:
                orc.phase, orc.t_next = STEP, orc.t_start
                self._check_outputs(op, raw, orc, "fmi3ExitInitializationMode")
            elif orc.phase == INIT:
                orc.phase = ERRORED
        elif kind == "terminate":
            st, _ = raw.call(f.terminate)
            self.expect(op, st, {OK} if orc.phase in (STEP, STEP_FAILED) else err, raw, n, "fmi2Terminate")
            if st == OK:
                orc.phase = TERM
        elif kind == "reset":
            st, _ = raw.call(f.reset)
            self.expect(op, st, {OK}, raw, n, "fmi2Reset")
            orc.reset()
            orc.t_pending = 0.0
        elif kind == "doStep":
            self._do_step(raw, orc, op)
        elif kind in ("setInput", "setParam", "setOutput", "setInteger", "setBoolean"):
            self._set(raw, orc, op)
        elif kind == "badVr":
            vr = 10_000 + i % 1000
            st, _ = raw.call(f.getReal if i % 2 else f.setReal, [vr], *([] if i % 2 else [[1.0]]))
            self.expect(op, st, err, raw, n, "fmi2GetReal" if i % 2 else "fmi2SetReal")
        elif kind in ("getReal", "getInteger", "getBoolean"):
            pool = {"getReal": orc.reals, "getInteger": orc.ints, "getBoolean": orc.bools}[kind]
            if not pool:
                return
            vs = [pool[(i + k) % len(pool)] for k in range(1 + i % 3)]
            fn = {"getReal": f.getReal, "getInteger": f.getInteger, "getBoolean": f.getBoolean}[kind]
            st, vals = raw.call(fn, [v.valueReference for v in vs])
            self.expect(
                op, st, {OK} if orc.phase in readable else err, raw, n, "fmi2" + kind[0].upper() + kind[1:]
            )
            if st == OK and orc.phase in (STEP, TERM):
                for v, a in zip(vs, vals, strict=False):
                    if v.causality == "output" and isinstance(a, float) and not math.isfinite(a):
                        self.violate(op, f"output {v.name} = {a!r} with fmi3OK", raw)
        elif kind == "getState":
            st, state = raw.call(f.getFMUstate)
            self.expect(op, st, {OK}, raw, n, "fmi2GetFMUstate")
            if st == OK:
                outs = self._outputs(raw, orc) if orc.phase in (STEP, STEP_FAILED, TERM) else None
                self._add_state(
                    state,
                    {
                        "model": raw.model,
                        "phase": orc.phase,
                        "t_next": orc.t_next,
                        "t_start": orc.t_start,
                        "outputs": outs,
                        "owner": raw,
                        "inputs_finite": orc.inputs_finite,
                        "input_values": dict(orc.input_values),
                    },
                    raw,
                )
        elif kind == "setState":
            if not self.pool:
                return
            state, meta = self.pool[i % len(self.pool)]
            st, _ = raw.call(f.setFMUstate, state)
            ours = meta.get("model") == raw.model and meta.get("phase") is not None
            self.expect(op, st, {OK} if ours else err, raw, n, "fmi2SetFMUstate")
            if st == OK:
                orc.phase, orc.t_next, orc.t_start = meta["phase"], meta["t_next"], meta["t_start"]
                orc.inputs_finite = meta["inputs_finite"]
                orc.input_values = dict(meta["input_values"])
                if meta["outputs"] is not None:
                    now = self._outputs(raw, orc)
                    want = meta["outputs"]
                    if now is None or any(not _same(a, b) for a, b in zip(now, want, strict=False)):
                        self.violate(
                            op,
                            f"outputs after fmi3SetFMUState {now} differ from those when "
                            f"the state was taken {meta['outputs']}",
                            raw,
                        )
        elif kind == "serialize":
            if not self.pool:
                return
            state, meta = self.pool[i % len(self.pool)]
            st, blob = raw.call(f.serializeFMUstate, state)
            ours = meta.get("model") == raw.model and meta.get("phase") is not None
            self.expect(op, st, {OK} if ours else err, raw, n, "fmi2SerializeFMUstate")
            if st == OK:
                self.blobs.append((bytes(blob), dict(meta)))
                del self.blobs[:-6]
        elif kind == "deserialize":
            if not self.blobs:
                blob, meta = b"", {"model": None}
            else:
                blob, meta = self.blobs[i % len(self.blobs)]
                meta = dict(meta)
            variant = (i // 7) % 5
            if variant == 1:  # truncated
                blob, meta = blob[: len(blob) // 2], {"model": None}
            elif variant == 2:  # garbage
                rnd = random.Random(i)
                blob, meta = bytes(rnd.randrange(256) for _ in range(1 + i % 200)), {"model": None}
            elif variant == 3:  # not a state
                blob, meta = b'{"__fmu__": "' + raw.model.encode() + b'", "x": [1, 2]}', {"model": None}
            st, state = raw.call(f.deSerializeFMUstate, blob)
            ours = meta.get("model") == raw.model and meta.get("phase") is not None
            self.expect(op, st, {OK} if ours else err, raw, n, "fmi2DeSerializeFMUstate")
            if st == OK:
                meta["owner"] = raw
                self._add_state(state, meta, raw)
        elif kind == "freeState":
            if not self.pool:
                return
            state, meta = self.pool.pop(i % len(self.pool))
            st, _ = raw.call(f.freeFMUstate, state)
            self.expect(op, st, {OK}, raw, n, "fmi2FreeFMUstate")
        else:  # pragma: no cover
            raise ValueError(kind)

    def _do_step(self, raw, orc, op):
        _, i, x, y = op
        f = raw.fmu
        mode = i % 10
        tn = orc.t_next
        h = H if (i // 10) % 3 else y
        if mode <= 5:
            t = tn
        elif mode == 6:
            t = x
        elif mode == 7:
            t = tn - abs(h if math.isfinite(h) else H)
        elif mode == 8:
            t = tn * (1.0 + 1e-12) if tn else 1e-300
        else:
            t = tn + 10 * H
        good_args = math.isfinite(t) and 0.0 < h < math.inf
        tol = 1e-9 * max(abs(tn), h) if good_args else 0.0
        before = self._outputs(raw, orc) if orc.phase == STEP else None
        n = len(raw.logs)
        st, _ = raw.call(f.doStep, t, h, True)
        self.steps += 1
        # every refused step is fmi3Discard with everything untouched (docs/drop-in.md "One
        # error table"): outside step mode the state stays, from step mode it goes to step mode
        # after fmi3Discard
        if orc.phase != STEP:
            allowed = {DISCARD}
        elif not good_args or abs(t - tn) > 2 * tol:
            allowed = {DISCARD}
        elif abs(t - tn) > 0.5 * tol:
            allowed = {OK, DISCARD}  # at the edge of the tolerance: either answer is right
        elif not orc.inputs_finite:
            allowed = {DISCARD}
        else:
            allowed = {OK, DISCARD, ERROR}
        was = orc.phase
        self.expect(op, st, allowed, raw, n, "fmi2DoStep")
        if st == OK:
            orc.t_next = t + h
            self._check_outputs(op, raw, orc, f"fmi3DoStep(t={t!r}, h={h!r})")
        elif st == DISCARD and was == STEP:
            orc.phase = STEP_FAILED
            after = self._outputs(raw, orc)
            if before is not None and (
                after is None or any(not _same(a, b) for a, b in zip(after, before, strict=False))
            ):
                self.violate(op, f"a Discard changed the outputs: {before} -> {after}", raw)
        elif (
            was == STEP
            and allowed != {ERROR}
            and not any("not the end of the last step" in m for _, m in raw.logs[n:])
        ):
            orc.phase = ERRORED  # the model failed its step (not a refused communication point)

    def _set(self, raw, orc, op):
        kind, i, x, y = op
        f = raw.fmu
        n = len(raw.logs)
        if kind == "setInput":
            if not orc.inputs:
                return
            v = orc.inputs[i % len(orc.inputs)]
            val = x if (i // 5) % 3 == 0 else float(y if math.isfinite(y) and abs(y) < 1e3 else 1.0)
        elif kind == "setParam":
            ps = [p for p in orc.params if p.type == "Real"]
            v = ps[i % len(ps)]
            val = x if (i // 3) % 2 == 0 else float(v.start) * (1.0 + 0.01 * (i % 7))
        elif kind == "setOutput":
            outs = [o for o in orc.outputs if o.type == "Real"]
            v = outs[i % len(outs)]
            val = x
        elif kind == "setInteger":
            if not orc.ints:
                return
            v = orc.ints[i % len(orc.ints)]
            val = int(v.start or 0) if i % 2 else (i % 9) - 2
        else:
            if not orc.bools:
                return
            v = orc.bools[i % len(orc.bools)]
            val = bool(i % 2)
        call = {"Real": "fmi2SetReal", "Integer": "fmi2SetInteger", "Boolean": "fmi2SetBoolean"}[v.type]
        fn = {"Real": f.setReal, "Integer": f.setInteger, "Boolean": f.setBoolean}[v.type]
        st, _ = raw.call(fn, [v.valueReference], [val])
        settable = orc.phase in (INST, INIT, STEP)
        if v.causality == "output" or not settable:
            allowed = {ERROR}
        elif v.causality == "input":
            allowed = {OK}
        else:  # a fixed parameter: before the end of initialisation, if the value passes its check
            allowed = {OK, ERROR} if orc.phase in (INST, INIT) else {ERROR}
            if v.type == "Real" and not math.isfinite(val):
                allowed = {ERROR}
        self.expect(op, st, allowed, raw, n, call)
        if st == OK and v.causality == "input":
            orc.input_values[v.name] = val
            orc.inputs_finite = all(math.isfinite(a) for a in orc.input_values.values())


def fuzzer_for(fmus: dict, **kw) -> Fuzzer:
    """The engine for these FMUs: ``NativeFuzzer`` for FMI 3.0 FMUs, ``Fuzzer`` (the pythonfmu
    policy) for FMI 2.0 ones; the two kinds are not mixed in one run."""
    fmi3 = {str(extracted(p)[0].fmiVersion).startswith("3.") for p in fmus.values()}
    if len(fmi3) > 1:
        raise ValueError("FMI 2.0 and FMI 3.0 FMUs in one fuzz run: run them separately")
    return (NativeFuzzer if fmi3 == {True} else Fuzzer)(fmus, **kw)


#: marginal values the kinds decide differently for a numerical reason (see also
#: tests/native/test_parameter_extremes.py KNOWN_EDGE): (operation, the pythonfmu FMU's
#: status class, the native twin's, words of one of their messages).  Counted and
#: printed, never silent; each is a decision left open (docs/drop-in.md).
KNOWN_EDGES = [
    # kf_r below ~1.5e-154: kf_r**2 underflows to 0, the native Riccati solver needs R > 0
    ("exit", OK, "refused", "the Riccati equation has no stabilising solution"),
    # an undamped mode (zeta ~ 1e-300): the rounding of the native eigenvalue says unstable
    ("exit", OK, "refused", "makes the plant unstable: a pole with Re >= 0"),
    # a double pole (zeta = 1): native refuses poles closer than 1e-6 relative, the
    # pythonfmu plant 1e-9 (a double root splits by ~1e-8 in floating point)
    ("exit", OK, "refused", "repeated poles (two closer than 1e-6 of the largest)"),
    # h near DBL_MAX: the native modal discretisation gives inf * 0 = NaN, numpy 0
    ("doStep", OK, DISCARD, "gives a non-finite output"),
    # a step size of ~1e-73 s: the observer's F is the identity to rounding; scipy's
    # Riccati solver still finds a solution, the native one does not (fmi2Discard)
    ("doStep", OK, DISCARD, "the Riccati equation has no stabilising solution"),
    # a controller step of ~1e272 s: scipy's observer build overflows (ValueError, Discard),
    # the native balanced matrix exponential does not: it steps, or meets its divergence
    # guard (the loop at that step diverges)
    ("doStep", DISCARD, OK, "array must not contain infs or NaNs"),
    ("doStep", DISCARD, "refused", "array must not contain infs or NaNs"),
]


class Twin:
    """Both kinds of one FMU on the same call sequences (docs/drop-in.md "One error table"):
    each lifecycle runs op by op on a pythonfmu instance and on its native twin, each
    judged by the oracle above, and the two statuses of every call must be equal,
    fmi2Error of the native twin standing for fmi2Fatal of the pythonfmu one (its binary
    cannot answer Error). After a refusal (pythonfmu then answers fmi2Fatal to
    everything, the native twin goes on as if the call had not been made) both start
    again from fmi2Reset, judged too, and the comparison goes on. One documented
    difference is not counted: the pythonfmu FMU serialises and deserialises on the
    class, without an instance, so it answers fmi2OK to bytes or states that are none of
    its own, which the native twin refuses there; the pythonfmu refusal comes at
    fmi2SetFMUstate. FMU states are kept per model (a state of another FMU is the
    harness's and the oracle's subject)."""

    def __init__(self, pairs: dict):
        self.pairs = dict(pairs)  # model name -> (pythonfmu path, native path)
        self.names = sorted(self.pairs)
        self.py = Fuzzer({m: p for m, (p, _) in self.pairs.items()})
        self.nat = Fuzzer({m: q for m, (_, q) in self.pairs.items()})
        self._pools = {m: ([], [], [], []) for m in self.names}
        self.differences: list[dict] = []
        self.compared = 0
        self.documented = 0
        self.known: dict[str, int] = {}
        self.lifecycle = 0

    @property
    def violations(self):
        return self.py.violations + self.nat.violations + self.differences

    def _reset(self, rp, op_, rn, on_):
        reset = ("reset", 0, 0.0, 0.0)
        self.py.apply(rp, op_, reset)
        self.nat.apply(rn, on_, reset)

    def run_lifecycle(self, model_index: int, ops):
        name = self.names[model_index % len(self.names)]
        self.py.pool, self.py.blobs, self.nat.pool, self.nat.blobs = self._pools[name]
        self.py.lifecycle = self.nat.lifecycle = self.lifecycle
        rp = Raw(self.pairs[name][0], f"tp{self.lifecycle}")
        rn = Raw(self.pairs[name][1], f"tn{self.lifecycle}")
        op_, on_ = Oracle(rp), Oracle(rn)
        try:
            for op in ops:
                self.py.apply(rp, op_, op)
                self.nat.apply(rn, on_, op)
                sp, sn = self.py.last_status, self.nat.last_status
                # keep the native pools aligned with the pythonfmu ones: where the native
                # twin refused what pythonfmu's class-level hook took, a placeholder
                if op[0] == "deserialize" and sp == OK and sn != OK:
                    self.nat._add_state(None, {"model": None, "phase": None, "owner": rn}, rn)
                elif op[0] == "serialize" and sp == OK and sn != OK:
                    self.nat.blobs.append((b"", {"model": None}))
                    del self.nat.blobs[:-6]
                if sp is None and sn is None:
                    continue
                cp = "refused" if sp in (ERROR, FATAL) else sp
                cn = "refused" if sn in (ERROR, FATAL) else sn
                self.compared += 1
                if cp == cn:
                    if cp == "refused":  # both start again from fmi2Reset (judged) and go on
                        self._reset(rp, op_, rn, on_)
                    continue
                if op[0] in ("serialize", "deserialize") and cp == OK and cn == "refused":
                    self.documented += 1
                    continue
                edge = next(
                    (
                        w
                        for k, a, b, w in KNOWN_EDGES
                        if k == op[0]
                        and cp == a
                        and cn == b
                        and any(w in m for _, m in rp.logs[-3:] + rn.logs[-3:])
                    ),
                    None,
                )
                if edge is not None:
                    self.known[edge] = self.known.get(edge, 0) + 1
                    self._reset(rp, op_, rn, on_)
                    continue
                self.differences.append(
                    {
                        "lifecycle": self.lifecycle,
                        "model": name,
                        "op": repr(op)[:200],
                        "why": f"pythonfmu answered {sp}, native {sn}",
                        "logs": [m[:300] for _, m in (rp.logs[-2:] + rn.logs[-2:])],
                    }
                )
                break
        finally:
            rp.free()
            rn.free()
            self.lifecycle += 1
        if self.lifecycle % 16 == 0:
            gc.collect()


def _same(a, b) -> bool:
    return a == b or (isinstance(a, float) and isinstance(b, float) and math.isnan(a) and math.isnan(b))


# ---- random operations (the long campaign) ------------------------------------------
def random_value(rnd: random.Random) -> float:
    r = rnd.random()
    if r < 0.5:
        return rnd.choice(SPECIAL)
    if r < 0.8:
        return rnd.uniform(-20.0, 20.0)
    return math.ldexp(rnd.uniform(-1.0, 1.0), rnd.randint(-1074, 1023))


def random_lifecycle(rnd: random.Random, max_ops: int = 40):
    """A lifecycle that usually gets to stepping: a prelude then random operations."""
    ops = []
    if rnd.random() < 0.8:
        ops += [("setupExperiment", 1, 0.0, 0.0), ("enter", 0, 0.0, 0.0)]
        ops += [
            ("setParam", rnd.randrange(10**6), random_value(rnd), random_value(rnd))
            for _ in range(rnd.randrange(3))
        ]
        ops += [("exit", 0, 0.0, 0.0)]
    for _ in range(rnd.randrange(max_ops)):
        ops.append((rnd.choice(OPS), rnd.randrange(10**6), random_value(rnd), random_value(rnd)))
    return ops


def main(argv=None) -> int:
    """Child process: ``python fmi_fuzz_engine.py SEED FIRST COUNT FMU...``; prints
    ``start k`` before lifecycle k, one ``violation {...}`` line per violation and a
    final ``done calls steps`` line."""
    import json

    argv = sys.argv[1:] if argv is None else argv
    seed, first, count = int(argv[0]), int(argv[1]), int(argv[2])
    twin = argv[3:4] == ["--twin"]
    paths = argv[4:] if twin else argv[3:]
    fmus = {}
    for p in paths:
        md, _ = extracted(p)
        fmus.setdefault(md.coSimulation.modelIdentifier, []).append(p)
    if twin:  # pairs: the pythonfmu FMU, then its native twin
        fz = Twin({m: tuple(ps) for m, ps in fmus.items()})
    else:
        fz = fuzzer_for({m: ps[0] for m, ps in fmus.items()})
    for k in range(first, first + count):
        rnd = random.Random(seed * 1_000_003 + k)
        fz.lifecycle = k
        print(f"start {k}", flush=True)
        n_viol = len(fz.violations)
        fz.run_lifecycle(rnd.randrange(len(fmus)), random_lifecycle(rnd))
        for v in fz.violations[n_viol:]:
            print("violation " + json.dumps(v), flush=True)
    if twin:
        calls, steps = fz.py.calls + fz.nat.calls, fz.py.steps + fz.nat.steps
        print(f"twin {fz.compared} {fz.documented} {json.dumps(fz.known)}", flush=True)
    else:
        calls, steps = fz.calls, fz.steps
    print(f"done {calls} {steps}", flush=True)
    sys.stdout.flush()
    import os

    os._exit(0)  # pythonfmu's binaries may abort in the exit handlers (docs/drop-in.md)


if __name__ == "__main__":
    main()
