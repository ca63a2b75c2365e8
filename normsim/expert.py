"""The norm-driven expert, read entirely from the norm file.

Each step it (1) reads which norm instances are on (their CEL activation and deactivation, deadlines and
repairs: the monitor of ``normsim.evaluation.judging``, which judges every policy alike), (2) keeps one obligation
when several compete (highest priority, then the earliest deadline, then the nearest
entity) and resolves its clashes with prohibitions by the file's ``conflicts`` rule,
(3) weights the domain task and every kept instance equally (the weights lie in the simplex, as the paper's phi_a does),
and (4) acts Boltzmann on Qbar(s, a | c) = sum_k w_k Q*_k(s, a), where Q*_k is
the soft value iteration of reward k = sign(modality) * sanction * target (a prohibition
that an active permission lifts uses its own row, zero on the permission's target).

A sum of separately planned Q*_k can deadlock: each row assumes its own future, so when the shortest way to
the pursued obligation's target crosses a cell a kept prohibition forbids, the obligation's row wants that
cell, the prohibition's row refuses it, and standing still beside it scores best. Where Qbar would hold the
robot on its cell that way, the expert replans that obligation's row around the cells the kept prohibitions of
fixed places forbid (as walls; a moving person in the way is waited for); it acts on the result where that moves
the robot. Everywhere else it is the paper's Qbar.
"""
from __future__ import annotations

import collections
import dataclasses
import weakref

import numpy as np

from normsim.evaluation.judging import NO_DEADLINE, OBLIGATION, PROHIBITION, NormMonitor
from normsim.planning import solve_q
from normsim.worlds import NormEnv, World

def norm_weights(world: World, active: np.ndarray, robot_cell: tuple[int, int], due: np.ndarray | None = None,
                 places: np.ndarray | None = None) -> np.ndarray:
    """[K + 1 + L] simplex weights over ``world.expert_reward_table``: the domain, one winning obligation,
    every active prohibition the conflict rule keeps (lifted where an active permission lifts it).

    The winning obligation: the highest priority, then the earliest ``due`` step, then the nearest entity.
    A clash is an active obligation and an active prohibition whose targets overlap. The norm file's
    ``conflicts`` says who wins it: ``prohibition_wins``: the obligation is not pursued; ``obligation_wins``:
    the prohibition leaves the mixture; ``priority``: the higher priority does that to the lower, and a
    tie keeps both in the mixture. ``places`` ([M, 2], ``world.places.now(env)``): the moving entities'
    places now, for the nearest entity and the clashes (else their start cells).
    """
    instances = world.instances
    cells, overlap = world.instance_cells, world.target_overlap
    weights = np.zeros(len(world.expert_reward_table))
    weights[0] = 1.0
    on = np.flatnonzero(active)
    obligations = [j for j in on if instances[j].norm.modality == OBLIGATION]
    prohibitions = [j for j in on if instances[j].norm.modality == PROHIBITION]
    if places is not None and world.places.moving:
        cells, overlap = _live_geometry(world, places, clashes=bool(obligations and prohibitions))
    rule = world.norm_set.conflict_rule
    pursued = [o for o in obligations if not any(_wins(world, rule, p, o, overlap) for p in prohibitions)]
    winner = None
    if pursued:
        gap = cells - np.asarray(robot_cell, float)
        distance = np.nan_to_num(np.hypot(gap[:, 0], gap[:, 1]), nan=0.0)  # a global instance is everywhere
        deadline = np.full(len(instances), NO_DEADLINE) if due is None else due
        rank = lambda j: (-instances[j].norm.priority, deadline[j], distance[j], j)  # noqa: E731
        winner = min(pursued, key=rank)
        weights[1 + winner] = 1.0
    for p in prohibitions:
        if winner is None or not _wins(world, rule, winner, p, overlap):
            weights[_prohibition_row(world, p, active)] = 1.0
    return weights / weights.sum()


def _live_geometry(world: World, places: np.ndarray, clashes: bool) -> tuple[np.ndarray, np.ndarray]:
    """The instances' entity cells and (where a clash is possible) target overlaps with the moving entities on ``places``."""
    cells = world.instance_cells.copy()
    moving, at = world.places.instance_positions
    cells[moving] = places[at]
    if not clashes:
        return cells, world.target_overlap
    positive = (world.places.targets(places)[1:] > 0).astype(np.float64)
    return cells, (positive @ positive.T) > 0


def _wins(world: World, rule: str, winner: int, loser: int, overlap: np.ndarray | None = None) -> bool:
    """Whether instance ``winner`` (obligation or prohibition) overrides ``loser`` of the other modality in a clash."""
    if not (world.target_overlap if overlap is None else overlap)[winner, loser]:
        return False
    if rule == "priority":
        return world.instances[winner].norm.priority > world.instances[loser].norm.priority
    return world.instances[winner].norm.modality == (PROHIBITION if rule == "prohibition_wins" else OBLIGATION)


def _prohibition_row(world: World, p: int, active: np.ndarray) -> int:
    """The expert's reward row for prohibition instance ``p``: lifted by its first active lifting permission, if any."""
    for pair, (j, m) in enumerate(world.lift_pairs):
        if j == p and active[m]:
            return 1 + len(world.instances) + pair
    return 1 + p


_EXPERT_Q: "weakref.WeakKeyDictionary[World, np.ndarray]" = weakref.WeakKeyDictionary()


def expert_q(world: World) -> np.ndarray:
    """[K + 1 + L, S, A] soft Q of every row of ``world.expert_reward_table``, solved once per world."""
    if world not in _EXPERT_Q:
        _EXPERT_Q[world] = solve_q(world.mdp, world.expert_reward_table, world.scenario.expert_beta)
    return _EXPERT_Q[world]


