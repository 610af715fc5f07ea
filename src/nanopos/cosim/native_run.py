"""One co-simulation of native FMUs with the per-case overhead cut.

:func:`simulate_native` has the contract of :func:`nanopos.cosim.master.cosimulate`
(same arguments, same result array, same errors) for loops whose FMUs are all native
(``generationTool`` of ``fmus/native/build_native.py``) with the compiled step loop
beside them.  It makes the same FMI calls in the same order as the master's C path
(instantiate, setupExperiment, enterInitializationMode, one set per start value,
exitInitializationMode for each component; the outputs read at ``t_start``;
``fastloop.c``'s ``nanopos_run_loop``; terminate and free), so its results are the
master's bit for bit.  What it does not repeat per case:

* the binding: each FMU library is loaded, and its functions typed, once per process
  (:class:`NativeFmu`, cached by path and modification time) instead of one
  ``fmpy.fmi2.FMU2Slave`` per instance (which inspects every function's signature:
  ~6 ms per instance);
* the plan: value references, input sources and record indices of a loop are worked
  out once per process for each (FMUs, connections, record, coupling, order);
* Python callbacks: the FMUs get ``fastloop.c``'s counting calloc/free (no Python in
  an allocation); only the logger is a Python callback, called when an FMU logs;
* the initialisation: each component keeps one live instance per process, and the
  FMU state right after ``fmi2ExitInitializationMode`` (``fmi2GetFMUstate``) is kept per
  (component, FMU, start values in order, start and stop time), at most
  :data:`STATE_CACHE_SIZE` per component.  A case whose key is cached restores that
  state into the live instance (``fmi2SetFMUstate``: the model's whole struct, phase,
  times), which is the state a fresh instantiation reaches by the same calls (a
  native FMU's state is all of its model struct, ``fmus/native/common/fmi2_glue.c``);
  a new key is initialised as before, on a fresh instance under the case's name, and
  its state taken.  The plant's initialisation (its discretisation, ~0.6 ms) is then
  paid once per drawn plant and stop time, a controller's once per configuration.
  ``STATE_CACHE = False`` initialises every case afresh (the benchmarks compare).

A case that fails in any way (a bad name, an FMI status worse than Warning, a
diverging step) is run again through :func:`~nanopos.cosim.master.cosimulate`, which
raises its usual error naming instance, call and time (a case depends on its inputs
alone, so the re-run fails the same way): failures cost the master's price, and
their messages are the master's.  :data:`STATS` counts fast runs and fallbacks.

Real-time readiness: the stepping loop allocates nothing; :func:`alloc_counts` gives
the process's calls of the counting allocator, and :data:`STATS` ``["loop_allocs"]``
the calls made while the last loop stepped (tests/native/test_native_no_alloc.py);
``["loop_s"]`` the time spent in the stepping loop so far (the benchmarks' "share of time
in stepping").
"""

from __future__ import annotations

import ctypes
import os
import pathlib
import threading
import time
from pathlib import Path

import numpy as np

from .fmi_host import extracted
from .master import (
    _DTYPES,
    LOOP_LIBRARY,
    NATIVE_TOOL,
    _LoopComp,
    _result_array,
    plan_connections,
    steps_of,
)

__all__ = [
    "simulate_native",
    "native_loop_available",
    "NativeFmu",
    "Columns",
    "alloc_counts",
    "STATS",
    "STATE_CACHE",
    "STATE_CACHE_SIZE",
]

STATS = {"fast": 0, "fallback": 0, "loop_allocs": None, "loop_s": 0.0, "init_hits": 0, "init_misses": 0}

#: restore the cached state after initialisation instead of initialising again (module docstring)
STATE_CACHE = os.environ.get("NANOPOS_NATIVE_STATE_CACHE", "1") != "0"
#: cached initialised states per component and FMU (least recently used dropped first)
STATE_CACHE_SIZE = 64
#: how often (s) NativeFmu.of looks at an FMU file's modification time
STAT_EVERY_S = 0.25

