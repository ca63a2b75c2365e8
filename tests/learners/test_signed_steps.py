"""``signed_steps``: with ``structured``, a weight whose sign the norm file gives moves by a factor (Adam on its log).

Only such a weight's size is learnt, and the size the demonstrations ask for is the sanction's scale: an additive
step moves it by at most ``lr_theta`` (docs/generality.md, "The library"). Adam's first step is ``lr`` times the
gradient's sign on every parameter, which makes the two rules easy to tell apart after one step.
"""
from __future__ import annotations

import math

import pytest
import torch

from normsim.errors import NormsimError
from normsim.evaluation.rollout import rollout
from normsim.learners.cnirl import CNIRL, SIGNED_CEILING, SIGNED_FLOOR
from normsim.learners.settings import learner_settings
from normsim.training import build_learner
from normsim.worlds import make_world

LR = 0.15


@pytest.fixture(scope="module")
def party():
    world = make_world("cocktail_party", objects=2)
    return world, rollout(world, episodes=10, seed=0, record=True).demos


def _one_step(world, demos, signed_steps):
    learner = CNIRL(world.problem(), seed=0, structured=True, lr_theta=LR, signed_steps=signed_steps)
    learner.setup(demos)
    before = learner.theta.detach().clone()
    learner.train_step()
    return learner, before, learner.theta.detach().clone()


def test_a_signed_weight_moves_by_a_factor_the_free_ones_by_a_step(party):
    world, demos = party
    learner, before, after = _one_step(world, demos, "multiplicative")
    sign = learner._theta_sign
    signed, free = sign != 0, (sign == 0) & (learner._theta_mask > 0)
    assert int(signed.sum()) == 4
    assert bool((after * sign > 0)[signed].all())  # the sign is kept, by the step itself
    moved = signed & (after * sign > SIGNED_FLOOR)  # (none at the floor after one step from a start near 0.5)
    assert bool(moved.any())
    ratio = (after / before)[moved]
    factors = torch.tensor([math.exp(-LR), math.exp(LR)], dtype=ratio.dtype)
    assert bool(torch.isclose(ratio[:, None], factors, rtol=1e-4).any(1).all()), ratio  # |w| * exp(+-lr)
    assert bool(torch.isclose((after - before)[free].abs(), torch.tensor(LR, dtype=after.dtype), rtol=1e-4).all())


def test_additive_steps_are_the_old_rule(party):
    world, demos = party
    learner, before, after = _one_step(world, demos, "additive")
    signed = (learner._theta_sign != 0) & (after * learner._theta_sign > SIGNED_FLOOR)
    assert bool(signed.any())
    assert bool(torch.isclose((after - before)[signed].abs(), torch.tensor(LR, dtype=after.dtype), rtol=1e-4).all())


def test_a_checkpoint_from_before_signed_steps_resumes_with_additive_steps(party):
    world, demos = party
    old = CNIRL(world.problem(), seed=0, structured=True, signed_steps="additive")
    old.setup(demos)
    old.train_step()
    state = old.state_dict()
    del state["hyperparameters"]["signed_steps"]  # as written before the setting existed
    resumed = CNIRL(world.problem(), seed=0, structured=True)
    resumed.setup(demos)
    resumed.load_state_dict(state)
    assert resumed.signed_steps == "additive" and resumed.state_dict()["hyperparameters"]["signed_steps"] == "additive"
    old.train_step()
    resumed.train_step()
    assert torch.equal(old.theta, resumed.theta)  # it goes on as it was trained


def test_the_setting_is_listed_and_a_bad_value_refused():
    setting = {s.name: s for s in learner_settings(CNIRL)}["signed_steps"]
    assert setting.default == "multiplicative" and "multiplicative" in setting.meaning
    with pytest.raises(NormsimError):
        build_learner(make_world("cocktail_party", objects=2), "cnirl", 0, {"signed_steps": "log"})


def test_without_signs_the_setting_changes_nothing(party):
    """The worlds that train ``structured=false`` (the party at 2 and 5 guests, ...) keep their results exactly."""
    world, demos = party
    runs = []
    for signed_steps in ("multiplicative", "additive"):
        learner = CNIRL(world.problem(), seed=0, structured=False, signed_steps=signed_steps)
        learner.setup(demos)
        for _ in range(3):
            learner.train_step()
        runs.append(learner.theta.detach().clone())
    assert torch.equal(*runs)


def test_a_resumed_run_takes_the_same_multiplicative_steps(party):
    world, demos = party
    whole = CNIRL(world.problem(), seed=0, structured=True)
    whole.setup(demos)
    for _ in range(4):
        whole.train_step()
    first = CNIRL(world.problem(), seed=0, structured=True)
    first.setup(demos)
    for _ in range(2):
        first.train_step()
    resumed = CNIRL(world.problem(), seed=0, structured=True)
    resumed.setup(demos)
    resumed.load_state_dict(first.state_dict())
    for _ in range(2):
        resumed.train_step()
    assert resumed.signed_steps == "multiplicative" and torch.equal(whole.theta, resumed.theta)


def test_a_signed_weight_is_held_below_the_ceiling_so_a_long_run_cannot_overflow(party):
    """Growing by a factor each step, a weight would reach float range in a few thousand iterations: it stops at the
    ceiling (and the floor), keeps its sign, and the free weights are left as they are."""
    world, demos = party
    learner, _, _ = _one_step(world, demos, "multiplicative")
    sign = learner._theta_sign
    signed = sign != 0
    with torch.no_grad():
        learner.theta.copy_(torch.where(signed, sign * 1e300, torch.full_like(learner.theta, 7.0)))
    learner._keep_signs()
    theta = learner.theta.detach()
    assert bool(signed.any()) and torch.all(theta[signed] * sign[signed] == SIGNED_CEILING)
    assert torch.all(theta[~signed] == 7.0)
    learner.train_step()
    assert torch.isfinite(learner.theta).all() and torch.all(learner.theta[signed] * sign[signed] <= SIGNED_CEILING)
    assert torch.all(learner.theta[signed] * sign[signed] >= SIGNED_FLOOR)
