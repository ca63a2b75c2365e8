"""The norm-driven expert, read entirely from the norm file.

Each step it (1) switches norm instances on and off by their CEL activation and
deactivation, (2) keeps one obligation when several compete (highest priority,
then the nearest entity), (3) weights the domain task and every active
instance equally (the weights lie in the simplex, as the paper's phi_a does),
and (4) acts Boltzmann on Qbar(s, a | c) = sum_k w_k Q*_k(s, a), where Q*_k is
the soft value iteration of reward k = sign(modality) * sanction * target.
"""
from __future__ import annotations

from dataclasses import dataclass, field
import weakref

import numpy as np

from normsim.planning import solve_q
from normsim.worlds import NormEnv, World

OBLIGATION, PROHIBITION, PERMISSION = "obligation", "prohibition", "permission"


@dataclass
class NormTally:
    """Compliance counts of one norm over any number of episodes."""

    modality: str
    activated: int = 0
    fulfilled: int = 0
    violated: int = 0

    def as_dict(self) -> dict[str, int | str | float]:
        judged = self.fulfilled + self.violated
        return {
            "modality": self.modality,
            "activated": self.activated,
            "fulfilled": self.fulfilled,
            "violated": self.violated,
            "compliance": self.fulfilled / judged if judged else float("nan"),
        }


@dataclass
class NormMonitor:
    """Tracks every norm instance's activation along an episode and judges compliance.

    An activation period of an obligation is fulfilled when the robot reaches a full
    target value (1) while it is active, and violated if it ends first. A prohibition's
    period is violated when the robot reaches a full target value while it is active,
    and fulfilled if it ends (or the episode ends) without that. Permissions are counted
    only as activated.
    """

    world: World
    tallies: dict[str, NormTally] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for norm in self.world.norm_set.norms:
            self.tallies.setdefault(norm.id, NormTally(norm.modality))
        self.reset()

    def reset(self) -> None:
        k = len(self.world.instances)
        self.active = np.zeros(k, bool)
        self.judged = np.zeros(k, bool)  # this period already fulfilled or violated
        self.events: list[tuple[str, str, int | None]] = []  # (event, norm id, entity) of the last step
        # This episode's counts per instance: activation periods, fulfilled, violated.
        self.periods = np.zeros(k, np.int64)
        self.fulfilled = np.zeros(k, np.int64)
        self.violated = np.zeros(k, np.int64)

    def observe(self, env: NormEnv) -> np.ndarray:
        """Switch instances on or off on the current state and context; returns the active mask.

        Each norm's activation and deactivation are evaluated once for all entities of its kind.
        """
        self.events = []
        changed: list[tuple[int, bool]] = []
        for (block, *_), (on, off) in zip(self.world.norm_switches, env.unwrapped.norm_switches(self.world)):
            active = self.active[block]
            changed += [(block.start + j, False) for j in np.flatnonzero(active & off)]
            changed += [(block.start + j, True) for j in np.flatnonzero(~active & on)]
        for j, opening in sorted(changed):
            if opening:
                self.active[j], self.judged[j] = True, False
                self.periods[j] += 1
                self.tallies[self.world.instances[j].norm.id].activated += 1
                self._event("activated", j)
            else:
                self._close(j)
        return self.active

    def judge(self, state: int) -> None:
        """Judge the robot's arrival in ``state`` against the instances active when it acted."""
        reached = self.world.targets[1:, state] >= 1.0
        for j in np.flatnonzero(self.active & reached & ~self.judged):
            modality = self.world.instances[j].norm.modality
            if modality == OBLIGATION:
                self._settle(j, fulfilled=True)
            elif modality == PROHIBITION:
                self._settle(j, fulfilled=False)

    def finish(self) -> None:
        """End of episode: open prohibitions were kept; open obligations stay unjudged."""
        for j in np.flatnonzero(self.active & ~self.judged):
            if self.world.instances[j].norm.modality == PROHIBITION:
                self._settle(j, fulfilled=True)
        self.active[:] = False

    def _close(self, j: int) -> None:
        if not self.judged[j]:
            modality = self.world.instances[j].norm.modality
            if modality == OBLIGATION:
                self._settle(j, fulfilled=False)
            elif modality == PROHIBITION:
                self._settle(j, fulfilled=True)
        self.active[j] = False
        self._event("deactivated", j)

    def _settle(self, j: int, fulfilled: bool) -> None:
        self.judged[j] = True
        tally = self.tallies[self.world.instances[j].norm.id]
        if fulfilled:
            tally.fulfilled += 1
            self.fulfilled[j] += 1
        else:
            tally.violated += 1
            self.violated[j] += 1
        self._event("fulfilled" if fulfilled else "violated", j)

    def _event(self, what: str, j: int) -> None:
        inst = self.world.instances[j]
        self.events.append((what, inst.norm.id, inst.local))

    def report(self) -> dict[str, dict]:
        return {norm_id: tally.as_dict() for norm_id, tally in self.tallies.items()}

    def episode_counts(self) -> dict[str, np.ndarray]:
        """This episode's per-instance counts ([K] each): ``periods``, ``fulfilled``, ``violated``."""
        return {"periods": self.periods.copy(), "fulfilled": self.fulfilled.copy(), "violated": self.violated.copy()}


