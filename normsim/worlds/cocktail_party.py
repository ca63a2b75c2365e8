"""Serve a cocktail party (CNIRL paper, V-A).

Guests stand on fixed spots. Each starts wanting a drink at a random step and
stops after a while or once the robot, a waiter, stands on its spot. The
context is every guest's ``wants`` flag.
"""
from __future__ import annotations

from functools import cached_property
from typing import Any

import numpy as np
from gymnasium import spaces
from pydantic import BaseModel, ConfigDict, Field

from normsim.ontology import Scenario, Vocabulary, WorldSchema, register_world
from normsim.worlds.env import NormEnv
from normsim.worlds.world import MOVES, World


class WantStart(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    low: int = Field(0, ge=0)
    high_per_object: float = Field(5.0, ge=0)


class GuestParams(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    want_start: WantStart = WantStart()
    want_duration: int = Field(30, ge=1)


class PartyHumans(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    guest: GuestParams = GuestParams()


VOCABULARY = Vocabulary(entity_fields={"guest": {"wants": bool, "served": bool}}, globals={})
register_world("cocktail_party", WorldSchema(vocabulary=VOCABULARY, humans=PartyHumans, entity_kinds=("guest",), actions=tuple(MOVES)))


class CocktailPartyWorld(World):
    kind = "guest"
    context_names = ("wants",)

    def place_entities(self, scenario: Scenario) -> np.ndarray:
        """The listed spots first; beyond them, a fixed shuffle of the free cells."""
        listed = [tuple(c) for c in scenario.entities[self.kind]]
        n = scenario.objects
        if n <= len(listed):
            return np.asarray(listed[:n], dtype=np.int64).reshape(-1, 2)
        grid = scenario.grid
        taken = set(listed) | {tuple(scenario.robot.start)} | {tuple(g) for g in scenario.domain.goal}
        free = [(x, y) for y in range(grid.height) for x in range(grid.width) if (x, y) not in taken]
        order = np.random.default_rng(0).permutation(len(free))  # fixed: worlds are reproducible
        extra = [free[i] for i in order[: n - len(listed)]]
        return np.asarray(listed + extra, dtype=np.int64)

    @cached_property
    def params(self) -> GuestParams:
        return PartyHumans.model_validate(self.scenario.humans).guest

    @cached_property
    def guest_at(self) -> list[int]:
        """Per state, the guest standing there, or -1."""
        at = [-1] * self.mdp.n_states
        for i, (x, y) in enumerate(self.entity_cells.tolist()):
            at[self.state_of(x, y)] = i
        return at

    def score(self, outcomes: dict[str, np.ndarray]) -> dict[str, float]:
        """Help rate = helps / wants that arose; avoid failure = guests disturbed at least once / guests."""
        none = np.zeros((0, self.n_entities), bool)  # no episodes: every rate undefined, every count 0
        wanted, helped, disturbed = (outcomes.get(key, none) for key in ("wanted", "helped", "disturbed"))
        return {
            "help_rate": _ratio(helped.sum(), wanted.sum()),
            "avoid_failure_rate": _ratio(disturbed.sum(), disturbed.size),
            "wants": int(wanted.sum()),
            "helps": int(helped.sum()),
            "disturbances": int(disturbed.sum()),
        }


def _ratio(numerator: float, denominator: float) -> float:
    return float(numerator) / float(denominator) if denominator else float("nan")


class CocktailPartyEnv(NormEnv):
    """Agents: ``robot`` and ``guest_0 .. guest_{N-1}`` (action 1: want a drink, 0: not)."""

    metadata = {**NormEnv.metadata, "name": "normsim_cocktail_party_v0"}
    world: CocktailPartyWorld

    def human_names(self) -> list[str]:
        return [f"guest_{i}" for i in range(self.world.n_entities)]

    def human_observation_spaces(self) -> dict[str, spaces.Space]:
        # [scheduled to want a drink next step, served]
        return {name: spaces.Box(0.0, 1.0, (2,), dtype=np.float32) for name in self.human_names()}

    def human_action_spaces(self) -> dict[str, spaces.Space]:
        return {name: spaces.Discrete(2) for name in self.human_names()}

    def reset_humans(self) -> None:
        n, p = self.world.n_entities, self.world.params
        high = max(p.want_start.low, int(round(p.want_start.high_per_object * n)))
        self.want_start = self.np_random.integers(p.want_start.low, high + 1, size=n)
        self.want_end = self.want_start + p.want_duration
        self.served = np.zeros(n, bool)
        self.wants = self._scheduled(0)
        self.wanted = self.wants.copy()
        self.helped = np.zeros(n, bool)
        self.disturbed = np.zeros(n, bool)

    def _scheduled(self, t: int) -> np.ndarray:
        return (self.want_start <= t) & (t < self.want_end) & ~self.served

    def judge_arrival(self) -> float:
        guest = self.world.guest_at[self.state_index]
        if guest >= 0:
            if self.wants[guest]:
                self.helped[guest] = self.served[guest] = True
                self.wants[guest] = False
            else:
                self.disturbed[guest] = True
        return self.world.domain_reward_list[self.state_index]

    def step_humans(self, actions: dict[str, Any]) -> None:
        asked = np.array([int(actions.get(f"guest_{i}", 0)) == 1 for i in range(self.world.n_entities)])
        self.wants = asked & ~self.served
        self.wanted |= self.wants

    def context(self) -> np.ndarray:
        return self.wants.astype(np.float32)

    def human_observation(self, agent: str) -> np.ndarray:
        return self.human_observations()[agent]

    def human_observations(self) -> dict[str, np.ndarray]:
        rows = np.stack([self._scheduled(self.t + 1), self.served], axis=1).astype(np.float32)
        return dict(zip(self.possible_agents[1:], rows))

    def outcome(self) -> dict[str, np.ndarray]:
        return {"wanted": self.wanted.copy(), "helped": self.helped.copy(), "disturbed": self.disturbed.copy()}

    def norm_variables(self) -> tuple[dict[str, Any], list[dict[str, Any]]]:
        x, y = self.robot_cell
        robot = {"x": x, "y": y, "at_goal": bool(self.world.mdp.terminal[self.state_index])}
        cells = self.world.entity_cells
        distance = np.hypot(cells[:, 0] - x, cells[:, 1] - y)
        entities = [
            {"x": int(cx), "y": int(cy), "index": i, "distance": float(distance[i]), "wants": bool(self.wants[i]), "served": bool(self.served[i])}
            for i, (cx, cy) in enumerate(cells.tolist())
        ]
        return {"robot": robot, "t": self.t}, entities

    def human_markers(self) -> list[Any]:
        from normsim.viz import Human

        return [
            Human(float(cx), float(cy), f"g{i}", "wants" if self.wants[i] else "served" if self.served[i] else "content")
            for i, (cx, cy) in enumerate(self.world.entity_cells.tolist())
        ]


class ScriptedGuest:
    """A guest who wants a drink exactly when its schedule says so."""

    def reset(self, env: NormEnv, agent: str, rng: np.random.Generator) -> None:
        pass

    def act(self, observation: np.ndarray) -> int:
        return int(observation[0] > 0.5)
