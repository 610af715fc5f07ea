"""Shared fixtures: the built FMUs (rebuilt only when the sources changed)."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

import build_fmus  # noqa: E402


@pytest.fixture(scope="session")
def fmu_dir() -> Path:
    """Folder with every project FMU, built from the current sources."""
    build_fmus.ensure_built(build_fmus.DEFAULT_DEST)
    return build_fmus.DEFAULT_DEST
