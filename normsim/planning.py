"""Planning maths shared by the expert and every learner: one model, pure torch functions.

The planning model
------------------
* Rewards live on states: ``R[K, S]`` holds K reward functions at once (batched).
* ``Q(s, a) = R(s) + gamma * E[V(s') | s, a]`` -- the reward of the state the agent is *in*.
* Backup: log-mean-exp ("mellowmax") over the valid actions of a state::

      V(s) = (1 / beta) * log( (1 / n_valid(s)) * sum_{a valid} exp(beta * Q(s, a)) )

  computed with log-sum-exp, so it is stable at beta = 200 with rewards of 1e6.
  Why not plain log-sum-exp: LSE adds an entropy bonus log(n_valid) / beta per step, which
  differs between absorbing terminals (1 valid action), walls and open cells, and pulls
  agents off goals when several reward functions are mixed. Log-mean-exp gives V = Q when
  all actions are equal, tends to max as beta -> inf, and its derivative with respect to Q
  is still the Boltzmann policy softmax(beta Q), so the paper's eq. 5 holds unchanged.
* Policy: ``pi(a | s) = softmax_a(beta * Q(s, a))`` over the valid actions; invalid actions
  get logit -inf (probability 0), never NaN. ``Q`` itself is finite everywhere: an invalid
  action's entry is whatever its transition row gives, and only the mask removes it.
* Transitions: a ``Transitions`` object with ``expect(V[K, S]) -> [K, S, A]`` (expected next
  value) and its adjoint ``expect_T(W[K, S, A]) -> [K, S]``. Deterministic ``next_state[S, A]``
  (the domain MDP) and sparse stochastic ``[S * A, S]`` (the context-augmented state spaces
  of the baselines) both implement it.

Solving
-------
``soft_value_iteration`` iterates the backup batched over K until, for every reward
function, ``max|V_new - V| <= tol * (1 + max|V|)`` (scale-aware), or ``max_iter``
iterations. Each iteration is one Bellman sweep plus, by default, a one-step Anderson
(secant) extrapolation per reward function (``memory=1``): a plain sweep contracts only by
gamma, so at gamma = 0.95 it needs ~200 sweeps to 1e-6; the extrapolation reaches the same
test in ~3x fewer at little cost per iteration. The test is always on the plain sweep's
residual, so the answer is the same fixed point; ``memory=0`` gives plain sweeps.

With ``newton=True`` (CNIRL) and transitions of narrow band (a grid: its width), the sweeps
start from Newton steps -- soft policy iteration, one LAPACK band LU over all K blocks per
step, only for the rows still failing the test -- and the adjoint from a direct solve with
one more LU: 3-5 LUs instead of ~200 sweeps at 10 guests (``_BandSystem``, ``_newton``).
The sweeps then only confirm the test, so the answer is the same fixed point.

It is differentiable in ``R`` through a ``torch.autograd.Function``: the forward runs under
no_grad; the backward solves the adjoint of the fixed point (eq. 5 of the paper,
dQ/dR = (I - gamma P pi)^-1 ..., transposed) by its own accelerated, warm-startable
fixed-point iteration, so a gradient costs about a forward and no graph of sweeps is kept.
The adjoint solves sure self-loops (absorbing goals, "stay") exactly per state (a Jacobi
splitting: the same fixed point, far fewer iterations when a policy settles on a cell),
and measures its residual against the largest of the K adjoints, since all K feed one
gradient.

Layout: internally values are carried as ``U = beta * V`` and per-action tensors as
action-major ``[K, A, S]`` storage (``Q`` is returned as its ``[K, S, A]`` view): CPU
reductions over a small trailing axis are several times slower than over a middle one.
"""
from __future__ import annotations

import math
import warnings
from dataclasses import dataclass
from typing import Callable, Protocol, runtime_checkable

import numpy as np
import torch
from torch import Tensor

__all__ = [
    "Transitions",
    "DeterministicTransitions",
    "SparseTransitions",
    "as_transitions",
    "SolveRecord",
    "soft_value_iteration",
    "value_iteration",
    "solve_q",
    "masked_logits",
    "boltzmann_log_probs",
    "boltzmann_policy",
    "mellowmax",
    "mixed_q",
    "mixed_q_T",
    "step_index",
    "log_n_valid",
]


# --- transitions -------------------------------------------------------------------------


@runtime_checkable
class Transitions(Protocol):
    """Expected next-state values and their adjoint: all that planning asks of dynamics.

    Implementations may also offer ``expect_am(V) -> [K, A, S]`` and ``expect_T_am(W[K, A, S],
    base=None) -> base + P^T W`` (the same maps in action-major layout), which the solver
    then uses directly, and ``self_loops`` (``[S, A]`` bool: ``P(s | s, a) = 1``), which
    lets the adjoint solve those loops exactly.
    """

    @property
    def n_states(self) -> int: ...

    @property
    def n_actions(self) -> int: ...

    def expect(self, V: Tensor) -> Tensor:
        """``[K, S] -> [K, S, A]``: ``out[k, s, a] = sum_s' P(s' | s, a) V[k, s']``."""
        ...

    def expect_T(self, W: Tensor) -> Tensor:
        """``[K, S, A] -> [K, S]``: the adjoint, ``out[k, s'] = sum_{s, a} P(s' | s, a) W[k, s, a]``."""
        ...


