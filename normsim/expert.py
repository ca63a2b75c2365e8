"""The norm-driven expert, read entirely from the norm file.

Each step it (1) switches norm instances on and off by their CEL activation and
deactivation (and deadlines and repairs, ``NormMonitor``), (2) keeps one obligation
when several compete (highest priority, then the earliest deadline, then the nearest
entity) and resolves its clashes with prohibitions by the file's ``conflicts`` rule,
(3) weights the domain task and every kept instance equally (the weights lie in the simplex, as the paper's phi_a does),
and (4) acts Boltzmann on Qbar(s, a | c) = sum_k w_k Q*_k(s, a), where Q*_k is
the soft value iteration of reward k = sign(modality) * sanction * target (a prohibition
that an active permission lifts uses its own row, zero on the permission's target).
"""
from __future__ import annotations

from dataclasses import dataclass, field
import weakref

import numpy as np

from normsim.planning import solve_q
from normsim.worlds import NormEnv, World

OBLIGATION, PROHIBITION, PERMISSION = "obligation", "prohibition", "permission"


@dataclass
class NormTally:
    """Compliance counts of one norm over any number of episodes."""

    modality: str
    activated: int = 0
    fulfilled: int = 0
    violated: int = 0
    dropped: int = 0  # obligation periods deactivated before fulfilment or deadline (NPL's "inactive")
    used: int = 0  # permissions: steps on which it lifted a prohibition that would have been violated
    repairs_triggered: int = 0  # this norm's violations that activated its repair norm's instance
    repairs_fulfilled: int = 0  # ... and the repair periods that were then fulfilled

    def as_dict(self) -> dict[str, int | str | float]:
        judged = self.fulfilled + self.violated
        return {
            "modality": self.modality,
            "activated": self.activated,
            "fulfilled": self.fulfilled,
            "violated": self.violated,
            "dropped": self.dropped,
            "used": self.used,
            "repairs_triggered": self.repairs_triggered,
            "repairs_fulfilled": self.repairs_fulfilled,
            "compliance": self.fulfilled / judged if judged else float("nan"),
        }


NO_DEADLINE = np.iinfo(np.int64).max


