"""Build the native (C) twins of the project's FMUs.

    python fmus/native/build_native.py [--src build/fmus] [--dest build/fmus/native] [--only M ...]
                                       [--platforms linux64 win64 darwin64]

Every folder ``fmus/native/<Model>/`` with a ``model.c`` is one FMU.  For each:

1. the variables are read from the declaration the pythonfmu twin is built
   from (the ``VARIABLES`` of its script ``fmus/*/*_fmu.py``,
   ``codegen.read_declaration``) and ``<Model>_vars.h`` / ``<Model>_vars.c``
   are generated (``codegen.py``);
2. ``common/*.c``, the model and the generated table are compiled, with ``-std=c99 -Wall
   -Wextra -Werror -O2`` and ``-ffp-contract=off``, by zig's C compiler (the ``ziglang``
   wheel; ``PLATFORMS``) into ``binaries/linux64/<Model>.so`` (glibc 2.17 at most,
   ``-lm`` only: ``nm -D --undefined-only`` must name libc/libm symbols only and
   ``objdump -T`` no GLIBC version above 2.17), ``binaries/win64/<Model>.dll`` and
   ``binaries/darwin64/<Model>.dylib`` (x86_64 + arm64, joined by ``llvm-lipo``).
   Every C file includes ``fmu_visibility.h`` first: only the ``fmi2*`` functions are
   exported, whoever compiles the sources.  A platform whose toolchain is missing is
   named and skipped; a failing cross-build is named and left out of that FMU only.
   Without the ziglang wheel, linux64 is built with the system compiler (said so);
3. the modelDescription is written from the same declaration
   (``codegen.model_description``: ``needsExecutionTool="false"``, memory
   through the callbacks, ``<SourceFiles>`` listing every C file, which the
   archive carries flat under ``sources/``);
4. the archive is written to ``<dest>/<Model>.fmu.part`` and renamed, so a
   reader never sees a half-written FMU.
"""

from __future__ import annotations

import argparse
import hashlib
import importlib.util
import os
import re
import shutil
import subprocess
import sys
import tempfile
import threading
import zipfile
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
COMMON = HERE / "common"
sys.path.insert(0, str(HERE))
import codegen  # noqa: E402

CFLAGS = [
    "-std=c99",
    "-Wall",
    "-Wextra",
    "-Werror",
    "-O2",
    "-fPIC",
    "-fvisibility=hidden",
    "-ffp-contract=off",
]
# the cross builds: no fused multiply-add anywhere (aarch64 has it and clang would contract
# a*b + c by default), so that every platform computes the same IEEE operations
CROSS_CFLAGS = [
    "-std=c99",
    "-Wall",
    "-Wextra",
    "-Werror",
    "-O2",
    "-fvisibility=hidden",
    "-ffp-contract=off",
    "-s",
]
TOOL = "nanopos-fmu fmus/native/build_native.py"  # generationTool (the master recognises native FMUs by it)
LOOP_SOURCE = ROOT / "src" / "nanopos" / "cosim" / "fastloop.c"
LOOP_LIBRARY = "libnanopos_loop.so"
# what the binary may take from the system: the C library and libm (a symbol that
# names Python, or any other library, fails the build)
FORBIDDEN_SYMBOL = re.compile(r"^_?Py|python", re.I)


def models() -> list[str]:
    return sorted(p.parent.name for p in HERE.glob("*/model.c") if p.parent.name != "common")


def find_cc() -> str | None:
    for cc in (os.environ.get("CC"), "gcc", "cc"):
        if cc and shutil.which(cc):
            return cc
    return None


@dataclass(frozen=True)
class Platform:
    """One FMI 2.0 binaries/ folder and how it is built with zig's C compiler (the ``ziglang``
    wheel, a dependency of the project): one zig target per architecture; more than one
    are joined into a universal binary with ``llvm-lipo``."""

    name: str  # the folder under binaries/
    suffix: str  # .so, .dll, .dylib
    targets: tuple[str, ...]
    flags: tuple[str, ...] = ()


