"""Test helpers shared by the tests and the benchmarks (``normsim.testing``).

``make_synthetic``: a synthetic LearningProblem and Demonstrations whose expert *is* the CNIRL model.

A square grid (states ``y * size + x``; actions right, left, up, down, stay; moves off the
grid unavailable; the goal terminal and absorbing), N guests whose context is a random
binary status (each flips with probability ``flip`` per step, whatever the robot does),
reward features ``[at goal, at guest 1..N]`` and activation inputs ``[status_i,
distance_i]`` per guest. Reward functions: the domain task, then one per (norm, guest)
for norms in ``("help",)`` or ``("help", "avoid")``. The expert acts Boltzmann on
``Qbar = sum_k w_k(s, c) Q*_k`` with known ``theta`` and a known activation ``w``: help
the nearest wanting guest, and (with "avoid") avoid every guest that does not want,
weighted equally with the domain task. Used by tests and by benchmarks/cnirl_iteration.py.

``random_scenario`` (from ``normsim.generator``): a generated scenario + norm file pair, written as YAML and
loaded as a user's file is (property tests, the generality benchmark).

``tensors_equal``: where two checkpoint trees differ (exact comparison, for resume tests).
``check_plot``: a plot file decodes to a picture of a plausible size with coloured marks (a curve).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch

from normsim.core.demonstrations import Demonstrations
from normsim.generator import GeneratedScenario, random_scenario  # noqa: F401  (re-exported: normsim.testing.random_scenario)
from normsim.planning import DeterministicTransitions, boltzmann_policy, mixed_q, soft_value_iteration
from normsim.core.problem import ActivationBlock, LearningProblem, RewardSpec, TabularMDP

MOVES = np.array([(1, 0), (-1, 0), (0, 1), (0, -1), (0, 0)], dtype=np.int64)
ACTION_NAMES = ("right", "left", "up", "down", "stay")
# The cocktail party's guest cells, in order (scenario facts); more are drawn deterministically.
PARTY_GUESTS = ((1, 10), (12, 1), (1, 5), (8, 10), (10, 6), (4, 12), (13, 12), (6, 2))


def grid_mdp(size: int, goal: tuple[int, int], guests: np.ndarray, gamma: float, start: tuple[int, int] = (0, 0)) -> TabularMDP:
    """The deterministic grid; features ``[at goal, at guest 1..N]``."""
    ys, xs = np.divmod(np.arange(size * size), size)
    cells = np.stack([xs, ys], axis=1).astype(np.int64)
    target = cells[:, None, :] + MOVES[None]
    inside = ((target >= 0) & (target < size)).all(-1)
    next_state = np.where(inside, target[..., 1] * size + target[..., 0], np.arange(size * size)[:, None])
    valid = inside.copy()
    g = goal[1] * size + goal[0]
    terminal = np.zeros(size * size, bool)
    terminal[g] = True
    next_state[g] = g
    valid[g] = False
    valid[g, 4] = True  # the absorbing goal keeps one self-loop
    at_guest = (cells[:, None, :] == guests[None]).all(-1).astype(np.float64)  # [S, N]
    features = np.concatenate([terminal[:, None].astype(np.float64), at_guest], axis=1)
    names = ("at_goal",) + tuple(f"at_guest[{i}]" for i in range(len(guests)))
    return TabularMDP(next_state.astype(np.int64), valid, features, names, cells, terminal,
                      int(start[1] * size + start[0]), gamma, ACTION_NAMES)


def guest_cells(size: int, n: int, goal: tuple[int, int], start: tuple[int, int], seed: int = 1234) -> np.ndarray:
    """The party's cells (when they fit the grid), then distinct cells drawn with a fixed seed."""
    taken = {tuple(goal), tuple(start)}
    cells = [c for c in PARTY_GUESTS if max(c) < size and c not in taken][:n]
    rng = np.random.default_rng(seed)
    pool = [c for c in map(tuple, rng.permutation([(x, y) for y in range(size) for x in range(size)]).tolist())
            if c not in taken and c not in cells]
    cells += pool[: n - len(cells)]
    if len(cells) < n:
        raise ValueError(f"a {size}x{size} grid has no room for {n} guests")
    return np.asarray(cells, dtype=np.int64).reshape(n, 2)


