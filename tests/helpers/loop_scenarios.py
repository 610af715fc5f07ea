"""The closed loop of the scenario files (ScanReference -> controller -> PiezoAxis) as TOML
text, for the small scenarios the tests write: the loop, its recording, the run's step and
order, the components and the metrics; each test adds its own run lines, tables and sweeps."""

from __future__ import annotations

#: what scenarios/fair.toml records (the report's effort table reads v_amp, i_amp, limited)
FAIR_RECORD = (
    '["ref.y_ref", "plant.y", "ctrl.u", "plant.saturated", "plant.v_amp", "plant.i_amp", "plant.limited"]'
)
#: fair.toml's measuring window
FAIR_RUN = 'periods_of = "ref.frequency"\ntransient_periods = 2\nmin_transient = 0.04\nmeasure_periods = 3'
TRIANGLE = 'params = { waveform = "triangle", amplitude = 10.0 }'


def loop_toml(
    name: str,
    *,
    run: str,
    record: str = '["ref.y_ref", "plant.y", "ctrl.u", "plant.saturated"]',
    tables: str = "",
    ref: str = TRIANGLE,
    ctrl: str = "",
    plant: str = "",
    metrics: bool = True,
) -> str:
    """The scenario ``name`` up to its sweeps: ``run`` the lines of [run] after the step and
    the order, ``tables`` extra tables (``[tuned]``, ``[models.X]``), ``ref`` / ``ctrl`` /
    ``plant`` the lines of those components after their model (e.g. ``params = {...}``)."""
    parts = [
        f'name = "{name}"',
        'connections = ["ref.y_ref -> ctrl.y_ref", "ref.dy_ref -> ctrl.dy_ref", "plant.y_s -> ctrl.y_s",',
        '               "ctrl.u -> plant.u"]',
        f"record = {record}",
        tables.strip(),
        "[run]",
        "step = 5e-5",
        'order = ["ref", "ctrl", "plant"]',
        run.strip(),
        "[components.ref]",
        'model = "ScanReference"',
        ref.strip(),
        "[components.ctrl]",
        'model = "PidController"',
        ctrl.strip(),
        "[components.plant]",
        'model = "PiezoAxis"',
        plant.strip(),
    ]
    if metrics:
        parts += [
            "[metrics]",
            'error = ["plant.y", "ref.y_ref"]',
            'control = "ctrl.u"',
            'saturation = "plant.saturated"',
        ]
    return "\n".join(p for p in parts if p) + "\n"


def fair_loop(name: str, *, run: str = FAIR_RUN, **kw) -> str:
    """:func:`loop_toml` with fair.toml's recording and measuring window."""
    return loop_toml(name, run=run, record=FAIR_RECORD, **kw)
