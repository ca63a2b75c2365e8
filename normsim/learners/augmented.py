"""The context-augmented MDP the baseline IRL learners (MLIRL, MaxEnt IRL, BIRL) run on.

The baselines of the paper (V-D) know nothing of norms: they fold the context into the
state and learn one reward over S x C. This module builds that MDP from a
``LearningProblem`` and the training demonstrations.

States
------
Augmented state ``x = s * |C| + c``: the robot's cell ``s`` and the joint context index
``c``. Each entity's context row (its ``len(problem.context_names)`` columns of the
context vector) takes one of a small set of *values*, the distinct rows seen in the
demonstrations over all entities (entities of one kind share the value set, so |C| is
``k ** N``): party ``wants`` in {0, 1} (k = 2), marathon ``(needs_help, passing_by)``
in {(0,0), (1,0), (0,1)} (k = 3). ``c = sum_i v_i * k ** (N - 1 - i)``, entity 0 most
significant. A context row never seen in the demonstrations maps to the nearest value
(L1), so a learner can act on any context.

Context model (estimated, factored)
-----------------------------------
The humans are independent of each other, and the robot changes an entity's context
only by reaching it (serving a guest, standing at a supply location). So, per entity i,
``P_i(v' | v, reached)`` with ``reached = problem.entity_reached[i, s_{t+1}]`` is counted
from consecutive demonstration steps ``(c_t, s_{t+1}, c_{t+1})``, with add-one (Laplace)
smoothing ``pseudo_count`` on every cell. The joint context moves as the product over
entities; the cell moves deterministically (``mdp.next_state``). Terminal cells are
absorbing with their context frozen (the episode is over there). The estimated model is
Markov in (s, c) only: what the context does not show (the marathon runner's position,
a guest's remaining patience) is averaged over, which is the baselines' handicap. A second
one is timing: a reward on S x C pays for the state the robot is in *after* the humans
reacted, so a served guest's help lands in (its cell, not wanting) -- the very state of a
disturbance; the baselines tell the two apart only through the estimated context dynamics
and the states on the way.

Transitions are never dense. Two exact representations of the same operator implement
``planning.Transitions`` (so the planning module's soft value iteration, with its
implicit adjoint, runs on either):

* ``sparse`` (default): a ``planning.SparseTransitions`` over ``[S|C| * A, S|C|]``, built
  vectorised (one numpy block per distinct "which entities does this cell reach" pattern,
  a Kronecker product of the per-entity matrices). With smoothing every context can
  follow every other, so a row has |C| entries: ``nnz = S * A * |C|**2`` (never the dense
  ``(S |C|)**2 * A``).
* ``factored``: the product structure kept, ``expect`` applied as one small contraction
  per entity: ``O(S * A * |C| * N * k)`` time and ``O(S * A * |C|)`` memory. Still
  exponential in N, only with a smaller constant; offered for the larger runs.

Reward features
---------------
``phi_aug(s, c) = phi(s) (x) onehot(c)``, dimension ``D * |C|``: a separate linear reward
per context, the standard way to fold a discrete context into a tabular IRL. It is the
most expressive linear reward on S x C built from the domain features (any context-
dependent weighting of phi, so every norm's reward is representable), and it is exactly
the choice whose cost the paper's claim is about: parameters and planning grow with |C|.
The weights are stored as ``theta[|C|, D]`` and ``R = phi @ theta.T`` (``[S, |C|]``,
flattened s-major); the crossed matrix is never built.

Budget guard
------------
``AugmentedMDP.build`` refuses with a ``NormsimError`` (saying how large it would be)
when ``S |C|`` exceeds ``max_states`` or the transition storage would exceed
``max_bytes``, instead of exhausting memory.
"""
from __future__ import annotations

import abc
import warnings
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor

from normsim.core.demonstrations import Demonstrations
from normsim.errors import NormsimError
from normsim.learners.base import Learner, demonstration_arrays
from normsim.learners.state import check_optimizer_state, clone_tree, maybe_clone
from normsim.planning import SolveRecord, SparseTransitions, boltzmann_policy, masked_logits
from normsim.core.problem import LearningProblem

__all__ = ["AugmentedLearner", "AugmentedMDP", "ContextModel", "FactoredTransitions", "DEFAULT_MAX_STATES", "DEFAULT_MAX_BYTES",
           "REPRESENTATIONS", "estimate_context_model"]

