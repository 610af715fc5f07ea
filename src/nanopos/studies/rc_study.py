"""Repetitive control of GFNTSMC (``rc_period`` > 0): its learning response and convergence.

The learning table ``c`` shifts the reference the law and the feedforward track; once per
period it is updated as ``c <- Q (c + gamma z^m e)`` (``control/gfntsmc.py``).  With ``T``
the response from ``c`` to ``y``, the error's repeating part converges where

    rho(f) = |Q(f)| |1 - gamma z^m T(f)| < 1,   z = exp(j 2 pi f h),  |Q| = cos(pi f h)^(2K),

the classical plug-in condition, and what is left is what Q lets leak (its band) and what
does not repeat (noise, creep).

* :func:`learning_response` measures ``T`` through the cores (``nanopos.cosim.loop``): a
  sine of amplitude ``amp`` written into a frozen table (``rc_order`` 0, gain 1e-12), y_ref
  = 0, noise and quantisation off, one period to settle and one to measure, per frequency.
  A sine, not an impulse: the law's fractional powers make it non-linear below ~1e-3 um
  and the amplifier's current limit at large slopes; 0.02 um, falling as 1/f above 1 kHz,
  sits between.
* :func:`rho` -- the convergence factor of a design on a measured ``T``.
* ``python -m nanopos.studies.rc_study`` prints T and rho of the shipped design on the
  exact, eps = 20 %, bench and ensemble plants (docs/fair.md, "Repetitive control").
"""

from __future__ import annotations

import argparse
import math
from pathlib import Path

import numpy as np
import tomllib

from ..cosim.registry import make_core
from ..physics import bench
from .analysis import H_DEFAULT

__all__ = ["learning_response", "rho", "probe_frequencies", "standard_plant_set", "main"]

#: above this frequency the probe's amplitude falls as 1/f (its slope stays below the
#: amplifier's current limit on the bench)
F_AMP = 1000.0
#: table length of the probe runs (0.1 s at 20 kHz: frequencies on a 10 Hz grid)
PROBE_SAMPLES = 2000


def probe_frequencies(h: float = H_DEFAULT, n: int = 40, f_lo: float = 10.0) -> np.ndarray:
    """``n`` log-spaced frequencies from ``f_lo`` to just below Nyquist, on the probe grid."""
    df = 1.0 / (PROBE_SAMPLES * h)
    f = np.unique(np.round(np.geomspace(f_lo, 0.49 / h, n) / df) * df)
    return f[(f > 0) & (f < 0.5 / h)]


def learning_response(
    ctrl_params: dict, plant_params: dict, freqs, h: float = H_DEFAULT, amp: float = 0.02
) -> np.ndarray:
    """Complex response from the learning table to y at ``freqs`` [Hz] (see module doc)."""
    N = PROBE_SAMPLES
    plant = {**plant_params, "noise_std": 0.0, "noise_density": 0.0, "dac_bits": 0, "adc_bits": 0}
    ctrl = {
        "feedforward": True,
        **ctrl_params,
        "rc_period": N * h,
        "rc_gain": 1e-12,
        "rc_lead": 0,
        "rc_order": 0,
    }
    k = np.arange(N)
    out = []
    for f in freqs:
        c = make_core("GfntsmcController", **ctrl)
        a = amp * min(1.0, F_AMP / f)
        c.rc_c[:] = (a * np.sin(2.0 * math.pi * f * k * h)).tolist()
        pl = make_core("PiezoAxis", **plant)
        y = np.empty(2 * N)
        ys = pl.y_s
        for i in range(2 * N):
            y[i] = pl.y
            u = c.step(0.0, 0.0, ys, h)
            pl.step(u, 0.0, h)
            ys = pl.y_s
        # y[i] answers the table at the same phase i (mod N): correlate with the probe
        t = k * h
        ph = np.exp(-2j * math.pi * f * t)
        Y = 2.0 * np.mean(y[N:] * ph)
        X = 2.0 * np.mean(a * np.sin(2.0 * math.pi * f * t) * ph)
        out.append(Y / X)
    return np.array(out)


