"""Fixed-step co-simulation master for FMI 2.0 Co-Simulation FMUs (fmpy).

The master drives every FMU through :class:`nanopos.cosim.fmi_host.FmuInstance`
(``fmpy.fmi2.FMU2Slave``; each archive extracted once per process, value
references looked up by name) at one fixed communication step ``h``
(50 us = 20 kHz in every scenario of the project).

Semantics (see :func:`cosimulate` and ``docs/master.md``)
----------------------------------------------------------
* Time is ``t_k = t_start + k*h``, never accumulated; ``N = (t_stop - t_start)/h``
  must be an integer up to 1e-9 relative.
* ``cur[c]`` are the outputs of FMU ``c`` as FMI defines them: read at ``t0``
  after initialisation, then read again right after each ``doStep(t_k, h)``,
  i.e. the values at ``t_{k+1}``.  Row ``k`` of the result holds ``cur`` at
  ``t_k`` for every recorded signal (rows ``k = 0..N``, ``time`` first).
* **Gauss-Seidel** (default): at ``t_k`` the FMUs step one after the other in
  ``order``.  An input connected to an FMU that has *already stepped at t_k*
  takes that FMU's new output; every other input takes the output at ``t_k``.
  FMUs with no connected input (signal sources such as ScanReference) are
  always read at ``t_k``: their value at ``t_k`` depends on nothing, so their
  place in ``order`` does not matter (as if they stepped last).
  With order ``reference -> controller -> plant`` this is the sampled-data loop
  of a real digital controller: at ``t_k`` the controller reads ``y_ref(t_k)``
  and ``y_s(t_k)``, computes ``u_k`` in its step, and the plant holds ``u_k``
  over ``[t_k, t_k + h]``.  In the result, ``ctrl.u`` at row ``k`` is
  therefore ``u_{k-1}``, the command that acted over ``[t_{k-1}, t_k]``.
* **Jacobi**: every FMU steps on the outputs at ``t_k`` (the previous
  communication point's results); order is irrelevant.  For the loop above the
  plant then holds ``u_{k-1}`` over ``[t_k, t_k + h]``: one sample (50 us) of
  extra loop delay compared with Gauss-Seidel.
* Get/set calls are batched: one ``fmi2GetReal`` per FMU per step with every
  value reference needed (connections and records), one ``fmi2SetReal`` per
  FMU with all its connected inputs, plus one ``fmi2GetInteger`` /
  ``fmi2GetBoolean`` for FMUs with recorded Integer / Boolean signals.
* A status worse than fmi2Warning raises :class:`FmiError` naming the FMU
  instance, the call and the simulated time, with the FMU's log messages.
  Every instance is freed on every exit path.
"""

from __future__ import annotations

import ctypes
import math
from pathlib import Path

import numpy as np

from .fmi_host import STATUS_NAMES, FmiError, FmuInstance, is_fmi3, type_name

__all__ = ["cosimulate", "plan_connections", "split_name", "FmiError", "COUPLINGS"]

COUPLINGS = ("gauss-seidel", "jacobi")

#: the FMI calls of the hot loop, and the FMI 3.0 call behind each (docs/fmi3.md)
FMI2_CALLS = ("fmi2GetReal", "fmi2SetReal", "fmi2GetInteger", "fmi2GetBoolean", "fmi2DoStep")
FMI3_CALLS = {
    "fmi2GetReal": "fmi3GetFloat64",
    "fmi2SetReal": "fmi3SetFloat64",
    "fmi2GetInteger": "fmi3GetInt32",
    "fmi2GetBoolean": "fmi3GetBoolean",
    "fmi2DoStep": "fmi3DoStep",
}

_CTYPES = {"Real": ctypes.c_double, "Integer": ctypes.c_int, "Boolean": ctypes.c_int}
_DTYPES = {"Real": np.float64, "Integer": np.int64, "Boolean": np.bool_}


