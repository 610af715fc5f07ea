"""Docstrings of the public API (the modules of docs/api.py), in the manner of
python-control's docstrings_test.py: every public function and class has a
docstring, and every parameter of its signature is named in it.

Public: the names of a module's ``__all__``; of a class, its methods and properties
whose names do not start with ``_`` (its own and those of this project's base
classes, which the reference shows with it), and its constructor.  A constructor's
parameters may be named in the class docstring or in ``__init__``'s; a dataclass's
fields are its constructor's parameters.  ``self``/``cls`` need no mention.
"""

from __future__ import annotations

import importlib
import importlib.util
import inspect
import re
from dataclasses import dataclass
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
_spec = importlib.util.spec_from_file_location("nanopos_api_doc", ROOT / "docs" / "api.py")
api = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(api)


def _ours(obj) -> bool:
    return (getattr(obj, "__module__", "") or "").startswith("nanopos")


def _named(name: str, doc: str) -> bool:
    return re.search(rf"(?<![\w]){re.escape(name)}(?![\w])", doc) is not None


def _missing_params(func, doc: str, skip_var: bool = False) -> list[str]:
    try:
        sig = inspect.signature(func)
    except (TypeError, ValueError):
        return []
    out = []
    for p in sig.parameters.values():
        if p.name in ("self", "cls"):
            continue
        if skip_var and p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
            continue
        if not _named(p.name, doc):
            out.append(p.name)
    return out


def _own_init(cls):
    """``cls.__init__`` when this project defines it (else the class has no own signature)."""
    for k in cls.__mro__:
        if "__init__" in k.__dict__:
            return k.__dict__["__init__"] if _ours(k) else None
    return None


def problems_of_function(qual: str, func) -> list[str]:
    doc = inspect.getdoc(func) or ""
    if not doc.strip():
        return [f"{qual}: no docstring"]
    return [f"{qual}: parameter {p!r} not named in the docstring" for p in _missing_params(func, doc)]


def problems_of_class(qual: str, cls) -> list[str]:
    doc = inspect.getdoc(cls) or ""
    is_dataclass = "__dataclass_fields__" in vars(cls)
    if is_dataclass and doc.startswith(cls.__name__ + "("):
        doc = ""  # the signature that @dataclass writes when the class has no docstring
    if not doc.strip():
        return [f"{qual}: no docstring"]
    out = []
    init = _own_init(cls)
    is_dataclass = is_dataclass and _ours(cls)
    if init is not None or is_dataclass:
        init_doc = (init.__doc__ or "") if init is not None and not is_dataclass else ""
        ctor = cls if is_dataclass else init
        out += [
            f"{qual}(): parameter {p!r} named neither in the class nor in __init__'s docstring"
            for p in _missing_params(ctor, doc + "\n" + init_doc)
        ]
    for name, member in vars(cls).items():
        if name.startswith("_"):
            continue
        where = f"{qual}.{name}"
        if isinstance(member, property):
            if not (member.__doc__ or "").strip():
                out.append(f"{where}: no docstring")
        elif isinstance(member, (staticmethod, classmethod)):
            out += problems_of_function(where, member.__func__)
        elif inspect.isfunction(member):
            out += problems_of_function(where, member)
    return out


def public_objects():
    """(qualified name, object) of every public function and class of the API modules."""
    for modname in api.MODULES:
        mod = importlib.import_module(modname)
        names = getattr(mod, "__all__", None)
        assert names is not None, f"{modname}: no __all__ (the reference would not know what is public)"
        for name in names:
            obj = getattr(mod, name)
            if inspect.isclass(obj) or inspect.isfunction(obj):
                yield f"{modname}.{name}", obj


def problems() -> list[str]:
    out, bases = [], {}
    for qual, obj in public_objects():
        out += problems_of_class(qual, obj) if inspect.isclass(obj) else problems_of_function(qual, obj)
        for base in getattr(obj, "__mro__", ())[1:]:
            if _ours(base):
                bases.setdefault(f"{base.__module__}.{base.__qualname__}", base)
    for qual, base in bases.items():
        out += problems_of_class(qual, base)
    return sorted(set(out), key=out.index)


def test_every_api_module_has_a_module_docstring():
    bad = [m for m in api.MODULES if not (importlib.import_module(m).__doc__ or "").strip()]
    assert not bad, f"modules without a docstring: {bad}"


def test_every_public_function_and_class_is_documented():
    found = problems()
    assert not found, f"{len(found)} docstring problems:\n" + "\n".join(found)


# ---- the checker itself finds what it should --------------------------------------------


def _undocumented(a, b=1):
    return a + b


def _half(a, b=1):
    """Adds a to something."""
    return a + b


class _Bare:
    def __init__(self, x):
        self.x = x

    def run(self, n):
        """Runs n steps."""
        return n

    def stop(self):
        return None


@dataclass
class _Record:
    a: int
    b: float = 0.0


@pytest.mark.parametrize(
    ("qual", "obj", "expected"),
    [
        ("f", _undocumented, ["f: no docstring"]),
        ("D", _Record, ["D: no docstring"]),
        ("f", _half, ["f: parameter 'b' not named in the docstring"]),
        ("C", _Bare, ["C: no docstring"]),
    ],
)
def test_the_checker_finds_missing_text(qual, obj, expected):
    check = problems_of_class if inspect.isclass(obj) else problems_of_function
    assert check(qual, obj) == expected


def test_the_checker_reads_dataclass_fields_as_parameters(monkeypatch):
    monkeypatch.setattr(_Record, "__doc__", "A record of a.")
    monkeypatch.setattr(_Record, "__module__", "nanopos_fake")
    assert problems_of_class("D", _Record) == [
        "D(): parameter 'b' named neither in the class nor in __init__'s docstring"
    ]


def test_the_checker_looks_into_methods_and_constructors(monkeypatch):
    monkeypatch.setattr(_Bare, "__doc__", "A bare class.")
    monkeypatch.setattr(_Bare, "__module__", "nanopos_fake")
    assert problems_of_class("C", _Bare) == [
        "C(): parameter 'x' named neither in the class nor in __init__'s docstring",
        "C.stop: no docstring",
    ]


def test_the_api_reference_builds(tmp_path):
    """docs/api.py writes one page per API module, each listing its public names."""
    index = api.build(tmp_path)
    assert index.is_file()
    for qual, _obj in public_objects():
        modname, name = qual.rsplit(".", 1)
        page = tmp_path / (modname.replace(".", "/") + ".html")
        assert page.is_file(), f"no page for {modname}"
        assert f'id="{name}"' in page.read_text(), f"{qual} is not on {page.name}"
