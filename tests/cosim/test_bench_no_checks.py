"""The benchmark's loop with no checks (benchmarks/cosim_speed.py ``bare_scripts``) computes
what the real loop computes: its slaves are copies of the FMU scripts whose fmi2DoStep only
runs ``step_core``.  If it did less (or more) maths, its figure would not be what the loop
costs with every check free."""

from __future__ import annotations

import importlib.util
import sys

from slaves import ROOT, make_slave

sys.path.insert(0, str(ROOT / "benchmarks"))
import cosim_speed  # noqa: E402

H = 5e-5
REAL = {"ref": "ScanReference", "ctrl": "GfntsmcController", "plant": "PiezoAxis"}


def _bare_slave(script, params):
    model = cosim_speed.build_fmus.model_name(script)
    spec = importlib.util.spec_from_file_location(f"bare_{model}", script)
    mod = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = mod
    spec.loader.exec_module(mod)
    s = getattr(mod, model)(instance_name=model, resources=None, visible=False, logger=None)
    s.setup_experiment(0.0, None, None)
    s.enter_initialization_mode()
    for k, v in params.items():
        var = s.vars_by_name[k]
        (s.set_integer if type(var).__name__ == "Integer" else s.set_real)([var.value_reference], [v])
    s.exit_initialization_mode()
    return s


def _loop(r, c, p, n=400):
    """Our master's Gauss-Seidel order (reference, controller, plant); the plant's y per step."""
    ys = []
    for k in range(n):
        t = k * H
        assert r.do_step(t, H)
        c.y_ref, c.dy_ref, c.y_s = r.y_ref, r.dy_ref, p.y_s
        assert c.do_step(t, H)
        p.u = c.u
        assert p.do_step(t, H)
        ys.append((p.y, c.u, r.y_ref))
    return ys


def test_the_loop_with_no_checks_steps_like_the_loop(tmp_path):
    bare = cosim_speed.bare_scripts(tmp_path)
    params = {"ref": dict(cosim_speed.REF_PARAMS), "ctrl": {}, "plant": {}}
    b = {k: _bare_slave(bare[k], params[k]) for k in ("ref", "ctrl", "plant")}
    real = {k: make_slave(REAL[k], params[k]) for k in ("ref", "ctrl", "plant")}
    for k, s in b.items():
        assert type(s).__name__ == "Bare" + REAL[k]
        assert "do_step" not in s.__dict__  # not the generated (checked) path
    got = _loop(b["ref"], b["ctrl"], b["plant"])
    want = _loop(real["ref"], real["ctrl"], real["plant"])
    assert got == want  # bit for bit
    assert max(abs(y) for y, _, _ in got) > 1.0  # the loop moved
    # and nothing is checked: a step at the wrong communication point is taken, where the
    # FMUs refuse it
    for k in ("ref", "ctrl", "plant"):
        assert b[k].do_step(7.0, H) is True
        assert real[k].do_step(7.0, H) is False