def split_name(dotted: str) -> tuple[str, str]:
    """Split the dotted name ``dotted`` of a variable: ``"plant.y_s"`` -> ``("plant", "y_s")``.

    A ValueError names ``dotted`` when it is not ``component.variable``."""
    if not isinstance(dotted, str) or "." not in dotted:
        raise ValueError(f"{dotted!r} is not a dotted name 'component.variable'")
    comp, var = dotted.split(".", 1)
    if not comp or not var:
        raise ValueError(f"{dotted!r} is not a dotted name 'component.variable'")
    return comp, var


def steps_of(t_start: float, t_stop: float, h: float) -> int:
    """Number of communication steps N with t_start + N*h == t_stop (to 1e-9 relative)."""
    for name, v in (("t_start", t_start), ("t_stop", t_stop), ("h", h)):
        if not math.isfinite(v):
            raise ValueError(f"{name} = {v!r} is not finite")
    if not h > 0:
        raise ValueError(f"step h = {h!r} s must be > 0")
    if not t_stop > t_start:
        raise ValueError(f"t_stop = {t_stop!r} s must be > t_start = {t_start!r} s")
    n = round((t_stop - t_start) / h)
    if n < 1 or abs(t_start + n * h - t_stop) > 1e-9 * max(abs(t_stop), h):
        raise ValueError(
            f"(t_stop - t_start) / h = {(t_stop - t_start) / h!r} is not a whole "
            f"number of steps (t_start {t_start!r}, t_stop {t_stop!r}, h {h!r})"
        )
    return n


def plan_connections(variables: dict, connections, record, coupling="gauss-seidel", order=None):
    """Check names and work out the data flow (shared with :mod:`nanopos.cosim.loop`).

    ``variables`` maps component -> {variable name: (causality, type)};
    ``connections``, ``record``, ``coupling`` and ``order`` are those of
    :func:`cosimulate`.  A ValueError names the first bad name.  Returns
    ``(order, conns, record, fresh)`` with ``conns`` a list of
    ``(src, svar, dst, dvar)``, ``record`` a list of ``(comp, var)`` and
    ``fresh`` the set of connection indices whose destination takes the
    source's new output (Gauss-Seidel, source stepped earlier).
    """
    if coupling not in COUPLINGS:
        raise ValueError(f"coupling = {coupling!r} must be one of {list(COUPLINGS)}")
    names = list(variables)
    if order is None:
        order = names
    order = list(order)
    if sorted(order) != sorted(names):
        raise ValueError(f"order = {order!r} must list every component exactly once: {names}")

    def lookup(dotted, causalities, role):
        comp, var = split_name(dotted)
        if comp not in variables:
            raise ValueError(f"{role} {dotted!r}: no component {comp!r}; components: {names}")
        if var not in variables[comp]:
            raise ValueError(
                f"{role} {dotted!r}: component {comp!r} has no variable {var!r}; "
                f"has {sorted(variables[comp])}"
            )
        caus, typ = variables[comp][var]
        if causalities and caus not in causalities:
            raise ValueError(
                f"{role} {dotted!r}: variable {var!r} has causality {caus!r}, "
                f"needs {' or '.join(causalities)}"
            )
        return comp, var, typ

    conns, seen = [], {}
    for c in connections:
        if not (isinstance(c, (tuple, list)) and len(c) == 2):
            raise ValueError(f"connection {c!r} must be a pair (source, destination)")
        s, sv, st = lookup(c[0], ("output",), "connection source")
        d, dv, dt = lookup(c[1], ("input",), "connection destination")
        if st != "Real" or dt != "Real":
            raise ValueError(
                f"connection {c[0]} -> {c[1]}: only Real variables can be connected ({st} -> {dt})"
            )
        if (d, dv) in seen:
            raise ValueError(f"input {c[1]!r} is connected twice ({seen[(d, dv)]} and {c[0]})")
        if s == d:
            raise ValueError(f"connection {c[0]} -> {c[1]} connects a component to itself")
        seen[(d, dv)] = c[0]
        conns.append((s, sv, d, dv))
    rec = []
    for r in record:
        comp, var, _ = lookup(r, ("output", "parameter", "local", "calculatedParameter"), "record")
        if (comp, var) in rec:
            raise ValueError(f"record {r!r} is listed twice")
        rec.append((comp, var))
    has_inputs = {d for _, _, d, _ in conns}
    pos = {c: i for i, c in enumerate(order)}
    fresh = set()
    if coupling == "gauss-seidel":
        for i, (s, _, d, _) in enumerate(conns):
            if s in has_inputs and pos[s] < pos[d]:
                fresh.add(i)
    return order, conns, rec, fresh


