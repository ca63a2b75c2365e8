"""The worlds keep PettingZoo's API contract, are seeded, and follow their scenario files."""
from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test, render_test

import normsim
from normsim.worlds import make_aec_env, make_env, make_world

SCENARIOS = ("cocktail_party", "marathon", "hospital_ward")
CASES = [(name, n) for name in SCENARIOS for n in (1, 2, 5)]


@pytest.fixture(scope="module")
def worlds():
    return {case: make_world(case[0], objects=case[1]) for case in CASES}


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0]}-{c[1]}")
def test_parallel_api(worlds, case):
    parallel_api_test(make_env(worlds[case]), num_cycles=300)


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0]}-{c[1]}")
def test_parallel_seed(worlds, case):
    parallel_seed_test(lambda: make_env(worlds[case]), num_cycles=100)


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0]}-{c[1]}")
def test_aec_api(worlds, case):
    api_test(make_aec_env(worlds[case]), num_cycles=100)


@pytest.mark.parametrize("name", SCENARIOS)
def test_render(worlds, name):
    world = worlds[(name, 2)]
    render_test(lambda render_mode=None: make_aec_env(world, render_mode=render_mode))


def test_agents_and_context():
    env = make_env("cocktail_party", objects=3)
    obs, _ = env.reset(seed=3)
    assert env.possible_agents == ["robot", "guest_0", "guest_1", "guest_2"]
    robot = obs["robot"]
    assert robot["observation"].dtype == np.float32 and robot["observation"].shape == (2 + 3,)
    assert tuple(robot["observation"][:2]) == (4, 0)
    assert robot["action_mask"].tolist() == [1, 1, 1, 0, 1]  # right, left, up, (down off the grid), stay
    assert make_env("marathon").possible_agents == ["robot", "runner"]
    assert make_env("hospital_ward", objects=2).possible_agents == ["robot", "patient_0", "patient_1"]


def test_a_masked_move_leaves_the_robot_in_place():
    env = make_env("cocktail_party")
    env.reset(seed=0)
    _, _, _, _, infos = env.step({"robot": 3, "guest_0": 0, "guest_1": 0})  # down, off the grid
    assert env.robot_cell == (4, 0) and infos["robot"]["masked_action"] == "down"
    _, _, _, _, infos = env.step({"robot": 0, "guest_0": 0, "guest_1": 0})
    assert env.robot_cell != (4, 0) and "masked_action" not in infos["robot"]
    with pytest.raises(ValueError, match="outside the action space"):
        env.step({"robot": 9, "guest_0": 0, "guest_1": 0})


def test_tabular_view_matches_the_env():
    world = make_world("cocktail_party", objects=2)
    mdp = world.mdp
    assert mdp.n_states == 225 and mdp.n_actions == 5
    assert mdp.feature_names == ("at_goal", "at_guest[0]", "at_guest[1]")
    assert mdp.features[world.state_of(1, 10), 1] == 1 and mdp.features[world.state_of(14, 14), 0] == 1
    assert [r.name for r in world.rewards] == ["domain", "serve_guest[0]", "serve_guest[1]", "do_not_disturb[0]", "do_not_disturb[1]"]
    env = make_env(world)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(30):
        before = env.state_index
        action = int(rng.choice(np.flatnonzero(mdp.valid[before])))
        env.step({"robot": action, "guest_0": 0, "guest_1": 0})
        assert env.state_index == mdp.next_state[before, action]
        if not env.agents:
            break


def test_marathon_features_follow_the_paper():
    world = make_world("marathon", objects=5)
    near = world.mdp.features[:, 2]  # proximity to location 0 at (0, 9), after at_goal and progress
    assert near[world.state_of(0, 9)] == 1.0
    assert near[world.state_of(1, 3)] == 0.5 and near[world.state_of(2, 5)] == 0.0 and near[world.state_of(0, 10)] == 0.0
    assert world.mdp.terminal[world.state_of(2, 39)] and not world.mdp.terminal[world.state_of(2, 38)]


def test_many_objects_get_distinct_cells():
    for name, n in (("cocktail_party", 20), ("marathon", 20), ("hospital_ward", 20)):
        world = make_world(name, objects=n)
        cells = world.fixed_cells
        assert len({tuple(c) for c in cells.tolist()}) == len(cells) >= n


def test_guests_follow_their_schedule():
    env = make_env("cocktail_party", objects=2, **{"params.want_duration": 5})
    env.reset(seed=1)
    guests = env.status["guest"]
    starts = guests["want_start"].copy()
    seen = []
    while env.agents and env.t < 40:
        seen.append(guests["wants"].copy())
        env.step({"robot": 4, **{a: env.scripted_action(a) for a in ("guest_0", "guest_1")}})
        guests = env.status["guest"]
    seen = np.array(seen)
    for i in range(2):
        assert seen[:, i].sum() == 5 and seen[starts[i], i] and not seen[starts[i] + 5, i]


def test_public_api():
    assert normsim.load_scenario("cocktail_party", overrides={"objects": 5}).objects == 5
    assert isinstance(normsim.make_env("marathon"), normsim.worlds.NormEnv)
