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

__all__ = ["ScenarioError", "Scenario", "Case", "load_scenario", "check_against_fmus", "CheckSpec",
           "SignalTolerance", "CHECK_DEFAULTS", "LIMITS", "DISTRIBUTIONS", "draw_sample", "FMU_KINDS"]

_TOP = {"name", "description", "connections", "record", "record_optional", "run", "components",
        "metrics", "sweep", "check", "montecarlo", "tuned",
        "models"}  # own-FMU hook (issue 26): [models.<Name>] tables, own_fmu.py
_RUN = {"step", "coupling", "order", "periods_of", "transient_periods", "measure_periods",
        "min_transient", "duration", "transient", "fmus"}
#: the kinds of FMU a scenario can run on (``[run] fmus``; ``nanopos run --fmus``)
FMU_KINDS = ("pythonfmu", "native")
_COMP = {"model", "params", "param_set"}
_METRICS = {"error", "control", "saturation"}


class ScenarioError(ValueError):
    """A scenario file that cannot run: names file, key and value.

    The message reads ``"{file}: {key} = {value!r}: {msg}"``; ``file``, ``key`` and
    ``value`` are kept as attributes.
    """

    def __init__(self, file, key, value, msg):
        self.file, self.key, self.value = str(file), key, value
        super().__init__(f"{file}: {key} = {value!r}: {msg}")


@dataclass
class Case:
    """One run of a scenario.

    ``id`` names the case, ``group`` its sweep; ``vars`` maps the dotted sweep keys
    to the values that distinguish it; ``components`` maps each component to
    ``(model, params)``; the run lasts ``t_stop`` [s] and is measured from
    ``t_measure`` [s]; ``period`` [s] is the reference's period when the run is
    periodic (else None); ``record`` lists the dotted signals recorded; for a
    Monte-Carlo case ``sample`` is the draw's index and ``drawn`` maps the dotted
    keys to the drawn values (None and empty for a sweep case).
    """

    id: str
    group: str
    vars: dict  # dotted sweep key -> value (what distinguishes the case)
    components: dict  # name -> (model, params)
    t_stop: float
    t_measure: float  # start of the measured window [s]
    period: float | None = None
    record: list = field(default_factory=list)
    sample: int | None = None  # Monte-Carlo draw index (None: a plain sweep case)
    drawn: dict = field(default_factory=dict)  # Monte-Carlo: dotted key -> drawn value


@dataclass
class Scenario:
    """A validated, expanded scenario file (:func:`load_scenario`).

    ``path``, ``name`` and ``description`` of the file; the ``[run]`` table's
    ``step`` [s], ``coupling`` and stepping ``order``; the ``connections`` as
    ``(source, destination)`` dotted pairs; ``record`` and ``record_optional``
    (recorded where the model has them) dotted signals; the ``metrics`` table
    (``error``: [measured, reference], ``control``, ``saturation``); the expanded
    ``cases`` (:class:`Case`); the parsed TOML as ``raw``; the ``check`` spec
    (:class:`CheckSpec`), the ``montecarlo`` table (None without one), the
    ``total_steps`` of all cases and the kind of FMU they run on, ``fmus``
    (:data:`FMU_KINDS`); the user's own FMUs of the ``[models]`` tables, ``models``
    (name -> :class:`.own_fmu.UserModel`, docs/own-fmu.md).
    """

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
    check: "CheckSpec | None" = None  # the [check] table (defaults when absent)
    montecarlo: dict | None = None  # the validated [montecarlo] table (samples, seed, draw, ...)
    total_steps: int = 0
    fmus: str = "pythonfmu"  # which kind of FMU the cases run on (FMU_KINDS)
    models: dict = field(default_factory=dict)  # own-FMU hook: [models] name -> own_fmu.UserModel


def _is_num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _split(file, key, value):
    if not isinstance(value, str) or value.count(".") < 1 or value.startswith(".") \
            or value.endswith("."):
        raise ScenarioError(file, key, value, "must be a dotted name 'component.variable'")
    return value.split(".", 1)


