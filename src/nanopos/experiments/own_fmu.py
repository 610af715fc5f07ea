"""The user's own FMUs in a scenario: ``[models.<Name>]`` tables.

A scenario may declare FMUs the project did not make and use their names wherever a
built-in model name goes (``[components.c] model``, sweeps over ``c.model``)::

    [models.MyCtrl]
    fmu = "MyCtrl.fmu"                 # relative to the scenario file
    ports = { y_ref = "r", dy_ref = "r_dot", y_s = "meas", u = "cmd" }  # our port = its variable
    params = { kp = 2.0 }              # start values of its parameters (optional)
    timeout_base_s = 30.0              # a case ends as failed after base + per_step * steps
    timeout_per_step_s = 1e-3          #   seconds of wall time (optional, these defaults)
    tune = { kp = [0.1, 10.0, "log"] } # what `nanopos tune --models MyCtrl` may search (optional)

What is checked before anything runs (:func:`parse_models` while the file is loaded,
:func:`check_models` once the cases are expanded, :func:`variables_view` for the
port checks of ``check_against_fmus``), each failure a one-line
:class:`~.scenario.ScenarioError` naming file, key, value and what is allowed:
the file exists and is an FMU (a zip with modelDescription.xml); FMI 2.0
Co-Simulation; a binary for this platform; every mapped variable exists, is an
input or output, and its declared unit converts to the loop's (:data:`PORT_UNITS`;
m/mm/um/nm, V/mV/kV, ...: the values are scaled at the FMU's boundary) or the
scenario is refused; a fixed-step FMU (``canHandleVariableCommunicationStepSize``
false with a ``defaultExperiment stepSize``) whose step divides ``run.step``; the
parameters exist with the right type.

A case with a user FMU runs in a child process of its worker (:func:`run_isolated`):
a crash, an abort or a hang of that FMU (bounded by the case's timeout) fails that
case only, with a message naming the FMU, how its process ended and the simulated
time reached; the other cases run on.  See docs/own-fmu.md.
"""

from __future__ import annotations

import contextvars
import hashlib
import math
import os
import pickle
import shutil
import signal
import struct
import subprocess
import sys
import tempfile
import time
import zipfile
from dataclasses import dataclass, field
from pathlib import Path

__all__ = [
    "UserModel",
    "PORT_UNITS",
    "parse_models",
    "check_models",
    "variables_view",
    "declared",
    "is_user",
    "check_params",
    "default_of",
    "parameter_names",
    "add_user_fmus",
    "context",
    "uses_user_model",
    "cosimulate_user",
    "run_isolated",
    "unit_factor",
]

#: the unit of each port of the loop, as the built-in FMUs declare it
PORT_UNITS = {
    "y_ref": "um",
    "dy_ref": "um/s",
    "y_s": "V",
    "u": "V",
    "y": "um",
    "H": "um",
    "disturbance": "um",
    "v_amp": "V",
    "i_amp": "A",
}
_KEYS = {"fmu", "ports", "params", "timeout_base_s", "timeout_per_step_s", "tune"}
TIMEOUT_BASE_S = 30.0  # child start (~1-2 s on a loaded machine) and instantiation, with margin
TIMEOUT_PER_STEP_S = 1e-3  # 20x a pythonfmu loop's ~50 us per step: only a hang reaches it
PROGRESS = "nanopos-progress "  # the child's progress lines on stdout


@dataclass
class UserModel:
    """One ``[models.<name>]`` table, checked: the FMU file (absolute), ``ports`` (our port
    name -> its variable), start values ``params``, the per-variable ``scales`` (its
    variable -> factor applied at its boundary: an input gets ``ours * factor``, an output
    reads ``its * factor``), the file's ``sha256``, the timeout terms and its variables."""

    name: str
    path: Path
    ports: dict
    params: dict
    scales: dict
    sha256: str
    timeout_base_s: float = TIMEOUT_BASE_S
    timeout_per_step_s: float = TIMEOUT_PER_STEP_S
    variables: dict = field(default_factory=dict, repr=False)  # its name -> fmpy ScalarVariable
    step_size: float | None = None  # defaultExperiment stepSize when it cannot vary the step
    fmu_name: str = ""
    tune: dict = field(default_factory=dict)  # its parameter -> (low, high, log): `nanopos tune`'s box

    def spec(self) -> dict:
        """What a case needs of it (small, picklable: shipped with every case)."""
        return {
            "fmu": self.fmu_name,
            "ports": dict(self.ports),
            "params": dict(self.params),
            "scales": dict(self.scales),
            "sha256": self.sha256,
            "timeout_base_s": self.timeout_base_s,
            "timeout_per_step_s": self.timeout_per_step_s,
        }