_C = ctypes
_P, _U, _D, _I, _S = _C.c_void_p, _C.c_uint, _C.c_double, _C.c_int, _C.c_size_t
_LOGGER_T = _C.CFUNCTYPE(None, _P, _C.c_char_p, _I, _C.c_char_p, _C.c_char_p)
_ALLOC_T = _C.CFUNCTYPE(_P, _S, _S)
_FREE_T = _C.CFUNCTYPE(None, _P)
_STEPFIN_T = _C.CFUNCTYPE(None, _P, _I)


class _Callbacks(_C.Structure):
    _fields_ = [
        ("logger", _LOGGER_T),
        ("allocateMemory", _ALLOC_T),
        ("freeMemory", _FREE_T),
        ("stepFinished", _STEPFIN_T),
        ("componentEnvironment", _P),
    ]


_LOCK = threading.Lock()
_FMUS: dict[str, "NativeFmu"] = {}
_PLANS: dict = {}
_LOOP: dict[str, object] = {}
LOGS: list[tuple[str, int, str]] = []  # (instance, status, message) of this process's last case


def _logger(env, name, status, category, message):
    LOGS.append(
        ((name or b"").decode("utf-8", "replace"), int(status), (message or b"").decode("utf-8", "replace"))
    )


_LOGGER = _LOGGER_T(_logger)


class _Loop:
    """The compiled step loop and the counting allocator of ``libnanopos_loop.so``."""

    def __init__(self, path: Path):
        lib = _C.CDLL(str(path))
        f = lib.nanopos_run_loop
        f.restype = _I
        f.argtypes = [
            _C.POINTER(_LoopComp),
            _I,
            _C.POINTER(_I),
            _C.POINTER(_I),
            _C.POINTER(_I),
            _I,
            _D,
            _D,
            _C.c_long,
            _C.c_long,
            _I,
            _C.POINTER(_D),
            _C.POINTER(_C.c_long),
            _C.POINTER(_I),
            _C.POINTER(_I),
        ]
        self.run = f
        self.counts = lib.nanopos_loop_alloc_counts
        self.counts.restype = None
        self.counts.argtypes = [_C.POINTER(_C.c_ulong), _C.POINTER(_C.c_ulong)]
        cb = _Callbacks()
        cb.logger = _LOGGER
        cb.allocateMemory = _ALLOC_T(_C.cast(lib.nanopos_loop_calloc, _P).value)
        cb.freeMemory = _FREE_T(_C.cast(lib.nanopos_loop_free, _P).value)
        cb.stepFinished = _STEPFIN_T()
        cb.componentEnvironment = None
        self.callbacks = cb
        self.lib = lib


def _loop_for(fmu_dir: Path):
    p = str(fmu_dir / LOOP_LIBRARY)
    lp = _LOOP.get(p)
    if lp is None:
        if not os.path.isfile(p):
            return None
        lp = _LOOP.setdefault(p, _Loop(Path(p)))
    return lp


def alloc_counts(fmu_dir) -> tuple[int, int]:
    """(allocations, frees) through the counting callbacks of the loop library beside
    the native FMUs in ``fmu_dir``, so far in this process."""
    lp = _loop_for(Path(fmu_dir).resolve())
    a, f = _C.c_ulong(), _C.c_ulong()
    lp.counts(_C.byref(a), _C.byref(f))
    return a.value, f.value


