"""Maximum-likelihood IRL (Babes-Vroman et al. 2011) on the context-augmented MDP.

One linear reward per context, ``R(s, c) = theta[c] . phi(s)`` (``normsim.learners.augmented``),
the Boltzmann policy ``softmax(beta * Q(x, .))`` of the log-mean-exp soft value iteration
over the augmented states ``x = (s, c)`` (``normsim.planning``, the same planning model as
the expert and CNIRL), and gradient ascent on the mean per-step log-likelihood of the
demonstrations with Adam. The gradient is autograd's through the soft value iteration,
whose adjoint (the fixed point ``dQ/dtheta`` that MLIRL iterates) planning solves
implicitly. One ``train_step`` = one soft VI (forward + adjoint) over ``S |C|`` states.
"""
from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor

from normsim.learners.augmented import AugmentedLearner, clone_tree, maybe_clone
from normsim.planning import SolveRecord, soft_value_iteration
from normsim.worlds.tabular import LearningProblem


class MLIRL(AugmentedLearner):
    name: ClassVar[str] = "mlirl"
    description: ClassVar[str] = "Maximum-likelihood IRL on the context-augmented MDP (one linear reward per context)"
    STATE_FORMAT: ClassVar[str] = "normsim.mlirl"

    def __init__(self, problem: LearningProblem, *, seed: int = 0, lr: float = 0.05, l2: float = 0.0,
                 theta_init: float = 0.0, vi_tol: float = 1e-6, vi_max_iter: int = 1000, anderson: int = 1,
                 **common: Any) -> None:
        super().__init__(problem, dict(lr=lr, l2=l2, theta_init=theta_init, vi_tol=vi_tol, vi_max_iter=vi_max_iter,
                                       anderson=anderson), seed=seed, **common)
        self.lr, self.l2, self.theta_init = float(lr), float(l2), float(theta_init)
        self.vi_tol, self.vi_max_iter, self.anderson = float(vi_tol), int(vi_max_iter), int(anderson)
        self.theta: torch.nn.Parameter | None = None
        self._record = SolveRecord()
        self._eval_cache: tuple[int, Tensor] | None = None

    def _init_parameters(self) -> None:
        aug = self._require_aug()
        shape = (aug.n_contexts, self.problem.mdp.n_features)
        self.theta = torch.nn.Parameter(self.theta_init * torch.randn(*shape, generator=self._generator, dtype=self.dtype))
        self._optimizer = torch.optim.Adam([self.theta], lr=self.lr)
        self._record = SolveRecord()
        self._eval_cache = None

    def _solve(self, record: SolveRecord, init: Tensor | None) -> Tensor:
        aug = self._require_aug()
        return soft_value_iteration(aug.reward(self.theta)[None], aug.transitions, aug.valid_tensor, self.gamma,
                                    self.beta, tol=self.vi_tol, max_iter=self.vi_max_iter, init=init,
                                    adjoint_init=record.adjoint, record=record, memory=self.anderson)[0]

    def objective(self) -> Tensor:
        """Mean per-step log-likelihood (differentiable); advances the warm starts."""
        return self.demo_log_likelihood(self._solve(self._record, self._record.V))

    def train_step(self) -> dict[str, float]:
        self._require_demos()
        self._optimizer.zero_grad(set_to_none=True)
        log_likelihood = self.objective()
        loss = self.l2 * self.theta.pow(2).sum() - log_likelihood
        loss.backward()
        self._optimizer.step()
        self.iteration += 1
        rec = self._record
        return {"log_likelihood": log_likelihood.item(), "loss": loss.item(), "vi_sweeps": float(rec.sweeps),
                "adjoint_sweeps": float(rec.adjoint_sweeps), "vi_converged": float(rec.converged and rec.adjoint_converged),
                "augmented_states": float(self.aug.n_states)}

    def _policy_q(self) -> Tensor:
        if self._eval_cache is None or self._eval_cache[0] != self.iteration:
            with torch.no_grad():
                Q = self._solve(SolveRecord(), self._record.V)
            self._eval_cache = (self.iteration, Q)
        return self._eval_cache[1]

    def reward_weights(self) -> np.ndarray:
        self._require_aug()
        return self.theta.detach().double().numpy().copy()

    def _learner_state(self) -> dict:
        return {"theta": self.theta.detach().clone(), "optimizer": clone_tree(self._optimizer.state_dict()),
                "warm_start": {"V": maybe_clone(self._record.V), "adjoint": maybe_clone(self._record.adjoint)}}

    def _load_learner_state(self, state: dict) -> None:
        if tuple(state["theta"].shape) != tuple(self.theta.shape):
            raise ValueError(f"theta shape {tuple(state['theta'].shape)} does not fit {tuple(self.theta.shape)}")
        with torch.no_grad():
            self.theta.copy_(state["theta"])
        self._optimizer.load_state_dict(state["optimizer"])
        warm = state["warm_start"]
        self._record = SolveRecord(V=maybe_clone(warm["V"]), adjoint=maybe_clone(warm["adjoint"]))
        self._eval_cache = None
