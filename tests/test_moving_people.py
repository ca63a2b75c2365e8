"""People who move: a norm on a walking person follows the person, for the monitor, the expert and the pictures.

The reproduction of issue #22: a 10 x 9 street, two pedestrians walking along row 4, the
prohibition ``yield_to_pedestrian`` on the cell where each one *is*. A robot that waits on the
crossing is walked into; the expert's reward map of a frame has the cost where the pedestrians are.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from normsim.evaluation.rollout import rollout
from normsim.expert import NormExpert
from normsim.worlds import make_env, make_world

STREET = """\
name: street
norms: street_norms.yaml
objects: 2
grid: {width: 10, height: 9}
actions: [right, left, up, down, stay]
robot:
  start: [6, 0]
domain:
  goal: [[6, 8]]
  reward: 1.0
  terminal: true
gamma: 0.9
beta: 5.0
expert_beta: 15.0
horizon: 40
entities:
  pedestrian:
    cells: [[0, 4], [2, 4]]
    status:
      x: {type: int}
      y: {type: int}
      walking: {type: bool, context: true, initial: "true"}
    rules:
      - when: self.walking
        set: {x: "self.x + 1"}
      - when: self.x >= 9
        set: {walking: "false"}
    display:
      - {when: self.walking, status: walking}
      - {status: arrived}
metrics:
  walked_into_rate:
    norm: yield_to_pedestrian
    count: violated
    per: entity
    better: lower
    description: pedestrians the robot stood in the way of
reward_features:
  - name: at_goal
    value: robot.at_goal
  - name: at_pedestrian
    for_each: pedestrian
    value: robot.x == self.x && robot.y == self.y
demonstrations: {train: 20, test: 20}
"""

STREET_NORMS = """\
norms:
  - id: yield_to_pedestrian
    description: Keep off the cell where a walking pedestrian is.
    modality: prohibition
    for_each: pedestrian
    target: robot.x == self.x && robot.y == self.y
    activation: self.walking
    deactivation: "!self.walking"
    sanction: 5.0
    authority: pedestrian
    priority: 1
"""


def write_street(folder: Path, scenario: str = STREET, norms: str = STREET_NORMS) -> Path:
    (folder / "street_norms.yaml").write_text(norms)
    path = folder / "street.yaml"
    path.write_text(scenario)
    return path


@pytest.fixture(scope="module")
def street(tmp_path_factory):
    return make_world(str(write_street(tmp_path_factory.mktemp("street"))))


class WaitOnTheCrossing:
    """Walk up the street to (6, 4) and stay there."""

    def reset(self, env, agent, rng):
        self.env = env

    def act(self, observation) -> int:
        x, y = self.env.robot_cell
        names = self.env.world.mdp.action_names
        return names.index("up" if y < 4 else "stay")


def test_a_robot_that_waits_on_the_crossing_is_walked_into(street):
    result = rollout(street, WaitOnTheCrossing(), episodes=20, seed=0)
    tally = result.norms["yield_to_pedestrian"]
    assert tally["activated"] == 40
    # Every pedestrian walks along row 4 through (6, 4), where the robot waits.
    assert tally["violated"] == 40
    assert result.metrics["walked_into_rate"] == 1.0


def test_the_expert_keeps_off_the_walking_pedestrians(street):
    result = rollout(street, episodes=20, seed=0)
    assert result.norms["yield_to_pedestrian"]["violated"] == 0
    assert result.lengths.max() < street.scenario.horizon  # and it still crosses


def test_the_reward_map_of_a_frame_has_the_cost_where_the_pedestrians_are_now(street):
    env = make_env(street, render_mode="rgb_array")
    expert = NormExpert(street)
    observations, _ = env.reset(seed=0)
    expert.reset(env, "robot", np.random.default_rng(0))
    for _ in range(3):
        action = expert.act(observations["robot"])
        observations, *_ = env.step({"robot": action})
    expert.act(observations["robot"])  # the weights of this frame
    reward = env.active_reward_map()  # [width, height]
    places = [(int(x), int(y)) for x, y in zip(env.status["pedestrian"]["x"], env.status["pedestrian"]["y"])]
    assert places == [(3, 4), (5, 4)]
    for x, y in places:
        assert reward[x, y] < 0, (x, y)
    for x, y in ((0, 4), (2, 4)):  # where they started: nothing there now
        assert reward[x, y] == 0, (x, y)
    frame = env.render()
    assert frame.ndim == 3