def rho(T, freqs, gain: float, lead: int, order: int, h: float = H_DEFAULT) -> np.ndarray:
    """Convergence factor ``|Q| |1 - gain z^lead T|`` at ``freqs``."""
    w = 2.0 * math.pi * np.asarray(freqs) * h
    Q = np.cos(w / 2.0) ** (2 * order)
    return Q * np.abs(1.0 - gain * np.exp(1j * w * lead) * np.asarray(T))


def standard_plant_set(members: int = 6, seed: int = 0) -> dict:
    """The plants a design must converge on: exact, eps = 20 %, bench, bench eps = 20 % and
    the bench ensemble of ``physics.bench.ensemble(members, seed)`` (member 0 is the bench)."""
    plants = {"exact": {}, "exact eps 20%": {"eps": 0.2}}
    for i, m in enumerate(bench.ensemble(members, seed)):
        plants["bench" if i == 0 else f"bench member {i}"] = m
        if i == 0:
            plants["bench eps 20%"] = {**m, "eps": 0.2}
    return plants


def main(argv=None) -> int:
    from ..control.gfntsmc import RC_DEFAULTS

    ap = argparse.ArgumentParser(
        prog="python -m nanopos.studies.rc_study", description=__doc__.split("\n\n")[0]
    )
    ap.add_argument("--gain", type=float, default=RC_DEFAULTS["rc_gain"])
    ap.add_argument("--lead", type=int, default=RC_DEFAULTS["rc_lead"])
    ap.add_argument("--order", type=int, default=RC_DEFAULTS["rc_order"])
    ap.add_argument("--members", type=int, default=6)
    ap.add_argument("--points", type=int, default=40)
    ap.add_argument("--search", action="store_true", help="also print the best (lead, gain) per order")
    ap.add_argument(
        "--params",
        type=Path,
        default=None,
        help="a tuned parameter file (scenarios/tuned*/GfntsmcController.toml): its [params] "
        "are the loop's (default: the shipped GFNTSMC)",
    )
    a = ap.parse_args(argv)
    ctrl = {}
    if a.params is not None:
        try:
            ctrl = dict(tomllib.loads(a.params.read_text())["params"])
        except (OSError, KeyError, tomllib.TOMLDecodeError) as exc:
            ap.error(f"--params {a.params}: {exc}")
    f = probe_frequencies(n=a.points)
    Ts = {name: learning_response(ctrl, p, f) for name, p in standard_plant_set(a.members).items()}
    what = a.params or "the shipped GFNTSMC"
    print(f"learning response T (|T| / phase deg) of {what}, {len(f)} frequencies")
    sel = [i for i, x in enumerate(f) if i % max(1, len(f) // 10) == 0]
    print(f"{'plant':18s}" + "".join(f"{f[i]:>12.0f}" for i in sel))
    for name, T in Ts.items():
        print(f"{name:18s}" + "".join(f"{abs(T[i]):7.3f}/{math.degrees(np.angle(T[i])):4.0f}" for i in sel))
    r = {name: rho(T, f, a.gain, a.lead, a.order) for name, T in Ts.items()}
    worst = max(float(v.max()) for v in r.values())
    print(f"\ndesign gain {a.gain}, lead {a.lead}, order {a.order}: worst rho {worst:.3f}")
    for name, v in r.items():
        i = int(np.argmax(v))
        print(f"  {name:18s} max rho {v[i]:.3f} at {f[i]:.0f} Hz")
    if a.search:
        for K in (1, 2, 4, 8, 16, 32):
            best = min(
                (
                    (max(float(rho(T, f, g, m, K).max()) for T in Ts.values()), m, g)
                    for m in range(0, 6)
                    for g in (0.1, 0.2, 0.3, 0.5, 0.7, 1.0)
                )
            )
            print(f"  order {K:2d}: best worst rho {best[0]:.3f} at lead {best[1]}, gain {best[2]}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
