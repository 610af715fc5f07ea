"""The fair-comparison figures of one controller on the in-process core loop (no FMI).

* :func:`run_triangle` -- one closed loop (``nanopos.cosim.loop.simulate_cores``, the same
  maths as the FMUs) of a controller on a plant, a +/-A triangle at f: the tracking and
  effort metrics of the measured window (whole periods after the transient, as the
  scenarios measure them).
* :func:`evaluate` -- ``evaluate(params, case)``: a plain picklable function of the
  controller parameters and one case (model, plant, frequency), the unit of work of the
  tuner and of any executor.
* :func:`loop_figures` -- the linear closed-loop figures of a controller on the nominal
  plant: margins (``studies.analysis``), closed-loop bandwidths (-3 dB of T and of S),
  max |S| and the |T| peak.

Chatter share: the energy of ``u - mean(u)`` above 5 kHz over its energy above 0 Hz, in
the measured window (the definition of ``tests/control/test_gfntsmc.py``).
"""

from __future__ import annotations

import math

import numpy as np

from ..cosim.loop import simulate_cores
from ..cosim.registry import make_core
from ..physics.linear import REFERENCE_MODES, Mode, linear_axis
from .analysis import D_SLOPE, H_DEFAULT, analyse, loop_response, max_abs_pole, plant_ss

__all__ = [
    "CONNECTIONS",
    "run_triangle",
    "evaluate",
    "loop_figures",
    "chatter_share",
    "member_axis",
    "window_metrics",
    "F_CHATTER",
]

CONNECTIONS = [
    ("ref.y_ref", "ctrl.y_ref"),
    ("ref.dy_ref", "ctrl.dy_ref"),
    ("plant.y_s", "ctrl.y_s"),
    ("ctrl.u", "plant.u"),
]
F_CHATTER = 5000.0  # Hz
_REC = ["ref.y_ref", "plant.y", "ctrl.u", "plant.saturated", "plant.limited", "plant.i_amp"]


def chatter_share(u: np.ndarray, h: float = H_DEFAULT, f_c: float = F_CHATTER) -> float:
    """Share of the energy of ``u - mean(u)`` above ``f_c`` (0..1)."""
    U = np.fft.rfft(u - u.mean())
    f = np.fft.rfftfreq(len(u), h)
    E = np.abs(U) ** 2
    tot = E[f > 0].sum()
    return float(E[f > f_c].sum() / tot) if tot > 0 else 0.0


def _times(f, h, transient_periods=2, min_transient=0.04, measure_periods=3):
    spp = round(1.0 / (f * h))
    n_t = max(transient_periods, math.ceil(min_transient * f - 1e-9))
    return (n_t + measure_periods) * spp, n_t * spp


def run_triangle(
    model: str,
    ctrl_params: dict,
    plant_params: dict,
    f: float,
    amplitude: float = 10.0,
    h: float = H_DEFAULT,
    ref_params: dict | None = None,
    keep: bool = False,
    transient_periods: int = 2,
) -> dict:
    """One closed loop on a triangle; metrics over the measured window (see module doc).

    ``status`` is ``"ok"``, or ``"failed"`` with ``error`` (an exception of a core, or a
    non-finite / runaway response: |e| above the amplitude)."""
    n, a = _times(f, h, transient_periods)
    ref = {"waveform": 0, "frequency": f, "amplitude": amplitude, **(ref_params or {})}
    comps = {
        "ref": ("ScanReference", ref),
        "ctrl": (model, dict(ctrl_params)),
        "plant": ("PiezoAxis", dict(plant_params)),
    }
    out = {"model": model, "frequency": f}
    try:
        res = simulate_cores(comps, CONNECTIONS, 0.0, n * h, h, _REC, order=["ref", "ctrl", "plant"])
    except (ValueError, ArithmeticError, FloatingPointError) as exc:
        out.update(status="failed", error=f"{type(exc).__name__}: {exc}")
        return out
    out.update(window_metrics(res, n, a, amplitude, h))
    if keep:
        out["result"] = res
    return out


