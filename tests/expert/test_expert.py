"""The expert follows the norm file as written: edit the YAML and its behaviour changes."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import yaml

from normsim.evaluation.rollout import RandomPolicy, rollout
from normsim.expert import norm_weights
from normsim.worlds import make_world

from paths import ROOT


def edited_party(tmp_path: Path, edit, objects: int):
    """The party with its norm list edited by ``edit`` (as ``--set norms=FILE``): its metrics still judge by its own norms."""
    data = yaml.safe_load((ROOT / "norms" / "cocktail_party.yaml").read_text())
    data["norms"] = edit(data["norms"])
    path = tmp_path / "edited.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return make_world("cocktail_party", objects=objects, norms=str(path))


@pytest.fixture(scope="module")
def party():
    return make_world("cocktail_party", objects=2)


@pytest.fixture(scope="module")
def party_result(party):
    return rollout(party, episodes=40, seed=11)


def test_expert_is_compliant(party_result):
    assert party_result.metrics["help_rate"] >= 0.9
    assert party_result.metrics["avoid_failure_rate"] <= 0.1


def test_expert_beats_a_random_robot(party, party_result):
    random = rollout(party, RandomPolicy(), episodes=40, seed=11)
    assert random.metrics["help_rate"] < party_result.metrics["help_rate"] - 0.3


def test_compliance_report_counts(party_result):
    serve, avoid = party_result.norms["serve_guest"], party_result.norms["do_not_disturb"]
    assert serve["modality"] == "obligation" and avoid["modality"] == "prohibition"
    assert serve["fulfilled"] + serve["violated"] <= serve["activated"]
    # The headline rates are read from the same events: they can never disagree with the report.
    assert party_result.metrics["help_rate"] == serve["fulfilled"] / serve["activated"]
    counts = party_result.outcomes
    assert counts["periods"].sum() == sum(row["activated"] for row in party_result.norms.values())


def test_rates_agree_with_the_report_under_any_human_policy(party):
    """A random guest asks and stops at random: the rates still come from the norm events."""
    result = rollout(party, episodes=30, seed=3, humans={"guest_0": RandomPolicy()})
    serve = result.norms["serve_guest"]
    assert result.metrics["help_rate"] == serve["fulfilled"] / serve["activated"]


def test_permission_instead_of_prohibition_lets_the_expert_cut_through_guests(tmp_path, party_result):
    def permit(norms):
        norms[1]["modality"] = "permission"
        return norms

    world = edited_party(tmp_path, permit, 5)
    strict = rollout(make_world("cocktail_party", objects=5), episodes=40, seed=5)
    relaxed = rollout(world, episodes=40, seed=5)
    assert relaxed.metrics["avoid_failure_rate"] > strict.metrics["avoid_failure_rate"] + 0.05


def test_removing_the_obligation_stops_the_serving(tmp_path, party_result):
    world = edited_party(tmp_path, lambda norms: norms[1:], 2)
    assert [r.name for r in world.rewards] == ["domain", "do_not_disturb[0]", "do_not_disturb[1]"]
    assert rollout(world, episodes=40, seed=11).metrics["help_rate"] < party_result.metrics["help_rate"] - 0.4


def test_sanction_comes_from_the_file(tmp_path):
    def louder(norms):
        norms[0]["sanction"] = 7.5
        return norms

    world = edited_party(tmp_path, louder, 2)
    assert world.expert_rewards[1].max() == 7.5 and world.expert_rewards[3].min() == -3.0


def test_priority_then_nearest_obligation_wins(party):
    active = np.ones(len(party.instances), bool)
    weights = norm_weights(party, active, robot_cell=(2, 9))  # guest 0 at (1, 10) is nearer than guest 1 at (12, 1)
    assert weights[1] > 0 and weights[2] == 0 and np.isclose(weights.sum(), 1.0)


def test_expert_walks_round_a_prohibited_cell_instead_of_waiting_at_it(tmp_path):
    """Generated scenario 102: the exit at (3, 4) lies on the shortest way from (3, 5) to the person at (3, 2).
    The paper's sum of separately planned Q rows stands still beside it (help 0.93 on 200 episodes); the
    expert replans the obligation around the exit and serves every request without standing in an exit."""
    from normsim.testing import random_scenario

    world = random_scenario(102, tmp_path, max_width=10, max_height=8).world()
    metrics = rollout(world, episodes=40, seed=0).metrics
    assert metrics["help_rate"] >= 0.99
    assert metrics["exit_blocked_rate"] == 0.0 and metrics["avoid_failure_rate"] == 0.0


def test_a_walking_person_in_the_way_is_waited_for_not_walked_round():
    """The concourse: the prohibitions that follow walking commuters are no walls for the deadlock replanning (they
    move on by themselves), so its expert acts exactly as the paper's Qbar alone; with them as walls it would not."""
    from normsim.expert import NormExpert

    world = make_world("concourse", objects=2)
    replanning = rollout(world, NormExpert(world), episodes=10, seed=0, record=True).demos
    qbar = rollout(world, NormExpert(world, replan_deadlocks=False), episodes=10, seed=0, record=True).demos
    assert np.array_equal(replanning.actions, qbar.actions)