class _Comp:
    """Per-FMU hot-path data: raw FMI functions and preallocated ctypes arrays."""

    def __init__(self, name, inst: FmuInstance):
        self.name, self.inst = name, inst
        # Hot path: the same library through ctypes.PyDLL (the call keeps the GIL,
        # which a pythonfmu binary takes straight back anyway) with prebuilt ctypes
        # arguments and no argtypes conversion: about 1 us less per FMI call.
        lib = ctypes.PyDLL(inst.fmu.dll._name)
        self.fmi3 = inst.fmi3
        fns = {}
        for name in FMI3_CALLS.values() if self.fmi3 else FMI2_CALLS:
            f = getattr(lib, name)
            f.restype = ctypes.c_int
            fns[name] = f
        self.c = ctypes.c_void_p(inst.fmu.component)
        if self.fmi3:
            self._bind_fmi3(fns)
        else:
            self.getReal, self.setReal = fns["fmi2GetReal"], fns["fmi2SetReal"]
            self.getInteger, self.getBoolean = fns["fmi2GetInteger"], fns["fmi2GetBoolean"]
            self.doStep = fns["fmi2DoStep"]
        self.out_names: list[str] = []  # Real variables read each step
        self.int_names: list[str] = []
        self.bool_names: list[str] = []
        self.in_names: list[str] = []

    def _bind_fmi3(self, fns):
        """The FMI 3.0 calls behind the FMI 2.0 signatures the loop uses: nValues = the number of
        value references (scalars), fmi3DoStep's four results into buffers of this FMU (the
        native twins never ask for an event, a stop or an early return)."""
        g, s = fns["fmi3GetFloat64"], fns["fmi3SetFloat64"]
        gi, gb, ds = fns["fmi3GetInt32"], fns["fmi3GetBoolean"], fns["fmi3DoStep"]
        self._step_out = [ctypes.c_bool(), ctypes.c_bool(), ctypes.c_bool(), ctypes.c_double()]
        out = [ctypes.byref(x) for x in self._step_out]
        self.getReal = lambda c, vr, n, val: g(c, vr, n, val, n)
        self.setReal = lambda c, vr, n, val: s(c, vr, n, val, n)
        self.getInteger = lambda c, vr, n, val: gi(c, vr, n, val, n)
        self.getBoolean = lambda c, vr, n, val: gb(c, vr, n, val, n)
        # no_set: the loop's c_int(1), passed as is (a C bool parameter reads the int 1 as true)
        self.doStep = lambda c, t, h, no_set: ds(c, t, h, no_set, *out)

    def finish(self):
        vr = self.inst.vr
        self.n_out, self.n_in = len(self.out_names), len(self.in_names)
        self.n_out_arg, self.n_in_arg = ctypes.c_size_t(self.n_out), ctypes.c_size_t(self.n_in)
        self.n_int_arg = ctypes.c_size_t(len(self.int_names))
        self.n_bool_arg = ctypes.c_size_t(len(self.bool_names))
        self.out_vr = (ctypes.c_uint * self.n_out)(*[vr(n) for n in self.out_names])
        self.out_val = (ctypes.c_double * self.n_out)()
        self.in_vr = (ctypes.c_uint * self.n_in)(*[vr(n) for n in self.in_names])
        self.in_val = (ctypes.c_double * self.n_in)()
        self.int_vr = (ctypes.c_uint * len(self.int_names))(*[vr(n) for n in self.int_names])
        self.int_val = (ctypes.c_int * len(self.int_names))()
        self.bool_vr = (ctypes.c_uint * len(self.bool_names))(*[vr(n) for n in self.bool_names])
        self.bool_val = ((ctypes.c_bool if self.fmi3 else ctypes.c_int) * len(self.bool_names))()

    def fail(self, what, status, t):
        said = "; ".join(m.strip() for s, m in self.inst.logs[-3:]) or "no log message"
        return FmiError(
            f"FMU instance {self.inst.name!r} ({self.inst.path.name}): {what} returned "
            f"{STATUS_NAMES.get(status, status)} at t = {t:.9g} s [{said}]"
        )

    def read(self, t):
        if self.n_out:
            st = self.getReal(self.c, self.out_vr, self.n_out_arg, self.out_val)
            if st > 1:
                raise self.fail(f"{self.call_name('fmi2GetReal')}({', '.join(self.out_names)})", st, t)
        return self.out_val[:]

    def call_name(self, fmi2_name: str) -> str:
        """The FMI function this FMU answers for the FMI 2.0 call (fmi2GetReal -> fmi3GetFloat64)."""
        return FMI3_CALLS[fmi2_name] if self.fmi3 else fmi2_name

    def read_discrete(self, t):
        ints = bools = ()
        if self.int_names:
            st = self.getInteger(self.c, self.int_vr, self.n_int_arg, self.int_val)
            if st > 1:
                raise self.fail(f"{self.call_name('fmi2GetInteger')}({', '.join(self.int_names)})", st, t)
            ints = self.int_val[:]
        if self.bool_names:
            st = self.getBoolean(self.c, self.bool_vr, self.n_bool_arg, self.bool_val)
            if st > 1:
                raise self.fail(f"{self.call_name('fmi2GetBoolean')}({', '.join(self.bool_names)})", st, t)
            bools = self.bool_val[:]
        return ints, bools


