"""The native FMUs on every platform they ship for (fmus/native/build_native.py, PLATFORMS;
docs/drop-in.md, "Platforms"):

* linux64: no glibc symbol version newer than 2.17 (``objdump -T``);
* win64: the DLL exports exactly the fmi2 functions and needs only the Windows system
  libraries; tests/native/c_host/native_loop.c, cross-compiled for Windows, runs every FMU under
  wine and prints what the Linux host prints with the linux64 binaries, bit for bit (the
  FMUs compute exp, log, pow, sin, ... themselves: common/detmath.c);
* darwin64: a universal Mach-O library (x86_64 + arm64) exporting exactly the fmi2
  functions: built and inspected here, never run (no macOS);
* the shipped sources: built with plain ``cc -shared -fPIC`` (no flag of ours), every
  library exports the fmi2 functions only, and three such FMUs loaded with RTLD_GLOBAL
  in one C host run the loop exactly as the shipped binaries do.

Wine is installed by .ci/run; outside CI a machine without it skips the wine test (in CI,
``CI=true``, a missing wine fails it).
"""

from __future__ import annotations

import os
import re
import shutil
import struct
import subprocess
import sys
import zipfile
from pathlib import Path
from xml.etree import ElementTree as ET

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "fmus" / "native"))
import build_native  # noqa: E402

pytestmark = pytest.mark.fmu
MODELS = build_native.models()
C_HOST = ROOT / "tests" / "native" / "c_host" / "native_loop.c"
FMI2_H = ROOT / "fmus" / "native" / "common" / "fmi2.h"
H = 5e-5
N = 2000  # 0.1 s at 20 kHz: every controller acts on a full scan period's start
CONTROLLERS = [m for m in MODELS if m.endswith("Controller")]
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
IN_CI = os.environ.get("CI", "").lower() == "true"


def fmi2_functions() -> set[str]:
    """The names fmi2.h declares with FMI2_EXPORT (the FMI 2.0 Co-Simulation API)."""
    return set(re.findall(r"FMI2_EXPORT[^;(]*?\b(fmi2\w+)\s*\(", FMI2_H.read_text()))


def test_fmi2_h_declares_the_34_functions_of_fmi2_co_simulation():
    assert len(fmi2_functions()) == 34


@pytest.fixture(scope="module")
def native(fmu_dir) -> Path:
    d = fmu_dir / "native"
    missing = [m for m in MODELS if not (d / f"{m}.fmu").exists()]
    assert not missing, f"not built: {missing} (python build_fmus.py says why)"
    return d


def extract(fmu: Path, dest: Path) -> Path:
    with zipfile.ZipFile(fmu) as z:
        z.extractall(dest)
    return dest


def require(tool: str) -> str:
    path = shutil.which(tool) or (build_native.find_lipo() if tool == "llvm-lipo" else None)
    if tool == "llvm-nm" and path is None:
        lipo = build_native.find_lipo()
        cand = Path(lipo).with_name("llvm-nm") if lipo else None
        path = str(cand) if cand and cand.exists() else None
    if path is None:
        if IN_CI:
            pytest.fail(f"{tool} is missing in CI (.ci/run installs it)")
        pytest.skip(f"{tool} is not installed")
    return path


# ---- what every platform's binary is -----------------------------------------------------
@pytest.mark.parametrize("model", MODELS)
def test_every_fmu_ships_linux64_win64_and_darwin64(native, model):
    """All three where their toolchains are installed (in CI they must be)."""
    missing = {p: why for p in build_native.PLATFORMS if (why := build_native.missing_toolchain(p))}
    assert not (IN_CI and missing), missing
    with zipfile.ZipFile(native / f"{model}.fmu") as z:
        binaries = sorted(n for n in z.namelist() if n.startswith("binaries/") and not n.endswith("/"))
    want = {
        "linux64": f"binaries/linux64/{model}.so",
        "win64": f"binaries/win64/{model}.dll",
        "darwin64": f"binaries/darwin64/{model}.dylib",
    }
    assert binaries == sorted(v for p, v in want.items() if p not in missing)


@pytest.mark.parametrize("model", MODELS)
def test_linux64_needs_glibc_2_17_at_most(native, model, tmp_path):
    """manylinux2014 / RHEL 7 and every later Linux: no GLIBC_x.y above 2.17."""
    so = extract(native / f"{model}.fmu", tmp_path) / "binaries" / "linux64" / f"{model}.so"
    versions = build_native.glibc_versions(so)
    assert versions, "objdump -T found no GLIBC version at all (not a glibc library?)"
    assert max(versions) <= (2, 17), sorted(versions)


