"""Build the FMI 3.0 Co-Simulation twins of the native FMUs.

    python fmus/native/build_fmi3.py [--dest build/fmus/fmi3] [--only M ...]

The same models as ``build_native.py`` (every ``fmus/native/<Model>/model.c``), from
the same sources and the same declaration, with ``common/fmi3_glue.c`` (and
``fmi3.h``) in place of ``common/fmi2_glue.c`` (and ``fmi2.h``).  For each model:

1. the variables are read from the declaration (``codegen.read_declaration``) and the
   variable table ``<Model>_vars.h`` / ``<Model>_vars.c`` is generated as for the FMI
   2.0 twin (``codegen.write``), with the FMI 3.0 instantiationToken
   (``codegen3.fmi3_token``);
2. the C files are compiled for every platform asked for (``Toolchain``s, by FMI 3.0
   platform tuple: ``binaries/x86_64-linux/<Model>.so`` with the system compiler, and
   ``binaries/x86_64-windows/<Model>.dll`` where mingw-w64 is installed, as the FMI 2.0
   twins; the flags of the FMI 2.0 build, ``-std=c99 -Wall -Wextra -Werror``, libc and
   libm only); each library must export exactly the FMI 3.0 functions of ``fmi3.h``; a
   cross target that fails is named and left out, the FMU keeps its other binaries;
3. ``modelDescription.xml`` (``codegen3.model_description``) and
   ``sources/buildDescription.xml`` are written from the declaration;
4. the archive goes to ``<dest>/<Model>.fmu.part`` and is renamed;

and the master's C step loop (``libnanopos_loop.so``, which drives FMI 3.0 FMUs too)
is built beside them.

``build_all(dest, only, platforms=...)`` takes the platform list, so cross targets
(another toolchain per platform tuple) plug in without touching the rest.
"""

from __future__ import annotations

import argparse
import os
import re
import shutil
import sys
import tempfile
import zipfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
COMMON = HERE / "common"
sys.path.insert(0, str(HERE))
import build_native  # noqa: E402
import codegen  # noqa: E402
import codegen3  # noqa: E402

TOOL = "nanopos-fmu fmus/native/build_fmi3.py"  # generationTool (the master recognises the FMUs by it)
FMI2_ONLY = ("fmi2_glue.c", "fmi2.h")
FMI3_ONLY = ("fmi3_glue.c", "fmi3.h")


@dataclass
class Toolchain:
    """How to build the binary of one FMI 3.0 platform tuple."""

    platform: str  # FMI 3.0 platform tuple, e.g. "x86_64-linux"
    cc: list[str]  # the compiler command (with target options)
    suffix: str  # ".so", ".dll", ".dylib"
    cflags: list[str] = field(default_factory=list)
    ldflags: list[str] = field(default_factory=list)
    required: bool = True  # False (a cross target): a failure is reported, the FMU built without it


#: the FMI 3.0 platform tuples of the FMI 2.0 twins' platforms (build_native.PLATFORMS):
#: one binaries/ folder per architecture (FMI 3.0 has no universal binary)
ZIG_TARGETS = {  # FMI 3.0 tuple: (FMI 2.0 platform, zig target, link flags, required)
    "x86_64-linux": ("linux64", "x86_64-linux-gnu.2.17", ["-fPIC", "-Wl,--no-undefined", "-lm"], True),
    "x86_64-windows": ("win64", "x86_64-windows-gnu", [], False),
    "x86_64-darwin": ("darwin64", "x86_64-macos", ["-fPIC"], False),
    "aarch64-darwin": ("darwin64", "aarch64-macos", ["-fPIC"], False),
}


def linux64(cc: str | None = None) -> Toolchain | None:
    """x86_64-linux with the system C compiler (this machine's glibc), or None without one."""
    cc = cc or build_native.find_cc()
    if cc is None:
        return None
    return Toolchain(
        "x86_64-linux", [cc], ".so", build_native.CFLAGS + ["-shared"], ["-Wl,--no-undefined", "-lm"]
    )


