"""One case, the unit of work of every executor: :func:`run_one` runs a
:class:`~.scenario.Case` through the master and returns its metrics (and, on
request, the recorded trace; the caller writes the CSV)."""

from __future__ import annotations

import math
import os
import time
from functools import partial

from . import own_fmu

__all__ = ["case_context", "case_info", "run_one", "run_batch", "FAST_NATIVE"]

#: native FMUs with the compiled loop run through :func:`nanopos.cosim.native_run.simulate_native`
#: (the master's FMI calls without its per-case binding cost; bit-identical results); False
#: (or ``NANOPOS_FAST_NATIVE=0`` in the environment of the worker processes): always
#: :func:`nanopos.cosim.master.cosimulate` (benchmarks/sweep_scaling.py compares the two)
FAST_NATIVE = os.environ.get("NANOPOS_FAST_NATIVE", "1") != "0"


def case_context(sc) -> dict:
    """What every case of ``sc`` shares (small: shipped with each case)."""
    return {
        "step": sc.step,
        "connections": list(sc.connections),
        "coupling": sc.coupling,
        "order": list(sc.order),
        "metrics": dict(sc.metrics),
        **own_fmu.context(sc),
    }  # own-FMU hook: the user models' ports, units, timeouts


def case_info(case, step) -> dict:
    info = {
        "id": case.id,
        "group": case.group,
        "vars": case.vars,
        "models": {n: m for n, (m, _) in case.components.items()},
        "params": {n: p for n, (_, p) in case.components.items()},
        "t_stop": case.t_stop,
        "t_measure": case.t_measure,
        "period": case.period,
        "frequency": (1.0 / case.period) if case.period else None,
        "steps": int(round(case.t_stop / step)),
        "csv": None,
    }
    if case.sample is not None:
        info["sample"] = case.sample
        info["config"] = case.id.split("_", 1)[1] if "_" in case.id else case.group
        info["drawn"] = dict(case.drawn)
    return info


_QUIET = []


def _quiet_fmi_log():
    """One NullHandler on the FMUs' logger per process (one per case made the handler
    list, and every addHandler's membership test, grow with the cases run)."""
    if not _QUIET:
        import logging

        logging.getLogger("nanopos.fmi").addHandler(logging.NullHandler())
        _QUIET.append(True)


def run_one(ctx: dict, case, fmus: dict, traces: bool):
    """Run one case; returns ``(info, trace or None)``.  A case that raises or ends
    with non-finite metrics (a divergence) is ``status = "failed"`` with its message."""
    from ..cosim.master import cosimulate
    from .results import case_metrics

    _quiet_fmi_log()
    if own_fmu.uses_user_model(ctx, case) and not ctx.get("in_child"):  # own-FMU hook
        return own_fmu.run_isolated(ctx, case, fmus, traces, case_info(case, ctx["step"]))  # a child, timed
    comps = {n: (fmus[m], p) for n, (m, p) in case.components.items()}
    if FAST_NATIVE:
        from ..cosim.native_run import native_loop_available, simulate_native

        if native_loop_available([p for p, _ in comps.values()]):
            # the same contract, less per case; metrics only: column views, no result array
            cosimulate = partial(simulate_native, columns=not traces)  # noqa: F811
    info = case_info(case, ctx["step"])
    t0 = time.perf_counter()
    try:
        if own_fmu.uses_user_model(ctx, case):  # own-FMU hook: its names and units
            res = own_fmu.cosimulate_user(ctx, case, fmus)
        else:
            res = cosimulate(
                comps,
                ctx["connections"],
                0.0,
                case.t_stop,
                ctx["step"],
                case.record,
                coupling=ctx["coupling"],
                order=ctx["order"],
                instance_prefix=f"{case.id}.",
            )
    except Exception as exc:  # noqa: BLE001 - a failed case is a result, reported as such
        info.update(
            status="failed", error=f"{type(exc).__name__}: {exc}", wall_time_s=time.perf_counter() - t0
        )
        return info, None
    wall = time.perf_counter() - t0
    info.update(case_metrics(res, case, ctx["metrics"], ctx["step"]))
    finite = all(math.isfinite(v) for k, v in info.items() if k.endswith(("_um", "_V")))
    info.update(
        status="ok" if finite else "failed", wall_time_s=wall, us_per_step=1e6 * wall / max(info["steps"], 1)
    )
    if not finite:
        info["error"] = "non-finite metrics (diverged)"
    if traces:
        info["csv"] = f"{case.id}.csv"
        return info, res
    return info, None


def run_batch(ctx: dict, batch, fmus: dict, traces: bool):
    """Run the cases ``batch = [(index, case), ...]`` one after the other (one task of an
    executor); returns ``([(index, info, trace or None), ...], elapsed_s)``, the elapsed
    time measured around the whole batch (the per-case cost the batch size follows)."""
    t0 = time.perf_counter()
    out = [(i, *run_one(ctx, case, fmus, traces)) for i, case in batch]
    return out, time.perf_counter() - t0
