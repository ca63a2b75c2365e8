"""CNIRL's ``auto`` settings follow the world's shape by a documented rule (docs/generality.md), never its name:
the activation network (and ``structured`` with it) by the statuses the robot watches, the batch by the merged
demonstration rows. Explicit settings still win, and bad ones are refused."""
from __future__ import annotations

import pytest

from normsim.errors import NormsimError
from normsim.evaluation.rollout import rollout
from normsim.learners import cnirl
from normsim.learners.cnirl import CNIRL, auto_activation, auto_batch_size
from normsim.training import build_learner
from normsim.worlds import make_world


def test_the_activation_rule_reads_the_worlds_shape():
    assert auto_activation(make_world("cocktail_party", objects=5).problem()) == "joint"
    assert auto_activation(make_world("cocktail_party", objects=cnirl.PER_ENTITY_FROM).problem()) == "per_entity"
    # the same shape under another name gets the same setting
    assert auto_activation(make_world("hospital_ward", objects=cnirl.PER_ENTITY_FROM).problem()) == "per_entity"
    small = CNIRL(make_world("cocktail_party", objects=2).problem())
    assert (small.activation, small.structured) == ("joint", False)
    large = CNIRL(make_world("cocktail_party", objects=12).problem())
    assert (large.activation, large.structured) == ("per_entity", True)
    assert CNIRL(make_world("cocktail_party", objects=12).problem(), structured=False).structured is False


def test_the_rule_counts_the_watched_statuses_of_every_kind():
    """The library watches 3 shelves and 3 readers, one status each: 6 statuses of two kinds, per_entity (its joint
    network walked into studying readers, docs/generality.md); with 2 readers 5, the joint network. The ward's 3
    patients have two statuses each (6); the concourse's moving commuters' places are not statuses (4)."""
    library = "examples/library/scenario.yaml"
    assert cnirl.PER_ENTITY_FROM == 6
    assert auto_activation(make_world(library, objects=3).problem()) == "per_entity"
    assert auto_activation(make_world(library, objects=2).problem()) == "joint"
    assert cnirl.watched_statuses(make_world("hospital_ward", objects=3).problem()) == 6
    concourse = make_world("concourse", objects=2).problem()
    assert (concourse.context_size, cnirl.watched_statuses(concourse), auto_activation(concourse)) == (8, 4, "joint")
    assert cnirl.activation_for_statuses(6) == "per_entity" and cnirl.activation_for_statuses(5) == "joint"
    learner = CNIRL(make_world(library, objects=3).problem())
    assert (learner.activation, learner.structured) == ("per_entity", True)


def test_the_batch_rule_reads_the_merged_rows(monkeypatch):
    assert auto_batch_size(cnirl.AUTO_FULL_BATCH_ROWS) is None
    assert auto_batch_size(cnirl.AUTO_FULL_BATCH_ROWS + 1) == cnirl.AUTO_BATCH
    world = make_world("cocktail_party", objects=2)
    demos = rollout(world, episodes=10, seed=0, record=True).demos
    learner = CNIRL(world.problem())
    learner.setup(demos)
    assert not learner.uses_minibatches()  # few rows: the exact full batch
    monkeypatch.setattr(cnirl, "AUTO_FULL_BATCH_ROWS", 10)
    monkeypatch.setattr(cnirl, "AUTO_BATCH", 16)
    assert learner.uses_minibatches() and learner.draw_batch().shape == (16,)
    learner.train_step()


def test_explicit_settings_are_taken_and_bad_ones_refused():
    world = make_world("cocktail_party", objects=2)
    learner = build_learner(world, "cnirl", 0, {"structured": True, "activation": "per_entity", "batch_size": 1024})
    assert (learner.structured, learner.activation, learner.batch_size) == (True, "per_entity", 1024)
    for bad in ({"activation": "both"}, {"structured": "yes"}, {"batch_size": 0}, {"batch_size": "many"}):
        with pytest.raises(NormsimError):
            build_learner(world, "cnirl", 0, bad)
