"""Worlds: one module per scenario on the shared ``World`` / ``NormEnv`` base."""
from __future__ import annotations

from typing import Any

from pettingzoo.utils.conversions import parallel_to_aec

from normsim.ontology import Scenario, load_scenario
from normsim.worlds.cocktail_party import CocktailPartyEnv, CocktailPartyWorld, ScriptedGuest
from normsim.worlds.env import ROBOT, NormEnv
from normsim.worlds.marathon import MarathonEnv, MarathonWorld, ScriptedRunner
from normsim.worlds.tabular import LearningProblem, RewardSpec, TabularMDP
from normsim.worlds.world import NormInstance, World

# world name -> (static world, its PettingZoo env, the scripted policy of each human agent)
REGISTRY: dict[str, tuple[type[World], type[NormEnv], type]] = {
    "cocktail_party": (CocktailPartyWorld, CocktailPartyEnv, ScriptedGuest),
    "marathon": (MarathonWorld, MarathonEnv, ScriptedRunner),
}


def as_scenario(scenario: Scenario | str, overrides: dict[str, Any] | None = None) -> Scenario:
    if isinstance(scenario, Scenario):
        return load_scenario(scenario.source_path, {**scenario.overrides, **(overrides or {})}) if overrides else scenario
    return load_scenario(scenario, overrides)


def make_world(scenario: Scenario | str, **overrides: Any) -> World:
    """Build the static world of a scenario (a name, a path or a loaded Scenario)."""
    sc = as_scenario(scenario, overrides or None)
    return REGISTRY[sc.world][0](sc)


def make_env(scenario: Scenario | str | World, render_mode: str | None = None, **overrides: Any) -> NormEnv:
    """The scenario as a ``pettingzoo.ParallelEnv``; ``make_aec_env`` gives the AEC form."""
    world = scenario if isinstance(scenario, World) else make_world(scenario, **overrides)
    return REGISTRY[world.scenario.world][1](world, render_mode=render_mode)


def make_aec_env(scenario: Scenario | str | World, render_mode: str | None = None, **overrides: Any):
    return parallel_to_aec(make_env(scenario, render_mode=render_mode, **overrides))


def scripted_policy(env: NormEnv, agent: str):
    """The default policy of a human agent."""
    return REGISTRY[env.world.scenario.world][2]()


__all__ = [
    "REGISTRY", "ROBOT", "LearningProblem", "NormEnv", "NormInstance", "RewardSpec", "TabularMDP", "World",
    "make_aec_env", "make_env", "make_world", "scripted_policy",
]
