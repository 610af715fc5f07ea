"""Build the native (C) twins of the project's FMUs.

    python fmus/native/build_native.py [--src build/fmus] [--dest build/fmus/native] [--only M ...]

Every folder ``fmus/native/<Model>/`` with a ``model.c`` is one FMU.  For each:

1. the variables are read from the declaration the pythonfmu twin is built
   from (the ``VARIABLES`` of its script ``fmus/*/*_fmu.py``,
   ``codegen.read_declaration``) and ``<Model>_vars.h`` / ``<Model>_vars.c``
   are generated (``codegen.py``);
2. ``common/*.c``, the model and the generated table are compiled into
   ``binaries/linux64/<Model>.so`` with ``gcc -std=c99 -Wall -Wextra -Werror
   -O2 -fPIC -shared`` and ``-lm`` only (only the ``fmi2*`` functions are
   exported); ``nm -D --undefined-only`` must name libc/libm symbols only;
   where ``x86_64-w64-mingw32-gcc`` is installed a ``binaries/win64/<Model>.dll``
   is added;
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
import os
import re
import shutil
import subprocess
import sys
import tempfile
import zipfile
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]
COMMON = HERE / "common"
sys.path.insert(0, str(HERE))
import codegen  # noqa: E402

CFLAGS = ["-std=c99", "-Wall", "-Wextra", "-Werror", "-O2", "-fPIC", "-fvisibility=hidden"]
MINGW = "x86_64-w64-mingw32-gcc"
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


def fmu_script(model: str) -> Path:
    """The FMU script that declares ``model`` (its class), fmus/*/*_fmu.py."""
    if str(ROOT) not in sys.path:
        sys.path.insert(0, str(ROOT))
    import build_fmus

    for script in build_fmus.fmu_scripts():
        if build_fmus.model_name(script) == model:
            return script
    raise FileNotFoundError(f"no fmus/*/*_fmu.py declares {model} (the folder fmus/native/{model} "
                            "needs its pythonfmu twin's declaration)")


def build_one(model: str, dest: Path, cc: str, tmp: Path, quiet: bool = False) -> Path:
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
    lib.parent.mkdir(parents=True)
    _run([cc, *CFLAGS, "-shared", "-I", str(srcdir), *[str(srcdir / c) for c in c_files],
          "-o", str(lib), "-Wl,--no-undefined", "-lm"], f"compiling {model}")
    check_symbols(lib)
    if shutil.which(MINGW):
        dll = work / "binaries" / "win64" / f"{model}.dll"
        dll.parent.mkdir(parents=True)
        _run([MINGW, *[f for f in CFLAGS if f != "-fPIC"], "-shared", "-I", str(srcdir),
              *[str(srcdir / c) for c in c_files], "-o", str(dll), "-lm"], f"compiling {model} (win64)")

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


def build_all(src: Path | None, dest: Path, only: list[str] | None = None,
              quiet: bool = False) -> list[Path]:
    """Build every native FMU (or ``only``) into ``dest`` (``src``, the pythonfmu build folder, is
    not read: the variables come from the FMU scripts); raise after trying all when one fails.
    Without a C compiler: say so and build nothing."""
    cc = find_cc()
    if cc is None:
        print("no C compiler found (gcc, cc or $CC): native FMUs not built", file=sys.stderr)
        return []
    if not shutil.which(MINGW) and not quiet:
        print(f"{MINGW} not found: no win64 binaries in the native FMUs")
    built, failed = [], []
    todo = [m for m in models() if not only or m in only]
    with tempfile.TemporaryDirectory(prefix="nanopos_native_") as tmp, \
            ThreadPoolExecutor(max_workers=os.cpu_count() or 1) as pool:  # gcc runs in parallel
        jobs = {m: pool.submit(build_one, m, Path(dest), cc, Path(tmp), quiet) for m in todo}
        for model, job in jobs.items():
            try:
                built.append(job.result())
            except (RuntimeError, ValueError, FileNotFoundError) as exc:
                failed.append(f"{model}: {_short(str(exc))}")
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
    _run([cc, *CFLAGS, "-shared", str(LOOP_SOURCE), "-o", str(part), "-Wl,--no-undefined"],
         "compiling the step loop")
    os.replace(part, out)
    if not quiet:
        print(f"built {out}")
    return out


def _short(text: str, lines: int = 25) -> str:
    rows = text.splitlines()
    return "\n".join(rows[:lines] + ([f"... ({len(rows) - lines} more lines)"] if len(rows) > lines else []))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--src", type=Path, default=ROOT / "build" / "fmus",
                    help="folder of the pythonfmu twins (default build/fmus); only the default of "
                         "--dest derives from it: the variables come from the FMU scripts")
    ap.add_argument("--dest", type=Path, default=None, help="output folder (default SRC/native)")
    ap.add_argument("--only", nargs="*", help="model names to build (default: all)")
    args = ap.parse_args(argv)
    try:
        build_all(args.src, args.dest or args.src / "native", args.only)
    except RuntimeError as exc:
        print(exc, file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