# ---- units ------------------------------------------------------------------------
_PREFIX = {
    "": 1.0,
    "k": 1e3,
    "c": 1e-2,
    "m": 1e-3,
    "u": 1e-6,
    "\u00b5": 1e-6,
    "\u03bc": 1e-6,
    "n": 1e-9,
    "p": 1e-12,
}
_BASES = ("m/s", "V", "A", "m", "s")


def _parse_unit(unit: str):
    for base in _BASES:
        if unit.endswith(base) and unit[: -len(base)] in _PREFIX:
            return base, _PREFIX[unit[: -len(base)]]
    return None


def unit_factor(src: str, dst: str) -> float | None:
    """The factor from a value in ``src`` to the same value in ``dst`` (``um`` -> ``m``:
    1e-6), or None when the two cannot be converted (other quantities, unknown units)."""
    if src == dst:
        return 1.0
    a, b = _parse_unit(src), _parse_unit(dst)
    if a is None or b is None or a[0] != b[0]:
        return None
    return a[1] / b[1]


def _unit_of(var) -> str | None:
    u = getattr(var, "unit", None)
    if not u and getattr(var, "declaredType", None) is not None:
        u = getattr(var.declaredType, "unit", None)
    return u or None


# ---- the declared models while a scenario is loaded ---------------------------------
_DECLARED: contextvars.ContextVar[dict | None] = contextvars.ContextVar("nanopos_user_models", default=None)


class declaring:
    """``with declaring(models):`` the scenario checks accept these model names."""

    def __init__(self, models: dict):
        self.models = models

    def __enter__(self):
        self._token = _DECLARED.set(self.models)
        return self.models

    def __exit__(self, *exc):
        _DECLARED.reset(self._token)
        return False


def declared() -> dict:
    """The user models of the scenario being loaded (empty outside ``load_scenario``)."""
    return _DECLARED.get() or {}


def is_user(model) -> bool:
    return isinstance(model, str) and model in declared()


def _err(f, key, value, msg):
    from .scenario_errors import ScenarioError

    return ScenarioError(f, key, value, msg)


# ---- parsing and checking ---------------------------------------------------------
def parse_models(f, raw: dict, path: Path) -> dict:
    """The checked ``[models]`` tables of the scenario file ``path`` (parsed TOML ``raw``):
    name -> :class:`UserModel` (empty without a ``[models]`` table)."""
    from ..cosim.registry import COMPONENTS

    tab = raw.get("models")
    if tab is None:
        return {}
    if not isinstance(tab, dict) or not tab:
        raise _err(f, "models", tab, "must be tables [models.<Name>] with fmu (and ports, params)")
    out = {}
    for name, spec in tab.items():
        key = f"models.{name}"
        if not name or not all(c.isalnum() or c == "_" for c in name):
            raise _err(f, key, name, "model names are letters, digits and _")
        if name in COMPONENTS:
            raise _err(
                f, key, name, f"is a built-in model; choose another name (built-in: {sorted(COMPONENTS)})"
            )
        if not isinstance(spec, dict):
            raise _err(f, key, spec, "must be a table with fmu (and ports, params)")
        for k in spec:
            if k not in _KEYS:
                raise _err(f, f"{key}.{k}", spec[k], f"unknown key; allowed: {sorted(_KEYS)}")
        out[name] = _parse_one(f, key, name, spec, path)
    return out


