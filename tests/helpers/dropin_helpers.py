"""Helpers of the drop-in tests: a reference Jacobi loop, runs of the closed loop
under independent FMI importers (libcosim via libcosimpy, ecos via ecospy,
fmpy's SSP runner) and a subprocess wrapper, so that an importer that crashes
fails a test instead of killing pytest.

Run as a script (``python tests/helpers/dropin_helpers.py FUNC ARGS.pkl OUT.npy``) it
calls ``FUNC(**args)`` and saves the returned array: that is how the tests
start importer runs in a fresh process.

Every runner returns an array of shape ``(n_steps, len(record))``: row k holds
the recorded variables after the k-th communication step, i.e. at
``t_{k+1} = (k + 1) * h``.
"""

from __future__ import annotations

import ctypes
import os
import pickle
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]


def _split(name: str) -> tuple[str, str]:
    inst, var = name.split(".", 1)
    return inst, var


def _md_vars(path):
    from fmpy import read_model_description

    return {v.name: v for v in read_model_description(str(path)).modelVariables}


# ---- the reference: a small Jacobi loop over nanopos.cosim.fmi_host.FmuInstance -----------------
def jacobi_loop(
    components: dict, connections, n_steps: int, h: float, record, first_inputs: str = "outputs"
) -> np.ndarray:
    """Jacobi coupling: at every step all inputs are set from the outputs at t_k, then
    every FMU steps.  ``first_inputs="zero"`` gives the first step zero inputs instead
    of the outputs at t_0 (what fmpy's ``simulate_ssp`` does)."""
    from nanopos.cosim.fmi_host import FmuInstance

    inst = {}
    try:
        for name, (path, params) in components.items():
            inst[name] = FmuInstance(path, name, params)
        rows = np.empty((n_steps, len(record)))
        for k in range(n_steps):
            vals = [inst[a].get(v) for a, v in (_split(o) for o, _ in connections)]
            if k == 0 and first_inputs == "zero":
                vals = [0.0] * len(vals)
            for (_, i), val in zip(connections, vals, strict=True):
                b, v = _split(i)
                inst[b].set(v, val)
            t = k * h
            for f in inst.values():
                f.do_step(t, h)
            rows[k] = [inst[a].get(v) for a, v in (_split(r) for r in record)]
        return rows
    finally:
        for f in inst.values():
            f.free()


# ---- libcosim (Open Simulation Platform) through libcosimpy ------------------------------
def run_libcosim(components: dict, connections, n_steps: int, h: float, record) -> np.ndarray:
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level
    from libcosimpy.CosimSlave import CosimLocalSlave

    log_output_level(CosimLogLevel.WARNING)
    step_ns = round(h * 1e9)
    assert abs(step_ns * 1e-9 - h) < 1e-15, "libcosim's time unit is 1 ns"
    ex = CosimExecution.from_step_size(step_ns)
    idx, mvars = {}, {}
    for name, (path, params) in components.items():
        idx[name] = ex.add_local_slave(CosimLocalSlave(fmu_path=str(path), instance_name=name))
        if idx[name] < 0:
            raise RuntimeError(f"libcosim could not load {path}")
        mvars[name] = _md_vars(path)
        for k, val in params.items():
            v = mvars[name][k]
            setter = {
                "Real": ex.real_initial_value,
                "Integer": ex.integer_initial_value,
                "Boolean": ex.boolean_initial_value,
            }[v.type]
            if not setter(
                idx[name],
                v.valueReference,
                type(0.0 if v.type == "Real" else 0 if v.type == "Integer" else True)(val),
            ):
                raise RuntimeError(f"libcosim refused {name}.{k} = {val!r}")
    for o, i in connections:
        (a, va), (b, vb) = _split(o), _split(i)
        rc = ex.connect_real_variables(
            idx[a], mvars[a][va].valueReference, idx[b], mvars[b][vb].valueReference
        )
        if rc != 0:
            raise RuntimeError(f"libcosim could not connect {o} -> {i}")
    return _libcosim_record(ex, idx, mvars, n_steps, record)


def _ecos_record(sim, n_steps: int, record) -> np.ndarray:
    """Step an initialised ecos simulation n_steps times, recording ``record``; terminate."""
    ids = [r.replace(".", "::", 1) for r in record]
    rows = np.empty((n_steps, len(record)))
    for k in range(n_steps):
        sim.step()
        rows[k] = [sim.get_real(i) for i in ids]
    sim.terminate()
    return rows


