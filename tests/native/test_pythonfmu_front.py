"""The project's front in every pythonfmu FMU (fmus/native/front/pythonfmu_front.c,
fmus/native/pythonfmu_front.py; docs/drop-in.md, "What the modelDescriptions promise").

pythonfmu 0.7.0's binary accepts any GUID.  The build renames it to
``<model>.pythonfmu<suffix>`` and ships the front under the model identifier on linux64 and
win64: a NULL or wrong GUID is refused at fmi2Instantiate (NULL, an fmi2Error message naming
both GUIDs) before any Python runs; a right one is forwarded, as is every other call (the rest
of the test suite runs every pythonfmu FMU through it).  The win64 front runs under wine
from a cross-compiled C host (no Windows Python there: a right GUID gets as far as loading
pythonfmu's DLL, and says why that fails).
"""

from __future__ import annotations

import ctypes
import re
import shutil
import subprocess
import zipfile
from pathlib import Path

import build_fmus
import pytest
from fmpy import extract, read_model_description
from fmpy.fmi2 import FMU2Slave
from test_platforms import build_native, fmi2_functions, wine  # noqa: F401 (wine: the fixture, shared)

pytestmark = pytest.mark.fmu
PROBE = Path(__file__).resolve().parent / "c_host" / "front_probe.c"
MODELS = [build_fmus.model_name(s) for s in build_fmus.fmu_scripts()]
WRONG = "{00000000-0000-0000-0000-000000000000}"
PLATFORMS = {"linux64": ".so", "win64": ".dll"}  # what pythonfmu 0.7.0 ships binaries for


def members(fmu: Path) -> set[str]:
    with zipfile.ZipFile(fmu) as z:
        return set(z.namelist())


@pytest.fixture(scope="module")
def unzipped(fmu_dir, tmp_path_factory):
    return {m: Path(extract(str(fmu_dir / f"{m}.fmu"), str(tmp_path_factory.mktemp(m)))) for m in MODELS}


@pytest.mark.parametrize("model", MODELS)
def test_every_platform_has_the_front_before_pythonfmus_binary(fmu_dir, model):
    names = members(fmu_dir / f"{model}.fmu")
    for plat, suffix in PLATFORMS.items():
        assert f"binaries/{plat}/{model}{suffix}" in names
        assert f"binaries/{plat}/{model}.pythonfmu{suffix}" in names, f"{plat}: no front built"


@pytest.mark.parametrize("model", MODELS)
def test_the_linux64_front_exports_the_fmi2_functions_only_and_needs_glibc_2_17(unzipped, model):
    so = unzipped[model] / "binaries" / "linux64" / f"{model}.so"
    out = subprocess.run(["nm", "-D", "--defined-only", str(so)], capture_output=True, text=True, check=True)
    assert {line.split()[-1] for line in out.stdout.splitlines() if line.strip()} == fmi2_functions()
    assert max(build_native.glibc_versions(so)) <= (2, 17)
    back = unzipped[model] / "binaries" / "linux64" / f"{model}.pythonfmu.so"
    syms = subprocess.run(["nm", "-D", "--defined-only", str(back)], capture_output=True, text=True).stdout
    assert "finalizePythonInterpreter" in syms  # pythonfmu's binary, renamed, not a copy of the front


def test_the_win64_front_exports_exactly_the_fmi2_functions(unzipped):
    dll = unzipped["PidController"] / "binaries" / "win64" / "PidController.dll"
    out = subprocess.run(["objdump", "-p", str(dll)], capture_output=True, text=True, check=True).stdout
    table = out[out.index("[Ordinal/Name Pointer] Table") :]
    assert set(re.findall(r"^\s*\[\s*\d+\]\s+(\S+)", table, re.M)) == fmi2_functions()


def slave(unzipped, model, guid, name="front"):
    md = read_model_description(str(unzipped[model] / "modelDescription.xml"))
    return md, FMU2Slave(
        guid=guid,
        unzipDirectory=str(unzipped[model]),
        modelIdentifier=md.coSimulation.modelIdentifier,
        instanceName=name,
    )


@pytest.mark.parametrize("model", MODELS)
def test_a_wrong_guid_is_refused_with_a_message_naming_both(unzipped, model, capfd):
    md, s = slave(unzipped, model, WRONG)
    with pytest.raises(Exception, match="Failed to instantiate"):
        s.instantiate()
    err = capfd.readouterr()
    text = err.out + err.err
    assert f"fmi2Instantiate: GUID {WRONG} does not match {model}'s {md.guid}" in text
    # the right one, in the same process afterwards, instantiates and steps
    _, ok = slave(unzipped, model, md.guid, name="right")
    ok.instantiate()
    ok.setupExperiment(startTime=0.0)
    ok.enterInitializationMode()
    ok.exitInitializationMode()
    ok.doStep(0.0, 5e-5)  # fmpy raises on a status other than OK or warning
    ok.terminate()
    ok.freeInstance()


