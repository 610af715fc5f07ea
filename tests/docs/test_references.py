"""The repository is self-contained: what its files cite exists in it.

* No file cites a path outside the repository (the project's design notes and the
  paper are not shipped; docs/plant-model.md says what the plant takes from them).
* Every dotted ``nanopos.`` name in a comment, docstring or document is a module of
  this tree or an attribute of one (C comments name the Python twin they follow).
* Every repository path a file names (``src/...``, ``fmus/...``, ``docs/...``, ...)
  exists; a ``tests/...`` path is found by its file name anywhere under ``tests/``,
  so that regrouping the tests into subfolders keeps old mentions findable.
"""

from __future__ import annotations

import importlib
import importlib.util
import re
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
SUFFIXES = {".py", ".c", ".h", ".md", ".toml", ".txt", ".cfg", ".yml", ".yaml"}
# dotted names that are not module paths, each with the reason
NOT_MODULES = {
    "nanopos.fmi": "the name of the FMI host's logger",
    "nanopos.drawn": "a key of the cases.parquet schema metadata",
    "nanopos.meta": "a key of the cases.parquet schema metadata",
    "nanopos.a.b": "the placeholder of build_fmus._module_file's docstring",
}
DOTTED = re.compile(r"(?<![\w/.-])nanopos(?:\.[A-Za-z_]\w*)+")
REPO_PATH = re.compile(r"(?<![\w/.-])((?:src|fmus|tests|benchmarks|scenarios|checks|docs)/[\w./-]*\w)")
OUTSIDE = re.compile(r"(?<![\w-])(?:\.\./)*" + "shared" + r"/")


def _repo_files() -> list[str]:
    """The repository's files: git's list (tracked and new, not ignored), or without git
    every file outside the build, result and environment folders."""
    cmd = ["git", "ls-files", "--cached", "--others", "--exclude-standard"]
    try:
        return subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, check=True).stdout.split()
    except (OSError, subprocess.CalledProcessError):
        skip = {".git", "build", "results", ".venv", "__pycache__", ".pytest_cache", ".ruff_cache"}
        return [
            str(p.relative_to(ROOT))
            for p in ROOT.rglob("*")
            if p.is_file() and not skip & set(p.relative_to(ROOT).parts)
        ]


def _tracked_texts():
    for rel in _repo_files():
        p = ROOT / rel
        if p == Path(__file__).resolve():
            continue  # this file names the exceptions
        if (p.suffix in SUFFIXES or p.name == "run") and p.is_file():
            yield rel, p.read_text(errors="replace")


TEXTS = dict(_tracked_texts())


def _hits(pattern):
    for rel, text in TEXTS.items():
        for n, line in enumerate(text.splitlines(), 1):
            for m in pattern.finditer(line):
                yield rel, n, m.group(m.lastindex or 0)


def _resolves(name: str) -> bool:
    parts = name.split(".")
    if parts[-1] in ("py", "c", "h"):
        parts = parts[:-1]
    for i in range(len(parts), 0, -1):
        mod = ".".join(parts[:i])
        try:
            found = importlib.util.find_spec(mod) is not None
        except ModuleNotFoundError:
            found = False
        if not found:
            continue
        if i == len(parts):
            return True
        obj = importlib.import_module(mod)
        for attr in parts[i:]:
            if hasattr(obj, attr):
                obj = getattr(obj, attr)
            elif attr in getattr(obj, "__dataclass_fields__", {}):
                obj = None
            else:
                return False
        return True
    return False


def _path_exists(rel_file: str, path: str) -> bool:
    cands = [path, path + ".py", path + ".c", path + ".h"]
    head, dot, _attr = path.rpartition(".")
    if dot and "/" not in _attr:  # module.attribute, e.g. tests/dropin_helpers.ssp_parameter_set
        cands.append(head + ".py")
    if path.endswith("_"):  # a prefix, e.g. tests/test_native_*.py
        return any(ROOT.glob(path + "*"))
    for c in cands:
        if (ROOT / c).exists() or (ROOT / rel_file).parent.joinpath(c).exists():
            return True
        if c.startswith("tests/") and any((ROOT / "tests").rglob(Path(c).name)):
            return True
    return False


def test_nothing_cites_a_path_outside_the_repository():
    found = [f"{f}:{n}" for f, n, _ in _hits(OUTSIDE)]
    assert not found, "paths outside the repository cited at " + ", ".join(found)


def test_every_dotted_nanopos_name_exists():
    bad = sorted({f"{f}:{n}: {m}" for f, n, m in _hits(DOTTED) if m not in NOT_MODULES and not _resolves(m)})
    assert not bad, "names of modules or attributes that do not exist:\n" + "\n".join(bad)


def test_every_repository_path_named_exists():
    bad = sorted({f"{f}:{n}: {m}" for f, n, m in _hits(REPO_PATH) if not _path_exists(f, m.rstrip("."))})
    assert not bad, "paths that do not exist:\n" + "\n".join(bad)


@pytest.mark.parametrize("name", sorted(NOT_MODULES))
def test_names_kept_out_of_the_check_are_still_used(name):
    """An entry of NOT_MODULES that no file uses any more is dropped, not kept."""
    assert any(m == name for _, _, m in _hits(DOTTED)), f"{name} is used nowhere: drop it from NOT_MODULES"


MD_LINK = re.compile(r"\[[^\]]*\]\(([^)\s]+)\)")


def _slug(heading: str) -> str:
    """GitHub's anchor of a Markdown heading."""
    h = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return h.replace(" ", "-")


def _anchors(md: Path) -> set[str]:
    text = re.sub(r"```.*?```", "", md.read_text(), flags=re.S)
    return {_slug(m) for m in re.findall(r"^#+\s+(.*)$", text, flags=re.M)}


def test_every_relative_markdown_link_leads_somewhere():
    bad = []
    for rel, text in TEXTS.items():
        if not rel.endswith(".md"):
            continue
        text = re.sub(r"```.*?```", "", text, flags=re.S)
        for target in MD_LINK.findall(text):
            if re.match(r"[a-z]+:", target):
                continue  # https:, mailto: ...
            path, _, anchor = target.partition("#")
            dest = (ROOT / rel).parent / path if path else ROOT / rel
            if not dest.exists():
                bad.append(f"{rel}: {target} (no such file)")
            elif anchor and dest.suffix == ".md" and anchor not in _anchors(dest):
                bad.append(f"{rel}: {target} (no such heading)")
    assert not bad, "broken links:\n" + "\n".join(bad)