def _libcosim_record(ex, idx, mvars, n_steps: int, record) -> np.ndarray:
    """Step a prepared libcosim execution n_steps times, recording ``record`` each step."""
    from libcosimpy.CosimObserver import CosimObserver

    pin_fmu_libraries()
    obs = CosimObserver.create_last_value()
    ex.add_observer(obs)
    rec = [(idx[a], mvars[a][v].valueReference) for a, v in (_split(r) for r in record)]
    rows = np.empty((n_steps, len(record)))
    for k in range(n_steps):
        if not ex.step():
            raise RuntimeError(f"libcosim step {k} failed: {ex.status()}")
        rows[k] = [obs.last_real_values(s, [vr])[0] for s, vr in rec]
    return rows


def pin_fmu_libraries() -> list[str]:
    """Keep every loaded FMU binary in memory for the life of the process (glibc
    RTLD_NODELETE on the already-loaded library): libcosim and ecos unload an FMU's
    library when they free it, and a pythonfmu binary must not be unloaded while the
    Python objects it created live (see docs/drop-in.md)."""
    import re

    libs = sorted(set(re.findall(r"(/\S+/binaries/linux64/\S+\.so)", Path("/proc/self/maps").read_text())))
    for lib in libs:
        ctypes.CDLL(lib, mode=0x4 | 0x1000 | 0x1)  # RTLD_NOLOAD | RTLD_NODELETE | RTLD_LAZY
    return libs


# ---- ecos (Equinor) through ecospy ---------------------------------------------------------
def preload_tbb() -> None:
    """ecos' library needs libtbb.so.12; the PyPI package ``tbb`` puts it in <prefix>/lib,
    which is not on the loader's path: load it first, globally."""
    for d in (Path(sys.prefix) / "lib", Path(sys.base_prefix) / "lib"):
        lib = d / "libtbb.so.12"
        if lib.exists():
            ctypes.CDLL(str(lib), mode=ctypes.RTLD_GLOBAL)
            return


def run_ecos(components: dict, connections, n_steps: int, h: float, record) -> np.ndarray:
    preload_tbb()
    from ecospy import EcosSimulation, EcosSimulationStructure

    ss = EcosSimulationStructure()
    params = {}
    for name, (path, p) in components.items():
        ss.add_model(name, str(path))
        mvars = _md_vars(path)
        for k, val in p.items():
            t = mvars[k].type
            params[f"{name}::{k}"] = float(val) if t == "Real" else int(val) if t == "Integer" else bool(val)
    for o, i in connections:
        ss.make_real_connection(o.replace(".", "::", 1), i.replace(".", "::", 1))
    if params:
        ss.add_parameter_set("nanopos", params)
    sim = EcosSimulation(structure=ss, step_size=h)
    pin_fmu_libraries()
    try:
        if not sim.init(parameter_set="nanopos" if params else None):
            raise RuntimeError("ecos: init failed")
        return _ecos_record(sim, n_steps, record)
    finally:
        sim.free()
        ss.free()


# ---- fmpy's SSP runner ---------------------------------------------------------------------
def ssp_parameter_set(ssp_path, name: str | None = None):
    """The parameter values bound in the SSD for the set ``name`` (default: the first set
    of each component, the package's default), qualified by component ("ctrl.kp"), as the
    ``parameter_set`` that ``fmpy.ssp.simulation.simulate_ssp`` applies (it reads the
    SSD's bindings but does not apply them itself)."""
    from fmpy.ssp.ssd import Parameter, ParameterSet, read_ssd

    from nanopos.cosim.ssp import parameter_sets_of

    sets = parameter_sets_of(ssp_path)
    name = name if name is not None else next(iter(sets))
    if name not in sets:
        raise KeyError(f"{ssp_path}: no parameter set {name!r} (has {list(sets)})")
    ssd = read_ssd(str(ssp_path))
    types = {}
    for comp in ssd.system.elements:
        for b in comp.parameterBindings:
            for pv in b.parameterValues:
                for p in pv.parameters:
                    types[(comp.name, p.name)] = p.type
    ps = ParameterSet(name=name)
    for comp, values in sets[name].items():
        for pname, value in values.items():
            typ = types[(comp, pname)]
            if typ == "Boolean":
                # simulate_ssp sets a Boolean to (value != 0.0): pass a number
                value = 1.0 if str(value).lower() in ("true", "1") else 0.0
            ps.parameters.append(Parameter(name=f"{comp}.{pname}", type=typ, value=value))
    return ps


