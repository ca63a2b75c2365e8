"""ComplianceWrapper numbers an instance one way in ``events`` and ``active``: the entity's index within its kind."""
from __future__ import annotations

import numpy as np

from normsim.evaluation.compliance import ComplianceWrapper
from normsim.evaluation.rollout import RandomPolicy
from normsim.worlds import ROBOT, make_env, make_world


def test_events_and_active_name_an_instance_alike_on_a_world_of_two_kinds():
    world = make_world("hospital_ward", objects=2)  # patients, then the fire exit: keep_exit_clear[0] is entity row 2
    assert any(i.local != i.entity for i in world.instances)
    env = ComplianceWrapper(make_env(world))
    names = {(i.norm.id, i.local) for i in world.instances}
    robot, seen = RandomPolicy(), set()
    for episode in range(3):
        observations, _ = env.reset(seed=episode)
        robot.reset(env.unwrapped, ROBOT, np.random.default_rng(episode))
        while env.agents:
            actions = {a: env.unwrapped.scripted_action(a) for a in env.agents[1:]}
            actions[ROBOT] = robot.act(observations[ROBOT])
            observations, _, _, _, infos = env.step(actions)
            active = {(a["norm"], a["entity"]) for a in infos[ROBOT]["norms"]["active"]}
            assert active <= names
            for event in infos[ROBOT]["norms"]["events"]:
                assert (event["norm"], event["entity"]) in names
                if event["event"] == "activated":
                    assert (event["norm"], event["entity"]) in active, event
                    seen.add(event["norm"])
    assert "keep_exit_clear" in seen  # the instance whose two numberings differ was checked
