"""Linear analysis of a sampled-data loop: controller x plant at 20 kHz.

For any controller with ``linear_feedback_ss(h) -> (A, B, C, D)`` (discrete
model from ``y_s`` [V] to ``u`` [V], reference zero, feedforward off) and a
linear plant :class:`nanopos.physics.linear.LinearAxis`, this module computes

* the **closed-loop poles** (eigenvalues of the joint state matrix), their
  largest modulus ``max|z|`` and the dominant (slowest-decaying) ones as a
  frequency [Hz] and damping ratio of ``s = ln(z)/h``;
* the **gain margins** ``gm_up`` / ``gm_low``: the factors on the plant gain
  (above / below 1) at which the closed loop loses stability (phase crossovers
  of the loop ``L``, confirmed on the closed-loop eigenvalues), and the
  **phase margin** ``pm`` at the gain crossover(s) of ``L``;
* the **stiffness** ``|1 + L(e^{j w h})|`` at 1 Hz and 50 Hz: the factor by
  which the loop attenuates an output disturbance (``y = d_out / (1 + L)``);
  since ``G(1 Hz) = 1`` it is also the attenuation of an input disturbance at
  the hysteresis output H, e.g. the hysteresis error itself.

The plant seen by the controller (small-signal, no hysteresis) is

    u [V] --d = 3.2 um/V--> H [um] --G (modal realisation, exact ZOH)--> y [um] --1/5--> y_s [V]

built from ``LinearAxis.discretise(h)`` (the real modal form: never from SI
polynomial coefficients).  The loop is sampled as the co-simulation runs it:
``u_k`` is computed from ``y_s(t_k)`` and held over ``[t_k, t_k+h]``; the
plant's ZOH model has no feedthrough, so no algebraic loop.  The loop
transfer for the negative-feedback convention is ``L(z) = -K(z) * P(z)``
where ``K`` is the controller model (which carries its own sign).

``delay_samples = 1`` adds one whole sample of loop delay: the loop as a
Jacobi-coupled co-simulation runs it (every FMU steps on the outputs of the
previous communication point).

The hysteresis slope d - dh/du varies between 0.8 and 3.2 um/V along the
Bouc-Wen loop (dh/du <= 2.4): a controller without feedforward needs
``gm_low < 0.25`` to stay stable everywhere on it; with the exact inverse
feedforward the small-signal slope is d exactly.

Run ``python -m nanopos.studies.analysis`` for the table of every controller
in :mod:`nanopos.cosim.registry` whose module imports.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass, field

import numpy as np

from ..physics.linear import REFERENCE_DELAY, REFERENCE_MODES, LinearAxis, Mode, linear_axis

__all__ = [
    "PlantSS",
    "LoopFigures",
    "plant_ss",
    "closed_loop_matrix",
    "loop_response",
    "analyse",
    "max_abs_pole",
    "standard_plants",
    "bench_modes",
    "format_table",
    "main",
]

H_DEFAULT = 5e-5
D_SLOPE = 3.2  # um/V, small-signal hysteresis slope (Bouc-Wen d)
SENSOR_GAIN = 5.0  # um/V


@dataclass(frozen=True)
class PlantSS:
    """Discrete plant ``x+ = A x + B u``, ``y_s = C x`` (u in V, y_s in V)."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    h: float


def plant_ss(
    axis: LinearAxis,
    h: float = H_DEFAULT,
    d: float = D_SLOPE,
    sensor_gain: float = SENSOR_GAIN,
    delay_samples: int = 0,
) -> PlantSS:
    """The plant from amplifier volts to sensor volts, ZOH at step h, from the modal form.

    ``delay_samples`` extra whole samples of input delay (1: the loop as a Jacobi-coupled
    co-simulation runs it, where the plant steps on the controller output of the previous
    communication point).
    """
    Phi, Gam = axis.discretise(h)
    C = axis.ss()[2]
    A, B, Cs = Phi.copy(), (Gam * d).reshape(-1, 1), (C / sensor_gain).reshape(1, -1)
    m = int(delay_samples)
    if m < 0:
        raise ValueError(f"delay_samples = {delay_samples!r} must be >= 0")
    if m:
        n = A.shape[0]
        Aa = np.zeros((n + m, n + m))
        Aa[:n, :n] = A
        Aa[:n, n + m - 1 :] = B  # the plant is driven by the oldest delayed sample
        for i in range(1, m):
            Aa[n + i, n + i - 1] = 1.0
        Ba = np.zeros((n + m, 1))
        Ba[n, 0] = 1.0
        A, B, Cs = Aa, Ba, np.hstack([Cs, np.zeros((1, m))])
    return PlantSS(A, B, Cs, h)


