"""Worlds: one generic engine (``World`` + ``NormEnv``) built from a scenario file's declaration."""
from __future__ import annotations

from typing import Any

from pettingzoo.utils.conversions import parallel_to_aec

from normsim.core import plugins
from normsim.ontology import Scenario, load_scenario
from normsim.worlds.env import ROBOT, NormEnv, ScriptedPolicy
from normsim.core.problem import LearningProblem, RewardSpec, TabularMDP
from normsim.worlds.world import KindLayout, NormInstance, World


def as_scenario(scenario: Scenario | str, overrides: dict[str, Any] | None = None) -> Scenario:
    if isinstance(scenario, Scenario):
        return load_scenario(scenario.source_path, {**scenario.overrides, **(overrides or {})}) if overrides else scenario
    return load_scenario(scenario, overrides)


WORLDS = plugins.WORLDS


def available_worlds() -> dict[str, Any]:
    """Installed Python worlds (entry points in group ``normsim.worlds``), by name."""
    return plugins.installed(WORLDS)


def make_world(scenario: Scenario | str, **overrides: Any) -> World:
    """Build the static world of a scenario (a name, a path or a loaded Scenario).

    A scenario with ``engine: NAME`` is built by the installed ``World`` subclass of that name
    (its ``env_class`` simulates it); every other scenario by the generic engine.
    """
    sc = as_scenario(scenario, overrides or None)
    if sc.engine is None:
        return World(sc)
    point = available_worlds().get(sc.engine)
    if point is None:
        names = ", ".join(sorted(available_worlds())) or "none installed"
        raise sc.error(("engine",), f"no world '{sc.engine}' in the entry-point group {WORLDS} (installed: {names})")
    return point.load()(sc)


def make_env(scenario: Scenario | str | World, render_mode: str | None = None, **overrides: Any) -> NormEnv:
    """The scenario as a ``pettingzoo.ParallelEnv``; ``make_aec_env`` gives the AEC form."""
    world = scenario if isinstance(scenario, World) else make_world(scenario, **overrides)
    return getattr(world, "env_class", NormEnv)(world, render_mode=render_mode)


def make_aec_env(scenario: Scenario | str | World, render_mode: str | None = None, **overrides: Any):
    return parallel_to_aec(make_env(scenario, render_mode=render_mode, **overrides))


def scripted_policy(env: NormEnv, agent: str) -> ScriptedPolicy:
    """The default policy of a human agent: its kind's declared ``policy``."""
    if agent not in env.unwrapped.agent_of:
        raise KeyError(f"no human agent '{agent}' (agents: {', '.join(env.unwrapped.possible_agents[1:]) or 'none'})")
    return ScriptedPolicy()


__all__ = [
    "ROBOT", "KindLayout", "LearningProblem", "NormEnv", "NormInstance", "RewardSpec", "ScriptedPolicy", "TabularMDP",
    "World", "available_worlds", "make_aec_env", "make_env", "make_world", "scripted_policy",
]
