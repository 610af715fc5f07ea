"""Scenario files, part 4: the ``[montecarlo]`` table -- cases drawn from distributions
of component parameters, a function of (seed, sample index) alone."""

from __future__ import annotations

import math
from collections.abc import Sequence

from ..cosim.registry import core_class
from .scenario_cases import Case, _case_times, _check_params_once, _check_steps, _default
from .scenario_schema import Problems, ScenarioError, _count, _is_num, _split, _unknown_keys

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
    _unknown_keys(f, mc, _MC, "montecarlo")
    if samples_override is not None:
        samples = samples_override
        if isinstance(samples, bool) or not isinstance(samples, int) or samples < 1:
            raise ScenarioError(f, "--samples", samples, "must be an integer >= 1")
    else:
        samples = _count(f, "montecarlo.samples", mc.get("samples"), 1)
    seed = mc.get("seed")
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise ScenarioError(f, "montecarlo.seed", seed, "must be an integer in [0, 2**63)")
    draw = mc.get("draw")
    if not isinstance(draw, dict) or not draw:
        raise ScenarioError(
            f, "montecarlo.draw", draw, 'missing or empty: a table of "component.parameter" = { dist = ... }'
        )
    dists = {}
    problems = Problems()
    for k, spec in draw.items():
        with problems.collect():
            dists[k] = _draw(f, k, spec, base)
    problems.raise_all()
    names = list(dists)
    corr = [[float(i == j) for j in range(len(names))] for i in range(len(names))]
    groups = mc.get("correlate", [])
    if not isinstance(groups, list):
        raise ScenarioError(
            f, "montecarlo.correlate", groups, "must be an array of tables [[montecarlo.correlate]]"
        )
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
    return {
        "samples": samples,
        "seed": seed,
        "draw": dists,
        "names": names,
        "correlation": corr,
        "root": root,
        "groups": [{"params": list(g["params"]), "rho": float(g["rho"])} for g in groups],
    }


def _draw(f, k, spec, base) -> dict:
    """One ``[montecarlo.draw]`` entry ``"comp.param" = { dist = ... }``."""
    key = f"montecarlo.draw.{k!r}"
    comp, par = _split(f, key, k)
    if comp not in base:
        raise ScenarioError(f, key, k, f"unknown component {comp!r}; components: {list(base)}")
    if par == "model":
        raise ScenarioError(f, key, k, "a model is not drawn: sweep it in [[sweep]]")
    from . import own_fmu  # own-FMU hook: a user model's parameters from its FMU

    known = (
        own_fmu.parameter_names(base[comp][0])
        if own_fmu.is_user(base[comp][0])
        else getattr(core_class(base[comp][0]), "PARAM_DEFAULTS", None)
    )
    if known is not None and par not in known:
        raise ScenarioError(
            f, key, k, f"{base[comp][0]} has no parameter {par!r}; parameters: {sorted(known)}"
        )
    return _dist(f, key, spec, _base_value(base, comp, par))


def _base_value(base, comp, par):
    m, p = base[comp]
    return p[par] if par in p else _default(m, par)


def _dist(f, key, spec, centre):
    if not isinstance(spec, dict) or "dist" not in spec:
        raise ScenarioError(
            f, key, spec, f"must be a table {{ dist = ... }}; dist one of {sorted(DISTRIBUTIONS)}"
        )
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
        raise ScenarioError(
            f,
            "montecarlo.correlate",
            [list(r) for r in corr],
            "the correlations do not form a valid (positive semi-definite) matrix",
        )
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
            out[k] = int(rng.integers(0, 2**31 - 1))
    return out


