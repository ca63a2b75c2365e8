"""Bayesian IRL (Ramachandran & Amir 2007) by PolicyWalk on the context-augmented MDP.

Reward: one linear reward per context, ``R(s, c) = w[c] . phi(s)`` (``normsim.learners.augmented``),
with the weights on the grid ``delta * Z`` inside the box ``[-r_max, r_max]``.

Likelihood: the Boltzmann policy of the *optimal* Q, ``p(a | x) ∝ exp(beta * Q*(x, a))``
(the paper's model, confidence ``beta`` = the problem's learner beta), over all
demonstration steps. Q* is the hard-max optimum, computed by policy iteration, as in
the original: this is what makes BIRL's iterations cheap (the paper's Fig. 6), and it is
the one learner here that does not plan with the shared log-mean-exp soft model.

Prior: ``uniform`` on the box (default) or ``gaussian`` (``prior_std``, zero mean).

Start: a grid point drawn uniformly from the box (``init="random"``, Ramachandran & Amir's
PolicyWalk) or zero (``init="zero"``: every action ties there, and the first proposals then
need many policy-iteration rounds; from zero the single-coordinate neighbours of a
many-dimensional reward are often all less likely, so the chain can stay put).

PolicyWalk: from the current grid point ``w`` (optimal policy ``pi``), propose a random
neighbour ``w'`` (one coordinate, uniform over the ``|C| * D``, moved by ``+-delta``;
outside the box it is rejected); evaluate ``pi`` under ``w'`` (warm-started from the
current values); if ``pi`` is no longer greedy, run policy iteration from it to the new
optimum (each round one policy evaluation); accept with probability
``min(1, P(w' | D) / P(w | D))``. One ``train_step`` makes ``proposals_per_step`` proposals
(default 1: one iteration = one MCMC proposal). The estimate is the MAP point among all
the chain has evaluated so far, proposals included (``estimate="map"``, default) or the running mean of the chain (``"mean"``, its
optimal policy computed when asked). The chain is seeded (a torch Generator, saved in
checkpoints).

Policy evaluation solves ``(I - gamma P_pi) V = R`` by BiCGSTAB warm-started from the
current values: with the sparse representation on a scipy CSR ``P_pi`` (the rows of the
chosen actions), with the factored one through its ``expect``.
"""
from __future__ import annotations

from typing import Any, ClassVar

import numpy as np
import torch
from torch import Tensor

from normsim.learners.augmented import AugmentedLearner
from normsim.core.problem import LearningProblem

_PRIORS = ("uniform", "gaussian")
_ESTIMATES = ("map", "mean")


