"""Demonstrations: flat arrays indexed by episode offsets, the data type every learner reads, and its one
validity check against a learning problem. Imports only numpy."""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from normsim.core.problem import LearningProblem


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
    provenance: dict = field(default_factory=dict)  # provenance.demos_provenance of the world; {} if unknown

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
            provenance=self.provenance,
        )


def demonstration_problems(demos: Demonstrations, problem: LearningProblem) -> list[tuple[str, str]]:
    """What makes ``demos`` unusable on ``problem`` (field, message), in the order they would fail; [] if none.

    Status columns of a context are scaled to [0, 1]; the places of moving entities (``problem.places``) are cells."""
    mdp, context_size = problem.mdp, problem.context_size
    problems = []
    if not demos.n_steps:
        problems.append(("states", f"no steps to learn from ({demos.n_episodes} episodes, all empty)"))
    if demos.contexts.ndim != 2 or demos.contexts.shape[1] != context_size:
        columns = demos.contexts.shape[1] if demos.contexts.ndim == 2 else demos.contexts.shape
        problems.append(("contexts", f"{columns} context columns, the scenario has {context_size}"))
    elif demos.n_steps:
        scaled = np.ones(context_size, bool)
        if problem.places is not None:
            scaled[problem.places.column:problem.places.column + 2 * problem.places.count] = False
        status, places = demos.contexts[:, scaled], demos.contexts[:, ~scaled]
        inside = (status >= 0.0) & (status <= 1.0)  # NaN too
        on_grid = (places >= 0.0) & (places <= mdp.cells.max(initial=0)) & (places == np.round(places))
        if not inside.all():
            problems.append(("contexts", f"a context value of {status[~inside][0]:g}, outside the [0, 1] every "
                                         f"context field is scaled to"))
        elif not on_grid.all():
            problems.append(("contexts", f"a moving entity's place {places[~on_grid][0]:g} is no cell of the grid"))
    for key, size in (("states", mdp.n_states), ("actions", mdp.n_actions)):
        values = np.asarray(getattr(demos, key))
        if demos.n_steps and (values.min() < 0 or values.max() >= size):
            bad = values.max() if values.max() >= size else values.min()
            problems.append((key, f"{key[:-1]} {bad} outside the scenario's {size} {key}"))
    if not problems and not mdp.valid[demos.states, demos.actions].all():  # (indices checked above)
        problems.append(("actions", "some actions are invalid in their states: demonstrations of another scenario?"))
    return problems