def load_scenario(path, samples: int | None = None, force: bool = False) -> Scenario:
    """Read, validate and expand the scenario file ``path`` (no FMU is touched).

    Checks the schema, types, ranges, model names and component names, and
    every case's parameters through the core class's ``from_params`` (the same
    checks the FMU makes), one table at a time.  Port names are checked against
    the FMUs by :func:`check_against_fmus`.

    ``samples`` overrides ``montecarlo.samples``.  A scenario beyond :data:`LIMITS`
    (cases, steps per case, steps in all) is refused, naming the key, unless
    ``force``; the number of cases is checked before the sweeps are expanded.
    """
    path = Path(path)
    f = str(path)
    raw = _read_toml(f, path)
    from . import own_fmu  # own-FMU hook (issue 26): [models.X] names usable as models

    models = own_fmu.parse_models(f, raw, path)
    with own_fmu.declaring(models):
        sc = _expand(path, f, raw, samples, force)
    sc.models = models
    own_fmu.check_models(sc)
    return sc


def _expand(path, f, raw, samples, force) -> Scenario:
    """:func:`load_scenario` after the file is read (and its ``[models]`` declared)."""
    name, desc = _header(f, raw, path)
    base = _components(f, raw)
    conns = _connections(f, raw, base)
    record = _names_list(f, raw, "record", list(base), required=True)
    record_opt = _names_list(f, raw, "record_optional", list(base), required=False)
    run = _run(f, raw, base)
    metrics = _metrics(f, raw, base, record)
    mc = _montecarlo(f, raw, base, samples)
    _check_size(f, raw, run, mc, force)
    cases = _cases(f, raw, base, run, record, _tuned(f, raw, base, path))
    if mc is not None:
        cases = _mc_cases(f, mc, base, cases, run)
    total = _check_steps(f, run, cases, force)
    check = _check(f, raw, record, record_opt)
    return Scenario(path, name, desc, run.step, run.coupling, list(run.order), conns, record, record_opt,
                    metrics, cases, raw, check=check, montecarlo=mc, total_steps=total, fmus=run.fmus)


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
    """``param_set = "<name>"``: a named parameter set of the model (physics.bench.PRESETS),
    under the component's explicit ``params``.  (Not ``preset``: GfntsmcController has a
    parameter of that name.)"""
    if "param_set" not in spec:
        return {}
    from ..physics.bench import PRESETS

    name, model = spec["param_set"], spec["model"]
    known = PRESETS.get(model, {})
    if not isinstance(name, str) or name not in known:
        raise ScenarioError(f, f"{key}.param_set", name,
                            f"unknown parameter set of {model}; known: {sorted(known) or 'none'}")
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
    fmus: str = "pythonfmu"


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
    fmus = run.get("fmus", "pythonfmu")
    if fmus not in FMU_KINDS:
        raise ScenarioError(f, "run.fmus", fmus, f"must be one of {list(FMU_KINDS)}")
    spec = RunSpec(step, coupling, list(order), raw=run, fmus=fmus)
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
    cases, ids, seen = [], set(), set()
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
                elif what == "param_set":
                    presets[comp] = (k, v)
                else:
                    p[what] = v
            for comp, (k, v) in presets.items():  # a swept preset lies under the explicit params
                m, p = cc[comp]
                cc[comp] = (m, {**_preset(f, f"{skey}.{k!r}", {"model": m, "param_set": v}), **p})
            tcomp, tparams = tuned
            if tcomp is not None and cc[tcomp][0] in tparams:
                m, p = cc[tcomp]
                cc[tcomp] = (m, {**tparams[m], **p})
            _normalise(cc)
            cid = _case_id(group if len(sweeps) > 1 else "", vars_)
            if cid in ids:
                raise ScenarioError(f, skey, vars_, f"case {cid!r} appears twice")
            ids.add(cid)
            # every case's parameters through the core (same checks as the FMU), once
            # per distinct (component, model, parameters)
            for comp, (m, p) in cc.items():
                _check_params_once(f, comp, m, p, vars_, seen)
            t_stop, t_meas, period = _case_times(f, run, cc)
            cases.append(Case(cid, group, vars_, cc, t_stop, t_meas, period, list(record)))
    return cases


