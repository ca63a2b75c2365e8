"""Judging apart from acting: the norm monitor that follows every norm instance along an episode and says,
for any robot policy (the expert, a learner, a person, a random walk), which instances were activated,
fulfilled, violated, dropped, repaired; and its per-norm tallies."""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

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


def judged_step(env: Any, actions: dict[str, Any], monitors: Sequence[NormMonitor]) -> tuple[list[np.ndarray], tuple]:
    """One step of ``env`` (a NormEnv or a wrapper of one) as every judge sees it: instances switched on the state
    and context the robot acts on, its arrival judged on the places after the step, an ended episode's open periods
    settled. Returns each monitor's active mask before the step and ``env.step``'s result; each monitor's ``events``
    then hold that step's events. The one loop body of ``rollout`` and ``ComplianceWrapper``."""
    inner = env.unwrapped
    active = [m.observe(inner).copy() for m in monitors]
    result = env.step(actions)
    for m in monitors:
        m.judge(inner.state_index, inner)
        if not inner.agents:  # the episode ended on this step
            m.finish()
    return active, result