def _parse_one(f, key, name, spec, path) -> UserModel:
    from fmpy import platform, read_model_description, sharedLibraryExtension

    rel = spec.get("fmu")
    if not isinstance(rel, str) or not rel:
        raise _err(f, f"{key}.fmu", rel, "missing: the FMU file, relative to the scenario file")
    fmu = (path.parent / rel).resolve()
    if not fmu.is_file():
        raise _err(f, f"{key}.fmu", rel, f"no such file ({fmu})")
    try:
        with zipfile.ZipFile(fmu) as z:
            names = set(z.namelist())
    except (zipfile.BadZipFile, OSError) as exc:
        raise _err(f, f"{key}.fmu", rel, f"not an FMU: not a zip archive ({exc})") from None
    if "modelDescription.xml" not in names:
        raise _err(f, f"{key}.fmu", rel, "not an FMU: the archive has no modelDescription.xml")
    try:
        md = read_model_description(str(fmu), validate=True)
    except Exception as exc:  # noqa: BLE001 - fmpy raises several kinds for a bad description
        raise _err(
            f, f"{key}.fmu", rel, f"its modelDescription.xml is not valid: {' '.join(str(exc).split())[:300]}"
        ) from None
    if md.fmiVersion != "2.0":
        raise _err(f, f"{key}.fmu", rel, f"FMI {md.fmiVersion}: the master runs FMI 2.0 Co-Simulation FMUs")
    if md.coSimulation is None:
        raise _err(
            f, f"{key}.fmu", rel, "not a Co-Simulation FMU (Model Exchange only): export it for Co-Simulation"
        )
    lib = f"binaries/{platform}/{md.coSimulation.modelIdentifier}{sharedLibraryExtension}"
    if lib not in names:
        have = sorted({n.split("/")[1] for n in names if n.startswith("binaries/") and n.count("/") >= 2})
        raise _err(
            f,
            f"{key}.fmu",
            rel,
            f"no binary for this platform ({lib}); it has binaries for {have or 'no platform'}",
        )
    variables = {v.name: v for v in md.modelVariables}
    ports = spec.get("ports", {})
    if not isinstance(ports, dict) or not all(isinstance(v, str) for v in ports.values()):
        raise _err(f, f"{key}.ports", ports, "must be a table of our port = its variable name (strings)")
    for ours, its in ports.items():
        v = variables.get(its)
        if v is None or v.causality not in ("input", "output"):
            known = sorted(n for n, x in variables.items() if x.causality in ("input", "output"))
            raise _err(
                f,
                f"{key}.ports.{ours}",
                its,
                f"{fmu.name} has no input or output {its!r}; its inputs and outputs: {known}",
            )
    scales = {}
    rev = {i: o for o, i in ports.items()}  # its variable -> our port
    for its, v in variables.items():
        # a mapped variable is our port; an unmapped one keeps its name unless a mapping took it
        ours = rev.get(its, its if its not in ports else None)
        if ours is None or ours not in PORT_UNITS or v.causality not in ("input", "output"):
            continue
        unit = _unit_of(v)
        if unit is None:
            continue
        loop = PORT_UNITS[ours]
        fac = unit_factor(loop, unit) if v.causality == "input" else unit_factor(unit, loop)
        if fac is None:
            pk = f"{key}.ports.{ours}" if ours in ports else f"{key}.fmu"
            raise _err(
                f,
                pk,
                its,
                f"{fmu.name}'s {v.causality} {its!r} is in {unit!r}, which does not "
                f"convert to the loop's {ours!r} in {loop!r} (allowed: the same quantity, "
                f"e.g. m/mm/um/nm or V/mV)",
            )
        if fac != 1.0:
            scales[its] = fac
    params = spec.get("params", {})
    if not isinstance(params, dict):
        raise _err(f, f"{key}.params", params, "must be a table of parameter = value")
    _check_values(f, f"{key}.params", name, variables, params)
    tb = _timeout(f, f"{key}.timeout_base_s", spec.get("timeout_base_s", TIMEOUT_BASE_S))
    tp = _timeout(f, f"{key}.timeout_per_step_s", spec.get("timeout_per_step_s", TIMEOUT_PER_STEP_S))
    cs = md.coSimulation
    de = md.defaultExperiment
    step = None if cs.canHandleVariableCommunicationStepSize or de is None else de.stepSize
    digest = hashlib.sha256(fmu.read_bytes()).hexdigest()
    box = _parse_tune(f, f"{key}.tune", name, variables, spec.get("tune", {}))
    return UserModel(
        name,
        fmu,
        dict(ports),
        dict(params),
        scales,
        digest,
        tb,
        tp,
        variables,
        float(step) if step else None,
        fmu.name,
        box,
    )