def check_against_fmus(sc: Scenario, fmu_paths: dict) -> None:
    """Check the models, parameter names/types and port names of the scenario ``sc``
    against the FMUs' model descriptions; fills each case's record (record +
    available record_optional).  ``fmu_paths``: model name -> FMU file.  A problem
    raises :class:`ScenarioError`."""
    from ..cosim.fmi_host import extracted

    f = str(sc.path)
    mds = {}

    from . import own_fmu  # own-FMU hook (issue 26): user models, under the scenario's port names

    fmu_paths = own_fmu.add_user_fmus(sc, fmu_paths)
    for n, m in sc.models.items():
        mds[n] = own_fmu.variables_view(m)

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
                if var.type == "Integer" and isinstance(v, int) and not isinstance(v, bool) \
                        and not INT32[0] <= v <= INT32[1]:
                    raise ScenarioError(f, key, v, f"{model}.{p} is an FMI Integer (int32): "
                                        f"must be in [{INT32[0]}, {INT32[1]}]")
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


# ---- [check]: tolerances of ``nanopos check`` (docs/check.md) -----------------------
@dataclass(frozen=True)
class SignalTolerance:
    """A sample x_i of the run holds when ``|x_i - r_j| <= abs + rel * |r_j|`` for some
    reference sample r_j with ``|i - j| <= shift_steps``."""

    abs: float
    rel: float
    shift_steps: int


# The defaults ask for the reference's result again, up to the last bits: the runs are
# deterministic double-precision arithmetic; another numpy/BLAS/libm may change the last
# bits (1e-16 relative of signals of order 10), which the closed loop carries over
# thousands of steps to well under 1e-12, while any change of behaviour (a parameter in
# its 6th digit, one sample of delay, a changed law) moves the signals by more than 1e-6.
# A metric (MAX / RMS error, ...) may not grow: run <= factor * reference + metric_abs.
CHECK_DEFAULTS = {"abs": 1e-9, "rel": 1e-9, "shift_steps": 0, "metric_abs": 1e-9,
                  "metrics": {"max_error_um": 1.0, "rms_error_um": 1.0}}
CHECK_METRICS = ("max_error_um", "rms_error_um", "u_rms_V", "u_peak_V", "saturation_count")
_CHECK = {"signals", "abs", "rel", "shift_steps", "metric_abs", "signal", "metrics", "store"}
CHECK_STORES = ("csv", "csv.gz")
_CHECK_SIG = {"abs", "rel", "shift_steps"}
MAX_SHIFT_STEPS = 1000


@dataclass
class CheckSpec:
    """The validated ``[check]`` table: which signals are compared (None: every signal
    of the reference), the default and per-signal tolerances, the metric factors.

    ``signals`` lists the compared dotted signals (None: all); ``default`` is the
    :class:`SignalTolerance` of a signal without its own entry in ``per_signal``
    (dotted signal -> tolerance); ``metrics`` maps a metric name to its factor: the
    metric holds when ``|run| <= factor * |reference| + metric_abs``; ``store`` the
    format of the reference's CSV files
    (``"csv"`` or gzip-compressed ``"csv.gz"``).
    """

    signals: list | None
    default: SignalTolerance
    per_signal: dict  # dotted signal -> SignalTolerance
    metrics: dict  # metric name -> factor
    metric_abs: float
    store: str = "csv"  # the reference's CSV files: "csv" or gzip-compressed "csv.gz"

    def tolerance(self, signal: str) -> SignalTolerance:
        """The tolerance of the dotted ``signal``: its own, else the default."""
        return self.per_signal.get(signal, self.default)


