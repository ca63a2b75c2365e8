"""Numerical stress: no NaN or inf in value iteration, the Boltzmann likelihood or its gradients.

Temperatures beta in {0.1, 5, 50, 200}; rewards and sanctions up to 1e6; one-state and
one-action worlds. Three paths: ``normsim.planning`` on random small MDPs (a hypothesis
property: ``test_planning`` covers fixed worlds), CNIRL's ``train_step`` on tiny problems,
and the norm expert on a scenario whose sanctions and domain reward are 1e6.
(``NORMSIM_FUZZ_PROFILE=slow`` runs the property with 1000 examples.)
"""
from __future__ import annotations

import dataclasses
import math
import os
from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from normsim.demos import Demonstrations
from normsim.evaluation.rollout import rollout
from normsim.expert import NormExpert, expert_q
from normsim.learners.cnirl import CNIRL
from normsim.planning import SolveRecord, boltzmann_log_probs, boltzmann_policy, mellowmax, soft_value_iteration
from normsim.training import TrainConfig, train
from normsim.worlds import make_world
from normsim.core.problem import LearningProblem, RewardSpec, TabularMDP
from paths import ROOT
from small_world import SMALL_PARTY, write_small_party
from normsim.testing import make_synthetic

BETAS = (0.1, 5.0, 50.0, 200.0)
_SLOW = os.environ.get("NORMSIM_FUZZ_PROFILE", "") == "slow"


def finite(*tensors: torch.Tensor) -> bool:
    return all(bool(torch.isfinite(t).all()) for t in tensors)


# --- planning on random small MDPs -------------------------------------------------------------


@st.composite
def small_mdps(draw):
    S, A = draw(st.integers(1, 6)), draw(st.integers(1, 4))
    next_state = np.array(draw(st.lists(st.integers(0, S - 1), min_size=S * A, max_size=S * A)), np.int64).reshape(S, A)
    valid = np.array(draw(st.lists(st.booleans(), min_size=S * A, max_size=S * A)), bool).reshape(S, A)
    valid[np.arange(S), draw(st.lists(st.integers(0, A - 1), min_size=S, max_size=S))] = True
    next_state[~valid] = np.nonzero(~valid)[0]  # an invalid action points back, as TabularMDP says
    return next_state, valid


