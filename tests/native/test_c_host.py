"""A non-Python host: tests/native/c_host/pid_loop.c, compiled here with gcc, dlopens the FMU
binaries of extracted FMUs and runs reference -> PID -> plant through the FMI 2.0 C
API in Gauss-Seidel order; its final position must equal our master's (same order).

What such a host must provide (docs/drop-in.md), each checked below: libpython loaded
with RTLD_GLOBAL before the FMU binaries, PYTHONHOME (the stdlib) and PYTHONPATH
(numpy, scipy) of the Python the FMUs are run with.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import zipfile
from pathlib import Path

import pytest

from nanopos.cosim.ssp import H, closed_loop

pytestmark = pytest.mark.fmu
SRC = Path(__file__).resolve().parent / "c_host" / "pid_loop.c"
N = 2000  # 0.1 s at 20 kHz
LOOP = ("ScanReference", "PidController", "PiezoAxis")


def libpython() -> Path | None:
    name = sysconfig.get_config_var("INSTSONAME") or sysconfig.get_config_var("LDLIBRARY")
    for d in (sysconfig.get_config_var("LIBDIR"), Path(sys.base_prefix) / "lib"):
        if d and name and (Path(d) / name).exists():
            return Path(d) / name
    return None


def host_env() -> dict:
    """The recipe of docs/drop-in.md and nothing else: no virtualenv on PATH (without
    PYTHONHOME the embedded interpreter would take its prefix from whatever python3 is
    first on PATH), PYTHONHOME = the base installation, PYTHONPATH = its site-packages."""
    env = {k: v for k, v in os.environ.items() if not k.startswith("PYTHON") and k != "VIRTUAL_ENV"}
    env["PATH"] = "/usr/bin:/bin"
    env["PYTHONHOME"] = sys.base_prefix
    paths = sysconfig.get_paths()
    env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys([paths["purelib"], paths["platlib"]]))
    return env


@pytest.fixture(scope="module")
def host(tmp_path_factory, fmu_dir):
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("no gcc on this machine: the C host cannot be compiled")
    lib = libpython()
    if lib is None:
        pytest.skip(
            "this Python has no shared libpython (built without --enable-shared): "
            "pythonfmu FMUs cannot be hosted outside a Python process with it"
        )
    tmp = tmp_path_factory.mktemp("c_host")
    exe = tmp / "pid_loop"
    out = subprocess.run(
        [gcc, "-O2", "-Wall", "-Wextra", "-Werror", "-o", str(exe), str(SRC), "-ldl"],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr
    dirs = []
    for m in LOOP:
        d = tmp / m
        with zipfile.ZipFile(fmu_dir / f"{m}.fmu") as zf:
            zf.extractall(d)
        dirs.append(str(d))
    return exe, lib, dirs


def run_host(host, n=N, lib=None, env=None):
    exe, default_lib, dirs = host
    return subprocess.run(
        [str(exe), str(lib or default_lib), str(n), repr(H), *dirs],
        capture_output=True,
        text=True,
        timeout=300,
        env=env or host_env(),
    )


def test_c_host_runs_the_pid_loop_like_our_master(host, fmu_dir):
    from nanopos.cosim.master import cosimulate

    out = run_host(host)
    assert out.returncode == 0, out.stdout + out.stderr
    vals = dict(line.split() for line in out.stdout.splitlines())
    assert int(vals["steps"]) == N
    y_c = float(vals["y_final"])
    comps, conns = closed_loop(fmu_dir, "PidController")
    res = cosimulate(
        comps, conns, 0.0, N * H, H, ["plant.y"], coupling="gauss-seidel", order=["ref", "ctrl", "plant"]
    )
    y_m = float(res["plant.y"][-1])
    print(
        f"\nC host y(0.1 s) = {y_c!r} um, our master (Gauss-Seidel) {y_m!r} um, "
        f"difference {abs(y_c - y_m):.1e} um; max|y| {vals['max_abs_y']} um"
    )
    assert float(vals["max_abs_y"]) > 5.0  # it tracked the +/-10 um triangle
    # the same FMI calls with the same numbers in the same order: bit for bit, and in
    # any case within the picometre asked of every importer
    assert abs(y_c - y_m) <= 1e-9


def test_without_global_libpython_the_binary_does_not_load(host):
    """The FMU binary leaves the Py* symbols undefined (no DT_NEEDED on libpython)."""
    out = run_host(host, n=5, lib="-")
    assert out.returncode == 2, out.stdout + out.stderr
    assert "undefined symbol: _Py" in out.stderr or "undefined symbol: Py" in out.stderr, out.stderr