def _ctrl(ctrl, h):
    A, B, C, D = (np.atleast_2d(np.asarray(m, float)) for m in ctrl.linear_feedback_ss(h))
    n = A.shape[0]
    return A.reshape(n, n), B.reshape(n, 1), C.reshape(1, n), D.reshape(1, 1)


def closed_loop_matrix(ctrl_ss, P: PlantSS, k: float = 1.0) -> np.ndarray:
    """State matrix of the loop ``[x_plant; x_ctrl]`` with the plant gain times k."""
    Ac, Bc, Cc, Dc = ctrl_ss
    Bp = P.B * k
    top = np.hstack([P.A + Bp @ Dc @ P.C, Bp @ Cc])
    bot = np.hstack([Bc @ P.C, Ac])
    return np.vstack([top, bot])


def _resp_many(A, B, C, D, z):
    """Frequency response of a single-input single-output ss model at many z (vectorised)."""
    n = A.shape[0]
    M = z[:, None, None] * np.eye(n)[None] - A[None]
    X = np.linalg.solve(M, np.broadcast_to(B, (len(z), n, 1)))
    return (C[None] @ X)[:, 0, 0] + D[0, 0]


def loop_response(ctrl_ss, P: PlantSS, f_hz) -> np.ndarray:
    """``L(e^{j 2 pi f h}) = -K * P`` at the frequencies f [Hz]."""
    f = np.atleast_1d(np.asarray(f_hz, float))
    z = np.exp(1j * 2 * math.pi * f * P.h)
    Ac, Bc, Cc, Dc = ctrl_ss
    return -_resp_many(Ac, Bc, Cc, Dc, z) * _resp_many(P.A, P.B, P.C, np.zeros((1, 1)), z)


def max_abs_pole(
    ctrl,
    axis: LinearAxis,
    h: float = H_DEFAULT,
    d: float = D_SLOPE,
    sensor_gain: float = SENSOR_GAIN,
    delay_samples: int = 0,
) -> float:
    """Largest closed-loop pole modulus (< 1: stable), without the margins."""
    return float(
        np.max(
            np.abs(
                np.linalg.eigvals(
                    closed_loop_matrix(_ctrl(ctrl, h), plant_ss(axis, h, d, sensor_gain, delay_samples))
                )
            )
        )
    )


def _max_abs_eig(ctrl_ss, P, k):
    return float(np.max(np.abs(np.linalg.eigvals(closed_loop_matrix(ctrl_ss, P, k)))))


def _bisect(fun, a, b, n=60):
    """Root of a continuous fun on [a, b] with a sign change (plain bisection)."""
    fa = fun(a)
    for _ in range(n):
        m = 0.5 * (a + b)
        fm = fun(m)
        if (fm > 0) == (fa > 0):
            a, fa = m, fm
        else:
            b = m
    return 0.5 * (a + b)


@dataclass
class LoopFigures:
    """Everything :func:`analyse` computes for one controller/plant pair."""

    plant: str
    stable: bool
    max_abs_z: float
    dominant: list = field(default_factory=list)  # [(f_hz, zeta, |z|)], slowest first
    gm_up: float = math.inf  # plant-gain factor > 1 that destabilises (inf: none found)
    f_gm_up: float = math.nan
    gm_low: float = 0.0  # plant-gain factor < 1 that destabilises (0: none)
    f_gm_low: float = math.nan
    pm: float = math.nan  # deg, smallest over the gain crossovers
    f_pm: float = math.nan
    stiff_1hz: float = math.nan  # |1 + L| at 1 Hz
    stiff_50hz: float = math.nan
    gm_up_eig: float = math.inf  # the same margins from closed-loop eigenvalues
    gm_low_eig: float = 0.0


def _dominant(eigs, h, n=2):
    out = []
    for z in sorted(eigs, key=lambda z: -abs(z)):
        if z.imag < -1e-12 * max(1.0, abs(z)):
            continue  # one of each conjugate pair
        s = cmath.log(z) / h
        wn = abs(s)
        out.append((wn / (2 * math.pi), -s.real / wn if wn > 0 else 1.0, abs(z)))
        if len(out) == n:
            break
    return out


