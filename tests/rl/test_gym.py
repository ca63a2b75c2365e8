"""normsim.gym: the robot as a gymnasium Env (check_env, registered ids, the same episodes as rollout) and the learned reward."""
from __future__ import annotations

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import normsim.gym as normsim_gym
from normsim.evaluation.rollout import episode_seed, rollout
from normsim.gym import CellOneHot, CellThermometer, EntityOffsets, LearnedReward, RobotEnv, entity_offsets, env_id
from normsim.worlds import make_world

from paths import ROOT

SHIPPED = sorted(path.stem for path in (ROOT / "scenarios").glob("*.yaml"))


def test_every_shipped_scenario_is_registered():
    assert sorted(normsim_gym.ENV_IDS) == sorted(env_id(name) for name in SHIPPED)
    assert env_id("cocktail_party") == "normsim/CocktailParty-v0" and env_id("hospital_ward") == "normsim/HospitalWard-v0"


@pytest.mark.parametrize("scenario", SHIPPED)
def test_check_env_passes(scenario):
    with_render = gymnasium.make(env_id(scenario), objects=2, render_mode="rgb_array").unwrapped  # with its spec
    check_env(with_render)  # renders too, in every render mode (an RGB frame, ANSI text)
    check_env(RobotEnv(scenario, objects=1), skip_render_check=True)


@pytest.mark.parametrize("scenario", SHIPPED)
def test_gymnasium_make_builds_each_id_with_its_objects(scenario):
    env = gymnasium.make(env_id(scenario), objects=3)
    world = env.unwrapped.world
    assert world.scenario.name == scenario and world.scenario.objects == 3
    assert env.observation_space.shape == (2 + world.context_size,) and env.action_space.n == world.mdp.n_actions
    observation, info = env.reset(seed=0)
    assert env.observation_space.contains(observation)
    assert np.array_equal(observation[2:], info["context"]) and info["action_mask"].dtype == bool
    assert tuple(observation[:2]) == tuple(world.mdp.cells[info["state"]])


@pytest.mark.parametrize("scenario", SHIPPED)
def test_cell_one_hot_marks_the_robots_cell_and_keeps_the_context(scenario):
    env = CellOneHot(RobotEnv(scenario, objects=2))
    check_env(env, skip_render_check=True)
    n_cells, context_size = env.unwrapped.world.mdp.n_states, env.unwrapped.world.context_size
    assert env.observation_space.shape == (n_cells + context_size,)
    observation, info = env.reset(seed=1)
    for action in [0, 2, 1, 3, 0]:
        assert np.flatnonzero(observation[:n_cells]).tolist() == [info["state"]]
        assert np.array_equal(observation[n_cells:], info["context"])
        observation, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break


@pytest.mark.parametrize("scenario", SHIPPED)
def test_cell_thermometer_codes_each_coordinate_and_keeps_the_context(scenario):
    env = CellThermometer(RobotEnv(scenario, objects=2))
    check_env(env, skip_render_check=True)
    width, height = np.asarray(env.unwrapped.world.mdp.cells).max(0) + 1
    observation, info = env.reset(seed=1)
    for action in [0, 2, 1, 3, 0]:
        x, y = env.unwrapped.world.mdp.cells[info["state"]]
        expected = [*(x >= np.arange(1, width)), *(y >= np.arange(1, height)), *info["context"]]
        assert np.array_equal(observation, np.asarray(expected, np.float32))
        observation, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            break


def test_the_party_at_five_guests():
    env = gymnasium.make("normsim/CocktailParty-v0", objects=5)
    assert env.unwrapped.world.scenario.objects == 5 and env.observation_space.shape[0] == 2 + env.unwrapped.world.context_size


def test_reset_seed_plays_rollouts_episode():
    """The expert's recorded actions, replayed here from the same episode seed, visit the same cells and contexts."""
    world = make_world("cocktail_party", objects=3)
    demos = rollout(world, episodes=2, seed=7, record=True).demos
    env = RobotEnv(world)
    for episode in range(2):
        steps = slice(demos.offsets[episode], demos.offsets[episode + 1])
        observation, info = env.reset(seed=episode_seed(7, episode))
        states, contexts = [], []
        for action in demos.actions[steps]:
            states.append(info["state"])
            contexts.append(info["context"])
            observation, reward, terminated, truncated, info = env.step(action)
        assert np.array_equal(states, demos.states[steps]) and np.array_equal(np.stack(contexts), demos.contexts[steps])
        assert terminated or truncated


