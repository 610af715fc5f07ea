"""Each native model has a readme.md beside its model.c, and its variable table is the
one the VARIABLES declaration gives (fmus/native/readme_vars.py), so the page cannot
drift from what both twins are built from."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "fmus" / "native"))

import build_native  # noqa: E402
import readme_vars  # noqa: E402

MODELS = build_native.models()


def test_every_native_model_is_listed():
    assert {
        "PiezoAxis",
        "ScanReference",
        "GfntsmcController",
        "LhosmcController",
        "PpfiController",
        "PidController",
    } <= set(MODELS)


@pytest.mark.parametrize("model", MODELS)
def test_readme_table_is_the_declaration(model):
    readme = ROOT / "fmus" / "native" / model / "readme.md"
    assert readme.is_file(), f"{readme.relative_to(ROOT)} is missing"
    assert readme_vars.rendered(readme, model) == readme.read_text(), (
        f"{readme.relative_to(ROOT)}: the variable table differs from the declaration; "
        "run python fmus/native/readme_vars.py"
    )


@pytest.mark.parametrize("model", MODELS)
def test_readme_names_the_python_twin(model):
    text = (ROOT / "fmus" / "native" / model / "readme.md").read_text()
    assert "Python twin" in text and "`nanopos." in text, f"{model}/readme.md: name the Python twin"


def test_every_declared_variable_is_in_the_table():
    """The table lists each variable once, in value-reference order (guards the renderer)."""
    import codegen

    for model in MODELS:
        _, variables = codegen.read_declaration(build_native.fmu_script(model), model)
        rows = [r for r in readme_vars.table(model).splitlines()[2:]]
        assert [r.split("|")[1].strip().strip("`") for r in rows] == [v.name for v in variables]


def test_a_stale_table_is_found(tmp_path):
    readme = ROOT / "fmus" / "native" / "PidController" / "readme.md"
    stale = readme.read_text().replace("| `KP` | 1.5 |", "| `KP` | 2.5 |")
    assert stale != readme.read_text()
    copy = tmp_path / "readme.md"
    copy.write_text(stale)
    assert readme_vars.rendered(copy, "PidController") == readme.read_text()