def _check(f, raw, record, record_opt) -> CheckSpec:
    """``[check]``: ``signals``, ``abs``, ``rel``, ``shift_steps``, ``metric_abs``,
    ``[check.signal."<comp.var>"]`` (abs / rel / shift_steps of one signal) and
    ``[check.metrics]`` (metric = factor); ``store`` = "csv" / "csv.gz" (the
    reference's files)."""
    chk = raw.get("check", {})
    if not isinstance(chk, dict):
        raise ScenarioError(f, "check", chk, "must be a table")
    for k in chk:
        if k not in _CHECK:
            raise ScenarioError(f, f"check.{k}", chk[k], f"unknown key; allowed: {sorted(_CHECK)}")
    known = list(record) + [r for r in record_opt if r not in record]
    signals = None
    if "signals" in chk:
        signals = _names_list(f, {"check.signals": chk["signals"]}, "check.signals",
                              [s.split(".", 1)[0] for s in known], required=True)
        for i, s in enumerate(signals):
            if s not in known:
                raise ScenarioError(f, f"check.signals[{i}]", s,
                                    f"not a recorded signal; record / record_optional: {known}")

    def tol(key, tab, base):
        a = _nonneg(f, f"{key}.abs", tab.get("abs", base.abs), "absolute tolerance")
        r = _nonneg(f, f"{key}.rel", tab.get("rel", base.rel), "relative tolerance")
        k = tab.get("shift_steps", base.shift_steps)
        k = _count(f, f"{key}.shift_steps", k, 0)
        if k > MAX_SHIFT_STEPS:
            raise ScenarioError(f, f"{key}.shift_steps", k, f"must be <= {MAX_SHIFT_STEPS}")
        return SignalTolerance(a, r, k)

    dflt = SignalTolerance(CHECK_DEFAULTS["abs"], CHECK_DEFAULTS["rel"], CHECK_DEFAULTS["shift_steps"])
    default = tol("check", chk, dflt)
    per = {}
    sig = chk.get("signal", {})
    if not isinstance(sig, dict):
        raise ScenarioError(f, "check.signal", sig, 'must be tables [check.signal."comp.var"]')
    for s, tab in sig.items():
        key = f'check.signal."{s}"'
        if s not in (signals if signals is not None else known):
            raise ScenarioError(f, key, s, f"not a checked signal; checked: {signals or known}")
        if not isinstance(tab, dict):
            raise ScenarioError(f, key, tab, "must be a table with abs, rel, shift_steps")
        for k in tab:
            if k not in _CHECK_SIG:
                raise ScenarioError(f, f"{key}.{k}", tab[k], f"unknown key; allowed: {sorted(_CHECK_SIG)}")
        per[s] = tol(key, tab, default)
    met = chk.get("metrics", CHECK_DEFAULTS["metrics"])
    if not isinstance(met, dict):
        raise ScenarioError(f, "check.metrics", met, "must be a table of metric = factor")
    factors = {}
    for m, v in met.items():
        if m not in CHECK_METRICS:
            raise ScenarioError(f, f"check.metrics.{m}", v, f"unknown metric; one of {list(CHECK_METRICS)}")
        factors[m] = _positive(f, f"check.metrics.{m}", v, "factor: run <= factor x reference")
    mabs = _nonneg(f, "check.metric_abs", chk.get("metric_abs", CHECK_DEFAULTS["metric_abs"]),
                   "absolute slack of the metric factors")
    store = chk.get("store", "csv")
    if store not in CHECK_STORES:
        raise ScenarioError(f, "check.store", store, f"must be one of {list(CHECK_STORES)}")
    return CheckSpec(signals, default, per, factors, mabs, store)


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
    from . import own_fmu  # own-FMU hook (issue 26): a [models.X] name is a model too

    if own_fmu.is_user(model):
        return
    if not isinstance(model, str) or model not in COMPONENTS:
        raise ScenarioError(f, key, model, f"unknown model; one of {sorted(COMPONENTS)}"
                            + (f" or the scenario's [models] {sorted(own_fmu.declared())}"
                               if own_fmu.declared() else ""))


def _default(model, param):
    from . import own_fmu  # own-FMU hook (issue 26)

    if own_fmu.is_user(model):
        return own_fmu.default_of(model, param)
    cls = core_class(model)
    return getattr(cls, "PARAM_DEFAULTS", {}).get(param)