PLATFORMS = {
    # glibc 2.17 (RHEL/CentOS 7, manylinux2014): the oldest glibc zig links against here
    "linux64": Platform("linux64", ".so", ("x86_64-linux-gnu.2.17",), ("-fPIC", "-Wl,--no-undefined", "-lm")),
    "win64": Platform("win64", ".dll", ("x86_64-windows-gnu",)),
    "darwin64": Platform("darwin64", ".dylib", ("x86_64-macos", "aarch64-macos"), ("-fPIC",)),
}
DEFAULT_PLATFORMS = tuple(PLATFORMS)
GLIBC_FLOOR = (2, 17)


_ZIG_LIB_LOCK = threading.Lock()


def stable_zig_lib_dir() -> Path | None:
    """A copy of the ziglang wheel's ``lib`` folder at a path fixed per zig version
    (``$XDG_CACHE_HOME`` or ``~/.cache``, ``nanopos-fmu/zig-<version>-lib``), made once.

    zig keys its global cache of the C runtimes it builds for a target (mingw-w64's CRT
    for win64 takes ~2.5 min of one core, while every other win64 compile waits for it;
    glibc 2.17's stubs, compiler-rt) on the path of that folder, which lies inside the
    virtual environment: every fresh environment rebuilt them all.  Pointing
    ``ZIG_LIB_DIR`` at this copy keeps them valid across environments of the same zig
    version (the wheel is pinned in pyproject.toml).  None when it cannot be made: zig
    then uses the wheel's own folder, as before."""
    try:
        import importlib.metadata

        spec = importlib.util.find_spec("ziglang")
        version = importlib.metadata.version("ziglang")
        src = Path(spec.origin).parent / "lib"
        base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "nanopos-fmu"
        dest = base / f"zig-{version}-lib"
        with _ZIG_LIB_LOCK:
            if (dest / ".complete").is_file():
                return dest
            base.mkdir(parents=True, exist_ok=True)
            part = Path(tempfile.mkdtemp(prefix=f"zig-{version}-lib.", dir=base))
            shutil.copytree(src, part / "lib")
            (part / "lib" / ".complete").write_text(f"ziglang {version} lib from {src}\n")
            try:
                os.rename(part / "lib", dest)  # atomic: a folder is there whole or not at all
            except OSError:  # another build made it meanwhile
                pass
            shutil.rmtree(part, ignore_errors=True)
            return dest if (dest / ".complete").is_file() else None
    except (OSError, ImportError, ValueError, AttributeError, TypeError):
        return None


def zig_cc() -> list[str] | None:
    """The command of zig's C compiler (``python -m ziglang cc``), None without the wheel.
    Sets ``ZIG_LIB_DIR`` to :func:`stable_zig_lib_dir` unless it is set already."""
    if importlib.util.find_spec("ziglang") is None:
        return None
    if "ZIG_LIB_DIR" not in os.environ:
        lib = stable_zig_lib_dir()
        if lib is not None:
            os.environ["ZIG_LIB_DIR"] = str(lib)
    return [sys.executable, "-m", "ziglang", "cc"]


def find_lipo() -> str | None:
    """llvm-lipo (Debian's llvm), to join the darwin64 slices into a universal binary."""
    for name in ("llvm-lipo", "lipo"):
        if shutil.which(name):
            return shutil.which(name)
    found = sorted(Path("/usr/lib").glob("llvm-*/bin/llvm-lipo"))
    return str(found[-1]) if found else None


def missing_toolchain(platform: str) -> str | None:
    """Why ``platform`` cannot be built here (the tool to install), None when it can."""
    if platform not in PLATFORMS:
        raise ValueError(f"unknown platform {platform!r} (known: {', '.join(PLATFORMS)})")
    if zig_cc() is None:
        if platform == "linux64":
            return None  # built with the system C compiler instead (say so)
        return "zig's C compiler (pip install ziglang) is not installed"
    if len(PLATFORMS[platform].targets) > 1 and find_lipo() is None:
        return (
            "llvm-lipo (apt-get install llvm) is not installed to join "
            + " and ".join(PLATFORMS[platform].targets)
            + " into a universal binary"
        )
    return None