def zig(platform: str) -> Toolchain | None:
    """``platform`` (a key of :data:`ZIG_TARGETS`) with zig's C compiler, as the FMI 2.0 twins
    are built (build_native.compile_platform); None without the ziglang wheel."""
    cc = build_native.zig_cc()
    if cc is None:
        return None
    _, target, ldflags, required = ZIG_TARGETS[platform]
    suffix = {"linux": ".so", "windows": ".dll", "darwin": ".dylib"}[platform.split("-", 1)[1]]
    return Toolchain(
        platform,
        [*cc, "-target", target],
        suffix,
        build_native.CROSS_CFLAGS + ["-shared"],
        ldflags,
        required=required,
    )


def default_platforms(names=None) -> list[Toolchain]:
    """The FMI 3.0 twins of the FMI 2.0 twins' platforms (``names``: build_native platform
    names, default all): zig's C compiler for each, x86_64-linux required, the others
    optional (a failure is reported and the FMU ships without that binary); without the
    wheel x86_64-linux with the system compiler only."""
    names = set(names or build_native.DEFAULT_PLATFORMS)
    if build_native.zig_cc() is None:
        tc = linux64()
        return [tc] if tc is not None and "linux64" in names else []
    return [zig(p) for p, (plat, *_rest) in ZIG_TARGETS.items() if plat in names]


def source_files(model: str) -> list[Path]:
    """The hand-written sources of the FMI 3.0 twin: the FMI 2.0 twin's with the FMI 3.0 glue."""
    files = [f for f in build_native.source_files(model) if f.name not in FMI2_ONLY + FMI3_ONLY]
    return [COMMON / n for n in FMI3_ONLY] + files


def fmi3_functions() -> set[str]:
    """Every function fmi3.h declares (all of them are exported)."""
    text = (COMMON / "fmi3.h").read_text()
    text = re.sub(r"#define NANOPOS_FMI3_GETSET(?:.*\\\n)*.*\n", "", text)  # the macro's own body
    names = set(re.findall(r"\b(fmi3\w+)\s*\(", text))
    for kind in re.findall(r"NANOPOS_FMI3_GETSET\(\w+,\s*(\w+)\)", text):
        names |= {f"fmi3Get{kind}", f"fmi3Set{kind}"}
    return {n for n in names if not n.endswith("Callback")}


def exported_symbols(lib: Path) -> set[str]:
    """The functions a binary exports: ELF through ``nm -D``, a DLL through objdump's export table."""
    if lib.suffix == ".dylib":  # Mach-O: llvm-nm (Debian's llvm, beside llvm-lipo)
        lipo = build_native.find_lipo()
        nm = shutil.which("llvm-nm") or (str(Path(lipo).with_name("llvm-nm")) if lipo else None)
        if nm is None or not Path(nm).exists():
            raise RuntimeError(
                f"{lib.name}: llvm-nm is not installed to read its exports (apt-get install llvm)"
            )
        out = build_native._run([nm, "-g", "--defined-only", str(lib)], "llvm-nm")
        return {
            ln.split()[-1].lstrip("_")
            for ln in out.splitlines()
            if ln.strip() and ln.split()[-2] in "TtWi" and not ln.split()[-1].startswith("__")
        }
    if lib.suffix == ".dll":
        objdump = shutil.which("x86_64-w64-mingw32-objdump") or "objdump"
        out = build_native._run([objdump, "-p", str(lib)], "objdump")
        table = out.split("[Ordinal/Name Pointer] Table", 1)[-1] if "[Ordinal/Name Pointer]" in out else ""
        return set(re.findall(r"^\s*\[\s*\d+\]\s+(\w+)", table, re.M))
    out = build_native._run(["nm", "-D", "--defined-only", str(lib)], "nm")
    return {line.split()[-1] for line in out.splitlines() if line.strip() and line.split()[-2] in "TtWi"}


def check_exports(lib: Path) -> None:
    want, have = fmi3_functions(), exported_symbols(lib)
    missing, extra = sorted(want - have), sorted(have - want)
    if missing or extra:
        raise RuntimeError(f"{lib.name}: exports differ from fmi3.h: missing {missing}, extra {extra}")