def _parse_tune(f, key, model, variables, tab) -> dict:
    """``tune = { p = [low, high] or [low, high, "log" | "linear"] }``: the box `nanopos tune`
    searches (default scale linear): Real parameters of the FMU that may be set before
    initialisation (variability tunable or fixed), low < high, both finite, low > 0 on a log
    scale."""
    if not isinstance(tab, dict):
        raise _err(f, key, tab, 'must be a table of parameter = [low, high] or [low, high, "log"]')
    out = {}
    for p, v in tab.items():
        pk = f"{key}.{p}"
        var = variables.get(p)
        if var is None or var.causality != "parameter":
            known = sorted(n for n, x in variables.items() if x.causality == "parameter")
            raise _err(f, pk, v, f"{model} has no parameter {p!r}; parameters: {known}")
        if var.type != "Real" or var.variability not in ("tunable", "fixed"):
            raise _err(
                f,
                pk,
                v,
                f"{model}.{p} is an FMI {var.type} of variability {var.variability}: only Real "
                "parameters of variability tunable or fixed are tuned",
            )
        if not isinstance(v, list) or len(v) not in (2, 3):
            raise _err(f, pk, v, 'must be [low, high] or [low, high, "log" | "linear"]')
        lo, hi, *scale = v
        if not all(
            isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x) for x in (lo, hi)
        ):
            raise _err(f, pk, v, "low and high must be finite numbers")
        if scale and scale[0] not in ("log", "linear"):
            raise _err(f, pk, scale[0], 'the scale must be "log" or "linear"')
        log = bool(scale) and scale[0] == "log"
        if not lo < hi:
            raise _err(f, pk, v, f"low {lo!r} must be below high {hi!r}")
        if log and lo <= 0:
            raise _err(f, pk, v, f"a log range needs low > 0 (low = {lo!r})")
        out[p] = (float(lo), float(hi), log)
    return out


def _timeout(f, key, v) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v) or v < 0:
        raise _err(f, key, v, "must be a number of seconds >= 0")
    return float(v)


def _check_values(f, key, model, variables, params, where=""):
    for p, v in params.items():
        var = variables.get(p)
        if var is None or var.causality != "parameter":
            known = sorted(n for n, x in variables.items() if x.causality == "parameter")
            raise _err(f, f"{key}.{p}{where}", v, f"{model} has no parameter {p!r}; parameters: {known}")
        num = isinstance(v, (int, float)) and not isinstance(v, bool)
        ok = {
            "Real": num,
            "Integer": isinstance(v, int) and not isinstance(v, bool) and -(2**31) <= v < 2**31,
            "Boolean": isinstance(v, bool),
            "String": isinstance(v, str),
            "Enumeration": isinstance(v, int) and not isinstance(v, bool),
        }.get(var.type, False)
        if not ok:
            raise _err(f, f"{key}.{p}{where}", v, f"{model}.{p} is an FMI {var.type}")


def check_params(f, comp, model, params, vars_) -> None:
    """``[components.<comp>] params`` of a user model (its own parameter names)."""
    where = f" (case {vars_})" if vars_ else ""
    m = declared()[model]
    _check_values(f, f"components.{comp}.params", model, m.variables, params, where)


def parameter_names(model) -> set:
    """The parameter names of the user model ``model`` (causality parameter)."""
    return {n for n, v in declared()[model].variables.items() if v.causality == "parameter"}


def default_of(model, param):
    """The start value of a user model's parameter (its ``params`` first), else None."""
    m = declared()[model]
    if param in m.params:
        return m.params[param]
    v = m.variables.get(param)
    if v is None or v.start is None:
        return None
    try:
        return float(v.start) if v.type == "Real" else v.start
    except ValueError:
        return v.start


def variables_view(m: UserModel) -> dict:
    """Its variables under the names the scenario uses: a mapped variable under our port
    name, the others under their own (the view ``check_against_fmus`` checks ports on)."""
    view = {n: v for n, v in m.variables.items() if n not in set(m.ports.values())}
    for ours, its in m.ports.items():
        view[ours] = m.variables[its]
    return view