@pytest.mark.parametrize("model", MODELS)
def test_win64_dll_exports_exactly_the_fmi2_functions(native, model, tmp_path):
    dll = extract(native / f"{model}.fmu", tmp_path) / "binaries" / "win64" / f"{model}.dll"
    out = subprocess.run(["objdump", "-p", str(dll)], capture_output=True, text=True, check=True).stdout
    assert (
        "pei-x86-64" in out
        or "PE32+" in subprocess.run(["file", str(dll)], capture_output=True, text=True).stdout
    )
    table = out[out.index("[Ordinal/Name Pointer] Table") :]
    exported = set(re.findall(r"^\s*\[\s*\d+\]\s+(\S+)", table, re.M))
    assert exported == fmi2_functions()
    dlls = {d.lower() for d in re.findall(r"DLL Name:\s*(\S+)", out)}
    # the Windows kernel and the Universal C runtime (Windows 10 and later have it)
    assert dlls and all(d == "kernel32.dll" or d.startswith("api-ms-win-crt-") for d in dlls), dlls


MH_MAGIC_64, MH_DYLIB, FAT_MAGIC = 0xFEEDFACF, 6, 0xCAFEBABE
CPU = {0x01000007: "x86_64", 0x0100000C: "arm64"}


@pytest.mark.parametrize("model", MODELS)
def test_darwin64_is_a_universal_dylib_exporting_exactly_the_fmi2_functions(native, model, tmp_path):
    """Read from the bytes (fat header, each slice's Mach-O header), then the exports with
    llvm-nm.  Built, never run: no macOS here."""
    lib = extract(native / f"{model}.fmu", tmp_path) / "binaries" / "darwin64" / f"{model}.dylib"
    data = lib.read_bytes()
    magic, n = struct.unpack(">II", data[:8])
    assert magic == FAT_MAGIC and n == 2
    arches = []
    for i in range(n):
        cputype, _sub, offset, size, _align = struct.unpack(">iiIII", data[8 + 20 * i : 28 + 20 * i])
        mh_magic, mh_cpu, _s, filetype = struct.unpack("<IiiI", data[offset : offset + 16])
        assert mh_magic == MH_MAGIC_64 and mh_cpu == cputype and filetype == MH_DYLIB
        assert offset + size <= len(data)
        arches.append(CPU[cputype])
    assert sorted(arches) == ["arm64", "x86_64"]
    nm = require("llvm-nm")
    for arch in arches:
        out = subprocess.run(
            [nm, "-g", "--defined-only", f"--arch={arch}", str(lib)],
            capture_output=True,
            text=True,
            check=True,
        ).stdout
        names = {line.split()[-1] for line in out.splitlines() if line.strip()}
        # the two symbols ld64 defines in every dylib (the image's own header)
        names -= {"___dso_handle", "__mh_dylib_header"}
        assert names == {"_" + f for f in fmi2_functions()}, arch  # Mach-O C names carry "_"


# ---- the C host: linux64 natively, win64 under wine -----------------------------------------
def vr_map(fmu: Path) -> tuple[str, dict[str, int]]:
    with zipfile.ZipFile(fmu) as z:
        root = ET.fromstring(z.read("modelDescription.xml"))
    vrs = {v.get("name"): int(v.get("valueReference")) for v in root.iter("ScalarVariable")}
    return root.get("guid"), vrs


def loop_args(native: Path, controller: str, libs: dict[str, Path]) -> list[str]:
    models = {"ref": "ScanReference", "ctrl": controller, "plant": "PiezoAxis"}
    info = {k: vr_map(native / f"{m}.fmu") for k, m in models.items()}
    vrs = ",".join(str(info[k][1][name]) for k, name in LOOP_VRS)
    return [
        str(N),
        repr(H),
        str(libs["ref"]),
        info["ref"][0],
        str(libs["ctrl"]),
        info["ctrl"][0],
        str(libs["plant"]),
        info["plant"][0],
        vrs,
    ]


@pytest.fixture(scope="module")
def linux_host(tmp_path_factory):
    gcc = shutil.which("gcc")
    if gcc is None:
        pytest.skip("no gcc")
    exe = tmp_path_factory.mktemp("linux_host") / "native_loop"
    subprocess.run(
        [
            gcc,
            "-std=c99",
            "-D_POSIX_C_SOURCE=200809L",
            "-O2",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-o",
            str(exe),
            str(C_HOST),
            "-ldl",
            "-lm",
        ],
        check=True,
    )
    return exe


@pytest.fixture(scope="module")
def extracted(native, tmp_path_factory):
    d = tmp_path_factory.mktemp("fmus")
    return {m: extract(native / f"{m}.fmu", d / m) for m in MODELS}


