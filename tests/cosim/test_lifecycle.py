"""FMU lifecycle of every project FMU: fmi2Reset, FMU state (get/set, serialise into
another instance), many independent instances in one process, and 500
instantiate/free cycles without memory growth (in a subprocess, so that a crash is
a failed test and not a dead pytest).

Print the memory figures with ``python -m pytest tests/cosim/test_lifecycle.py -s -q -k rss``.
"""

from __future__ import annotations

import math
import subprocess
import sys
import textwrap

import build_fmus
import pytest

from nanopos.cosim.fmi_host import FmuInstance

pytestmark = pytest.mark.fmu
MODELS = sorted(build_fmus.expected_fmus())
H = 5e-5

# a parameter set other than the defaults, per model (valid values), to check that
# fmi2Reset returns to the start values and that parameters can be set again after it
NON_DEFAULT = {
    "PiezoAxis": dict(noise_std=2e-4, noise_seed=7, eps=0.1),
    "ScanReference": dict(frequency=100.0, amplitude=5.0),
    "PidController": dict(KP=1.2),
    "PpfiController": dict(KI=1200.0),
    "GfntsmcController": dict(phi1=2.0 * math.pi * 1200.0),
    "LhosmcController": dict(),
}


def stimulus(name: str, k: int, scale: float = 1.0) -> float:
    """Deterministic input of a port at step k: the signals of a loop tracking a 50 Hz,
    10 um sine, the plant lagging 2 samples with a 700 Hz ripple."""
    t = k * H
    w = 2 * math.pi * 50.0
    if name == "u":
        return scale * (2.0 * math.sin(w * t) + 0.5)
    if name == "disturbance":
        return 0.01 * scale * math.sin(2 * math.pi * 300.0 * t)
    if name == "y_ref":
        return 10.0 * scale * math.sin(w * t)
    if name == "dy_ref":
        return 10.0 * scale * w * math.cos(w * t)
    if name == "y_s":
        return (10.0 * scale * math.sin(w * (t - 2 * H)) + 0.05 * math.sin(2 * math.pi * 700.0 * t)) / 5.0
    return 0.0


def _ports(f):
    ins = [n for n, v in f.vars.items() if v.causality == "input"]
    outs = [n for n, v in f.vars.items() if v.causality == "output"]
    return ins, outs


def run(f, k0: int, n: int, scale: float = 1.0):
    ins, outs = _ports(f)
    rows = []
    for k in range(k0, k0 + n):
        for name in ins:
            f.set(name, stimulus(name, k, scale))
        f.do_step(k * H, H)
        rows.append(tuple(f.get(o) for o in outs))
    return rows


def _reinit(f, params):
    f.fmu.setupExperiment(startTime=0.0)
    f.fmu.enterInitializationMode()
    for k, v in params.items():
        f.set(k, v)
    f.fmu.exitInitializationMode()


@pytest.fixture(params=MODELS)
def model(request, fmu_dir):
    return request.param, fmu_dir / f"{request.param}.fmu"


def test_reset_returns_to_the_initial_state(model):
    name, fmu = model
    params = NON_DEFAULT.get(name, {})
    with FmuInstance(fmu, "fresh") as g:
        fresh_default = run(g, 0, 300)
    with FmuInstance(fmu, "reset", params) as f:
        first = run(f, 0, 300)
        # reset, then initialise without parameters: the start values again
        f.fmu.reset()
        _reinit(f, {})
        assert run(f, 0, 300) == fresh_default
        # reset, set the same parameters: the first run again, bit for bit
        f.fmu.reset()
        _reinit(f, params)
        assert run(f, 0, 300) == first
    if params:  # the parameters made a difference (else the checks above are weak)
        assert first != fresh_default


def test_state_roll_back_and_redo_100_steps(model):
    _, fmu = model
    with FmuInstance(fmu, "rollback") as f:
        run(f, 0, 150)
        st = f.fmu.getFMUstate()
        a = run(f, 150, 100)
        # the state goes on changing: without a complete roll-back the redo would differ
        run(f, 250, 50, scale=0.7)
        f.fmu.setFMUstate(st)
        b = run(f, 150, 100)
        f.fmu.freeFMUstate(st)
    assert a == b


