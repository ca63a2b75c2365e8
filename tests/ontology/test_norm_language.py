"""Deadlines, permissions that lift prohibitions, repair norms and declared conflict rules (issue 13).

Each behaviour on the 6 x 6 party (tests/small_world.py): a norm file is written beside the
scenario, so it is the scenario's own and the rollout's counts judge by it.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from normsim.errors import OntologyError
from normsim.evaluation.compliance import ComplianceWrapper
from normsim.evaluation.rollout import rollout
from normsim.expert import norm_weights
from normsim.ontology import load_norms
from normsim.validate import main_validate, validate
from normsim.worlds import make_env, make_world
from paths import ROOT
from small_world import write_small_party


SERVE = """\
  - id: serve_guest
    description: serve
    modality: obligation
    for_each: guest
    target: robot.x == self.x && robot.y == self.y
    activation: self.wants
    deactivation: "!self.wants"
    sanction: 3.0
    authority: host
    priority: 1
"""
DISTURB = """\
  - id: do_not_disturb
    description: keep off
    modality: prohibition
    for_each: guest
    target: robot.x == self.x && robot.y == self.y
    activation: "!self.wants"
    deactivation: self.wants
    sanction: 3.0
    authority: guest
    priority: 1
"""
LIFT_GUEST_0 = """\
  - id: greet_guest_0
    description: guest 0 may be approached
    modality: permission
    for_each: guest
    target: robot.x == self.x && robot.y == self.y && self.index == 0
    activation: "true"
    deactivation: "false"
    sanction: 0.0
    authority: host
    priority: 1
    lifts: [do_not_disturb]
"""
LEAVE = """\
  - id: leave_guest
    description: step away
    modality: obligation
    for_each: guest
    target: (robot.x - self.x) * (robot.x - self.x) + (robot.y - self.y) * (robot.y - self.y) >= 4
    activation: "false"
    deactivation: (robot.x - self.x) * (robot.x - self.x) + (robot.y - self.y) * (robot.y - self.y) >= 4
    sanction: 3.0
    authority: guest
    priority: 1
    deadline: 5
"""


def party(tmp_path: Path, norms: str, objects: int = 1, name: str = "p"):
    return make_world(write_small_party(tmp_path / name, norms="norms:\n" + norms), objects=objects)


class RandomRobot:
    """Uniform over the valid moves: it walks onto guests' spots, so prohibitions get violated."""

    def reset(self, env, agent, rng):
        self.env, self.rng = env, rng

    def act(self, observation) -> int:
        return int(self.rng.choice(np.flatnonzero(observation["action_mask"])))


# --- deadlines -------------------------------------------------------------------------------------
def test_a_deadline_turns_a_late_service_into_a_violation(tmp_path):
    late = party(tmp_path, SERVE.replace("priority: 1\n", "priority: 1\n    deadline: 3\n") + DISTURB, name="late")
    free = party(tmp_path, SERVE + DISTURB, name="free")
    with_deadline = rollout(late, episodes=30, seed=0).norms["serve_guest"]
    without = rollout(free, episodes=30, seed=0).norms["serve_guest"]  # one guest: the same trajectories
    assert without["violated"] == 0 and without["fulfilled"] > 0
    assert with_deadline["violated"] > 0  # the guest at (1, 4) is 5 moves from the start (0, 0)
    assert with_deadline["fulfilled"] + with_deadline["violated"] == without["fulfilled"] + without["violated"]
    assert with_deadline["dropped"] == without["dropped"]


def test_a_cel_deadline_is_evaluated_when_the_instance_activates(tmp_path):
    as_int = party(tmp_path, SERVE.replace("priority: 1\n", "priority: 1\n    deadline: 4\n") + DISTURB, name="int")
    as_cel = party(tmp_path, SERVE.replace("priority: 1\n", "priority: 1\n    deadline: params.want_duration - 6\n") + DISTURB, name="cel")
    counts = [rollout(world, episodes=20, seed=3).norms["serve_guest"] for world in (as_int, as_cel)]  # want_duration: 10
    assert counts[0] == counts[1] and counts[0]["violated"] > 0


def test_an_obligation_deactivated_before_fulfilment_is_dropped(tmp_path):
    world = party(tmp_path, SERVE + DISTURB)
    report = rollout(world, RandomRobot(), episodes=20, seed=0).norms["serve_guest"]
    assert report["dropped"] > 0 and report["violated"] == 0
    assert report["fulfilled"] + report["dropped"] <= report["activated"]