def _check_params(f, comp, model, params, vars_):
    where = f" (case {vars_})" if vars_ else ""
    from . import own_fmu  # own-FMU hook (issue 26): checked against its model description

    if own_fmu.is_user(model):
        return own_fmu.check_params(f, comp, model, params, vars_)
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
        # "1.7e+308" -> "1.7e308": the id keeps no "+", which would become "-" (1.7e-308)
        return f"{v:g}".replace("e+", "e")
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


# ---- bounds (documented in docs/master.md) ---------------------------------------
#: A scenario beyond these is refused (exit 2, naming the key) unless ``--force``:
#: cases in all (after the Monte-Carlo draws: 10,000 plants x 16 configurations fit;
#: the expanded cases take about 4 kB each in the submitting process, 0.8 GB at the
#: limit, and validate in ~35 s), steps of one case, steps of all cases.  At about
#: 50 us per step per worker, 1e7 steps is ~8 min for one case and 1e9 steps ~7 h on
#: two workers: past that a file is more likely a typo than a plan.
LIMITS = {"cases": 200_000, "steps_per_case": 10_000_000, "total_steps": 1_000_000_000}
#: FMI 2.0 Integer is a 32-bit signed int (fmi2Integer).
INT32 = (-(2 ** 31), 2 ** 31 - 1)


def _check_size(f, raw, run: RunSpec, mc, force):
    """Number of cases from the sweep list lengths (before expanding) and, for a
    duration run, steps per case: refused beyond LIMITS unless ``force``."""
    if force:
        return
    sweeps = raw.get("sweep", [{}])
    if not isinstance(sweeps, list):
        return  # _cases names the error
    n = 0
    for sw in sweeps:
        if isinstance(sw, dict):
            n += math.prod(len(v) if isinstance(v, list) else 1 for k, v in sw.items() if k != "group")
    if mc is not None:
        n *= mc["samples"]
        if n > LIMITS["cases"]:
            raise ScenarioError(f, "montecarlo.samples", mc["samples"],
                                f"gives {n} cases (samples x sweep cases), more than the limit "
                                f"{LIMITS['cases']}; pass --force to run it anyway")
    if n > LIMITS["cases"]:
        raise ScenarioError(f, "sweep", n, f"the sweeps give {n} cases, more than the limit "
                            f"{LIMITS['cases']}; pass --force to run it anyway")
    if run.duration is not None:
        steps = run.duration / run.step
        if steps > LIMITS["steps_per_case"]:
            raise ScenarioError(f, "run.duration", run.duration,
                                f"{steps:.3g} steps per case, more than the limit "
                                f"{LIMITS['steps_per_case']}; pass --force to run it anyway")
    elif run.periods_of is not None \
            and run.measure_periods + run.transient_periods > LIMITS["steps_per_case"]:
        key = "run.measure_periods" if run.measure_periods >= run.transient_periods \
            else "run.transient_periods"
        raise ScenarioError(f, key, run.raw.get(key.split(".")[1]),
                            f"more periods than the limit of {LIMITS['steps_per_case']} steps per case "
                            "allows; pass --force to run it anyway")


def _check_steps(f, run: RunSpec, cases, force) -> int:
    total = 0
    for c in cases:
        n = int(round(c.t_stop / run.step))
        if n > LIMITS["steps_per_case"] and not force:
            key = "run.duration"
            if run.periods_of:  # the largest of the three contributions names the key
                per = c.period or 1.0
                parts = {"run.measure_periods": run.measure_periods, "run.transient_periods":
                         run.transient_periods, "run.min_transient": run.min_transient / per}
                key = max(parts, key=parts.get)
            raise ScenarioError(f, key, run.raw.get(key.split(".")[1]),
                                f"case {c.id} has {n} steps, more than the limit "
                                f"{LIMITS['steps_per_case']}; pass --force to run it anyway")
        total += n
    if total > LIMITS["total_steps"] and not force:
        raise ScenarioError(f, "run", f"{total} steps", f"{len(cases)} cases of {total} steps in all, more "
                            f"than the limit {LIMITS['total_steps']}; pass --force to run it anyway")
    return total


def _check_params_once(f, comp, model, params, vars_, seen):
    key = (comp, model, tuple(sorted((k, type(v).__name__, v) for k, v in params.items())))
    if key not in seen:
        _check_params(f, comp, model, params, vars_)
        seen.add(key)


