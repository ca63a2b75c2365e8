"""The entry-point groups through which installed packages add to normsim, read in this one place."""
from __future__ import annotations

from importlib.metadata import EntryPoint, entry_points

LEARNERS = "normsim.learners"  # a Learner subclass, by name (`--learner NAME`)
WORLDS = "normsim.worlds"  # a World subclass, named by a scenario's `engine:`
BEHAVIOURS = "normsim.behaviours"  # a Python behaviour of a human kind, named by its `behaviour:`
GROUPS = (LEARNERS, WORLDS, BEHAVIOURS)


def installed(group: str) -> dict[str, EntryPoint]:
    """The entry points of one of normsim's groups, by name (not loaded: loading runs the package's code)."""
    if group not in GROUPS:
        raise ValueError(f"unknown entry-point group {group!r}; normsim reads {', '.join(GROUPS)}")
    return {point.name: point for point in entry_points(group=group)}
