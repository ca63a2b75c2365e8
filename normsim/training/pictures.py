"""The pictures of a trained model: its reward maps, its activation along a demonstration, the training curve."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from normsim.core.demonstrations import Demonstrations
from normsim.learners import Learner
from normsim.training.folder import read_metrics
from normsim.worlds import World


def save_pictures(world: World, learner: Learner, demos: Demonstrations, out: Path) -> list[Path]:
    """Reward maps of every reward function, the activation along one episode, the training curve."""
    from normsim.viz import plot_activation, plot_reward_maps, plot_training_curve

    from normsim.readout import reward_labels

    grid, names = world.scenario.grid, [r.name for r in world.rewards]
    saved = []
    try:
        rewards = learner.rewards()
        maps = rewards.reshape(len(names), grid.height, grid.width).transpose(0, 2, 1)
        # each panel named by the norm target its function pays, not by its slot (slots are interchangeable)
        plot_reward_maps(maps, reward_labels(world, rewards), out / "reward_maps.png", goal_cells=world.scenario.domain.goal,
                         entity_cells={k.name: k.cells.tolist() for k in world.kinds.values() if not k.spec.moves})
        saved.append(out / "reward_maps.png")
    except NotImplementedError:
        pass
    try:
        episode = int(np.argmax(np.diff(demos.offsets)))  # the longest demonstration shows most switches
        steps = slice(demos.offsets[episode], demos.offsets[episode + 1])
        plot_activation(learner.activations(demos.states[steps], demos.contexts[steps]), names,
                        out / "activation.png", title=f"learned activation along demonstration {episode}")
        saved.append(out / "activation.png")
    except NotImplementedError:
        pass
    rows = read_metrics(out / "metrics.jsonl", learner.iteration)
    if rows:
        plot_training_curve(rows, out / "training_curve.png", title=f"{learner.name} on {world.scenario.name}")
        saved.append(out / "training_curve.png")
    return saved