@dataclass
class NormMonitor:
    """Tracks every norm instance's activation along an episode and judges compliance.

    Each activation period of an instance has one outcome. An obligation's period is
    fulfilled when the robot reaches a full target value (1) while it is active, violated
    when its ``deadline`` (steps from activation) passes first, and dropped when it is
    deactivated first. A prohibition's period is violated when the robot reaches a full
    target value while it is active, unless an active permission that ``lifts`` it has its
    full target there too (then the permission is counted as used), and fulfilled if it
    ends (or the episode ends) without that. A violation activates the instance of the
    norm's ``repair`` norm for the same entity.
    """

    world: World
    tallies: dict[str, NormTally] = field(default_factory=dict)

    def __post_init__(self) -> None:
        for norm in self.world.norm_set.norms:
            self.tallies.setdefault(norm.id, NormTally(norm.modality))
        self._repair_to = _repair_targets(self.world)
        self._lifters = _lifters(self.world)
        self.reset()

    def reset(self) -> None:
        k = len(self.world.instances)
        self.step = 0  # observe calls so far: the index of the step being played
        self.active = np.zeros(k, bool)
        self.judged = np.zeros(k, bool)  # this period already has its outcome
        self.due = np.full(k, NO_DEADLINE, np.int64)  # the step by whose start an open obligation must be fulfilled
        self.repair_of = np.full(k, -1, np.int64)  # the violated instance this period repairs, or -1
        self._pending = np.zeros(k, bool)  # opened, deadline not yet evaluated
        self.events: list[tuple[str, str, int | None]] = []  # (event, norm id, entity) of the last step
        # This episode's counts per instance: activation periods and their outcomes.
        self.periods = np.zeros(k, np.int64)
        self.fulfilled = np.zeros(k, np.int64)
        self.violated = np.zeros(k, np.int64)
        self.dropped = np.zeros(k, np.int64)

    def observe(self, env: NormEnv) -> np.ndarray:
        """Switch instances on or off on the current state and context; returns the active mask.

        Each norm's activation, deactivation and deadline are evaluated once for all entities of its kind.
        """
        self.events = []
        self._set_deadlines(env)  # of repairs opened by the last judge
        for j in np.flatnonzero(self.active & ~self.judged & (self.due <= self.step)):
            self._settle(j, fulfilled=False)  # the deadline passed
        changed: list[tuple[int, bool]] = []
        for (block, *_), (on, off) in zip(self.world.norm_switches, env.unwrapped.norm_switches(self.world)):
            active = self.active[block]
            changed += [(block.start + j, False) for j in np.flatnonzero(active & off)]
            changed += [(block.start + j, True) for j in np.flatnonzero(~active & on)]
        for j, opening in sorted(changed):
            if opening:
                self._open(j)
            else:
                self._close(j)
        self._set_deadlines(env)
        self.step += 1
        return self.active

    def judge(self, state: int, env: NormEnv | None = None) -> None:
        """Judge the robot's arrival in ``state`` against the instances active when it acted.

        Where a norm's target follows a moving entity, the arrival is judged on the places after the
        step (``env``'s): a robot and a walking person on one cell is a violation, whoever moved onto whom.
        """
        places = self.world.places
        if places.moving:
            if env is None:
                raise ValueError(f"{self.world.scenario.name}: its norms follow moving entities; judge(state, env) needs the env")
            reached = places.targets(places.now(env))[1:, state] >= 1.0
        else:
            reached = self.world.targets[1:, state] >= 1.0
        for j in np.flatnonzero(self.active & reached & ~self.judged):
            modality = self.world.instances[j].norm.modality
            if modality == OBLIGATION:
                self._settle(j, fulfilled=True)
            elif modality == PROHIBITION:
                lifting = [m for m in self._lifters.get(j, ()) if self.active[m] and reached[m]]
                if lifting:
                    self.tallies[self.world.instances[lifting[0]].norm.id].used += 1
                    self._event("used", lifting[0])
                else:
                    self._settle(j, fulfilled=False)

    def finish(self) -> None:
        """End of episode: open prohibitions were kept; open obligations stay unjudged."""
        for j in np.flatnonzero(self.active & ~self.judged):
            if self.world.instances[j].norm.modality == PROHIBITION:
                self._settle(j, fulfilled=True)
        self.active[:] = False

    def _open(self, j: int, repair_of: int = -1) -> None:
        self.active[j], self.judged[j], self._pending[j] = True, False, True
        self.due[j], self.repair_of[j] = NO_DEADLINE, repair_of
        self.periods[j] += 1
        self.tallies[self.world.instances[j].norm.id].activated += 1
        self._event("activated", j)

    def _close(self, j: int) -> None:
        if not self.judged[j]:
            modality = self.world.instances[j].norm.modality
            if modality == OBLIGATION:
                self._drop(j)
            elif modality == PROHIBITION:
                self._settle(j, fulfilled=True)
        self.active[j] = False
        self._event("deactivated", j)

    def _drop(self, j: int) -> None:
        self.judged[j] = True
        self.dropped[j] += 1
        self.tallies[self.world.instances[j].norm.id].dropped += 1
        self._event("dropped", j)

    def _settle(self, j: int, fulfilled: bool) -> None:
        self.judged[j] = True
        tally = self.tallies[self.world.instances[j].norm.id]
        if fulfilled:
            tally.fulfilled += 1
            self.fulfilled[j] += 1
            if self.repair_of[j] >= 0:
                self.tallies[self.world.instances[self.repair_of[j]].norm.id].repairs_fulfilled += 1
        else:
            tally.violated += 1
            self.violated[j] += 1
        self._event("fulfilled" if fulfilled else "violated", j)
        if not fulfilled and j in self._repair_to:
            self._trigger_repair(j, self._repair_to[j])

    def _trigger_repair(self, violated: int, repair: int) -> None:
        """Activate the repair norm's instance for the violated instance's entity (an open period becomes the repair)."""
        self.tallies[self.world.instances[violated].norm.id].repairs_triggered += 1
        if self.active[repair]:
            self.repair_of[repair] = violated
            if self.judged[repair] and self.fulfilled[repair]:
                self.tallies[self.world.instances[violated].norm.id].repairs_fulfilled += 1
        else:
            self._open(repair, repair_of=violated)

    def _set_deadlines(self, env: NormEnv) -> None:
        """Due steps of the periods opened since the last call: deadline steps after this step."""
        if not self._pending.any():
            return
        for block, kind, deadline in self.world.deadline_expressions:
            opened = self._pending[block]
            if opened.any():
                rows = block.stop - block.start
                steps = np.asarray(deadline(env.unwrapped.scope(kind), rows=rows), np.int64).reshape(rows)
                if (steps[opened] < 1).any():  # README: a deadline is >= 1 step
                    raise deadline.error(f"gives {steps[opened].min()} steps: a deadline must be >= 1")
                due = self.step + np.minimum(steps, NO_DEADLINE - self.step)  # saturates: int64 never wraps
                self.due[block] = np.where(opened, due, self.due[block])
        self._pending[:] = False

    def _event(self, what: str, j: int) -> None:
        inst = self.world.instances[j]
        self.events.append((what, inst.norm.id, inst.local))

    def report(self) -> dict[str, dict]:
        return {norm_id: tally.as_dict() for norm_id, tally in self.tallies.items()}

    def episode_counts(self) -> dict[str, np.ndarray]:
        """This episode's per-instance counts ([K] each): ``periods``, ``fulfilled``, ``violated``, ``dropped``."""
        return {"periods": self.periods.copy(), "fulfilled": self.fulfilled.copy(), "violated": self.violated.copy(),
                "dropped": self.dropped.copy()}


def _repair_targets(world: World) -> dict[int, int]:
    """Instance -> the instance of its norm's ``repair`` norm for the same entity (validation ensures the same kind)."""
    where = {(i.norm.id, i.local): j for j, i in enumerate(world.instances)}
    return {j: where[(i.norm.repair, i.local)] for j, i in enumerate(world.instances) if i.norm.repair is not None}


def _lifters(world: World) -> dict[int, tuple[int, ...]]:
    """Prohibition instance -> the permission instances that lift it."""
    lifters: dict[int, tuple[int, ...]] = {}
    for j, m in world.lift_pairs:
        lifters[j] = lifters.get(j, ()) + (m,)
    return lifters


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
    """The robot policy that follows the norm file (attach with ``reset(env, agent, rng)``)."""

    def __init__(self, world: World, beta: float | None = None):
        self.world = world
        self.beta = world.scenario.expert_beta if beta is None else beta
        self.q = expert_q(world)  # [K + 1, S, A]
        self.monitor = NormMonitor(world)
        self._last_places: np.ndarray | None = None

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
        logits = self.beta * np.tensordot(weights, q, axes=1)
        logits = np.where(self.world.mdp.valid[s], logits, -np.inf)
        p = np.exp(logits - logits.max())
        return p / p.sum()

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
