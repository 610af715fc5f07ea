"""What the two linear baselines (PID, PPF-I) share: parameter handling and
the optional inverse Bouc-Wen feedforward.  No control law lives here.

Feedforward (``feedforward = True``).  The feedback law gives ``u_fb`` [V] as
published.  Instead of applying it directly, the controller asks the exact
inverse of its nominal Bouc-Wen model for the input that makes the linear part
see

    H* = ff_scale * y_ref + d * u_fb          [um]

i.e. the reference (scaled) plus the feedback's own small-signal contribution
``d * u_fb`` (the slope d = 3.2 um/V is the gain the feedback was designed
for, so the loop gain is unchanged while the hysteresis is cancelled), and
reports the applied, clamped input back to the model copy.  With
``ff_scale = 0`` it is hysteresis linearisation only.  With the feedforward
off, ``u = u_fb`` exactly as published.
"""

from __future__ import annotations

import math

from ..hysteresis import BoucWenParams
from .feedforward import InverseBoucWen

BW_DEFAULTS = {"d": 3.2, "a1": 1.3, "a2": 0.6, "a3": 0.05}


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
    unknown = set(kw) - set(defaults)
    if unknown:
        raise ValueError(f"unknown {cls_name} parameter(s) {sorted(unknown)}; allowed: {sorted(defaults)}")
    return {**defaults, **kw}


class FeedforwardPart:
    """The optional inverse Bouc-Wen feedforward of a linear baseline."""

    __slots__ = ("enabled", "scale", "sensor_gain", "inv")

    def __init__(self, enabled: bool, scale: float, sensor_gain: float, bw: BoucWenParams, u_max: float):
        self.enabled = bool(enabled)
        self.scale = float(scale)
        self.sensor_gain = float(sensor_gain)
        self.inv = InverseBoucWen(bw, u_max=u_max)

    def reset(self) -> None:
        self.inv.reset()

    def output(self, y_ref: float, u_fb: float) -> float:
        """The amplifier command for feedback ``u_fb`` [V] at reference ``y_ref`` [um]."""
        if not self.enabled:
            return u_fb
        inv = self.inv
        # command(H*) then applied(u): the model copy follows the clamped input (the amplifier clamps u)
        return inv.command_apply(self.scale * y_ref + inv._d * u_fb)[0]

    def get_state(self) -> list[float]:
        return self.inv.get_state()

    def set_state(self, st) -> None:
        self.inv.set_state(st)
