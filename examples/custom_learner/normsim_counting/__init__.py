"""A custom normsim learner: how often the expert took each action per (cell, context)."""
from typing import ClassVar

import numpy as np
import torch
from normsim.learners import Learner


class CountingLearner(Learner):
    """Example plug-in: smoothed action counts per (cell, context)

    Settings:
        smoothing (> 0): pseudo-count added to every valid action's count
    """  # the bound is checked before the learner is built: an unseen context would divide by zero

    name: ClassVar[str] = "counting"

    def __init__(self, problem, *, seed: int = 0, smoothing: float = 0.1) -> None:
        super().__init__(problem, seed=seed, smoothing=smoothing)  # hyperparameters go to model.json
        if problem.context_size > 16:
            raise ValueError("counting keys contexts by their 0/1 flags: at most 16 columns")
        self.smoothing, mdp = float(smoothing), problem.mdp
        self.valid = torch.as_tensor(mdp.valid, dtype=torch.float64)
        self.counts = torch.zeros(mdp.n_states, 2 ** problem.context_size, mdp.n_actions, dtype=torch.float64)

    def _keys(self, contexts: np.ndarray) -> torch.Tensor:  # a context of 0/1 flags -> one integer
        flags = np.asarray(contexts).reshape(len(contexts), -1) > 0.5
        return torch.as_tensor(flags @ (1 << np.arange(flags.shape[1])))

    def setup(self, demos) -> None:  # the training demonstrations, given once
        self.demos = demos

    def train_step(self) -> dict[str, float]:
        d = self.demos
        if self.iteration == 0:  # counting takes one pass; a resumed learner has its counts already
            index = (torch.as_tensor(d.states), self._keys(d.contexts), torch.as_tensor(d.actions))
            self.counts.index_put_(index, torch.ones(len(d.states), dtype=torch.float64), accumulate=True)
        self.iteration += 1
        p = self.action_probabilities(d.states, d.contexts)[np.arange(d.n_steps), d.actions]
        return {"log_likelihood": float(np.log(p).mean())}

    def action_probabilities(self, states: np.ndarray, contexts: np.ndarray) -> np.ndarray:
        s = torch.as_tensor(np.asarray(states, dtype=np.int64).reshape(-1))
        here, anywhere = self.counts[s, self._keys(contexts)], self.counts[s].sum(1)
        counts = torch.where(here.sum(1, keepdim=True) > 0, here, anywhere)  # an unseen context: the cell's counts
        p = (counts + self.smoothing) * self.valid[s]  # exactly 0 on invalid actions
        return (p / p.sum(1, keepdim=True)).numpy()

    def state_dict(self) -> dict:  # tensors and plain data only: checkpoints load with weights_only=True
        return {"counts": self.counts.clone(), "iteration": self.iteration}

    def load_state_dict(self, state: dict) -> None:
        self.counts, self.iteration = state["counts"].clone(), int(state["iteration"])