@dataclass
class Synthetic:
    """The problem, its demonstrations and the ground truth that generated them."""

    problem: LearningProblem
    demos: Demonstrations
    theta: np.ndarray  # [K + 1, D] true reward weights
    guests: np.ndarray  # [N, 2]
    norms: tuple[str, ...]
    q: np.ndarray  # [K + 1, S, A] true soft Q

    def true_activations(self, states: np.ndarray, contexts: np.ndarray) -> np.ndarray:
        """[T, K + 1]: the generating activation (simplex weights)."""
        states = np.asarray(states, np.int64)
        status = np.asarray(contexts, np.float64) > 0.5  # [T, N]
        n = len(self.guests)
        dist = np.hypot(*(self.guests[None].astype(float) - self.problem.mdp.cells[states][:, None]).transpose(2, 0, 1))
        w = np.zeros((len(states), 1 + len(self.norms) * n))
        w[:, 0] = 1.0
        if "help" in self.norms:
            wanting = np.where(status, dist, np.inf)
            nearest = wanting.argmin(1)
            any_want = status.any(1)
            w[np.flatnonzero(any_want), 1 + nearest[any_want]] = 1.0
        if "avoid" in self.norms:
            base = 1 + self.norms.index("avoid") * n
            w[:, base : base + n] = ~status
        return w / w.sum(1, keepdims=True)

    def true_action_probabilities(self, states: np.ndarray, contexts: np.ndarray) -> np.ndarray:
        """[T, A]: the expert's Boltzmann policy on the mixed Q."""
        states_t = torch.as_tensor(np.asarray(states, np.int64))
        qbar = mixed_q(torch.as_tensor(self.q), states_t, torch.as_tensor(self.true_activations(states, contexts)))
        return boltzmann_policy(qbar, torch.as_tensor(self.problem.mdp.valid)[states_t], self.problem.beta).numpy()


def _true_theta(norms: tuple[str, ...], n: int) -> np.ndarray:
    theta = [np.r_[1.0, np.zeros(n)]]  # domain: reach the goal
    for norm in norms:
        for i in range(n):
            row = np.zeros(1 + n)
            if norm == "help":
                row[0], row[1 + i] = 0.5, 2.0
            elif norm == "avoid":
                row[0], row[1 + i] = 1.0, -3.0
            else:
                raise ValueError(f"unknown synthetic norm {norm!r}")
            theta.append(row)
    return np.stack(theta)


def make_synthetic(
    size: int = 6,
    n_guests: int = 2,
    n_episodes: int = 100,
    max_steps: int = 25,
    *,
    norms: tuple[str, ...] = ("help",),
    goal: tuple[int, int] | None = None,
    start: tuple[int, int] | None = None,
    gamma: float = 0.9,
    beta: float = 5.0,
    flip: float = 0.1,
    seed: int = 0,
) -> Synthetic:
    """Build the grid, the truth, and sample ``n_episodes`` expert episodes (vectorised over episodes).

    ``start=None`` draws each episode's start cell at random (better state coverage).
    """
    goal = (size - 1, size - 1) if goal is None else goal
    guests = guest_cells(size, n_guests, goal, start or (0, 0))
    mdp = grid_mdp(size, goal, guests, gamma, start or (0, 0))
    theta = _true_theta(tuple(norms), n_guests)
    diagonal = np.hypot(size - 1, size - 1)

    def activation_features(states: np.ndarray, contexts: np.ndarray) -> np.ndarray:
        robot = mdp.cells[np.asarray(states, np.int64)].astype(np.float32)
        d = np.sqrt(((guests[None].astype(np.float32) - robot[:, None]) ** 2).sum(-1)) / diagonal
        status = np.asarray(contexts, np.float32).reshape(len(robot), n_guests)
        return np.stack([status, d], axis=-1).reshape(len(robot), 2 * n_guests).astype(np.float32)

    rewards = (RewardSpec("domain"),) + tuple(
        RewardSpec(f"{norm}[{i}]", norm_id=norm, entity=i, modality="obligation" if norm == "help" else "prohibition")
        for norm in norms for i in range(n_guests)
    )
    problem = LearningProblem(mdp, rewards, beta, n_guests, 2 * n_guests, activation_features,
                              activation_blocks=(ActivationBlock(0, 0, n_guests, 2),))
    R = torch.as_tensor(theta @ mdp.features.T)
    q = soft_value_iteration(R, DeterministicTransitions(mdp.next_state), mdp.valid, gamma, beta, tol=1e-10, max_iter=5000)
    truth = Synthetic(problem, None, theta, guests, tuple(norms), q.contiguous().numpy())  # type: ignore[arg-type]
    truth.demos = _sample(truth, n_episodes, max_steps, flip, np.random.default_rng(seed), start, seed)
    return truth


