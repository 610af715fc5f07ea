"""Scenario files, part 2: the cases -- the cartesian products of the ``[[sweep]]``
tables, each case's times and parameters (checked through the core classes, the same
checks the FMUs make), and the checks of a scenario against the FMUs' model
descriptions (:func:`check_against_fmus`: what ``nanopos run`` would refuse for every
case is refused by ``nanopos validate``)."""

from __future__ import annotations

import itertools
import math
import re
from dataclasses import dataclass, field
from pathlib import Path

from ..cosim.registry import core_class
from .scenario_schema import (
    INT32,
    LIMITS,
    MAX_CASE_ID,
    RunSpec,
    ScenarioError,
    _check_model,
    _is_num,
    _preset,
    _split,
)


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
        raise ScenarioError(
            f,
            "run.periods_of",
            run.raw["periods_of"],
            f"parameter value {freq!r} is not a positive frequency",
        )
    period = 1.0 / freq
    spp = period / step
    if abs(spp - round(spp)) > 1e-6 * spp:
        raise ScenarioError(
            f,
            f"components.{pcomp}.params.{ppar}",
            freq,
            f"its period {period!r} s is not a whole number of steps run.step = {step!r} s ({spp:.6g} steps)",
        )
    spp = round(spp)
    n_t = max(run.transient_periods, math.ceil(run.min_transient / period - 1e-9))
    return (n_t + run.measure_periods) * spp * step, n_t * spp * step, period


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
            if len(cid.encode()) > MAX_CASE_ID:
                raise ScenarioError(
                    f,
                    skey,
                    vars_,
                    f"case id {cid[:40]!r}... is {len(cid.encode())} bytes "
                    f"long: at most {MAX_CASE_ID} (it names the case's CSV file); "
                    "shorten the swept values or the group",
                )
            ids.add(cid)
            # every case's parameters through the core (same checks as the FMU), once
            # per distinct (component, model, parameters)
            for comp, (m, p) in cc.items():
                _check_params_once(f, comp, m, p, vars_, seen)
            t_stop, t_meas, period = _case_times(f, run, cc)
            cases.append(Case(cid, group, vars_, cc, t_stop, t_meas, period, list(record)))
    return cases


def check_against_fmus(sc, fmu_paths: dict) -> None:
    """Check the models, parameter names/types and port names of the scenario ``sc``
    against the FMUs' model descriptions, and the checks the co-simulation master
    makes before it instantiates an FMU; fills each case's record (record +
    available record_optional).  ``fmu_paths``: model name -> FMU file.  A problem
    raises :class:`ScenarioError`."""
    from ..cosim.fmi_host import extracted

    f = str(sc.path)
    mds = {}

    from . import own_fmu  # own-FMU hook: user models, under the scenario's port names

    fmu_paths = own_fmu.add_user_fmus(sc, fmu_paths)
    for n, m in sc.models.items():
        mds[n] = own_fmu.variables_view(m)

    def md_of(model, key):
        if model not in mds:
            p = fmu_paths.get(model)
            if p is None or not Path(p).is_file():
                raise ScenarioError(
                    f,
                    key,
                    model,
                    f"no FMU built for this model (built: "
                    f"{sorted(m for m, q in fmu_paths.items() if Path(q).is_file())})",
                )
            mds[model] = {v.name: v for v in extracted(p)[0].modelVariables}
        return mds[model]

    planned = set()
    lazy = hasattr(sc.cases, "representatives")  # a Monte-Carlo study: one case per sweep case
    checked = sc.cases.representatives() if lazy else sc.cases
    for case in checked:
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
                vtype = _fmi2_type(var.type)  # an FMI 3.0 Float64 is a Real, Int32 an Integer
                if (
                    vtype == "Integer"
                    and isinstance(v, int)
                    and not isinstance(v, bool)
                    and not INT32[0] <= v <= INT32[1]
                ):
                    raise ScenarioError(
                        f,
                        key,
                        v,
                        f"{model}.{p} is an FMI Integer (int32): must be in [{INT32[0]}, {INT32[1]}]",
                    )
                ok = {
                    "Real": _is_num(v),
                    "Integer": isinstance(v, int) and not isinstance(v, bool),
                    "Boolean": isinstance(v, bool),
                    "String": isinstance(v, str),
                }.get(vtype, False)
                if not ok:
                    raise ScenarioError(f, key, v, f"{model}.{p} is of type {vtype}")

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
        _as_the_master_would(f, sc, case, vs, where, planned)
    if lazy:
        sc.cases.adopt_records(checked)


def _fmi2_type(t: str) -> str:
    """A variable's type as the master's data-flow plan names it (FMI 2.0 names: an FMI
    3.0 Float64 is a Real, an Int32 an Integer)."""
    if t.startswith("Float"):
        return "Real"
    if t.startswith(("Int", "UInt")) and t != "Integer":
        return "Integer"
    return t