class NormExpert:
    """The robot policy that follows the norm file (attach with ``reset(env, agent, rng)``);
    ``replan_deadlocks=False`` is the paper's Qbar alone (the module's docstring)."""

    def __init__(self, world: World, beta: float | None = None, replan_deadlocks: bool = True):
        self.world = world
        self.beta = world.scenario.expert_beta if beta is None else beta
        self.replan_deadlocks = replan_deadlocks
        self.q = expert_q(world)  # [K + 1 + L, S, A]: the domain, each instance, each lifted prohibition
        self.monitor = NormMonitor(world)
        self._last_places: np.ndarray | None = None
        lifted = [PROHIBITION] * len(world.lift_pairs)
        modality = np.array(["domain", *(i.norm.modality for i in world.instances), *lifted])  # per reward row
        moving = np.isin(np.arange(len(modality)), [r.row for r in world.places.expert_rows])
        # walls are fixed prohibited cells: where a moving person is in the way, waiting for them to pass is right
        self._obligation_rows, self._walls_rows = modality == OBLIGATION, (modality == PROHIBITION) & ~moving
        self._around: collections.OrderedDict[bytes, tuple[np.ndarray, np.ndarray]] = collections.OrderedDict()

    def reset(self, env: NormEnv, agent: str, rng: np.random.Generator) -> None:
        self.env, self.rng = env, rng
        self.monitor.reset()
        self._last_places = None

    def action_probabilities(self) -> np.ndarray:
        env = self.env
        active = self.monitor.observe(env)
        places = self.world.places.now(env) if self.world.places.moving else None
        weights = norm_weights(self.world, active, env.robot_cell, self.monitor.due, places)
        env.reward_weights = weights  # shown by the env's pictures
        s = env.state_index
        q = self.q[:, s, :]
        if places is not None:
            q = self._live_q(q, s, weights, places)
        logits = self._masked(s, self.beta * np.tensordot(weights, q, axes=1))
        if self.replan_deadlocks and self._stands_still(s, logits) and (weights[self._obligation_rows] > 0).any():
            around = self._around_walls(q, s, weights, places)
            if around is not None and not self._stands_still(s, around):
                logits = around  # Qbar deadlocks here (see the module's docstring)
        p = np.exp(logits - logits.max())
        return p / p.sum()

    def _masked(self, s: int, logits: np.ndarray) -> np.ndarray:
        return np.where(self.world.mdp.valid[s], logits, -np.inf)

    def _stands_still(self, s: int, logits: np.ndarray) -> bool:
        """Whether the most likely action keeps the robot on state ``s``."""
        return bool(self.world.mdp.next_state[s, int(np.argmax(logits))] == s)

    def _around_walls(self, q: np.ndarray, s: int, weights: np.ndarray, places: np.ndarray | None) -> np.ndarray | None:
        """The logits of Qbar on state ``s`` with the pursued obligation's row ``q`` [R, A] planned around the cells
        the kept prohibitions forbid and those cells out of reach (None where there are none).
        Walls are the cells of prohibitions that follow no moving entity. The last 256 plans are kept, keyed by the
        row, its walls and the places they were read on."""
        table = self.world.expert_reward_table if places is None else self.world.places.expert_table(places)
        row = int(np.flatnonzero((weights > 0) & self._obligation_rows)[0])
        walls = (table[(weights > 0) & self._walls_rows] < 0).any(0) & (table[row] <= 0)  # [S]: its target stays open
        if not walls.any():
            return None
        key = np.int64(row).tobytes() + np.packbits(walls).tobytes() + (b"" if places is None else places.tobytes())
        if key not in self._around:
            mdp = self.world.mdp
            valid = mdp.valid & ~walls[mdp.next_state]
            valid[~valid.any(1)] = mdp.valid[~valid.any(1)]  # walled in: every move as before
            plan = solve_q(dataclasses.replace(mdp, valid=valid), table[row][None], self.world.scenario.expert_beta)[0]
            self._around[key] = (valid, plan)
            if len(self._around) > 256:
                self._around.popitem(last=False)
        valid, around = self._around[key]
        q = q.copy()
        q[row] = around[s]
        return np.where(valid[s], self.beta * np.tensordot(weights, q, axes=1), -np.inf)

    def _live_q(self, q: np.ndarray, s: int, weights: np.ndarray, places: np.ndarray) -> np.ndarray:
        """``q`` [R, A] with each weighted row that follows a moving entity planned on the places now.

        Model-predictive control: the plan of such a row assumes that each person takes one more step
        like its last one (none at an episode's first step) and then stays put; the row's target is the
        larger of the two places' (the cell a person is on and the one it steps to). It is re-planned, or
        read from the cache of places seen before, when they have moved.
        """
        last, self._last_places = self._last_places, places
        rows = [r for r in self.world.places.expert_rows if weights[r.row] > 0]
        if not rows:
            return q
        ahead = None if last is None or last.shape != places.shape else places + (places - last)
        if ahead is not None:  # one more step of the last one, kept inside the grid; none when nobody moved
            grid = self.world.scenario.grid
            ahead = np.clip(ahead, 0, [grid.width - 1, grid.height - 1])
            if np.array_equal(ahead, places):
                ahead = None
        q = q.copy()
        solve = lambda R: solve_q(self.world.mdp, R, self.world.scenario.expert_beta)  # noqa: E731
        for r, Q in zip(rows, self.world.places.expert_q(rows, places, solve, ahead)):
            q[r.row] = Q[s]
        return q

    def act(self, observation) -> int:
        p = self.action_probabilities()
        return int(self.rng.choice(len(p), p=p))