def _variables(md) -> dict:
    """{name: (causality, type)}, the types as FMI 2.0 names them (an FMI 3.0 Float64 is a Real)."""
    fmi3 = is_fmi3(md)
    return {v.name: (v.causality, type_name(v, fmi3)) for v in md.modelVariables}


def cosimulate(
    components: dict,
    connections,
    t_start: float,
    t_stop: float,
    h: float,
    record,
    coupling: str = "gauss-seidel",
    order=None,
    *,
    progress=None,
    instance_prefix: str = "",
    fast_loop: bool | None = None,
    scales: dict | None = None,
) -> np.ndarray:
    """Co-simulate FMI 2.0 Co-Simulation FMUs at the fixed step ``h``.

    Parameters
    ----------
    components : dict
        ``{"plant": (fmu_path, {param: value}), ...}``: instance name -> FMU
        file and start values set in initialisation mode (by name).
    connections : list of (str, str)
        ``("ctrl.u", "plant.u")``: output -> input, Real variables, by name.
        An input connected to nothing keeps its start value.
    t_start, t_stop, h : float
        Start, stop [s] and communication step [s]; ``t_k = t_start + k*h``;
        ``(t_stop - t_start) / h`` must be a whole number ``N``.
    record : list of str
        Dotted names (``"plant.y"``) of outputs (or parameters) to record.
    coupling : {"gauss-seidel", "jacobi"}
        See the module docstring.  Gauss-Seidel: an input takes the new output
        of an FMU that stepped earlier at ``t_k`` (except FMUs without inputs,
        read at ``t_k``); Jacobi: every input takes the output at ``t_k``
        (one step of extra delay around every loop).
    order : list of str, optional
        Stepping order for Gauss-Seidel (default: the order of ``components``).
    progress : callable, optional
        Called as ``progress(k, N)`` every 1000 steps.
    instance_prefix : str
        Prefix of the FMI instance names (helps logs of parallel runs).
    fast_loop : bool, optional
        When every FMU is a native one (no Python inside an FMI call) the step
        loop runs in C (``fastloop.c``: the same calls in the same order, so the
        same results); ``None`` (default) uses it when it can, ``False`` never,
        ``True`` requires it.
    scales : dict, optional
        ``{component: {variable: factor}}``: unit conversions at an FMU's boundary
        (a user FMU in other units, :mod:`nanopos.experiments.own_fmu`): an input is
        set to the loop's value times ``factor``, an output is read as the FMU's value
        times ``factor``.  Runs the Python step loop.

    Returns
    -------
    numpy structured array of N + 1 rows (``t_0 .. t_N``): field ``time``
    first, then one field per recorded dotted name; row k holds each output at
    ``t_k`` (for a sampled-data controller's ``u``: the command held over
    ``[t_{k-1}, t_k]``).  Compatible with ``fmpy.util.write_csv``.

    Raises
    ------
    ValueError
        Bad names, coupling, order or times (before any FMU is instantiated).
    FmiError
        A status worse than fmi2Warning; the message names the FMU instance,
        the call and the simulated time.
    """
    n_steps = steps_of(t_start, t_stop, h)
    paths, variables = _describe(components)
    order, conns, rec, fresh = plan_connections(variables, connections, record, coupling, order)
    for c, v in rec:
        if variables[c][v][1] not in _DTYPES:
            raise ValueError(
                f"record {c}.{v}: type {variables[c][v][1]} cannot be recorded (Real, Integer, Boolean)"
            )

    insts: dict[str, FmuInstance] = {}
    try:
        for name in components:
            insts[name] = FmuInstance(
                paths[name], instance_prefix + name, components[name][1], start_time=t_start, stop_time=t_stop
            )
        comps = {n: _Comp(n, insts[n]) for n in components}
        plan = _plan_io(comps, variables, order, conns, rec, fresh)
        if scales:  # own-FMU hook: unit conversions, in the Python loop only
            from .scaled_io import apply_scales

            apply_scales(comps, scales)
        lib = _fast_loop_library(insts) if fast_loop is not False and not scales else None
        if fast_loop and lib is None:
            raise ValueError(
                "fast_loop=True needs native FMUs only and the compiled step loop "
                "(libnanopos_loop.so beside them, built by build_fmus.py)"
            )
        if lib is not None:
            rows = _run_loop_c(lib, comps, plan, t_start, h, n_steps, progress, len(rec))
        else:
            rows = _run_loop(comps, plan, t_start, h, n_steps, progress)
    finally:
        for inst in insts.values():
            inst.free()
    return _result_array(rows, rec, variables, t_start, h, n_steps + 1)