def build_one(model: str, dest: Path, platforms: list[Toolchain], tmp: Path, quiet: bool = False) -> Path:
    script = build_native.fmu_script(model)
    info, variables = codegen.read_declaration(script, model)
    files = source_files(model)
    declared = repr((info["constraints"], info["presets"])).encode()  # the declared checks
    token = codegen3.fmi3_token(model, variables, codegen3.digest_of(files + [script]) + declared)
    work = tmp / model
    srcdir = work / "sources"
    srcdir.mkdir(parents=True)
    for f in files:
        if (srcdir / f.name).exists():
            raise ValueError(f"{model}: two source files named {f.name}")
        shutil.copyfile(f, srcdir / f.name)
    codegen.write(model, variables, srcdir, token, info["constraints"], info["presets"])
    c_files = sorted(p.name for p in srcdir.glob("*.c"))
    (srcdir / "buildDescription.xml").write_bytes(codegen3.build_description(model, c_files))
    for tc in platforms:
        lib = work / "binaries" / tc.platform / f"{model}{tc.suffix}"
        lib.parent.mkdir(parents=True)
        try:
            build_native._run(
                [
                    *tc.cc,
                    *tc.cflags,
                    "-I",
                    str(srcdir),
                    *[str(srcdir / c) for c in c_files],
                    "-o",
                    str(lib),
                    *tc.ldflags,
                ],
                f"compiling {model} (FMI 3.0, {tc.platform})",
            )
            for side in lib.parent.iterdir():  # a linker's side files (a DLL's import .lib) stay out
                if side != lib:
                    side.unlink()
            check_exports(lib)
            if tc.platform.endswith("-linux"):
                build_native.check_symbols(lib)
        except RuntimeError as exc:
            if tc.required:
                raise
            shutil.rmtree(lib.parent)  # the FMU ships without this platform; the others stay
            print(
                f"{model}: FMI 3.0 {tc.platform} binary not built: {build_native._short(str(exc), 8)}",
                file=sys.stderr,
            )
    md = codegen3.model_description(info, variables, token, TOOL)
    dest.mkdir(parents=True, exist_ok=True)
    out = dest / f"{model}.fmu"
    part = out.with_suffix(".fmu.part")
    with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("modelDescription.xml", md)
        for p in sorted(work.rglob("*")):
            if p.is_file():
                z.write(p, p.relative_to(work).as_posix())
    os.replace(part, out)
    if not quiet:
        print(f"built {out}")
    return out


def build_all(
    dest: Path, only: list[str] | None = None, quiet: bool = False, platforms: list[Toolchain] | None = None
) -> list[Path]:
    """Build the FMI 3.0 twin of every native model (or ``only``) into ``dest`` for
    ``platforms`` (default: x86_64-linux with the system compiler); raise after trying
    all when one fails.  Without a toolchain: say so and build nothing."""
    platforms = default_platforms() if platforms is None else list(platforms)
    if not platforms:
        print("no C compiler found (gcc, cc or $CC): FMI 3.0 FMUs not built", file=sys.stderr)
        return []
    built, failed = [], []
    todo = [m for m in build_native.models() if not only or m in only]
    with (
        tempfile.TemporaryDirectory(prefix="nanopos_fmi3_") as tmp,
        ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool,
    ):
        jobs = {m: pool.submit(build_one, m, Path(dest), platforms, Path(tmp), quiet) for m in todo}
        for model, job in jobs.items():
            try:
                built.append(job.result())
            except (RuntimeError, ValueError, FileNotFoundError) as exc:
                failed.append(f"{model}: {build_native._short(str(exc))}")
    cc = build_native.find_cc()
    if cc is not None:  # the master's C step loop drives FMI 3.0 FMUs too (fastloop.c)
        try:
            built.append(build_native.build_loop_library(Path(dest), cc, quiet))
        except RuntimeError as exc:
            failed.append(f"{build_native.LOOP_LIBRARY}: {build_native._short(str(exc))}")
    if failed:
        raise RuntimeError("FMI 3.0 build failed:\n" + "\n".join(failed))
    return built


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dest", type=Path, default=ROOT / "build" / "fmus" / "fmi3")
    ap.add_argument("--only", nargs="*", help="model names to build (default: all)")
    args = ap.parse_args(argv)
    try:
        build_all(args.dest, args.only)
    except RuntimeError as exc:
        print(exc, file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
