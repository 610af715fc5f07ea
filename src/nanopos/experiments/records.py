"""The typed record of one case of a run: what ``metrics.json`` holds under ``cases``.

:class:`CaseRecord` is read (:meth:`CaseRecord.from_dict`, which checks the types and
names the key) and written (:meth:`CaseRecord.to_dict`: the same keys and order as the
dicts a case run returns, unknown keys kept) for every case, and answers the questions
every report asks of a case with one meaning each:

* :attr:`controller` -- ``(component, model)`` of the case's controller;
* :attr:`plant_params` -- the plant component's parameters (a dict);
* :attr:`plant_set` -- the *name* of the plant's parameter set as swept
  (``"<plant>.param_set"``), ``"exact"`` when not swept;
* :attr:`feedforward` -- the controller's ``feedforward`` flag (None without a controller);
* :attr:`frequency_hz`, :attr:`scan_amplitude_um`.

Statuses (:data:`STATUSES`): ``"ok"``; ``"diverged"`` -- the case ran to its end with
finite metrics, but its MAX error exceeds the scan amplitude or its command was clamped
in more than :data:`DIVERGED_CLAMP_SHARE` of its measured steps (:func:`divergence`):
such a run says nothing about the controller's tracking and no verdict or statistic
uses it as data; ``"failed"`` -- the case raised or ended with non-finite metrics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, fields

__all__ = [
    "CaseRecord",
    "STATUSES",
    "DIVERGED_CLAMP_SHARE",
    "DIVERGED_ERROR_FACTOR",
    "divergence",
    "classify",
    "CONTROLLER_MODELS",
]

STATUSES = ("ok", "diverged", "failed")
#: A case clamped (``saturation_count``: steps with the plant input at +/-u_max) in more
#: than this share of its measured steps is diverged.  A
#: loop that tracks a scan within the stroke is not clamped at all (the 25 such cases of
#: tracking_bench.toml: 0 steps); 6 of its 7 cases that run away are clamped in 74-98 % of
#: their steps (the 7th, PPF-I at 200 Hz without feedforward, is not clamped but has a
#: 14 um MAX error on a +/-10 um scan).
DIVERGED_CLAMP_SHARE = 0.05
#: A case whose MAX error exceeds this multiple of the scan amplitude is diverged (issue
#: 23 item 7: the amplitude itself).  Note that this also flags a stable loop that lags
#: a fast scan by more than its amplitude: PPF-I at 200 Hz without feedforward (11.6 um
#: on +/-10 um on the exact plant, never clamped; the paper reports 11.25 um for it).
DIVERGED_ERROR_FACTOR = 1.0
CONTROLLER_MODELS = ("GfntsmcController", "LhosmcController", "PpfiController", "PidController")
_REFERENCE_AMPLITUDE_DEFAULT = 10.0  # ScanReference's default amplitude [um]


@dataclass
class CaseRecord:
    """One case of ``metrics.json`` (see the module docstring)."""

    id: str
    group: str
    models: dict  # component -> model name
    params: dict  # component -> {parameter: value}
    vars: dict = field(default_factory=dict)  # dotted sweep key -> value
    t_stop: float | None = None
    t_measure: float | None = None
    period: float | None = None
    frequency: float | None = None
    steps: int | None = None
    csv: str | None = None
    sample: int | None = None  # Monte-Carlo draw index
    config: str | None = None  # Monte-Carlo: the sweep case the sample belongs to
    drawn: dict | None = None
    window_s: list | None = None
    window_samples: int | None = None
    max_error_um: float | None = None
    rms_error_um: float | None = None
    mean_error_um: float | None = None
    u_rms_V: float | None = None
    u_peak_V: float | None = None
    saturation_count: int | None = None
    saturation_total: int | None = None
    status: str = "ok"
    error: str | None = None
    diverged: str | None = None  # why the case is "diverged"
    wall_time_s: float | None = None
    us_per_step: float | None = None
    extra: dict = field(default_factory=dict)  # keys of the file this record does not know

    # ---- reading and writing ----------------------------------------------------------
    _ALWAYS = (
        "id",
        "group",
        "vars",
        "models",
        "params",
        "t_stop",
        "t_measure",
        "period",
        "frequency",
        "steps",
        "csv",
    )
    _TYPES = {
        "id": str,
        "group": str,
        "models": dict,
        "params": dict,
        "vars": dict,
        "status": str,
        "csv": (str, type(None)),
        "error": (str, type(None)),
        "drawn": (dict, type(None)),
    }

    @classmethod
    def from_dict(cls, d: dict, where: str = "case") -> CaseRecord:
        """A record from a ``metrics.json`` case (or a case run's info dict); a missing or
        mistyped key is a ``ValueError`` naming ``where`` and the key."""
        if not isinstance(d, dict):
            raise ValueError(f"{where}: must be an object, is {type(d).__name__}")
        for k in ("id", "models", "params", "status"):
            if k not in d:
                raise ValueError(f"{where}.{k}: missing")
        for k, t in cls._TYPES.items():
            if k in d and not isinstance(d[k], t):
                raise ValueError(f"{where}.{k}: must be {getattr(t, '__name__', t)}, is {d[k]!r:.80}")
        if d["status"] not in STATUSES:
            raise ValueError(f"{where}.status: {d['status']!r} is not one of {list(STATUSES)}")
        known = {f.name for f in fields(cls)} - {"extra"}
        for k in ("max_error_um", "rms_error_um", "mean_error_um", "u_rms_V", "u_peak_V"):
            v = d.get(k)
            if v is not None and (isinstance(v, bool) or not isinstance(v, (int, float))):
                raise ValueError(f"{where}.{k}: must be a number, is {v!r:.80}")
        kw = {k: v for k, v in d.items() if k in known}
        kw.setdefault("group", "main")
        return cls(**kw, extra={k: v for k, v in d.items() if k not in known})

    @classmethod
    def from_row(cls, row: dict) -> CaseRecord:
        """A record from a ``cases.parquet`` row (``model.<comp>``, ``param.<comp>.<name>``
        columns, :func:`.results.write_cases_table`); the metric columns as they are."""
        models, params, other = {}, {}, {}
        for k, v in row.items():
            if k.startswith("model.") and v is not None:
                models[k[6:]] = v
            elif k.startswith("param.") and v is not None:
                comp, name = k[6:].split(".", 1)
                params.setdefault(comp, {})[name] = v
            elif not k.startswith(("model.", "param.")) and k != "case":
                other[k] = v
        known = {f.name for f in fields(cls)} - {"extra", "models", "params"}
        kw = {k: v for k, v in other.items() if k in known}
        kw.setdefault("group", "main")
        kw.setdefault("status", "ok")
        return cls(models=models, params={c: params.get(c, {}) for c in models}, **kw)

    def to_dict(self) -> dict:
        """The ``metrics.json`` case: the always-present keys, then every other key that
        has a value, then the unknown keys read with it."""
        out = {k: getattr(self, k) for k in self._ALWAYS}
        for f in fields(self):
            if f.name in out or f.name == "extra":
                continue
            v = getattr(self, f.name)
            if v is not None or f.name == "status":
                out[f.name] = v
        out.update(self.extra)
        return out

    # ---- what the reports ask ---------------------------------------------------------
    @property
    def ok(self) -> bool:
        return self.status == "ok"

    @property
    def controller(self) -> tuple[str | None, str | None]:
        """``(component, model)`` of the first controller component, else (None, None)."""
        for comp, m in self.models.items():
            if m in CONTROLLER_MODELS:
                return comp, m
        return None, None

    def _component(self, model: str) -> str | None:
        return next((c for c, m in self.models.items() if m == model), None)

    @property
    def plant_params(self) -> dict:
        """The PiezoAxis component's parameters ({} without a plant)."""
        comp = self._component("PiezoAxis")
        return dict(self.params.get(comp, {})) if comp is not None else {}

    @property
    def plant_set(self) -> str:
        """The swept name of the plant's parameter set (``plant.param_set``), else "exact"."""
        comp = self._component("PiezoAxis") or "plant"
        return str(self.vars.get(f"{comp}.param_set", "exact"))

    @property
    def feedforward(self) -> bool | None:
        comp, _ = self.controller
        if comp is None:
            return None
        return bool(self.params.get(comp, {}).get("feedforward", False))

    @property
    def frequency_hz(self) -> float | None:
        if self.frequency:
            return self.frequency
        comp = self._component("ScanReference")
        return self.params[comp].get("frequency", 50.0) if comp is not None else None

    @property
    def scan_amplitude_um(self) -> float | None:
        """The ScanReference component's amplitude [um] (None without one)."""
        comp = self._component("ScanReference")
        if comp is None:
            return None
        a = self.params.get(comp, {}).get("amplitude", _REFERENCE_AMPLITUDE_DEFAULT)
        return float(a) if isinstance(a, (int, float)) and not isinstance(a, bool) else None


def divergence(rec: CaseRecord) -> str | None:
    """Why a case that ran to its end is diverged (None when it is not): its MAX error
    exceeds the scan amplitude, or it is clamped in more than 5 % of its measured steps."""
    why = []
    amp = rec.scan_amplitude_um
    if (
        amp is not None
        and rec.max_error_um is not None
        and math.isfinite(rec.max_error_um)
        and rec.max_error_um > DIVERGED_ERROR_FACTOR * abs(amp)
    ):
        what = (
            "the scan amplitude"
            if DIVERGED_ERROR_FACTOR == 1.0
            else f"{DIVERGED_ERROR_FACTOR:g} x the scan amplitude"
        )
        why.append(f"MAX error {rec.max_error_um:.3g} um exceeds {what} {abs(amp):g} um")
    if rec.saturation_count is not None and rec.window_samples:
        share = rec.saturation_count / rec.window_samples
        if share > DIVERGED_CLAMP_SHARE:
            why.append(
                f"clamped in {rec.saturation_count} of {rec.window_samples} measured steps "
                f"({100 * share:.0f} % > {100 * DIVERGED_CLAMP_SHARE:.0f} %)"
            )
    return "; ".join(why) or None


def classify(info: dict) -> dict:
    """A case run's info dict with ``status = "diverged"`` (and ``diverged`` = the reason)
    where :func:`divergence` says so; other statuses unchanged.  Idempotent."""
    if info.get("status") != "ok":
        return info
    why = divergence(CaseRecord.from_dict(info))
    if why is None:
        return info
    return {**info, "status": "diverged", "diverged": why}
