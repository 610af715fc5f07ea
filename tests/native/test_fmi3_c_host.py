"""A plain C FMI 3.0 host (tests/native/c_host/fmi3_loop.c) under AddressSanitizer (leaks
included: FMI 3.0 has no memory callbacks to count with) and UndefinedBehaviorSanitizer,
with an empty environment: the FMI 3.0 twins built from their shipped ``sources/`` with
the sanitizers answer every forbidden call and bad argument with an error status, run
the closed loop with an FMU state round trip halfway, and give the FMI 2.0 twins' loop
bit for bit (the rows of the same loop through the -O2 FMI 2.0 binaries).
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "tests"))
sys.path.insert(0, str(ROOT / "tests" / "helpers"))

import native_helpers as nh  # noqa: E402
from fmi3_raw import Fmi3Lib  # noqa: E402
from san_build import build_host, build_sanitized  # noqa: E402

pytestmark = pytest.mark.fmu
C_HOST = ROOT / "tests" / "native" / "c_host" / "fmi3_loop.c"
LOOP_VRS = [
    ("ref", "y_ref"),
    ("ref", "dy_ref"),
    ("ctrl", "y_ref"),
    ("ctrl", "dy_ref"),
    ("ctrl", "y_s"),
    ("ctrl", "u"),
    ("plant", "u"),
    ("plant", "y_s"),
    ("plant", "y"),
]
H = 5e-5


def fmi3_fmu(model: str) -> Path:
    nh.native_fmu(model)
    return ROOT / "build" / "fmus" / "fmi3" / f"{model}.fmu"


@pytest.fixture(scope="module")
def san_host(tmp_path_factory):
    if shutil.which("gcc") is None:
        pytest.skip("no gcc")
    tmp = tmp_path_factory.mktemp("fmi3_c_host")
    exe = tmp / "fmi3_loop"
    build_host(C_HOST, exe)
    libs = {}
    for model in ("ScanReference", "GfntsmcController", "PiezoAxis"):
        libs[model] = build_sanitized(fmi3_fmu(model), tmp)  # its sources/ under ASan+UBSan
    return exe, libs


def fmi2_loop(models: dict, n: int, h: float = H) -> list[list[float]]:
    """The host's loop (same order and calls) on the FMI 2.0 twins' -O2 binaries."""
    inst = {}
    for k, m in models.items():
        r = nh.Raw(nh.NativeLib(nh.native_fmu(m)))
        r.start()
        inst[k] = r
    rows = []
    for k in range(n):
        t = k * h
        _, (y_ref, dy_ref) = inst["ref"].get_real("y_ref", "dy_ref")
        _, (y_s,) = inst["plant"].get_real("y_s")
        c = inst["ctrl"]
        assert c.set_real(y_ref=y_ref, dy_ref=dy_ref, y_s=y_s) == nh.OK
        assert c.DoStep(t, h, 1) == nh.OK
        _, (u,) = c.get_real("u")
        assert inst["plant"].set_real(u=u) == nh.OK and inst["plant"].DoStep(t, h, 1) == nh.OK
        _, (y,) = inst["plant"].get_real("y")
        assert inst["ref"].DoStep(t, h, 1) == nh.OK
        rows.append([t, y_ref, u, y])
    for r in inst.values():
        r.free()
    return rows


@pytest.mark.parametrize("controller", ["GfntsmcController"])  # the paper's controller, its largest C
def test_fmi3_c_host_under_sanitizers_gives_the_fmi2_loop(san_host, controller):
    exe, libs = san_host
    models = {"ref": "ScanReference", "ctrl": controller, "plant": "PiezoAxis"}
    tokens = {k: Fmi3Lib(fmi3_fmu(m)).token for k, m in models.items()}
    vrs = ",".join(str(Fmi3Lib(fmi3_fmu(models[k])).vr(name)) for k, name in LOOP_VRS)
    n = 400
    r = subprocess.run(
        [
            "env",
            "-i",
            "ASAN_OPTIONS=detect_leaks=1",
            str(exe),
            str(n),
            repr(H),
            str(libs["ScanReference"]),
            tokens["ref"],
            str(libs[controller]),
            tokens["ctrl"],
            str(libs["PiezoAxis"]),
            tokens["plant"],
            vrs,
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 0, r.stderr[-4000:]
    assert "runtime error" not in r.stderr and "Sanitizer" not in r.stderr
    rows = [[float(x) for x in line.split()] for line in r.stdout.splitlines()]
    assert len(rows) == n
    # the instrumented build computes the same IEEE operations (ISO C mode, no contraction)
    assert rows == fmi2_loop(models, n)
    assert max(abs(row[3]) for row in rows) > 1.0  # the plant did move
