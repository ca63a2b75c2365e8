"""CNIRL: context-sensitive norm inverse reinforcement learning (the paper's method, IV).

Model
-----
* K + 1 linear rewards on the domain state: ``R_k(s) = theta_k . phi(s)``, ``theta [K+1, D]``,
  ``phi = problem.mdp.features``; k = 0 is the domain task, 1..K one per norm instance.
* An activation network ``phi_a(s, c) = softmax(MLP(x))`` over the K + 1 functions, with
  ``x = problem.activation_features(s, c)`` standardised by the demonstrations' mean and
  std; hidden layers 16-20-10 with tanh (smooth, so the finite-difference check is exact
  and nothing dies; the inputs are standardised, so tanh does not saturate at the start).
  ``activation`` (``normsim.learners.activation``): ``"joint"`` (the paper's) is one
  MLP over all of x; ``"per_entity"`` scores each instance with a network shared by the
  entities of its kind, from its entity's columns and a summary of the room (fixed size
  whatever N; it reads which norm and entity each function belongs to, like ``structured``).
* Policy ``p(a | s, c) ∝ exp(beta * Qbar(s, a | c))``, ``Qbar = sum_k phi_a(s, c)_k Q*_k(s, a)``
  where ``Q*_k`` is the log-mean-exp soft value iteration of ``R_k`` (``normsim.planning``):
  one batched solve over ``[K+1, S, A]`` per iteration, warm-started from the last one,
  never a solve over states x contexts -- the linear-in-norms cost of the paper.
* Defaults (``auto``, by the world's shape, never its name; docs/generality.md): ``activation`` is
  ``per_entity`` where the robot watches ``PER_ENTITY_FROM`` (6) statuses or more, else ``joint``;
  ``structured`` follows it (the two go together); ``batch_size`` is the full batch up to
  ``AUTO_FULL_BATCH_ROWS`` merged rows, else ``AUTO_BATCH``-step minibatches.
* ``structured`` (``auto``, see above): with True, each reward function may use only the shared
  features and its own entity's, whose weights keep the sign of its norm's modality (+
  obligation, - prohibition: they start there, every step clips them back to it, and
  ``signed_steps=multiplicative`` moves their size by a factor, Adam on its log), read
  from the norm file (``reward_structure``) -- information the baselines do not get. The
  sign is what names a function: without it, the two norms of a kind could trade roles
  (party 5 guests, per_entity, seed 0: every ``serve_guest[k]`` learnt to keep off guest k),
  and the reward maps carried each other's labels. Off by default (the paper's learner is not
  given the norm file; at 5 guests, over 3 seeds, avoid failure 0.031 with it and 0.006
  without, the expert's 0.002: benchmarks/results/cnirl_compliance.json).
* Moving entities (``problem.places``): a feature that follows an entity's place makes
  ``R_k`` depend on the places of a step, so each step's likelihood uses Q under that step's
  rows: one planned row per distinct (function, places it reads) of the demonstrations, all in
  one batched solve (``normsim.learners.place_rows``); static worlds keep the [K+1, S] solve.
* Maximum likelihood: mean per-step log-likelihood over every demonstration step, plus
  ``l2 * sum ||W||^2`` over the network's weight matrices (not biases, not theta); Adam
  with separate learning rates for theta and the network. Gradients are autograd's, with
  the value iteration's adjoint (eq. 5) solved implicitly by ``planning``; eq. 4 and 6
  are exactly what autograd computes from this likelihood (checked by finite differences).

Cost (no Python loop over states, actions, reward functions or steps in ``train_step``)
------------------------------------------------------------------------------------------
* ``setup`` pre-indexes the demonstrations as tensors and merges the steps that share a
  (state, context) pair, keeping the count of each action taken there: the likelihood is
  the same sum, over fewer rows (20x fewer at one guest on the party grid).
* Per-step tensors are laid out steps-last (``[K+1, A, U]``), so that every reduction over
  the K + 1 functions or the A actions runs along an outer axis (fast on CPU).
* Both fixed points (values forward, adjoint backward) start from a linear extrapolation
  of the last two solutions, since Adam moves the parameters smoothly; the forward then
  takes Newton steps and the adjoint a direct solve (``planning``'s ``newton``: band LUs,
  the state space being a small grid), since the sweeps alone contract only by ~gamma
  (at 10 guests ~3x faster than ~200 accelerated sweeps per iteration).
* ``batch_size`` (``auto``, see above; None: the full batch): draw that many demonstration steps per
  iteration, uniformly with replacement from the learner's generator, where the merged rows
  outnumber it. The batch likelihood costs O(B (K + F)) instead of O(U (K + F)) with U the
  rows, which grow with N as episodes get longer (party: 1,880 rows at 5 guests, 30,038 at
  50; with B = 1024, 6.5x faster per iteration at 50 guests and linear in the norm instances,
  benchmarks/results/cnirl_scale.json). Its gradient is unbiased (the objective is linear in
  the steps' weights); planning is unchanged.
* ``vi_tol`` and ``adjoint_tol`` (both 1e-6) are the two solves' relative tolerances
  (``planning``'s test). Looser ones save iterations (1e-5 / 1e-4: ~15% of the time at
  five guests) at a small cost in agreement between runs (~3 digits of the likelihood).
"""
from __future__ import annotations

