"""Bench effects of a real axis: DAC, amplifier, creep, DC-gain error, sensor, ADC (no FMI).

Every effect is off by default (its parameter 0) and then leaves the plant of
:mod:`nanopos.physics.plant` bit for bit as it was.  All formulas are exact for
the sampled-data loop of the project (the controller's command ``u_k`` held over
``[t_k, t_k + h]``), closed form, deterministic, one evaluation per step; they
are written to be ported line by line.

Signal chain of one step (the plant applies them in this order)::

    u_k --(B1 DAC)--> u_q --(clamp +/-u_max)--> u_c --(B2 amplifier)--> v(t), mean v_m
        --Bouc-Wen--> H --(B3 creep, B4 gain)--> (1 + gain_error) (H + creep_gain c) --> G(s)
        --> y --(B5 sensor low-pass)--> y_f --/sensor_gain + noise (B6)--(B7 ADC)--> y_s

All voltages of the amplifier are referred to its *input* (the stack voltage is
``amp_gain`` times larger); the stack current is ``c_stack amp_gain dv/dt``.

B1  DAC quantisation (``dac_bits`` = N > 0; 0 = off), range +/-u_max::

        q_u = 2 u_max / 2^N,   u_q = q_u floor(u / q_u + 1/2)

    (round half up, written with ``floor`` so that every language gives the
    same value; the clamp after it bounds the result to +/-u_max).

B2  Amplifier: a first-order lag of bandwidth ``amp_bw`` [Hz] (w = 2 pi amp_bw;
    0 = infinitely fast) whose output rate is limited to ``r`` [V/s, input
    referred]::

        r = min(amp_slew, amp_i_max / c_stack) / amp_gain

    (each limit 0 = absent; ``r`` = inf when both are absent).  The model is
    ``dv/dt = sat_r(w (u_c - v))`` with ``u_c`` constant over the step, solved
    exactly.  With ``e0 = u_c - v0``, ``sg = sign(e0)``, ``b = r / w`` (the
    error at which the rate limit lets go):

    * ``|e0| <= b`` (linear from the start)::

          v1 = u_c - e0 E,                   E = exp(-w h)
          m  = u_c - e0 (1 - E) / (w h)       (mean of v over the step)

    * ``|e0| > b``: the output ramps at ``sg r`` for ``t1 = (|e0| - b) / r``;
      if ``t1 >= h``::

          v1 = v0 + sg r h,   m = v0 + sg r h / 2

      else (ramp, then the lag from the error ``sg b``)::

          T2 = h - t1,  E2 = exp(-w T2)
          v1 = u_c - sg b E2
          m  = [ t1 (v0 + sg r t1 / 2) + T2 u_c - sg b (1 - E2) / w ] / h

    * ``w = 0`` (no lag, rate limit only): ``v1 = v0 + sg min(|e0|, r h)``, the
      mean of the ramp-then-hold path,
      ``m = v1 - sg (|v1 - v0|^2 / (2 r h))`` if the ramp ends inside the step,
      else ``(v0 + v1) / 2``.

    ``limited`` = 1 when the output moves at the rate limit for the *whole* step
    (slew saturation: ``t1 >= h``, or ``w = 0`` and ``|e0| > r h``).  A limit acting at
    the start of a step only (the edge of the DAC staircase into the lag) is the
    amplifier's normal behaviour and not counted.  The Bouc-Wen
    model (rate independent) and the linear part see ``m`` held over the step:
    the input of G keeps the exact integral of the amplifier output over each
    step (a zero-order hold of the step mean; the within-step shape is lost,
    which shifts the response by at most h/2 of the fast part of v).  The mean
    stack current over the step is ``i = c_stack amp_gain (v1 - v0) / h`` [A].

B3  Creep: one slow first-order mode of time constant ``creep_tau`` [s] fed by
    H (a ZOH input, so exactly)::

        a_c = exp(-h / creep_tau),   c1 = a_c c0 + (1 - a_c) H

    and the drive of G is ``H + creep_gain c1``: a step of H creeps by
    ``creep_gain`` of itself with time constant ``creep_tau`` (off when
    ``creep_gain`` = 0 or ``creep_tau`` = 0).

B4  DC-gain error: the drive of G is multiplied by ``1 + gain_error`` (a stack
    whose stroke per volt differs from the identified one).

B5  Sensor bandwidth: a first-order low-pass of ``sensor_bw`` [Hz] on the
    sampled position (0 = off)::

        a_s = exp(-2 pi sensor_bw h),   y_f1 = a_s y_f0 + (1 - a_s) y1

    (the pole-matched filter of the samples: exact when y is held between
    samples, one-sample accurate otherwise).

B6  Sensor noise density ``noise_density`` [um/sqrt(Hz)] over the sensor's
    noise bandwidth (pi/2 sensor_bw for a first-order filter; 1/(2h), the
    Nyquist band, when ``sensor_bw`` = 0): white per sample, standard deviation
    [V] ::

        sigma = noise_density sqrt(B) / sensor_gain,
        B = pi sensor_bw / 2  (or 1 / (2 h))

    added to the existing white noise ``noise_std`` as
    ``sqrt(noise_std^2 + sigma^2)`` times one standard normal draw per step
    (so the stream of draws is the plant's existing one).

B7  ADC quantisation (``adc_bits`` = N > 0; 0 = off), range +/-adc_range [V]::

        q_y = 2 adc_range / 2^N,
        y_s = q_y floor(clamp(y_s, -adc_range, adc_range) / q_y + 1/2)
"""