def analyse(
    ctrl,
    axis: LinearAxis,
    label: str = "",
    h: float = H_DEFAULT,
    d: float = D_SLOPE,
    sensor_gain: float = SENSOR_GAIN,
    f_max: float | None = None,
    delay_samples: int = 0,
) -> LoopFigures:
    """Poles, margins and stiffness of ``ctrl`` closed around ``axis`` (see module doc)."""
    P = plant_ss(axis, h, d, sensor_gain, delay_samples)
    K = _ctrl(ctrl, h)
    eigs = np.linalg.eigvals(closed_loop_matrix(K, P))
    mz = float(np.max(np.abs(eigs)))
    fig = LoopFigures(plant=label, stable=mz < 1.0, max_abs_z=mz, dominant=_dominant(eigs, h))

    # frequency grid up to just below Nyquist, dense enough for the 716 Hz mode (zeta 0.02)
    f_nyq = 0.5 / h
    f = np.concatenate([np.logspace(-1, 2, 200), np.linspace(100.0, (f_max or f_nyq) * 0.9999, 8000)])
    f = np.unique(f)
    L = loop_response(K, P, f)
    ph = np.unwrap(np.angle(L))
    mag = np.abs(L)

    def phase_at(fi):
        return np.angle(loop_response(K, P, fi)[0])

    def mag_at(fi):
        return abs(loop_response(K, P, fi)[0])

    # phase crossovers: unwrapped phase through an odd multiple of pi
    gms = []
    branch = np.floor((ph - math.pi) / (2 * math.pi))
    for i in np.nonzero(np.diff(branch))[0]:
        fc = _refine_phase(phase_at, f[i], f[i + 1])
        if fc is not None:
            gms.append((1.0 / mag_at(fc), fc))
    up = [(g, fc) for g, fc in gms if g > 1.0]
    lo = [(g, fc) for g, fc in gms if g < 1.0]
    if up:
        fig.gm_up, fig.f_gm_up = min(up)
    if lo:
        fig.gm_low, fig.f_gm_low = max(lo)
    # gain crossovers
    pms = []
    for i in np.nonzero(np.diff(np.sign(mag - 1.0)))[0]:
        fc = _bisect(lambda x: mag_at(x) - 1.0, f[i], f[i + 1])
        pm = math.degrees(phase_at(fc)) + 180.0
        pm = (pm + 180.0) % 360.0 - 180.0
        pms.append((abs(pm), pm, fc))
    if pms:
        _, fig.pm, fig.f_pm = min(pms)
    fig.stiff_1hz = abs(1.0 + loop_response(K, P, 1.0)[0])
    fig.stiff_50hz = abs(1.0 + loop_response(K, P, 50.0)[0])

    # the same gain margins from the eigenvalues (independent of the frequency method)
    if fig.stable:
        fig.gm_up_eig = _eig_margin(K, P, up=True)
        fig.gm_low_eig = _eig_margin(K, P, up=False)
    return fig


def _refine_phase(phase_at, a, b):
    """Frequency in [a, b] where the (wrapped) phase of L passes through +/-pi."""

    # near +/-pi, sin(phase) changes sign while cos(phase) < 0
    def g(x):
        return math.sin(phase_at(x))

    ga, gb = g(a), g(b)
    if (ga > 0) == (gb > 0):
        return None
    x = _bisect(g, a, b)
    return x if math.cos(phase_at(x)) < 0 else None


def _eig_margin(K, P, up: bool, k_far: float = 1e3) -> float:
    """First plant-gain factor (scanning away from 1) where max|eig| reaches 1."""
    ks = np.logspace(0, math.log10(k_far), 61) if up else np.logspace(0, -math.log10(k_far), 61)
    prev = ks[0]
    for k in ks[1:]:
        if _max_abs_eig(K, P, k) >= 1.0:
            return _bisect(lambda x: _max_abs_eig(K, P, x) - 1.0, prev, k, n=40)
        prev = k
    return math.inf if up else 0.0


def bench_modes(df_rel: float = -0.03, dzeta_rel: float = 0.5) -> tuple[Mode, ...]:
    """The bench plant's modes: first mode -3 % in frequency, +50 % in damping."""
    m0 = REFERENCE_MODES[0]
    return (Mode(m0.f_hz * (1 + df_rel), m0.zeta * (1 + dzeta_rel), m0.gain),) + REFERENCE_MODES[1:]


