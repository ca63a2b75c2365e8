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


# --- the tabular view: what moves, and the static worlds' old path ---------------------------

@pytest.mark.parametrize("name", ["cocktail_party", "hospital_ward", "marathon"])
def test_the_shipped_static_worlds_keep_their_tables(name):
    world = make_world(name)
    assert not world.places.moving  # the marathon's runner moves, but no static expression reads its place
    assert world.context_size == world.status_context_size
    assert world.problem().places is None


def test_the_street_says_which_rows_follow_which_pedestrian(street):
    places = street.places
    assert places.entities == (0, 1)
    assert [r.row for r in places.target_rows] == [1, 2] and [r.entities for r in places.target_rows] == [(0,), (1,)]
    assert [c.row for c in places.feature_columns] == [1, 2]
    assert street.context_columns[-4:] == ("pedestrian[0].x", "pedestrian[0].y", "pedestrian[1].x", "pedestrian[1].y")
    here = np.array([[3.0, 4.0], [5.0, 4.0]])
    targets = places.targets(here)
    assert targets[1, street.state_of(3, 4)] == 1 and targets[1, street.state_of(0, 4)] == 0
    phi = places.features(here)
    assert phi[street.state_of(5, 4), 2] == 1 and phi[street.state_of(2, 4), 2] == 0


def test_activation_inputs_of_a_moving_entity_include_its_place_relative_to_the_robot(street):
    walking = np.ones(2, np.float32)
    contexts = np.array([np.concatenate([walking, [3, 4, 5, 4]]), np.concatenate([walking, [4, 4, 6, 4]])], np.float32)
    x = street.activation_features(np.array([street.state_of(6, 4)] * 2), contexts)
    width = street.activation_blocks[0].width
    assert width == 1 + 1 + 2  # walking, distance, (dx, dy)
    diagonal = np.hypot(9, 8)
    assert np.allclose(x[0, 2:4] * diagonal, [3 - 6, 0]) and np.allclose(x[1, 2:4] * diagonal, [4 - 6, 0])
    assert np.allclose(x[:, 1] * diagonal, [3, 2])  # the distance, from where it is now


def test_a_target_out_of_range_on_some_place_is_refused_at_its_line(tmp_path):
    from normsim.validate import validate

    bad = STREET_NORMS.replace("target: robot.x == self.x && robot.y == self.y", "target: \"self.x >= 7 ? 2 : 0\"")
    path = write_street(tmp_path, norms=bad)
    found = validate([str(path)])
    assert len(found.problems) == 1, found.problems
    assert "street_norms.yaml:6:" in found.problems[0] and "norms[0].target" in found.problems[0]
    assert "pedestrian 0 at (7, " in found.problems[0]


def test_a_static_expression_on_another_moving_kind_is_refused_at_its_line(tmp_path):
    from normsim.validate import validate

    bad = STREET_NORMS.replace("robot.x == self.x && robot.y == self.y", "robot.y == pedestrian.y")
    found = validate([str(write_street(tmp_path, norms=bad))])
    assert found.problems and "street_norms.yaml:6:24: norms[0].target" in found.problems[0], found.problems
    assert "bind it with for_each" in found.problems[0]


def test_a_pedestrian_who_walks_off_the_grid_is_said(tmp_path):
    from normsim.errors import NormsimError

    world = make_world(str(write_street(tmp_path, STREET.replace("when: self.x >= 9", "when: self.x >= 12"))))
    with pytest.raises(NormsimError, match="off the 10 x 9 grid"):
        rollout(world, episodes=1, seed=0)


# --- the learners ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def street_demos(street):
    return rollout(street, episodes=6, seed=2, record=True).demos


def test_demonstrations_carry_the_places_of_each_step(street, street_demos, tmp_path):
    from normsim.demos import load_demonstrations, save_demonstrations

    places = street.step_places(street_demos.contexts)
    assert places.shape == (street_demos.n_steps, 2, 2)
    first = places[street_demos.offsets[0]:street_demos.offsets[1]]
    assert first[0].tolist() == [[0, 4], [2, 4]] and first[3].tolist() == [[3, 4], [5, 4]]
    back = load_demonstrations(save_demonstrations(street_demos, tmp_path / "street.npz"))
    assert np.array_equal(back.contexts, street_demos.contexts)