DEFAULT_MAX_STATES = 2_000_000
DEFAULT_MAX_BYTES = 6 * 2**30
REPRESENTATIONS = ("sparse", "factored")
# Peak bytes per stored transition entry of the sparse form while building: COO (two int64
# indices, one float64), coalesce's sort buffers, and three CSR copies (row-major,
# action-major, its transpose; int64 column + float64 value each).
_SPARSE_BYTES_PER_ENTRY = 96


@dataclass(frozen=True)
class ContextModel:
    """Per-entity context values and transition tables, estimated from demonstrations."""

    values: np.ndarray  # [k, m] float32: the distinct per-entity context rows
    transitions: np.ndarray  # [N, 2, k, k] float64: P_i(v' | v, reached), rows sum to 1
    counts: np.ndarray  # [N, 2, k, k] int64: the raw counts behind them

    @property
    def n_entities(self) -> int:
        """N, the entities whose context rows make up a context."""
        return len(self.transitions)

    @property
    def n_values(self) -> int:
        """k, the distinct context rows any one entity was seen with."""
        return len(self.values)

    @property
    def n_contexts(self) -> int:
        return self.n_values ** self.n_entities

    def value_indices(self, contexts: np.ndarray) -> np.ndarray:
        """``[T, N]`` value index of each entity's context row (nearest value, L1)."""
        contexts = np.asarray(contexts, dtype=np.float32)
        T, m = contexts.shape[0], self.values.shape[1]
        rows = contexts.reshape(T, self.n_entities, m)
        gap = np.abs(rows[:, :, None, :] - self.values[None, None]).sum(-1)  # [T, N, k]
        return gap.argmin(-1).astype(np.int64)

    @cached_property
    def strides(self) -> np.ndarray:
        """``[N]``: entity 0 is the most significant digit of the joint index."""
        k, N = self.n_values, self.n_entities
        return (k ** np.arange(N - 1, -1, -1)).astype(np.int64)

    def context_index(self, contexts: np.ndarray) -> np.ndarray:
        """``[T]`` joint context index of each context vector."""
        return self.value_indices(contexts) @ self.strides

    def context_vectors(self, index: np.ndarray) -> np.ndarray:
        """``[T, N * m]`` the context vectors of joint indices (the inverse of ``context_index``)."""
        index = np.asarray(index, dtype=np.int64).reshape(-1)
        digits = (index[:, None] // self.strides[None]) % self.n_values  # [T, N]
        return self.values[digits].reshape(len(index), -1)


def estimate_context_model(problem: LearningProblem, demos: Demonstrations, pseudo_count: float = 1.0) -> ContextModel:
    """Count ``P_i(v' | v, reached_i(s_{t+1}))`` from consecutive steps of the demonstrations."""
    if problem.places is not None:  # said plainly, before the context's shape would refuse it obscurely
        raise NormsimError("the context-augmented baselines count discrete context values and cells reached; a world whose "
                           "norms follow moving entities' places is not modelled by them (train cnirl or bc)", field="learner")
    m = len(problem.context_names) or 1
    N = problem.context_size // m
    if problem.entity_reached is None or problem.entity_reached.shape[0] != N:
        raise NormsimError(f"the problem's entity_reached must be [N={N}, S]", field="entity_reached")
    contexts = np.asarray(demos.contexts, dtype=np.float32)
    if contexts.ndim != 2 or contexts.shape[1] != problem.context_size:
        raise NormsimError(f"demonstration contexts have shape {contexts.shape}, expected [T, {problem.context_size}]",
                           field="contexts")
    if len(contexts) == 0:
        raise NormsimError("no demonstration steps to estimate the context model from", field="demonstrations")
    values = np.unique(contexts.reshape(-1, m), axis=0).astype(np.float32)  # [k, m], sorted
    model = ContextModel(values, np.zeros((N, 2, len(values), len(values))), np.zeros((N, 2, len(values), len(values)), np.int64))
    v = model.value_indices(contexts)  # [T, N]
    # Consecutive pairs inside an episode: t and t + 1 with t + 1 not an episode start.
    follows = np.ones(len(contexts), bool)
    follows[np.asarray(demos.offsets[:-1], dtype=np.int64)] = False
    nxt = np.flatnonzero(follows)  # indices of t + 1
    prev = nxt - 1
    reached = problem.entity_reached[:, np.asarray(demos.states, dtype=np.int64)[nxt]].T.astype(np.int64)  # [P, N]
    entity = np.broadcast_to(np.arange(N), reached.shape)
    counts = np.zeros((N, 2, len(values), len(values)), np.int64)
    np.add.at(counts, (entity.ravel(), reached.ravel(), v[prev].ravel(), v[nxt].ravel()), 1)
    smoothed = counts + float(pseudo_count)
    transitions = smoothed / smoothed.sum(-1, keepdims=True)
    return ContextModel(values, transitions, counts)


class FactoredTransitions:
    """The augmented MDP's transitions with the product over entities kept (``planning.Transitions``).

    ``expect(V)[x = (s, c), a] = G[next_state[s, a], c]`` with
    ``G[s', c] = sum_{c'} prod_i P_i(c'_i | c_i, reached_i(s')) V[(s', c')]``: the context
    contraction depends only on the next cell, so it is done once per cell (one small
    ``k x k`` product per entity) and then gathered per action; on terminal cells the
    context is frozen (``expect(V)[(s, c), a] = V[(s, c)]``). ``expect_T`` is its exact adjoint.
    """

    def __init__(self, next_state: np.ndarray, terminal: np.ndarray, reached: np.ndarray, model: ContextModel):
        ns = np.asarray(next_state, dtype=np.int64)
        self._S, self._A = ns.shape
        self._N, self._k = model.n_entities, model.n_values
        self._C = model.n_contexts
        term = np.asarray(terminal, dtype=bool)
        self._ns_am = torch.as_tensor(ns.T.reshape(-1).copy())  # [A * S] action-major (a, s) -> s'
        moving = np.tile(~term, self._A)  # [A * S]: rows leaving a non-terminal cell
        self._moving_rows = torch.as_tensor(np.flatnonzero(moving))
        self._moving_next = self._ns_am[self._moving_rows]
        self._terminal = torch.as_tensor(np.flatnonzero(term))
        self._reached_cells = [torch.as_tensor(np.flatnonzero(r)) for r in np.asarray(reached, dtype=bool)]
        self._P = torch.as_tensor(model.transitions)  # [N, 2, k, k]
        self._cache: dict[torch.dtype, Tensor] = {}

    @property
    def n_states(self) -> int:
        return self._S * self._C

    @property
    def n_actions(self) -> int:
        return self._A

    def _mats(self, dtype: torch.dtype) -> Tensor:
        if dtype not in self._cache:
            self._cache[dtype] = self._P.to(dtype)
        return self._cache[dtype]

    def contract(self, G: Tensor, transpose: bool = False) -> Tensor:
        """``[K, S, C] -> [K, S, C]``: apply ``prod_i P_i(. | ., reached_i(s))`` (or its transpose)
        along the context axes of every cell ``s``."""
        K = G.shape[0]
        P = self._mats(G.dtype)
        if transpose:
            P = P.transpose(-1, -2)
        out = G.contiguous()
        k, S, C = self._k, self._S, self._C
        for i in range(self._N):
            pre, post = k**i, k ** (self._N - 1 - i)
            # [K * S * pre, k, post]: a batched (k x k) @ (k x post) product, contiguous in and out
            new = torch.matmul(P[i, 0], out.view(K * S * pre, k, post)).view(K, S, C)
            cells = self._reached_cells[i]
            if len(cells):
                picked = out[:, cells].reshape(K * len(cells) * pre, k, post)
                new[:, cells] = torch.matmul(P[i, 1], picked).view(K, len(cells), C)
            out = new
        return out

    def expect(self, V: Tensor) -> Tensor:
        K = V.shape[0]
        V3 = V.reshape(K, self._S, self._C)
        G = self.contract(V3)  # [K, S', C]: expected value on arriving in s' from context c
        out = G.index_select(1, self._ns_am)  # [K, A * S, C]
        if len(self._terminal):
            frozen = V3[:, self._terminal]  # [K, T, C]
            for a in range(self._A):
                out[:, a * self._S + self._terminal] = frozen
        # [K, A, S * C] storage seen as [K, S * C, A] (action-major, like planning's own transitions)
        return out.view(K, self._A, self._S * self._C).transpose(1, 2)

    def expect_policy(self, V: Tensor, next_cell: Tensor, terminal_rows: Tensor) -> Tensor:
        """``[K, S*C]``: ``expect(V)`` at one action per augmented state, given as its next cell
        ``next_cell[S*C]`` (rows of terminal cells ``terminal_rows`` keep their own value)."""
        K = V.shape[0]
        G = self.contract(V.reshape(K, self._S, self._C)).reshape(K, -1)
        context = torch.arange(self._S * self._C) % self._C
        out = G[:, next_cell * self._C + context]
        if len(terminal_rows):
            out[:, terminal_rows] = V[:, terminal_rows]
        return out

    def expect_T(self, W: Tensor) -> Tensor:
        K = W.shape[0]
        flat = W.transpose(1, 2).reshape(K, self._A * self._S, self._C)  # rows (a, s), columns c
        arriving = W.new_zeros(K, self._S, self._C).index_add_(1, self._moving_next, flat[:, self._moving_rows])
        out = self.contract(arriving, transpose=True)  # [K, S', C']
        if len(self._terminal):
            stay = flat.view(K, self._A, self._S, self._C)[:, :, self._terminal].sum(1)  # [K, T, C]
            out[:, self._terminal] += stay
        return out.reshape(K, self._S * self._C)


@dataclass
class AugmentedMDP:
    """The context-augmented MDP over ``x = s * |C| + c``; build it with ``AugmentedMDP.build``."""

    problem: LearningProblem
    model: ContextModel
    representation: str = "sparse"
    _transitions: object = field(default=None, repr=False)

    # --- construction -----------------------------------------------------------------------

    @classmethod
    def build(cls, problem: LearningProblem, demos: Demonstrations, *, representation: str = "sparse",
              pseudo_count: float = 1.0, max_states: int = DEFAULT_MAX_STATES,
              max_bytes: int = DEFAULT_MAX_BYTES) -> "AugmentedMDP":
        """Estimate the context model from ``demos`` and check the size against the budget.

        The transitions themselves are built on first use (``transitions``).
        """
        if representation not in REPRESENTATIONS:
            raise ValueError(f"representation must be one of {REPRESENTATIONS}, got {representation!r}")
        model = estimate_context_model(problem, demos, pseudo_count)
        aug = cls(problem, model, representation)
        aug.check_budget(max_states, max_bytes)
        return aug

    def check_budget(self, max_states: int = DEFAULT_MAX_STATES, max_bytes: int = DEFAULT_MAX_BYTES) -> None:
        S, C, N, k = self.problem.mdp.n_states, self.n_contexts, self.model.n_entities, self.model.n_values
        what = f"{S} cells x {C} contexts ({k}^{N}) = {S * C:,} augmented states"
        if S * C > max_states:
            raise NormsimError(f"context-augmented state space too large: {what} > max_states {max_states:,}",
                               field="max_states")
        need = self.estimated_bytes()
        if need > max_bytes:
            raise NormsimError(f"context-augmented transitions too large: {what}, {self.n_entries():,} transition "
                               f"entries, about {need / 2**30:.1f} GiB > max_bytes {max_bytes / 2**30:.1f} GiB "
                               f"({self.representation} representation)", field="max_bytes")

    # --- sizes ------------------------------------------------------------------------------

    @property
    def n_cells(self) -> int:
        return self.problem.mdp.n_states

    @property
    def n_contexts(self) -> int:
        return self.model.n_contexts

    @property
    def n_states(self) -> int:
        return self.n_cells * self.n_contexts

    @property
    def n_actions(self) -> int:
        return self.problem.mdp.n_actions

    @property
    def n_features(self) -> int:
        """``D * |C|``: one copy of phi per context."""
        return self.problem.mdp.n_features * self.n_contexts

    def _patterns(self) -> tuple[np.ndarray, np.ndarray]:
        """Distinct reached patterns over cells ``[P, N]`` and each cell's pattern ``[S]``."""
        reached = np.asarray(self.problem.entity_reached, dtype=bool).T  # [S, N]
        patterns, inverse = np.unique(reached, axis=0, return_inverse=True)
        return patterns, inverse.reshape(-1)

    def _entity_nnz(self) -> np.ndarray:
        """``[N, 2]`` nonzeros of each per-entity transition matrix."""
        return (self.model.transitions > 0).sum((-1, -2))

    def n_entries(self) -> int:
        """Stored transition entries of the sparse form (exact, computed without building it)."""
        mdp = self.problem.mdp
        patterns, of_cell = self._patterns()
        nnz = self._entity_nnz()  # [N, 2]
        per_pattern = np.prod(nnz[np.arange(nnz.shape[0])[None], patterns.astype(np.int64)], axis=1)  # [P]
        ns = mdp.next_state[~mdp.terminal]  # [S', A]
        moving = int(per_pattern[of_cell[ns]].sum())
        return moving + int(mdp.terminal.sum()) * self.n_actions * self.n_contexts

    def estimated_bytes(self) -> int:
        if self.representation == "sparse":
            return self.n_entries() * _SPARSE_BYTES_PER_ENTRY
        # factored: a handful of [S|C|, A] float64 work arrays inside one sweep
        return self.n_states * self.n_actions * 8 * 8

    # --- indexing ---------------------------------------------------------------------------

    def index(self, states: np.ndarray, contexts: np.ndarray) -> np.ndarray:
        """``[T]`` augmented state of each (cell, context vector) pair."""
        states = np.asarray(states, dtype=np.int64).reshape(-1)
        contexts = np.asarray(contexts, dtype=np.float32).reshape(len(states), -1)
        return states * self.n_contexts + self.model.context_index(contexts)

    def split(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(cells, context indices)`` of augmented states."""
        return np.divmod(np.asarray(x, dtype=np.int64), self.n_contexts)

    @cached_property
    def valid(self) -> np.ndarray:
        """``[S|C|, A]`` bool: a cell's valid actions, in every context."""
        return np.repeat(self.problem.mdp.valid, self.n_contexts, axis=0)

    @cached_property
    def valid_tensor(self) -> Tensor:
        return torch.as_tensor(self.valid)

    @cached_property
    def terminal(self) -> np.ndarray:
        return np.repeat(self.problem.mdp.terminal, self.n_contexts)

    @cached_property
    def next_cell(self) -> np.ndarray:
        """``[S|C|, A]`` the deterministic next cell of each augmented state and action."""
        return np.repeat(self.problem.mdp.next_state, self.n_contexts, axis=0)

    # --- rewards ----------------------------------------------------------------------------

    def reward(self, theta: Tensor) -> Tensor:
        """``[S|C|]`` reward of weights ``theta[|C|, D]`` (one linear reward per context), differentiable."""
        phi = torch.as_tensor(self.problem.mdp.features, dtype=theta.dtype)
        return (phi @ theta.T).reshape(-1)

    def feature_expectations(self, weights: Tensor) -> Tensor:
        """``[|C|, D]`` = sum_x weights[x] phi_aug(x), for visitation weights ``[S|C|]``."""
        phi = torch.as_tensor(self.problem.mdp.features, dtype=weights.dtype)
        return (phi.T @ weights.reshape(self.n_cells, self.n_contexts)).T

    # --- transitions ------------------------------------------------------------------------

    @property
    def transitions(self):
        """The ``planning.Transitions`` of this MDP, built on first use in the chosen representation."""
        if self._transitions is None:
            self._transitions = self.sparse_transitions() if self.representation == "sparse" else self.factored_transitions()
        return self._transitions

    def factored_transitions(self) -> FactoredTransitions:
        mdp = self.problem.mdp
        return FactoredTransitions(mdp.next_state, mdp.terminal, self.problem.entity_reached, self.model)

    def coo(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(rows, cols, probs)`` of the sparse ``[S|C| * A, S|C|]`` matrix, row ``x * A + a``.

        One block per distinct reached pattern of the next cell (a loop over at most
        ``min(S, 2^N)`` patterns, in practice N + 1 or so), each a Kronecker product of the
        per-entity matrices broadcast over every (cell, action) leading there.
        """
        mdp, C, A = self.problem.mdp, self.n_contexts, self.n_actions
        P = self.model.transitions  # [N, 2, k, k]
        patterns, of_cell = self._patterns()
        moving = ~mdp.terminal
        s_all, a_all = np.nonzero(np.broadcast_to(moving[:, None], (mdp.n_states, A)))
        ns_all = mdp.next_state[s_all, a_all]
        rows, cols, probs = [], [], []
        for p, pattern in enumerate(patterns):
            pick = of_cell[ns_all] == p
            if not pick.any():
                continue
            joint = np.ones((1, 1))
            for i, r in enumerate(pattern):
                joint = np.kron(joint, P[i, int(r)])  # [C, C] P(c' | c)
            c_from, c_to = np.nonzero(joint)
            prob = joint[c_from, c_to]
            s, a, ns = s_all[pick], a_all[pick], ns_all[pick]
            rows.append((((s * C)[:, None] + c_from[None]) * A + a[:, None]).ravel())
            cols.append(((ns * C)[:, None] + c_to[None]).ravel())
            probs.append(np.broadcast_to(prob, (len(s), len(prob))).ravel())
        # Terminal cells: every action stays, context frozen.
        term = np.flatnonzero(mdp.terminal)
        if len(term):
            x = ((term * C)[:, None] + np.arange(C)[None]).ravel()  # [T * C]
            rows.append((x[:, None] * A + np.arange(A)[None]).ravel())
            cols.append(np.repeat(x, A))
            probs.append(np.ones(len(x) * A))
        return np.concatenate(rows), np.concatenate(cols), np.concatenate(probs).astype(np.float64)

    def sparse_transitions(self) -> SparseTransitions:
        rows, cols, probs = self.coo()
        with warnings.catch_warnings():  # torch's notes that its sparse CSR support is "beta"
            warnings.filterwarnings("ignore", message=r"Sparse (CSR tensor support|invariant checks)", category=UserWarning)
            return SparseTransitions.from_coo(rows, cols, probs, self.n_states, self.n_actions)

    def scipy_matrix(self):
        """The same matrix as ``scipy.sparse.csr_matrix`` ``[S|C| * A, S|C|]`` (row ``x * A + a``)."""
        import scipy.sparse as sp

        rows, cols, probs = self.coo()
        return sp.csr_matrix((probs, (rows, cols)), shape=(self.n_states * self.n_actions, self.n_states))

    # --- demonstrations ---------------------------------------------------------------------

    def initial_distribution(self, demos: Demonstrations) -> np.ndarray:
        """``[S|C|]`` the empirical distribution of the demonstrations' first augmented states."""
        first = np.asarray(demos.offsets[:-1], dtype=np.int64)
        first = first[first < np.asarray(demos.offsets[1:])]  # skip empty episodes
        x = self.index(demos.states[first], demos.contexts[first])
        return np.bincount(x, minlength=self.n_states) / max(len(x), 1)


# --- the shared part of the baseline learners ---------------------------------------------------

_DTYPES = {"float32": torch.float32, "float64": torch.float64}


class AugmentedLearner(Learner):
    """What MLIRL, MaxEnt IRL and BIRL share: the augmented MDP, demos as augmented indices,
    the Boltzmann policy ``softmax(beta * Q(x, .))`` over valid actions, checkpoints.

    Abstract (no ``name``): the registry lists only its concrete subclasses. The augmented
    MDP is estimated from the demonstrations in ``setup`` and saved in ``state_dict`` (its
    context model), so a loaded learner can act without demonstrations.

    Settings:
        representation: the augmented MDP's transitions: sparse (a matrix) or factored (per entity)
        pseudo_count (> 0): add-k smoothing of the context model's counts
        max_states (>= 1): refuse an augmented MDP of more cell x context states
        max_gib (> 0): refuse transitions that need more memory (GiB)
        dtype: float64 or float32 tensors
    """

    def __init__(self, problem: LearningProblem, own: dict[str, Any], *, seed: int = 0, representation: str = "sparse",
                 pseudo_count: float = 1.0, max_states: int = DEFAULT_MAX_STATES,
                 max_gib: float = DEFAULT_MAX_BYTES / 2**30, dtype: str = "float64") -> None:
        """``own``: the subclass's hyperparameters (recorded with these common ones); an unknown
        common keyword is a ``TypeError``, as the Learner interface asks."""
        if representation not in REPRESENTATIONS:
            raise ValueError(f"representation must be one of {REPRESENTATIONS}, got {representation!r}")
        if dtype not in _DTYPES:
            raise ValueError(f"dtype must be one of {sorted(_DTYPES)}, got {dtype!r}")
        super().__init__(problem, seed=seed, **own, representation=representation, pseudo_count=pseudo_count,
                         max_states=max_states, max_gib=max_gib, dtype=dtype)
        self.representation, self.pseudo_count = representation, float(pseudo_count)
        self.max_states, self.max_bytes = int(max_states), int(float(max_gib) * 2**30)
        self.dtype = _DTYPES[dtype]
        self.beta, self.gamma = float(problem.beta), float(problem.mdp.gamma)
        self.aug: AugmentedMDP | None = None
        self._demos: dict[str, Any] | None = None
        self._generator = torch.Generator().manual_seed(self.seed)

    # --- hooks for subclasses ---------------------------------------------------------------

    @abc.abstractmethod
    def _init_parameters(self) -> None:
        """Create the parameters once ``self.aug`` exists (its |C| fixes their shape)."""

    @abc.abstractmethod
    def _policy_q(self) -> Tensor:
        """``[S|C|, A]`` Q of the current estimate, for acting (cached by the subclass)."""

    @abc.abstractmethod
    def _learner_state(self) -> dict:
        ...

    @abc.abstractmethod
    def _load_learner_state(self, state: dict) -> None:
        ...

    # --- data -------------------------------------------------------------------------------

    def _build(self, demos: Demonstrations) -> None:
        self.aug = AugmentedMDP.build(self.problem, demos, representation=self.representation,
                                      pseudo_count=self.pseudo_count, max_states=self.max_states,
                                      max_bytes=self.max_bytes)
        self._init_parameters()

    def setup(self, demos: Demonstrations) -> None:
        demonstration_arrays(self.problem, demos)  # the shared checks; the arrays are indexed below
        if self.aug is None:  # a loaded state_dict brings its own context model
            self._build(demos)
        self._raw_demos = demos
        self._index_demos()

    def _index_demos(self) -> None:
        demos, aug = self._raw_demos, self.aug
        x = aug.index(demos.states, demos.contexts)
        self._demos = {
            "x": torch.as_tensor(x),
            "actions": torch.as_tensor(np.asarray(demos.actions, dtype=np.int64)).unsqueeze(1),
            "valid": aug.valid_tensor[torch.as_tensor(x)],
            "offsets": np.asarray(demos.offsets, dtype=np.int64),
        }
        self._on_demos()

    def _on_demos(self) -> None:
        """Subclasses pre-compute what they need from ``self._demos`` here."""

    def _require_demos(self) -> dict[str, Any]:
        if self._demos is None:
            raise RuntimeError("call setup(demos) before training")
        return self._demos

    def _require_aug(self) -> AugmentedMDP:
        if self.aug is None:
            raise RuntimeError("call setup(demos) or load_state_dict() first: the augmented MDP is estimated from demonstrations")
        return self.aug

    def demo_log_likelihood(self, Q: Tensor) -> Tensor:
        """Mean per-step Boltzmann log-likelihood of the demonstrations under ``Q[S|C|, A]``."""
        d = self._require_demos()
        log_p = torch.log_softmax(masked_logits(Q[d["x"]], d["valid"], self.beta), dim=-1)
        return log_p.gather(1, d["actions"]).mean()

    # --- acting -------------------------------------------------------------------------------

    def action_probabilities(self, states: np.ndarray, contexts: np.ndarray) -> np.ndarray:
        aug = self._require_aug()
        states = np.asarray(states, dtype=np.int64).reshape(-1)
        x = torch.as_tensor(aug.index(states, contexts))
        with torch.no_grad():
            p = boltzmann_policy(self._policy_q()[x], aug.valid_tensor[x], self.beta).double().numpy()
        return p / p.sum(1, keepdims=True)

    @abc.abstractmethod
    def reward_weights(self) -> np.ndarray:
        """``[|C|, D]`` float64: the current reward estimate, one weight vector per context."""

    def context_rewards(self) -> np.ndarray:
        """``[|C|, S]`` the learned reward of every context (one linear reward per context)."""
        return self.reward_weights() @ self.problem.mdp.features.T

    def rewards(self) -> np.ndarray:
        # One reward over S x C, not K + 1 per-norm maps: see context_rewards().
        raise NotImplementedError(f"{type(self).__name__} learns one reward over states x contexts, not per-norm maps")

    # --- checkpoints ------------------------------------------------------------------------------

    def state_dict(self) -> dict:
        aug = self._require_aug()
        return {
            **self.envelope(),
            "generator": self._generator.get_state(),
            "context_model": {
                "values": torch.as_tensor(aug.model.values).clone(),
                "transitions": torch.as_tensor(aug.model.transitions).clone(),
                "counts": torch.as_tensor(aug.model.counts).clone(),
            },
            **self._learner_state(),
        }

    def load_state_dict(self, state: dict) -> None:
        self.open_envelope(state)
        cm = state["context_model"]
        model = ContextModel(cm["values"].numpy().astype(np.float32), cm["transitions"].numpy().astype(np.float64),
                             cm["counts"].numpy().astype(np.int64))
        m = len(self.problem.context_names) or 1
        if model.n_entities * m != self.problem.context_size or model.values.shape[1] != m:
            raise ValueError(f"the saved context model has {model.n_entities} entities x {model.values.shape[1]} columns; "
                             f"this problem's context has {self.problem.context_size} columns")
        same = self.aug is not None and np.array_equal(self.aug.model.values, model.values) and \
            np.array_equal(self.aug.model.transitions, model.transitions)
        if not same:
            self.aug = AugmentedMDP(self.problem, model, self.representation)
            self.aug.check_budget(self.max_states, self.max_bytes)
            self._init_parameters()
        self._generator.set_state(state["generator"])
        self._load_learner_state(state)
        if self._demos is not None:
            self._index_demos()


class LinearContextRewardLearner(AugmentedLearner):
    """MLIRL and MaxEnt IRL: a linear reward per context, ``theta [|C|, F]``, fitted by Adam.

    Subclasses define ``_solve(record, init) -> Q`` and ``train_step``; this class owns the
    parameters, the warm start of the soft value iteration, acting, and the checkpoint.

    Settings:
        lr (> 0): Adam step size of the reward weights
        l2 (>= 0): L2 penalty on the weights
        theta_init: standard deviation of the weights' random start (0: all zero)
        vi_tol (> 0): tolerance of the soft value iteration
        vi_max_iter (>= 1): most value-iteration steps per solve
        anderson (>= 0): Anderson (secant) memory of the value iteration (0: plain sweeps)
    """

    def __init__(self, problem: LearningProblem, own: dict[str, Any], *, seed: int = 0, lr: float = 0.05,
                 l2: float = 0.0, theta_init: float = 0.0, vi_tol: float = 1e-6, vi_max_iter: int = 1000,
                 anderson: int = 1, **common: Any) -> None:
        super().__init__(problem, dict(lr=lr, l2=l2, theta_init=theta_init, vi_tol=vi_tol, vi_max_iter=vi_max_iter,
                                       anderson=anderson, **own), seed=seed, **common)
        self.lr, self.l2, self.theta_init = float(lr), float(l2), float(theta_init)
        self.vi_tol, self.vi_max_iter, self.anderson = float(vi_tol), int(vi_max_iter), int(anderson)
        self.theta: torch.nn.Parameter | None = None
        self._record = SolveRecord()
        self._eval_cache: tuple[int, Tensor] | None = None

    @abc.abstractmethod
    def _solve(self, record: SolveRecord, init: Tensor | None) -> Tensor:
        """``[S|C|, A]`` Q of the soft value iteration for the current theta."""

    def _init_parameters(self) -> None:
        aug = self._require_aug()
        shape = (aug.n_contexts, self.problem.mdp.n_features)
        self.theta = torch.nn.Parameter(self.theta_init * torch.randn(*shape, generator=self._generator, dtype=self.dtype))
        self._optimizer = torch.optim.Adam([self.theta], lr=self.lr)
        self._record = SolveRecord()
        self._eval_cache = None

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
        check_optimizer_state(self._optimizer, state["optimizer"])
        self._optimizer.load_state_dict(state["optimizer"])
        warm = state["warm_start"]
        self._record = SolveRecord(V=maybe_clone(warm["V"]), adjoint=maybe_clone(warm.get("adjoint")))
        self._eval_cache = None