def run_fmpy_ssp(ssp_path, n_steps: int, h: float, record, parameter_set: str | None = None) -> np.ndarray:
    from fmpy.ssp.simulation import simulate_ssp

    # simulate_ssp accumulates time (t += h) and steps while t < stop: stop half a step
    # past the last wanted communication point gives exactly n_steps steps
    res = simulate_ssp(
        str(ssp_path),
        start_time=0.0,
        stop_time=(n_steps - 0.5) * h,
        step_size=h,
        parameter_set=ssp_parameter_set(ssp_path, parameter_set),
    )
    if len(res) != n_steps:
        raise RuntimeError(f"simulate_ssp made {len(res)} steps, wanted {n_steps}")
    return np.column_stack([res[r] for r in record])


# ---- SSP packages run by libcosim and ecos (their own SSP loaders) ------------------------
def _ssp_fmu_vars(ssp_path) -> dict:
    """instance -> {variable name -> ScalarVariable} of the FMUs inside an SSP."""
    import zipfile

    from fmpy import read_model_description
    from fmpy.ssp.ssd import read_ssd

    out = {}
    ssd = read_ssd(str(ssp_path))
    with zipfile.ZipFile(ssp_path) as zf, tempfile.TemporaryDirectory() as tmp:
        for comp in ssd.system.elements:
            p = zf.extract(comp.source, tmp)
            out[comp.name] = {v.name: v for v in read_model_description(p).modelVariables}
    return out


def run_libcosim_ssp(ssp_path, n_steps: int, h: float, record) -> np.ndarray:
    from libcosimpy.CosimExecution import CosimExecution
    from libcosimpy.CosimLogging import CosimLogLevel, log_output_level

    log_output_level(CosimLogLevel.WARNING)
    mvars = _ssp_fmu_vars(ssp_path)
    ex = CosimExecution.from_ssp_file(str(ssp_path), step_size=round(h * 1e9))
    idx = {s.name.decode(): s.index for s in ex.slave_infos()}
    return _libcosim_record(ex, idx, mvars, n_steps, record)


def run_ecos_ssp(ssp_path, n_steps: int, h: float, record, parameter_set: str | None = None) -> np.ndarray:
    preload_tbb()
    from ecospy import EcosSimulation

    from nanopos.cosim.ssp import parameter_sets_of

    name = parameter_set if parameter_set is not None else next(iter(parameter_sets_of(ssp_path)))
    sim = EcosSimulation(ssp_path=str(ssp_path), step_size=h)
    pin_fmu_libraries()
    try:
        # ecos applies a component's inline parameter values only when their set is named
        # at init (default here: the package's first set, which libcosim applies unasked)
        if not sim.init(parameter_set=name):
            raise RuntimeError("ecos: init failed")
        return _ecos_record(sim, n_steps, record)
    finally:
        sim.free()


# ---- a fresh process per importer run --------------------------------------------------------
def in_subprocess(func: str, timeout: float = 300, **kwargs) -> np.ndarray:
    with tempfile.TemporaryDirectory(prefix="nanopos_dropin_") as tmp:
        args = Path(tmp) / "args.pkl"
        out = Path(tmp) / "out.npy"
        args.write_bytes(pickle.dumps(kwargs))
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join([str(HERE), str(ROOT / "src"), env.get("PYTHONPATH", "")])
        p = subprocess.run(
            [sys.executable, str(Path(__file__).resolve()), func, str(args), str(out)],
            capture_output=True,
            text=True,
            timeout=timeout,
            env=env,
        )
        if p.returncode != 0 or not out.exists():
            raise RuntimeError(
                f"{func} in a subprocess: exit code {p.returncode}\n"
                f"stdout: {p.stdout[-3000:]}\nstderr: {p.stderr[-3000:]}"
            )
        return np.load(out)


def main(argv=None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    func, args, out = argv
    kwargs = pickle.loads(Path(args).read_bytes())
    result = globals()[func](**kwargs)
    np.save(out, np.asarray(result))
    sys.stdout.flush()
    sys.stderr.flush()
    # pythonfmu 0.7.0's binary destroys its global interpreter state twice at process
    # exit (a C++ static destructor, then its destructor function finalizePythonInterpreter
    # reads the freed block): about one exit in ten aborts with a corrupted heap, after
    # all the work is done.  Leave without exit handlers (docs/drop-in.md).
    os._exit(0)


if __name__ == "__main__":
    sys.exit(main())