def standard_plants() -> dict[str, LinearAxis]:
    """Nominal, the paper's eps = 5/10/20 % perturbations, and the bench plant."""
    out = {"nominal": linear_axis()}
    for eps in (0.05, 0.10, 0.20):
        out[f"eps {eps:.2f}"] = linear_axis(eps=eps)
    out["bench"] = linear_axis(bench_modes(), REFERENCE_DELAY, 0.0)
    return out


def _fmt(v, spec):
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    return format(v, spec)


HEADER = (
    f"{'controller':<22} {'plant':<11} {'stable':<6} {'max|z|':>8}  {'slowest poles Hz/zeta':<25} "
    f"{'GM up':>13} {'GM low':>7} {'PM deg':>14} {'|1+L|1Hz':>9} {'|1+L|50Hz':>9}"
)


def format_row(name: str, r: LoopFigures) -> str:
    dom = " ".join(f"{f:.0f}/{z:.3f}" for f, z, _ in r.dominant) or "-"
    if r.stable:
        gmu = f"{r.gm_up:.3f}@{r.f_gm_up:.0f}Hz" if math.isfinite(r.gm_up) else "none"
        gml = f"{r.gm_low:.3f}" if r.gm_low > 0 else "none"
        pm = f"{_fmt(r.pm, '.1f')}@{_fmt(r.f_pm, '.0f')}Hz"
    else:
        gmu = gml = pm = "-"
    return (
        f"{name:<22} {r.plant:<11} {'yes' if r.stable else 'NO':<6} {r.max_abs_z:>8.5f}  {dom:<25} "
        f"{gmu:>13} {gml:>7} {pm:>14} {_fmt(r.stiff_1hz, '.1f'):>9} "
        f"{_fmt(r.stiff_50hz, '.2f'):>9}"
    )


def format_table(rows) -> str:
    return "\n".join([HEADER] + [format_row(n, r) for n, r in rows])


def controller_table(ctrl, name: str, plants: dict | None = None):
    plants = plants or standard_plants()
    return [(name, analyse(ctrl, ax, label)) for label, ax in plants.items()]


def main(argv=None) -> int:
    from ..cosim import registry

    print(
        "Linear loop analysis at h = 50 us: plant = d 3.2 um/V x G (modal, ZOH) / 5 um/V; "
        "GM = plant-gain factor, |1+L| = output-disturbance attenuation"
    )
    print(HEADER)
    for model, target in registry.COMPONENTS.items():
        if not target.startswith("nanopos.control."):
            continue
        try:
            cls = registry.core_class(model)
        except (ImportError, AttributeError) as exc:
            print(f"{model:<22} not importable yet ({type(exc).__name__}: {exc})")
            continue
        try:
            ctrl = cls.from_params()
            ctrl.linear_feedback_ss(H_DEFAULT)
        except Exception as exc:  # noqa: BLE001 - report and go on with the others
            print(f"{model:<22} has no usable linear_feedback_ss ({type(exc).__name__}: {exc})")
            continue
        for name, r in controller_table(ctrl, model):
            print(format_row(name, r))
        # the bench's Bouc-Wen d is 10 % high: with an exact-inverse feedforward built on the
        # nominal d, the loop sees that gain
        print(format_row(model, analyse(ctrl, standard_plants()["bench"], "bench d+10%", d=D_SLOPE * 1.1)))
    # Jacobi coupling (every FMU steps on the outputs of the previous communication
    # point) adds one whole sample of loop delay
    print("\nJacobi-coupled co-simulation (one extra sample of loop delay), nominal plant:")
    for model, target in registry.COMPONENTS.items():
        if not target.startswith("nanopos.control."):
            continue
        try:
            ctrl = registry.core_class(model).from_params()
            r = analyse(ctrl, linear_axis(), "jacobi", delay_samples=1)
        except Exception:  # noqa: BLE001 - reported above already
            continue
        print(format_row(model, r))
    # the facts docs/plant-model.md records about the PID's derivative filter
    try:
        from ..control.pid import Pid

        print("\nPID variants (derivative filter tau_d), nominal plant:")
        for tau_d in (1e-5, 4e-5, 4.5e-5, 2e-4, 1e-3, 1e-2):
            r = analyse(Pid(tau_d=tau_d), linear_axis(), "nominal")
            print(format_row(f"Pid tau_d={tau_d:g}s", r))
    except ImportError:
        pass
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