def test_a_null_guid_and_calls_before_any_instance_are_errors_not_crashes(unzipped, capfd):
    """Through ctypes on a fresh copy of the library (the front of this process's PID is loaded
    already): doStep on no instance answers fmi2Error (3) before anything was loaded."""
    from fmpy.fmi2 import fmi2CallbackFunctions, fmi2CallbackLoggerTYPE

    messages = []

    @fmi2CallbackLoggerTYPE
    def logger(env, name, status, category, message):
        messages.append((status, message.decode()))

    d = unzipped["ScanReference"] / "binaries" / "linux64"
    copy = d / "ScanReferenceCopy.so"
    shutil.copyfile(d / "ScanReference.so", copy)
    lib = ctypes.CDLL(str(copy))
    lib.fmi2DoStep.argtypes = (ctypes.c_void_p, ctypes.c_double, ctypes.c_double, ctypes.c_int)
    assert lib.fmi2DoStep(None, 0.0, 5e-5, 1) == 3
    lib.fmi2FreeInstance.argtypes = (ctypes.c_void_p,)
    lib.fmi2FreeInstance(None)
    lib.fmi2GetVersion.restype = ctypes.c_char_p
    assert lib.fmi2GetVersion() == b"2.0"
    cb = fmi2CallbackFunctions()
    cb.logger = logger
    lib.fmi2Instantiate.restype = ctypes.c_void_p
    lib.fmi2Instantiate.argtypes = (
        ctypes.c_char_p,
        ctypes.c_int,
        ctypes.c_char_p,
        ctypes.c_char_p,
        ctypes.POINTER(fmi2CallbackFunctions),
        ctypes.c_int,
        ctypes.c_int,
    )
    uri = (unzipped["ScanReference"] / "resources").as_uri().encode()
    assert lib.fmi2Instantiate(b"r", 1, None, uri, ctypes.byref(cb), 0, 0) is None
    assert messages and messages[-1][0] == 3 and messages[-1][1].startswith("fmi2Instantiate: GUID NULL")


def test_a_missing_pythonfmu_binary_is_an_error_naming_it(unzipped, tmp_path):
    """The front without pythonfmu's binary beside it: fmi2Instantiate answers NULL with the
    loader's reason; no crash (a copy of the FMU, in a C host: this process keeps the
    libraries it loaded)."""
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("no gcc: the probe cannot be compiled")
    exe = tmp_path / "front_probe"
    subprocess.run(
        [gcc, "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-o", str(exe), str(PROBE), "-ldl"],
        check=True,
    )
    d = tmp_path / "PidController"
    shutil.copytree(unzipped["PidController"], d)
    (d / "binaries" / "linux64" / "PidController.pythonfmu.so").unlink()
    guid = read_model_description(str(d / "modelDescription.xml")).guid
    out = subprocess.run(
        [str(exe), str(d / "binaries" / "linux64" / "PidController.so"), guid, (d / "resources").as_uri()],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr
    assert "doStep before instantiate 3" in out.stdout
    assert "log 3 fmi2Instantiate: cannot load pythonfmu's binary " in out.stdout
    assert "PidController.pythonfmu.so" in out.stdout
    assert out.stdout.rstrip().endswith("instance NULL")


@pytest.fixture(scope="module")
def windows_probe(tmp_path_factory):
    zig = build_native.zig_cc()
    if zig is None:
        pytest.fail("the ziglang wheel (a dependency) is not installed: no Windows host")
    exe = tmp_path_factory.mktemp("front_probe_win") / "front_probe.exe"
    subprocess.run(
        [*zig, "-target", "x86_64-windows-gnu", "-std=c99", "-O2", "-Wall", "-Wextra", "-Werror", "-s"]
        + ["-o", str(exe), str(PROBE)],
        check=True,
    )
    return exe


def test_the_win64_front_under_wine_refuses_a_wrong_guid_and_forwards_a_right_one(
    windows_probe,
    wine,  # noqa: F811 (the fixture imported above)
    unzipped,
):
    exe, env, _prefix = wine
    d = unzipped["PidController"]
    dll = d / "binaries" / "win64" / "PidController.dll"
    guid = read_model_description(str(d / "modelDescription.xml")).guid

    def probe(g):
        out = subprocess.run(
            [exe, str(windows_probe), str(dll), g, (d / "resources").as_uri()],
            capture_output=True,
            text=True,
            env=env,
            timeout=300,
        )
        assert out.returncode == 0, out.stdout + out.stderr
        return out.stdout.replace("\r\n", "\n")

    wrong = probe(WRONG)
    assert "version 2.0\nplatform default\ndoStep before instantiate 3\n" in wrong
    assert (
        f"log 3 fmi2Instantiate: GUID {WRONG} does not match PidController's {guid}\ninstance NULL" in wrong
    )
    right = probe(guid)
    # the GUID passed: the front loads pythonfmu's DLL, which needs a Windows Python (none here)
    assert (
        "log 3 fmi2Instantiate: cannot load pythonfmu's binary PidController.pythonfmu.dll beside it" in right
    )
    assert "does not match" not in right and right.rstrip().endswith("instance NULL")