class NativeFmu:
    """A native FMU's library, loaded and typed once per process, and its variables."""

    def __init__(self, path: Path):
        from fmpy import platform, sharedLibraryExtension

        self.path = path
        self.md, d = extracted(path)
        self.native = self.md.generationTool == NATIVE_TOOL
        self.guid = self.md.guid.encode()
        self.resources = pathlib.Path(d, "resources").as_uri().encode()
        mid = self.md.coSimulation.modelIdentifier
        self.lib_path = os.path.abspath(os.path.join(d, "binaries", platform, mid + sharedLibraryExtension))
        self.variables = {v.name: (v.causality, v.type) for v in self.md.modelVariables}
        self.vrs = {v.name: v.valueReference for v in self.md.modelVariables}
        if not self.native:
            return
        lib = _C.CDLL(self.lib_path)
        sig = {
            "fmi2Instantiate": (
                _P,
                [_C.c_char_p, _I, _C.c_char_p, _C.c_char_p, _C.POINTER(_Callbacks), _I, _I],
            ),
            "fmi2SetupExperiment": (_I, [_P, _I, _D, _D, _I, _D]),
            "fmi2EnterInitializationMode": (_I, [_P]),
            "fmi2ExitInitializationMode": (_I, [_P]),
            "fmi2Terminate": (_I, [_P]),
            "fmi2FreeInstance": (None, [_P]),
            "fmi2SetReal": (_I, [_P, _C.POINTER(_U), _S, _C.POINTER(_D)]),
            "fmi2SetInteger": (_I, [_P, _C.POINTER(_U), _S, _C.POINTER(_I)]),
            "fmi2SetBoolean": (_I, [_P, _C.POINTER(_U), _S, _C.POINTER(_I)]),
            "fmi2SetString": (_I, [_P, _C.POINTER(_U), _S, _C.POINTER(_C.c_char_p)]),
            "fmi2GetReal": (_I, [_P, _C.POINTER(_U), _S, _C.POINTER(_D)]),
            "fmi2GetInteger": (_I, [_P, _C.POINTER(_U), _S, _C.POINTER(_I)]),
            "fmi2GetBoolean": (_I, [_P, _C.POINTER(_U), _S, _C.POINTER(_I)]),
            "fmi2GetFMUstate": (_I, [_P, _C.POINTER(_P)]),
            "fmi2SetFMUstate": (_I, [_P, _P]),
            "fmi2FreeFMUstate": (_I, [_P, _C.POINTER(_P)]),
        }
        self.fn = {}
        for name, (res, args) in sig.items():
            f = getattr(lib, name)
            f.restype, f.argtypes = res, args
            self.fn[name] = f
        self.ptr = {
            n: _C.cast(getattr(lib, n), _P).value
            for n in ("fmi2DoStep", "fmi2GetReal", "fmi2SetReal", "fmi2GetInteger", "fmi2GetBoolean")
        }
        self.lib = lib
        self.live = {}  # component name -> _Live: the instance kept and its cached states

    @classmethod
    def of(cls, path) -> "NativeFmu":
        """The binding of the FMU file ``path``, loaded again when the file changed (its
        modification time is looked at once per :data:`STAT_EVERY_S` at most: a case asks
        for each of its FMUs twice, and a stat is ~10 us)."""
        key = os.fspath(path)
        hit = _FMUS.get(key)
        now = time.monotonic()
        if hit is not None and now - hit[2] < STAT_EVERY_S:
            return hit[1]
        mtime = os.stat(key).st_mtime_ns
        if hit is None or hit[0] != mtime:
            with _LOCK:
                hit = (mtime, cls(Path(key).resolve()), now)
        _FMUS[key] = (hit[0], hit[1], now)
        return hit[1]


def native_loop_available(paths) -> bool:
    """True when every FMU file of ``paths`` is a native FMU and the compiled loop is beside them."""
    try:
        fmus = [NativeFmu.of(p) for p in paths]
    except Exception:  # noqa: BLE001 - not an FMU we can read: the master says why
        return False
    return bool(fmus) and all(f.native for f in fmus) and _loop_for(fmus[0].path.parent) is not None


class _Failed(Exception):
    pass


def _ints(values):
    return (_I * max(len(values), 1))(*values)


