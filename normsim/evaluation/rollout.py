"""Multi-agent rollouts: every agent gets a policy, scripted or learned."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable, Iterator, Mapping, Protocol

import numpy as np

from normsim.core.demonstrations import Demonstrations
from normsim.evaluation.metrics import judge, score
from normsim.evaluation.judging import NormMonitor, judged_step
from normsim.expert import NormExpert
from normsim.progress import progress as progress_bar
from normsim.worlds import ROBOT, NormEnv, World, make_env, scripted_policy


class AgentPolicy(Protocol):
    """What a rollout needs of any agent's policy."""

    def reset(self, env: NormEnv, agent: str, rng: np.random.Generator) -> None: ...

    def act(self, observation: Any) -> int: ...


class LearnerPolicy:
    """Adapts a fitted learner (``action_probabilities(states, contexts)``) to a robot policy."""

    def __init__(self, learner: Any, world: World):
        self.learner, self.world = learner, world

    def reset(self, env: NormEnv, agent: str, rng: np.random.Generator) -> None:
        self.env, self.rng = env, rng

    def act(self, observation: dict[str, np.ndarray]) -> int:
        context = observation["observation"][None, 2:]
        p = self.learner.action_probabilities(np.array([self.env.state_index]), context)[0]
        return int(self.rng.choice(len(p), p=p / p.sum()))


class RandomPolicy:
    """Uniform over the valid actions."""

    def reset(self, env: NormEnv, agent: str, rng: np.random.Generator) -> None:
        self.env, self.agent, self.rng = env, agent, rng

    def act(self, observation: Any) -> int:
        if isinstance(observation, dict) and "action_mask" in observation:
            return int(self.rng.choice(np.flatnonzero(observation["action_mask"])))
        return int(self.rng.integers(self.env.action_space(self.agent).n))


@dataclass
class RolloutResult:
    outcomes: dict[str, np.ndarray]  # per-episode, per-instance norm counts (periods, fulfilled, violated), [E, K]
    metrics: dict[str, float]  # the scenario's declared metrics (help and avoid-failure rates)
    norms: dict[str, dict]  # the compliance report, keyed by norm id
    lengths: np.ndarray  # [E] steps
    demos: Demonstrations | None = None
    frames: list[np.ndarray] = field(default_factory=list)

    def summary(self) -> dict[str, Any]:
        return {**self.metrics, "episodes": len(self.lengths), "mean_length": float(self.lengths.mean()), "norms": self.norms}


# Seed streams of their own: held-out evaluation and export's activation fit never replay the demonstrations' episodes.
EVAL_SEED_OFFSET = 1_000_003
EXPORT_SEED_OFFSET = 2_000_003


def episode_seed(seed: int, episode: int) -> int:
    """Independent, reproducible seeds per episode (SeedSequence, not seed + episode)."""
    return int(np.random.SeedSequence([seed, episode]).generate_state(1)[0])


def start_episode(env: Any, policies: Mapping[str, AgentPolicy], seed: int, episode: int) -> dict:
    """Reset ``env`` (a NormEnv or a wrapper of one) for episode ``episode`` of ``seed``'s stream and each policy
    with its own generator (an agent's index in ``possible_agents``), so every loop over episodes replays the same
    human plans; the first observations."""
    s = episode_seed(seed, episode)
    observations, _ = env.reset(seed=s)
    inner = env.unwrapped
    for agent, policy in policies.items():
        policy.reset(inner, agent, np.random.default_rng([s, inner.possible_agents.index(agent)]))
    return observations


class CallablePolicy:
    """A robot given as ``act(observation) -> action`` (an SB3 model's predict, a lambda), as a policy."""

    def __init__(self, act: Callable[[Any], int]):
        self._act = act

    def reset(self, env: NormEnv, agent: str, rng: np.random.Generator) -> None:
        pass

    def act(self, observation: Any) -> int:
        return int(self._act(observation))


def play(env: Any, policies: Mapping[str, AgentPolicy], seed: int, episodes: int) -> Iterator[tuple[int, dict, dict]]:
    """Episodes 0 .. ``episodes - 1`` of ``seed``'s stream on ``env`` (a NormEnv or a wrapper of one: a
    ComplianceWrapper judges as it steps), every agent acting by its policy: yields ``(episode, observations,
    actions)`` before each joint action, which it then takes. The loop of ``audit`` and ``readout.held_out``."""
    for episode in range(episodes):
        observations = start_episode(env, policies, seed, episode)
        while env.agents:
            actions = {agent: policies[agent].act(observations[agent]) for agent in env.agents}
            yield episode, observations, actions
            observations, *_ = env.step(actions)


def rollout(
    world: World,
    robot: AgentPolicy | None = None,
    *,
    episodes: int,
    seed: int = 0,
    humans: Mapping[str, AgentPolicy] | None = None,
    record: bool = False,
    render_episodes: int = 0,
    progress: bool = False,
) -> RolloutResult:
    """Run ``episodes`` episodes; the robot follows the norm expert unless another policy is given."""
    env = make_env(world, render_mode="rgb_array" if render_episodes else None)
    policies: dict[str, AgentPolicy] = {ROBOT: robot if robot is not None else NormExpert(world)}
    for agent in env.possible_agents[1:]:
        policies[agent] = (humans or {}).get(agent) or scripted_policy(env, agent)
    monitor = NormMonitor(world)
    referee = judge(world)  # the metrics' norms: the scenario's own, even when the robot follows another file
    judging = monitor if referee is world else NormMonitor(referee)
    monitors = [monitor] if judging is monitor else [monitor, judging]
    outcomes: list[dict[str, np.ndarray]] = []
    lengths, frames = [], []
    steps: dict[str, list] = {"states": [], "contexts": [], "actions": []}
    bar = progress_bar(total=episodes, desc="episodes", unit="ep", disable=not progress, leave=False)
    for e in range(episodes):
        observations = start_episode(env, policies, seed, e)
        for m in monitors:
            m.reset()
        length = 0
        while env.agents:
            if e < render_episodes:
                frames.append(env.render())
            actions = {agent: policies[agent].act(observations[agent]) for agent in env.agents}
            if record:
                steps["states"].append(env.state_index)
                steps["contexts"].append(observations[ROBOT]["observation"][2:])
                steps["actions"].append(actions[ROBOT])
            _, (observations, *_) = judged_step(env, actions, monitors)
            length += 1
        if e < render_episodes:
            frames.append(env.render())
        outcomes.append(judging.episode_counts())
        lengths.append(length)
        bar.update(1)
    bar.close()
    stacked = {key: np.stack([o[key] for o in outcomes]) for key in outcomes[0]} if outcomes else {}
    demos = None
    if record:
        demos = Demonstrations(
            offsets=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
            states=np.asarray(steps["states"], np.int64),
            contexts=np.asarray(steps["contexts"], np.float32).reshape(len(steps["states"]), world.context_size),
            actions=np.asarray(steps["actions"], np.int64),
            outcomes=stacked,
            scenario=world.scenario.resolved_yaml(),
            seed=seed,
        )
    return RolloutResult(stacked, score(referee, stacked), monitor.report(), np.asarray(lengths), demos, frames)
