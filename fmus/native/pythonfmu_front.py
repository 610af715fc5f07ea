"""The project's C library in front of pythonfmu's binary in every pythonfmu FMU it builds
(front/pythonfmu_front.c; docs/drop-in.md, "What the modelDescriptions promise").

pythonfmu 0.7.0's binary never compares the GUID an importer gives ``fmi2Instantiate``
with the modelDescription's.  :func:`add_front` renames pythonfmu's binary of each platform
of an FMU to ``<model>.pythonfmu<suffix>`` and puts the front, built for that GUID, under
the model identifier: a wrong GUID is refused with a logged message before any Python
runs, and every other call reaches pythonfmu's binary unchanged.

A platform whose front cannot be built here (no compiler for it, or a failing compile)
keeps pythonfmu's binary as it was, and the build says so; the other platforms are not
affected.  linux64: zig ``x86_64-linux-gnu.2.17`` (or the system C compiler without the
ziglang wheel); win64: zig ``x86_64-windows-gnu``; darwin64 (pythonfmu ships none today):
the universal binary of ``build_native.PLATFORMS``.
"""

from __future__ import annotations

import hashlib
import sys
import tempfile
import zipfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))
import build_native  # noqa: E402

SOURCE = HERE / "front" / "pythonfmu_front.c"  # not in common/: no native FMU compiles it
BACKEND_TAG = ".pythonfmu"  # pythonfmu's binary: binaries/<platform>/<model>.pythonfmu<suffix>
PLATFORM_LIBS = {"linux64": ["-ldl", "-lpthread"], "win64": [], "darwin64": []}


def source_digest() -> str:
    """sha256 of the front's sources (the GUID of a fronted FMU covers them)."""
    h = hashlib.sha256()
    for f in (SOURCE, HERE / "common" / "fmi2.h"):
        h.update(f.read_bytes())
    return h.hexdigest()


def backend_name(model: str, suffix: str) -> str:
    return f"{model}{BACKEND_TAG}{suffix}"


def split_front(names: list[str], model: str) -> dict[str, tuple[str, str]]:
    """{front member: backend member} of an archive's fronted platforms."""
    out = {}
    for plat in build_native.PLATFORMS.values():
        front = f"binaries/{plat.name}/{model}{plat.suffix}"
        back = f"binaries/{plat.name}/{backend_name(model, plat.suffix)}"
        if front in names and back in names:
            out[front] = back
    return out


def _c_string(text: str) -> str:
    if any(ch in text for ch in '"\\\n') or not text.isascii():
        raise ValueError(f"{text!r}: not a plain ASCII C string literal")
    return f'"{text}"'


def build_front(platform: str, model: str, guid: str, out: Path) -> None:
    """``out`` = the front of ``model`` (GUID ``guid``) for ``platform``; RuntimeError names
    the platform and the target on failure, or the missing toolchain."""
    defines = [
        f"-DFRONT_MODEL={_c_string(model)}",
        f"-DFRONT_GUID={_c_string(guid)}",
        f"-DFRONT_BACKEND={_c_string(model + BACKEND_TAG)}",
    ]
    why = build_native.missing_toolchain(platform)
    if why:
        raise RuntimeError(f"{platform}: {why}")
    cc = build_native.find_cc()
    if build_native.zig_cc() is None and cc is None:  # linux64 without zig: the system compiler
        raise RuntimeError(f"{platform}: no C compiler (gcc or cc)")
    build_native.compile_platform(
        platform,
        f"the pythonfmu front of {model}",
        SOURCE.parent,
        [SOURCE.name],
        out,
        cc,
        defines=(*defines, "-I", str(HERE / "common")),  # fmi2.h
        libs=tuple(PLATFORM_LIBS[platform]),
    )


def add_front(fmu: Path, model: str, guid: str, quiet: bool = False) -> list[str]:
    """Put the front into every platform of ``fmu`` (in place) that has pythonfmu's binary
    under the model identifier; returns the fronted platforms.  A platform whose front
    fails keeps pythonfmu's binary (printed, never raised)."""
    with zipfile.ZipFile(fmu) as z:
        entries = [(info, z.read(info)) for info in z.infolist()]
    names = {info.filename for info, _ in entries}
    replace: dict[str, tuple[str, bytes]] = {}  # member: (pythonfmu's binary's new name, the front)
    fronted = []
    with tempfile.TemporaryDirectory(prefix=f"front_{model}_") as tmp:
        for plat in build_native.PLATFORMS.values():
            member = f"binaries/{plat.name}/{model}{plat.suffix}"
            back = f"binaries/{plat.name}/{backend_name(model, plat.suffix)}"
            if member not in names or back in names:
                continue
            out = Path(tmp) / plat.name / f"{model}{plat.suffix}"
            out.parent.mkdir()
            try:
                build_front(plat.name, model, guid, out)
            except (RuntimeError, OSError) as exc:
                if not quiet:
                    first = str(exc).splitlines()[0]
                    print(f"{fmu.name}: {plat.name} keeps pythonfmu's binary without the GUID check: {first}")
                continue
            replace[member] = (back, out.read_bytes())
            fronted.append(plat.name)
    if not fronted:
        return []
    part = fmu.with_suffix(".front")
    with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as z:
        for info, data in entries:
            if info.filename in replace:
                back, front = replace[info.filename]
                z.writestr(zipfile.ZipInfo(back, info.date_time), data, zipfile.ZIP_DEFLATED)
                z.writestr(info, front)
            else:
                z.writestr(info, data)
    part.replace(fmu)
    return fronted
