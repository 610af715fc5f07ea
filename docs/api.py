"""Build the API reference of the public API from the docstrings, with pdoc.

    pip install -e ".[docs]"
    python docs/api.py [--out DIR]        # default build/api (git-ignored); open index.html

The public API: the master and the loop on the cores, scenario loading, running
cases and their results, the controller cores and the plant.  These are the
modules ``tests/docs/test_docstrings.py`` checks (every public function and class
has a docstring naming each of its parameters).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: the modules of the public API, in the order of the reference's index
MODULES = [
    "nanopos.cosim.master",
    "nanopos.cosim.loop",
    "nanopos.experiments.scenario",
    "nanopos.experiments.runner",
    "nanopos.experiments.results",
    "nanopos.control.gfntsmc",
    "nanopos.control.lhosmc",
    "nanopos.control.ppfi",
    "nanopos.control.pid",
    "nanopos.control.feedforward",
    "nanopos.physics.plant",
    "nanopos.physics.linear",
    "nanopos.physics.hysteresis",
    "nanopos.physics.reference",
    "nanopos.physics.bench",
]


def build(out: Path) -> Path:
    """Write the HTML reference of ``MODULES`` into ``out``; returns its index.html."""
    import pdoc
    import pdoc.render

    src = str(ROOT / "src")
    if src not in sys.path:
        sys.path.insert(0, src)
    pdoc.render.configure(docformat="numpy", footer_text="nanopos-fmu", search=True)
    pdoc.pdoc(*MODULES, output_directory=Path(out))
    return Path(out) / "index.html"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument(
        "--out", type=Path, default=ROOT / "build" / "api", help="output folder (default build/api)"
    )
    args = ap.parse_args(argv)
    index = build(args.out)
    print(index)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
