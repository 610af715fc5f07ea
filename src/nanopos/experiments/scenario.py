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
range or choices; a file with several problems raises :class:`ScenarioErrors`
holding every one (``.problems``).

The parts: the schema of the tables (:mod:`.scenario_schema`), the cases and the
checks against the FMUs (:mod:`.scenario_cases`), the ``[check]`` table
(:mod:`.scenario_check`) and the ``[montecarlo]`` table (:mod:`.scenario_montecarlo`);
this module loads a file through them and re-exports their public names.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

from .scenario_cases import Case, _case_id, _cases, _check_steps, _check_total, check_against_fmus  # noqa: F401
from .scenario_check import (
    CHECK_DEFAULTS,
    CHECK_METRICS,
    CHECK_STORES,
    MAX_SHIFT_STEPS,
    CheckSpec,
    SignalTolerance,
    _check,
)
from .scenario_montecarlo import DISTRIBUTIONS, _mc_cases, _montecarlo, draw_sample
from .scenario_schema import (
    _TOP,
    FMU_KINDS,
    INT32,
    LIMITS,
    Problems,
    RunSpec,
    ScenarioError,
    ScenarioErrors,
    _check_size,
    _components,
    _connections,
    _header,
    _metrics,
    _names_list,
    _read_toml,
    _run,
    _tuned,
)

__all__ = [
    "ScenarioError",
    "ScenarioErrors",
    "Scenario",
    "Case",
    "load_scenario",
    "check_against_fmus",
    "CheckSpec",
    "SignalTolerance",
    "CHECK_DEFAULTS",
    "CHECK_METRICS",
    "CHECK_STORES",
    "MAX_SHIFT_STEPS",
    "LIMITS",
    "INT32",
    "DISTRIBUTIONS",
    "draw_sample",
    "FMU_KINDS",
    "RunSpec",
]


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


def load_scenario(path, samples: int | None = None, force: bool = False) -> Scenario:
    """Read, validate and expand the scenario file ``path`` (no FMU is touched).

    Checks the schema, types, ranges, model names and component names, and
    every case's parameters through the core class's ``from_params`` (the same
    checks the FMU makes).  Port names are checked against the FMUs by
    :func:`check_against_fmus`.

    Every problem of the tables is reported at once (:class:`ScenarioErrors`, one
    :class:`ScenarioError` per problem; a single problem raises it alone).  The cases
    need valid tables: they are expanded only then, and the first problem of each
    ``[[sweep]]`` table is reported.

    ``samples`` overrides ``montecarlo.samples``.  A scenario beyond :data:`LIMITS`
    (cases, steps per case, steps in all) is refused, naming the key, unless
    ``force``; the number of cases is checked before the sweeps are expanded.
    """
    path = Path(path)
    f = str(path)
    raw = _read_toml(f, path)  # unreadable: nothing else can be checked
    from . import own_fmu  # own-FMU hook: [models.X] names usable as models

    models = own_fmu.parse_models(f, raw, path)
    with own_fmu.declaring(models):
        sc = _expand(path, f, raw, samples, force)
    sc.models = models
    own_fmu.check_models(sc)
    return sc


def _expand(path, f, raw, samples, force) -> Scenario:
    """:func:`load_scenario` after the file is read (and its ``[models]`` declared)."""
    p = Problems()
    with p.collect():
        _top_keys(f, raw)
    name, desc = path.stem, ""
    with p.collect():
        name, desc = _header(f, raw, path)
    base = {}
    with p.collect():
        base = _components(f, raw)
    names = _component_names(raw, base)
    conns = record = record_opt = run = metrics = mc = check = None
    tuned = (None, {})
    with p.collect():
        conns = _connections(f, raw, names)
    with p.collect():
        record = _names_list(f, raw, "record", names, required=True)
    with p.collect():
        record_opt = _names_list(f, raw, "record_optional", names, required=False)
    with p.collect():
        run = _run(f, raw, names)
    if record is not None:
        with p.collect():
            metrics = _metrics(f, raw, names, record)
        with p.collect():
            check = _check(f, raw, record, record_opt or [])
    with p.collect():
        mc = _montecarlo(f, raw, base, samples)
    with p.collect():
        tuned = _tuned(f, raw, names, path)
    if run is not None and not p:
        with p.collect():
            _check_size(f, raw, run, mc, force)
    p.raise_all()
    cases = _cases(f, raw, base, run, record, tuned)
    if mc is not None:
        cases = _mc_cases(f, mc, base, cases, run, force)
        total = _check_total(f, cases, cases.total_steps, force)
    else:
        total = _check_steps(f, run, cases, force)
    return Scenario(
        path,
        name,
        desc,
        run.step,
        run.coupling,
        list(run.order),
        conns,
        record,
        record_opt,
        metrics,
        cases,
        raw,
        check=check,
        montecarlo=mc,
        total_steps=total,
        fmus=run.fmus,
    )


def _top_keys(f, raw):
    p = Problems()
    for k in raw:
        if k not in _TOP:
            with p.collect():
                raise ScenarioError(f, k, raw[k], f"unknown key; allowed: {sorted(_TOP)}")
    p.raise_all()


def _component_names(raw, base) -> list:
    """The components' names as the file gives them (a component whose table has a problem
    still exists for the names in connections, record, ...: no second error about it)."""
    comps = raw.get("components")
    return list(comps) if isinstance(comps, dict) else list(base)