def libs_of(extracted, controller, platform, suffix):
    return {
        k: extracted[m] / "binaries" / platform / f"{m}{suffix}"
        for k, m in (("ref", "ScanReference"), ("ctrl", controller), ("plant", "PiezoAxis"))
    }


def run_linux(linux_host, native, extracted, controller, env=None):
    libs = libs_of(extracted, controller, "linux64", ".so")
    r = subprocess.run(
        [str(linux_host), *loop_args(native, controller, libs)],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    return r.stdout


@pytest.fixture(scope="module")
def wine(tmp_path_factory):
    """(wine, environment): a private prefix, its wineserver kept for the module."""
    exe = shutil.which("wine64") or shutil.which("wine")
    if exe is None:
        if IN_CI:
            pytest.fail("wine is not installed in CI (.ci/run installs Debian's wine)")
        pytest.skip("wine is not installed (apt-get install wine): the win64 DLLs are not run")
    prefix = tmp_path_factory.mktemp("wineprefix")
    env = dict(os.environ, WINEPREFIX=str(prefix), WINEDEBUG="-all", WINEDLLOVERRIDES="mscoree,mshtml=")
    # the prefix and wine's services first, on no pipe of ours (they outlive the call)
    subprocess.run(
        [exe, "wineboot", "-i"],
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        timeout=600,
        check=False,
    )
    yield exe, env, prefix
    server = shutil.which("wineserver")
    if server:
        subprocess.run(
            [server, "-k"], env=env, check=False, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
        )


@pytest.fixture(scope="module")
def windows_host(tmp_path_factory):
    zig = build_native.zig_cc()
    if zig is None:
        pytest.fail("the ziglang wheel (a dependency) is not installed: no Windows host")
    exe = tmp_path_factory.mktemp("windows_host") / "native_loop.exe"
    subprocess.run(
        [
            *zig,
            "-target",
            "x86_64-windows-gnu",
            "-std=c99",
            "-O2",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-s",
            "-o",
            str(exe),
            str(C_HOST),
        ],
        check=True,
    )
    return exe


# The win64 DLLs under wine against linux64: bit for bit.  The arithmetic is the same
# (-ffp-contract=off, IEEE double with SSE2 everywhere) and the elementary functions are
# the FMUs' own (common/detmath.c: exp, log, log1p, pow, sin, cos, hypot), not the C
# runtimes' (wine's ucrtbase and glibc round some of them differently in the last bit,
# which made u differ by up to 4.2e-14 V before).


@pytest.mark.parametrize("controller", CONTROLLERS)
def test_win64_dlls_under_wine_match_linux64(wine, windows_host, linux_host, native, extracted, controller):
    """ScanReference -> controller -> PiezoAxis, with the host's refused calls and state
    round trip: every FMU of the project runs (the reference and the plant in every loop)."""
    wine_exe, env, prefix = wine
    libs = libs_of(extracted, controller, "win64", ".dll")
    out, err = prefix / f"{controller}.out", prefix / f"{controller}.err"
    with open(out, "wb") as fo, open(err, "wb") as fe:  # files, not pipes: wine's services keep them
        rc = subprocess.run(
            [wine_exe, str(windows_host), *loop_args(native, controller, libs)],
            stdin=subprocess.DEVNULL,
            stdout=fo,
            stderr=fe,
            timeout=600,
            env=env,
        ).returncode
    assert rc == 0, (out.read_text()[-2000:], err.read_text(errors="replace")[-3000:])
    windows = [[float(x) for x in row.split()] for row in out.read_text().splitlines()]
    linux = [
        [float(x) for x in row.split()]
        for row in run_linux(linux_host, native, extracted, controller).splitlines()
    ]
    assert len(linux) == len(windows) == N
    differ = [(k, rw, rl) for k, (rw, rl) in enumerate(zip(windows, linux, strict=True)) if rw != rl]
    assert not differ, f"{len(differ)} of {N} steps differ, the first: {differ[0]}"  # t y_ref u y
    assert max(abs(r[3]) for r in linux) > 1.0  # the plant moved


# ---- the shipped sources, built by someone else ----------------------------------------------
@pytest.fixture(scope="module")
def plain_builds(extracted, tmp_path_factory):
    """Every FMU built from its own sources/ as a tool does: ``cc -shared -fPIC`` and the
    listed <SourceFiles>, nothing of ours (no -fvisibility, no -O)."""
    cc = shutil.which("cc") or shutil.which("gcc")
    if cc is None:
        pytest.skip("no C compiler")
    out = {}
    d = tmp_path_factory.mktemp("plain")
    for m in MODELS:
        root = ET.parse(extracted[m] / "modelDescription.xml").getroot()
        files = [f.get("name") for f in root.find("CoSimulation").find("SourceFiles")]
        so = d / m / "binaries" / "linux64" / f"{m}.so"
        so.parent.mkdir(parents=True)
        src = extracted[m] / "sources"
        subprocess.run(
            [cc, "-shared", "-fPIC", *[str(src / f) for f in files], "-o", str(so), "-lm"],
            check=True,
            capture_output=True,
            text=True,
        )
        out[m] = d / m
    return out


@pytest.mark.parametrize("model", MODELS)
def test_a_plain_build_of_the_sources_exports_only_the_fmi2_functions(plain_builds, model):
    so = plain_builds[model] / "binaries" / "linux64" / f"{model}.so"
    out = subprocess.run(
        ["nm", "-D", "--defined-only", str(so)], capture_output=True, text=True, check=True
    ).stdout
    names = {line.split()[-1] for line in out.splitlines() if line.strip()}
    assert names == fmi2_functions()


@pytest.mark.parametrize("controller", ["PidController", "GfntsmcController"])
def test_plain_builds_loaded_rtld_global_in_one_host_run_like_the_shipped_binaries(
    plain_builds, linux_host, native, extracted, controller
):
    """Three FMUs from plain builds in one process, every symbol in the global scope: each
    instantiates with its own GUID and the loop equals the shipped -O2 binaries' bit for bit
    (the same IEEE operations at -O0; no contraction in ISO C mode)."""
    libs = libs_of(plain_builds, controller, "linux64", ".so")
    env = dict(os.environ, NATIVE_LOOP_RTLD_GLOBAL="1")
    r = subprocess.run(
        [str(linux_host), *loop_args(native, controller, libs)],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    assert r.stdout == run_linux(linux_host, native, extracted, controller)


@pytest.mark.parametrize("model", ["PidController", "PiezoAxis"])
def test_the_sources_build_with_mingw_gcc_under_werror(extracted, model, tmp_path):
    """A Windows tool with mingw-w64's gcc (its printf format checks are not C99's unless
    told: fmu_visibility.h and model.h say so).  Optional toolchain: skipped without it."""
    gcc = shutil.which("x86_64-w64-mingw32-gcc")
    if gcc is None:
        pytest.skip("x86_64-w64-mingw32-gcc is not installed (Debian gcc-mingw-w64-x86-64)")
    root = ET.parse(extracted[model] / "modelDescription.xml").getroot()
    files = [f.get("name") for f in root.find("CoSimulation").find("SourceFiles")]
    dll = tmp_path / f"{model}.dll"
    src = extracted[model] / "sources"
    r = subprocess.run(
        [
            gcc,
            "-std=c99",
            "-Wall",
            "-Wextra",
            "-Werror",
            "-O2",
            "-shared",
            *[str(src / f) for f in files],
            "-o",
            str(dll),
            "-lm",
        ],
        capture_output=True,
        text=True,
    )
    assert r.returncode == 0, r.stderr[-3000:]
    out = subprocess.run(["objdump", "-p", str(dll)], capture_output=True, text=True, check=True).stdout
    table = out[out.index("[Ordinal/Name Pointer] Table") :]
    assert set(re.findall(r"^\s*\[\s*\d+\]\s+(\S+)", table, re.M)) == fmi2_functions()


def test_a_failing_cross_build_and_a_missing_toolchain_leave_the_other_platforms(
    monkeypatch, tmp_path, capsys
):
    """win64 with a zig target that does not exist, darwin64 without llvm-lipo: the FMU is
    built with linux64, the build succeeds, and stderr names both (platform, target, tool)."""
    if build_native.zig_cc() is None:
        pytest.skip("the ziglang wheel is not installed")
    bogus = build_native.Platform("win64", ".dll", ("x86_64-nowhere-none",))
    monkeypatch.setitem(build_native.PLATFORMS, "win64", bogus)
    monkeypatch.setattr(build_native, "find_lipo", lambda: None)
    (fmu, _loop) = build_native.build_all(
        None, tmp_path, only=["PidController"], quiet=True, platforms=("linux64", "win64", "darwin64")
    )
    err = capsys.readouterr().err
    with zipfile.ZipFile(fmu) as z:
        binaries = [n for n in z.namelist() if n.startswith("binaries/") and not n.endswith("/")]
    assert binaries == ["binaries/linux64/PidController.so"]
    assert "win64 cross-build of PidController failed" in err and "x86_64-nowhere-none" in err
    assert "darwin64: llvm-lipo" in err
