"""Unit conversion at an FMU's boundary for the master (``cosimulate(scales=...)``).

A user FMU may declare its ports in other units than the loop (a position in m where
the loop speaks um, a command in mV where it speaks V).  :func:`apply_scales` wraps
the batched ``fmi2SetReal`` / ``fmi2GetReal`` of such an FMU so that every input is
set to the loop's value times its factor and every output is read as the FMU's
value times its factor: the step loop itself is unchanged, and the recorded signals
are in the loop's units.
"""

from __future__ import annotations

__all__ = ["apply_scales"]


def apply_scales(comps: dict, scales: dict) -> None:
    """``scales``: ``{component: {variable: factor}}`` for the master's per-FMU data
    ``comps`` (after their value references are fixed).  A name that is not one of
    the component's connected inputs or read outputs is a ValueError."""
    for name, facs in scales.items():
        if name not in comps:
            raise ValueError(f"scales: no component {name!r}; components: {sorted(comps)}")
        cp = comps[name]
        unknown = sorted(set(facs) - set(cp.in_names) - set(cp.out_names))
        if unknown:
            raise ValueError(
                f"scales of {name!r}: {unknown} are neither connected inputs nor read "
                f"outputs (inputs {cp.in_names}, outputs {cp.out_names})"
            )
        ins = [(i, float(facs[n])) for i, n in enumerate(cp.in_names) if n in facs]
        outs = [(i, float(facs[n])) for i, n in enumerate(cp.out_names) if n in facs]
        if ins:
            cp.setReal = _scaled_set(cp.setReal, ins)
        if outs:
            cp.getReal = _scaled_get(cp.getReal, outs)


def _scaled_set(raw, idx):
    def set_real(c, vr, n, vals):
        for i, f in idx:
            vals[i] = vals[i] * f
        return raw(c, vr, n, vals)

    return set_real


def _scaled_get(raw, idx):
    def get_real(c, vr, n, vals):
        st = raw(c, vr, n, vals)
        for i, f in idx:
            vals[i] = vals[i] * f
        return st

    return get_real