def norm_weights(world: World, active: np.ndarray, robot_cell: tuple[int, int]) -> np.ndarray:
    """[K + 1] simplex weights: the domain, one winning obligation, every active prohibition."""
    instances = world.instances
    weights = np.zeros(len(instances) + 1)
    weights[0] = 1.0
    obligations = [j for j in np.flatnonzero(active) if instances[j].norm.modality == OBLIGATION]
    if obligations:
        gap = world.instance_cells - np.asarray(robot_cell, float)
        distance = np.nan_to_num(np.hypot(gap[:, 0], gap[:, 1]), nan=0.0)  # a global instance is everywhere
        rank = lambda j: (-instances[j].norm.priority, distance[j], j)  # noqa: E731
        weights[1 + min(obligations, key=rank)] = 1.0
    for j in np.flatnonzero(active):
        if instances[j].norm.modality == PROHIBITION:
            weights[1 + j] = 1.0
    return weights / weights.sum()


_EXPERT_Q: "weakref.WeakKeyDictionary[World, np.ndarray]" = weakref.WeakKeyDictionary()


def expert_q(world: World) -> np.ndarray:
    """[K + 1, S, A] soft Q of every true reward function, solved once per world."""
    if world not in _EXPERT_Q:
        _EXPERT_Q[world] = solve_q(world.mdp, world.expert_rewards, world.scenario.expert_beta)
    return _EXPERT_Q[world]


class NormExpert:
    """The robot policy that follows the norm file (attach with ``reset(env, agent, rng)``)."""

    def __init__(self, world: World, beta: float | None = None):
        self.world = world
        self.beta = world.scenario.expert_beta if beta is None else beta
        self.q = expert_q(world)  # [K + 1, S, A]
        self.monitor = NormMonitor(world)

    def reset(self, env: NormEnv, agent: str, rng: np.random.Generator) -> None:
        self.env, self.rng = env, rng
        self.monitor.reset()

    def action_probabilities(self) -> np.ndarray:
        env = self.env
        active = self.monitor.observe(env)
        weights = norm_weights(self.world, active, env.robot_cell)
        env.reward_weights = weights  # shown by the env's pictures
        s = env.state_index
        logits = self.beta * np.tensordot(weights, self.q[:, s, :], axes=1)
        logits = np.where(self.world.mdp.valid[s], logits, -np.inf)
        p = np.exp(logits - logits.max())
        return p / p.sum()

    def act(self, observation) -> int:
        p = self.action_probabilities()
        return int(self.rng.choice(len(p), p=p))
