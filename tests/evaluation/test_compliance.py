"""CNIRL on the shipped worlds: as compliant as the expert on held-out episodes.

Help alone is a weak bar (a robot that visits every guest helps every guest); avoid
failure is what a context-blind or mis-activated policy gets wrong. Settings as in
benchmarks/cnirl_compliance.py, at the two small sizes, and the large-room settings
(``activation=per_entity``, ``structured=True``) at 5 guests (about 10-20 s each).
"""
from __future__ import annotations

import pytest

from normsim.evaluation.rollout import LearnerPolicy, rollout
from normsim.learners.cnirl import SIGNED_FLOOR
from normsim.training import TrainConfig, evaluate_policy, train
from normsim.worlds import make_world


@pytest.mark.parametrize("scenario, objects, settings", [
    ("cocktail_party", 2, ()),
    ("marathon", 1, ()),
    ("cocktail_party", 5, (("activation", "per_entity"), ("structured", True))),  # the settings for large rooms
])
def test_cnirl_matches_the_expert_on_held_out_episodes(scenario, objects, settings, tmp_path):
    world = make_world(scenario, objects=objects)
    demos = rollout(world, episodes=200, seed=0, record=True).demos
    config = TrainConfig(iterations=300, seed=0, pictures=False, progress=False, hyperparameters=settings)
    learner = train(world, demos, tmp_path, config)
    result = evaluate_policy(world, LearnerPolicy(learner, world), episodes=200, seed=1)
    assert result["help_rate"] >= 0.95 * result["expert_help_rate"], result
    assert result["avoid_failure_rate"] <= result["expert_avoid_failure_rate"] + 0.05, result
    if dict(settings).get("structured"):  # each function is its label's norm: serve_guest[k] pays at guest k,
        signed = learner._theta_sign != 0  # do_not_disturb[k] costs there (seed 0 swapped them before signs were kept),
        # each beyond the floor its sign is held to (a weight left there is a function that pays for nothing)
        assert bool((learner.theta.detach() * learner._theta_sign)[signed].gt(SIGNED_FLOOR).all()), learner.theta