from typing import ClassVar

import numpy as np
import torch
from torch import Tensor

from normsim.core.demonstrations import Demonstrations
from normsim.learners.activation import ACTIVATIONS, NONLINEARITIES, EntityActivation, mlp, mlp_T, tied_moments
from normsim.learners.base import Learner, demonstration_arrays
from normsim.learners.place_rows import PlaceRows, mixed_rows_T
from normsim.learners.state import check_optimizer_state, clone_tree, maybe_clone
from normsim.core.problem import modality_sign
from normsim.planning import DeterministicTransitions, SolveRecord, masked_logits, mixed_q_T, soft_value_iteration, step_index
from normsim.core.problem import LearningProblem

_DTYPES = {"float32": torch.float32, "float64": torch.float64}
AUTO = "auto"
# The defaults' rule (``auto``), by the world's shape, never by its name (docs/generality.md has the measurements):
# a room of many statuses the robot watches gets the network shared per kind and the norm file's structure;
# many merged demonstration rows get fixed-size minibatches (the full batch while it costs no more).
# The statuses the robot watches (context columns, every kind's, places of moving people not counted) from which
# ``activation=auto`` is per_entity. The joint network reads them all at once, so it must learn their combinations,
# 2^6 = 64 and more from 6 on, from 200 demonstrations: on the library (6) it walks into studying readers at the
# combinations the demonstrations never showed (11.2 expected entries on 489 unseen steps, 11.5 on 5,711 seen),
# where per_entity scores each entity from its own columns; two generated rooms with 6 and 8 miss the bar with
# joint and meet it with per_entity. At 5 (party) the two are on par (3 seeds: avoid failure 0.006 joint, 0.007
# per_entity), so the paper's joint network keeps the smaller rooms (docs/generality.md).
PER_ENTITY_FROM = 6
AUTO_FULL_BATCH_ROWS = 4096  # ``batch_size=auto``: the full batch up to this many merged rows ...
AUTO_BATCH = 1024  # ... and minibatches of this many steps beyond
SIGNED_FLOOR = 0.05  # ``structured``: a signed weight keeps at least this size (a tenth of its start)
SIGNED_CEILING = 1e6  # and at most this one: multiplicative steps grow a weight by a factor, so a long run could overflow
# ``signed_steps``: how Adam moves a weight whose sign the norm file gives. Only its size is learnt, and the size
# the demonstrations ask for is the sanction's scale (times expert_beta / beta over the mixture's weight: ~25 on
# the library, from a start of 0.5), while an additive step moves it by at most lr_theta, and by far less where the
# gradient's sign flips: the library's let_study weights were at -9 to -12 after 300 iterations and still growing at
# 900 (-12 to -17), its avoid failure +0.013 over the expert's. ``multiplicative`` is Adam on the weight's log: a
# step moves the size by a fraction of itself (docs/generality.md, "The library").
SIGNED_STEPS = ("multiplicative", "additive")


def auto_activation(problem: LearningProblem) -> str:
    """``activation=auto``: ``per_entity`` where the robot watches ``PER_ENTITY_FROM`` statuses or more, else ``joint``."""
    return activation_for_statuses(watched_statuses(problem))


