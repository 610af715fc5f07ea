"""Scenario files, part 3: the ``[check]`` table, the tolerances of ``nanopos check``
(docs/check.md)."""

from __future__ import annotations

from dataclasses import dataclass

from .scenario_schema import ScenarioError, _count, _names_list, _nonneg, _positive, _unknown_keys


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
CHECK_DEFAULTS = {
    "abs": 1e-9,
    "rel": 1e-9,
    "shift_steps": 0,
    "metric_abs": 1e-9,
    "metrics": {"max_error_um": 1.0, "rms_error_um": 1.0},
}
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
    _unknown_keys(f, chk, _CHECK, "check")
    known = list(record) + [r for r in record_opt if r not in record]
    signals = None
    if "signals" in chk:
        signals = _names_list(
            f,
            {"check.signals": chk["signals"]},
            "check.signals",
            [s.split(".", 1)[0] for s in known],
            required=True,
        )
        for i, s in enumerate(signals):
            if s not in known:
                raise ScenarioError(
                    f, f"check.signals[{i}]", s, f"not a recorded signal; record / record_optional: {known}"
                )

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
    mabs = _nonneg(
        f,
        "check.metric_abs",
        chk.get("metric_abs", CHECK_DEFAULTS["metric_abs"]),
        "absolute slack of the metric factors",
    )
    store = chk.get("store", "csv")
    if store not in CHECK_STORES:
        raise ScenarioError(f, "check.store", store, f"must be one of {list(CHECK_STORES)}")
    return CheckSpec(signals, default, per, factors, mabs, store)
