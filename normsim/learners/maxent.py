"""A MaxEnt-style feature-matching learner on the context-augmented MDP (``maxent``).

Not Ziebart et al.'s (2008) finite-horizon algorithm: its policy is the *stationary*
discounted soft-optimal one (the infinite-horizon soft value iteration, the same policy at
every step), and only the visitation is counted over a finite horizon. It fits the
reward by matching feature expectations, as MaxEnt IRL does.

One linear reward per context, ``R(s, c) = theta[c] . phi(s)`` (``normsim.learners.augmented``).
Each ``train_step``:

1. the policy: the log-mean-exp soft value iteration of ``R`` over the augmented states
   (``normsim.planning``, the planner the expert and every learner share) and its
   Boltzmann policy ``pi = softmax(beta * Q)`` over the valid actions;
2. expected state-context visitation by forward propagation over a finite horizon ``H``
   from the demonstrations' empirical initial distribution ``d_0``:
   ``d_{t+1}(x') = sum_{x, a} d_t(x) pi(a | x) P(x' | x, a)`` (one adjoint product of the
   transitions per step), ``mu = sum_{t < H} w_t d_t``;
3. the gradient ``beta * (empirical - expected)`` feature expectations, ``phi(s) (x) onehot(c)``
   contracted with the visitation, and an Adam step (ascent).

Conventions (the same on both sides of the gradient): each step's weight ``w_t`` is 1 by
default (``discount_visitation=False``: every demonstrated step counts alike), or
``gamma^t`` with ``discount_visitation=True`` (as in maximum-causal-entropy IRL with
discounting); an episode that reached a terminal cell keeps being counted there
(absorbing, context frozen, as in the augmented MDP) until ``H``; ``H`` defaults to the
longest demonstration plus one. The reported ``log_likelihood`` is the demonstrations'
mean per-step log-likelihood under ``pi``, for comparison with the other learners.
"""
from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor

from normsim.learners.augmented import LinearContextRewardLearner
from normsim.planning import SolveRecord, boltzmann_policy, soft_value_iteration
from normsim.core.problem import LearningProblem


class MaxEntIRL(LinearContextRewardLearner):
    """MaxEnt-style IRL on the context-augmented MDP (stationary discounted policy, feature matching, one reward per context)

    Settings:
        horizon: steps of the visitation count (null: the longest demonstration + 1)
        discount_visitation: count step t with weight gamma^t instead of 1
    """

    name: ClassVar[str] = "maxent"
    state_format: ClassVar[str] = "normsim.maxent"

    def __init__(self, problem: LearningProblem, *, horizon: int | None = None, discount_visitation: bool = False,
                 **hyperparameters: Any) -> None:
        super().__init__(problem, dict(horizon=horizon, discount_visitation=discount_visitation), **hyperparameters)
        self.horizon_hp = None if horizon is None else int(horizon)
        self.discount_visitation = bool(discount_visitation)

    # --- the demonstrations' side ---------------------------------------------------------------

    def _on_demos(self) -> None:
        """Empirical feature expectations and initial distribution, once."""
        aug, d, demos = self.aug, self._demos, self._raw_demos
        offsets = d["offsets"]
        lengths = np.diff(offsets)
        E = int((lengths > 0).sum())
        H = self.horizon_hp if self.horizon_hp is not None else int(lengths.max()) + 1
        self.horizon = H
        x = d["x"].numpy()
        t = np.arange(len(x)) - np.repeat(offsets[:-1], lengths)  # step within its episode
        weight = self._discount(t) * (t < H)
        visits = np.bincount(x, weights=weight, minlength=aug.n_states)
        # The arrival after an episode's last step: if it is a terminal cell, the episode stays there
        # (context frozen) for the rest of the horizon, exactly as the model's absorbing cells do.
        last = offsets[1:][lengths > 0] - 1
        arrival = self.problem.mdp.next_state[demos.states[last], demos.actions[last]]
        ended = self.problem.mdp.terminal[arrival]
        x_end = arrival[ended] * aug.n_contexts + aug.split(x[last[ended]])[1]
        t_end = lengths[lengths > 0][ended]
        tail = np.array([self._discount(np.arange(a, H)).sum() if a < H else 0.0 for a in range(H + 1)])
        visits += np.bincount(x_end, weights=tail[np.minimum(t_end, H)], minlength=aug.n_states)
        self._empirical = aug.feature_expectations(torch.as_tensor(visits / max(E, 1), dtype=self.dtype))
        self._d0 = torch.as_tensor(aug.initial_distribution(demos), dtype=self.dtype)

    def _discount(self, t: np.ndarray) -> np.ndarray:
        t = np.asarray(t, dtype=np.float64)
        return self.gamma**t if self.discount_visitation else np.ones_like(t)

    # --- the model's side ----------------------------------------------------------------------

    def _solve(self, record: SolveRecord | None, init: Tensor | None) -> Tensor:
        aug = self._require_aug()
        with torch.no_grad():
            return soft_value_iteration(aug.reward(self.theta.detach())[None], aug.transitions, aug.valid_tensor,
                                        self.gamma, self.beta, tol=self.vi_tol, max_iter=self.vi_max_iter,
                                        init=init, record=record, memory=self.anderson)[0]

    def expected_visitation(self, pi: Tensor) -> Tensor:
        """``[S|C|]`` discounted visitation over the horizon from the empirical initial distribution."""
        trans = self._require_aug().transitions
        d = self._d0.clone()
        mu = torch.zeros_like(d)
        g = self.gamma if self.discount_visitation else 1.0
        scale = 1.0
        pi = pi.unsqueeze(0)
        for _ in range(self.horizon):
            mu.add_(d, alpha=scale)
            d = trans.expect_T(pi * d[None, :, None])[0]
            scale *= g
        return mu

    def train_step(self) -> dict[str, float]:
        self._require_demos()
        aug = self.aug
        Q = self._solve(self._record, self._record.V)
        pi = boltzmann_policy(Q, aug.valid_tensor, self.beta)
        expected = aug.feature_expectations(self.expected_visitation(pi))
        log_likelihood = self.demo_log_likelihood(Q)
        gap = self._empirical - expected
        self._optimizer.zero_grad(set_to_none=True)
        self.theta.grad = -(self.beta * gap - 2 * self.l2 * self.theta.detach())
        self._optimizer.step()
        self.iteration += 1
        return {"log_likelihood": log_likelihood.item(), "feature_gap": gap.abs().max().item(),
                "vi_sweeps": float(self._record.sweeps), "vi_converged": float(self._record.converged),
                "augmented_states": float(aug.n_states)}
