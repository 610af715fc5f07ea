"""The hostile-pointer harness (handles_harness.c) and the native FMU libraries rebuilt
from their archives' ``sources/`` under -fsanitize=address,undefined: used by
tests/native/test_native_handles.py and ``benchmarks/fmi_fuzz.py --sanitizers``."""

from __future__ import annotations

import os
import subprocess
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from xml.etree import ElementTree as ET

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
HARNESS = ROOT / "tests" / "native" / "handles_harness.c"
COMMON = ROOT / "fmus" / "native" / "common"
SAN = ["-fsanitize=address,undefined", "-fno-sanitize-recover=all", "-fno-omit-frame-pointer", "-g", "-O1"]


def guid(fmu: Path) -> str:
    with zipfile.ZipFile(fmu) as z:
        return ET.fromstring(z.read("modelDescription.xml")).get("guid")


def _cc(args: list[str]) -> None:
    r = subprocess.run(["gcc", *args], capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"gcc {' '.join(args[-3:])} failed:\n{r.stderr[-4000:]}")


def build_harness(tmp: Path) -> Path:
    exe = Path(tmp) / "handles_harness"
    _cc(
        [
            "-std=c99",
            "-D_POSIX_C_SOURCE=200809L",
            "-Wall",
            "-Wextra",
            "-Werror",
            *SAN,
            "-pthread",
            f"-I{COMMON}",
            str(HARNESS),
            "-o",
            str(exe),
            "-ldl",
        ]
    )
    return exe


def build_host(source: Path, exe: Path) -> Path:
    """A C host (one source file, dlopen) compiled with the sanitizers into ``exe``."""
    _cc(
        [
            "-std=c99",
            "-D_POSIX_C_SOURCE=200809L",
            "-Wall",
            "-Wextra",
            "-Werror",
            *SAN,
            "-o",
            str(exe),
            str(source),
            "-ldl",
            "-lm",
        ]
    )
    return Path(exe)


def build_sanitized(fmu: Path, tmp: Path, replace: dict[str, str] | None = None) -> Path:
    """The FMU's library compiled from its archive's sources/ with the sanitizers
    (``replace``: file name -> other text, for a check that the harness has teeth)."""
    d = Path(tmp) / Path(fmu).stem
    with zipfile.ZipFile(fmu) as z:
        z.extractall(d)
    src = d / "sources"
    for name, text in (replace or {}).items():
        (src / name).write_text(text)
    so = d / f"{Path(fmu).stem}_san.so"
    _cc(
        [
            "-std=c99",
            "-Wall",
            "-Wextra",
            "-Werror",
            *SAN,
            "-fPIC",
            "-shared",
            "-I",
            str(src),
            *map(str, sorted(src.glob("*.c"))),
            "-o",
            str(so),
            "-lm",
        ]
    )
    return so


def build_all(fmus: list[Path], tmp: Path) -> tuple[Path, list[tuple[Path, str]]]:
    """(harness, [(sanitized library, GUID)] in the order of ``fmus``), gcc in parallel."""
    with ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:
        exe = pool.submit(build_harness, tmp)
        jobs = [pool.submit(build_sanitized, f, tmp) for f in fmus]
        libs = [(j.result(), guid(f)) for j, f in zip(jobs, fmus, strict=True)]
        return exe.result(), libs


def run_harness(exe: Path, libs: list[tuple[Path, str]], rounds: int, timeout: float = 600):
    """The harness with an empty environment (no LD_PRELOAD, PYTHONHOME, ...)."""
    args = [str(exe), str(rounds)] + [x for so, g in libs for x in (str(so), g)]
    return subprocess.run(["env", "-i", *args], capture_output=True, text=True, timeout=timeout)
