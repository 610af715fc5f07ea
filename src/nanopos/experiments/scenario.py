"""Scenario files (TOML): schema, validation with precise errors, case expansion.

A scenario names its components (FMU model + parameters), the connections,
the run settings, the recorded signals, the metrics, and one or more sweeps
whose cartesian products are the cases.  The full schema is in
``docs/master.md``; in short::

    name = "tracking"                              # optional (default: file stem)
    description = "..."
    connections = ["ref.y_ref -> ctrl.y_ref", "ctrl.u -> plant.u", ...]
    record = ["ref.y_ref", "plant.y", "ctrl.u", "plant.saturated"]
    record_optional = ["ctrl.s1", "ctrl.ds_last"]  # recorded where the model has them

    [run]
    step = 5e-5                  # s, communication step (> 0)
    coupling = "gauss-seidel"    # or "jacobi"
    order = ["ref", "ctrl", "plant"]
    periods_of = "ref.frequency" # duration in whole periods of this parameter ...
    transient_periods = 2        #   ... discarded (and at least min_transient s)
    measure_periods = 3          #   ... measured
    min_transient = 0.01
    # or: duration = 0.1 and transient = 0.02 (seconds)

    [components.ctrl]
    model = "PidController"
    params = { feedforward = false }

    [metrics]
    error = ["plant.y", "ref.y_ref"]   # e = first - second [um]
    control = "ctrl.u"                 # RMS / peak [V]
    saturation = "plant.saturated"     # count over the measured window

    [[sweep]]                          # one sweep = cartesian product of its lists
    group = "tracking"
    "ctrl.model" = ["GfntsmcController", "PidController"]
    "ref.frequency" = [25.0, 50.0]
    "ctrl.feedforward" = [true, false]

Errors are :class:`ScenarioError` whose message names the file, the key (a
dotted path into the file) and the offending value, and the allowed
range or choices.
"""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same API from the tomli backport
    import tomli as tomllib

from ..cosim.master import COUPLINGS
from ..cosim.registry import COMPONENTS, core_class

__all__ = ["ScenarioError", "Scenario", "Case", "load_scenario", "check_against_fmus"]

_TOP = {"name", "description", "connections", "record", "record_optional", "run", "components",
        "metrics", "sweep", "tuned"}
_RUN = {"step", "coupling", "order", "periods_of", "transient_periods", "measure_periods",
        "min_transient", "duration", "transient"}
_COMP = {"model", "params", "preset"}
_METRICS = {"error", "control", "saturation"}


class ScenarioError(ValueError):
    """A scenario file that cannot run: names file, key and value."""

    def __init__(self, file, key, value, msg):
        self.file, self.key, self.value = str(file), key, value
        super().__init__(f"{file}: {key} = {value!r}: {msg}")


@dataclass
class Case:
    """One run of a scenario."""

    id: str
    group: str
    vars: dict  # dotted sweep key -> value (what distinguishes the case)
    components: dict  # name -> (model, params)
    t_stop: float
    t_measure: float  # start of the measured window [s]
    period: float | None = None
    record: list = field(default_factory=list)


@dataclass
class Scenario:
    path: Path
    name: str
    description: str
    step: float
    coupling: str
    order: list
    connections: list  # [(src, dst)]
    record: list
    record_optional: list
    metrics: dict
    cases: list
    raw: dict


def _is_num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _split(file, key, value):
    if not isinstance(value, str) or value.count(".") < 1 or value.startswith(".") \
            or value.endswith("."):
        raise ScenarioError(file, key, value, "must be a dotted name 'component.variable'")
    return value.split(".", 1)


def load_scenario(path) -> Scenario:
    """Read, validate and expand a scenario file (no FMU is touched).

    Checks the schema, types, ranges, model names and component names, and
    every case's parameters through the core class's ``from_params`` (the same
    checks the FMU makes), one table at a time.  Port names are checked against
    the FMUs by :func:`check_against_fmus`.
    """
    path = Path(path)
    f = str(path)
    raw = _read_toml(f, path)
    name, desc = _header(f, raw, path)
    base = _components(f, raw)
    conns = _connections(f, raw, base)
    record = _names_list(f, raw, "record", list(base), required=True)
    record_opt = _names_list(f, raw, "record_optional", list(base), required=False)
    run = _run(f, raw, base)
    metrics = _metrics(f, raw, base, record)
    cases = _cases(f, raw, base, run, record, _tuned(f, raw, base, path))
    return Scenario(path, name, desc, run.step, run.coupling, list(run.order), conns, record, record_opt,
                    metrics, cases, raw)


