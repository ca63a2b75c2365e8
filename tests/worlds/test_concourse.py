"""The concourse, the shipped scenario with people who walk: PettingZoo's tests, its norms, its pictures."""
from __future__ import annotations

import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

from normsim.evaluation.rollout import RandomPolicy, rollout
from normsim.worlds import make_aec_env, make_env, make_world


@pytest.fixture(scope="module", params=[1, 2, 5])
def concourse(request):
    return make_world("concourse", objects=request.param)


def test_parallel_api(concourse):
    parallel_api_test(make_env(concourse), num_cycles=200)


def test_parallel_seed(concourse):
    parallel_seed_test(lambda: make_env(concourse), num_cycles=100)


def test_aec_api(concourse):
    api_test(make_aec_env(concourse), num_cycles=100)


def test_commuters_walk_their_lanes_and_the_norm_follows_them(concourse):
    assert concourse.places.moving and len(concourse.places.entities) == concourse.scenario.objects
    env = make_env(concourse)
    env.reset(seed=0)
    for _ in range(12):
        env.step({"robot": concourse.mdp.action_names.index("stay")})
    x, y = env.status["commuter"]["x"], env.status["commuter"]["y"]
    assert ((x >= 0) & (x <= 9)).all()  # inside the lanes, wherever they turned
    assert (y == concourse.kinds["commuter"].cells[:, 1]).all()  # lanes are rows: y never changes
    assert x[0] != 0  # commuter 0 set off at step 0
    targets = concourse.places.targets(concourse.places.now(env))
    k = 1 + 2  # give_way[0] (after the two kiosks' serve_kiosk)
    assert concourse.instances[k - 1].name == "give_way[0]"
    assert targets[k, concourse.state_of(int(x[0]), int(y[0]))] == 1.0


def test_a_random_robot_gets_in_the_way_and_the_expert_does_not():
    world = make_world("concourse", objects=2)
    random = rollout(world, RandomPolicy(), episodes=10, seed=0)
    expert = rollout(world, episodes=10, seed=0)
    assert random.metrics["avoid_failure_rate"] > 0.2
    assert expert.metrics["avoid_failure_rate"] == 0.0 and expert.metrics["help_rate"] >= 0.9


def test_the_gif_frames_show_the_reward_map_of_their_own_places():
    world = make_world("concourse", objects=2)
    from normsim.expert import NormExpert

    env = make_env(world, render_mode="rgb_array")
    expert = NormExpert(world)
    observations, _ = env.reset(seed=0)
    expert.reset(env, "robot", np.random.default_rng(0))
    maps = []
    for _ in range(4):
        action = expert.act(observations["robot"])  # the weights of this frame
        maps.append(env.active_reward_map())
        x, y = env.status["commuter"]["x"][0], env.status["commuter"]["y"][0]
        if env.status["commuter"]["walking"][0]:  # give_way[0]'s cost where commuter 0 is in this frame
            assert maps[-1][x, y] < 0
        observations, *_ = env.step({"robot": action})
    assert not np.allclose(maps[1], maps[3])  # the cost moved with the commuters
    frame = env.render()
    assert frame.ndim == 3 and frame.shape[2] in (3, 4)