def watched_statuses(problem: LearningProblem) -> int:
    """The status columns of a step's context: every column but the places of moving entities."""
    return problem.context_size - (2 * problem.places.count if problem.places is not None else 0)


def activation_for_statuses(statuses: int) -> str:
    """The rule of ``auto_activation`` on the number of watched statuses alone (a benchmark's recorded shape)."""
    return "per_entity" if statuses >= PER_ENTITY_FROM else "joint"


def auto_batch_size(rows: int) -> int | None:
    """``batch_size=auto``: None (the full batch) up to ``AUTO_FULL_BATCH_ROWS`` merged rows, else ``AUTO_BATCH``."""
    return None if rows <= AUTO_FULL_BATCH_ROWS else AUTO_BATCH


def reward_structure(problem: LearningProblem) -> tuple[np.ndarray, np.ndarray]:
    """Which features each reward function may use, and where its weights start (their signs: kept).

    Without structure the K + 1 functions are interchangeable (any one can learn any
    norm; the activation network then picks it), so a map labelled ``serve_guest[0]``
    may show another guest. The world knows better: the domain task uses the shared
    features, a norm instance the shared ones and its own entity's; and the modality
    gives the sign its entity weights start from and keep (+ obligation, - prohibition), read
    from the norm file (``RewardSpec.modality``): information the baselines are not given.
    Returns ``mask [K+1, D]`` (1 allowed, 0 fixed at zero) and ``prior [K+1, D]`` (its sign
    is the one CNIRL keeps; 0 where free).
    """
    n_features = problem.mdp.n_features
    mask = np.ones((problem.n_rewards, n_features))
    prior = np.zeros_like(mask)
    if len(problem.feature_entities) != n_features:  # a problem without entity structure
        return mask, prior
    entity = np.array([-1 if e is None else e for e in problem.feature_entities])
    for k, spec in enumerate(problem.rewards):
        own = entity == (-1 if spec.entity is None else spec.entity)
        mask[k] = (entity == -1) | own
        if spec.entity is not None:
            prior[k, own] = 0.5 * (modality_sign(spec.modality) if spec.modality else 0)
    return mask, prior


