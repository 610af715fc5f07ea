"""Results folders written beside their final place and swapped in whole.

Every folder a command publishes (``nanopos run``'s results, ``nanopos check``'s run and
its ``--update`` reference) is written into ``<parent>/.<name>.tmp-<pid>/`` and put in
place by :func:`publish`: an earlier folder of that name is replaced only by a complete
one.  :func:`staging` gives the temporary folder and removes it on any exception.
"""

from __future__ import annotations

import os
import shutil
from contextlib import contextmanager
from pathlib import Path

__all__ = ["staging", "publish", "temp_folder", "with_path"]


def with_path(exc: OSError, path) -> OSError:
    """``exc`` naming ``path`` when it names no file: a full disk (ENOSPC) or a file size
    limit (``ulimit -f``: EFBIG) is raised by a write or a flush, which knows no name."""
    if exc.filename is not None:
        return exc
    new = OSError(exc.errno, exc.strerror or str(exc), str(path))
    new.__cause__ = exc
    return new


def temp_folder(final: Path) -> Path:
    """``<parent>/.<name>.tmp-<pid>``: where ``final`` is written before :func:`publish`."""
    final = Path(final)
    return final.parent / f".{final.name}.tmp-{os.getpid()}"


def publish(tmp: Path, final: Path) -> Path:
    """Put the complete folder ``tmp`` at ``final``: an earlier ``final`` is renamed aside
    (``.<name>.old-<pid>``), ``tmp`` renamed into its place, then the old one removed."""
    tmp, final = Path(tmp), Path(final)
    old = final.parent / f".{final.name}.old-{os.getpid()}"
    if old.exists():
        shutil.rmtree(old)
    if final.exists():
        final.rename(old)
    try:
        tmp.rename(final)
    except BaseException:
        if old.exists() and not final.exists():
            old.rename(final)  # the earlier folder back in place
        raise
    if old.exists():
        shutil.rmtree(old)
    return final


@contextmanager
def staging(final: Path):
    """``with staging(final) as tmp: ...write into tmp...; publish(tmp, final)``: a fresh
    temporary folder beside ``final``, removed when the block raises (or did not publish)."""
    tmp = temp_folder(final)
    if tmp.exists():
        shutil.rmtree(tmp)
    tmp.mkdir(parents=True)
    try:
        yield tmp
    except OSError as exc:
        raise with_path(exc, tmp) from None
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
