"""The stepped-sine sensitivity of the fair comparison (scenarios/freqresp.toml): S measured
through the FMUs and S of the linear analysis, for the report (fair_report) and the figure
(fair_plots) alike."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .results import read_csv

__all__ = ["freqresp_points", "linear_S"]

H = 5e-5


def _ss(ctrl):
    A, B, C, D = (np.atleast_2d(np.asarray(m, float)) for m in ctrl.linear_feedback_ss(H))
    n = A.shape[0]
    return A.reshape(n, n), B.reshape(n, 1), C.reshape(1, n), D.reshape(1, 1)


def freqresp_points(folder, meta) -> dict:
    """{controller: [(f, S measured (complex))]} from the stepped-sine cases: the complex
    amplitude of y over that of the disturbance d at f (projection on exp(-j w t) over the
    measured whole periods)."""
    out = {}
    for c in meta["cases"]:
        if c.get("group") != "freqresp" or c.get("status") != "ok":
            continue
        res = read_csv(Path(folder) / c["csv"])
        a = int(round(c["t_measure"] / meta["step_s"]))
        t = res["time"][a:-1]
        f = float(c["params"]["dist"]["frequency"])
        E = np.exp(-2j * np.pi * f * t)
        # y(t_k) carries the disturbance held over the step before it, d(t_(k-1)): compare
        # y with d one row earlier (the analysis's output disturbance acts at the same sample)
        S = np.sum(res["plant.y"][a:-1] * E) / np.sum(res["dist.y_ref"][a - 1 : -2] * E)
        out.setdefault(c["models"]["ctrl"], []).append((f, complex(S)))
    return {m: sorted(v, key=lambda x: x[0]) for m, v in out.items()}


def linear_S(model: str, params: dict, f):
    """|S| of the linear analysis (nominal plant, d = 3.2) at f, complex."""
    from ..cosim.registry import make_core
    from ..physics.linear import linear_axis
    from ..studies.analysis import loop_response, plant_ss

    K = _ss(make_core(model, **{**params, "feedforward": False}))
    return 1.0 / (1.0 + loop_response(K, plant_ss(linear_axis()), f))
