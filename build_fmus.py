#!/usr/bin/env python3
"""Build every FMU of the project from the current sources.

    python build_fmus.py                 # into build/fmus/
    python build_fmus.py --dest DIR      # another folder
    python build_fmus.py --only PiezoAxis

Every ``fmus/*/*_fmu.py`` script is one FMU.  Each FMU carries in its resources
only the modules of ``nanopos`` that its script imports, directly or through
them (the plant FMU: the plant physics and the slave base; a controller FMU: its
controller and what that imports), copied under a package name private to that
FMU and that build (``_nanopos_<model>_<digest>``), and the script itself under a
private module name: FMUs of the same or of different builds never share a
Python module in one process.  The importer's Python needs only numpy and
scipy.  A ``sources.sha256`` stamp in the destination records what was built,
so that ``nanopos run`` can rebuild when the sources change.

After the pythonfmu FMUs, the native (C) twins of ``fmus/native/<Model>/`` are
built into ``<dest>/native/`` for linux64, win64 and darwin64 (zig's C compiler;
fmus/native/build_native.py), with the four closed loops of those as SSP packages beside
them; without a C compiler that is said and skipped.  A native model that does not
compile is reported (exit status 1) and its old FMU removed; the pythonfmu FMUs
are built all the same.  The FMI 3.0 Co-Simulation twins of the native models go to
``<dest>/fmi3/`` (fmus/native/build_fmi3.py, docs/fmi3.md) the same way.
"""

from __future__ import annotations

import argparse
import ast
import contextlib
import fcntl
import hashlib
import os
import re
import shutil
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parent
SRC_PKG = ROOT / "src" / "nanopos"
NATIVE = ROOT / "fmus" / "native"
DEFAULT_DEST = ROOT / "build" / "fmus"
STAMP = "sources.sha256"

# FMI capability flags, stated honestly (pythonfmu option names)
OPTIONS = dict(
    needsExecutionTool=True,  # a Python interpreter with numpy/scipy must be present
    canHandleVariableCommunicationStepSize=True,  # every step is exact for its size
    canInterpolateInputs=False,
    canBeInstantiatedOnlyOncePerProcess=False,
    canGetAndSetFMUstate=True,
    canSerializeFMUstate=True,
)


def fmu_scripts() -> list[Path]:
    return sorted((ROOT / "fmus").glob("*/*_fmu.py"))


def _source_files() -> list[Path]:
    files = [p for p in SRC_PKG.rglob("*.py")] + fmu_scripts() + [Path(__file__).resolve()]
    files += [p for p in NATIVE.rglob("*") if p.suffix in (".c", ".h", ".py")]
    files += list(SRC_PKG.rglob("*.c"))  # the master's step loop for native FMUs
    return sorted(set(files))


def _native():
    """fmus/native/build_native.py as a module."""
    if str(NATIVE) not in sys.path:
        sys.path.insert(0, str(NATIVE))
    import build_native

    return build_native


def _front():
    """fmus/native/pythonfmu_front.py as a module (the GUID check in front of pythonfmu's binary)."""
    _native()
    import pythonfmu_front

    return pythonfmu_front


def expected_native_fmus(dest: Path = DEFAULT_DEST) -> dict[str, Path]:
    """The native twins a build puts into ``dest/native`` (none without a C compiler)."""
    bn = _native()
    if bn.find_cc() is None:
        return {}
    return {m: Path(dest) / "native" / f"{m}.fmu" for m in bn.models()}


def sources_digest() -> str:
    h = hashlib.sha256()
    import pythonfmu

    h.update(pythonfmu.__version__.encode())
    for f in _source_files():
        h.update(str(f.relative_to(ROOT)).encode())
        h.update(f.read_bytes())
    return h.hexdigest()


def model_name(script: Path) -> str:
    """The FMU's model name = the slave class defined in the script."""
    text = script.read_text()
    for line in text.splitlines():
        if line.startswith("class ") and re.search(r"\((\w+\.)?(NanoposSlave|ControllerSlave)\)", line):
            return line.split()[1].split("(")[0]
    raise ValueError(f"{script}: no class deriving from NanoposSlave or ControllerSlave")


def _module_file(mod: str) -> Path:
    """The source file of module ``nanopos.a.b`` (a package's ``__init__.py``)."""
    base = ROOT / "src" / Path(*mod.split("."))
    return base / "__init__.py" if base.is_dir() else base.with_suffix(".py")