# ---- one function per table of the file -----------------------------------------
def _read_toml(f, path) -> dict:
    if not path.is_file():
        raise ScenarioError(f, "(file)", str(path), "no such file")
    try:
        raw = tomllib.loads(path.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f, "(syntax)", path.name, f"not valid TOML: {exc}") from None
    except UnicodeDecodeError as exc:
        raise ScenarioError(f, "(file)", path.name, f"not UTF-8 text: {exc}") from None
    for k in raw:
        if k not in _TOP:
            raise ScenarioError(f, k, raw[k], f"unknown key; allowed: {sorted(_TOP)}")
    return raw


def _header(f, raw, path) -> tuple[str, str]:
    name = raw.get("name", path.stem)
    if not isinstance(name, str) or not name or not all(c.isalnum() or c in "-_" for c in name):
        raise ScenarioError(f, "name", name, "must be a non-empty string of letters, digits, - and _")
    desc = raw.get("description", "")
    if not isinstance(desc, str):
        raise ScenarioError(f, "description", desc, "must be a string")
    return name, desc


def _components(f, raw) -> dict:
    """``[components.<name>]``: name -> (model, params)."""
    comps = raw.get("components")
    if not isinstance(comps, dict) or not comps:
        raise ScenarioError(f, "components", comps, "missing or empty: needs [components.<name>] tables")
    base = {}
    for cname, spec in comps.items():
        key = f"components.{cname}"
        if not all(c.isalnum() or c == "_" for c in cname):
            raise ScenarioError(f, key, cname, "component names are letters, digits and _")
        if not isinstance(spec, dict):
            raise ScenarioError(f, key, spec, "must be a table with model and params")
        for k in spec:
            if k not in _COMP:
                raise ScenarioError(f, f"{key}.{k}", spec[k], f"unknown key; allowed: {sorted(_COMP)}")
        if "model" not in spec:
            raise ScenarioError(f, f"{key}.model", None, f"missing; one of {sorted(COMPONENTS)}")
        _check_model(f, f"{key}.model", spec["model"])
        params = spec.get("params", {})
        if not isinstance(params, dict):
            raise ScenarioError(f, f"{key}.params", params, "must be a table of parameter = value")
        for p, v in params.items():
            if not (_is_num(v) or isinstance(v, (bool, str))):
                raise ScenarioError(f, f"{key}.params.{p}", v, "must be a number, boolean or string")
        base[cname] = (spec["model"], {**_preset(f, key, spec), **params})
    return base


def _preset(f, key, spec) -> dict:
    """``preset = "<name>"``: a named parameter set of the model (physics.bench.PRESETS),
    under the component's explicit ``params``."""
    if "preset" not in spec:
        return {}
    from ..physics.bench import PRESETS

    name, model = spec["preset"], spec["model"]
    known = PRESETS.get(model, {})
    if not isinstance(name, str) or name not in known:
        raise ScenarioError(f, f"{key}.preset", name,
                            f"unknown preset of {model}; known: {sorted(known) or 'none'}")
    return dict(known[name])


def _connections(f, raw, base) -> list:
    names = list(base)
    conns = []
    lst = raw.get("connections")
    if not isinstance(lst, list) or not lst:
        raise ScenarioError(f, "connections", lst, "missing or empty: a list of 'a.out -> b.in'")
    for i, c in enumerate(lst):
        key = f"connections[{i}]"
        if not isinstance(c, str) or c.count("->") != 1:
            raise ScenarioError(f, key, c, "must be a string 'component.output -> component.input'")
        src, dst = (s.strip() for s in c.split("->"))
        for side in (src, dst):
            comp, _ = _split(f, key, side)
            if comp not in base:
                raise ScenarioError(f, key, c, f"unknown component {comp!r}; components: {names}")
        conns.append((src, dst))
    return conns