def _mc_cases(f, mc, base, sweep_cases, run, force=False) -> "MonteCarloCases":
    """Every sweep case for each of ``samples`` draws: case = (sample, sweep case);
    the drawn parameters override the component parameters.  Every sample is drawn
    and checked here (the drawn parameters through the core's checks, the steps of
    each case), but no case is kept: :class:`MonteCarloCases` makes case ``k`` when
    it is asked for (memory independent of the number of cases)."""
    swept = {k for c in sweep_cases for k in c.vars}
    for k in mc["draw"]:
        if k in swept:
            raise ScenarioError(
                f, f"montecarlo.draw.{k!r}", k, "also swept in [[sweep]]: draw it or sweep it"
            )
    cases = MonteCarloCases(f, mc, sweep_cases, run)
    seen, light = set(), []
    for i in range(mc["samples"]):
        drawn = draw_sample(mc, i)
        for sc in sweep_cases:
            cc = _apply(sc, drawn)
            for comp, (m, p) in cc.items():
                if any(k.startswith(comp + ".") for k in drawn):
                    try:
                        _check_params_once(f, comp, m, p, {}, seen)
                    except ScenarioError as exc:
                        mine = {k: v for k, v in drawn.items() if k.startswith(comp + ".")}
                        raise ScenarioError(
                            f,
                            f"montecarlo.draw (sample {i})",
                            mine,
                            f"drawn parameters rejected: {exc}; narrow or truncate the distribution",
                        ) from None
            t_stop, _, period = _case_times(f, run, cc)
            light.append(_Steps(f"s{i:05d}_{sc.id}", t_stop, period))
        if len(light) >= 4096 or i == mc["samples"] - 1:  # per-case limit; the total below
            cases.total_steps += _check_steps(f, run, light, True if force else "per-case")
            light.clear()
    return cases


class _Steps:
    """What the step limits read of a case (its id, stop time and period)."""

    __slots__ = ("id", "t_stop", "period")

    def __init__(self, id_, t_stop, period):
        self.id, self.t_stop, self.period = id_, t_stop, period


def _apply(sc, drawn) -> dict:
    """The components of sweep case ``sc`` with the ``drawn`` values over its parameters."""
    cc = {n: (m, dict(p)) for n, (m, p) in sc.components.items()}
    for k, v in drawn.items():
        comp, par = k.split(".", 1)
        cc[comp][1][par] = v
    return cc


class MonteCarloCases(Sequence):
    """The cases of a Monte-Carlo scenario, made on demand: case ``k`` is sweep case
    ``k % n`` of sample ``k // n`` (``n`` sweep cases), the sample's values drawn again
    (:func:`draw_sample` is a function of (seed, sample) alone; the last few samples
    are kept).  A sequence of :class:`Case` like the list it replaces (``len``,
    indexing, slices, iteration), holding only the sweep cases: a study of 100,000
    cases costs the submitting process no memory per case."""

    _KEEP = 8  # samples' draws kept (a batch of cases runs sample after sample)

    def __init__(self, f, mc, sweep_cases, run):
        self._f, self._mc, self._run = f, mc, run
        self.sweep_cases = list(sweep_cases)
        self._n = mc["samples"] * len(self.sweep_cases)
        self._draws: dict = {}
        self.total_steps = 0  # of every case, counted by _mc_cases

    def __len__(self):
        return self._n

    def drawn(self, sample: int) -> dict:
        d = self._draws.get(sample)
        if d is None:
            if len(self._draws) >= self._KEEP:
                self._draws.pop(next(iter(self._draws)))
            d = self._draws[sample] = draw_sample(self._mc, sample)
        return d

    def __getitem__(self, k):
        if isinstance(k, slice):
            return [self[j] for j in range(*k.indices(self._n))]
        if isinstance(k, bool) or not isinstance(k, int):
            raise TypeError(f"case index {k!r}: an integer or a slice")
        if k < 0:
            k += self._n
        if not 0 <= k < self._n:
            raise IndexError(f"case {k}: {self._n} cases")
        i, j = divmod(k, len(self.sweep_cases))
        sc = self.sweep_cases[j]
        drawn = self.drawn(i)
        cc = _apply(sc, drawn)
        t_stop, t_meas, period = _case_times(self._f, self._run, cc)
        return Case(
            f"s{i:05d}_{sc.id}",
            sc.group,
            dict(sc.vars),
            cc,
            t_stop,
            t_meas,
            period,
            list(sc.record),
            sample=i,
            drawn=dict(drawn),
        )

    def representatives(self) -> list:
        """The cases of sample 0: one per sweep case, what the checks against the FMUs
        look at (every sample has the same models, parameter names and types)."""
        return self[: len(self.sweep_cases)]

    def adopt_records(self, checked) -> None:
        """Take the records that :func:`.scenario_cases.check_against_fmus` filled into
        :meth:`representatives` (record plus the available record_optional) for every case."""
        for sc, c in zip(self.sweep_cases, checked, strict=True):
            sc.record = list(c.record)