class _LoopPlan:
    """What a loop reads, writes and records, in stepping order, per process (immutable)."""

    def __init__(self, fmus: dict, connections, record, coupling, order):
        variables = {n: f.variables for n, f in fmus.items()}
        order, conns, rec, fresh = plan_connections(variables, connections, record, coupling, order)
        for c, v in rec:
            if variables[c][v][1] not in _DTYPES:
                raise _Failed("record type")
        outs = {n: [] for n in fmus}
        ins = {n: [] for n in fmus}
        ints = {n: [] for n in fmus}
        bools = {n: [] for n in fmus}
        for s, sv, d, dv in conns:  # the order of nanopos.cosim.master._plan_io
            if sv not in outs[s]:
                outs[s].append(sv)
            ins[d].append(dv)
        for c, v in rec:
            lst = {"Real": outs[c], "Integer": ints[c], "Boolean": bools[c]}[variables[c][v][1]]
            if v not in lst:
                lst.append(v)
        pos = {n: i for i, n in enumerate(order)}
        srcs = {n: [] for n in fmus}
        for i, (s, sv, d, _dv) in enumerate(conns):
            srcs[d].append((pos[s], outs[s].index(sv), int(i in fresh)))
        self.order, self.variables, self.rec = order, variables, rec
        self.comps = []
        for n in order:
            f, vr = fmus[n], fmus[n].vrs
            self.comps.append(
                {
                    "name": n,
                    "fmu": f,
                    "n_out": len(outs[n]),
                    "n_in": len(ins[n]),
                    "n_int": len(ints[n]),
                    "n_bool": len(bools[n]),
                    "out_vr": (_U * max(len(outs[n]), 1))(*[vr[x] for x in outs[n]]),
                    "in_vr": (_U * max(len(ins[n]), 1))(*[vr[x] for x in ins[n]]),
                    "int_vr": (_U * max(len(ints[n]), 1))(*[vr[x] for x in ints[n]]),
                    "bool_vr": (_U * max(len(bools[n]), 1))(*[vr[x] for x in bools[n]]),
                    "in_src": _ints([s for s, _, _ in srcs[n]]),
                    "in_idx": _ints([j for _, j, _ in srcs[n]]),
                    "in_fresh": _ints([fr for _, _, fr in srcs[n]]),
                }
            )
        rec_plan = []
        for c, v in rec:
            typ = variables[c][v][1]
            kind, lst = {"Real": (0, outs[c]), "Integer": (1, ints[c]), "Boolean": (2, bools[c])}[typ]
            rec_plan.append((pos[c], kind, lst.index(v)))
        self.n_rec = len(rec)
        self.rec_comp = _ints([c for c, _, _ in rec_plan])
        self.rec_kind = _ints([k for _, k, _ in rec_plan])
        self.rec_idx = _ints([i for _, _, i in rec_plan])


def _plan_for(fmus: dict, connections, record, coupling, order) -> _LoopPlan:
    key = (
        tuple((n, str(f.path), id(f)) for n, f in fmus.items()),
        tuple(map(tuple, connections)),
        tuple(record),
        coupling,
        None if order is None else tuple(order),
    )
    plan = _PLANS.get(key)
    if plan is None:
        with _LOCK:
            plan = _PLANS[key] = _LoopPlan(fmus, connections, record, coupling, order)
    return plan


def _check(st, what):
    if st > 1:
        raise _Failed(what)


def _instantiate(f: NativeFmu, cb, name: str, params: dict, t_start: float, t_stop: float):
    fn = f.fn
    c = fn["fmi2Instantiate"](name.encode("utf-8"), 1, f.guid, f.resources, _C.byref(cb), 0, 1)
    if not c:
        raise _Failed("instantiate")
    try:
        _check(fn["fmi2SetupExperiment"](c, 0, 0.0, t_start, 1, t_stop), "setupExperiment")
        _check(fn["fmi2EnterInitializationMode"](c), "enterInitializationMode")
        one = _U()
        for k, v in (params or {}).items():  # one call per start value, in order, like FmuInstance.set
            typ = f.variables[k][1]
            one.value = f.vrs[k]
            if typ == "Real":
                st = fn["fmi2SetReal"](c, _C.byref(one), 1, _C.byref(_D(float(v))))
            elif typ == "Integer":
                st = fn["fmi2SetInteger"](c, _C.byref(one), 1, _C.byref(_I(int(v))))
            elif typ == "Boolean":
                st = fn["fmi2SetBoolean"](c, _C.byref(one), 1, _C.byref(_I(int(bool(v)))))
            elif typ == "String":
                st = fn["fmi2SetString"](c, _C.byref(one), 1, _C.byref(_C.c_char_p(str(v).encode("utf-8"))))
            else:
                raise _Failed(f"type {typ}")
            _check(st, f"set {k}")
        _check(fn["fmi2ExitInitializationMode"](c), "exitInitializationMode")
    except BaseException:
        _free(f, c)
        raise
    return c


def _free(f: NativeFmu, c):
    f.fn["fmi2Terminate"](c)
    f.fn["fmi2FreeInstance"](c)


class _Live:
    """One component's instance kept across cases, and the FMU states taken right after
    its initialisation, by key (least recently used first)."""

    def __init__(self, f: NativeFmu, c):
        from collections import OrderedDict

        self.f, self.c, self.states = f, c, OrderedDict()

    def drop(self):
        """Free the cached states and the instance (after a failure: its state is unknown)."""
        fn = self.f.fn
        for s in self.states.values():
            fn["fmi2FreeFMUstate"](self.c, _C.byref(s))
        self.states.clear()
        fn["fmi2FreeInstance"](self.c)