def test_the_expert_prefers_the_earlier_deadline_at_equal_priority(tmp_path):
    world = party(tmp_path, SERVE + DISTURB, objects=2)  # guest 0 at (1, 4), guest 1 at (4, 1)
    active = np.array([True, True, False, False])
    near_0 = (1, 3)
    assert norm_weights(world, active, near_0)[1] > 0  # nearest without deadlines
    weights = norm_weights(world, active, near_0, due=np.array([20, 10, 0, 0]))
    assert weights[2] > 0 and weights[1] == 0


# --- permissions that lift prohibitions ------------------------------------------------------------
def test_a_lifting_permission_removes_exactly_the_violations_in_its_target(tmp_path):
    plain = party(tmp_path, SERVE + DISTURB, objects=2, name="plain")
    lifted = party(tmp_path, SERVE + DISTURB + LIFT_GUEST_0, objects=2, name="lifted")
    before = rollout(plain, RandomRobot(), episodes=40, seed=0)
    after = rollout(lifted, RandomRobot(), episodes=40, seed=0)  # the same random walks
    guest_0, guest_1 = 2, 3  # do_not_disturb[0], do_not_disturb[1]
    assert before.outcomes["violated"][:, guest_0].sum() > 0
    assert after.outcomes["violated"][:, guest_0].sum() == 0
    np.testing.assert_array_equal(after.outcomes["violated"][:, guest_1], before.outcomes["violated"][:, guest_1])
    assert after.norms["greet_guest_0"]["used"] >= before.outcomes["violated"][:, guest_0].sum()


def test_the_expert_has_no_penalty_where_a_permission_lifts_it(tmp_path):
    world = party(tmp_path, SERVE + DISTURB + LIFT_GUEST_0, objects=2)
    assert world.lift_pairs == ((2, 4), (3, 5))  # each guest's do_not_disturb by that guest's permission
    guest_0 = world.state_of(1, 4)
    lifted_row = world.expert_reward_table[1 + 6]
    assert world.expert_rewards[3, guest_0] == -3.0 and lifted_row[guest_0] == 0.0
    active = np.array([False, False, True, False, True, False])
    weights = norm_weights(world, active, (0, 0))
    assert weights[3] == 0 and weights[1 + 6] > 0  # the lifted row (pair 0) replaces the prohibition's
    assert (world.expert_reward_table[1 + 6] == world.expert_rewards[3] * (1 - world.targets[5])).all()


# --- repairs ---------------------------------------------------------------------------------------
def _repair_steps(world) -> tuple[list[int], list[int], dict]:
    env = ComplianceWrapper(make_env(world))
    robot, violations, repairs = RandomRobot(), [], []
    step = 0
    for episode in range(15):
        observations, _ = env.reset(seed=episode)
        robot.reset(env.unwrapped, "robot", np.random.default_rng(episode))
        while env.agents:
            actions = {a: env.unwrapped.scripted_action(a) for a in env.agents[1:]}
            actions["robot"] = robot.act(observations["robot"])
            observations, *_, infos = env.step(actions)
            events = infos["robot"]["norms"]["events"]
            violations += [step for e in events if e["event"] == "violated" and e["norm"] == "do_not_disturb"]
            repairs += [step for e in events if e["event"] == "activated" and e["norm"] == "leave_guest"]
            step += 1
    return violations, repairs, env.report()


def test_a_repair_activates_on_the_violation_step_and_not_otherwise(tmp_path):
    repaired = party(tmp_path, SERVE + DISTURB.replace("priority: 1\n", "priority: 1\n    repair: leave_guest\n") + LEAVE, name="r")
    violations, repairs, report = _repair_steps(repaired)
    assert violations and repairs == violations  # one repair per violation, on its step
    assert report["do_not_disturb"]["repairs_triggered"] == len(violations)
    assert 0 < report["do_not_disturb"]["repairs_fulfilled"] <= len(violations)
    unrepaired = party(tmp_path, SERVE + DISTURB + LEAVE, name="u")
    violations, repairs, _ = _repair_steps(unrepaired)
    assert violations and repairs == []


# --- declared conflict resolution ------------------------------------------------------------------
CLASH = SERVE.replace("self.wants\n", '"true"\n', 1) + DISTURB.replace('"!self.wants"', '"true"')


@pytest.mark.parametrize("rule, obligation, prohibition", [
    (None, True, True),  # the default, priority: a tie keeps both in the mixture
    ("priority", True, True),
    ("prohibition_wins", False, True),
    ("obligation_wins", True, False),
])
def test_each_conflict_rule_changes_the_experts_choice(tmp_path, rule, obligation, prohibition):
    text = (f"conflicts: {rule}\n" if rule else "") + "norms:\n" + CLASH
    world = make_world(write_small_party(tmp_path, norms=text))
    weights = norm_weights(world, np.ones(2, bool), (0, 0))
    assert (weights[1] > 0, weights[2] > 0) == (obligation, prohibition)