def _imported_modules(path: Path, mod: str | None) -> set[str]:
    """The ``nanopos`` modules that the file imports (absolute or relative;
    ``mod`` is the file's own module name, None for a script)."""
    out = set()
    pkg = None
    if mod is not None:
        pkg = mod if path.name == "__init__.py" else mod.rsplit(".", 1)[0]
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = pkg.split(".")[: len(pkg.split(".")) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            else:
                target = node.module or ""
            # "from pkg import mod" names a module when such a file exists
            names = [target] + [f"{target}.{a.name}" for a in node.names]
        else:
            continue
        for n in names:
            if (n == "nanopos" or n.startswith("nanopos.")) and _module_file(n).exists():
                out.add(n)
    return out


def module_closure(script: Path) -> list[str]:
    """Every ``nanopos`` module the FMU script needs, with the packages above them."""
    todo = sorted(_imported_modules(script, None))
    seen: set[str] = set()
    while todo:
        m = todo.pop()
        parts = m.split(".")
        for i in range(1, len(parts) + 1):  # the packages on the way are imported too
            pm = ".".join(parts[:i])
            if pm not in seen:
                seen.add(pm)
                todo.extend(sorted(_imported_modules(_module_file(pm), pm) - seen))
    return sorted(seen)


def private_name(script: Path, digest: str) -> str:
    """The package name private to this FMU and this build."""
    return f"_nanopos_{script.stem.removesuffix('_fmu')}_{digest[:10]}"


def stage_fmu_sources(script: Path, tmp: Path, digest: str) -> tuple[Path, Path]:
    """Copy the script's module closure into ``tmp/<private>/`` and the script, with
    its ``nanopos`` imports renamed, into ``tmp/<stem>_<digest>.py``."""
    private = private_name(script, digest)
    for m in module_closure(script):
        src = _module_file(m)
        rel = src.relative_to(SRC_PKG)
        dst = tmp / private / rel
        dst.parent.mkdir(parents=True, exist_ok=True)
        shutil.copyfile(src, dst)
    tree = ast.parse(script.read_text())
    lines = script.read_text().splitlines(keepends=True)
    for node in ast.walk(tree):  # rename the package in the script's import statements only
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            for ln in range(node.lineno - 1, node.end_lineno):
                lines[ln] = re.sub(r"\bnanopos\b(?=[.\s])", private, lines[ln])
    staged = tmp / f"{script.stem}_{digest[:10]}.py"
    staged.write_text("".join(lines))
    return tmp / private, staged


def settle_model_description(fmu: Path, script: Path, model: str) -> str:
    """Rewrite what pythonfmu 0.7.0 writes untrustworthily in ``fmu``'s modelDescription.xml
    (in place) and return the GUID:

    * every Real start as ``repr`` of the declared double (pythonfmu writes 15 significant
      digits: 471.238898038469 for 471.23889803846896); a start that is not the declared one
      to 1e-14 is an error naming the variable;
    * the GUID (pythonfmu: a new time-based uuid1 every build) derived from the archive:
      sha256 of the description without its GUID and date, of every other file (a
      fronted platform's pythonfmu binary under the model identifier, the front left out)
      and of the front's sources, so the same sources and declaration give the same GUID.

    pythonfmu 0.7.0's binary passes ``instance_name``, ``resources`` and ``visible`` to the
    slave at fmi2Instantiate, not the GUID it was given: the slave cannot refuse a wrong
    one.  ``build_all`` then puts the front (``pythonfmu_front.add_front``), which refuses
    it, before pythonfmu's binary (docs/drop-in.md)."""
    import zipfile
    from xml.etree import ElementTree as ET

    _native()
    import codegen

    try:
        _, variables = codegen.read_declaration(script, model)
    except ValueError as exc:  # a script without a VARIABLES list (benchmarks): the GUID only
        if "no module-level VARIABLES" not in str(exc):
            raise
        variables = []
    except ModuleNotFoundError as exc:  # a script with no declaration module (benchmarks' floor FMUs)
        if exc.name != codegen.declaration_module(script):
            raise
        variables = []
    starts = {v.name: v.start for v in variables if v.type == "Real"}
    with zipfile.ZipFile(fmu) as z:
        entries = [(info, z.read(info)) for info in z.infolist()]
    md = next(data for info, data in entries if info.filename == "modelDescription.xml")
    root = ET.fromstring(md)
    for sv in root.iter("ScalarVariable"):
        real, name = sv.find("Real"), sv.get("name")
        if real is None or real.get("start") is None or name not in starts:
            continue
        written, declared = float(real.get("start")), float(starts[name])
        if abs(written - declared) > 1e-14 * abs(declared):
            raise ValueError(
                f"{fmu.name}: {name}: start {real.get('start')} in the modelDescription, "
                f"{starts[name]} declared"
            )
        real.set("start", starts[name])
    h = hashlib.sha256(model.encode())
    date = root.get("generationDateAndTime")
    root.set("guid", "")
    root.attrib.pop("generationDateAndTime", None)
    h.update(ET.tostring(root))
    front = _front()
    fronts = front.split_front([info.filename for info, _ in entries], model)
    backends = {b: f for f, b in fronts.items()}
    for info, data in sorted(entries, key=lambda e: e[0].filename):
        # a fronted platform (add_front) counts as pythonfmu's binary under its own name: the
        # GUID does not depend on the front, which is built from it
        if info.filename != "modelDescription.xml" and info.filename not in fronts:
            name = backends.get(info.filename, info.filename)
            h.update(name.encode() + b"\0" + hashlib.sha256(data).digest())
    h.update(b"pythonfmu front\0" + front.source_digest().encode())
    x = h.hexdigest()
    guid = f"{{{x[0:8]}-{x[8:12]}-{x[12:16]}-{x[16:20]}-{x[20:32]}}}"
    root.set("guid", guid)
    if date:
        root.set("generationDateAndTime", date)
    text = b'<?xml version="1.0" encoding="utf-8"?>\n' + ET.tostring(root, encoding="utf-8") + b"\n"
    part = fmu.with_suffix(".settled")
    with zipfile.ZipFile(part, "w", zipfile.ZIP_DEFLATED) as z:
        for info, data in entries:
            z.writestr(info, text if info.filename == "modelDescription.xml" else data)
    os.replace(part, fmu)
    return guid


def expected_fmus(dest: Path = DEFAULT_DEST) -> dict[str, Path]:
    return {model_name(s): Path(dest) / f"{model_name(s)}.fmu" for s in fmu_scripts()}


def is_stale(dest: Path = DEFAULT_DEST) -> bool:
    dest = Path(dest)
    stamp = dest / STAMP
    if not stamp.exists() or stamp.read_text().strip() != sources_digest():
        return True
    return any(not p.exists() for p in expected_fmus(dest).values())


def build_native(dest: Path = DEFAULT_DEST, only: list[str] | None = None, quiet: bool = False) -> bool:
    """The native twins into ``dest/native`` from the pythonfmu FMUs in ``dest``;
    False (after printing why) when a model failed to build."""
    bn = _native()
    dest = Path(dest)
    try:
        bn.build_all(dest, dest / "native", only=only, quiet=quiet)
    except RuntimeError as exc:
        print(exc, file=sys.stderr)
        for line in str(exc).splitlines():  # no stale binary stays behind a failed build
            model = line.split(":", 1)[0]
            if model in bn.models():
                (dest / "native" / f"{model}.fmu").unlink(missing_ok=True)
        _native_ssps(dest, only, quiet)
        return False
    _native_ssps(dest, only, quiet)
    return True


def _fmi3():
    """fmus/native/build_fmi3.py as a module."""
    if str(NATIVE) not in sys.path:
        sys.path.insert(0, str(NATIVE))
    import build_fmi3

    return build_fmi3


def expected_fmi3_fmus(dest: Path = DEFAULT_DEST) -> dict[str, Path]:
    """The FMI 3.0 twins a build puts into ``dest/fmi3`` (none without a C compiler)."""
    bn = _native()
    if bn.find_cc() is None:
        return {}
    return {m: Path(dest) / "fmi3" / f"{m}.fmu" for m in bn.models()}


def build_fmi3(dest: Path = DEFAULT_DEST, only: list[str] | None = None, quiet: bool = False) -> bool:
    """The FMI 3.0 twins of the native models into ``dest/fmi3``; False (after printing
    why) when a model failed to build, whose old FMU is then removed."""
    b3 = _fmi3()
    dest = Path(dest)
    try:
        b3.build_all(dest / "fmi3", only=only, quiet=quiet)
    except RuntimeError as exc:
        print(exc, file=sys.stderr)
        for line in str(exc).splitlines():
            model = line.split(":", 1)[0]
            if model in _native().models():
                (dest / "fmi3" / f"{model}.fmu").unlink(missing_ok=True)
        return False
    return True


def _native_ssps(dest: Path, only, quiet: bool) -> None:
    """The closed loops of the native FMUs as SSP packages in ``dest/native`` (those whose
    three FMUs are there; no package outlives its controller's FMU)."""
    if only:
        return
    from nanopos.cosim.ssp import CONTROLLERS, build_closed_loop_ssps

    nat = Path(dest) / "native"
    for ctrl in CONTROLLERS:
        (nat / (ctrl.replace("Controller", "") + "Loop.ssp")).unlink(missing_ok=True)
    if nat.is_dir():
        build_closed_loop_ssps(nat, quiet=quiet)


def build_all(
    dest: Path = DEFAULT_DEST,
    only: list[str] | None = None,
    quiet: bool = False,
    scripts: list[Path] | None = None,
    native: bool = True,
) -> list[Path]:
    """Build the project's FMUs (or the given ``scripts``, e.g. benchmark FMUs) into dest;
    ``native``: also the native twins (``build_native``; a failure there is printed)."""
    from pythonfmu.builder import FmuBuilder

    dest = Path(dest).resolve()
    dest.mkdir(parents=True, exist_ok=True)
    built = []
    digest = sources_digest()
    with tempfile.TemporaryDirectory(prefix="nanopos_build_") as tmp:
        sys.path.insert(0, tmp)  # the builder imports the staged script to describe it
        try:
            for script in scripts or fmu_scripts():
                name = model_name(script)
                if only and name not in only:
                    continue
                stage = Path(tmp) / name
                stage.mkdir()
                sys.path.insert(0, str(stage))
                try:
                    pkg, staged = stage_fmu_sources(script, stage, digest)
                    tmp_fmu = Path(tmp) / f"{name}.fmu"
                    FmuBuilder.build_FMU(staged, dest=tmp_fmu, project_files=[pkg], **OPTIONS)
                    guid = settle_model_description(tmp_fmu, script, name)
                    _front().add_front(tmp_fmu, name, guid, quiet=quiet)
                finally:
                    sys.path.remove(str(stage))
                out = dest / f"{name}.fmu"
                part = out.with_suffix(".fmu.part")  # readers never see a half-written archive
                shutil.copyfile(tmp_fmu, part)
                os.replace(part, out)
                built.append(out)
                if not quiet:
                    print(f"built {out}")
        finally:
            sys.path.remove(tmp)
    if not only and not scripts:
        # one SSP 1.0 package per closed loop (reference + controller + plant; docs/drop-in.md)
        from nanopos.cosim.ssp import build_closed_loop_ssps

        build_closed_loop_ssps(dest, quiet=quiet)
    if native and not scripts:
        build_native(dest, only=only, quiet=quiet)
        build_fmi3(dest, only=only, quiet=quiet)
    if not only and not scripts:
        (dest / STAMP).write_text(digest + "\n")  # the sources this build started from
    return built


@contextlib.contextmanager
def _locked(dest: Path):
    """One builder at a time per destination (parallel test runs, workers)."""
    dest = Path(dest)
    dest.mkdir(parents=True, exist_ok=True)
    with open(dest / ".build.lock", "w") as fh:
        fcntl.flock(fh, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(fh, fcntl.LOCK_UN)


def ensure_built(dest: Path = DEFAULT_DEST, quiet: bool = True) -> dict[str, Path]:
    """Build the FMUs if they are missing or older than the sources."""
    with _locked(dest):
        if is_stale(dest):
            build_all(dest, quiet=quiet)
    return expected_fmus(dest)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dest", type=Path, default=DEFAULT_DEST, help="output folder (default build/fmus)")
    ap.add_argument("--only", nargs="*", help="model names to build (default: all)")
    args = ap.parse_args(argv)
    with _locked(args.dest):
        build_all(args.dest, args.only, native=False)
        native_ok = build_native(args.dest, only=args.only)
        native_ok = build_fmi3(args.dest, only=args.only) and native_ok
        if not args.only:
            (args.dest / STAMP).write_text(sources_digest() + "\n")
    return 0 if native_ok else 1


if __name__ == "__main__":
    sys.exit(main())