# ---- [montecarlo]: cases drawn from distributions of component parameters ---------
#: distribution -> (required keys, optional keys); every location key defaults to the
#: parameter's base value (the component's params, else the model's default).
DISTRIBUTIONS = {
    "normal": ({"mean", "std", "rel_std"}, "mean + std * z"),
    "truncnormal": ({"mean", "std", "rel_std", "low", "high", "clip"}, "normal cut to [low, high]"),
    "lognormal": ({"median", "sigma"}, "median * exp(sigma * z)"),
    "uniform": ({"low", "high", "rel_width"}, "low + (high - low) * Phi(z)"),
    "seed": (set(), "an integer in [0, 2**31 - 1] (for noise_seed)"),
}
_MC = {"samples", "seed", "draw", "correlate"}


def _montecarlo(f, raw, base, samples_override):
    """``[montecarlo]``: ``samples``, ``seed``, ``[montecarlo.draw]`` (dotted parameter ->
    distribution table) and ``[[montecarlo.correlate]]`` (params + rho: the latent
    standard normals of those parameters correlated; rho = 1 draws them as one)."""
    mc = raw.get("montecarlo")
    if mc is None:
        if samples_override is not None:
            raise ScenarioError(f, "montecarlo", None, "--samples needs a [montecarlo] table")
        return None
    if not isinstance(mc, dict):
        raise ScenarioError(f, "montecarlo", mc, "must be a table")
    for k in mc:
        if k not in _MC:
            raise ScenarioError(f, f"montecarlo.{k}", mc[k], f"unknown key; allowed: {sorted(_MC)}")
    if samples_override is not None:
        samples = samples_override
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
            raise ScenarioError(f, "--samples", samples, "must be an integer >= 1")
    else:
        samples = _count(f, "montecarlo.samples", mc.get("samples"), 1)
    seed = mc.get("seed")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2 ** 63:
        raise ScenarioError(f, "montecarlo.seed", seed, "must be an integer in [0, 2**63)")
    draw = mc.get("draw")
    if not isinstance(draw, dict) or not draw:
        raise ScenarioError(f, "montecarlo.draw", draw,
                            "missing or empty: a table of \"component.parameter\" = { dist = ... }")
    dists = {}
    for k, spec in draw.items():
        key = f"montecarlo.draw.{k!r}"
        comp, par = _split(f, key, k)
        if comp not in base:
            raise ScenarioError(f, key, k, f"unknown component {comp!r}; components: {list(base)}")
        if par == "model":
            raise ScenarioError(f, key, k, "a model is not drawn: sweep it in [[sweep]]")
        from . import own_fmu  # own-FMU hook (issue 26): a user model's parameters from its FMU

        known = own_fmu.parameter_names(base[comp][0]) if own_fmu.is_user(base[comp][0]) else \
            getattr(core_class(base[comp][0]), "PARAM_DEFAULTS", None)
        if known is not None and par not in known:
            raise ScenarioError(f, key, k, f"{base[comp][0]} has no parameter {par!r}; "
                                f"parameters: {sorted(known)}")
        dists[k] = _dist(f, key, spec, _base_value(base, comp, par))
    names = list(dists)
    corr = [[float(i == j) for j in range(len(names))] for i in range(len(names))]
    groups = mc.get("correlate", [])
    if not isinstance(groups, list):
        raise ScenarioError(f, "montecarlo.correlate", groups,
                            "must be an array of tables [[montecarlo.correlate]]")
    for gi, g in enumerate(groups):
        gkey = f"montecarlo.correlate[{gi}]"
        if not isinstance(g, dict) or set(g) - {"params", "rho"} or "params" not in g or "rho" not in g:
            raise ScenarioError(f, gkey, g, "must be a table with params = [...] and rho = number")
        ps, rho = g["params"], g["rho"]
        if not isinstance(ps, list) or len(ps) < 2 or len(set(ps)) != len(ps):
            raise ScenarioError(f, f"{gkey}.params", ps, "must list two or more distinct drawn parameters")
        for q in ps:
            if q not in dists:
                raise ScenarioError(f, f"{gkey}.params", q, f"not in montecarlo.draw: {names}")
            if dists[q]["dist"] == "seed":
                raise ScenarioError(f, f"{gkey}.params", q, "a seed is not correlated")
        if not _is_num(rho) or not -1.0 <= rho <= 1.0:
            raise ScenarioError(f, f"{gkey}.rho", rho, "must be a number in [-1, 1]")
        for a in ps:
            for b in ps:
                if a != b:
                    ia, ib = names.index(a), names.index(b)
                    if corr[ia][ib] != 0.0 and corr[ia][ib] != rho:
                        raise ScenarioError(f, f"{gkey}.params", ps, f"{a} and {b} already correlated")
                    corr[ia][ib] = float(rho)
    root = _corr_root(f, corr)
    return {"samples": samples, "seed": seed, "draw": dists, "names": names,
            "correlation": corr, "root": root,
            "groups": [{"params": list(g["params"]), "rho": float(g["rho"])} for g in groups]}


