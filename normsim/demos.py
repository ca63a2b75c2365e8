"""Demonstrations: flat arrays indexed by episode offsets, the data type every learner reads."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Demonstrations:
    """Steps of episode ``e`` are ``offsets[e]:offsets[e + 1]`` in every per-step array."""

    offsets: np.ndarray  # [E + 1] int64
    states: np.ndarray  # [T] int64, the robot's state index
    contexts: np.ndarray  # [T, C] float32, the humans' statuses the robot saw
    actions: np.ndarray  # [T] int64, the robot's action
    outcomes: dict[str, np.ndarray] = field(default_factory=dict)  # per-episode scores, [E, N]
    scenario: str = ""  # the resolved scenario, as YAML text
    seed: int = 0

    @property
    def n_episodes(self) -> int:
        return len(self.offsets) - 1

    @property
    def n_steps(self) -> int:
        return len(self.states)

    def episodes(self, index: np.ndarray | slice) -> "Demonstrations":
        """A subset of whole episodes, as a new Demonstrations."""
        chosen = np.arange(self.n_episodes)[index]
        steps = np.concatenate([np.arange(self.offsets[e], self.offsets[e + 1]) for e in chosen]) if len(chosen) else np.zeros(0, np.int64)
        lengths = self.offsets[chosen + 1] - self.offsets[chosen]
        return Demonstrations(
            offsets=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
            states=self.states[steps],
            contexts=self.contexts[steps],
            actions=self.actions[steps],
            outcomes={k: v[chosen] for k, v in self.outcomes.items()},
            scenario=self.scenario,
            seed=self.seed,
        )