def whole_multiple(step: float, fmu_step: float) -> bool:
    """``step`` is a whole multiple (>= 1, relative 1e-9) of a fixed-step FMU's ``fmu_step``."""
    k = step / fmu_step
    return round(k) >= 1 and abs(k - round(k)) <= 1e-9 * k


def check_models(sc) -> None:
    """What needs the expanded scenario ``sc``: a fixed-step user FMU's step divides
    ``run.step``, every connected port of a user model is Real."""
    f = str(sc.path)
    # a Monte-Carlo study's cases share their sweep cases' models: one case per sweep case
    cases = sc.cases.representatives() if hasattr(sc.cases, "representatives") else sc.cases
    used = {m for c in cases for m, _ in c.components.values()}
    for name, m in sc.models.items():
        if name not in used or m.step_size is None:
            continue
        if not whole_multiple(sc.step, m.step_size):
            raise _err(
                f,
                f"models.{name}.fmu",
                m.fmu_name,
                f"a fixed-step FMU (canHandleVariableCommunicationStepSize false) with stepSize "
                f"{m.step_size!r} s: run.step = {sc.step!r} s must be a whole multiple of it",
            )
    for case in cases:
        for i, pair in enumerate(sc.connections):
            for dotted in pair:
                comp, var = dotted.split(".", 1)
                model = case.components[comp][0]
                if model in sc.models:
                    v = variables_view(sc.models[model]).get(var)
                    if v is not None and v.type != "Real":
                        raise _err(
                            f,
                            f"connections[{i}]",
                            dotted,
                            f"{model}'s {v.name!r} is an FMI {v.type}: only Real variables are connected",
                        )


# ---- the run ----------------------------------------------------------------------
def add_user_fmus(sc, fmus: dict) -> dict:
    """``fmus`` (model name -> FMU file) with the scenario's user models added."""
    models = getattr(sc, "models", None) or {}
    return {**fmus, **{n: str(m.path) for n, m in models.items()}} if models else fmus


def metadata_entry(sc) -> dict:
    """metrics.json's ``user_models``: per user model its file (as the scenario names it),
    sha256, ports, start values and unit factors (empty without user models)."""
    models = getattr(sc, "models", None) or {}
    if not models:
        return {}
    raw = (getattr(sc, "raw", None) or {}).get("models", {})
    return {
        "user_models": {
            n: {
                "fmu": raw.get(n, {}).get("fmu", m.fmu_name),
                "sha256": m.sha256,
                "ports": m.ports,
                "params": m.params,
                "scales": m.scales,
            }
            for n, m in models.items()
        }
    }


def context(sc) -> dict:
    """The case-context entry of the user models (empty without any)."""
    models = getattr(sc, "models", None) or {}
    return {"user_models": {n: m.spec() for n, m in models.items()}} if models else {}


def uses_user_model(ctx, case) -> bool:
    um = ctx.get("user_models")
    return bool(um) and any(m in um for m, _ in case.components.values())


def _translate(ctx, case, fmus):
    um = ctx["user_models"]
    ports = {c: um[m]["ports"] for c, (m, _) in case.components.items() if m in um}

    def its(dotted):
        comp, var = dotted.split(".", 1)
        return f"{comp}.{ports[comp].get(var, var)}" if comp in ports else dotted

    comps, scales = {}, {}
    for c, (m, p) in case.components.items():
        if m in um:
            comps[c] = (fmus[m], {**um[m]["params"], **p})
            if um[m]["scales"]:
                scales[c] = dict(um[m]["scales"])
        else:
            comps[c] = (fmus[m], p)
    conns = [(its(a), its(b)) for a, b in ctx["connections"]]
    record = [its(r) for r in case.record]
    used = {d for pair in conns for d in pair} | set(record)
    scales = {c: {v: x for v, x in fs.items() if f"{c}.{v}" in used} for c, fs in scales.items()}
    scales = {c: fs for c, fs in scales.items() if fs}
    back = {its(r): r for r in case.record}
    return comps, conns, record, scales, back


_PROGRESS_OUT = None  # the child's progress stream (stdout), None in a worker


_WATCHED: set = set()  # the child's components of user models in the case it runs


