"""Metrics over the measured window: whole periods after the transient, the
command held over the window's steps, saturation counted in the window only."""

import numpy as np
import pytest

from nanopos.experiments.results import case_metrics
from nanopos.experiments.scenario import Case

H = 5e-5


def _result(n_rows):
    dt = [
        ("time", float),
        ("plant.y", float),
        ("ref.y_ref", float),
        ("ctrl.u", float),
        ("plant.saturated", np.int64),
    ]
    r = np.zeros(n_rows, dtype=dt)
    r["time"] = np.arange(n_rows) * H
    return r


def test_window_is_whole_periods_after_transient():
    f, period_steps = 200.0, 100
    a, n = 3 * period_steps, 5 * period_steps  # 3 transient periods, 2 measured
    r = _result(n + 1)
    t = r["time"]
    r["ref.y_ref"] = np.sin(2 * np.pi * f * t)
    e = np.where(np.arange(n + 1) < a, 5.0, 0.2 * np.sin(2 * np.pi * f * t))
    r["plant.y"] = r["ref.y_ref"] + e
    r["ctrl.u"][a + 1 :] = 2.0  # the commands u_a .. u_{n-1} sit in rows a+1 .. n
    r["ctrl.u"][: a + 1] = 9.0
    sat = np.zeros(n + 1, int)
    sat[1:] = np.cumsum(np.arange(n) % 7 == 0)  # clamped at steps 0, 7, 14, ...
    r["plant.saturated"] = sat
    case = Case("c", "g", {}, {}, t_stop=n * H, t_measure=a * H, period=1 / f)
    m = case_metrics(
        r, case, {"error": ["plant.y", "ref.y_ref"], "control": "ctrl.u", "saturation": "plant.saturated"}, H
    )
    assert m["window_samples"] == 2 * period_steps
    # mean of sin^2 over whole periods of uniform samples is exactly 1/2 (to rounding)
    assert m["rms_error_um"] == pytest.approx(0.2 / np.sqrt(2), rel=1e-12)
    assert m["max_error_um"] == pytest.approx(0.2, rel=1e-12)  # sample at the crest (c = 1/4)
    assert m["u_rms_V"] == m["u_peak_V"] == 2.0  # no transient command leaks in
    assert m["saturation_count"] == sum(1 for k in range(a, n) if k % 7 == 0)
