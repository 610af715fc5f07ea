"""The worker side of the Dask executor (imported on the workers by reference, so
that the plugin and the task share this module's state).

:class:`FmuFiles` is a worker plugin carrying the FMU files' bytes: at setup on each
worker (and on every worker that joins later, e.g. one restarted after a loss) it
writes them into the worker's local directory and points FMU extraction there;
:func:`dask_batch` runs a batch of cases (:func:`dask_case` one case) with those
files.  No filesystem shared with the submitting machine is needed.
"""

from __future__ import annotations

import shutil
import tempfile
from pathlib import Path

from distributed.diagnostics.plugin import WorkerPlugin

from ..cosim.master import LOOP_LIBRARY
from .case_run import run_batch, run_one

__all__ = ["FmuFiles", "dask_case", "dask_batch", "LOOP_KEY"]

LOOP_KEY = "__nanopos_loop__"  # the compiled step loop among the blobs (native FMUs)

_WORKER_FMUS: dict[str, dict] = {}  # digest -> {model: path} on this worker


class FmuFiles(WorkerPlugin):
    """The FMU files, sent once per worker and kept in its local directory."""

    def __init__(self, digest: str, blobs: dict):
        self.digest, self.blobs = digest, blobs
        self.name = f"nanopos-fmus-{digest}"

    def _dir(self, worker) -> Path:
        return Path(worker.local_directory) / f"nanopos-fmus-{self.digest}"

    def setup(self, worker):
        d = self._dir(worker)
        (d / "tmp").mkdir(parents=True, exist_ok=True)
        paths = {}
        for m, b in self.blobs.items():
            p = d / (LOOP_LIBRARY if m == LOOP_KEY else f"{m}.fmu")
            if not p.is_file() or p.stat().st_size != len(b):
                p.write_bytes(b)
            if m != LOOP_KEY:
                paths[m] = str(p)
        tempfile.tempdir = str(d / "tmp")  # extracted FMUs go beside them
        _WORKER_FMUS[self.digest] = paths

    def teardown(self, worker):
        from ..cosim import fmi_host

        fmi_host._cleanup()
        _WORKER_FMUS.pop(self.digest, None)
        shutil.rmtree(self._dir(worker), ignore_errors=True)


def dask_case(ctx, case, digest, traces):
    fmus = _WORKER_FMUS.get(digest)
    if fmus is None:
        raise RuntimeError(f"the nanopos FMU plugin {digest} is not set up on this worker")
    return run_one(ctx, case, fmus, traces)


def dask_batch(ctx, batch, digest, traces):
    fmus = _WORKER_FMUS.get(digest)
    if fmus is None:
        raise RuntimeError(f"the nanopos FMU plugin {digest} is not set up on this worker")
    return run_batch(ctx, batch, fmus, traces)