def _base_value(base, comp, par):
    m, p = base[comp]
    return p[par] if par in p else _default(m, par)


def _dist(f, key, spec, centre):
    if not isinstance(spec, dict) or "dist" not in spec:
        raise ScenarioError(f, key, spec,
                            f"must be a table {{ dist = ... }}; dist one of {sorted(DISTRIBUTIONS)}")
    d = spec["dist"]
    if d not in DISTRIBUTIONS:
        raise ScenarioError(f, f"{key}.dist", d, f"unknown distribution; one of {sorted(DISTRIBUTIONS)}")
    allowed = DISTRIBUTIONS[d][0] | {"dist"}
    for k, v in spec.items():
        if k not in allowed:
            raise ScenarioError(f, f"{key}.{k}", v, f"not a key of {d}; allowed: {sorted(allowed)}")
        if k != "dist" and not (_is_num(v) and math.isfinite(v)):
            raise ScenarioError(f, f"{key}.{k}", v, "must be a finite number")
    out = {"dist": d}
    if d == "seed":
        return out
    if d == "lognormal":
        med = spec.get("median", centre)
        if not _is_num(med) or med <= 0:
            raise ScenarioError(f, f"{key}.median", med, "must be > 0 (give it, or a positive base value)")
        sig = spec.get("sigma")
        if sig is None or sig <= 0:
            raise ScenarioError(f, f"{key}.sigma", sig, "must be > 0 (standard deviation of ln x)")
        out.update(median=float(med), sigma=float(sig))
        return out
    if d == "uniform":
        if "rel_width" in spec:
            if "low" in spec or "high" in spec:
                raise ScenarioError(f, f"{key}.rel_width", spec["rel_width"], "give low/high or rel_width")
            if not _is_num(centre):
                raise ScenarioError(f, key, centre, "rel_width needs a numeric base value")
            w = spec["rel_width"]
            lo, hi = centre - abs(centre) * w, centre + abs(centre) * w
        else:
            lo, hi = spec.get("low"), spec.get("high")
        if lo is None or hi is None or not lo < hi:
            raise ScenarioError(f, f"{key}.low", lo, f"needs low < high (high = {hi!r})")
        out.update(low=float(lo), high=float(hi))
        return out
    mean = spec.get("mean", centre)
    if not _is_num(mean):
        raise ScenarioError(f, f"{key}.mean", mean, "must be a number (give it, or a numeric base value)")
    if ("std" in spec) == ("rel_std" in spec):
        raise ScenarioError(f, f"{key}.std", spec.get("std"), "give exactly one of std, rel_std")
    std = spec["std"] if "std" in spec else spec["rel_std"] * abs(mean)
    if not std > 0:
        raise ScenarioError(f, f"{key}.std", std, "must be > 0")
    out.update(mean=float(mean), std=float(std))
    if d == "truncnormal":
        clip = spec.get("clip")
        if clip is not None and clip <= 0:
            raise ScenarioError(f, f"{key}.clip", clip, "must be > 0 (standard deviations)")
        lo = spec.get("low", mean - clip * std if clip else -math.inf)
        hi = spec.get("high", mean + clip * std if clip else math.inf)
        if not lo < hi or (math.isinf(lo) and math.isinf(hi)):
            raise ScenarioError(f, f"{key}.low", lo, f"needs low < high (high = {hi!r}) or clip")
        out.update(low=float(lo), high=float(hi))
    return out