def compile_platform(
    platform: str,
    model: str,
    srcdir: Path,
    c_files: list[str],
    out: Path,
    cc: str,
    defines: tuple[str, ...] = (),
    libs: tuple[str, ...] = (),
) -> None:
    """``out`` = the library of ``model`` for ``platform`` from ``srcdir``; ``defines`` go
    before the sources, ``libs`` (``-l...``) after everything; a failure names the platform
    and the zig target (RuntimeError)."""
    plat = PLATFORMS[platform]
    sources = [str(srcdir / c) for c in c_files]
    out.parent.mkdir(parents=True, exist_ok=True)
    zig = zig_cc()
    if zig is None:  # linux64 only (missing_toolchain): the system compiler, this glibc
        _run(
            [
                cc,
                *CFLAGS,
                *defines,
                "-shared",
                "-I",
                str(srcdir),
                *sources,
                "-o",
                str(out),
                "-Wl,--no-undefined",
                "-lm",
                *libs,
            ],
            f"compiling {model} ({platform}, {cc})",
        )
        return
    with tempfile.TemporaryDirectory(prefix=f"{model}_{platform}_") as scratch:
        slices = []
        for target in plat.targets:  # in a scratch folder: the linker's side files stay there
            lib = Path(scratch) / target / out.name
            lib.parent.mkdir()
            _run(
                [
                    *zig,
                    "-target",
                    target,
                    *CROSS_CFLAGS,
                    *defines,
                    "-shared",
                    "-I",
                    str(srcdir),
                    *sources,
                    *plat.flags,
                    *libs,
                    "-o",
                    str(lib),
                ],
                f"compiling {model} ({platform}, zig target {target})",
            )
            slices.append(lib)
        if len(slices) > 1:
            _run(
                [find_lipo(), "-create", *map(str, slices), "-output", str(out)],
                f"joining {model} ({platform}: {', '.join(plat.targets)}) with llvm-lipo",
            )
        else:
            shutil.copyfile(slices[0], out)


def source_files(model: str) -> list[Path]:
    """The hand-written sources of one native FMU (the generated table comes on top)."""
    common = sorted(COMMON.glob("*.c")) + sorted(COMMON.glob("*.h"))
    common = [f for f in common if not f.name.startswith("fmi3")]  # the FMI 3.0 glue: build_fmi3.py
    own = sorted((HERE / model).glob("*.c")) + sorted((HERE / model).glob("*.h"))
    return common + own