@dataclass
class RunSpec:
    """The validated ``[run]`` table: the step, the coupling, the order and how long
    each case runs (whole periods of a parameter, or a duration)."""

    step: float
    coupling: str
    order: list
    periods_of: tuple | None = None  # (component, parameter)
    transient_periods: int = 1
    measure_periods: int = 1
    min_transient: float = 0.0
    duration: float | None = None
    transient: float = 0.0
    raw: dict = field(default_factory=dict)


def _run(f, raw, base) -> RunSpec:
    names = list(base)
    run = raw.get("run")
    if not isinstance(run, dict):
        raise ScenarioError(f, "run", run, "missing: needs a [run] table")
    for k in run:
        if k not in _RUN:
            raise ScenarioError(f, f"run.{k}", run[k], f"unknown key; allowed: {sorted(_RUN)}")
    if "step" not in run:
        raise ScenarioError(f, "run.step", None, "missing: communication step in s (e.g. 5e-5)")
    step = _positive(f, "run.step", run["step"], "s")
    if step > 1e-2:
        raise ScenarioError(f, "run.step", step, "must be <= 0.01 s (the plant's modes need small steps)")
    coupling = run.get("coupling", "gauss-seidel")
    if coupling not in COUPLINGS:
        raise ScenarioError(f, "run.coupling", coupling, f"must be one of {list(COUPLINGS)}")
    order = run.get("order", names)
    if not isinstance(order, list) or sorted(order) != sorted(names) \
            or not all(isinstance(o, str) for o in order):
        raise ScenarioError(f, "run.order", order, f"must list every component once: {names}")
    spec = RunSpec(step, coupling, list(order), raw=run)
    if "periods_of" in run:
        if "duration" in run or "transient" in run:
            raise ScenarioError(f, "run.duration", run.get("duration", run.get("transient")),
                                "give either periods_of (+ transient_periods, measure_periods) "
                                "or duration (+ transient), not both")
        pcomp, ppar = _split(f, "run.periods_of", run["periods_of"])
        if pcomp not in base:
            raise ScenarioError(f, "run.periods_of", run["periods_of"],
                                f"unknown component {pcomp!r}; components: {names}")
        spec.periods_of = (pcomp, ppar)
        spec.transient_periods = _count(f, "run.transient_periods", run.get("transient_periods", 1), 0)
        spec.measure_periods = _count(f, "run.measure_periods", run.get("measure_periods", 1), 1)
        spec.min_transient = _nonneg(f, "run.min_transient", run.get("min_transient", 0.0), "s")
    else:
        if "duration" not in run:
            raise ScenarioError(f, "run.duration", None, "missing: give duration [s] or periods_of")
        spec.duration = _positive(f, "run.duration", run["duration"], "s")
        spec.transient = _nonneg(f, "run.transient", run.get("transient", 0.0), "s")
        if spec.transient >= spec.duration:
            raise ScenarioError(f, "run.transient", spec.transient,
                                f"must be < run.duration = {spec.duration}")
    return spec


def _metrics(f, raw, base, record) -> dict:
    names = list(base)
    met = raw.get("metrics", {})
    if not isinstance(met, dict):
        raise ScenarioError(f, "metrics", met, "must be a table")
    for k in met:
        if k not in _METRICS:
            raise ScenarioError(f, f"metrics.{k}", met[k], f"unknown key; allowed: {sorted(_METRICS)}")
    metrics = {}
    if "error" in met:
        e = met["error"]
        if not (isinstance(e, list) and len(e) == 2):
            raise ScenarioError(f, "metrics.error", e, "must be [measured, reference] dotted names")
        for s in e:
            if _split(f, "metrics.error", s)[0] not in base:
                raise ScenarioError(f, "metrics.error", s, f"unknown component; components: {names}")
        metrics["error"] = list(e)
    for k in ("control", "saturation"):
        if k in met:
            if _split(f, f"metrics.{k}", met[k])[0] not in base:
                raise ScenarioError(f, f"metrics.{k}", met[k], f"unknown component; components: {names}")
            metrics[k] = met[k]
    for k, v in metrics.items():
        for s in (v if isinstance(v, list) else [v]):
            if s not in record:
                raise ScenarioError(f, f"metrics.{k}", s, "must also be listed in record")
    return metrics


