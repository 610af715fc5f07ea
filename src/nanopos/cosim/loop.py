"""The co-simulation loop of :mod:`nanopos.cosim.master`, in process, on the core objects.

Same data flow, same order, same result layout as :func:`nanopos.cosim.master.cosimulate`,
without FMI: each component is the core object its FMU wraps
(:func:`nanopos.cosim.registry.make_core`).  It is the reference the master is
tested against (equal to 1e-12 um), and a fast path for studies.

Port tables (the FMUs declare the same names):

* ``PiezoAxis``: inputs ``u``, ``disturbance``; outputs ``y_s``, ``y``, ``H``,
  ``saturated``, ``v_amp``, ``i_amp``, ``limited`` (core ``step(u, disturbance, h)``).
* ``ScanReference``: outputs ``y_ref``, ``dy_ref`` (core ``step(t, h)``; the
  outputs after ``reset(t0)`` are the values at ``t0``).
* controllers: inputs ``y_ref``, ``dy_ref``, ``y_s``; output ``u`` (core
  ``step(y_ref, dy_ref, y_s, h) -> u``; ``u`` is 0 before the first step, like
  the FMU's start value) and any diagnostic output named in ``extra_outputs``
  read as an attribute of the core.
"""

from __future__ import annotations

import numpy as np

from .master import plan_connections, steps_of
from .registry import make_core

__all__ = ["simulate_cores", "PORTS"]

_CTRL = (("y_ref", "dy_ref", "y_s"), ("u",))
PORTS = {
    "PiezoAxis": (("u", "disturbance"), ("y_s", "y", "H", "saturated", "v_amp", "i_amp", "limited")),
    "ScanReference": ((), ("y_ref", "dy_ref")),
    "GfntsmcController": _CTRL,
    "LhosmcController": _CTRL,
    "PpfiController": _CTRL,
    "PidController": _CTRL,
}
_INTEGER_OUTPUTS = {("PiezoAxis", "saturated"), ("PiezoAxis", "limited")}


class _Node:
    def __init__(self, model, params, t0, extra_outputs=()):
        if model not in PORTS:
            raise ValueError(f"no port table for model {model!r}; known: {sorted(PORTS)}")
        self.model = model
        self.core = make_core(model, **(params or {}))
        self.inputs, outs = PORTS[model]
        self.outputs = tuple(outs) + tuple(o for o in extra_outputs if o not in outs)
        self.extra = len(self.outputs) > len(outs)
        self.vals = {n: 0.0 for n in self.inputs}
        if model == "ScanReference":
            self.core.reset(t0)
            self.kind = "ref"
        elif model == "PiezoAxis":
            self.kind = "plant"
        else:
            self.kind = "ctrl"
            self.u = 0.0

    def read(self):
        diag = self.core.diagnostics() if self.extra and hasattr(self.core, "diagnostics") else {}
        out = []
        for n in self.outputs:
            if self.kind == "ctrl" and n == "u":
                out.append(self.u)
            elif n in diag:
                out.append(diag[n])
            else:
                out.append(getattr(self.core, n))
        return out

    def step(self, t, h):
        v, c = self.vals, self.core
        if self.kind == "plant":
            c.step(v["u"], v["disturbance"], h)
        elif self.kind == "ref":
            c.step(t, h)
        else:
            self.u = c.step(v["y_ref"], v["dy_ref"], v["y_s"], h)


def simulate_cores(
    components: dict,
    connections,
    t_start: float,
    t_stop: float,
    h: float,
    record,
    coupling: str = "gauss-seidel",
    order=None,
    extra_outputs=None,
) -> np.ndarray:
    """Like :func:`nanopos.cosim.master.cosimulate` with ``components = {name: (model, params)}``
    (``model`` a registry name such as ``"PiezoAxis"``), on the Python cores, no FMI.

    ``connections``, ``t_start``, ``t_stop``, ``h``, ``record``, ``coupling`` and
    ``order`` mean what they mean there, and the result has the same layout.
    ``extra_outputs`` maps a component to further output names read from its core
    (e.g. GFNTSMC diagnostics)."""
    n_steps = steps_of(t_start, t_stop, h)
    extra_outputs = extra_outputs or {}
    nodes = {n: _Node(m, p, t_start, extra_outputs.get(n, ())) for n, (m, p) in components.items()}
    variables = {}
    for n, nd in nodes.items():
        v = {i: ("input", "Real") for i in nd.inputs}
        for o in nd.outputs:
            v[o] = ("output", "Integer" if (nd.model, o) in _INTEGER_OUTPUTS else "Real")
        variables[n] = v
    order, conns, rec, fresh = plan_connections(variables, connections, record, coupling, order)
    idx = {n: {o: i for i, o in enumerate(nd.outputs)} for n, nd in nodes.items()}
    inputs = {n: [] for n in nodes}
    for i, (s, sv, d, dv) in enumerate(conns):
        inputs[d].append((dv, s, idx[s][sv], i in fresh))
    rec_plan = [(c, idx[c][v]) for c, v in rec]

    n_rows = n_steps + 1
    data = np.empty((n_rows, len(rec)), dtype=np.float64)
    cur = {n: nd.read() for n, nd in nodes.items()}
    for k in range(n_steps):
        t = t_start + k * h
        data[k] = [cur[c][i] for c, i in rec_plan]
        snap = dict(cur)
        for n in order:
            nd = nodes[n]
            for dv, s, i, fr in inputs[n]:
                nd.vals[dv] = (cur if fr else snap)[s][i]
            nd.step(t, h)
            cur[n] = nd.read()
    data[n_steps] = [cur[c][i] for c, i in rec_plan]

    dtype = [("time", np.float64)] + [
        (f"{c}.{v}", np.int64 if variables[c][v][1] == "Integer" else np.float64) for c, v in rec
    ]
    out = np.empty(n_rows, dtype=dtype)
    out["time"] = t_start + np.arange(n_rows) * h
    for j, (c, v) in enumerate(rec):
        out[f"{c}.{v}"] = data[:, j]
    return out