def sources_digest() -> str:
    """Of everything a native build reads (codegen, this script, every C file)."""
    h = hashlib.sha256()
    files = [HERE / "codegen.py", Path(__file__).resolve(), LOOP_SOURCE]
    files += sorted((ROOT / "fmus").glob("*/*_fmu.py")) + [ROOT / "src" / "nanopos" / "cosim" / "slave.py"]
    files += sorted(HERE.glob("*/*.c")) + sorted(HERE.glob("*/*.h"))
    for f in files:
        h.update(str(f.relative_to(ROOT)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def _run(cmd: list[str], what: str) -> str:
    r = subprocess.run(cmd, capture_output=True, text=True)
    if r.returncode != 0:
        raise RuntimeError(f"{what} failed ({' '.join(cmd)}):\n{r.stdout}{r.stderr}")
    return r.stdout


def undefined_symbols(lib: Path) -> list[str]:
    out = _run(["nm", "-D", "--undefined-only", str(lib)], "nm")
    return [line.split()[-1] for line in out.splitlines() if line.strip()]


def check_symbols(lib: Path) -> None:
    bad = [s for s in undefined_symbols(lib) if FORBIDDEN_SYMBOL.search(s)]
    if bad:
        raise RuntimeError(f"{lib.name} needs Python symbols: {bad}")
    needed = _run(["objdump", "-p", str(lib)], "objdump") if shutil.which("objdump") else ""
    libs = re.findall(r"NEEDED\s+(\S+)", needed)
    other = [x for x in libs if not re.match(r"lib(c|m)\.so", x)]
    if other:
        raise RuntimeError(f"{lib.name} depends on {other} (libc and libm only)")


def glibc_versions(lib: Path) -> set[tuple[int, ...]]:
    """The GLIBC_x.y symbol versions an ELF library needs (``objdump -T``)."""
    out = _run(["objdump", "-T", str(lib)], "objdump -T")
    return {tuple(int(x) for x in v.split(".")) for v in re.findall(r"\bGLIBC_([0-9.]+[0-9])\b", out)}


def check_glibc(lib: Path) -> None:
    if not shutil.which("objdump"):
        return
    newer = sorted(v for v in glibc_versions(lib) if v > GLIBC_FLOOR)
    if newer:
        raise RuntimeError(
            f"{lib.name} needs glibc "
            + ", ".join(".".join(map(str, v)) for v in newer)
            + " (at most 2.17 is allowed)"
        )


def fmu_script(model: str) -> Path:
    """The FMU script that declares ``model`` (its class), fmus/*/*_fmu.py."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    import build_fmus

    for script in build_fmus.fmu_scripts():
        if build_fmus.model_name(script) == model:
            return script
    raise FileNotFoundError(
        f"no fmus/*/*_fmu.py declares {model} (the folder fmus/native/{model} "
        "needs its pythonfmu twin's declaration)"
    )


def build_one(
    model: str,
    dest: Path,
    cc: str,
    tmp: Path,
    quiet: bool = False,
    platforms: tuple[str, ...] = ("linux64",),
    skipped: dict | None = None,
    defines: tuple[str, ...] = (),
) -> Path:
    """One native FMU with a binary for each of ``platforms`` (linux64 first and required);
    a cross-build that fails is named in ``skipped[platform]`` and left out of this FMU."""
    script = fmu_script(model)
    info, variables = codegen.read_declaration(script, model)
    digest = hashlib.sha256()
    for f in source_files(model):
        digest.update(f.name.encode() + f.read_bytes())
    digest.update(script.read_bytes())
    digest.update(repr((info["constraints"], info["presets"])).encode())  # the declared checks
    guid = codegen.model_guid(model, variables, digest.digest())
    work = tmp / model
    srcdir = work / "sources"
    srcdir.mkdir(parents=True)
    for f in source_files(model):
        if (srcdir / f.name).exists():
            raise ValueError(f"{model}: two source files named {f.name}")
        shutil.copyfile(f, srcdir / f.name)
    codegen.write(model, variables, srcdir, guid, info["constraints"], info["presets"])
    c_files = sorted(p.name for p in srcdir.glob("*.c"))

    lib = work / "binaries" / "linux64" / f"{model}.so"
    compile_platform("linux64", model, srcdir, c_files, lib, cc, defines)
    check_symbols(lib)
    if zig_cc() is not None:
        check_glibc(lib)
    for platform in platforms:
        if platform == "linux64":
            continue
        out = work / "binaries" / platform / f"{model}{PLATFORMS[platform].suffix}"
        try:
            compile_platform(platform, model, srcdir, c_files, out, cc, defines)
        except RuntimeError as exc:  # this platform only: the FMU keeps the others
            shutil.rmtree(out.parent, ignore_errors=True)
            if skipped is not None:
                skipped[platform] = _short(str(exc), 12)

    md = codegen.model_description(info, variables, guid, c_files, TOOL)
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
    src: Path | None,
    dest: Path,
    only: list[str] | None = None,
    quiet: bool = False,
    platforms: tuple[str, ...] | None = None,
    defines: tuple[str, ...] = (),
) -> list[Path]:
    """Build every native FMU (or ``only``) into ``dest`` (``src``, the pythonfmu build folder, is
    not read: the variables come from the FMU scripts) with binaries for ``platforms`` (default
    every one of PLATFORMS; linux64 is always built); raise after trying all when one fails.
    Without a C compiler: say so and build nothing.  A platform whose toolchain is missing is
    named and skipped, a cross-build that fails is named (platform, zig target) and left out of
    that FMU: neither fails the build nor touches the other platforms' binaries."""
    cc = find_cc()
    if cc is None:
        print("no C compiler found (gcc, cc or $CC): native FMUs not built", file=sys.stderr)
        return []
    wanted = ("linux64",) + tuple(p for p in (platforms or DEFAULT_PLATFORMS) if p != "linux64")
    cross = []
    for p in wanted:
        why = missing_toolchain(p)
        if p == "linux64" and zig_cc() is None:
            print(
                "zig's C compiler (pip install ziglang) is not installed: linux64 built with "
                f"{cc}, needing this machine's glibc",
                file=sys.stderr,
            )
        elif why:
            print(f"{p}: {why}: no binaries/{p} in the native FMUs", file=sys.stderr)
        elif p != "linux64":
            cross.append(p)
    built, failed = [], []
    skipped: dict[str, dict[str, str]] = {}
    todo = [m for m in models() if not only or m in only]
    with (
        tempfile.TemporaryDirectory(prefix="nanopos_native_") as tmp,
        ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool,
    ):  # compilers run in parallel
        jobs = {
            m: pool.submit(
                build_one,
                m,
                Path(dest),
                cc,
                Path(tmp),
                quiet,
                ("linux64", *cross),
                skipped.setdefault(m, {}),
                defines,
            )
            for m in todo
        }
        for model, job in jobs.items():
            try:
                built.append(job.result())
            except (RuntimeError, ValueError, FileNotFoundError) as exc:
                failed.append(f"{model}: {_short(str(exc))}")
    for model, plats in skipped.items():
        for p, why in plats.items():
            print(
                f"{p} cross-build of {model} failed: {model}.fmu has no binaries/{p}\n{why}", file=sys.stderr
            )
    try:
        built.append(build_loop_library(Path(dest), cc, quiet))
    except RuntimeError as exc:
        failed.append(f"{LOOP_LIBRARY}: {_short(str(exc))}")
    if failed:
        raise RuntimeError("native build failed:\n" + "\n".join(failed))
    return built


def build_loop_library(dest: Path, cc: str, quiet: bool = False) -> Path:
    """The master's step loop in C (src/nanopos/cosim/fastloop.c) beside the native FMUs:
    nanopos.cosim.master uses it when every FMU of a loop is native."""
    dest.mkdir(parents=True, exist_ok=True)
    out = dest / LOOP_LIBRARY
    part = dest / (LOOP_LIBRARY + ".part")
    _run(
        [cc, *CFLAGS, "-shared", str(LOOP_SOURCE), "-o", str(part), "-Wl,--no-undefined"],
        "compiling the step loop",
    )
    os.replace(part, out)
    if not quiet:
        print(f"built {out}")
    return out


def _short(text: str, lines: int = 25) -> str:
    rows = text.splitlines()
    return "\n".join(rows[:lines] + ([f"... ({len(rows) - lines} more lines)"] if len(rows) > lines else []))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--src",
        type=Path,
        default=ROOT / "build" / "fmus",
        help="folder of the pythonfmu twins (default build/fmus); only the default of "
        "--dest derives from it: the variables come from the FMU scripts",
    )
    ap.add_argument("--dest", type=Path, default=None, help="output folder (default SRC/native)")
    ap.add_argument("--only", nargs="*", help="model names to build (default: all)")
    ap.add_argument(
        "--platforms",
        nargs="*",
        choices=list(PLATFORMS),
        default=list(DEFAULT_PLATFORMS),
        help="binaries/ folders to build (default: all; linux64 is always built)",
    )
    ap.add_argument(
        "--system-libm",
        action="store_true",
        help="a test build: exp, log, pow, sin, ... from the C library instead of common/detmath.c "
        "(-DNANOPOS_SYSTEM_LIBM, as the Python twins call them; the tests that compare the twins "
        "bit for bit build so); never shipped",
    )
    args = ap.parse_args(argv)
    defines = ("-DNANOPOS_SYSTEM_LIBM",) if args.system_libm else ()
    try:
        build_all(
            args.src,
            args.dest or args.src / "native",
            args.only,
            platforms=tuple(args.platforms),
            defines=defines,
        )
    except RuntimeError as exc:
        print(exc, file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