class BIRL(AugmentedLearner):
    """Bayesian IRL (PolicyWalk MCMC with policy iteration) on the context-augmented MDP

    Settings:
        delta (> 0): grid step of the reward weights (one proposal moves one weight by +-delta)
        r_max (> 0): the weights stay in [-r_max, r_max]
        prior: uniform (on the box) or gaussian (prior_std, zero mean)
        prior_std (> 0): standard deviation of the gaussian prior
        estimate: map: the most likely point seen; mean: the chain's running mean
        proposals_per_step (>= 1): MCMC proposals per iteration
        init: the chain's start: random (a grid point) or zero
        eval_tol (> 0): tolerance of each policy evaluation (BiCGSTAB)
        max_policy_rounds (>= 1): most policy-iteration rounds per proposal
    """

    name: ClassVar[str] = "birl"
    state_format: ClassVar[str] = "normsim.birl"

    def __init__(self, problem: LearningProblem, *, seed: int = 0, delta: float = 0.5, r_max: float = 4.0,
                 prior: str = "uniform", prior_std: float = 2.0, estimate: str = "map", proposals_per_step: int = 1, init: str = "random",
                 eval_tol: float = 1e-8, max_policy_rounds: int = 100, **common: Any) -> None:
        if prior not in _PRIORS:
            raise ValueError(f"prior must be one of {_PRIORS}, got {prior!r}")
        if estimate not in _ESTIMATES:
            raise ValueError(f"estimate must be one of {_ESTIMATES}, got {estimate!r}")
        if init not in ("zero", "random"):
            raise ValueError(f"init must be 'zero' or 'random', got {init!r}")
        if not delta > 0 or not r_max > 0:
            raise ValueError("delta and r_max must be > 0")
        super().__init__(problem, dict(delta=delta, r_max=r_max, prior=prior, prior_std=prior_std, estimate=estimate,
                                       proposals_per_step=proposals_per_step, init=init, eval_tol=eval_tol,
                                       max_policy_rounds=max_policy_rounds), seed=seed, **common)
        self.delta, self.r_max, self.prior, self.prior_std = float(delta), float(r_max), prior, float(prior_std)
        self.estimate, self.proposals_per_step, self.init = estimate, int(proposals_per_step), init
        self.eval_tol, self.max_policy_rounds = float(eval_tol), int(max_policy_rounds)
        self._steps = int(np.floor(self.r_max / self.delta + 1e-9))  # grid: w = delta * z, |z| <= steps
        self._eval_cache: tuple[int, Tensor] | None = None
        self._matrix = None

    # --- parameters and the chain -----------------------------------------------------------------

    def _init_parameters(self) -> None:
        aug = self._require_aug()
        shape = (aug.n_contexts, self.problem.mdp.n_features)
        if self.init == "random":  # a grid point drawn uniformly from the box (Ramachandran & Amir's start)
            self.z = torch.randint(-self._steps, self._steps + 1, shape, generator=self._generator).numpy().astype(np.int64)
        else:
            self.z = np.zeros(shape, np.int64)  # the chain's grid point, w = delta * z
        self.map_z = self.z.copy()
        self.map_log_posterior = -np.inf
        self.sum_z = np.zeros(shape, np.float64)
        self.samples = 0
        self.accepted = 0
        self.proposed = 0
        self.log_posterior = None  # of the chain's point, set on the first train_step
        self.log_likelihood_sum = None
        self.pi = None  # [X] int64, optimal policy of the chain's point
        self.V = None  # [X] float64, its values
        self.map_V: np.ndarray | None = None
        self.map_pi: np.ndarray | None = None
        self._eval_cache = None
        self._matrix = None

    def _on_demos(self) -> None:
        d = self._demos
        self._x = d["x"].numpy()
        self._a = d["actions"][:, 0].numpy()
        self._x_valid = d["valid"].numpy()

    def weights(self, z: np.ndarray) -> np.ndarray:
        return self.delta * z.astype(np.float64)

    def _reward(self, z: np.ndarray) -> np.ndarray:
        """``[S|C|]`` reward of grid point ``z`` (s-major, like the augmented index)."""
        return (self.problem.mdp.features @ self.weights(z).T).reshape(-1)

    def _log_prior(self, z: np.ndarray) -> float:
        if np.abs(z).max(initial=0) > self._steps:
            return -np.inf
        if self.prior == "uniform":
            return 0.0
        w = self.weights(z)
        return float(-0.5 * (w**2).sum() / self.prior_std**2)

    # --- planning: policy iteration with warm starts ---------------------------------------------

    def _full_matrix(self):
        if self._matrix is None:
            aug = self._require_aug()
            if self.representation == "sparse":
                self._matrix = aug.scipy_matrix()  # rows x * A + a
            else:
                self._matrix = aug.transitions  # planning.Transitions (factored)
        return self._matrix

    def _expect_all(self, V: np.ndarray) -> np.ndarray:
        """``[X, A]`` expected next value of every action."""
        aug, M = self._require_aug(), self._full_matrix()
        if self.representation == "sparse":
            return (M @ V).reshape(aug.n_states, aug.n_actions)
        with torch.no_grad():
            return M.expect(torch.as_tensor(V)[None])[0].numpy()

    def _evaluate(self, pi: np.ndarray, R: np.ndarray, V0: np.ndarray | None) -> np.ndarray:
        """``V^pi`` of reward ``R``: ``(I - gamma P_pi) V = R`` by BiCGSTAB from ``V0``."""
        aug = self._require_aug()
        X = len(R)
        if self.representation == "sparse":
            P = self._full_matrix()[np.arange(X) * aug.n_actions + pi]  # the chosen actions' rows (scipy CSR)

            def expect_pi(v: Tensor) -> Tensor:
                return torch.from_numpy(P @ v.numpy())
        else:
            trans = self._full_matrix()
            next_cell = torch.as_tensor(aug.next_cell[np.arange(X), pi])
            terminal_rows = torch.as_tensor(np.flatnonzero(aug.terminal))

            def expect_pi(v: Tensor) -> Tensor:
                return trans.expect_policy(v[None], next_cell, terminal_rows)[0]

        b = torch.from_numpy(np.ascontiguousarray(R, dtype=np.float64))
        x0 = b / (1 - self.gamma) if V0 is None else torch.from_numpy(np.array(V0, dtype=np.float64))
        scale = float(b.abs().max()) / (1 - self.gamma)
        with torch.no_grad():
            V = _bicgstab(lambda v: v - self.gamma * expect_pi(v), b, x0, self.eval_tol, self.eval_tol * max(scale, 1e-12),
                          maxiter=1000)
            if V is None:  # no convergence: plain sweeps, a gamma-contraction, always get there
                V = x0
                for _ in range(100000):
                    new = b + self.gamma * expect_pi(V)
                    done = float((new - V).abs().max()) <= self.eval_tol * (1 + float(new.abs().max()))
                    V = new
                    if done:
                        break
        return V.numpy()

    def _q(self, R: np.ndarray, V: np.ndarray) -> np.ndarray:
        return R[:, None] + self.gamma * self._expect_all(V)

    def _greedy(self, Q: np.ndarray, pi: np.ndarray | None) -> np.ndarray:
        """Greedy over valid actions; keeps ``pi`` where it is optimal (ties do not flip the policy)."""
        valid = self._require_aug().valid
        masked = np.where(valid, Q, -np.inf)
        best = masked.argmax(1)
        if pi is None:
            return best
        top = masked[np.arange(len(best)), best]
        keep = masked[np.arange(len(pi)), pi] >= top - 1e-9 * (1 + np.abs(top))
        return np.where(keep, pi, best)

    def policy_iteration(self, R: np.ndarray, pi: np.ndarray | None = None,
                         V: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, int]:
        """``(pi*, V*, rounds)`` of reward ``R[S|C|]`` by policy iteration from ``pi`` (values ``V``)."""
        aug = self._require_aug()
        if pi is None:
            pi = self._greedy(np.zeros((aug.n_states, aug.n_actions)), None)
        for rounds in range(1, self.max_policy_rounds + 1):
            V = self._evaluate(pi, R, V)
            new = self._greedy(self._q(R, V), pi)
            if np.array_equal(new, pi):
                return pi, V, rounds
            pi = new
        return pi, self._evaluate(pi, R, V), self.max_policy_rounds

    def optimal(self, z: np.ndarray, pi: np.ndarray | None = None, V: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, int]:
        """Policy iteration for grid point ``z``."""
        return self.policy_iteration(self._reward(z), pi, V)

    def _log_likelihood_sum(self, z: np.ndarray, V: np.ndarray) -> float:
        """Sum over demonstration steps of ``log softmax(beta Q*(x, .))[a]``."""
        Q = self._q(self._reward(z), V)[self._x]  # [T, A]
        logits = np.where(self._x_valid, self.beta * Q, -np.inf)
        top = logits.max(1, keepdims=True)
        lse = np.log(np.exp(logits - top).sum(1)) + top[:, 0]
        return float((logits[np.arange(len(self._a)), self._a] - lse).sum())

    # --- training ----------------------------------------------------------------------------------

    def _start_chain(self) -> None:
        self.pi, self.V, _ = self.optimal(self.z)
        self.log_likelihood_sum = self._log_likelihood_sum(self.z, self.V)
        self.log_posterior = self.log_likelihood_sum + self._log_prior(self.z)
        self._consider_map(self.z, self.log_posterior, self.pi, self.V)

    def _consider_map(self, z: np.ndarray, log_posterior: float, pi: np.ndarray, V: np.ndarray) -> None:
        if log_posterior > self.map_log_posterior:
            self.map_z, self.map_log_posterior = z.copy(), float(log_posterior)
            self.map_pi, self.map_V = pi.copy(), V.copy()

    def _uniform(self) -> float:
        return float(torch.rand((), generator=self._generator, dtype=torch.float64))

    def train_step(self) -> dict[str, float]:
        self._require_demos()
        if self.pi is None:
            self._start_chain()
        rounds_total = 0
        accepted_now = 0
        for _ in range(self.proposals_per_step):
            j = int(torch.randint(self.z.size, (), generator=self._generator))
            sign = 1 if int(torch.randint(2, (), generator=self._generator)) else -1
            u = self._uniform()
            proposal = self.z.copy()
            proposal.flat[j] += sign
            self.proposed += 1
            log_prior = self._log_prior(proposal)
            if np.isfinite(log_prior):
                pi, V, rounds = self.optimal(proposal, self.pi, self.V)
                rounds_total += rounds
                ll = self._log_likelihood_sum(proposal, V)
                log_post = ll + log_prior
                self._consider_map(proposal, log_post, pi, V)
                if np.log(max(u, 1e-300)) < log_post - self.log_posterior:
                    self.z, self.pi, self.V = proposal, pi, V
                    self.log_posterior, self.log_likelihood_sum = log_post, ll
                    self.accepted += 1
                    accepted_now += 1
            self.sum_z += self.z
            self.samples += 1
        self.iteration += 1
        return {
            "log_likelihood": self.log_likelihood_sum / len(self._x),
            "log_posterior": float(self.log_posterior),
            "map_log_likelihood": float(self.map_log_posterior - self._log_prior(self.map_z)) / len(self._x),
            "accepted": float(accepted_now),
            "acceptance_rate": self.accepted / max(self.proposed, 1),
            "policy_rounds": float(rounds_total),
            "augmented_states": float(self.aug.n_states),
        }

    # --- the estimate ------------------------------------------------------------------------------

    def _estimate_weights(self) -> np.ndarray:
        if self.estimate == "mean" and self.samples:
            return self.delta * self.sum_z / self.samples
        return self.weights(self.map_z if self.map_V is not None else self.z)

    def reward_weights(self) -> np.ndarray:
        self._require_aug()
        return self._estimate_weights().copy()

    def _policy_q(self) -> Tensor:
        if self._eval_cache is None or self._eval_cache[0] != self.iteration:
            if self.pi is None and self._demos is not None:
                self._start_chain()
            if self.estimate == "map" and self.map_V is not None:
                Q = self._q(self._reward(self.map_z), self.map_V)
            else:
                w = self._estimate_weights()
                R = (self.problem.mdp.features @ w.T).reshape(-1)
                _, V, _ = self.policy_iteration(R, self.pi, self.V)
                Q = self._q(R, V)
            self._eval_cache = (self.iteration, torch.as_tensor(Q))
        return self._eval_cache[1]

    # --- checkpoints ---------------------------------------------------------------------------------

    def _learner_state(self) -> dict:
        t = lambda a: None if a is None else torch.as_tensor(np.array(a))  # noqa: E731
        return {
            "z": t(self.z), "map_z": t(self.map_z), "sum_z": t(self.sum_z),
            "map_log_posterior": float(self.map_log_posterior),
            "log_posterior": None if self.log_posterior is None else float(self.log_posterior),
            "log_likelihood_sum": None if self.log_likelihood_sum is None else float(self.log_likelihood_sum),
            "samples": self.samples, "accepted": self.accepted, "proposed": self.proposed,
            "pi": t(self.pi), "V": t(self.V), "map_pi": t(self.map_pi), "map_V": t(self.map_V),
        }

    def _load_learner_state(self, state: dict) -> None:
        n = lambda v: None if v is None else v.numpy().copy()  # noqa: E731
        if tuple(state["z"].shape) != tuple(self.z.shape):
            raise ValueError(f"weights shape {tuple(state['z'].shape)} does not fit {tuple(self.z.shape)}")
        self.z, self.map_z, self.sum_z = n(state["z"]), n(state["map_z"]), n(state["sum_z"])
        self.map_log_posterior = float(state["map_log_posterior"])
        self.log_posterior, self.log_likelihood_sum = state["log_posterior"], state["log_likelihood_sum"]
        self.samples, self.accepted, self.proposed = int(state["samples"]), int(state["accepted"]), int(state["proposed"])
        self.pi, self.V, self.map_pi, self.map_V = n(state["pi"]), n(state["V"]), n(state["map_pi"]), n(state["map_V"])
        self._eval_cache = None


