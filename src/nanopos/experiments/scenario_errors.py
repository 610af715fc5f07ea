"""The errors of a scenario file that cannot run (imports nothing of the package: every
module that refuses scenario input raises these, :mod:`.scenario_schema` re-exports them)."""

from __future__ import annotations

__all__ = ["ScenarioError", "ScenarioErrors", "error_lines"]


def _safe_repr(value) -> str:
    """``repr`` that survives a value nested deeper than the interpreter's recursion limit."""
    try:
        return repr(value)
    except RecursionError:
        import reprlib

        return reprlib.Repr(maxlevel=3).repr(value)


class ScenarioError(ValueError):
    """A scenario file that cannot run: names file, key and value.

    The message reads ``"{file}: {key} = {value!r}: {msg}"``; ``file``, ``key`` and
    ``value`` are kept as attributes.
    """

    def __init__(self, file, key, value, msg):
        self.file, self.key, self.value = str(file), key, value
        super().__init__(f"{file}: {key} = {_safe_repr(value)}: {msg}")


class ScenarioErrors(ScenarioError):
    """Every problem of a scenario file (``problems``: the :class:`ScenarioError` s, in the
    order of the file's tables); ``file`` / ``key`` / ``value`` are the first problem's."""

    def __init__(self, problems: list):
        self.problems = list(problems)
        first = self.problems[0]
        self.file, self.key, self.value = first.file, first.key, first.value
        ValueError.__init__(
            self,
            f"{first.file}: {len(self.problems)} problems:\n" + "\n".join(f"  {p}" for p in self.problems),
        )

    def lines(self) -> list[str]:
        """One message per problem, in order."""
        return [str(p) for p in self.problems]


def error_lines(exc) -> list[str]:
    """``error: ...`` lines of an exception for a terminal: one per problem of a
    :class:`ScenarioErrors`, else one (a message's own newlines folded)."""
    if isinstance(exc, ScenarioErrors):
        return [f"error: {' '.join(ln.split())}" for ln in exc.lines()]
    return [f"error: {' '.join(str(exc).split())}"]
