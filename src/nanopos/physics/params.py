"""Parameter handling shared by the plant, the reference and every controller core: precise errors that name
the parameter and the value, and the nominal Bouc-Wen model's defaults."""

from __future__ import annotations

import math

BW_DEFAULTS = {"d": 3.2, "a1": 1.3, "a2": 0.6, "a3": 0.05}  # the paper's identified model


def finite(name: str, v, lo: float | None = None, lo_strict: bool = False) -> float:
    """``float(v)``, or a ValueError naming the parameter when it is not finite
    or below its bound."""
    try:
        v = float(v)
    except (TypeError, ValueError):
        raise ValueError(f"parameter {name} = {v!r} is not a number") from None
    if not math.isfinite(v):
        raise ValueError(f"parameter {name} = {v!r} is not finite")
    if lo is not None and (v <= lo if lo_strict else v < lo):
        raise ValueError(f"parameter {name} = {v!r} must be {'>' if lo_strict else '>='} {lo!r}")
    return v


def merge_params(cls_name: str, defaults: dict, kw: dict) -> dict:
    """Defaults updated by ``kw``; an unknown name is an error listing the allowed ones."""
    unknown = set(kw) - set(defaults)
    if unknown:
        raise ValueError(f"unknown {cls_name} parameter(s) {sorted(unknown)}; allowed: {sorted(defaults)}")
    return {**defaults, **kw}
