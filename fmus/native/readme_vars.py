"""The variable table of each native model's ``readme.md``, from the declaration.

    python fmus/native/readme_vars.py           # rewrite the tables
    python fmus/native/readme_vars.py --check   # exit 1 naming the readmes that differ

Each ``fmus/native/<Model>/readme.md`` holds, between the two marker lines below,
the table of its FMI variables as the FMU script's ``VARIABLES`` declares them
(``codegen.read_declaration``: name, start value, unit, causality, variability,
the declared check, description), so the page cannot drift from what both twins
are built from.  The text around the markers is written by hand.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

import build_native  # noqa: E402
import codegen  # noqa: E402

BEGIN = "<!-- variables: written by fmus/native/readme_vars.py from the VARIABLES declaration -->"
END = "<!-- end of variables -->"


def _num(x: float) -> str:
    return f"{x:g}" if float(x) != int(x) or abs(x) >= 1e6 else str(int(x))


def allowed(v: codegen.Variable) -> str:
    """The declared check of a parameter in words ('' when there is none)."""
    a = [_num(x) for x in v.check_args]
    k = v.check
    if k == "none":
        return ""
    if k == "positive":
        return "> 0"
    if k == "nonneg":
        return ">= 0"
    if k == "odd":
        return "positive odd integer"
    if k == "one_of":
        return "one of " + ", ".join(a)
    if k == "greater":
        return f"> {a[0]}"
    if k == "at_least":
        return f">= {a[0]}"
    if k == "in_range":
        return f"[{a[0]}, {a[1]}]"
    if k == "interval":
        lo_open, hi_open = v.check_args[2], v.check_args[3]
        return f"{'(' if lo_open else '['}{a[0]}, {a[1]}{')' if hi_open else ']'}"
    if k == "zero_or_in_range":
        return f"0 or [{a[0]}, {a[1]}]"
    raise ValueError(f"{v.name}: unknown check kind {k!r}")


def _cell(s) -> str:
    return "" if s is None else str(s).replace("|", "\\|")


def table(model: str) -> str:
    """The Markdown table of ``model``'s variables, in value-reference order."""
    _info, variables = codegen.read_declaration(build_native.fmu_script(model), model)
    rows = [
        "| Variable | Start | Unit | Causality | Variability | Allowed | Description |",
        "|:---|---:|:---|:---|:---|:---|:---|",
    ]
    for v in variables:
        start = "" if v.causality in ("output", "local") else v.start
        rows.append(
            "| "
            + " | ".join(
                _cell(c)
                for c in (f"`{v.name}`", start, v.unit, v.causality, v.variability, allowed(v), v.description)
            )
            + " |"
        )
    return "\n".join(rows)


def rendered(readme: Path, model: str) -> str:
    """The text of ``readme`` with its table replaced by the declaration's."""
    text = readme.read_text()
    if text.count(BEGIN) != 1 or text.count(END) != 1 or text.index(BEGIN) > text.index(END):
        raise ValueError(f"{readme}: needs one line {BEGIN!r} and, after it, one line {END!r}")
    head, rest = text.split(BEGIN, 1)
    _old, tail = rest.split(END, 1)
    return f"{head}{BEGIN}\n{table(model)}\n{END}{tail}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--check", action="store_true", help="only check; exit 1 when a table is stale")
    args = ap.parse_args(argv)
    stale = []
    for model in build_native.models():
        readme = HERE / model / "readme.md"
        new = rendered(readme, model)
        if new != readme.read_text():
            stale.append(readme.relative_to(HERE.parents[1]))
            if not args.check:
                readme.write_text(new)
    if stale:
        verb = "stale (run python fmus/native/readme_vars.py)" if args.check else "rewritten"
        print("\n".join(f"{p}: {verb}" for p in stale))
    return 1 if stale and args.check else 0


if __name__ == "__main__":
    raise SystemExit(main())