def _key(params, t_start, t_stop):
    return (tuple((k, type(v).__name__, v) for k, v in (params or {}).items()), t_start, t_stop)


def _take_state(f: NativeFmu, c) -> _P:
    s = _P()
    _check(f.fn["fmi2GetFMUstate"](c, _C.byref(s)), "getFMUstate")
    return s


def _prepare(f: NativeFmu, cb, comp: str, name: str, params, t_start, t_stop):
    """The instance of component ``comp`` initialised for ``params`` from ``t_start`` to
    ``t_stop``: the kept instance with the cached state restored, else initialised as
    :func:`_instantiate` does (and its state cached).  Returns ``(instance, owned)``:
    ``owned`` instances are freed after the case, kept ones are not."""
    if not STATE_CACHE:
        return _instantiate(f, cb, name, params, t_start, t_stop), True
    key = _key(params, t_start, t_stop)
    live = f.live.get(comp)
    if live is not None and key in live.states:
        live.states.move_to_end(key)
        _check(f.fn["fmi2SetFMUstate"](live.c, live.states[key]), "setFMUstate")
        STATS["init_hits"] += 1
        return live.c, False
    STATS["init_misses"] += 1
    c = _instantiate(f, cb, name, params, t_start, t_stop)
    try:
        state = _take_state(f, c)
    except BaseException:
        _free(f, c)
        raise
    if live is None:  # the first instance of the component is the one kept
        live = f.live[comp] = _Live(f, c)
        live.states[key] = state
        return c, False
    live.states[key] = state
    while len(live.states) > STATE_CACHE_SIZE:
        _, old = live.states.popitem(last=False)
        f.fn["fmi2FreeFMUstate"](live.c, _C.byref(old))
    return c, True  # this case runs on its fresh instance; the next ones on the kept one


class Columns:
    """The recorded signals of a run as read-only column views of the loop's rows, by
    dotted name (``"plant.y"``, ``"time"``), with the types of the result array
    (Integer as int64, Boolean as bool, cast like :func:`~nanopos.cosim.master._result_array`):
    what the metrics read, without building the structured array."""

    def __init__(self, rows, rec, variables, t_start, h):
        self._rows, self._t0, self._h = rows, t_start, h
        self._idx = {f"{c}.{v}": (j, variables[c][v][1]) for j, (c, v) in enumerate(rec)}

    def __len__(self):
        return len(self._rows)

    def __getitem__(self, name):
        if name == "time":
            return self._t0 + np.arange(len(self._rows)) * self._h
        j, typ = self._idx[name]
        col = self._rows[:, j]
        return col if typ == "Real" else col.astype(_DTYPES[typ])


def simulate_native(
    components: dict,
    connections,
    t_start: float,
    t_stop: float,
    h: float,
    record,
    coupling: str = "gauss-seidel",
    order=None,
    *,
    instance_prefix: str = "",
    columns: bool = False,
):
    """:func:`~nanopos.cosim.master.cosimulate` for native FMUs (see the module docstring);
    anything but a clean run is re-run through the master for its error.  ``columns``:
    return a :class:`Columns` view instead of the structured array (after a fallback,
    the master's array, which reads the same)."""
    from .master import cosimulate

    try:
        return _simulate(
            components, connections, t_start, t_stop, h, record, coupling, order, instance_prefix, columns
        )
    except _Failed:
        pass
    except (ValueError, KeyError, TypeError, OSError):
        pass
    STATS["fallback"] += 1
    return cosimulate(
        components,
        connections,
        t_start,
        t_stop,
        h,
        record,
        coupling=coupling,
        order=order,
        instance_prefix=instance_prefix,
    )