def _describe(components: dict) -> tuple[dict, dict]:
    """FMU path and ``{variable: (causality, type)}`` of every component; the start
    values it will get are checked against its variables."""
    from .fmi_host import extracted

    paths, variables = {}, {}
    for name, spec in components.items():
        if not (isinstance(spec, (tuple, list)) and len(spec) == 2):
            raise ValueError(f"component {name!r}: {spec!r} must be (fmu_path, params)")
        path = Path(spec[0])
        if not path.is_file():
            raise ValueError(f"component {name!r}: FMU file {str(path)!r} does not exist")
        paths[name] = path
        variables[name] = _variables(extracted(path)[0])
        for p in spec[1] or {}:
            if p not in variables[name]:
                raise ValueError(
                    f"component {name!r} ({path.name}): no variable {p!r} to set; "
                    f"has {sorted(variables[name])}"
                )
    return paths, variables


class _Plan:
    """What the hot loop reads, writes and records: per FMU in stepping order, its
    inputs as ``(source, index in the source's outputs, fresh)``; the record plan
    as ``(component, kind 0 Real / 1 Integer / 2 Boolean, index)``."""

    def __init__(self, order, inputs, rec_plan, has_discrete):
        self.order, self.inputs, self.rec_plan, self.has_discrete = order, inputs, rec_plan, has_discrete