def window_metrics(res, n: int, a: int, amplitude: float, h: float = H_DEFAULT) -> dict:
    """The tuner's figures of a run's result ``res`` (rows ``t_0 .. t_n``, the signals of
    ``_REC``) over the measured window of steps ``a .. n``, and ``status`` (``"failed"`` with
    ``error`` when non-finite or |e| reaches the amplitude).  The in-process loop
    (:func:`run_triangle`) and the FMU runs of a user controller (``tune.evaluate_user``)
    both go through it."""
    e = res["plant.y"][a:n] - res["ref.y_ref"][a:n]
    u = res["ctrl.u"][a + 1 : n + 1]  # the commands held over the window's steps
    out = dict(
        steps=n - a,
        rms=float(np.sqrt(np.mean(e * e))),
        max=float(np.max(np.abs(e))),
        u_rms=float(np.sqrt(np.mean(u * u))),
        u_peak=float(np.max(np.abs(u))),
        du_max=float(np.max(np.abs(np.diff(res["ctrl.u"][a : n + 1])))),
        chatter=chatter_share(u, h),
        saturated=int(res["plant.saturated"][n] - res["plant.saturated"][a]),
        limited=int(res["plant.limited"][n] - res["plant.limited"][a]),
        i_peak=float(np.max(np.abs(res["plant.i_amp"][a + 1 : n + 1]))),
    )
    ok = all(math.isfinite(out[k]) for k in ("rms", "max", "u_rms")) and out["max"] < amplitude
    out["status"] = "ok" if ok else "failed"
    if not ok:
        out["error"] = "diverged (|e| >= amplitude or non-finite)"
    return out


def evaluate(params: dict, case: dict) -> dict:
    """The tuner's unit of work: ``case = {"model", "plant", "frequency", ["amplitude"], ["ref"],
    ["transient_periods"]}`` (``ref``: further ScanReference parameters, e.g. ``corner_time``;
    ``transient_periods``: periods discarded before the three measured, default 2)."""
    return run_triangle(
        case["model"],
        params,
        case["plant"],
        case["frequency"],
        case.get("amplitude", 10.0),
        ref_params=case.get("ref"),
        transient_periods=case.get("transient_periods", 2),
    )


def member_axis(plant_params: dict):
    """(linear axis, small-signal gain d [um/V]) of a plant parameter set: its first mode,
    and d times (1 + gain_error) (the drive of G seen by a loop whose feedforward inverts
    the nominal model)."""
    m0 = REFERENCE_MODES[0]
    modes = (
        Mode(plant_params.get("f1", m0.f_hz), plant_params.get("zeta1", m0.zeta), m0.gain),
    ) + REFERENCE_MODES[1:]
    d = plant_params.get("d", D_SLOPE) * (1.0 + plant_params.get("gain_error", 0.0))
    return linear_axis(modes, eps=plant_params.get("eps", 0.0)), d


def _crossing(f, y, level, above_first: bool):
    """Lowest frequency where y crosses ``level`` (log-interpolated); nan if never."""
    s = (y > level) if above_first else (y < level)
    idx = np.nonzero(s)[0]
    if len(idx) == 0:
        return math.nan
    i = idx[0]
    if i == 0:
        return float(f[0])
    t = (level - y[i - 1]) / (y[i] - y[i - 1])
    return float(f[i - 1] * (f[i] / f[i - 1]) ** t)


def loop_figures(
    model: str, params: dict, h: float = H_DEFAULT, axis=None, d: float = D_SLOPE, margins: bool = True
) -> dict:
    """Linear figures of the controller's feedback on the nominal plant (or ``axis``, ``d``).

    ``bw_T``: lowest frequency where |T| falls below 1/sqrt(2); ``bw_S``: lowest where |S|
    rises above 1/sqrt(2); ``S_max``, ``T_peak`` (and where); gain margins up / down as
    plant-gain factors, phase margin (from :func:`nanopos.studies.analysis.analyse`).
    """
    ctrl = make_core(model, **{**params, "feedforward": False})
    ax = axis or linear_axis()
    out = {}
    if margins:
        r = analyse(ctrl, ax, "nominal", h, d)
        out.update(
            stable=r.stable, max_abs_z=r.max_abs_z, gm_up=r.gm_up, gm_low=r.gm_low, pm=r.pm, f_pm=r.f_pm
        )
    else:
        out["max_abs_z"] = max_abs_pole(ctrl, ax, h, d)
        out["stable"] = out["max_abs_z"] < 1.0
    f = np.logspace(0, math.log10(0.4999 / h), 4000)
    K = tuple(np.atleast_2d(np.asarray(m, float)) for m in ctrl.linear_feedback_ss(h))
    n = K[0].shape[0]
    K = (K[0].reshape(n, n), K[1].reshape(n, 1), K[2].reshape(1, n), K[3].reshape(1, 1))
    L = loop_response(K, plant_ss(ax, h, d), f)
    S = np.abs(1.0 / (1.0 + L))
    T = np.abs(L / (1.0 + L))
    g = 1.0 / math.sqrt(2.0)
    out.update(
        bw_T=_crossing(f, T, g, above_first=False),
        bw_S=_crossing(f, S, g, above_first=True),
        S_max=float(S.max()),
        f_S_max=float(f[S.argmax()]),
        T_peak=float(T.max()),
        f_T_peak=float(f[T.argmax()]),
    )
    return out
