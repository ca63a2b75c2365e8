"""The contract every learner keeps, run over every installed learner and the example plug-in (as SB3's
test_save_load.py runs over its algorithms): it sets up on demonstrations, steps, saves tensors only, loads into a
fresh instance, and a resumed learner takes exactly the next step the original takes; its action probabilities
are a distribution that puts nothing on invalid actions."""
from __future__ import annotations

import io
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from normsim.learners import Learner, available_learners
from normsim.evaluation.rollout import rollout
from normsim.testing import tensors_equal
from normsim.worlds import make_world
from paths import ROOT
from small_world import write_small_party

EXAMPLE = ROOT / "examples" / "custom_learner"


def example_plugin() -> type[Learner]:
    sys.path.insert(0, str(EXAMPLE))
    try:
        from normsim_counting import CountingLearner
    finally:
        sys.path.remove(str(EXAMPLE))
    return CountingLearner


def every_learner() -> dict[str, type[Learner]]:
    return {**available_learners(), "counting (example plug-in)": example_plugin()}


class Task:
    def __init__(self, folder: Path) -> None:
        world = make_world(str(write_small_party(folder)), objects=2)
        self.problem = world.problem()
        self.demos = rollout(world, episodes=8, seed=0, record=True).demos


@pytest.fixture(scope="module")
def truth(tmp_path_factory):
    return Task(tmp_path_factory.mktemp("contract"))


def through_a_checkpoint(state: dict) -> dict:
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return torch.load(buffer, weights_only=True)  # what training's checkpoints are read with


def check_probabilities(learner: Learner, truth) -> None:
    mdp = truth.problem.mdp
    states = np.arange(mdp.n_states)
    contexts = np.resize(truth.demos.contexts, (mdp.n_states, truth.demos.contexts.shape[1]))
    p = learner.action_probabilities(states, contexts)
    assert p.shape == (mdp.n_states, mdp.n_actions) and p.dtype == np.float64
    assert np.isfinite(p).all() and (p >= 0).all()
    np.testing.assert_allclose(p.sum(1), 1.0, atol=1e-9)
    assert (p[~mdp.valid] == 0).all(), "probability on an invalid action"
    actions = learner.act(states, contexts, np.random.default_rng(0))
    assert mdp.valid[states, actions].all()


@pytest.mark.parametrize("name", sorted(every_learner()))
def test_learner_contract(name, truth) -> None:
    cls = every_learner()[name]
    assert isinstance(cls.name, str) and cls.name and isinstance(getattr(cls, "description", ""), str)
    learner = cls(truth.problem, seed=5)
    learner.setup(truth.demos)
    first = learner.train_step()
    assert math.isfinite(first["log_likelihood"])
    check_probabilities(learner, truth)
    saved = through_a_checkpoint(learner.state_dict())

    resumed = cls(truth.problem, seed=5)
    resumed.setup(truth.demos)
    resumed.load_state_dict(saved)
    assert not tensors_equal(resumed.state_dict(), learner.state_dict()), "load_state_dict lost something"
    assert resumed.train_step() == learner.train_step(), "a resumed learner took another step"
    assert not tensors_equal(resumed.state_dict(), learner.state_dict())
    states = np.arange(truth.problem.mdp.n_states)
    contexts = np.zeros((len(states), truth.demos.contexts.shape[1]), np.float32)
    np.testing.assert_array_equal(resumed.action_probabilities(states, contexts),
                                  learner.action_probabilities(states, contexts))


def test_the_contract_test_sees_a_learner_that_forgets_on_resume(truth) -> None:
    """A learner whose state_dict leaves out its parameters fails the contract (the test can fail)."""
    cls = every_learner()["cnirl"]

    class Forgetful(cls):  # type: ignore[misc, valid-type]
        def load_state_dict(self, state: dict) -> None:
            pass

    learner = Forgetful(truth.problem, seed=5)
    learner.setup(truth.demos)
    learner.train_step()
    resumed = Forgetful(truth.problem, seed=5)
    resumed.setup(truth.demos)
    resumed.load_state_dict(through_a_checkpoint(learner.state_dict()))
    assert tensors_equal(resumed.state_dict(), learner.state_dict())