from __future__ import annotations

import math

__all__ = [
    "BENCH_DEFAULTS",
    "held_out_ensemble",
    "shared_members",
    "BENCH",
    "PRESETS",
    "quantise",
    "rate_limit",
    "amplifier_step",
    "noise_sigma",
    "ensemble",
]

#: bench parameters of PiezoAxis and their "off" defaults (today's plant)
BENCH_DEFAULTS = {
    "dac_bits": 0,
    "adc_bits": 0,
    "adc_range": 10.0,
    "amp_gain": 20.0,
    "amp_bw": 0.0,
    "amp_slew": 0.0,
    "amp_i_max": 0.0,
    "c_stack": 0.0,
    "creep_gain": 0.0,
    "creep_tau": 0.0,
    "gain_error": 0.0,
    "sensor_bw": 0.0,
    "noise_density": 0.0,
}

#: a typical bench (docs/bench.md says where each number comes from); not fitted to results
BENCH = {
    "dac_bits": 16,
    "adc_bits": 16,
    "adc_range": 10.0,  # NI multifunction DAQ, +/-10 V, 16 bit
    "amp_gain": 20.0,
    "amp_bw": 20e3,
    "amp_slew": 150e6,  # PiezoDrive linear amplifier class
    "amp_i_max": 0.3,
    "c_stack": 1.6e-6,  # peak current; 10 mm 200 V stack
    "creep_gain": 0.02,
    "creep_tau": 0.05,  # ~1 %/decade over 1-100 ms
    "gain_error": 0.05,  # residual stroke-per-volt error
    "sensor_bw": 10e3,
    "noise_density": 2e-5,  # capacitive gauge: 20 pm/sqrt(Hz)
    "d": 2.88,
    "a1": 1.43,
    "a2": 0.54,
    "a3": 0.055,  # Bouc-Wen off by 10 % (as mismatch)
    "f1": 694.52,
    "zeta1": 0.03,  # first mode -3 %, damping +50 %
    "noise_seed": 1,
}

#: named parameter sets of a scenario component (``preset = "bench"``)
#: the model mismatch of scenarios/tracking_mismatch.toml (no bench effects)
MISMATCH = {
    "d": 2.88,
    "a1": 1.43,
    "a2": 0.54,
    "a3": 0.055,
    "f1": 694.52,
    "zeta1": 0.03,
    "noise_std": 2e-4,
    "noise_seed": 1,
}

#: named parameter sets of a scenario component (``preset = "bench"``); exact: the reference plant
PRESETS = {"PiezoAxis": {"bench": BENCH, "exact": {}, "mismatch": MISMATCH}}


def quantise(x: float, q: float) -> float:
    """``q floor(x / q + 1/2)`` (B1, B7): round half up onto the grid of step q."""
    return q * math.floor(x / q + 0.5)


def rate_limit(amp_slew: float, amp_i_max: float, c_stack: float, amp_gain: float) -> float:
    """Input-referred rate limit r [V/s] of B2 (``inf`` when no limit is set): the slew
    limit ``amp_slew`` [V/s] and the current limit ``amp_i_max`` [A] into the stack
    capacitance ``c_stack`` [F], the stricter one, divided by the gain ``amp_gain``."""
    r = math.inf
    if amp_slew > 0.0:
        r = amp_slew
    if amp_i_max > 0.0 and c_stack > 0.0:
        r = min(r, amp_i_max / c_stack)
    return r / amp_gain


def amplifier_step(v0: float, u: float, h: float, w: float, r: float) -> tuple[float, float, int]:
    """Exact step of B2: ``(v1, mean of v over the step, limited)`` (limited: 1 when the
    rate limit holds for the whole step).

    ``v0`` [V] the input-referred output at the start of the step, ``u`` [V] the input
    held over it, ``h`` [s] the step, ``w`` [rad/s] the lag's bandwidth (0: none),
    ``r`` [V/s] the rate limit (inf: none).
    """
    e0 = u - v0
    if e0 == 0.0:
        return v0, v0, 0
    sg = 1.0 if e0 > 0.0 else -1.0
    ae = abs(e0)
    if w <= 0.0:
        if ae <= r * h:  # reaches u inside the step
            t1 = ae / r
            m = (t1 * (v0 + u) / 2.0 + (h - t1) * u) / h
            return u, m, 0
        v1 = v0 + sg * r * h
        return v1, v0 + sg * r * h / 2.0, 1
    b = r / w
    if ae <= b:
        E = math.exp(-w * h)
        return u - e0 * E, u - e0 * (1.0 - E) / (w * h), 0
    t1 = (ae - b) / r
    if t1 >= h:
        return v0 + sg * r * h, v0 + sg * r * h / 2.0, 1
    T2 = h - t1
    E2 = math.exp(-w * T2)
    v1 = u - sg * b * E2
    m = (t1 * (v0 + sg * r * t1 / 2.0) + T2 * u - sg * b * (1.0 - E2) / w) / h
    return v1, m, 0