@settings(max_examples=1000 if _SLOW else 40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(mdp=small_mdps(), beta=st.sampled_from(BETAS), scale=st.sampled_from([1.0, 1e3, 1e6]),
       gamma=st.sampled_from([0.0, 0.5, 0.9, 0.99]), K=st.integers(1, 3), seed=st.integers(0, 2**16),
       dtype=st.sampled_from([torch.float64, torch.float32]))
def test_soft_vi_likelihood_and_gradient_are_finite(mdp, beta, scale, gamma, K, seed, dtype):
    next_state, valid = mdp
    rng = np.random.default_rng(seed)
    R = torch.tensor(scale * rng.normal(size=(K, len(valid))), dtype=dtype, requires_grad=True)
    record = SolveRecord()
    Q = soft_value_iteration(R, next_state, valid, gamma, beta, record=record, max_iter=5000)
    ok = torch.as_tensor(valid)
    assert finite(Q) and record.converged
    V = mellowmax(Q, ok, beta)
    assert finite(V)
    # Mellowmax lies between the mean and the max of the valid Q values (up to rounding).
    Qm = torch.where(ok, Q, torch.nan)
    slack = 1e-5 * (1 + Q.abs().amax()) if dtype == torch.float32 else 1e-9 * (1 + Q.abs().amax())
    assert bool((V <= Qm.nan_to_num(-torch.inf).amax(-1) + slack).all())
    assert bool((V >= Qm.nanmean(-1) - slack).all())
    logp = boltzmann_log_probs(Q, ok, beta)
    assert not torch.isnan(logp).any() and finite(logp[:, ok]) and bool((logp[:, ~ok] == -torch.inf).all())
    p = boltzmann_policy(Q, ok, beta)
    assert finite(p) and torch.allclose(p.sum(-1), torch.ones((), dtype=dtype), atol=1e-5) and bool((p[:, ~ok] == 0).all())
    # The likelihood of random valid actions, and its gradient through the implicit adjoint.
    actions = torch.as_tensor([[rng.choice(np.flatnonzero(row)) for row in valid] for _ in range(K)])
    loss = -logp.gather(-1, actions.unsqueeze(-1)).sum() + Q.mean()
    loss.backward()
    assert finite(loss.detach(), R.grad)


# --- CNIRL on tiny problems ----------------------------------------------------------------------


def tiny_problem(S: int, A: int, beta: float, feature_scale: float = 1.0) -> tuple[LearningProblem, Demonstrations]:
    """A ring of S states and A actions (action a moves a steps on), one context column, 2 reward functions."""
    next_state = (np.arange(S)[:, None] + np.arange(A)[None, :]) % S
    features = feature_scale * np.stack([np.arange(S) == 0, np.ones(S)], axis=1).astype(np.float64)
    mdp = TabularMDP(next_state.astype(np.int64), np.ones((S, A), bool), features, ("first", "bias"),
                     np.stack([np.arange(S), np.zeros(S)], 1).astype(np.int64), np.zeros(S, bool), 0, 0.9,
                     tuple(f"a{i}" for i in range(A)))

    def activation_features(states: np.ndarray, contexts: np.ndarray) -> np.ndarray:
        return np.concatenate([np.asarray(contexts, np.float32), (np.asarray(states)[:, None] == 0).astype(np.float32)], 1)

    problem = LearningProblem(mdp, (RewardSpec("domain"), RewardSpec("n[0]", "n", 0, "obligation")), beta, 1, 2, activation_features)
    rng = np.random.default_rng(0)
    T = 12
    demos = Demonstrations(np.array([0, 5, T], np.int64), rng.integers(0, S, T).astype(np.int64),
                           rng.integers(0, 2, (T, 1)).astype(np.float32), rng.integers(0, A, T).astype(np.int64))
    return problem, demos


def check_learner(learner: CNIRL, demos: Demonstrations, steps: int = 3) -> list[dict[str, float]]:
    rows = []
    for _ in range(steps):
        row = learner.train_step()
        assert all(math.isfinite(v) for v in row.values()), row
        assert row["log_likelihood"] <= 1e-9
        assert finite(learner.theta.detach(), *(p.detach() for p in learner.alpha.parameters()))
        assert learner.theta.grad is not None and finite(learner.theta.grad)
        assert all(p.grad is None or finite(p.grad) for p in learner.alpha.parameters())
        rows.append(row)
    p = learner.action_probabilities(demos.states, demos.contexts)
    valid = learner.problem.mdp.valid[demos.states]
    assert np.isfinite(p).all() and np.allclose(p.sum(1), 1.0) and (p[~valid] == 0).all()
    assert np.isfinite(learner.rewards()).all()
    return rows


@pytest.mark.parametrize("beta", BETAS)
@pytest.mark.parametrize("S, A", [(1, 3), (4, 1), (1, 1)], ids=["one-state", "one-action", "one-state-one-action"])
def test_cnirl_in_degenerate_worlds(S, A, beta):
    """One state or one action: every policy is the same, the likelihood is log(1/A) and nothing is NaN."""
    problem, demos = tiny_problem(S, A, beta, feature_scale=1e6)
    learner = CNIRL(problem, seed=0, theta_init=1.0)
    learner.setup(demos)
    rows = check_learner(learner, demos)
    if S == 1 or A == 1:
        assert all(abs(row["log_likelihood"] + math.log(A)) < 1e-9 for row in rows)


@pytest.mark.parametrize("beta", BETAS)
@pytest.mark.parametrize("theta_init", [0.1, 1e3, 1e6])
def test_cnirl_train_step_with_huge_rewards(beta, theta_init):
    """Rewards of up to ~1e6 (theta_init scales theta . phi) at every temperature."""
    truth = make_synthetic(size=4, n_guests=1, n_episodes=8, max_steps=10, seed=1, beta=beta)
    learner = CNIRL(truth.problem, seed=0, theta_init=theta_init)
    learner.setup(truth.demos)
    assert float(learner.reward_tensor().detach().abs().max()) > 0.1 * theta_init
    check_learner(learner, truth.demos)


@pytest.mark.parametrize("beta", [5.0, 200.0])
def test_cnirl_float32_with_huge_rewards(beta):
    truth = make_synthetic(size=4, n_guests=1, n_episodes=8, max_steps=10, seed=2, beta=beta)
    learner = CNIRL(truth.problem, seed=0, theta_init=1e6, dtype="float32")
    learner.setup(truth.demos)
    check_learner(learner, truth.demos)


def test_cnirl_on_a_problem_rescaled_to_huge_features():
    """phi scaled by 1e6 (one feature column enormous beside the others) and the steepest beta."""
    truth = make_synthetic(size=4, n_guests=1, n_episodes=8, max_steps=10, seed=3, beta=200.0)
    mdp = dataclasses.replace(truth.problem.mdp, features=truth.problem.mdp.features * np.array([1e6, 1.0]))
    learner = CNIRL(dataclasses.replace(truth.problem, mdp=mdp), seed=0)
    learner.setup(truth.demos)
    check_learner(learner, truth.demos)


# --- the expert and the training driver on a scenario with 1e6 sanctions -------------------------


def huge_party(folder: Path, expert_beta: float, beta: float) -> Path:
    norms = (ROOT / "norms" / "cocktail_party.yaml").read_text().replace("sanction: 3.0", "sanction: 1000000.0")
    text = (SMALL_PARTY.replace("reward: 1.0", "reward: 1000000.0")
            .replace("expert_beta: 15.0", f"expert_beta: {expert_beta}").replace("beta: 5.0", f"beta: {beta}", 1)
            .replace("objects: 1", "objects: 2"))
    return write_small_party(folder, text, norms)


@pytest.mark.parametrize("beta", BETAS)
def test_expert_and_training_with_sanctions_of_a_million(tmp_path, beta):
    world = make_world(str(huge_party(tmp_path, expert_beta=beta, beta=beta)))
    assert world.expert_rewards.max() == 1e6 and world.expert_rewards.min() == -1e6
    q = expert_q(world)
    assert np.isfinite(q).all()
    result = rollout(world, episodes=3, seed=0, record=True)  # rng.choice refuses NaN probabilities
    assert result.demos.n_steps > 0
    expert = NormExpert(world)
    from normsim.worlds import make_env

    env = make_env(world)
    env.reset(seed=0)
    expert.reset(env, "robot", np.random.default_rng(0))
    p = expert.action_probabilities()
    assert np.isfinite(p).all() and abs(p.sum() - 1) < 1e-12
    learner = train(world, result.demos, tmp_path / "model", TrainConfig(iterations=2, pictures=False, progress=False))
    assert finite(learner.theta.detach())
    rows = [__import__("json").loads(line) for line in (tmp_path / "model" / "metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 2 and all(math.isfinite(row["log_likelihood"]) for row in rows)