def _corr_root(f, corr):
    """R with R @ R.T = corr (symmetric square root, so rho = 1 works)."""
    import numpy as np

    c = np.array(corr, dtype=float)
    if c.size == 0:
        return c
    w, v = np.linalg.eigh(c)
    if w.min() < -1e-9:
        raise ScenarioError(f, "montecarlo.correlate", [list(r) for r in corr],
                            "the correlations do not form a valid (positive semi-definite) matrix")
    return v * np.sqrt(np.clip(w, 0.0, None))


def draw_sample(mc: dict, i: int) -> dict:
    """The drawn parameters of sample ``i`` of the validated ``[montecarlo]`` table
    ``mc`` (:attr:`Scenario.montecarlo`): a function of (seed, i) alone, so the
    same seed gives the same cases whatever the number of samples, the executor,
    the workers or the order in which cases finish."""
    import numpy as np
    from scipy.special import ndtr, ndtri

    rng = np.random.default_rng(np.random.SeedSequence(mc["seed"], spawn_key=(i,)))
    names = mc["names"]
    z = mc["root"] @ rng.standard_normal(len(names)) if names else np.zeros(0)
    out = {}
    for k, zi in zip(names, z, strict=True):
        d = mc["draw"][k]
        kind = d["dist"]
        if kind == "normal":
            x = d["mean"] + d["std"] * zi
        elif kind == "lognormal":
            x = d["median"] * math.exp(d["sigma"] * zi)
        elif kind == "uniform":
            x = d["low"] + (d["high"] - d["low"]) * float(ndtr(zi))
        elif kind == "truncnormal":
            a, b = ndtr((d["low"] - d["mean"]) / d["std"]), ndtr((d["high"] - d["mean"]) / d["std"])
            q = float(a + (b - a) * ndtr(zi))
            x = d["mean"] + d["std"] * float(ndtri(min(max(q, 1e-300), 1 - 1e-16)))
            x = min(max(x, d["low"]), d["high"])
        else:  # seed: its own stream after the latent normals
            x = None
        out[k] = float(x) if x is not None else None
    for k in names:
        if out[k] is None:
            out[k] = int(rng.integers(0, 2 ** 31 - 1))
    return out


def _mc_cases(f, mc, base, sweep_cases, run) -> list:
    """Every sweep case for each of ``samples`` draws: case = (sample, sweep case);
    the drawn parameters override the component parameters."""
    swept = {k for c in sweep_cases for k in c.vars}
    for k in mc["draw"]:
        if k in swept:
            raise ScenarioError(f, f"montecarlo.draw.{k!r}", k,
                                "also swept in [[sweep]]: draw it or sweep it")
    seen, cases = set(), []
    for i in range(mc["samples"]):
        drawn = draw_sample(mc, i)
        for sc in sweep_cases:
            cc = {n: (m, dict(p)) for n, (m, p) in sc.components.items()}
            for k, v in drawn.items():
                comp, par = k.split(".", 1)
                cc[comp][1][par] = v
            for comp, (m, p) in cc.items():
                if any(k.startswith(comp + ".") for k in drawn):
                    try:
                        _check_params_once(f, comp, m, p, {}, seen)
                    except ScenarioError as exc:
                        mine = {k: v for k, v in drawn.items() if k.startswith(comp + ".")}
                        raise ScenarioError(f, f"montecarlo.draw (sample {i})", mine,
                                            f"drawn parameters rejected: {exc}; narrow or truncate the "
                                            "distribution") from None
            t_stop, t_meas, period = _case_times(f, run, cc)
            cid = f"s{i:05d}_{sc.id}"
            cases.append(Case(cid, sc.group, dict(sc.vars), cc, t_stop, t_meas, period, list(sc.record),
                              sample=i, drawn=dict(drawn)))
    return cases
