"""Scenario files, part 1: the schema of the tables and the problems it finds.

:class:`ScenarioError` names the file, the key (a dotted path into the file), the
offending value and the allowed range or choices.  :class:`Problems` collects them, so
that :func:`~nanopos.experiments.scenario.load_scenario` reports every problem of a file
at once (:class:`ScenarioErrors`); one function per table of the file.  Case expansion
is in :mod:`.scenario_cases`, the ``[check]`` table in :mod:`.scenario_check`, the
``[montecarlo]`` table in :mod:`.scenario_montecarlo`.
"""

from __future__ import annotations

import math
from contextlib import contextmanager
from dataclasses import dataclass, field

try:
    import tomllib
except ModuleNotFoundError:  # Python 3.10: the same API from the tomli backport
    import tomli as tomllib

from ..cosim.master import COUPLINGS
from ..cosim.registry import COMPONENTS
from .scenario_errors import ScenarioError, ScenarioErrors, _safe_repr, error_lines  # noqa: F401

_TOP = {
    "name",
    "description",
    "connections",
    "record",
    "record_optional",
    "run",
    "components",
    "metrics",
    "sweep",
    "check",
    "montecarlo",
    "tuned",
    "models",
}  # own-FMU hook: [models.<Name>] tables, own_fmu.py
_RUN = {
    "step",
    "coupling",
    "order",
    "periods_of",
    "transient_periods",
    "measure_periods",
    "min_transient",
    "duration",
    "transient",
    "fmus",
}
#: the kinds of FMU a scenario can run on (``[run] fmus``; ``nanopos run --fmus``)
FMU_KINDS = ("pythonfmu", "native", "fmi3")
_COMP = {"model", "params", "param_set"}
_METRICS = {"error", "control", "saturation"}


class Problems:
    """The problems found so far in one file: ``with problems.collect(): ...`` runs a
    check and records the :class:`ScenarioError` it raises (the rest of that block is
    skipped); :meth:`raise_all` raises them together."""

    def __init__(self):
        self.items: list[ScenarioError] = []

    @contextmanager
    def collect(self):
        try:
            yield
        except ScenarioErrors as exc:
            self.items.extend(exc.problems)
        except ScenarioError as exc:
            self.items.append(exc)

    def __bool__(self):
        return bool(self.items)

    def raise_all(self):
        if len(self.items) == 1:
            raise self.items[0]
        if self.items:
            raise ScenarioErrors(self.items)


def _unknown_keys(f, table: dict, allowed, prefix: str):
    """Every key of ``table`` not in ``allowed``, at once."""
    p = Problems()
    for k in table:
        if k not in allowed:
            with p.collect():
                raise ScenarioError(f, f"{prefix}.{k}", table[k], f"unknown key; allowed: {sorted(allowed)}")
    p.raise_all()


def _is_num(v):
    return isinstance(v, (int, float)) and not isinstance(v, bool)


def _split(file, key, value):
    if not isinstance(value, str) or value.count(".") < 1 or value.startswith(".") or value.endswith("."):
        raise ScenarioError(file, key, value, "must be a dotted name 'component.variable'")
    return value.split(".", 1)


#: the longest scenario name: the results folder and its companions
#: (``.<name>.tmp-<pid>``, ``.<name>.resume``, ``<name>.failed``) must fit the usual
#: 255-byte limit of a file name with room to spare.
MAX_NAME = 200
#: the longest case id: ``s<sample>_<id>.csv.gz`` must fit 255 bytes.
MAX_CASE_ID = 236