def _sweep_axes(f, skey, sw, base) -> list:
    """One ``[[sweep]]`` table's axes: ``(key, component, what, values)``."""
    names = list(base)
    axes = []
    for k, vals in sw.items():
        if k == "group":
            continue
        key = f"{skey}.{k!r}" if "." in k else f"{skey}.{k}"
        comp, what = _split(f, key, k)
        if comp not in base:
            raise ScenarioError(f, key, k, f"unknown component {comp!r}; components: {names}")
        if not isinstance(vals, list) or not vals:
            raise ScenarioError(f, key, vals, "must be a non-empty list of values")
        for v in vals:
            if what == "model":
                _check_model(f, key, v)
            elif not (_is_num(v) or isinstance(v, (bool, str))):
                raise ScenarioError(f, key, v, "values must be numbers, booleans or strings")
        axes.append((k, comp, what, vals))
    return axes


def _case_times(f, run: RunSpec, cc) -> tuple[float, float, float | None]:
    """``(t_stop, t_measure, period)`` of one case."""
    step = run.step
    if run.periods_of is None:
        return round(run.duration / step) * step, round(run.transient / step) * step, None
    pcomp, ppar = run.periods_of
    m, p = cc[pcomp]
    freq = p.get(ppar, _default(m, ppar))
    if not (_is_num(freq) and freq > 0):
        raise ScenarioError(f, "run.periods_of", run.raw["periods_of"],
                            f"parameter value {freq!r} is not a positive frequency")
    period = 1.0 / freq
    spp = period / step
    if abs(spp - round(spp)) > 1e-6 * spp:
        raise ScenarioError(f, f"components.{pcomp}.params.{ppar}", freq,
                            f"its period {period!r} s is not a whole number of steps "
                            f"run.step = {step!r} s ({spp:.6g} steps)")
    spp = round(spp)
    n_t = max(run.transient_periods, math.ceil(run.min_transient / period - 1e-9))
    return (n_t + run.measure_periods) * spp * step, n_t * spp * step, period


def _tuned(f, raw, base, path) -> tuple:
    """``[tuned]``: ``dir`` (relative to the scenario file) of ``<Model>.toml`` files written by
    ``nanopos tune`` and the ``component`` they apply to: each case whose component has such a
    model takes the file's ``[params]`` under the case's own parameters."""
    t = raw.get("tuned")
    if t is None:
        return None, {}
    if not isinstance(t, dict) or set(t) - {"dir", "component"} or "dir" not in t:
        raise ScenarioError(f, "tuned", t, "must be a table with dir (and component, default ctrl)")
    comp = t.get("component", "ctrl")
    if comp not in base:
        raise ScenarioError(f, "tuned.component", comp, f"unknown component; components: {list(base)}")
    d = (path.parent / str(t["dir"])).resolve()
    if not d.is_dir():
        raise ScenarioError(f, "tuned.dir", t["dir"], f"no such directory ({d})")
    params = {}
    for p in sorted(d.glob("*.toml")):
        try:
            params[p.stem] = dict(tomllib.loads(p.read_text())["params"])
        except (tomllib.TOMLDecodeError, KeyError) as exc:
            raise ScenarioError(f, "tuned.dir", str(p), f"not a tuned-parameter file ({exc})") from None
    return comp, params


