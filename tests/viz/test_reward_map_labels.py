"""Reward maps say what they show: each panel is named by the norm target its function pays (as
``export-norms`` reads it) or called unlabelled, under the default ``structured=false``; every entity
kind has its own marker in the legend."""
from __future__ import annotations

import numpy as np
import pytest

from normsim.evaluation.rollout import rollout
from normsim.readout import reward_labels
from normsim.learners.cnirl import CNIRL
from normsim.testing import check_plot, random_scenario
from normsim.viz import plot_reward_maps
from normsim.viz.plots import KIND_MARKERS
from normsim.worlds import make_world

SHIPPED = (("cocktail_party", 2), ("marathon", 1), ("hospital_ward", 3))
GENERATED = (0, 3)


def trained_rewards(world, iterations: int = 80) -> np.ndarray:
    demos = rollout(world, episodes=60, seed=0, record=True).demos
    learner = CNIRL(world.problem(), seed=0)
    learner.setup(demos)
    for _ in range(iterations):
        learner.train_step()
    return learner.rewards()


def check_labels(world, rewards: np.ndarray) -> int:
    """Each label names what peaks where its panel does; returns how many panels are labelled."""
    by_name = {inst.name: inst for inst in world.instances}
    labelled = 0
    for k, (label, reward) in enumerate(zip(reward_labels(world, rewards), rewards)):
        deviation = reward - np.median(reward)
        peak = int(np.argmax(np.abs(deviation)))
        up = deviation[peak] > 0
        if label == f"function {k} (unlabelled)":
            continue
        labelled += 1
        if label == "domain":
            assert up and world.goal[peak], (k, label)
            continue
        inst = by_name[label]  # a real norm instance of the scenario's file ...
        assert world.targets[inst.index][peak] >= 1.0, (k, label, world.mdp.cells[peak])  # ... whose target is full there
        assert up == (inst.norm.modality == "obligation"), (k, label, "the sign is the modality's")
    return labelled


@pytest.mark.parametrize("name,objects", SHIPPED)
def test_shipped_reward_maps_name_what_they_show(name, objects):
    world = make_world(name, objects=objects)
    rewards = trained_rewards(world)
    assert check_labels(world, rewards) >= len(rewards) // 2  # most panels say what they show


@pytest.mark.parametrize("seed", GENERATED)
def test_generated_reward_maps_name_what_they_show(seed, tmp_path):
    world = random_scenario(seed, tmp_path, max_width=10).world()
    rewards = trained_rewards(world)
    assert check_labels(world, rewards) >= len(rewards) // 2


def test_a_function_that_pays_no_target_is_unlabelled():
    world = make_world("hospital_ward", objects=3)
    rewards = np.zeros((len(world.rewards), world.mdp.n_states))
    empty = next(s for s in range(world.mdp.n_states) if not world.targets[:, s].any() and not world.goal[s])
    rewards[0, empty] = 5.0  # a peak on a cell no norm targets
    patient = world.instances[0]  # answer_call[0]: pays its patient's cell
    rewards[1, world.targets[patient.index] >= 1] = 2.0
    labels = reward_labels(world, rewards)
    assert labels[0] == "function 0 (unlabelled)"
    assert labels[1] == patient.name


def test_every_kind_has_its_own_marker_in_the_legend(tmp_path):
    world = make_world("hospital_ward", objects=3)
    grid = world.scenario.grid
    rewards = np.random.default_rng(0).normal(size=(3, grid.width * grid.height))
    maps = rewards.reshape(3, grid.height, grid.width).transpose(0, 2, 1)
    cells = {k.name: k.cells.tolist() for k in world.kinds.values()}
    legend = plot_reward_maps(maps, ["a", "b", "c"], tmp_path / "maps.png", goal_cells=world.scenario.domain.goal,
                              entity_cells=cells)
    assert legend == ["patient", "fire_exit", "goal"]
    assert KIND_MARKERS[0] != KIND_MARKERS[1]
    check_plot(tmp_path / "maps.png")
