"""Results on disk and the metrics computed from them: one CSV per case in
fmpy.util.write_csv's layout (quoted header, ``time`` first) and the per-case
tracking metrics.  Owned by the experiments layer; the report, the plots and the
command line read and write results only through here."""

from __future__ import annotations

import numpy as np

__all__ = ["write_csv", "read_csv", "case_metrics"]


def write_csv(path, result: np.ndarray) -> None:
    """Write a structured array as CSV in fmpy.util.write_csv's layout (quoted header)."""
    names = result.dtype.names
    cols = np.column_stack([result[n].astype(np.float64) for n in names])
    fmt = ["%.17g"] * len(names)
    header = ",".join(f'"{n}"' for n in names)
    np.savetxt(path, cols, fmt=fmt, delimiter=",", header=header, comments="")


def read_csv(path) -> np.ndarray:
    """Read a CSV written by :func:`write_csv` (or fmpy) into a structured array."""
    with open(path) as fh:
        names = [n.strip().strip('"') for n in fh.readline().strip().split(",")]
    data = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
    out = np.empty(len(data), dtype=[(n, np.float64) for n in names])
    for i, n in enumerate(names):
        out[n] = data[:, i]
    return out


def case_metrics(res: np.ndarray, case, metrics: dict, step: float) -> dict:
    """MAX / RMS error [um], control RMS / peak [V] and saturation count over the
    measured window ``[t_measure, t_stop)`` (whole periods for periodic runs)."""
    a = int(round(case.t_measure / step))
    n = len(res) - 1  # rows 0..N
    out = {"window_s": [case.t_measure, case.t_stop], "window_samples": n - a}
    if "error" in metrics:
        m, r = metrics["error"]
        e = res[m][a:n] - res[r][a:n]
        out["max_error_um"] = float(np.max(np.abs(e)))
        out["rms_error_um"] = float(np.sqrt(np.mean(e * e)))
        out["mean_error_um"] = float(np.mean(e))
    if "control" in metrics:
        # row k + 1 holds the command held over [t_k, t_k+1]: the window's commands
        u = res[metrics["control"]][a + 1:n + 1]
        out["u_rms_V"] = float(np.sqrt(np.mean(u * u)))
        out["u_peak_V"] = float(np.max(np.abs(u)))
    if "saturation" in metrics:
        s = res[metrics["saturation"]]
        out["saturation_count"] = int(s[n] - s[a])
        out["saturation_total"] = int(s[n])
    return out