class CNIRL(Learner):
    """Context-sensitive norm IRL: K+1 linear rewards, an MLP activation over them, one batched soft VI per step

    Settings:
        lr_theta (> 0): Adam step size of the reward weights theta
        lr_alpha (> 0): Adam step size of the activation network
        l2 (>= 0): L2 penalty on every parameter
        hidden (>= 1): hidden layer widths of the activation network
        nonlinearity: the activation network's nonlinearity (tanh, relu, ...)
        theta_init: standard deviation of the reward weights' random start
        dtype: float64 or float32 tensors
        vi_tol (> 0): tolerance of the soft value iteration
        adjoint_tol (> 0): tolerance of the gradient's (adjoint) solve
        vi_max_iter (>= 1): most value-iteration steps per solve
        anderson (>= 0): Anderson (secant) memory of the value iteration (0: plain sweeps)
        extrapolate: warm-start each solve from the last two, extrapolated
        structured: the norm file as a prior: own-entity features only, signs by modality
        batch_size: demonstration steps per minibatch (null: the full batch)
        activation: joint: one network over the whole context; per_entity: one per entity kind
        signed_steps: structured: a signed weight's Adam step, multiplicative (on its log) or additive
    """

    name: ClassVar[str] = "cnirl"
    state_format: ClassVar[str] = "normsim.cnirl"

    def __init__(
        self,
        problem: LearningProblem,
        *,
        seed: int = 0,
        lr_theta: float = 0.15,
        lr_alpha: float = 0.01,
        l2: float = 1e-5,
        hidden: tuple[int, ...] = (16, 20, 10),
        nonlinearity: str = "tanh",
        theta_init: float = 0.1,
        dtype: str = "float64",
        vi_tol: float = 1e-6,
        adjoint_tol: float = 1e-6,
        vi_max_iter: int = 1000,
        anderson: int = 1,
        extrapolate: bool = True,
        structured: bool | str = AUTO,
        batch_size: int | str | None = AUTO,
        activation: str = AUTO,
        signed_steps: str = "multiplicative",
    ) -> None:
        if dtype not in _DTYPES:
            raise ValueError(f"dtype must be one of {sorted(_DTYPES)}, got {dtype!r}")
        if nonlinearity not in NONLINEARITIES:
            raise ValueError(f"nonlinearity must be one of {sorted(NONLINEARITIES)}, got {nonlinearity!r}")
        if activation not in (*ACTIVATIONS, AUTO):
            raise ValueError(f"activation must be one of {[*ACTIVATIONS, AUTO]}, got {activation!r}")
        if signed_steps not in SIGNED_STEPS:
            raise ValueError(f"signed_steps must be one of {list(SIGNED_STEPS)}, got {signed_steps!r}")
        if not isinstance(structured, bool) and structured != AUTO:
            raise ValueError(f"structured must be true, false or {AUTO!r}, got {structured!r}")
        hidden = tuple(int(h) for h in hidden)
        if batch_size is not None and batch_size != AUTO and (
                isinstance(batch_size, (bool, str)) or int(batch_size) != batch_size or batch_size < 1):
            raise ValueError(f"batch_size must be a positive integer, None (full batch) or {AUTO!r}, got {batch_size!r}")
        batch_size = batch_size if batch_size in (None, AUTO) else int(batch_size)
        super().__init__(problem, seed=seed, lr_theta=lr_theta, lr_alpha=lr_alpha, l2=l2, hidden=hidden,
                         nonlinearity=nonlinearity, theta_init=theta_init, dtype=dtype, vi_tol=vi_tol,
                         adjoint_tol=adjoint_tol, vi_max_iter=vi_max_iter, anderson=anderson, extrapolate=extrapolate,
                         structured=structured, batch_size=batch_size, activation=activation, signed_steps=signed_steps)
        # ``auto`` resolved by the world's shape (the hyperparameters keep "auto"; the model is rebuilt the same way)
        activation = auto_activation(problem) if activation == AUTO else activation
        structured = (activation == "per_entity") if structured == AUTO else structured  # the two go together
        self.batch_size, self.activation, self.structured = batch_size, activation, structured
        self.signed_steps = signed_steps
        self.dtype = _DTYPES[dtype]
        self.l2, self.vi_tol, self.adjoint_tol, self.vi_max_iter = float(l2), float(vi_tol), float(adjoint_tol), int(vi_max_iter)
        self.anderson, self.extrapolate = int(anderson), bool(extrapolate)
        mdp = problem.mdp
        self.beta, self.gamma = float(problem.beta), float(mdp.gamma)
        self.n_rewards = problem.n_rewards
        self._phi = torch.as_tensor(mdp.features, dtype=self.dtype)  # [S, D]
        self._valid = torch.as_tensor(mdp.valid, dtype=torch.bool)  # [S, A]
        self._transitions = DeterministicTransitions(mdp.next_state)

        self._generator = torch.Generator().manual_seed(self.seed)
        mask, prior = reward_structure(problem) if structured else (np.ones((self.n_rewards, mdp.n_features)), 0.0)
        self._theta_mask = torch.as_tensor(mask, dtype=self.dtype)
        # [K+1, D]: +1, -1, or 0 (free); None without structure, so the step does no clipping at all
        self._theta_sign = torch.as_tensor(np.sign(prior), dtype=self.dtype) if structured else None
        noise = theta_init * torch.randn(self.n_rewards, mdp.n_features, generator=self._generator, dtype=self.dtype)
        self.theta = torch.nn.Parameter((noise + torch.as_tensor(prior, dtype=self.dtype)) * self._theta_mask)
        self._keep_signs()
        self.alpha: torch.nn.Module = (
            mlp((problem.activation_size, *hidden, self.n_rewards), nonlinearity, self.dtype, self._generator)
            if activation == "joint" else
            EntityActivation(problem.rewards, problem.activation_blocks, hidden, nonlinearity, self.dtype, self._generator))
        self._optimizer = torch.optim.Adam([
            {"params": [self.theta], "lr": float(lr_theta)},
            {"params": list(self.alpha.parameters()), "lr": float(lr_alpha)},
        ], fused=True)  # one kernel for all parameters: 3x faster than the per-tensor loop on these small tensors
        self._init_state(problem, mask)

    def _init_state(self, problem: LearningProblem, mask: np.ndarray) -> None:
        """What the steps fill in: the input normaliser, warm starts, caches and the demonstrations' rows."""
        self._input_mean = torch.zeros(problem.activation_size, dtype=self.dtype)
        self._input_std = torch.ones(problem.activation_size, dtype=self.dtype)
        self._normaliser_fitted = False
        # Warm starts: the last two forward solutions (for linear extrapolation) and the last adjoint.
        self._record = SolveRecord()
        self._previous_V: Tensor | None = None
        self._previous_adjoint: Tensor | None = None
        self._eval_cache: tuple[int, Tensor] | None = None  # (iteration, Q) for action_probabilities
        self._demos: dict[str, Tensor] | None = None
        # Features that follow moving entities: one planned row per (function, places it reads) of the steps.
        self._place_rows = PlaceRows(problem, mask) if problem.places is not None else None
        self._row_features: Tensor | None = None  # [U, S, D] phi of the training rows
        self._row_functions: Tensor | None = None  # [U] their function k

    def _weight_matrices(self) -> list[Tensor]:
        return [m.weight for m in self.alpha.modules() if isinstance(m, torch.nn.Linear)]

    # --- data -----------------------------------------------------------------------------

    def setup(self, demos: Demonstrations) -> None:
        mdp = self.problem.mdp
        states, actions = demonstration_arrays(self.problem, demos)
        contexts = np.asarray(demos.contexts, dtype=np.float32).reshape(len(states), -1)
        x = self._features(states, contexts)
        if not self._normaliser_fitted:  # a loaded state_dict keeps its own normaliser
            if self.activation == "per_entity":  # one scale per field, shared by the entities of a kind
                self._input_mean, std = tied_moments(x, self.problem.activation_blocks)
            else:
                self._input_mean, std = x.mean(0), x.std(0, unbiased=False)
            self._input_std = torch.where(std > 1e-6, std, torch.ones_like(std))  # a constant input stays as it is
            self._normaliser_fitted = True
        # Steps that share (state, context) share their likelihood terms: keep each pair once,
        # with the count of every action taken there (exact; fewer rows at small N).
        key = np.concatenate([states[:, None].astype(np.float64), contexts.astype(np.float64)], axis=1)
        _, first, inverse = np.unique(key, axis=0, return_index=True, return_inverse=True)
        inverse = inverse.reshape(-1)
        A, U = mdp.n_actions, len(first)
        counts = np.bincount(actions * U + inverse, minlength=A * U).reshape(A, U)
        u_states = torch.as_tensor(states[first])
        raw = x[torch.as_tensor(first)]
        self._demos = {
            "states": u_states,  # [U]
            "index": step_index(u_states, mdp.n_states, mdp.n_actions, self.n_rewards),  # for mixed_q_T
            "raw_inputs_T": raw.T.contiguous(),  # [F, U]
            "inputs_T": ((raw - self._input_mean) / self._input_std).T.contiguous(),  # standardised once, here
            "valid_T": self._valid[u_states].T.contiguous(),  # [A, U]
            "weights_T": torch.as_tensor(counts / len(states), dtype=self.dtype),  # [A, U], sums to 1
            "step_rows": torch.as_tensor(inverse, dtype=torch.long),  # [T] each step's row, for minibatches
            "step_actions": torch.as_tensor(actions, dtype=torch.long),  # [T]
        }
        if self._place_rows is not None:  # each merged row's planned row per function, from its places
            self._demos["rows_T"] = torch.as_tensor(self._place_rows.rows(self.problem.places.of(contexts[first])))
            self._row_features = self._place_rows.features(self.dtype)
            self._row_functions = self._place_rows.functions()
            self._eval_cache = None

    def _features(self, states: np.ndarray, contexts: np.ndarray) -> Tensor:
        contexts = np.asarray(contexts, dtype=np.float32).reshape(len(states), -1)
        if contexts.shape[1] != self.problem.context_size:
            raise ValueError(f"contexts have {contexts.shape[1]} columns, the problem expects {self.problem.context_size}")
        return torch.as_tensor(np.asarray(self.problem.activation_features(states, contexts)), dtype=self.dtype)

    # --- the model --------------------------------------------------------------------------

    def reward_tensor(self) -> Tensor:
        """``[K+1, S]`` = theta . phi (differentiable), theta restricted to each function's features."""
        return (self.theta * self._theta_mask) @ self._phi.T

    def _activation_T(self, inputs_T: Tensor) -> Tensor:
        """``[K+1, B]`` activation weights from standardised ``[F, B]`` inputs (steps last, see mixed_q_T)."""
        logits = mlp_T(self.alpha, inputs_T) if self.activation == "joint" else self.alpha(inputs_T)
        return torch.softmax(logits, dim=0)

    def _planned_rewards(self, features: Tensor | None = None, functions: Tensor | None = None) -> Tensor:
        """The rewards planned: ``reward_tensor()``, or with moving entities one row per (function, places) of the steps."""
        if self._place_rows is None:
            return self.reward_tensor()
        if features is None:
            features, functions = self._row_features, self._row_functions
        return torch.einsum("usd,ud->us", features, (self.theta * self._theta_mask)[functions])

    def _solve(self, record: SolveRecord, init: Tensor | None, adjoint_init: Tensor | None, tol: float | None = None,
               R: Tensor | None = None) -> Tensor:
        return soft_value_iteration(self._planned_rewards() if R is None else R, self._transitions, self._valid, self.gamma, self.beta,
                                    tol=self.vi_tol if tol is None else tol, max_iter=self.vi_max_iter, init=init,
                                    adjoint_init=adjoint_init, adjoint_tol=self.adjoint_tol if tol is None else tol,
                                    record=record, memory=self.anderson, newton=True)

    def objective(self, tol: float | None = None, batch: Tensor | None = None) -> Tensor:
        """Mean per-step log-likelihood of the demonstrations (a differentiable scalar).

        Advances the training warm starts; ``tol`` overrides ``vi_tol`` (tests use 1e-12).
        ``batch`` (step indices, see ``draw_batch``): the mean over those steps instead, an
        unbiased estimate of the full one (its gradient too: both are linear in the steps' weights).
        """
        d = self._require_demos()
        rec = self._record
        init, adjoint_init = rec.V, rec.adjoint
        if self.extrapolate:  # parameters move smoothly under Adam: extrapolate both solutions linearly
            if init is not None and self._previous_V is not None:
                init = 2 * init - self._previous_V
            if adjoint_init is not None and self._previous_adjoint is not None:
                adjoint_init = 2 * adjoint_init - self._previous_adjoint
        self._previous_V, self._previous_adjoint = rec.V, rec.adjoint
        Q = self._solve(rec, init, adjoint_init, tol)
        if batch is not None:
            return self._batch_log_likelihood(Q, d, batch)
        weights_T = self._activation_T(d["inputs_T"])
        qbar_T = (mixed_q_T(Q, d["states"], weights_T, d["index"]) if self._place_rows is None else
                  mixed_rows_T(Q, d["states"], weights_T, d["rows_T"]))  # [A, U]
        log_p = torch.log_softmax(masked_logits(qbar_T, d["valid_T"], self.beta), dim=0)
        return (torch.where(d["valid_T"], log_p, 0.0) * d["weights_T"]).sum()

    def _batch_log_likelihood(self, Q: Tensor, d: dict[str, Tensor], batch: Tensor) -> Tensor:
        """Mean log-likelihood of the demonstration steps ``batch``: O(B (K + F)), whatever the data's size."""
        rows = d["step_rows"].index_select(0, batch)
        inputs_T = d["inputs_T"].index_select(1, rows)  # [F, B]
        states, weights_T = d["states"].index_select(0, rows), self._activation_T(inputs_T)
        qbar_T = (mixed_q_T(Q, states, weights_T) if self._place_rows is None else
                  mixed_rows_T(Q, states, weights_T, d["rows_T"].index_select(1, rows)))  # [A, B]
        log_p = torch.log_softmax(masked_logits(qbar_T, d["valid_T"].index_select(1, rows), self.beta), dim=0)
        return log_p.gather(0, d["step_actions"].index_select(0, batch).unsqueeze(0)).mean()

    def effective_batch_size(self) -> int | None:
        """The steps drawn per iteration (None: the full batch), ``auto`` resolved by the merged rows."""
        rows = self._require_demos()["states"].shape[0]
        return auto_batch_size(rows) if self.batch_size == AUTO else self.batch_size

    def uses_minibatches(self) -> bool:
        """Whether ``train_step`` samples steps: only where a batch is smaller than the merged rows
        (else the full batch costs no more and is exact)."""
        size = self.effective_batch_size()
        return size is not None and size < self._require_demos()["states"].shape[0]

    def draw_batch(self) -> Tensor:
        """``batch_size`` demonstration steps, uniformly with replacement, from the learner's generator
        (saved in checkpoints, so a resumed run draws the same batches)."""
        n_steps = self._require_demos()["step_rows"].shape[0]
        return torch.randint(n_steps, (int(self.effective_batch_size() or n_steps),), generator=self._generator)

    def _keep_signs(self) -> None:
        """Clip the weights that ``structured`` signs back to their modality's sign and into
        ``[SIGNED_FLOOR, SIGNED_CEILING]`` of it (a projected step)."""
        if self._theta_sign is None:
            return
        with torch.no_grad():
            signed = self._theta_sign != 0
            size = (self._theta_sign * self.theta).clamp(SIGNED_FLOOR, SIGNED_CEILING)
            self.theta.copy_(torch.where(signed, self._theta_sign * size, self.theta))

    def _adam_step(self) -> None:
        """Adam's step; with ``signed_steps=multiplicative`` a signed weight ``w = sign * exp(u)`` takes Adam's step on
        ``u`` (its gradient ``w * dL/dw``), so it moves by a factor, ``w * exp(-step)``, and keeps its sign."""
        if self._theta_sign is None or self.signed_steps != "multiplicative":
            self._optimizer.step()
            return
        signed = self._theta_sign != 0
        with torch.no_grad():
            before = self.theta.detach().clone()
            self.theta.grad.mul_(torch.where(signed, before, torch.ones_like(before)))  # d loss / d u
            self._optimizer.step()  # theta = before - step on every weight; the signed ones take it on u instead
            self.theta.copy_(torch.where(signed, before * torch.exp(self.theta - before), self.theta))

    def penalty(self) -> Tensor:
        return self.l2 * sum(w.pow(2).sum() for w in self._weight_matrices())

    def train_step(self) -> dict[str, float]:
        self._optimizer.zero_grad(set_to_none=True)
        log_likelihood = self.objective(batch=self.draw_batch() if self.uses_minibatches() else None)
        loss = self.penalty() - log_likelihood
        loss.backward()
        self._adam_step()
        self._keep_signs()
        self.iteration += 1
        rec = self._record
        return {
            "log_likelihood": log_likelihood.item(),
            "loss": loss.item(),
            "vi_sweeps": float(rec.sweeps),
            "adjoint_sweeps": float(rec.adjoint_sweeps),
            "vi_converged": float(rec.converged and rec.adjoint_converged),
        }

    def _require_demos(self) -> dict[str, Tensor]:
        if self._demos is None:
            raise RuntimeError("call setup(demos) before training")
        return self._demos

    # --- reading the model ---------------------------------------------------------------------

    def _current_q(self) -> Tensor:
        """Q at the current parameters, for evaluation only: never touches the training warm starts."""
        if self._eval_cache is None or self._eval_cache[0] != self.iteration:
            with torch.no_grad():
                Q = self._solve(SolveRecord(), self._record.V, None)
            self._eval_cache = (self.iteration, Q)
        return self._eval_cache[1]

    def _standardised_T(self, states: np.ndarray, contexts: np.ndarray) -> Tensor:
        return ((self._features(states, contexts) - self._input_mean) / self._input_std).T.contiguous()

    def _current_row_q(self) -> Tensor:
        """``_current_q`` with moving entities: Q of every row known so far (rows of new places solved as they come)."""
        rows = self._place_rows
        held = self._eval_cache[1] if self._eval_cache is not None and self._eval_cache[0] == self.iteration else None
        start = 0 if held is None else held.shape[0]
        if start < rows.n_rows:
            with torch.no_grad():
                R = self._planned_rewards(rows.features(self.dtype, start), rows.functions(start))
                V = self._record.V
                init = V if start == 0 and V is not None and V.shape[0] == R.shape[0] else None
                new = self._solve(SolveRecord(), init, None, R=R)
            held = new if held is None else torch.cat([held, new])
            self._eval_cache = (self.iteration, held)
        return held

    def action_probabilities(self, states: np.ndarray, contexts: np.ndarray) -> np.ndarray:
        states = np.asarray(states, dtype=np.int64).reshape(-1)
        if self._place_rows is not None:
            return self._moving_action_probabilities(states, contexts)
        with torch.no_grad():
            s = torch.as_tensor(states)
            qbar_T = mixed_q_T(self._current_q(), s, self._activation_T(self._standardised_T(states, contexts)))
            p = torch.softmax(masked_logits(qbar_T, self._valid[s].T, self.beta), dim=0).T.double().numpy()
        return p / p.sum(1, keepdims=True)

    def _moving_action_probabilities(self, states: np.ndarray, contexts: np.ndarray) -> np.ndarray:
        contexts = np.asarray(contexts, dtype=np.float32).reshape(len(states), -1)
        rows_T = torch.as_tensor(self._place_rows.rows(self.problem.places.of(contexts)))
        with torch.no_grad():
            s = torch.as_tensor(states)
            Q = self._current_row_q()
            qbar_T = mixed_rows_T(Q, s, self._activation_T(self._standardised_T(states, contexts)), rows_T)
            p = torch.softmax(masked_logits(qbar_T, self._valid[s].T, self.beta), dim=0).T.double().numpy()
        return p / p.sum(1, keepdims=True)

    def activations(self, states: np.ndarray, contexts: np.ndarray) -> np.ndarray:
        states = np.asarray(states, dtype=np.int64).reshape(-1)
        with torch.no_grad():
            return self._activation_T(self._standardised_T(states, contexts)).T.double().numpy()

    def rewards(self) -> np.ndarray:
        with torch.no_grad():
            return self.reward_tensor().double().numpy()

    # --- checkpoints -----------------------------------------------------------------------------

    def state_dict(self) -> dict:
        clone = maybe_clone
        return {
            **self.envelope(),
            "theta": clone(self.theta),
            "alpha": {k: clone(v) for k, v in self.alpha.state_dict().items()},
            "optimizer": clone_tree(self._optimizer.state_dict()),
            "generator": self._generator.get_state(),
            "input_mean": clone(self._input_mean),
            "input_std": clone(self._input_std),
            "normaliser_fitted": self._normaliser_fitted,
            "warm_start": {"V": clone(self._record.V), "previous_V": clone(self._previous_V),
                           "adjoint": clone(self._record.adjoint), "previous_adjoint": clone(self._previous_adjoint)},
        }

    def load_state_dict(self, state: dict) -> None:
        # Checkpoints from before minibatches and activation choices: the full batch, the joint network.
        # (and before ``signed_steps``: additive, the step they were trained with; a resumed one goes on so)
        older = "signed_steps" not in state.get("hyperparameters", {})
        self.open_envelope(state, saved_defaults={"batch_size": None, "activation": "joint",
                                                  **({"signed_steps": self.signed_steps} if older else {})})
        # (a model saved before ``auto`` names its settings; it is rebuilt from its model.json with them)
        if tuple(state["theta"].shape) != tuple(self.theta.shape):
            raise ValueError(f"theta shape {tuple(state['theta'].shape)} does not fit this problem's {tuple(self.theta.shape)}")
        check_optimizer_state(self._optimizer, state["optimizer"])  # before anything is changed
        with torch.no_grad():
            self.theta.copy_(state["theta"])
        self.alpha.load_state_dict(state["alpha"])
        self._optimizer.load_state_dict(state["optimizer"])
        self._generator.set_state(state["generator"])
        self._input_mean, self._input_std = state["input_mean"].clone(), state["input_std"].clone()
        self._normaliser_fitted = bool(state["normaliser_fitted"])
        warm = state["warm_start"]
        self._record = SolveRecord(V=maybe_clone(warm["V"]), adjoint=maybe_clone(warm["adjoint"]))
        self._previous_V = maybe_clone(warm["previous_V"])
        self._previous_adjoint = maybe_clone(warm["previous_adjoint"])
        self._eval_cache = None
        if older:
            self.signed_steps = self.hyperparameters["signed_steps"] = "additive"
        if self._demos is not None:  # re-standardise the demos with the loaded normaliser
            self._demos["inputs_T"] = (self._demos["raw_inputs_T"] - self._input_mean[:, None]) / self._input_std[:, None]