def test_under_priority_the_higher_priority_wins_the_clash(tmp_path):
    text = "norms:\n" + CLASH.replace("priority: 1\n", "priority: 2\n", 1)
    world = make_world(write_small_party(tmp_path, norms=text))
    weights = norm_weights(world, np.ones(2, bool), (0, 0))
    assert weights[1] > 0 and weights[2] == 0


def test_validate_warns_of_an_undeclared_tie_and_strict_refuses_it(tmp_path, capsys):
    path = tmp_path / "clash.yaml"
    path.write_text("norms:\n" + CLASH)
    found = validate([str(path)])
    assert found.problems == [] and len(found.warnings) == 1
    assert found.warnings[0].startswith(f"{path}:2:5: warning: obligation 'serve_guest' and prohibition 'do_not_disturb' ({path}:12)")
    assert main_validate([str(path)]) == 0 and main_validate([str(path)], strict=True) == 2
    path.write_text("conflicts: priority\nnorms:\n" + CLASH)
    assert validate([str(path)]).warnings == []


def test_validate_sees_no_clash_between_one_entitys_exclusive_norms(tmp_path):
    scenario = write_small_party(tmp_path)  # serve_guest (self.wants) and do_not_disturb (!self.wants)
    assert validate([str(scenario)]).warnings == []


# --- bad input -------------------------------------------------------------------------------------
@pytest.mark.parametrize("text, where, message", [
    (SERVE + DISTURB.replace("priority: 1\n", "priority: 1\n    deadline: 3\n"), "22:5", "a deadline is for obligations only"),
    (SERVE + DISTURB + LIFT_GUEST_0.replace("[do_not_disturb]", "[serve_guest]"), "32:13", "lifts 'serve_guest', an obligation"),
    (SERVE + DISTURB + LIFT_GUEST_0.replace("[do_not_disturb]", "[do_not_disturbb]"), "32:13", "lifts unknown norm 'do_not_disturbb'"),
    (SERVE.replace("priority: 1\n", "priority: 1\n    repair: do_not_disturb\n")
     + DISTURB.replace("priority: 1\n", "priority: 1\n    repair: serve_guest\n"), "12:5", "repair chain loops: serve_guest -> do_not_disturb -> serve_guest"),
    (SERVE + DISTURB.replace("priority: 1\n", "priority: 1\n    repair: tidy_up\n") + LEAVE.replace("leave_guest", "tidy_up").replace(
        "    for_each: guest\n", "").replace("self.x", "0").replace("self.y", "0"), "22:5", "repair 'tidy_up' binds to no kind, 'do_not_disturb' to guest"),
])
def test_bad_links_are_errors_at_their_place(tmp_path, text, where, message):
    path = tmp_path / "bad.yaml"
    path.write_text("norms:\n" + text)
    with pytest.raises(OntologyError) as caught:
        load_norms(path)
    problems = [str(p) for p in caught.value.flatten()]
    assert any(p.startswith(f"{path}:{where}: ") and message in p for p in problems), problems


def test_a_deadline_must_be_an_int(tmp_path):
    with pytest.raises(OntologyError) as caught:
        party(tmp_path, SERVE.replace("priority: 1\n", "priority: 1\n    deadline: self.wants\n") + DISTURB)
    (problem,) = [str(p) for p in caught.value.flatten()]
    assert ":12:15: norms[0].deadline:" in problem and "int" in problem, problem


def test_an_unknown_conflict_rule_is_an_error_at_its_place(tmp_path):
    path = tmp_path / "bad.yaml"
    path.write_text("conflicts: mixture\nnorms:\n" + SERVE)
    with pytest.raises(OntologyError) as caught:
        load_norms(path)
    (problem,) = [str(p) for p in caught.value.flatten()]
    assert problem.startswith(f"{path}:1:") and "'priority', 'prohibition_wins' or 'obligation_wins'" in problem


# --- the worked examples -------------------------------------------------------------------------
@pytest.mark.parametrize("example", ["deadline", "lifting_permission", "repair"])
def test_each_worked_example_validates_cleanly(example):
    found = validate([str(ROOT / "examples" / "norms" / f"{example}.yaml")], scenario="cocktail_party")
    assert found.problems == [] and found.warnings == [] and len(found.summaries) == 1