def _sample(truth: Synthetic, n_episodes: int, max_steps: int, flip: float, rng: np.random.Generator,
            start: tuple[int, int] | None, seed: int) -> Demonstrations:
    mdp, n = truth.problem.mdp, len(truth.guests)
    open_cells = np.flatnonzero(~mdp.terminal)
    state = rng.choice(open_cells, n_episodes) if start is None else np.full(n_episodes, mdp.start)
    status = (rng.random((n_episodes, n)) < 0.5).astype(np.float32)
    alive = np.ones(n_episodes, bool)
    steps: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []  # (episode, state, context, action)
    for _ in range(max_steps):
        ep = np.flatnonzero(alive)
        if not len(ep):
            break
        p = truth.true_action_probabilities(state[ep], status[ep])
        a = (p.cumsum(1) < rng.random((len(ep), 1))).sum(1).clip(max=p.shape[1] - 1)
        a = np.where(mdp.valid[state[ep], a], a, p.argmax(1))  # guard against round-off at the cdf's end
        steps.append((ep, state[ep].copy(), status[ep].copy(), a))
        state[ep] = mdp.next_state[state[ep], a]
        alive[ep] = ~mdp.terminal[state[ep]]
        status = np.where(rng.random(status.shape) < flip, 1 - status, status).astype(np.float32)
    ep = np.concatenate([s[0] for s in steps])
    order = np.argsort(ep, kind="stable")  # group steps by episode, keeping time order
    lengths = np.bincount(ep, minlength=n_episodes)
    return Demonstrations(
        offsets=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        states=np.concatenate([s[1] for s in steps])[order].astype(np.int64),
        contexts=np.concatenate([s[2] for s in steps])[order].astype(np.float32),
        actions=np.concatenate([s[3] for s in steps])[order].astype(np.int64),
        scenario="synthetic",
        seed=seed,
    )


def tensors_equal(a, b, path: str = "") -> list[str]:
    """Where two checkpoint trees differ (empty when every tensor and value is identical)."""
    if isinstance(a, torch.Tensor) or isinstance(b, torch.Tensor):
        same = isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor) and a.dtype == b.dtype and a.shape == b.shape \
            and torch.equal(a, b)
        return [] if same else [path]
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return [f"{path} keys"]
        return [d for k in a for d in tensors_equal(a[k], b[k], f"{path}.{k}")]
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if len(a) != len(b):
            return [f"{path} length"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in tensors_equal(x, y, f"{path}[{i}]")]
    return [] if a == b else [path]


def check_plot(path, min_side: int = 200, min_coloured: int = 200) -> np.ndarray:
    """Decode a PNG plot and check that it shows data, not only its frame.

    Axes, text and the expert's dashed line are grey or black; a learner's curve is a
    saturated colour. So an empty panel ("no evaluation rows") or a blank file fails.
    """
    import imageio.v3 as iio

    image = np.asarray(iio.imread(path))[..., :3].astype(np.int16)
    height, width = image.shape[:2]
    assert height >= min_side and width >= min_side, f"{path}: {width} x {height} px"
    assert image.std() > 5, f"{path}: a blank picture"
    saturation = image.max(-1) - image.min(-1)
    coloured = int((saturation > 80).sum())
    assert coloured >= min_coloured, f"{path}: only {coloured} coloured pixels (no curve drawn?)"
    return image