def noise_sigma(
    noise_std: float, noise_density: float, sensor_bw: float, sensor_gain: float, h: float
) -> float:
    """Standard deviation [V] of the per-step sensor noise draw (B6).

    ``noise_std`` [V] white noise plus the noise density ``noise_density``
    [um/sqrt(Hz)] over the sensor's band (``sensor_bw`` [Hz], first order; 0: the
    Nyquist band of the step ``h`` [s]), referred to volts by ``sensor_gain`` [um/V].
    """
    if noise_density <= 0.0:
        return noise_std
    band = math.pi * sensor_bw / 2.0 if sensor_bw > 0.0 else 1.0 / (2.0 * h)
    sig = noise_density * math.sqrt(band) / sensor_gain
    return math.sqrt(noise_std * noise_std + sig * sig)


#: relative half-widths of the Monte-Carlo ensemble around BENCH (uniform draws)
ENSEMBLE_SPREAD = {
    "d": 0.10,
    "a1": 0.20,
    "a2": 0.20,
    "a3": 0.20,
    "f1": 0.03,
    "zeta1": 0.50,
    "gain_error": None,
    "creep_gain": 0.5,
    "c_stack": 0.2,
}


def ensemble(n: int, seed: int = 0, base: dict | None = None) -> list[dict]:
    """``n`` bench plants drawn around ``base`` (default :data:`BENCH`), seeded.

    Member 0 is ``base`` itself.  Each other member scales the parameters of
    :data:`ENSEMBLE_SPREAD` by ``1 + U(-s, s)``; ``gain_error`` is drawn
    uniformly in [-0.10, 0.10] (the stroke tolerance of stacks); every member
    gets its own noise seed.
    """
    import numpy as np

    base = dict(BENCH if base is None else base)
    rng = np.random.default_rng(seed)
    out = [dict(base)]
    for k in range(1, n):
        m = dict(base)
        for name, s in ENSEMBLE_SPREAD.items():
            if name == "gain_error":
                m[name] = float(rng.uniform(-0.10, 0.10))
            else:
                m[name] = float(base[name] * (1.0 + rng.uniform(-s, s)))
        m["noise_seed"] = int(base.get("noise_seed", 0)) + k
        out.append(m)
    return out


#: the held-out ensembles' noise seeds start here (a tuning ensemble's are 1 .. n - 1)
HELD_OUT_NOISE_BASE = 1_000_000
#: the held-out ensembles' draws use this seed plus the caller's (a tuning ensemble's seed is
#: a small integer)
HELD_OUT_SEED_BASE = 1_000_003


def held_out_ensemble(n: int, seed: int = 0, base: dict | None = None) -> list[dict]:
    """``n`` bench plants disjoint from every tuning ensemble ``ensemble(k, s)`` with
    ``0 <= s < HELD_OUT_SEED_BASE`` and ``k < HELD_OUT_NOISE_BASE``: drawn like
    :func:`ensemble` from the seed ``HELD_OUT_SEED_BASE + seed``, without ``base`` itself
    (a tuning ensemble's member 0), with noise seeds from :data:`HELD_OUT_NOISE_BASE` on.
    :func:`shared_members` checks the disjointness of two lists."""
    if n < 1:
        raise ValueError(f"held_out_ensemble: n = {n}; allowed n >= 1")
    out = ensemble(n + 1, HELD_OUT_SEED_BASE + seed, base)[1:]
    noise0 = int((BENCH if base is None else base).get("noise_seed", 0))
    for k, m in enumerate(out):
        m["noise_seed"] = noise0 + HELD_OUT_NOISE_BASE + k
    return out


def shared_members(a: list[dict], b: list[dict]) -> list[str]:
    """What the plant lists ``a`` and ``b`` share: equal members, common noise seeds, and
    drawn parameter values that occur in both (``[]``: disjoint)."""
    out = []
    key = [tuple(sorted(m.items())) for m in a]
    for i, m in enumerate(b):
        if tuple(sorted(m.items())) in key:
            out.append(
                f"member {i} of the second list equals member {key.index(tuple(sorted(m.items())))} of the first"
            )
    na, nb = {m.get("noise_seed") for m in a}, {m.get("noise_seed") for m in b}
    out += [f"noise_seed {s}" for s in sorted(na & nb, key=str)]
    for name in ENSEMBLE_SPREAD:
        va = {m[name] for m in a if name in m}
        vb = {m[name] for m in b if name in m}
        base_v = BENCH.get(name)
        common = (va & vb) - {base_v}
        out += [f"{name} = {v!r}" for v in sorted(common)]
    return out
