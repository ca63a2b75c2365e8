"""IRL learners: the ``Learner`` interface, the registry, and the built-in methods.

``get_learner("cnirl")`` returns the class; ``available_learners()`` lists every learner
(built-in modules of this package plus the ``normsim.learners`` entry points).
"""
from __future__ import annotations

from typing import Any

from normsim.learners.base import ENTRY_POINT_GROUP, LEARNERS, Learner, available_learners, get_learner

__all__ = ["ENTRY_POINT_GROUP", "LEARNERS", "Learner", "available_learners", "get_learner", "CNIRL"]


def __getattr__(name: str) -> Any:  # CNIRL on demand: importing the interface stays light
    if name == "CNIRL":
        from normsim.learners.cnirl import CNIRL

        return CNIRL
    raise AttributeError(f"module 'normsim.learners' has no attribute {name!r}")