class _ActionMajor:
    """The shape, and ``expect`` / ``expect_T`` from their action-major forms (subclasses set ``_S``, ``_A``)."""

    _S: int
    _A: int

    @property
    def n_states(self) -> int:
        return self._S

    @property
    def n_actions(self) -> int:
        return self._A

    def expect(self, V: Tensor) -> Tensor:
        return self.expect_am(V).transpose(1, 2)  # type: ignore[attr-defined]

    def expect_T(self, W: Tensor) -> Tensor:
        return self.expect_T_am(W.transpose(1, 2).contiguous())  # type: ignore[attr-defined]


class DeterministicTransitions(_ActionMajor):
    """``next_state[S, A]``: the domain MDP (invalid actions may point anywhere, e.g. to themselves)."""

    def __init__(self, next_state: np.ndarray | Tensor):
        ns = next_state.long() if isinstance(next_state, Tensor) else torch.as_tensor(np.asarray(next_state), dtype=torch.long)
        if ns.ndim != 2:
            raise ValueError(f"next_state must be [S, A], got shape {tuple(ns.shape)}")
        S, A = ns.shape
        if S and (int(ns.min()) < 0 or int(ns.max()) >= S):
            raise ValueError("next_state holds indices outside [0, S)")
        self.next_state = ns
        self._S, self._A = S, A
        self._index_am = ns.T.reshape(-1).contiguous()  # position a * S + s holds next(s, a)
        self.self_loops = ns == torch.arange(S).unsqueeze(1)  # [S, A]: (s, a) stays in s for sure
        self._gather_index: dict[tuple[int, torch.device], Tensor] = {}  # [K, A * S] per (K, device)

    def expect_am(self, V: Tensor, out: Tensor | None = None) -> Tensor:
        """``[K, S] -> [K, A, S]``, written into ``out`` (contiguous ``[K, A, S]``) when given."""
        K = V.shape[0]
        flat = None if out is None else out.view(K, self._A * self._S)
        if V.dtype == torch.float32:
            result = torch.index_select(V, 1, self._index_am.to(V.device), out=flat)
        else:  # measured on CPU: for float64, gather with a cached index is ~2x faster than index_select
            key = (K, V.device)
            index = self._gather_index.get(key)
            if index is None:
                index = self._gather_index[key] = self._index_am.to(V.device).expand(K, -1).contiguous()
            result = torch.gather(V, 1, index, out=flat)
        return result.view(K, self._A, self._S)

    def expect_T_am(self, W: Tensor, base: Tensor | None = None) -> Tensor:
        """``base + P^T W`` for action-major ``W[K, A, S]`` (``base`` saves the solver an add)."""
        K = W.shape[0]
        index = self._index_am if W.device == self._index_am.device else self._index_am.to(W.device)
        out = W.new_zeros(K, self._S) if base is None else base.clone()
        return out.index_add_(1, index, W.reshape(K, self._A * self._S))

    def pattern(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The entries of P as arrays ``(s, a, s', P(s' | s, a))`` (for the Newton solver's band matrix)."""
        S, A = self._S, self._A
        return (np.repeat(np.arange(S), A), np.tile(np.arange(A), S), self.next_state.reshape(-1).numpy(), np.ones(S * A))

    def to_sparse(self, dtype: torch.dtype = torch.float64) -> "SparseTransitions":
        """The same dynamics as a sparse matrix (tests; the augmented spaces of baselines)."""
        S, A = self._S, self._A
        return SparseTransitions.from_coo(torch.arange(S * A), self.next_state.reshape(-1), torch.ones(S * A, dtype=dtype), S, A)


class SparseTransitions(_ActionMajor):
    """Stochastic transitions as a sparse ``[S * A, S]`` matrix of ``P(s' | s, a)``, row ``s * A + a``.

    Rows sum to 1 (a valid action) or 0 (an invalid action, masked anyway). Kept as two
    CSR matrices: rows reordered action-major for ``expect``, and its transpose for ``expect_T``.
    """

    def __init__(self, matrix: Tensor, n_actions: int):
        matrix = (matrix if matrix.layout == torch.sparse_coo else matrix.to_sparse_coo()).coalesce()
        SA, S = matrix.shape
        if SA != S * n_actions:
            raise ValueError(f"a sparse transition matrix must be [S * A, S]; got {tuple(matrix.shape)} with A={n_actions}")
        self._S, self._A = S, n_actions
        rows, cols = matrix.indices()
        vals = matrix.values()
        if not vals.is_floating_point():
            vals = vals.double()
        if vals.numel() and float(vals.min()) < 0:
            raise ValueError("transition probabilities must be >= 0")
        sums = torch.zeros(SA, dtype=torch.float64).index_add_(0, rows, vals.double())
        if not bool(((sums - 1).abs() < 1e-6).logical_or(sums == 0).all()):
            raise ValueError("every row of a transition matrix must sum to 1 (or 0 for an invalid action)")
        am_rows = (rows % n_actions) * S + rows // n_actions
        on_self = (cols == rows // n_actions) & ((vals - 1).abs() < 1e-12)
        self.self_loops = torch.zeros(SA, dtype=torch.bool)  # [S, A]: (s, a) stays in s for sure
        self.self_loops[rows[on_self]] = True
        self.self_loops = self.self_loops.view(S, n_actions)
        with warnings.catch_warnings():  # torch flags CSR as beta; the two products used here are stable
            warnings.simplefilter("ignore", UserWarning)
            self.matrix = torch.sparse_coo_tensor(matrix.indices(), vals, matrix.shape).to_sparse_csr()
            self._am = torch.sparse_coo_tensor(torch.stack([am_rows, cols]), vals, (SA, S)).coalesce().to_sparse_csr()
            self._amT = torch.sparse_coo_tensor(torch.stack([cols, am_rows]), vals, (S, SA)).coalesce().to_sparse_csr()
        self._cache: dict[torch.dtype, tuple[Tensor, Tensor]] = {vals.dtype: (self._am, self._amT)}
        self._coo = (rows.numpy(), cols.numpy(), vals.double().numpy())

    def pattern(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The entries of P as arrays ``(s, a, s', P(s' | s, a))`` (for the Newton solver's band matrix)."""
        rows, cols, vals = self._coo
        return rows // self._A, rows % self._A, cols, vals

    @classmethod
    def from_coo(cls, rows, cols, probs, n_states: int, n_actions: int) -> "SparseTransitions":
        """From index/value arrays: ``P[rows[i] = s * A + a, cols[i] = s'] = probs[i]`` (duplicates add up)."""
        rows = torch.as_tensor(np.asarray(rows), dtype=torch.long)
        cols = torch.as_tensor(np.asarray(cols), dtype=torch.long)
        probs = torch.as_tensor(np.asarray(probs))
        if rows.numel() and (int(rows.min()) < 0 or int(rows.max()) >= n_states * n_actions
                             or int(cols.min()) < 0 or int(cols.max()) >= n_states):
            raise ValueError("transition indices out of range")
        return cls(torch.sparse_coo_tensor(torch.stack([rows, cols]), probs, (n_states * n_actions, n_states)), n_actions)

    @classmethod
    def from_dense(cls, P: np.ndarray | Tensor) -> "SparseTransitions":
        """From a dense ``[S, A, S]`` array of ``P(s' | s, a)``."""
        P = P if isinstance(P, Tensor) else torch.as_tensor(np.asarray(P))
        S, A, _ = P.shape
        return cls(P.reshape(S * A, S).to_sparse_coo(), A)

    def _mats(self, dtype: torch.dtype) -> tuple[Tensor, Tensor]:
        if dtype not in self._cache:
            self._cache[dtype] = (self._am.to(dtype), self._amT.to(dtype))
        return self._cache[dtype]

    def expect_am(self, V: Tensor, out: Tensor | None = None) -> Tensor:
        am, _ = self._mats(V.dtype)
        result = (am @ V.T.contiguous()).T.reshape(V.shape[0], self._A, self._S)
        return result if out is None else out.copy_(result)

    def expect_T_am(self, W: Tensor, base: Tensor | None = None) -> Tensor:
        _, amT = self._mats(W.dtype)
        K = W.shape[0]
        out = (amT @ W.reshape(K, self._A * self._S).T.contiguous()).T.contiguous()
        return out if base is None else out.add_(base)


def as_transitions(t: "Transitions | np.ndarray | Tensor") -> Transitions:
    """A Transitions from itself or from an integer ``next_state[S, A]``."""
    if hasattr(t, "expect") and hasattr(t, "expect_T"):
        return t  # type: ignore[return-value]
    if isinstance(t, Tensor) and t.is_sparse:
        raise TypeError("wrap a sparse matrix as SparseTransitions(matrix, n_actions)")
    floating = t.is_floating_point() if isinstance(t, Tensor) else np.issubdtype(np.asarray(t).dtype, np.floating)
    if floating:
        raise TypeError("a float array is ambiguous here; use SparseTransitions.from_dense(P[S, A, S])")
    return DeterministicTransitions(t)


def _expect_am(trans: Transitions) -> Callable[[Tensor], Tensor]:
    fast = getattr(trans, "expect_am", None)
    return fast if fast is not None else (lambda V: trans.expect(V).transpose(1, 2))


def _takes_out(trans: Transitions) -> bool:
    return isinstance(trans, (DeterministicTransitions, SparseTransitions))


def _expect_T_am(trans: Transitions) -> Callable[..., Tensor]:
    """``f(W[K, A, S], base=None) -> base + P^T W``."""
    fast = getattr(trans, "expect_T_am", None)
    if fast is not None:
        return fast

    def slow(W: Tensor, base: Tensor | None = None) -> Tensor:
        out = trans.expect_T(W.transpose(1, 2))
        return out if base is None else out + base

    return slow


# --- small pure functions ------------------------------------------------------------------


def _valid_tensor(valid: np.ndarray | Tensor) -> Tensor:
    v = valid.bool() if isinstance(valid, Tensor) else torch.as_tensor(np.asarray(valid), dtype=torch.bool)
    if not bool(v.any(-1).all()):
        raise ValueError("every state needs at least one valid action")
    return v


def log_n_valid(valid: Tensor, dtype: torch.dtype = torch.float64) -> Tensor:
    """``log n_valid(s)``: the 'mean' in log-mean-exp."""
    return valid.sum(-1).to(dtype).log()


def masked_logits(Q: Tensor, valid: Tensor, beta: float) -> Tensor:
    """``beta * Q`` with ``-inf`` on invalid actions (``torch.where``: no NaN, zero gradient there)."""
    return torch.where(valid, beta * Q, torch.full((), -torch.inf, dtype=Q.dtype))


def boltzmann_log_probs(Q: Tensor, valid: Tensor, beta: float) -> Tensor:
    """``log pi(a | s)`` over the last axis; ``-inf`` on invalid actions."""
    return torch.log_softmax(masked_logits(Q, valid, beta), dim=-1)


def boltzmann_policy(Q: Tensor, valid: Tensor, beta: float) -> Tensor:
    """``pi(a | s) = softmax(beta Q)`` over the valid actions (last axis); exactly 0 on invalid ones."""
    return torch.softmax(masked_logits(Q, valid, beta), dim=-1)


def mellowmax(Q: Tensor, valid: Tensor, beta: float) -> Tensor:
    """``V(s) = (1/beta) log mean_{a valid} exp(beta Q(s, a))`` over the last axis."""
    return (torch.logsumexp(masked_logits(Q, valid, beta), dim=-1) - log_n_valid(valid, Q.dtype)) / beta


def mixed_q(Q: Tensor, states: Tensor, weights: Tensor) -> Tensor:
    """``Qbar[b, a] = sum_k weights[b, k] * Q[k, states[b], a]`` (the paper's mixture, eq. 4 and 6)."""
    return mixed_q_T(Q, states, weights.T).T


def mixed_q_T(Q: Tensor, states: Tensor, weights_T: Tensor, index: Tensor | None = None) -> Tensor:
    """``mixed_q`` in step-last layout: ``weights_T[K, B] -> Qbar_T[A, B]``.

    With the steps last every reduction runs over an outer axis, vectorised along B.
    ``index = step_index(states, S, A, K)`` is worth caching when the states repeat.
    """
    K, S, A = Q.shape
    flat = Q.transpose(1, 2).reshape(K, A * S)  # a view when Q is action-major, as solved
    if index is None:
        index = step_index(states, S, A, K)
    per_step = torch.gather(flat, 1, index).view(K, A, -1)  # [K, A, B]
    return (per_step * weights_T.unsqueeze(1)).sum(0)


def step_index(states: Tensor, n_states: int, n_actions: int, n_rewards: int) -> Tensor:
    """``[K, A * B]`` positions of ``(a, states[b])`` in a flat action-major ``[K, A * S]`` Q.

    Expanded over K and contiguous: torch.gather with it is several times faster on CPU
    than index_select along the last axis.
    """
    flat = (torch.arange(n_actions).unsqueeze(1) * n_states + states.unsqueeze(0)).reshape(-1)
    return flat.expand(n_rewards, -1).contiguous()


def _lse_actions_(X: Tensor, low: float, m: Tensor) -> Tensor:
    """log-sum-exp over axis 1 of an action-major ``[K, A, S]`` tensor (>= 1 finite entry per
    column), overwriting ``X`` and the ``[K, 1, S]`` buffer ``m`` (no allocation but the result).

    Gaps below ``low`` (half of log(float tiny)) are clamped first: that changes the sum by
    < 1e-18 relative, and exp() of -inf or of an underflowing argument takes a slow path
    on CPU (4x to 30x slower per element).
    """
    torch.amax(X, 1, keepdim=True, out=m)
    return X.sub_(m).clamp_(min=low).exp_().sum(1).log_().add_(m.squeeze(1))


def _low(dtype: torch.dtype) -> float:
    return 0.5 * float(np.log(torch.finfo(dtype).tiny))


# --- batched fixed-point iteration ---------------------------------------------------------


_CHECK_EVERY = 2  # iterations between convergence tests (each costs a host sync and a few small ops)
_GUARD_EVERY = 8  # iterations between divergence guards and refreshes of the test's bound


@dataclass
class _FixedPointResult:
    x: Tensor  # the last step's output, [K, S]
    iterations: int
    converged: bool


def _fixed_point(step: Callable[[Tensor], Tensor], x0: Tensor, tol: float, scale: Tensor, max_iter: int,
                 memory: int, joint: bool = False) -> _FixedPointResult:
    """Iterate ``x <- step(x)`` for K independent problems of size S (rows of ``x0``) until,
    for each k, ``max|step(x)_k - x_k| <= tol * (scale[k] + max|step(x)_k|)`` -- or, with
    ``joint``, ``<= tol * (scale[k] + max|step(x)|)``: one magnitude for all K rows.

    ``memory = 1``: each iterate is extrapolated by the one-step Anderson (secant) rule
    ``x' = g - c dG`` with ``c = <dF, f> / <dF, dF>`` per k (f the residual, dF and dG the
    last changes of residual and step). ``memory > 1`` uses the last ``memory`` steps
    (regularised least squares). A k whose residual climbs ten times above its best is
    restarted (its history zeroed: a plain step). The stopping test is on the plain step's
    residual in every mode, so all stop at a point that one sweep moves by at most tol.

    Every op counts here (tensors of ~10^4 elements: each op is mostly overhead): the
    test's bound is refreshed only every ``_GUARD_EVERY`` iterations and always before
    stopping, so a stale bound can delay the stop but never make it early.
    """
    K, S = x0.shape
    x = x0
    g = step(x)
    iterations = 1
    f = g - x
    best = torch.full((K,), torch.inf, dtype=x0.dtype, device=x0.device)
    history: list[tuple[Tensor, Tensor]] = []  # memory > 1: (dF, dG), oldest first
    tiny = torch.finfo(x0.dtype).tiny
    pair: Tensor | None = None  # memory == 1 only, as dG
    dG: Tensor | None = None
    if memory == 1:
        # [f, dF] side by side, in two buffers used in turn: one bmm then gives both dot
        # products of the secant coefficient (3 kernels fewer per iteration than vecdots).
        buffers = (x0.new_empty(K, 2, S), x0.new_empty(K, 2, S))
        pair = buffers[0]
        pair[:, 0] = f
        f = pair[:, 0]

    def bound() -> Tensor:
        magnitude = g.abs().amax() if joint else g.abs().amax(1)
        return (scale + magnitude).mul_(tol)

    limit = bound()
    while True:
        if iterations % _CHECK_EVERY == 0 or iterations == 1 or iterations >= max_iter:
            res = f.abs().amax(1)
            if bool((res <= limit).all()):
                limit = bound()
                if bool((res <= limit).all()):
                    return _FixedPointResult(g, iterations, True)
            if iterations >= max_iter:
                return _FixedPointResult(g, iterations, False)
            if iterations % _GUARD_EVERY == 0:
                limit = bound()
                diverging = res > 10.0 * best
                if (history or dG is not None) and bool(diverging.any()):
                    dG, history = _restart(diverging, x0.dtype, pair, dG, history)
                best = torch.minimum(best, res)
        x_new = _extrapolate(g, f, pair, dG, history, tiny)
        g_new = step(x_new)
        iterations += 1
        if memory == 1:
            nxt = buffers[1] if pair is buffers[0] else buffers[0]
            f_new = torch.sub(g_new, x_new, out=nxt[:, 0])
            torch.sub(f_new, f, out=nxt[:, 1])
            dG = g_new - g
            pair = nxt
        else:
            f_new = g_new - x_new
            if memory > 1:
                history.append((f_new - f, g_new - g))
                if len(history) > memory:
                    history.pop(0)
        x, g, f = x_new, g_new, f_new


def _restart(diverging: Tensor, dtype: torch.dtype, pair: Tensor | None, dG: Tensor | None,
             history: list[tuple[Tensor, Tensor]]) -> tuple[Tensor | None, list[tuple[Tensor, Tensor]]]:
    """Zero the history of the diverging rows (``[K]`` bool), so that their next step is a plain one:
    in place in ``pair``'s dF half with memory 1, and the new ``(dG, history)``."""
    keep = (~diverging).to(dtype).unsqueeze(1)
    if pair is not None:
        pair[:, 1] *= keep
        return dG * keep, history
    return dG, [(dF * keep, dG_ * keep) for dF, dG_ in history]


def _extrapolate(g: Tensor, f: Tensor, pair: Tensor | None, dG: Tensor | None, history: list[tuple[Tensor, Tensor]],
                 tiny: float) -> Tensor:
    """The next iterate from the plain step ``g``: the secant rule (memory 1), Anderson's (memory > 1) or ``g``."""
    if dG is not None:
        dots = torch.bmm(pair, pair[:, 1:2].transpose(1, 2))  # [K, 2, 1]: <f, dF>, <dF, dF>
        c = dots[:, 0].div_(dots[:, 1].add_(tiny))
        return torch.addcmul(g, c, dG, value=-1.0)
    if history:
        return g - _anderson_correction(history, f)
    return g


def _anderson_correction(history: list[tuple[Tensor, Tensor]], f: Tensor) -> Tensor:
    """``dG^T c`` with ``c = argmin |f - dF^T c|_2`` per k (memory > 1; zero history gives c = 0)."""
    dF = torch.stack([h[0] for h in history], 1)  # [K, m, S]
    dG = torch.stack([h[1] for h in history], 1)
    A = torch.bmm(dF, dF.transpose(1, 2)).double()
    b = torch.bmm(dF, f.unsqueeze(-1)).double()
    ridge = 1e-10 * A.diagonal(dim1=1, dim2=2).amax(1, keepdim=True) + 1e-300
    A = A + torch.diag_embed(ridge.expand(-1, len(history)))
    c = torch.linalg.solve_ex(A, b)[0].to(f.dtype)  # solve_ex: no error check, no host sync
    return torch.bmm(c.transpose(1, 2), dG).squeeze(1)


# --- Newton steps: one band LU for all K ----------------------------------------------------


_MAX_BAND = 64  # kl + ku past which a band LU costs more than the sweeps it saves
_NEWTON_STEPS = 20  # at most this many Newton steps before the sweeps take over


class _BandSystem:
    """``I - blockdiag_k(W_k P)`` for ``W[K, A, S]`` (gamma * pi, action-major) as one LAPACK band matrix.

    Each block is ``I - gamma Pi_k P``: strictly diagonally dominant, so never singular, and
    its LU is cheap when the states are ordered so that transitions stay near the diagonal
    (a grid's rows: band = its width). The ordering is the given one or reverse Cuthill-McKee,
    whichever gives the narrower band; K blocks side by side keep the same band, so one
    ``gbtrf`` factors them all. It factors the transpose, which is diagonally dominant by
    columns: partial pivoting then never swaps rows (the pivot is already the column's
    largest entry, and stays so under elimination), so no fill spreads past the band
    (17% faster than factoring the matrix itself, which swapped 10% of its rows, at 5 guests).
    """

    def __init__(self, trans: Transitions):
        from scipy.sparse import coo_matrix
        from scipy.sparse.csgraph import reverse_cuthill_mckee

        s, a, s2, p = trans.pattern()  # type: ignore[attr-defined]
        S = trans.n_states
        graph = coo_matrix((np.ones(len(s)), (s, s2)), shape=(S, S)).tocsr()
        best = None
        for order in (np.arange(S), reverse_cuthill_mckee((graph + graph.T).tocsr(), symmetric_mode=True)):
            order = np.ascontiguousarray(order, dtype=np.int64)
            position = np.empty(S, dtype=np.int64)
            position[order] = np.arange(S)
            kl, ku = max(int((position[s] - position[s2]).max(initial=0)), 0), max(int((position[s2] - position[s]).max(initial=0)), 0)
            if best is None or kl + ku < best[0] + best[1]:
                best = (kl, ku, order, position)
        ku, kl, order, position = best  # type: ignore[misc]
        self.kl, self.ku = kl, ku  # of the transpose, the matrix factored
        self.cheap = self.kl + self.ku <= _MAX_BAND
        self.ld = 2 * self.kl + self.ku + 1  # gbtrf's storage: kl extra rows for the pivoting's fill
        row, col = position[s], position[s2]
        self._S = S
        self._order, self._position = torch.as_tensor(order), torch.as_tensor(position)
        self._source = torch.as_tensor(a * S + s)  # entry e reads W[k, a_e, s_e]
        self._p = torch.as_tensor(p, dtype=torch.float64)
        self._base = torch.as_tensor(row * self.ld + self.kl + self.ku + col - row)  # A[row, col] = A^T[col, row] in band storage
        self._positions: dict[int, Tensor] = {}

    def factor(self, W: Tensor) -> tuple[np.ndarray, np.ndarray]:
        from scipy.linalg import lapack

        K = W.shape[0]
        pos = self._positions.get(K)
        if pos is None:
            pos = self._positions[K] = (self._base + (self._S * self.ld) * torch.arange(K).unsqueeze(1)).reshape(-1)
        values = W.detach().reshape(K, -1).to("cpu", torch.float64).index_select(1, self._source).mul_(-self._p)
        band = torch.zeros(K * self._S, self.ld, dtype=torch.float64)
        band.view(-1).index_add_(0, pos, values.view(-1))
        band[:, self.kl + self.ku] += 1.0
        lu, pivots, info = lapack.dgbtrf(band.numpy().T, self.kl, self.ku, overwrite_ab=1)  # the transpose is Fortran order
        if info < 0:
            raise RuntimeError(f"dgbtrf: argument {-info} is invalid")
        return lu, pivots

    def solve(self, factors: tuple[np.ndarray, np.ndarray], r: Tensor, transpose: bool = False) -> Tensor:
        """``A^-1 r`` (``A^-T r`` with ``transpose``) for ``r[K, S]``."""
        from scipy.linalg import lapack

        rhs = r.detach().to("cpu", torch.float64).index_select(1, self._order).reshape(-1).numpy()
        x, info = lapack.dgbtrs(factors[0], self.kl, self.ku, rhs, factors[1], trans=int(not transpose), overwrite_b=1)
        x = torch.from_numpy(x).view(r.shape).index_select(1, self._position)
        return x.to(r.device, r.dtype)


def _band_system(trans: Transitions) -> _BandSystem | None:
    """The transitions' band system (built once and kept on them), or None where it is not cheap."""
    if not hasattr(trans, "pattern"):
        return None
    system = getattr(trans, "_band_system", None)
    if system is None:
        system = _BandSystem(trans)
        try:
            trans._band_system = system  # type: ignore[attr-defined]
        except AttributeError:
            pass
    return system if system.cheap else None


# --- soft value iteration ------------------------------------------------------------------


@dataclass
class SolveRecord:
    """What one solve leaves behind: warm starts for the next solve, and counts for logs.

    Pass a record as ``record=``; hand ``record.V`` / ``record.adjoint`` back as ``init`` /
    ``adjoint_init`` next time.
    """

    V: Tensor | None = None  # [K, S] values of the last forward
    adjoint: Tensor | None = None  # [K, S] adjoint of the last backward
    sweeps: int = 0
    adjoint_sweeps: int = 0
    converged: bool = True
    adjoint_converged: bool = True


@dataclass(frozen=True)
class _Options:
    gamma: float
    beta: float
    tol: float
    adjoint_tol: float
    max_iter: int
    memory: int
    newton: bool = False


# Values are carried as beta * V, and gradients square them (Adam's second moment): past this
# scale float64 arithmetic overflows long before the 1.8e308 it can hold.
PLANNING_LIMIT = 1e100


def check_planning_scale(max_reward: float, gamma: float, beta: float) -> str | None:
    """Why soft value iteration at ``beta`` on rewards up to ``max_reward`` (at least 1, as learned
    rewards are) would overflow, or None: beta * max|R| / (1 - gamma) must stay <= PLANNING_LIMIT."""
    scale = beta * max(abs(max_reward), 1.0) / (1.0 - gamma)
    if math.isfinite(scale) and scale <= PLANNING_LIMIT:
        return None
    return (f"beta {beta:g} x max|reward| {max(abs(max_reward), 1.0):g} / (1 - gamma {gamma:g}) = {scale:.3g}, "
            f"more than the {PLANNING_LIMIT:g} allowed")


def _effective_tol(tol: float, dtype: torch.dtype) -> float:
    """Never ask for less than a few float eps: such a test could only stop at the cap."""
    return max(tol, 8 * torch.finfo(dtype).eps)


def _check_planning_args(R: Tensor, trans: Transitions, valid: Tensor, gamma: float, beta: float) -> None:
    if R.ndim != 2:
        raise ValueError(f"R must be [K, S], got shape {tuple(R.shape)}")
    if not R.is_floating_point():
        raise TypeError("R must be a floating-point tensor")
    S, A = trans.n_states, trans.n_actions
    if R.shape[1] != S or tuple(valid.shape) != (S, A):
        raise ValueError(f"shapes disagree: R {tuple(R.shape)}, valid {tuple(valid.shape)}, transitions S={S} A={A}")
    if not 0.0 <= gamma < 1.0:
        raise ValueError(f"gamma must be in [0, 1), got {gamma}")
    if not beta > 0.0:
        raise ValueError(f"beta must be > 0, got {beta}")
    if not bool(torch.isfinite(R).all()):
        raise ValueError("rewards must be finite")


def _soft_forward(R: Tensor, trans: Transitions, valid: Tensor, o: _Options, init: Tensor | None) -> tuple[Tensor, Tensor, int, bool]:
    """Returns ``Q`` ([K, A, S] storage), ``V`` [K, S], iterations, converged."""
    K, S = R.shape
    expect = _expect_am(trans)
    low = _low(R.dtype)
    X = R.new_empty(K, trans.n_actions, S)  # work buffers reused by every sweep
    m = R.new_empty(K, 1, S)
    into = _takes_out(trans)
    # beta * R(s) - log n_valid(s) on every valid action, -inf on the others: a per-state
    # shift passes through log-sum-exp, so the 'mean' costs nothing per sweep.
    shifted = (o.beta * R - log_n_valid(valid, R.dtype)).unsqueeze(1)  # [K, 1, S]
    bR = torch.where(valid.T.contiguous().unsqueeze(0), shifted, torch.full((), -torch.inf, dtype=R.dtype))  # [K, A, S]

    def step(U: Tensor) -> Tensor:  # U = beta * V
        E = expect(U, out=X) if into else X.copy_(expect(U))
        return _lse_actions_(torch.add(bR, E, alpha=o.gamma, out=X), low, m)

    U0 = R.new_zeros(K, S) if init is None else (o.beta * init.detach().to(R.dtype)).expand(K, S).contiguous()
    tol = _effective_tol(o.tol, R.dtype)
    system = _band_system(trans) if o.newton else None
    if system is not None:
        U0 = _newton(U0, bR, expect, system, o, tol)
    # |dV| <= tol (1 + |V|)  <=>  |dU| <= tol (beta + |U|)
    fp = _fixed_point(step, U0, tol, R.new_full((K,), o.beta), o.max_iter, o.memory)
    V = fp.x / o.beta
    Q_am = R.unsqueeze(1) + o.gamma * expect(V)  # finite everywhere; masked only in the policy
    return Q_am, V, fp.iterations, fp.converged


def _newton(U: Tensor, bR: Tensor, expect: Callable[[Tensor], Tensor], system: _BandSystem, o: _Options,
            tol: float) -> Tensor:
    """Newton steps on ``U = T(U)`` (U = beta V): ``U += (I - gamma Pi P)^-1 (T(U) - U)``, Pi the
    softmax at U -- soft policy iteration. Quadratic near the fixed point, where the sweeps
    contract only by ~gamma (at 10 guests: 3-5 steps instead of ~110 sweeps).

    Like policy iteration it converges from any start (T is convex and monotone: after one
    step U <= U*, and from there U rises monotonically to U*; the residual may still grow on
    the way, by up to 1 / (1 - gamma)). Stops once a sweep would pass the solver's test, or at
    rounding level: the sweeps that follow always run the test and converge from anywhere,
    so this only picks their start.
    """
    floor = 100 * torch.finfo(U.dtype).eps  # a residual this close to rounding is the sweeps' to finish
    for _ in range(_NEWTON_STEPS):
        Z = torch.add(bR, expect(U), alpha=o.gamma)  # [K, A, S], -inf on invalid actions
        m = Z.amax(1, keepdim=True)
        weights = Z.sub_(m).exp_()
        total = weights.sum(1)
        g = total.log().add_(m.squeeze(1))  # T(U)
        r = g - U
        relative = r.abs().amax(1) / (o.beta + g.abs().amax(1))  # the solver's test, as in _fixed_point
        if bool((relative <= tol).all()) or not float(relative.max()) > floor:  # (not >: also stops on NaN)
            break
        # Only the rows that fail the test take a step: the band LU's cost is linear in their number.
        rows = torch.nonzero(relative > tol).squeeze(1)
        gpi = weights.index_select(0, rows).div_(total.index_select(0, rows).unsqueeze(1)).mul_(o.gamma)
        U_new = U.index_add(0, rows, system.solve(system.factor(gpi), r.index_select(0, rows)))
        if not bool(torch.isfinite(U_new).all()):
            break
        U = U_new
    return U


def _soft_adjoint(G_am: Tensor, Q_am: Tensor, trans: Transitions, valid: Tensor, o: _Options,
                  init: Tensor | None) -> tuple[Tensor, Tensor, int, bool]:
    """dL/dR from dL/dQ = G at the fixed point Q = R + gamma P mellowmax(Q) (both [K, A, S]).

    With pi = softmax(beta Q) (= d mellowmax / dQ), the adjoint y[K, S] solves
    y = P^T (G + gamma * pi * y), and dL/dR(s) = sum_a G(s, a) + gamma * y(s)
    (the rows of pi sum to 1). This is eq. 5 of the paper, transposed.
    """
    expect_T = _expect_T_am(trans)
    valid_am = valid.T.contiguous().unsqueeze(0)
    pi = torch.softmax(masked_logits(Q_am, valid_am, o.beta), dim=1)
    gpi = o.gamma * pi.masked_fill_(pi < torch.finfo(pi.dtype).tiny, 0.0)  # no subnormals in the sweeps
    b = expect_T(G_am)
    system = _band_system(trans) if o.newton else None
    if system is not None:  # solve (I - gamma Pi P)^T y = b directly; the sweeps below only confirm it
        init = system.solve(system.factor(gpi), b, transpose=True)
    loops = getattr(trans, "self_loops", None)
    if loops is None:
        def step(y: Tensor) -> Tensor:
            return expect_T(gpi * y.unsqueeze(1), b)
    else:
        # Jacobi splitting: each state's sure self-loops (an absorbing goal, "stay" on a cell the
        # policy rarely leaves) are solved exactly, y(s) = (b(s) + inflow) / (1 - d(s)), instead
        # of converging at rate d(s) ~ gamma. Same fixed point; at 20 guests 45% fewer iterations.
        loops_am = loops.T.to(gpi.device).unsqueeze(0)  # [1, A, S]
        d = (gpi * loops_am).sum(1)  # [K, S]
        inv = 1.0 / (1.0 - d)
        gpi = gpi.masked_fill(loops_am, 0.0)
        b = b * inv

        def step(y: Tensor) -> Tensor:
            return torch.addcmul(b, expect_T(gpi * y.unsqueeze(1)), inv)

    y0 = b if init is None else init.detach().to(G_am.dtype).expand_as(b).contiguous()
    # One scale for all K: the K adjoints feed one gradient, so each needs accuracy relative to
    # the largest, not to itself (a rarely active norm's tiny adjoint needs no 1e-6 of itself).
    fp = _fixed_point(step, y0, _effective_tol(o.adjoint_tol, G_am.dtype), G_am.new_zeros(G_am.shape[0]), o.max_iter,
                      o.memory, joint=True)
    dR = G_am.sum(1) + o.gamma * fp.x
    return dR, fp.x, fp.iterations, fp.converged


class _SoftVI(torch.autograd.Function):
    """Forward: the iteration under no_grad. Backward: the implicit adjoint (no graph of sweeps)."""

    @staticmethod
    def forward(ctx, R, trans, valid, options, init, adjoint_init, record):
        with torch.no_grad():
            Q_am, V, n, ok = _soft_forward(R, trans, valid, options, init)
        if record is not None:
            record.V, record.sweeps, record.converged = V, n, ok
        ctx.save_for_backward(Q_am)
        ctx.args = (trans, valid, options, adjoint_init, record)
        return Q_am.transpose(1, 2)

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, G):
        (Q_am,) = ctx.saved_tensors
        trans, valid, options, adjoint_init, record = ctx.args
        dR, y, n, ok = _soft_adjoint(G.transpose(1, 2).contiguous(), Q_am, trans, valid, options, adjoint_init)
        if record is not None:
            record.adjoint, record.adjoint_sweeps, record.adjoint_converged = y, n, ok
        return dR, None, None, None, None, None, None


def soft_value_iteration(
    R: Tensor,
    transitions: "Transitions | np.ndarray | Tensor",
    valid: np.ndarray | Tensor,
    gamma: float,
    beta: float,
    tol: float = 1e-6,
    max_iter: int = 1000,
    init: Tensor | None = None,
    *,
    adjoint_init: Tensor | None = None,
    adjoint_tol: float | None = None,
    record: SolveRecord | None = None,
    memory: int = 1,
    newton: bool = False,
) -> Tensor:
    """``Q[K, S, A]`` of the log-mean-exp Bellman equation for each of the K rewards ``R[K, S]``.

    Differentiable in ``R`` (implicit adjoint, see the module docstring). ``init`` ([K, S] or
    [S] values V) warm-starts the forward iteration and ``adjoint_init`` the backward one;
    ``adjoint_tol`` (default ``tol``) is the backward's relative tolerance; ``record``
    receives the values, the adjoint and the iteration counts. ``memory`` is the Anderson
    history (0: plain sweeps; 1, the default, was fastest in every test here). Tolerances
    are clamped to a few float eps of R's dtype. The result is an action-major view.

    ``newton``: start the forward sweeps from Newton steps and the backward ones from a
    direct solve, both with one band LU over the K blocks (``_BandSystem``; CPU, scipy),
    where the transitions have a narrow band (else plain sweeps). The same test decides
    convergence, so the answer is the same fixed point; worth it where the sweeps are slow
    to converge (gamma near 1, K large) and S is small.
    """
    trans = as_transitions(transitions)
    valid_t = _valid_tensor(valid)
    _check_planning_args(R, trans, valid_t, gamma, beta)
    if max_iter < 1:
        raise ValueError("max_iter must be >= 1")
    if memory < 0:
        raise ValueError("memory must be >= 0")
    options = _Options(float(gamma), float(beta), float(tol), float(tol if adjoint_tol is None else adjoint_tol),
                       int(max_iter), int(memory), bool(newton))
    return _SoftVI.apply(R, trans, valid_t, options, init, adjoint_init, record)


def value_iteration(
    R: Tensor,
    transitions: "Transitions | np.ndarray | Tensor",
    valid: np.ndarray | Tensor,
    gamma: float,
    tol: float = 1e-6,
    max_iter: int = 1000,
) -> Tensor:
    """Hard-max value iteration (the beta -> inf limit), same conventions and test; not differentiable."""
    trans = as_transitions(transitions)
    valid_t = _valid_tensor(valid)
    _check_planning_args(R, trans, valid_t, gamma, 1.0)
    expect = _expect_am(trans)
    valid_am = valid_t.T.contiguous().unsqueeze(0)
    neg_inf = torch.full((), -torch.inf, dtype=R.dtype)
    with torch.no_grad():
        V = R.new_zeros(R.shape)
        for _ in range(max_iter):
            V_new = torch.where(valid_am, R.unsqueeze(1) + gamma * expect(V), neg_inf).amax(1)
            done = bool(((V_new - V).abs().amax(1) <= tol * (1 + V_new.abs().amax(1))).all())
            V = V_new
            if done:
                break
        return (R.unsqueeze(1) + gamma * expect(V)).transpose(1, 2)


def solve_q(mdp, rewards: np.ndarray, beta: float, *, tol: float = 1e-8, max_iter: int = 5000) -> np.ndarray:
    """Numpy convenience for a ``TabularMDP``: float64 ``Q[K, S, A]`` of the rewards ``[K, S]``."""
    R = torch.as_tensor(np.asarray(rewards, dtype=np.float64))
    with torch.no_grad():
        Q = soft_value_iteration(R, DeterministicTransitions(mdp.next_state), mdp.valid, mdp.gamma, beta, tol=tol, max_iter=max_iter)
    return Q.contiguous().numpy()
