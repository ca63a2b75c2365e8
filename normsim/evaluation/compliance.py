"""Norm compliance as a PettingZoo wrapper: audit any policy, trained anywhere, against a norm file.

``ComplianceWrapper(env)`` is a ``pettingzoo.utils.BaseParallelWrapper`` around a
``NormEnv``. Each ``step`` it runs a ``NormMonitor`` exactly as ``rollout`` does: it switches
the norm instances on and off on the state and context the robot acted on (before the
inner step), then judges the robot's arrival (after it). The robot's ``infos`` then carry::

    infos["robot"]["norms"] = {
        "events": [{"event": "activated" | "deactivated" | "fulfilled" | "violated" | "dropped" | "used",
                    "norm": "serve_guest", "entity": 1}, ...],   # this step's, in order
        "active": [{"norm": "serve_guest", "entity": 1}, ...],   # instances active when the robot acted
    }

``entity`` is one numbering in both lists: the entity's index within its kind (the ``k`` of
``serve_guest[k]`` and of the agent ``guest_k``), ``None`` for a norm without ``for_each``.

Each activation period ends ``fulfilled``, ``violated`` (a prohibition reached, or an
obligation's deadline passed) or ``dropped`` (an obligation deactivated before either);
``used`` names a permission that lifted a prohibition the robot would have violated there.
On the last step of an episode the events also hold the end-of-episode verdicts (open
prohibitions are fulfilled). ``report()`` gives the counts over every episode since the
wrapper was made, in the form of ``rollout(...).norms``.

Auditing a policy trained by another RL library
------------------------------------------------
Nothing here needs to know how the policy was made. The robot's observation is a dict
``{"observation": [x, y, context...], "action_mask": [A]}``; give the library's policy that
(most libraries take the flattened ``observation`` plus the mask), step the wrapped env,
and read the verdicts::

    from normsim.worlds import make_env, make_world
    from normsim.evaluation.compliance import ComplianceWrapper

    world = make_world("cocktail_party", objects=5)
    env = ComplianceWrapper(make_env(world), norms="my_norms.yaml")  # audit against this file
    observations, _ = env.reset(seed=0)
    while env.agents:
        actions = {"robot": my_policy(observations["robot"])}         # e.g. model.predict(...)
        actions |= {a: env.unwrapped.scripted_action(a) for a in env.agents[1:]}  # scripted guests
        observations, _, _, _, infos = env.step(actions)
        for event in infos["robot"]["norms"]["events"]:
            ...                                                       # log, count, assert
    print(env.report())                                               # {norm id: activated, fulfilled, ...}

``norms`` (a norm file's path) audits against another norm file than the one the env's
scenario names: the simulation stays the env's, only the judge changes, so one trained
policy can be held against several norm files. ``audit(env, robot, episodes, seed)`` runs
that loop for any ``obs -> action`` callable with scripted humans.
"""
from __future__ import annotations

import os
from pathlib import Path
from typing import Any, Callable

import numpy as np
from pettingzoo.utils import BaseParallelWrapper

from normsim.evaluation.rollout import CallablePolicy, play
from normsim.evaluation.judging import NormMonitor, judged_step
from normsim.worlds import ROBOT, NormEnv, World, make_world, scripted_policy


class ComplianceWrapper(BaseParallelWrapper):
    """Adds each step's norm events and active instances to the robot's ``infos``."""

    def __init__(self, env: NormEnv, norms: str | os.PathLike | World | None = None) -> None:
        super().__init__(env)
        inner = env.unwrapped
        if not isinstance(inner, NormEnv):
            raise TypeError(f"ComplianceWrapper needs a normsim NormEnv, got {type(inner).__name__}")
        self.judge_world = _judge_world(inner.world, norms)
        self.monitor = NormMonitor(self.judge_world)

    def reset(self, seed: int | None = None, options: dict | None = None):
        observations, infos = self.env.reset(seed=seed, options=options)
        self.monitor.reset()
        return observations, infos

    def step(self, actions: dict[str, Any]):
        (active,), (observations, rewards, terminations, truncations, infos) = judged_step(self.env, actions, [self.monitor])
        events = self.monitor.events
        instances = self.judge_world.instances
        infos.setdefault(ROBOT, {})["norms"] = {
            "events": [{"event": what, "norm": norm, "entity": entity} for what, norm, entity in events],
            "active": [{"norm": instances[j].norm.id, "entity": instances[j].local} for j in np.flatnonzero(active)],
        }
        return observations, rewards, terminations, truncations, infos

    def report(self) -> dict[str, dict]:
        """Compliance counts of every episode so far, keyed by norm id (as ``rollout(...).norms``)."""
        return self.monitor.report()


def _judge_world(world: World, norms: str | os.PathLike | World | None) -> World:
    if norms is None:
        return world
    judge = norms if isinstance(norms, World) else make_world(world.scenario, norms=str(Path(norms).resolve()))
    if judge.scenario.name != world.scenario.name or not np.array_equal(judge.entity_cells, world.entity_cells):
        raise ValueError("the judging norms must belong to the same world and entities as the env")
    return judge


def audit(env: ComplianceWrapper, robot: Callable[[dict[str, np.ndarray]], int], episodes: int,
          seed: int = 0) -> dict[str, dict]:
    """Run ``episodes`` episodes with ``robot(observation) -> action`` and scripted humans; the report."""
    inner: NormEnv = env.unwrapped
    humans = {agent: scripted_policy(inner, agent) for agent in inner.possible_agents[1:]}
    for _ in play(env, {ROBOT: CallablePolicy(robot), **humans}, seed, episodes):  # rollout's stream: the same human plans
        pass  # the wrapper judges each step
    return env.report()