def _cases(f, raw, base, run: RunSpec, record, tuned=(None, {})) -> list:
    """``[[sweep]]`` tables -> cases (the cartesian product of each sweep's lists)."""
    sweeps = raw.get("sweep", [{}])
    if isinstance(sweeps, dict) or not isinstance(sweeps, list) or not sweeps:
        raise ScenarioError(f, "sweep", sweeps, "must be an array of tables [[sweep]]")
    cases, ids = [], set()
    for si, sw in enumerate(sweeps):
        skey = f"sweep[{si}]"
        if not isinstance(sw, dict):
            raise ScenarioError(f, skey, sw, "must be a table")
        group = sw.get("group", f"sweep{si}" if len(sweeps) > 1 else "main")
        if not isinstance(group, str) or not group.replace("_", "").isalnum():
            raise ScenarioError(f, f"{skey}.group", group, "must be a word (letters, digits, _)")
        axes = _sweep_axes(f, skey, sw, base)
        for combo in itertools.product(*[a[3] for a in axes]):
            cc = {n: (m, dict(p)) for n, (m, p) in base.items()}
            vars_ = {}
            presets = {}
            for (k, comp, what, _), v in zip(axes, combo, strict=True):
                vars_[k] = v
                m, p = cc[comp]
                if what == "model":
                    cc[comp] = (v, p)
                elif what == "preset":
                    presets[comp] = (k, v)
                else:
                    p[what] = v
            for comp, (k, v) in presets.items():  # a swept preset lies under the explicit params
                m, p = cc[comp]
                cc[comp] = (m, {**_preset(f, f"{skey}.{k!r}", {"model": m, "preset": v}), **p})
            tcomp, tparams = tuned
            if tcomp is not None and cc[tcomp][0] in tparams:
                m, p = cc[tcomp]
                cc[tcomp] = (m, {**tparams[m], **p})
            _normalise(cc)
            cid = _case_id(group if len(sweeps) > 1 else "", vars_)
            if cid in ids:
                raise ScenarioError(f, skey, vars_, f"case {cid!r} appears twice")
            ids.add(cid)
            # every case's parameters through the core (same checks as the FMU)
            for comp, (m, p) in cc.items():
                _check_params(f, comp, m, p, vars_)
            t_stop, t_meas, period = _case_times(f, run, cc)
            cases.append(Case(cid, group, vars_, cc, t_stop, t_meas, period, list(record)))
    return cases


def check_against_fmus(sc: Scenario, fmu_paths: dict) -> None:
    """Check models, parameter names/types and port names against the FMUs'
    model descriptions; fills each case's record (record + available
    record_optional).  ``fmu_paths``: model name -> FMU file."""
    from ..cosim.fmi_host import extracted

    f = str(sc.path)
    mds = {}

    def md_of(model, key):
        if model not in mds:
            p = fmu_paths.get(model)
            if p is None or not Path(p).is_file():
                raise ScenarioError(f, key, model, f"no FMU built for this model (built: "
                                    f"{sorted(m for m, q in fmu_paths.items() if Path(q).is_file())})")
            mds[model] = {v.name: v for v in extracted(p)[0].modelVariables}
        return mds[model]

    for case in sc.cases:
        where = f" (case {case.id})" if len(sc.cases) > 1 else ""
        vs = {}
        for comp, (model, params) in case.components.items():
            vs[comp] = md_of(model, f"components.{comp}.model" + where)
            for p, v in params.items():
                key = f"components.{comp}.params.{p}{where}"
                var = vs[comp].get(p)
                if var is None or var.causality != "parameter":
                    known = sorted(n for n, x in vs[comp].items() if x.causality == "parameter")
                    raise ScenarioError(f, key, v, f"{model} has no parameter {p!r}; parameters: {known}")
                ok = {"Real": _is_num(v), "Integer": isinstance(v, int) and not isinstance(v, bool),
                      "Boolean": isinstance(v, bool), "String": isinstance(v, str)}.get(var.type, False)
                if not ok:
                    raise ScenarioError(f, key, v, f"{model}.{p} is of type {var.type}")

        for i, (s, d) in enumerate(sc.connections):
            _port(f, case, vs, s, ("output",), f"connections[{i}]{where}")
            _port(f, case, vs, d, ("input",), f"connections[{i}]{where}")
        for i, r in enumerate(sc.record):
            _port(f, case, vs, r, ("output",), f"record[{i}]{where}")
        case.record = list(sc.record)
        for r in sc.record_optional:
            comp, var = r.split(".", 1)
            if var in vs[comp] and vs[comp][var].causality == "output" and r not in case.record:
                case.record.append(r)