def _watch_do_step(clock_path: str):
    """In the child only, once: every ``fmi2DoStep`` of a user FMU's instance (a component
    in :data:`_WATCHED`) first writes its ``t`` into the 8-byte file ``clock_path`` (mapped
    in memory, ~0.3 us a step), so that the parent can name the step a crash or hang
    happened in.  The Python step loop takes ``doStep`` from the per-FMU data the master
    builds: wrapped there, nothing else changes (the compiled loop of all-native runs does
    not call it: progress reports only)."""
    import ctypes
    import mmap

    from ..cosim import master

    fh = open(clock_path, "r+b")  # noqa: SIM115 - kept open for the child's life
    mm = mmap.mmap(fh.fileno(), 8)
    clock = (ctypes.c_double * 1).from_buffer(mm)
    init = master._Comp.__init__

    def patched(self, name, inst):
        init(self, name, inst)
        if name in _WATCHED:
            raw = self.doStep

            def do_step(c, t_arg, h_arg, flag):
                clock[0] = t_arg.value
                return raw(c, t_arg, h_arg, flag)

            self.doStep = do_step

    master._Comp.__init__ = patched
    _watch_do_step.keep = (fh, mm, clock)


def cosimulate_user(ctx, case, fmus):
    """The case through the master, with the user models' names and unit scales; the
    result's fields under the scenario's names."""
    from ..cosim.master import cosimulate

    comps, conns, record, scales, back = _translate(ctx, case, fmus)
    _WATCHED.clear()
    _WATCHED.update(c for c, (m, _) in case.components.items() if m in ctx["user_models"])
    progress = None
    if _PROGRESS_OUT is not None:
        t0, h = 0.0, ctx["step"]

        def progress(k, n):
            _PROGRESS_OUT.write(f"{PROGRESS}{t0 + k * h!r}\n")
            _PROGRESS_OUT.flush()

    res = cosimulate(
        comps,
        conns,
        0.0,
        case.t_stop,
        ctx["step"],
        record,
        coupling=ctx["coupling"],
        order=ctx["order"],
        instance_prefix=f"{case.id}.",
        progress=progress,
        scales=scales,
    )
    res.dtype.names = tuple(back.get(n, n) for n in res.dtype.names)
    return res


def case_timeout(ctx, case, steps: int) -> float:
    um = ctx["user_models"]
    return max(
        um[m]["timeout_base_s"] + um[m]["timeout_per_step_s"] * steps
        for m, _ in case.components.values()
        if m in um
    )


class _Sandbox:
    """The child process of a worker that runs its cases with user FMUs, one at a time
    (``python -m nanopos.experiments.own_fmu_child DIR PPID``): a case is handed over as
    ``DIR/case.pkl`` and the line ``RUN``; the child answers with ``DIR/result.pkl`` and the
    line ``nanopos-done``, and reports progress lines meanwhile.  It is started on the
    first such case and kept for the next ones (one Python start per worker, not per
    case); a child that crashed or outlived a case's timeout is gone, and the next case
    starts a new one.  Its stderr goes to ``DIR/stderr``."""

    def __init__(self):
        import selectors

        self.dir = Path(tempfile.mkdtemp(prefix="nanopos-own-"))
        self.clock = self.dir / "clock"
        self.clock.write_bytes(struct.pack("d", -1.0))
        self.err = open(self.dir / "stderr", "ab")  # noqa: SIM115 - the child's stderr, kept
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(
            [
                str(Path(__file__).resolve().parents[2]),
                *[p for p in env.get("PYTHONPATH", "").split(os.pathsep) if p],
            ]
        )
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "nanopos.experiments.own_fmu_child", str(self.dir), str(os.getpid())],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            stderr=self.err,
            env=env,
            start_new_session=True,
        )
        self.sel = selectors.DefaultSelector()
        self.sel.register(self.proc.stdout, selectors.EVENT_READ)

    def run(self, payload, timeout: float):
        """``("done", result)`` or ``(how, (rc, progress times, t of the last user step,
        stderr tail))`` with ``how`` ``"hung"`` or ``"died"``."""
        self.clock.write_bytes(struct.pack("d", -1.0))
        err_at = self.err.tell()
        out = self.dir / "result.pkl"
        out.unlink(missing_ok=True)
        with open(self.dir / "case.pkl", "wb") as fh:
            pickle.dump(payload, fh)
        reached, buf, how = [], b"", "died"
        deadline = time.monotonic() + timeout
        try:
            self.proc.stdin.write(b"RUN\n")
            self.proc.stdin.flush()
        except OSError:  # the child is already gone
            deadline = 0.0
        fd = self.proc.stdout.fileno()
        while deadline:
            left = deadline - time.monotonic()
            if left <= 0:
                how = "hung"
                break
            if not self.sel.select(left):
                continue
            data = os.read(fd, 65536)
            if not data:
                break
            buf += data
            *lines, buf = buf.split(b"\n")
            for ln in lines:
                if ln.startswith(PROGRESS.encode()):
                    reached.append(float(ln[len(PROGRESS) :]))
                elif ln == b"nanopos-done" and out.is_file():
                    with open(out, "rb") as fh:
                        return "done", pickle.load(fh)
        self.kill()
        t_step = struct.unpack("d", self.clock.read_bytes())[0]
        with open(self.dir / "stderr", "rb") as fh:
            fh.seek(err_at)
            tail = " ".join(fh.read().decode(errors="replace").split())[-300:]
        return how, (self.proc.returncode, reached, t_step, tail)

    def alive(self) -> bool:
        return self.proc.poll() is None

    def kill(self):
        if self.proc.poll() is None:
            self.proc.kill()
        self.proc.wait()

    def close(self):
        self.kill()
        self.err.close()
        shutil.rmtree(self.dir, ignore_errors=True)


