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

from torch import Tensor

from normsim.learners.augmented import LinearContextRewardLearner
from normsim.planning import SolveRecord, soft_value_iteration
from normsim.core.problem import LearningProblem


class MLIRL(LinearContextRewardLearner):
    """Maximum-likelihood IRL on the context-augmented MDP (one linear reward per context)"""

    name: ClassVar[str] = "mlirl"
    state_format: ClassVar[str] = "normsim.mlirl"

    def __init__(self, problem: LearningProblem, **hyperparameters: Any) -> None:
        super().__init__(problem, {}, **hyperparameters)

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