def _plan_io(comps: dict, variables: dict, order, conns, rec, fresh) -> _Plan:
    """Decide which value references each FMU reads and writes every step (one batched
    fmi2GetReal / fmi2SetReal each) and where each recorded signal comes from."""
    for s, sv, d, dv in conns:
        if sv not in comps[s].out_names:
            comps[s].out_names.append(sv)
        comps[d].in_names.append(dv)
    for c, v in rec:
        typ = variables[c][v][1]
        lst = {"Real": comps[c].out_names, "Integer": comps[c].int_names, "Boolean": comps[c].bool_names}[typ]
        if v not in lst:
            lst.append(v)
    for cp in comps.values():
        cp.finish()
    inputs = {n: [] for n in comps}
    for i, (s, sv, d, _dv) in enumerate(conns):
        inputs[d].append((s, comps[s].out_names.index(sv), i in fresh))
    rec_plan = []
    for c, v in rec:
        typ = variables[c][v][1]
        if typ == "Real":
            rec_plan.append((c, 0, comps[c].out_names.index(v)))
        elif typ == "Integer":
            rec_plan.append((c, 1, comps[c].int_names.index(v)))
        else:
            rec_plan.append((c, 2, comps[c].bool_names.index(v)))
    has_discrete = {n for n in comps if comps[n].int_names or comps[n].bool_names}
    return _Plan(list(order), inputs, rec_plan, has_discrete)


def _run_loop(comps: dict, plan: _Plan, t_start: float, h: float, n_steps: int, progress) -> list:
    """The hot loop: ``n_steps`` communication steps with raw FMI calls on prebuilt
    ctypes arguments bound to locals; returns the recorded rows ``t_0 .. t_N``."""
    rows: list[list] = []
    cur = {n: comps[n].read(t_start) for n in comps}
    disc = {n: comps[n].read_discrete(t_start) for n in plan.has_discrete}
    rec_plan = plan.rec_plan

    def record_row():
        rows.append([cur[c][idx] if kind == 0 else disc[c][kind - 1][idx] for c, kind, idx in rec_plan])

    t_arg, h_arg, true_arg = ctypes.c_double(0.0), ctypes.c_double(h), ctypes.c_int(1)
    hot = []
    for name in plan.order:
        cp = comps[name]
        hot.append(
            (
                name,
                cp,
                cp.c,
                cp.doStep,
                cp.getReal,
                cp.out_vr,
                cp.n_out_arg,
                cp.out_val,
                cp.n_out,
                cp.setReal,
                cp.in_vr,
                cp.n_in_arg,
                cp.in_val,
                plan.inputs[name],
                name in plan.has_discrete,
            )
        )
    for k in range(n_steps):
        t = t_start + k * h
        t_arg.value = t
        record_row()
        snap = dict(cur)
        for (
            name,
            cp,
            c,
            do_step,
            get_real,
            out_vr,
            n_out_arg,
            out_val,
            n_out,
            set_real,
            in_vr,
            n_in_arg,
            in_val,
            ins,
            dsc,
        ) in hot:
            if ins:
                values = [(cur if fr else snap)[s][i] for s, i, fr in ins]
                in_val[:] = values
                st = set_real(c, in_vr, n_in_arg, in_val)
                if st > 1:
                    pairs = ", ".join(f"{n}={v!r}" for n, v in zip(cp.in_names, values, strict=True))
                    raise cp.fail(f"{cp.call_name('fmi2SetReal')}({pairs})", st, t)
            st = do_step(c, t_arg, h_arg, true_arg)
            if st > 1:
                raise cp.fail(f"{cp.call_name('fmi2DoStep')}(t={t!r}, h={h!r})", st, t)
            if n_out:
                st = get_real(c, out_vr, n_out_arg, out_val)
                if st > 1:
                    raise cp.fail(f"{cp.call_name('fmi2GetReal')}({', '.join(cp.out_names)})", st, t + h)
                cur[name] = out_val[:]
            if dsc:
                disc[name] = cp.read_discrete(t + h)
        if progress is not None and (k + 1) % 1000 == 0:
            progress(k + 1, n_steps)
    record_row()
    if progress is not None:
        progress(n_steps, n_steps)
    return rows


