"""Property tests over generated scenarios (``normsim.testing.random_scenario``): rooms nobody tuned for.

Each generated pair of files is written as YAML and loaded the way a user's file is. For each:
it validates (``normsim validate``), passes PettingZoo's parallel API and seed tests, its norm
report agrees with its metrics, and the expert does better than a random robot on every metric (or both are at its best).
A few seeds run in the default suite; ``-m slow`` runs many more.
"""
from __future__ import annotations

import math

import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from normsim import load_scenario
from normsim.evaluation.rollout import RandomPolicy, rollout
from normsim.testing import random_scenario
from normsim.validate import validate
from normsim.worlds import make_env

QUICK_SEEDS = (0, 1, 5)
MOVING_SEEDS = (3, 4)
SLOW_SEEDS = tuple(range(2, 42))
EPISODES = 20


def check_generated(seed: int, folder, max_width: int = 20, episodes: int = EPISODES, moving: bool = False) -> None:
    generated = random_scenario(seed, folder, max_width=max_width, moving=moving)
    found = validate([str(generated.scenario_path)])
    assert found.problems == [] and found.warnings == [], (found.problems, found.warnings, generated.traits)
    scenario = load_scenario(str(generated.scenario_path))  # the user's path: by file name
    assert 6 <= scenario.grid.width <= max_width and 1 + moving <= len(scenario.entities) <= 3 + moving
    world = generated.world()

    parallel_api_test(make_env(world), num_cycles=60)
    parallel_seed_test(lambda: make_env(world), num_cycles=30)

    expert = rollout(world, episodes=episodes, seed=seed)
    _report_agrees_with_metrics(world, expert)
    random = rollout(world, RandomPolicy(), episodes=episodes, seed=seed)
    for name, metric in world.scenario.metrics.items():
        e, r = expert.metrics[name], random.metrics[name]
        assert not math.isnan(e), (name, generated.traits)
        if math.isnan(r):  # the random robot never opened a period: nothing to compare on
            continue
        best = 1.0 if metric.better == "higher" else 0.0
        better = (e > r if metric.better == "higher" else e < r) or e == r == best  # a tie only at the best there is
        assert better, f"seed {seed}: the expert's {name} {e:.3f} is not better than a random robot's {r:.3f} ({generated.traits})"


def _report_agrees_with_metrics(world, result) -> None:
    """The compliance report (per norm, summed over episodes) and the metrics (from per-episode counts) say the same."""
    blocks = {world.norm_set.norms[n].id: block for n, block in world.norm_blocks}
    for norm_id, block in blocks.items():
        report = result.norms[norm_id]
        assert report["activated"] == result.outcomes["periods"][:, block].sum(), norm_id
        for count in ("fulfilled", "violated"):
            assert report[count] == result.outcomes[count][:, block].sum(), (norm_id, count)
    for name, metric in world.scenario.metrics.items():
        report = result.norms[metric.norm]
        if metric.per == "period":
            expected = report[metric.count] / report["activated"] if report["activated"] else math.nan
        else:
            events = result.outcomes[metric.count][:, blocks[metric.norm]]
            opened = result.outcomes["periods"][:, blocks[metric.norm]] > 0
            expected = ((events > 0) & opened).sum() / opened.sum() if opened.any() else math.nan
        assert np.isclose(result.metrics[name], expected, equal_nan=True), (name, result.metrics[name], expected)


@pytest.mark.parametrize("seed", QUICK_SEEDS)
def test_a_generated_scenario_holds(seed, tmp_path):
    check_generated(seed, tmp_path, max_width=10)


@pytest.mark.slow
@pytest.mark.parametrize("seed", SLOW_SEEDS)
def test_many_generated_scenarios_hold(seed, tmp_path):
    check_generated(seed, tmp_path, episodes=40)


def test_the_generator_covers_the_language(tmp_path):
    """Over 40 seeds every promised feature appears: grid widths 6-20, 1-3 kinds, agents and not, every status
    type, probabilities in policies and rules, every modality, global norms, deadline, lifts, repair."""
    texts, traits = [], []
    for seed in range(40):
        g = random_scenario(seed, tmp_path / str(seed))
        texts.append(g.scenario_path.read_text() + g.norms_path.read_text())
        traits.append(g.traits)
    text = "\n".join(texts)
    widths = {t["grid"][0] for t in traits}
    assert min(widths) <= 7 and max(widths) >= 18
    assert {len(t["kinds"]) for t in traits} == {1, 2, 3}
    for needle in ("type: bool", "type: int", "type: float", "agent: true", "probability: params.", "modality: obligation",
                   "modality: prohibition", "modality: permission", "deadline:", "lifts:", "repair:", "stay_out_of_zone"):
        assert needle in text, needle
    assert any(len(t["kinds"]) > 1 and "hazard" in t["kinds"] for t in traits)  # a kind that is no agent
    again = random_scenario(7, tmp_path / "again")
    assert again.scenario_path.read_text() + again.norms_path.read_text() == texts[7]  # reproducible by seed


@pytest.mark.parametrize("seed", MOVING_SEEDS)
def test_a_generated_scenario_with_walkers_holds(seed, tmp_path):
    check_generated(seed, tmp_path, max_width=10, moving=True)


@pytest.mark.slow
@pytest.mark.parametrize("seed", SLOW_SEEDS[:20])
def test_many_generated_scenarios_with_walkers_hold(seed, tmp_path):
    check_generated(seed, tmp_path, episodes=40, moving=True)


def test_walkers_join_the_same_room_and_their_norm_follows_them(tmp_path):
    """``moving=True`` adds walkers to the room ``moving=False`` draws (every other kind on its cells), and
    their prohibition is on where they are now: after they step, its target row is on their new cells."""
    still, walking = random_scenario(4, tmp_path / "still"), random_scenario(4, tmp_path / "walking", moving=True)
    a, b = load_scenario(str(still.scenario_path)), load_scenario(str(walking.scenario_path))
    assert set(b.entities) == set(a.entities) | {"walker"}
    assert all(b.entities[k].cells == a.entities[k].cells for k in a.entities)
    world = walking.world()
    assert world.places.moving and not still.world().places.moving
    env = make_env(world)
    env.reset(seed=0)
    for _ in range(6):
        env.step({agent: env.action_space(agent).sample() for agent in env.agents})
    places = world.places.now(env)
    walker = [j for j, i in enumerate(world.instances) if i.norm.id == "keep_off_walker"]
    on = world.places.targets(places)[1:][walker] >= 1.0  # [walkers, S]
    cells = places.astype(int)
    assert [np.flatnonzero(row).tolist() for row in on] == [[world.state_of(x, y)] for x, y in cells]
