"""Context-conditioned behavioural cloning: a baseline from outside the paper.

An MLP maps ``[state code, activation features of (s, c)]`` straight to action logits;
invalid actions are masked to -inf; it is fitted by cross-entropy on the demonstrated
actions with Adam. No rewards, no planning: it copies the expert where the demonstrations
went and guesses elsewhere, which is what IRL is meant to beat.

* State code (``state_encoding``): ``onehot`` (one column per cell: exact, but no
  generalisation to unvisited cells), ``xy`` (the cell's coordinates scaled to [0, 1]),
  or ``both``. Coordinates and activation features are standardised by the demonstrations'
  mean and std; one-hot columns are left as they are (an unvisited cell's std is 0).
* One ``train_step`` is one epoch over the demonstrations in shuffled minibatches of
  ``batch_size`` (0: the whole set), drawn from the learner's own seeded generator.
"""
from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor

from normsim.core.demonstrations import Demonstrations
from normsim.learners.base import Learner, demonstration_arrays
from normsim.learners.state import check_optimizer_state, clone_tree
from normsim.core.problem import LearningProblem

ENCODINGS = ("onehot", "xy", "both")


class BehaviouralCloning(Learner):
    """Context-conditioned behavioural cloning: an MLP on (state, activation features) -> masked action logits

    Settings:
        hidden (>= 1): hidden layer widths of the policy network
        lr (> 0): Adam step size
        l2 (>= 0): L2 penalty on the weights
        batch_size (>= 1): demonstration steps per minibatch
        state_encoding: how the cell is fed: onehot, xy (scaled coordinates) or both
    """

    name: ClassVar[str] = "bc"
    state_format: ClassVar[str] = "normsim.bc"

    def __init__(self, problem: LearningProblem, *, seed: int = 0, hidden: tuple[int, ...] = (64, 64),
                 lr: float = 3e-3, l2: float = 1e-5, batch_size: int = 512, state_encoding: str = "both") -> None:
        if state_encoding not in ENCODINGS:
            raise ValueError(f"state_encoding must be one of {', '.join(ENCODINGS)}, got {state_encoding!r}")
        hidden = tuple(int(h) for h in hidden)
        super().__init__(problem, seed=seed, hidden=hidden, lr=lr, l2=l2, batch_size=batch_size,
                         state_encoding=state_encoding)
        mdp = problem.mdp
        self.encoding, self.batch_size = state_encoding, int(batch_size)
        self._valid = torch.as_tensor(mdp.valid)
        span = np.maximum(mdp.cells.max(0), 1)
        self._xy = torch.as_tensor(mdp.cells / span, dtype=torch.float32)  # [S, 2] in [0, 1]
        n_onehot = mdp.n_states if state_encoding != "xy" else 0
        n_scaled = problem.activation_size + (2 if state_encoding != "onehot" else 0)
        self._generator = torch.Generator().manual_seed(self.seed)
        with torch.random.fork_rng():  # seeded initialisation that leaves the global RNG alone
            torch.manual_seed(self.seed)
            sizes = (n_onehot + n_scaled, *hidden)
            layers: list[torch.nn.Module] = []
            for a, b in zip(sizes[:-1], sizes[1:]):
                layers += [torch.nn.Linear(a, b), torch.nn.Tanh()]
            self.net = torch.nn.Sequential(*layers, torch.nn.Linear(sizes[-1], mdp.n_actions))
        self._optimizer = torch.optim.Adam(self.net.parameters(), lr=float(lr), weight_decay=float(l2))
        self._mean = torch.zeros(n_scaled)
        self._std = torch.ones(n_scaled)
        self._fitted = False
        self._data: tuple[Tensor, Tensor, Tensor, Tensor] | None = None  # one-hot, raw scaled part, actions, states

    # --- inputs -------------------------------------------------------------------------
    def _raw(self, states: np.ndarray, contexts: np.ndarray) -> tuple[Tensor, Tensor]:
        """(one-hot part [B, S or 0], the part to standardise [B, F (+2)])."""
        states = np.asarray(states, dtype=np.int64).reshape(-1)
        contexts = np.asarray(contexts, dtype=np.float32).reshape(len(states), -1)
        if contexts.shape[1] != self.problem.context_size:
            raise ValueError(f"contexts have {contexts.shape[1]} columns, the problem expects {self.problem.context_size}")
        s = torch.as_tensor(states)
        scaled = torch.as_tensor(np.asarray(self.problem.activation_features(states, contexts), np.float32))
        if self.encoding != "onehot":
            scaled = torch.cat([self._xy[s], scaled], 1)
        onehot = (torch.nn.functional.one_hot(s, self.problem.mdp.n_states).float() if self.encoding != "xy"
                  else torch.zeros(len(s), 0))
        return onehot, scaled

    def _standardised(self, onehot: Tensor, scaled: Tensor) -> Tensor:
        return torch.cat([onehot, (scaled - self._mean) / self._std], 1)

    def _log_probs(self, x: Tensor, states: Tensor) -> Tensor:
        logits = self.net(x).masked_fill(~self._valid[states], float("-inf"))
        return torch.log_softmax(logits, 1)

    # --- Learner --------------------------------------------------------------------------
    def setup(self, demos: Demonstrations) -> None:
        states, actions = demonstration_arrays(self.problem, demos)
        onehot, scaled = self._raw(states, demos.contexts)
        if not self._fitted:  # a loaded state keeps its own normaliser
            self._mean, self._std = scaled.mean(0), scaled.std(0, unbiased=False).clamp_min(1e-6)
            self._fitted = True
        self._data = (onehot, scaled, torch.as_tensor(actions), torch.as_tensor(states))

    def train_step(self) -> dict[str, float]:
        if self._data is None:
            raise RuntimeError("call setup(demos) before training")
        onehot, scaled, a, s = self._data
        x = self._standardised(onehot, scaled)  # here, not in setup: a resume may load another normaliser
        n = len(a)
        size = self.batch_size if 0 < self.batch_size < n else n
        total = 0.0
        for batch in torch.randperm(n, generator=self._generator).split(size):
            self._optimizer.zero_grad(set_to_none=True)
            log_p = self._log_probs(x[batch], s[batch]).gather(1, a[batch, None]).squeeze(1)
            loss = -log_p.mean()
            loss.backward()
            self._optimizer.step()
            total -= loss.item() * len(batch)
        self.iteration += 1
        return {"log_likelihood": total / n}

    def action_probabilities(self, states: np.ndarray, contexts: np.ndarray) -> np.ndarray:
        states = np.asarray(states, dtype=np.int64).reshape(-1)
        with torch.no_grad():
            x = self._standardised(*self._raw(states, contexts))
            p = self._log_probs(x, torch.as_tensor(states)).exp().double().numpy()
        return p / p.sum(1, keepdims=True)

    # --- checkpoints: tensors and plain data only (torch.load(weights_only=True)) ----------
    def state_dict(self) -> dict:
        return {
            **self.envelope(),
            "net": {k: v.detach().clone() for k, v in self.net.state_dict().items()},
            "optimizer": clone_tree(self._optimizer.state_dict()),
            "generator": self._generator.get_state(),
            "mean": self._mean.clone(), "std": self._std.clone(), "fitted": self._fitted,
        }

    def load_state_dict(self, state: dict) -> None:
        self.open_envelope(state)
        self.net.load_state_dict(state["net"])
        check_optimizer_state(self._optimizer, state["optimizer"])
        self._optimizer.load_state_dict(state["optimizer"])
        self._generator.set_state(state["generator"])
        self._mean, self._std, self._fitted = state["mean"].clone(), state["std"].clone(), bool(state["fitted"])
