"""The errors normsim raises for bad input: each one knows where in which file it arose."""
from __future__ import annotations

from collections.abc import Iterable

# What a command prints of its problems: a problem may quote the user's file (one line of it), and a
# file of aliased strings may have thousands of problems, so both are bounded.
MAX_PROBLEMS = 20
MAX_LINE = 300


def bounded(lines: Iterable[str], prefix: str = "") -> list[str]:
    """At most MAX_PROBLEMS lines of at most MAX_LINE characters (each made one line), then a count of the rest."""
    lines = list(lines)
    out = []
    for line in lines[:MAX_PROBLEMS]:
        text = " ".join(str(line).split())
        out.append(prefix + (text[:MAX_LINE] + " ..." if len(text) > MAX_LINE else text))
    if len(lines) > MAX_PROBLEMS:
        out.append(f"{prefix}... and {len(lines) - MAX_PROBLEMS} more problems")
    return out


class NormsimError(Exception):
    """A user-facing error, printed as ``FILE:LINE:COL: field: message``.

    An error may carry child ``problems`` (every problem a file has, not only the
    first); its ``str`` is then one child per line.
    """

    def __init__(
        self,
        message: str,
        *,
        file: str | None = None,
        line: int | None = None,
        col: int | None = None,
        field: str | None = None,
        problems: Iterable[NormsimError] = (),
    ) -> None:
        self.problems: list[NormsimError] = [leaf for p in problems for leaf in p.flatten()]
        first = self.problems[0] if self.problems else None
        # A parent without its own position takes its first child's, so that
        # callers reading err.file / err.line see something useful.
        self.message = message
        self.file = file if file is not None or first is None else first.file
        self.line = line if line is not None or first is None else first.line
        self.col = col if col is not None or first is None else first.col
        self.field = field if field is not None or first is None else first.field
        super().__init__(str(self))

    def flatten(self) -> list[NormsimError]:
        """Every single problem: the children, or the error itself when it has none."""
        return list(self.problems) if self.problems else [self]

    def location(self) -> str:
        """``FILE:LINE:COL`` with the missing parts left out."""
        parts = [self.file] if self.file is not None else []
        if self.line is not None:
            parts.append(str(self.line))
            if self.col is not None:
                parts.append(str(self.col))
        return ":".join(parts)

    def __str__(self) -> str:
        if self.problems:
            return "\n".join(p.one_line() for p in self.problems)
        return self.one_line()

    def one_line(self) -> str:
        return ": ".join(part for part in (self.location(), self.field, self.message) if part)

    def __reduce__(self):  # keyword-only arguments need help to cross a process boundary
        return (_rebuild, (type(self), self.message, self.file, self.line, self.col, self.field, self.problems))


def _rebuild(cls: type[NormsimError], message, file, line, col, field, problems) -> NormsimError:
    return cls(message, file=file, line=line, col=col, field=field, problems=problems)


class OntologyError(NormsimError):
    """A norm or scenario file is malformed or inconsistent."""


class ExpressionError(OntologyError):
    """A CEL expression does not compile, names unknown things, or fails to evaluate."""


class DemonstrationsError(NormsimError):
    """A demonstrations file is unreadable or does not match its scenario."""


class CheckpointError(NormsimError):
    """A checkpoint is unreadable or does not match its scenario."""