def _finite_difference_error(learner, objective, eps=1e-5) -> float:
    import torch

    learner.theta.grad = None
    for p in learner.alpha.parameters():
        p.grad = None
    objective().backward()
    worst = 0.0
    with torch.no_grad():
        for p in [learner.theta, *learner.alpha.parameters()]:
            flat, grad = p.data.view(-1), p.grad.view(-1)
            for i in range(0, flat.numel(), max(1, flat.numel() // 8)):
                old = float(flat[i])
                flat[i] = old + eps
                up = float(objective())
                flat[i] = old - eps
                down = float(objective())
                flat[i] = old
                fd = (up - down) / (2 * eps)
                worst = max(worst, abs(float(grad[i]) - fd) / max(abs(fd), 1e-3))
    return worst


@pytest.mark.parametrize("structured", [False, True])
def test_cnirl_plans_each_step_on_its_places_and_its_gradient_is_exact(street, street_demos, structured):
    import torch

    from normsim.learners.cnirl import CNIRL
    from normsim.planning import boltzmann_log_probs, solve_q

    learner = CNIRL(street.problem(), seed=1, theta_init=0.5, structured=structured)
    learner.setup(street_demos)
    rows = learner._place_rows
    distinct = len(np.unique(street.step_places(street_demos.contexts).reshape(street_demos.n_steps, -1), axis=0))
    assert rows.n_rows <= 1 + 4 * distinct and rows.n_rows > 3  # batched over the distinct places, not per step
    for _ in range(3):
        learner.train_step()
    assert _finite_difference_error(learner, lambda: learner.objective(tol=1e-13)) < 1e-5
    # The likelihood is each step's Q on its own places: solved here step by step, the slow way.
    d = street_demos
    theta = (learner.theta * learner._theta_mask).detach().numpy()
    w = learner.activations(d.states, d.contexts)
    places = street.step_places(d.contexts)
    total = 0.0
    for t in range(d.n_steps):
        Q = solve_q(street.mdp, theta @ street.places.features(places[t]).T, learner.beta, tol=1e-12)
        qbar = np.tensordot(w[t], Q[:, d.states[t]], axes=1)
        logp = boltzmann_log_probs(torch.as_tensor(qbar[None]), torch.as_tensor(street.mdp.valid[d.states[t]][None]), learner.beta)
        total += float(logp[0, d.actions[t]])
    with torch.no_grad():
        assert abs(float(learner.objective(tol=1e-12)) - total / d.n_steps) < 1e-8
    p = learner.action_probabilities(d.states, d.contexts)
    assert np.allclose(np.log(p[np.arange(d.n_steps), d.actions]).mean(), total / d.n_steps, atol=1e-8)


def test_cnirl_acts_on_places_it_never_saw(street, street_demos):
    from normsim.learners.cnirl import CNIRL

    learner = CNIRL(street.problem(), seed=0)
    learner.setup(street_demos)
    known = learner._place_rows.n_rows
    context = np.array([[1, 1, 8, 1, 8, 7]], np.float32)  # both pedestrians where no step had them
    p = learner.action_probabilities(np.array([street.state_of(7, 1)]), context)
    assert learner._place_rows.n_rows > known and np.isclose(p.sum(), 1) and np.isfinite(p).all()


def test_bc_and_the_baselines_on_a_moving_world(street, street_demos):
    from normsim.errors import NormsimError
    from normsim.learners import get_learner

    bc = get_learner("bc")(street.problem(), seed=0)
    bc.setup(street_demos)
    bc.train_step()
    assert np.isfinite(bc.action_probabilities(street_demos.states[:5], street_demos.contexts[:5])).all()
    with pytest.raises(NormsimError, match="moving entities"):
        get_learner("mlirl")(street.problem(), seed=0).setup(street_demos)


def test_a_refused_learner_leaves_no_model_folder(street, street_demos, tmp_path):
    """``train`` with a baseline that refuses the moving world: the refusal, and no folder it made left behind."""
    from normsim.errors import NormsimError
    from normsim.training import TrainConfig, train

    out = tmp_path / "runs" / "model"
    with pytest.raises(NormsimError, match="moving entities"):
        train(street, street_demos, out, TrainConfig(learner="maxent", iterations=2, pictures=False))
    assert not out.exists() and not (tmp_path / "runs").exists()  # the parent it made too
    kept = tmp_path / "mine"
    kept.mkdir()
    with pytest.raises(NormsimError, match="moving entities"):
        train(street, street_demos, kept, TrainConfig(learner="maxent", iterations=2, pictures=False))
    assert kept.is_dir()  # a folder the user made stays