def _simulate(components, connections, t_start, t_stop, h, record, coupling, order, prefix, columns=False):
    n_steps = steps_of(t_start, t_stop, h)
    fmus = {}
    for name, spec in components.items():
        if not (isinstance(spec, (tuple, list)) and len(spec) == 2):
            raise _Failed("spec")
        fmus[name] = f = NativeFmu.of(spec[0])
        if not f.native or any(p not in f.variables for p in spec[1] or {}):
            raise _Failed("not native or unknown start value")
    loop = _loop_for(next(iter(fmus.values())).path.parent)
    if loop is None:
        raise _Failed("no loop library")
    plan = _plan_for(fmus, connections, record, coupling, order)
    del LOGS[:]
    live, owned = {}, set()
    ok = False
    try:
        for name, (_, params) in components.items():
            live[name], own = _prepare(
                fmus[name], loop.callbacks, name, prefix + name, params, t_start, t_stop
            )
            if own:
                owned.add(name)
        arr = (_LoopComp * len(plan.order))()
        keep = []
        for i, pc in enumerate(plan.comps):
            f, c = pc["fmu"], live[pc["name"]]
            lc = arr[i]
            lc.c = c
            lc.do_step, lc.get_real = f.ptr["fmi2DoStep"], f.ptr["fmi2GetReal"]
            lc.set_real = f.ptr["fmi2SetReal"]
            lc.get_integer, lc.get_boolean = f.ptr["fmi2GetInteger"], f.ptr["fmi2GetBoolean"]
            n_out, n_int, n_bool = pc["n_out"], pc["n_int"], pc["n_bool"]
            cur, snap = (_D * max(n_out, 1))(), (_D * max(n_out, 1))()
            int_val, bool_val = (_I * max(n_int, 1))(), (_I * max(n_bool, 1))()
            in_val = (_D * max(pc["n_in"], 1))()
            keep += [cur, snap, int_val, bool_val, in_val]
            if n_out:  # the outputs at t_start, then the discrete ones: the master's order
                _check(f.fn["fmi2GetReal"](c, pc["out_vr"], n_out, cur), "getReal")
            if n_int:
                _check(f.fn["fmi2GetInteger"](c, pc["int_vr"], n_int, int_val), "getInteger")
            if n_bool:
                _check(f.fn["fmi2GetBoolean"](c, pc["bool_vr"], n_bool, bool_val), "getBoolean")
            lc.n_out, lc.out_vr, lc.cur, lc.snap = n_out, pc["out_vr"], cur, snap
            lc.n_int, lc.int_vr, lc.int_val = n_int, pc["int_vr"], int_val
            lc.n_bool, lc.bool_vr, lc.bool_val = n_bool, pc["bool_vr"], bool_val
            lc.n_in, lc.in_vr, lc.in_val = pc["n_in"], pc["in_vr"], in_val
            lc.in_src, lc.in_idx, lc.in_fresh = pc["in_src"], pc["in_idx"], pc["in_fresh"]
        rows = np.empty((n_steps + 1, max(plan.n_rec, 1)), dtype=np.float64)
        fail_step, fail_comp, fail_call = _C.c_long(), _I(), _I()
        a0, f0 = _C.c_ulong(), _C.c_ulong()
        loop.counts(_C.byref(a0), _C.byref(f0))
        t0 = time.perf_counter()
        st = loop.run(
            arr,
            len(plan.order),
            plan.rec_comp,
            plan.rec_kind,
            plan.rec_idx,
            plan.n_rec,
            t_start,
            h,
            0,
            n_steps,
            1,
            rows.ctypes.data_as(_C.POINTER(_D)),
            _C.byref(fail_step),
            _C.byref(fail_comp),
            _C.byref(fail_call),
        )
        STATS["loop_s"] += time.perf_counter() - t0
        a1, f1 = _C.c_ulong(), _C.c_ulong()
        loop.counts(_C.byref(a1), _C.byref(f1))
        STATS["loop_allocs"] = (a1.value - a0.value) + (f1.value - f0.value)
        _check(st, "loop")
        ok = True
    finally:
        for name, c in live.items():
            if name in owned:
                _free(fmus[name], c)
            elif not ok:  # a failed case: the kept instance and its states go (the master re-runs it)
                kept = fmus[name].live.pop(name, None)
                if kept is not None:
                    kept.drop()
    STATS["fast"] += 1
    if columns:
        return Columns(rows[:, : plan.n_rec], plan.rec, plan.variables, t_start, h)
    return _result_array(rows[:, : plan.n_rec], plan.rec, plan.variables, t_start, h, n_steps + 1)
