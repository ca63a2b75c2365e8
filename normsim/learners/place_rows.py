"""A learner's reward rows where features follow moving entities: one row per (function, the places it reads).

With a moving entity's feature columns in ``phi`` (``LearningProblem.places``), reward function
k = theta_k . phi(s | places) depends on the places of the moving entities whose columns it may
use (with ``structured``: its own entity; without: all of them). A demonstration step's likelihood
uses Q under that step's rows, so the learner plans one row per distinct (k, those places) that
occurs in the demonstrations (batched: one soft value iteration over all of them), and maps each
step and function to its row. Static rows (places read by none of its columns) are one row each.
"""
from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from normsim.core.problem import LearningProblem


class PlaceRows:
    """The distinct (function, places) rows of some steps, and how each step's functions map onto them."""

    def __init__(self, problem: LearningProblem, mask: np.ndarray):
        places = problem.places
        assert places is not None
        self.problem = problem
        self.columns = places.feature_columns  # (phi column d, moving entity m)
        # The moving entities each function k reads through a column it may use (mask [K+1, D]).
        self.reads = [tuple(sorted({m for d, m in self.columns if mask[k, d] != 0})) for k in range(problem.n_rewards)]
        self.keys: list[tuple] = []  # per row: (k, x, y, x, y, ...) of the entities it reads
        self._row_of: dict[tuple, int] = {}

    def rows(self, places: np.ndarray) -> np.ndarray:
        """[K + 1, T] int64: each step's row per function (new (k, places) pairs are added as rows)."""
        T = len(places)
        out = np.empty((len(self.reads), T), np.int64)
        for k, entities in enumerate(self.reads):
            if not entities:  # a static function: one row for every step
                out[k] = self._row((k,))
                continue
            values = places[:, list(entities)].reshape(T, -1)
            distinct, inverse = np.unique(values, axis=0, return_inverse=True)
            ids = np.array([self._row((k, *map(float, row))) for row in distinct], np.int64)
            out[k] = ids[inverse.reshape(-1)]
        return out

    def _row(self, key: tuple) -> int:
        row = self._row_of.get(key)
        if row is None:
            row = self._row_of[key] = len(self.keys)
            self.keys.append(key)
        return row

    @property
    def n_rows(self) -> int:
        return len(self.keys)

    def functions(self, start: int = 0) -> Tensor:
        """[U] long: the function k of rows ``start:``."""
        return torch.as_tensor([key[0] for key in self.keys[start:]], dtype=torch.long)

    def features(self, dtype: torch.dtype, start: int = 0) -> Tensor:
        """[U, S, D]: phi of rows ``start:``, each with its own places (columns a row does not read stay as tabulated)."""
        phi = self.problem.mdp.features
        out = np.repeat(phi[None], self.n_rows - start, axis=0)
        column = self.problem.places.feature_column
        for u, key in enumerate(self.keys[start:]):
            k, at = key[0], dict(zip(self.reads[key[0]], np.asarray(key[1:], float).reshape(-1, 2)))
            for d, m in self.columns:
                if m in at:
                    out[u, :, d] = column(d, at[m])
        return torch.as_tensor(out, dtype=dtype)


def mixed_rows_T(Q: Tensor, states: Tensor, weights_T: Tensor, rows_T: Tensor) -> Tensor:
    """``Qbar_T[a, b] = sum_k weights_T[k, b] * Q[rows_T[k, b], states[b], a]`` for ``Q`` [U, S, A] (action-major)."""
    U, S, A = Q.shape
    flat = Q.transpose(1, 2).reshape(-1)  # [U * A * S], a view of the action-major storage
    index = (rows_T.unsqueeze(1) * A + torch.arange(A).view(1, A, 1)) * S + states.view(1, 1, -1)  # [K+1, A, B]
    return (flat[index] * weights_T.unsqueeze(1)).sum(0)