def _as_the_master_would(f, sc, case, vs, where, planned):
    """The checks ``cosimulate`` makes before it instantiates an FMU (its data flow plan,
    the recorded types, the number of steps), made here so that ``nanopos validate``
    refuses what every case of ``nanopos run`` would fail on; once per distinct set of
    models and times."""
    from ..cosim.master import plan_connections, steps_of

    key = (tuple((c, m) for c, (m, _) in case.components.items()), tuple(case.record), case.t_stop)
    if key in planned:
        return
    variables = {c: {n: (v.causality, _fmi2_type(v.type)) for n, v in vs[c].items()} for c in case.components}
    try:
        plan_connections(variables, sc.connections, case.record, sc.coupling, sc.order)
        for r in case.record:
            comp, var = r.split(".", 1)
            if variables[comp][var][1] not in ("Real", "Integer", "Boolean"):
                raise ValueError(f"record {r}: type {variables[comp][var][1]} cannot be recorded")
        steps_of(0.0, case.t_stop, sc.step)
    except ValueError as exc:
        msg = str(exc)
        i = next(
            (
                i
                for i, (s, d) in enumerate(sc.connections)
                if f"{s!r}" in msg or f"{d!r}" in msg or f"{s} -> {d}" in msg
            ),
            None,
        )
        k = f"connections[{i}]" if i is not None else ("record" if msg.startswith("record") else "run")
        raise ScenarioError(
            f,
            k + where,
            sc.raw.get("connections", [None] * (i + 1))[i] if i is not None else None,
            f"the co-simulation master refuses it: {msg}",
        ) from None
    planned.add(key)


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


def _default(model, param):
    from . import own_fmu  # own-FMU hook

    if own_fmu.is_user(model):
        return own_fmu.default_of(model, param)
    cls = core_class(model)
    return getattr(cls, "PARAM_DEFAULTS", {}).get(param)


def _check_params(f, comp, model, params, vars_):
    where = f" (case {vars_})" if vars_ else ""
    from . import own_fmu  # own-FMU hook: checked against its model description

    if own_fmu.is_user(model):
        return own_fmu.check_params(f, comp, model, params, vars_)
    try:
        cls = core_class(model)
    except ImportError as exc:
        raise ScenarioError(
            f, f"components.{comp}.model", model, f"its core is not available in this installation ({exc})"
        ) from None
    allowed = getattr(cls, "PARAM_DEFAULTS", None)
    for p, v in params.items():
        if allowed is not None and p not in allowed:
            raise ScenarioError(
                f,
                f"components.{comp}.params.{p}{where}",
                v,
                f"{model} has no parameter {p!r}; parameters: {sorted(allowed)}",
            )
    try:
        cls.from_params(**params)
    except (ValueError, TypeError) as exc:
        bad = [p for p in params if re.search(rf"(^|[^\w.]){re.escape(p)}\s*=", str(exc))]
        key = f"components.{comp}.params" + (f".{bad[0]}" if bad else "")
        val = params[bad[0]] if bad else params
        raise ScenarioError(f, key + where, val, f"rejected by {model}: {exc}") from None


def _fmt(v):
    if isinstance(v, bool):
        return "1" if v else "0"
    if isinstance(v, float):
        # "1.7e+308" -> "1.7e308": the id keeps no "+", which would become "-" (1.7e-308)
        return f"{v:g}".replace("e+", "e")
    return str(v)


_SHORT = {
    "GfntsmcController": "gfntsmc",
    "LhosmcController": "lhosmc",
    "PpfiController": "ppfi",
    "PidController": "pid",
    "PiezoAxis": "plant",
    "ScanReference": "ref",
}


def _case_id(group, vars_):
    """The id of the case of sweep ``group`` ("" for a single sweep) with the sweep
    values ``vars_``: the short model names and ``<parameter><value>`` joined by _."""
    parts = [group] if group else []
    for k, v in vars_.items():
        comp, what = k.split(".", 1)
        if what == "model":
            parts.append(_SHORT.get(v, v).lower())
        else:
            parts.append(f"{what}{_fmt(v)}")
    cid = "_".join(parts) or "case"
    return "".join(c if c.isalnum() or c in "-_." else "-" for c in cid)


def _check_steps(f, run: RunSpec, cases, force) -> int:
    """The steps of ``cases`` in all, each case and the total within :data:`LIMITS` unless
    ``force``; ``force = "per-case"``: the per-case limit only (a part of a Monte-Carlo
    study, whose total :func:`_check_total` checks)."""
    part = force == "per-case"
    forced = bool(force) and not part
    total = 0
    for c in cases:
        n = int(round(c.t_stop / run.step))
        if n > LIMITS["steps_per_case"] and not forced:
            key = "run.duration"
            if run.periods_of:  # the largest of the three contributions names the key
                per = c.period or 1.0
                parts = {
                    "run.measure_periods": run.measure_periods,
                    "run.transient_periods": run.transient_periods,
                    "run.min_transient": run.min_transient / per,
                }
                key = max(parts, key=parts.get)
            raise ScenarioError(
                f,
                key,
                run.raw.get(key.split(".")[1]),
                f"case {c.id} has {n} steps, more than the limit "
                f"{LIMITS['steps_per_case']}; pass --force to run it anyway",
            )
        total += n
    return total if part else _check_total(f, cases, total, force)


def _check_total(f, cases, total, force) -> int:
    if total > LIMITS["total_steps"] and not force:
        raise ScenarioError(
            f,
            "run",
            f"{total} steps",
            f"{len(cases)} cases of {total} steps in all, more "
            f"than the limit {LIMITS['total_steps']}; pass --force to run it anyway",
        )
    return total


def _check_params_once(f, comp, model, params, vars_, seen):
    key = (comp, model, tuple(sorted((k, type(v).__name__, v) for k, v in params.items())))
    if key not in seen:
        _check_params(f, comp, model, params, vars_)
        seen.add(key)