_SANDBOX: _Sandbox | None = None


def _sandbox() -> _Sandbox:
    global _SANDBOX
    if _SANDBOX is not None and not _SANDBOX.alive():
        _SANDBOX.close()
        _SANDBOX = None
    if _SANDBOX is None:
        import atexit

        _SANDBOX = _Sandbox()
        atexit.register(_SANDBOX.close)
    return _SANDBOX


def run_isolated(ctx, case, fmus, traces, info):
    """Run the case (it has a user FMU) in this worker's child process: ``(info, trace)``
    as :func:`.case_run.run_one` (``info``: the case's record, ``case_run.case_info``); a
    child that crashes, aborts or outlives the case's timeout makes the case ``failed`` with a message naming the FMU(s), how the child
    ended and the simulated time (that of the last ``fmi2DoStep`` a user FMU was given,
    else the last progress report, every 1000 steps)."""
    info = dict(info)  # the case's record (case_run.case_info), filled here on a failure
    um = ctx["user_models"]
    users = sorted({m for m, _ in case.components.values() if m in um})
    who = ", ".join(f"{m} ({um[m]['fmu']})" for m in users)
    timeout = case_timeout(ctx, case, info["steps"])
    t0 = time.perf_counter()
    box = _sandbox()
    how, got = box.run((dict(ctx, in_child=True), case, fmus, traces), timeout)
    if how == "done":
        return got
    rc, reached, t_step, tail = got
    wall = time.perf_counter() - t0
    h, n = ctx["step"], info["steps"]
    t_last = reached[-1] if reached else 0.0
    upto = min(t_last + 1000 * h, n * h)  # progress is reported every 1000 steps
    if t_step >= 0:
        when = (
            f"at t = {t_step:.9g} s simulated (in or after its fmi2DoStep(t = {t_step:.9g} s); "
            f"the case runs to {n * h:.6g} s)"
        )
    else:  # no step of it recorded: in instantiation or initialisation, or the compiled loop
        when = (
            f"before t = {upto:.6g} s simulated, with no fmi2DoStep of it recorded (last progress "
            f"report t = {t_last:.6g} s; the case runs to {n * h:.6g} s)"
        )
    if how == "hung":
        what = (
            f"no result within the case's timeout of {timeout:.3g} s wall time (timeout_base_s + "
            f"timeout_per_step_s x {n} steps): the process was killed; it hung {when}"
        )
    elif rc is not None and rc < 0:
        try:
            sig = signal.Signals(-rc).name
        except ValueError:
            sig = f"signal {-rc}"
        what = f"its process was ended by {sig} {when}"
    else:
        what = f"its process exited with code {rc} without a result {when}"
    info.update(
        status="failed",
        wall_time_s=wall,
        error=f"user FMU {who}: {what}" + (f" [stderr: {tail}]" if tail else ""),
    )
    return info, None