# ---- the step loop in C, for native FMUs ---------------------------------------------------
NATIVE_TOOL = "nanopos-fmu fmus/native/build_native.py"  # generationTool of the native FMUs
FMI3_TOOL = "nanopos-fmu fmus/native/build_fmi3.py"  # ... and of their FMI 3.0 twins
LOOP_LIBRARY = "libnanopos_loop.so"
_CALLS = ("fmi2SetReal", "fmi2DoStep", "fmi2GetReal", "fmi2GetInteger", "fmi2GetBoolean")


class _LoopComp(ctypes.Structure):
    _P, _U, _D, _I, _S = (
        ctypes.c_void_p,
        ctypes.POINTER(ctypes.c_uint),
        ctypes.POINTER(ctypes.c_double),
        ctypes.POINTER(ctypes.c_int),
        ctypes.c_size_t,
    )
    _fields_ = [
        ("c", _P),
        ("do_step", _P),
        ("get_real", _P),
        ("set_real", _P),
        ("get_integer", _P),
        ("get_boolean", _P),
        ("n_out", _S),
        ("out_vr", _U),
        ("cur", _D),
        ("snap", _D),
        ("n_int", _S),
        ("int_vr", _U),
        ("int_val", _I),
        ("n_bool", _S),
        ("bool_vr", _U),
        ("bool_val", _I),
        ("n_in", _S),
        ("in_vr", _U),
        ("in_val", _D),
        ("in_src", _I),
        ("in_idx", _I),
        ("in_fresh", _I),
        ("fmi_version", ctypes.c_int),
    ]


def _fast_loop_library(insts: dict):
    """The compiled step loop when every FMU is native and it was built, else None."""
    if not insts or any(i.md.generationTool not in (NATIVE_TOOL, FMI3_TOOL) for i in insts.values()):
        return None
    lib_path = next(iter(insts.values())).path.resolve().parent / LOOP_LIBRARY
    if not lib_path.is_file():
        return None
    lib = ctypes.CDLL(str(lib_path))
    f = lib.nanopos_run_loop
    f.restype = ctypes.c_int
    f.argtypes = [
        ctypes.POINTER(_LoopComp),
        ctypes.c_int,
        ctypes.POINTER(ctypes.c_int),
        ctypes.POINTER(ctypes.c_int),
        ctypes.POINTER(ctypes.c_int),
        ctypes.c_int,
        ctypes.c_double,
        ctypes.c_double,
        ctypes.c_long,
        ctypes.c_long,
        ctypes.c_int,
        ctypes.POINTER(ctypes.c_double),
        ctypes.POINTER(ctypes.c_long),
        ctypes.POINTER(ctypes.c_int),
        ctypes.POINTER(ctypes.c_int),
    ]
    return f