class _Learned:
    """A stand-in learner with known reward maps and activations (so the mixture can be checked by hand)."""

    def __init__(self, n_rewards: int, n_states: int, context_size: int):
        self.maps = np.arange(n_rewards * n_states, dtype=np.float64).reshape(n_rewards, n_states) / n_states
        self.context_size = context_size

    def rewards(self):
        return self.maps

    def activations(self, states, contexts):
        weights = np.column_stack([1.0 + contexts.sum(1), np.ones((len(states), self.maps.shape[0] - 1))])
        return weights / weights.sum(1, keepdims=True)


def test_learned_reward_mixes_the_maps_of_the_cell_reached_by_the_activation_acted_on():
    inner = RobotEnv("cocktail_party", objects=2)
    fake = _Learned(len(inner.world.rewards), inner.world.mdp.n_states, inner.world.context_size)
    env = LearnedReward(inner, fake)
    _, info = env.reset(seed=3)
    for action in [0, 2, 0, 2, 4, 1]:
        state, context = info["state"], info["context"]
        alpha = fake.activations(np.array([state]), context[None])[0]
        _, reward, _, _, info = env.step(action)
        assert reward == pytest.approx(alpha @ fake.maps[:, info["state"]]) and info["learned_reward"] == reward
        assert "domain_reward" in info


def test_learned_reward_loads_a_model_folder(tmp_path):
    from normsim.training import TrainConfig, train

    world = make_world("cocktail_party", objects=1)
    demos = rollout(world, episodes=5, seed=0, record=True).demos
    learner = train(world, demos, tmp_path / "model", TrainConfig(iterations=2, pictures=False, progress=False))
    env = LearnedReward(RobotEnv(world), tmp_path / "model")
    check_env(env, skip_render_check=True)
    _, info = env.reset(seed=0)
    state, context = info["state"], info["context"]
    _, reward, _, _, info = env.step(0)
    alpha = learner.activations(np.array([state]), context[None])[0]
    assert reward == pytest.approx(float(alpha @ learner.rewards()[:, info["state"]]))
    assert np.isfinite(reward)


@pytest.mark.parametrize("scale", [None, 1.0])
def test_shaping_adds_the_models_own_value_as_a_potential(scale):
    """gamma Phi(s', c') - Phi(s, c), Phi = scale x the model's value on that step's context; scale 1 - gamma unless given."""
    import torch

    inner = RobotEnv("cocktail_party", objects=2)
    fake = _Learned(len(inner.world.rewards), inner.world.mdp.n_states, inner.world.context_size)
    q_maps = np.random.default_rng(0).normal(size=(len(inner.world.rewards), inner.world.mdp.n_states, inner.world.mdp.n_actions))
    fake._current_q = lambda: torch.as_tensor(q_maps)
    plain, shaped = LearnedReward(RobotEnv(inner.world), fake), LearnedReward(inner, fake, shaping=True, potential_scale=scale)
    gamma, valid = inner.world.scenario.gamma, inner.world.mdp.valid
    factor = 1.0 - gamma if scale is None else scale

    def phi(state, context):
        alpha = fake.activations(np.arange(len(valid)), np.broadcast_to(context, (len(valid), len(context))))
        return factor * np.where(valid, np.einsum("sk,ksa->sa", alpha, q_maps), -np.inf).max(1)[state]

    _, info = shaped.reset(seed=4)
    plain.reset(seed=4)
    for action in [0, 2, 2, 0, 4]:
        state, context = info["state"], info["context"]
        _, reward, terminated, _, info = shaped.step(action)
        _, base, *_ = plain.step(action)
        assert reward == pytest.approx(base + gamma * phi(info["state"], info["context"]) - phi(state, context))


def test_shaping_potential_is_zero_once_the_episode_terminates():
    """The step onto the terminal goal earns the learned reward minus Phi(s, c): no value beyond the end."""
    import torch

    inner = RobotEnv("cocktail_party", objects=2)
    fake = _Learned(len(inner.world.rewards), inner.world.mdp.n_states, inner.world.context_size)
    fake._current_q = lambda: torch.ones(len(inner.world.rewards), inner.world.mdp.n_states, inner.world.mdp.n_actions)
    plain, shaped = LearnedReward(RobotEnv(inner.world), fake), LearnedReward(inner, fake, shaping=True, potential_scale=2.0)
    gamma = inner.world.scenario.gamma
    _, info = shaped.reset(seed=0)
    plain.reset(seed=0)
    terminated = False
    for action in [0] * 10 + [2] * 14:  # right to x = 14, then up to the kitchen at (14, 14)
        _, reward, terminated, truncated, info = shaped.step(action)
        _, base, *_ = plain.step(action)
        assert not truncated
        assert reward == pytest.approx(base + (0.0 if terminated else gamma * 2.0) - 2.0)  # Phi = 2 x max Q = 2
    assert terminated


