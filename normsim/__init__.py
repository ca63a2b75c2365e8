"""normsim: robots that learn social norms from demonstrations.

Layout, in the direction data flows: ``core`` (the learning contract: problem and demonstrations, numpy only);
``ontology`` (norm and scenario files) ->
``worlds`` (PettingZoo envs and their tabular view) -> ``expert`` ->
``demos`` -> ``learners`` -> ``evaluation``.
"""
from __future__ import annotations

from typing import TYPE_CHECKING, Any, Mapping

from normsim.errors import NormsimError

if TYPE_CHECKING:  # the ontology loads pydantic and CEL: a learner's import of normsim.learners should not pay for them
    from normsim import ontology as _ontology

__version__ = "0.1.0"


def load_norms(path: str, **kwargs: Any) -> "_ontology.NormSet":
    """A norm file as a validated, immutable NormSet (its names checked when a scenario's ``vocabulary`` is given)."""
    from normsim import ontology

    return ontology.load_norms(path, **kwargs)


def load_scenario(name_or_path: str, overrides: Mapping[str, Any] | None = None) -> "_ontology.Scenario":
    """A scenario by name (``cocktail_party``) or path, with ``{"objects": 5}``-style overrides; its norms checked against it."""
    from normsim import ontology

    return ontology.load_scenario(name_or_path, overrides)


def __getattr__(name: str):
    # The worlds pull in PettingZoo and torch; `normsim validate` should not pay for them.
    if name in {"make_env", "make_aec_env", "make_world"}:
        import normsim.worlds as worlds

        return getattr(worlds, name)
    if name in {"CNIRL", "Learner", "available_learners", "get_learner"}:
        import normsim.learners as learners

        return getattr(learners, name)
    if name == "NormExpert":
        from normsim.expert import NormExpert

        return NormExpert
    if name == "NormMonitor":
        from normsim.evaluation.judging import NormMonitor

        return NormMonitor
    raise AttributeError(f"module 'normsim' has no attribute {name!r}")


__all__ = ["NormsimError", "load_norms", "load_scenario", "make_env", "make_aec_env", "make_world", "CNIRL",
           "Learner", "available_learners", "get_learner", "NormExpert", "NormMonitor"]