def _run_loop_c(
    run, comps: dict, plan: _Plan, t_start: float, h: float, n_steps: int, progress, n_rec: int
) -> np.ndarray:
    """``_run_loop`` in C (fastloop.c): the same FMI calls in the same order."""
    order = plan.order
    pos = {n: i for i, n in enumerate(order)}
    arr = (_LoopComp * len(order))()
    keep = []  # every ctypes array the C side points into

    def ints(values):
        a = (ctypes.c_int * max(len(values), 1))(*values)
        keep.append(a)
        return a

    for i, name in enumerate(order):
        cp = comps[name]
        lc = arr[i]
        fns = ctypes.CDLL(cp.inst.fmu.dll._name)
        lc.c = cp.c.value
        for field, fn in (
            ("do_step", "fmi2DoStep"),
            ("get_real", "fmi2GetReal"),
            ("set_real", "fmi2SetReal"),
            ("get_integer", "fmi2GetInteger"),
            ("get_boolean", "fmi2GetBoolean"),
        ):
            setattr(lc, field, ctypes.cast(getattr(fns, cp.call_name(fn)), ctypes.c_void_p).value)
        lc.fmi_version = 3 if cp.fmi3 else 2
        cur = (ctypes.c_double * max(cp.n_out, 1))(*cp.read(t_start))
        snap = (ctypes.c_double * max(cp.n_out, 1))()
        ints0, bools0 = cp.read_discrete(t_start) if name in plan.has_discrete else ((), ())
        int_val, bool_val = ints(list(ints0)), ints(list(bools0))
        keep += [cur, snap]
        lc.n_out, lc.out_vr, lc.cur, lc.snap = cp.n_out, cp.out_vr, cur, snap
        lc.n_int, lc.int_vr, lc.int_val = len(cp.int_names), cp.int_vr, int_val
        lc.n_bool, lc.bool_vr, lc.bool_val = len(cp.bool_names), cp.bool_vr, bool_val
        ins = plan.inputs[name]
        lc.n_in, lc.in_vr, lc.in_val = cp.n_in, cp.in_vr, cp.in_val
        lc.in_src = ints([pos[s] for s, _, _ in ins])
        lc.in_idx = ints([j for _, j, _ in ins])
        lc.in_fresh = ints([int(fr) for _, _, fr in ins])
    rec_comp = ints([pos[c] for c, _, _ in plan.rec_plan])
    rec_kind = ints([kind for _, kind, _ in plan.rec_plan])
    rec_idx = ints([idx for _, _, idx in plan.rec_plan])
    rows = np.empty((n_steps + 1, max(n_rec, 1)), dtype=np.float64)
    rows_p = rows.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
    fail_step, fail_comp, fail_call = ctypes.c_long(), ctypes.c_int(), ctypes.c_int()
    chunk = 1000 if progress is not None else max(n_steps, 1)
    for k0 in range(0, max(n_steps, 1), chunk):
        k1 = min(k0 + chunk, n_steps)
        st = run(
            arr,
            len(order),
            rec_comp,
            rec_kind,
            rec_idx,
            n_rec,
            t_start,
            h,
            k0,
            k1,
            int(k1 == n_steps),
            rows_p,
            ctypes.byref(fail_step),
            ctypes.byref(fail_comp),
            ctypes.byref(fail_call),
        )
        if st:
            cp = comps[order[fail_comp.value]]
            t = t_start + fail_step.value * h
            call = _CALLS[fail_call.value]
            if call == "fmi2SetReal":
                vals = arr[fail_comp.value].in_val
                call = cp.call_name(call)
                call += "(" + ", ".join(f"{n}={vals[j]!r}" for j, n in enumerate(cp.in_names)) + ")"
            elif call == "fmi2DoStep":
                call = cp.call_name(call)
                call += f"(t={t!r}, h={h!r})"
            else:
                call = cp.call_name(call) + f"({', '.join(cp.out_names)})"
                t += h
            raise cp.fail(call, st, t)
        if progress is not None:
            progress(k1, n_steps)
    return rows[:, :n_rec]  # an array: no Python object per row (_result_array takes it as is)


def _result_array(rows, rec, variables, t_start, h, n_rows) -> np.ndarray:
    """The recorded rows as a structured array, ``time`` first (fmpy's layout)."""
    dtype = [("time", np.float64)] + [(f"{c}.{v}", _DTYPES[variables[c][v][1]]) for c, v in rec]
    out = np.empty(n_rows, dtype=dtype)
    out["time"] = t_start + np.arange(n_rows) * h
    data = np.array(rows, dtype=np.float64).reshape(n_rows, len(rec))
    for j, (c, v) in enumerate(rec):
        out[f"{c}.{v}"] = data[:, j]
    return out
