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

from ..physics.hysteresis import BoucWenParams
from ..physics.params import BW_DEFAULTS, finite, merge_params  # noqa: F401 - re-exported to pid, ppfi
from .feedforward import InverseBoucWen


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