def _with_q(inner):
    """The stand-in learner with random per-function Q maps (what the advantage and the potential read)."""
    import torch

    fake = _Learned(len(inner.world.rewards), inner.world.mdp.n_states, inner.world.context_size)
    q_maps = np.random.default_rng(1).normal(size=(len(inner.world.rewards), inner.world.mdp.n_states, inner.world.mdp.n_actions))
    fake._current_q = lambda: torch.as_tensor(q_maps)
    return fake, q_maps


def test_advantage_form_pays_the_models_advantage_on_the_context_acted_on():
    """Qbar(s, a | c) - max over the allowed moves: 0 for the model's first choice, a move not allowed the least."""
    inner = RobotEnv("cocktail_party", objects=2)
    fake, q_maps = _with_q(inner)
    env = LearnedReward(inner, fake, form="advantage")
    valid = inner.world.mdp.valid
    _, info = env.reset(seed=2)
    for action in [1, 3, 0, 2, 2, 4, 0, 0]:  # from (4, 0): left, down (not allowed on the bottom row), ...
        state, context = info["state"], info["context"]
        alpha = fake.activations(np.array([state]), context[None])[0]
        mixed = alpha @ q_maps[:, state]
        allowed = mixed[valid[state]]
        expected = (mixed[action] if valid[state, action] else allowed.min()) - allowed.max()
        _, reward, _, _, info = env.step(action)
        assert reward == pytest.approx(expected) and reward <= 0.0
    with pytest.raises(ValueError, match="without shaping"):
        LearnedReward(RobotEnv(inner.world), fake, form="advantage", shaping=True)
    with pytest.raises(ValueError, match="form must be one of"):
        LearnedReward(RobotEnv(inner.world), fake, form="q")


def test_advantage_form_is_zero_only_for_the_models_best_move():
    inner = RobotEnv("cocktail_party", objects=2)
    fake, q_maps = _with_q(inner)
    valid = inner.world.mdp.valid
    for action in range(inner.world.mdp.n_actions):
        env = LearnedReward(RobotEnv(inner.world), fake, form="advantage")
        _, info = env.reset(seed=5)
        state, context = info["state"], info["context"]
        mixed = fake.activations(np.array([state]), context[None])[0] @ q_maps[:, state]
        best = int(np.argmax(np.where(valid[state], mixed, -np.inf)))
        _, reward, *_ = env.step(action)
        assert (reward == 0.0) == (action == best)


@pytest.mark.parametrize("scenario", ["cocktail_party", "concourse"])
def test_entity_offsets_say_where_each_entity_lies_from_the_robot_now(scenario):
    env = EntityOffsets(CellOneHot(RobotEnv(scenario, objects=2)))
    world, normenv = env.unwrapped.world, env.unwrapped.normenv
    grid = world.scenario.grid
    span = np.array([grid.width - 1, grid.height - 1], np.float64)
    observation, info = env.reset(seed=0)
    seen = set()
    for step in range(12):
        cell = np.asarray(world.mdp.cells[info["state"]], np.float64)
        places = np.concatenate([np.stack([normenv.status[k]["x"], normenv.status[k]["y"]], 1) for k in world.kinds])
        seen.add(places.tobytes())
        assert np.allclose(observation[-2 * world.n_entities:], ((places - cell) / span).ravel())
        raw = np.concatenate([cell, info["context"]])  # a PettingZoo robot observation's "observation"
        assert np.allclose(env.encode(raw, normenv.status), observation)
        assert env.observation_space.contains(observation)
        observation, _, terminated, truncated, info = env.step(step % 5)
        if terminated or truncated:
            break
    assert entity_offsets(world, normenv.status, world.mdp.cells[info["state"]]).shape == (2 * world.n_entities,)
    assert (len(seen) > 1) == world.places.moving  # the concourse's commuters walked, and their offsets followed
    check_env(env, skip_render_check=True)
