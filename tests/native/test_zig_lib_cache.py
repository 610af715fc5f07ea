"""build_native.stable_zig_lib_dir: the ziglang wheel's lib folder copied whole to a path
fixed per zig version, so that zig's cache of the C runtimes it builds (keyed on that
path) survives a fresh virtual environment; ZIG_LIB_DIR set to it for the compilers."""

from __future__ import annotations

import importlib.metadata
import importlib.util
import os
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(ROOT / "fmus" / "native"))
import build_native  # noqa: E402


def test_the_copy_is_the_wheels_lib_folder_at_a_version_path():
    if importlib.util.find_spec("ziglang") is None:
        pytest.skip("the ziglang wheel is not installed")
    lib = build_native.stable_zig_lib_dir()
    assert lib is not None
    version = importlib.metadata.version("ziglang")
    assert lib.name == f"zig-{version}-lib"
    assert (lib / ".complete").is_file()
    wheel = Path(importlib.util.find_spec("ziglang").origin).parent / "lib"
    assert sorted(p.name for p in wheel.iterdir()) == sorted(
        p.name for p in lib.iterdir() if p.name != ".complete"
    )
    # the same file, byte for byte (one header of the C runtime and one of zig's own)
    for rel in ("c.zig", "std/std.zig"):
        if (wheel / rel).exists():
            assert (lib / rel).read_bytes() == (wheel / rel).read_bytes()
    assert build_native.stable_zig_lib_dir() == lib  # made once


def test_zig_cc_sets_zig_lib_dir_unless_set(monkeypatch):
    if importlib.util.find_spec("ziglang") is None:
        pytest.skip("the ziglang wheel is not installed")
    monkeypatch.delenv("ZIG_LIB_DIR", raising=False)
    assert build_native.zig_cc() is not None
    assert os.environ["ZIG_LIB_DIR"] == str(build_native.stable_zig_lib_dir())
    monkeypatch.setenv("ZIG_LIB_DIR", "/somewhere/else")
    build_native.zig_cc()
    assert os.environ["ZIG_LIB_DIR"] == "/somewhere/else"


def test_an_unwritable_cache_gives_none_and_zig_keeps_its_own(monkeypatch, tmp_path):
    if importlib.util.find_spec("ziglang") is None:
        pytest.skip("the ziglang wheel is not installed")
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    monkeypatch.setenv("XDG_CACHE_HOME", str(blocker))
    assert build_native.stable_zig_lib_dir() is None