# ---- one function per table of the file -----------------------------------------
def _file_kind(mode) -> str:
    import stat

    for test, what in (
        (stat.S_ISDIR, "a directory"),
        (stat.S_ISFIFO, "a FIFO (named pipe)"),
        (stat.S_ISSOCK, "a socket"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
    ):
        if test(mode):
            return what
    return "not a regular file"


def _read_toml(f, path) -> dict:
    """The file's tables; a file that cannot be read is named with the cause (no such
    file, a symlink loop, a FIFO or directory, no permission, too deeply nested ...)."""
    import errno
    import os
    import stat

    try:
        st = os.stat(path)
    except OSError as exc:
        why = {
            errno.ENOENT: "no such file",
            errno.ELOOP: "a loop of symbolic links",
            errno.ENAMETOOLONG: "file name too long",
        }.get(exc.errno, exc.strerror or str(exc))
        if exc.errno == errno.ENOENT and os.path.islink(path):
            why = "a symbolic link to a file that does not exist"
        raise ScenarioError(f, "(file)", str(path), why) from None
    if not stat.S_ISREG(st.st_mode):  # never open a FIFO: the read would block
        raise ScenarioError(f, "(file)", str(path), f"{_file_kind(st.st_mode)}, not a scenario file")
    try:
        text = path.read_text()
    except UnicodeDecodeError as exc:
        raise ScenarioError(f, "(file)", path.name, f"not UTF-8 text: {exc}") from None
    except OSError as exc:
        raise ScenarioError(f, "(file)", str(path), f"cannot be read: {exc.strerror or exc}") from None
    try:
        raw = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ScenarioError(f, "(syntax)", path.name, f"not valid TOML: {exc}") from None
    except RecursionError:
        raise ScenarioError(
            f,
            "(syntax)",
            path.name,
            "arrays or tables nested too deeply to read (a scenario needs at most a few levels)",
        ) from None
    _check_depth(f, raw)
    return raw


#: deeper than this a value of a scenario file is a mistake (the deepest the schema
#: reads: [montecarlo.correlate] params, 4 levels)
MAX_DEPTH = 32


def _check_depth(f, raw):
    """Refuse a value nested deeper than :data:`MAX_DEPTH` (iteratively: a 2000-deep
    dotted table parses, but printing it would exhaust the recursion limit)."""
    stack = [(raw, 0, "")]
    while stack:
        v, d, key = stack.pop()
        if d > MAX_DEPTH:
            raise ScenarioError(
                f,
                key or "(top level)",
                "...",
                f"nested {MAX_DEPTH}+ levels deep; a scenario's tables and arrays need a few levels",
            )
        if isinstance(v, dict):
            stack.extend((x, d + 1, f"{key}.{k}" if key else str(k)) for k, x in v.items())
        elif isinstance(v, list):
            stack.extend((x, d + 1, f"{key}[{i}]") for i, x in enumerate(v))


def _header(f, raw, path) -> tuple[str, str]:
    name = raw.get("name", path.stem)
    if not isinstance(name, str) or not name or not all(c.isalnum() or c in "-_" for c in name):
        raise ScenarioError(f, "name", name, "must be a non-empty string of letters, digits, - and _")
    if len(name.encode()) > MAX_NAME:
        raise ScenarioError(
            f,
            "name",
            f"{name[:40]}...",
            f"{len(name.encode())} bytes long: at most "
            f"{MAX_NAME} (it names the results folder)"
            + ('; give a shorter name = "..."' if "name" not in raw else ""),
        )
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
    problems = Problems()
    for cname, spec in comps.items():
        with problems.collect():
            base[cname] = _component(f, cname, spec)
    problems.raise_all()
    return base


def _component(f, cname, spec) -> tuple:
    """One ``[components.<name>]`` table: (model, params)."""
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
    return spec["model"], {**_preset(f, key, spec), **params}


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
        raise ScenarioError(
            f, f"{key}.param_set", name, f"unknown parameter set of {model}; known: {sorted(known) or 'none'}"
        )
    return dict(known[name])


def _connections(f, raw, base) -> list:
    names = list(base)
    conns = []
    lst = raw.get("connections")
    if not isinstance(lst, list) or not lst:
        raise ScenarioError(f, "connections", lst, "missing or empty: a list of 'a.out -> b.in'")
    problems, into = Problems(), {}
    for i, c in enumerate(lst):
        with problems.collect():
            conns.append(_connection(f, i, c, names, into))
    problems.raise_all()
    return conns


def _connection(f, i, c, names, into) -> tuple:
    """``connections[i]``: (source, destination); ``into``: destination -> index of the
    connection that feeds it (an input takes one connection, as the master requires)."""
    key = f"connections[{i}]"
    if not isinstance(c, str) or c.count("->") != 1:
        raise ScenarioError(f, key, c, "must be a string 'component.output -> component.input'")
    src, dst = (s.strip() for s in c.split("->"))
    comps = []
    for side in (src, dst):
        comp, _ = _split(f, key, side)
        if comp not in names:
            raise ScenarioError(f, key, c, f"unknown component {comp!r}; components: {names}")
        comps.append(comp)
    if comps[0] == comps[1]:
        raise ScenarioError(f, key, c, "connects a component to itself (the master refuses it)")
    if dst in into:
        raise ScenarioError(
            f,
            key,
            c,
            f"input {dst} is connected twice (connections[{into[dst]}] and "
            f"connections[{i}]); an input takes one connection",
        )
    into[dst] = i
    return src, dst


@dataclass
class RunSpec:
    """The validated ``[run]`` table: the ``step`` [s], the ``coupling``, the stepping
    ``order`` and how long each case runs: whole periods of the parameter
    ``periods_of`` ((component, parameter)), ``transient_periods`` discarded (and at
    least ``min_transient`` [s]) then ``measure_periods`` measured; or a ``duration``
    [s] of which the first ``transient`` [s] are discarded.  ``raw`` is the table as
    read, ``fmus`` the kind of FMU (:data:`FMU_KINDS`)."""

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
    """``[run]``: every problem of the table at once."""
    names = list(base)
    run = raw.get("run")
    if not isinstance(run, dict):
        raise ScenarioError(f, "run", run, "missing: needs a [run] table")
    p = Problems()
    for k in run:
        if k not in _RUN:
            with p.collect():
                raise ScenarioError(f, f"run.{k}", run[k], f"unknown key; allowed: {sorted(_RUN)}")
    step = coupling = order = fmus = None
    with p.collect():
        if "step" not in run:
            raise ScenarioError(f, "run.step", None, "missing: communication step in s (e.g. 5e-5)")
        step = _positive(f, "run.step", run["step"], "s")
        if step > 1e-2:
            raise ScenarioError(f, "run.step", step, "must be <= 0.01 s (the plant's modes need small steps)")
    with p.collect():
        coupling = run.get("coupling", "gauss-seidel")
        if coupling not in COUPLINGS:
            raise ScenarioError(f, "run.coupling", coupling, f"must be one of {list(COUPLINGS)}")
    with p.collect():
        order = run.get("order", names)
        if (
            not isinstance(order, list)
            or not all(isinstance(o, str) for o in order)
            or sorted(order) != sorted(names)
        ):
            raise ScenarioError(f, "run.order", order, f"must list every component once: {names}")
    with p.collect():
        fmus = run.get("fmus", "pythonfmu")
        if fmus not in FMU_KINDS:
            raise ScenarioError(f, "run.fmus", fmus, f"must be one of {list(FMU_KINDS)}")
    spec = RunSpec(step, coupling, list(order or []), raw=run, fmus=fmus)
    if "periods_of" in run:
        with p.collect():
            if "duration" in run or "transient" in run:
                raise ScenarioError(
                    f,
                    "run.duration",
                    run.get("duration", run.get("transient")),
                    "give either periods_of (+ transient_periods, measure_periods) "
                    "or duration (+ transient), not both",
                )
        with p.collect():
            pcomp, ppar = _split(f, "run.periods_of", run["periods_of"])
            if pcomp not in base:
                raise ScenarioError(
                    f,
                    "run.periods_of",
                    run["periods_of"],
                    f"unknown component {pcomp!r}; components: {names}",
                )
            spec.periods_of = (pcomp, ppar)
        with p.collect():
            spec.transient_periods = _count(f, "run.transient_periods", run.get("transient_periods", 1), 0)
        with p.collect():
            spec.measure_periods = _count(f, "run.measure_periods", run.get("measure_periods", 1), 1)
        with p.collect():
            spec.min_transient = _nonneg(f, "run.min_transient", run.get("min_transient", 0.0), "s")
    else:
        with p.collect():
            if "duration" not in run:
                raise ScenarioError(f, "run.duration", None, "missing: give duration [s] or periods_of")
            spec.duration = _positive(f, "run.duration", run["duration"], "s")
            spec.transient = _nonneg(f, "run.transient", run.get("transient", 0.0), "s")
            if spec.transient >= spec.duration:
                raise ScenarioError(
                    f, "run.transient", spec.transient, f"must be < run.duration = {spec.duration}"
                )
    p.raise_all()
    return spec


def _metrics(f, raw, base, record) -> dict:
    names = list(base)
    met = raw.get("metrics", {})
    if not isinstance(met, dict):
        raise ScenarioError(f, "metrics", met, "must be a table")
    _unknown_keys(f, met, _METRICS, "metrics")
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
        for s in v if isinstance(v, list) else [v]:
            if s not in record:
                raise ScenarioError(f, f"metrics.{k}", s, "must also be listed in record")
    return metrics


def _tuned(f, raw, base, path) -> tuple:
    """``[tuned]``: ``dir`` (relative to the scenario file) of ``<Model>.toml`` files written by
    ``nanopos tune`` and the ``component`` they apply to: each case whose component has such a
    model takes the file's ``[params]`` under the case's own parameters."""
    t = raw.get("tuned")
    if t is None:
        return None, {}
    if not isinstance(t, dict) or set(t) - {"dir", "component", "seeds_dir"} or "dir" not in t:
        raise ScenarioError(
            f, "tuned", t, "must be a table with dir (and component, default ctrl; seeds_dir, optional)"
        )
    if "seeds_dir" in t and not isinstance(t["seeds_dir"], str):
        raise ScenarioError(
            f, "tuned.seeds_dir", t["seeds_dir"], "must be a folder name (a tune_seeds campaign)"
        )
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


def _check_model(f, key, model):
    from . import own_fmu  # own-FMU hook: a [models.X] name is a model too

    if own_fmu.is_user(model):
        return
    if not isinstance(model, str) or model not in COMPONENTS:
        raise ScenarioError(
            f,
            key,
            model,
            f"unknown model; one of {sorted(COMPONENTS)}"
            + (f" or the scenario's [models] {sorted(own_fmu.declared())}" if own_fmu.declared() else ""),
        )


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


# ---- bounds (documented in docs/master.md) ---------------------------------------
#: A scenario beyond these is refused (exit 2, naming the key) unless ``--force``:
#: cases in all (after the Monte-Carlo draws: 10,000 plants x 16 configurations fit;
#: the expanded cases take about 4 kB each in the submitting process, 0.8 GB at the
#: limit, and validate in ~35 s), steps of one case, steps of all cases.  At about
#: 50 us per step per worker, 1e7 steps is ~8 min for one case and 1e9 steps ~7 h on
#: two workers: past that a file is more likely a typo than a plan.
LIMITS = {"cases": 200_000, "steps_per_case": 10_000_000, "total_steps": 1_000_000_000}
#: FMI 2.0 Integer is a 32-bit signed int (fmi2Integer).
INT32 = (-(2**31), 2**31 - 1)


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
            raise ScenarioError(
                f,
                "montecarlo.samples",
                mc["samples"],
                f"gives {n} cases (samples x sweep cases), more than the limit "
                f"{LIMITS['cases']}; pass --force to run it anyway",
            )
    if n > LIMITS["cases"]:
        raise ScenarioError(
            f,
            "sweep",
            n,
            f"the sweeps give {n} cases, more than the limit "
            f"{LIMITS['cases']}; pass --force to run it anyway",
        )
    if run.duration is not None:
        steps = run.duration / run.step
        if steps > LIMITS["steps_per_case"]:
            raise ScenarioError(
                f,
                "run.duration",
                run.duration,
                f"{steps:.3g} steps per case, more than the limit "
                f"{LIMITS['steps_per_case']}; pass --force to run it anyway",
            )
    elif (
        run.periods_of is not None and run.measure_periods + run.transient_periods > LIMITS["steps_per_case"]
    ):
        key = (
            "run.measure_periods" if run.measure_periods >= run.transient_periods else "run.transient_periods"
        )
        raise ScenarioError(
            f,
            key,
            run.raw.get(key.split(".")[1]),
            f"more periods than the limit of {LIMITS['steps_per_case']} steps per case "
            "allows; pass --force to run it anyway",
        )