def _bicgstab(matvec, b: Tensor, x0: Tensor, rtol: float, atol: float, maxiter: int) -> Tensor | None:
    """BiCGSTAB (van der Vorst 1992) for ``A x = b`` in torch; ``None`` when it breaks down or does
    not reach ``|r| <= max(rtol |b|, atol)`` in ``maxiter`` steps. (scipy's spends its time in
    numpy's threaded BLAS level-1 calls, which crawl when the machine's cores are shared.)"""
    x = x0.clone()
    r = b - matvec(x)
    goal = max(rtol * float(torch.linalg.vector_norm(b)), atol)
    if float(torch.linalg.vector_norm(r)) <= goal:
        return x
    r_hat = r.clone()
    rho = alpha = omega = 1.0
    v = torch.zeros_like(b)
    p = torch.zeros_like(b)
    for _ in range(maxiter):
        rho_new = float(torch.dot(r_hat, r))
        if rho_new == 0.0 or omega == 0.0:
            return None
        beta = (rho_new / rho) * (alpha / omega)
        p = r + beta * (p - omega * v)
        v = matvec(p)
        denominator = float(torch.dot(r_hat, v))
        if denominator == 0.0:
            return None
        alpha = rho_new / denominator
        s = r - alpha * v
        if float(torch.linalg.vector_norm(s)) <= goal:
            return x + alpha * p
        t = matvec(s)
        tt = float(torch.dot(t, t))
        if tt == 0.0:
            return None
        omega = float(torch.dot(t, s)) / tt
        x = x + alpha * p + omega * s
        r = s - omega * t
        if float(torch.linalg.vector_norm(r)) <= goal:
            return x
        rho = rho_new
    return None