# ---- helpers -----------------------------------------------------------------
def _port(f, case, vs, dotted, causality, key):
    comp, var = dotted.split(".", 1)
    v = vs[comp].get(var)
    if v is None or v.causality not in causality:
        model = case.components[comp][0]
        known = sorted(n for n, x in vs[comp].items() if x.causality in causality)
        raise ScenarioError(f, key, dotted, f"{model} has no {'/'.join(causality)} {var!r}; has {known}")
    return v


def _normalise(cc):
    """Friendly spellings: ScanReference waveform by name -> its Integer code."""
    from ..physics.reference import WAVEFORMS

    for m, p in cc.values():
        if m == "ScanReference" and isinstance(p.get("waveform"), str) and p["waveform"] in WAVEFORMS:
            p["waveform"] = WAVEFORMS[p["waveform"]]


def _check_model(f, key, model):
    if not isinstance(model, str) or model not in COMPONENTS:
        raise ScenarioError(f, key, model, f"unknown model; one of {sorted(COMPONENTS)}")


def _default(model, param):
    cls = core_class(model)
    return getattr(cls, "PARAM_DEFAULTS", {}).get(param)


def _check_params(f, comp, model, params, vars_):
    where = f" (case {vars_})" if vars_ else ""
    try:
        cls = core_class(model)
    except ImportError as exc:
        raise ScenarioError(f, f"components.{comp}.model", model,
                            f"its core is not available in this installation ({exc})") from None
    allowed = getattr(cls, "PARAM_DEFAULTS", None)
    for p, v in params.items():
        if allowed is not None and p not in allowed:
            raise ScenarioError(f, f"components.{comp}.params.{p}{where}", v,
                                f"{model} has no parameter {p!r}; parameters: {sorted(allowed)}")
    try:
        cls.from_params(**params)
    except (ValueError, TypeError) as exc:
        bad = [p for p in params if re.search(rf"(^|[^\w.]){re.escape(p)}\s*=", str(exc))]
        key = f"components.{comp}.params" + (f".{bad[0]}" if bad else "")
        val = params[bad[0]] if bad else params
        raise ScenarioError(f, key + where, val, f"rejected by {model}: {exc}") from None


def _names_list(f, raw, key, names, required):
    lst = raw.get(key, [] if not required else None)
    if not isinstance(lst, list) or (required and not lst):
        raise ScenarioError(f, key, lst, "missing or empty: a list of 'component.variable'")
    for i, r in enumerate(lst):
        comp, _ = _split(f, f"{key}[{i}]", r)
        if comp not in names:
            raise ScenarioError(f, f"{key}[{i}]", r, f"unknown component {comp!r}; components: {names}")
    if len(set(lst)) != len(lst):
        raise ScenarioError(f, key, lst, "lists a signal twice")
    return list(lst)


def _positive(f, key, v, unit):
    if not _is_num(v) or not math.isfinite(v) or v <= 0:
        raise ScenarioError(f, key, v, f"must be a number > 0 ({unit})")
    return float(v)


def _nonneg(f, key, v, unit):
    if not _is_num(v) or not math.isfinite(v) or v < 0:
        raise ScenarioError(f, key, v, f"must be a number >= 0 ({unit})")
    return float(v)


def _count(f, key, v, lo):
    if isinstance(v, bool) or not isinstance(v, int) or v < lo:
        raise ScenarioError(f, key, v, f"must be an integer >= {lo}")
    return v


def _fmt(v):
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float):
        return f"{v:g}"
    return str(v)


_SHORT = {"GfntsmcController": "gfntsmc", "LhosmcController": "lhosmc", "PpfiController": "ppfi",
          "PidController": "pid", "PiezoAxis": "plant", "ScanReference": "ref"}


def _case_id(group, vars_):
    parts = [group] if group else []
    for k, v in vars_.items():
        comp, what = k.split(".", 1)
        if what == "model":
            parts.append(_SHORT.get(v, v).lower())
        else:
            parts.append(f"{what}{_fmt(v)}")
    cid = "_".join(parts) or "case"
    return "".join(c if c.isalnum() or c in "-_." else "-" for c in cid)