def test_serialized_state_moves_to_another_instance(model):
    """Everything internal is in the FMU state: a fresh instance with another history
    that deserialises it steps exactly like the original."""
    _, fmu = model
    with FmuInstance(fmu, "src") as f, FmuInstance(fmu, "dst") as g:
        run(f, 0, 150)
        run(g, 0, 77, scale=-0.4)
        st = f.fmu.getFMUstate()
        blob = f.fmu.serializeFMUstate(st)
        f.fmu.freeFMUstate(st)
        st2 = g.fmu.deSerializeFMUstate(blob)
        g.fmu.setFMUstate(st2)
        g.fmu.freeFMUstate(st2)
        assert run(g, 150, 100) == run(f, 150, 100)


def test_many_instances_stay_independent(model):
    name, fmu = model
    scales = (1.0, -0.5, 0.3, 0.8, -1.1)
    alone = []
    for i, s in enumerate(scales):
        with FmuInstance(fmu, f"alone{i}") as f:
            alone.append(run(f, 0, 200, s))
    inst = [FmuInstance(fmu, f"many{i}") for i in range(len(scales))]
    try:
        together = [[] for _ in scales]
        for k in range(200):  # interleaved step by step
            for i, (f, s) in enumerate(zip(inst, scales, strict=True)):
                together[i] += run(f, k, 1, s)
    finally:
        for f in inst:
            f.free()
    assert together == alone
    if name != "ScanReference":  # the reference has no inputs: its runs are equal anyway
        assert alone[0] != alone[1]


RSS_SCRIPT = textwrap.dedent("""
    import gc, os, sys
    from fmpy.fmi2 import FMU2Slave
    from nanopos.cosim.fmi_host import extracted

    def rss_mb():
        with open("/proc/self/statm") as fh:
            return int(fh.read().split()[1]) * 4096 / 2**20

    path, n, every = sys.argv[1], int(sys.argv[2]), int(sys.argv[3])
    md, unzip = extracted(path)

    def cycle(i):
        f = FMU2Slave(guid=md.guid, unzipDirectory=unzip, instanceName=f"c{i}",
                      modelIdentifier=md.coSimulation.modelIdentifier)
        f.instantiate()
        if i % every == 0:  # every few cycles a full life: initialise (core built) and step
            f.setupExperiment(startTime=0.0)
            f.enterInitializationMode()
            f.exitInitializationMode()
            for k in range(3):
                f.doStep(k * 5e-5, 5e-5)
            f.terminate()
        f.fmi2FreeInstance(f.component)  # the library stays loaded (see nanopos.cosim.fmi_host)

    for i in range(20):  # warm-up: imports, first allocations
        cycle(i)
    gc.collect()
    before = rss_mb()
    for i in range(n):
        cycle(i)
    gc.collect()
    after = rss_mb()
    print(f"RSS {before:.1f} MB -> {after:.1f} MB after {n} instantiate/free cycles "
          f"({n // every} initialised and stepped): growth {after - before:.2f} MB", flush=True)
    # pythonfmu 0.7.0 binaries destroy their global state twice in the exit handlers
    # (about one exit in ten aborts, after the work is done): see docs/drop-in.md
    os._exit(0)
""")


def test_500_instantiate_free_cycles_do_not_grow_memory(model, tmp_path):
    name, fmu = model
    script = tmp_path / "rss.py"
    script.write_text(RSS_SCRIPT)
    out = subprocess.run(
        [sys.executable, str(script), str(fmu), "500", "10"], capture_output=True, text=True, timeout=300
    )
    assert out.returncode == 0, out.stderr[-3000:]
    line = [x for x in out.stdout.splitlines() if x.startswith("RSS")][-1]
    print(f"\n{name}: {line}")
    growth = float(line.rsplit("growth", 1)[1].split()[0])
    # the brief's bound: 50 MB over 500 cycles (100 kB per instance would already be a leak
    # worth fixing; a Python object graph per instance is a few kB)
    assert growth < 50.0
