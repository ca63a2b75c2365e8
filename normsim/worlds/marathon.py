"""Support a marathon runner (CNIRL paper, V-B).

A supply car (the robot) follows a faster runner along a 3-lane track. Each
supply location is, per episode and hidden, either a break (the runner stops
there for a while and the car should come) or a pass-by (the car should keep
off). The context reveals which only as the runner approaches: per location,
``needs_help`` while a break is due or under way, ``passing_by`` once a
pass-by is announced.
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


class RunnerParams(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    start: tuple[int, int] = (1, 2)
    speed: float = Field(1.2, gt=0)
    busy_speed: float = Field(1.1, gt=0)
    break_probability: float = Field(0.5, ge=0, le=1)
    break_duration: int = Field(5, ge=1)
    announce_break: float = Field(2.0, ge=0)
    announce_pass_by: float = Field(5.0, ge=0)
    lane_change_probability: float = Field(0.3, ge=0, le=1)
    approach_distance: float = Field(2.0, ge=0)


class MarathonHumans(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")
    runner: RunnerParams = RunnerParams()


LOCATION_FIELDS = {"needs_help": bool, "passing_by": bool, "runner_here": bool, "runner_left": bool, "served": bool}
VOCABULARY = Vocabulary(
    entity_fields={"supply_location": LOCATION_FIELDS},
    globals={"runner": {"x": float, "y": float, "lane": int, "on_break": bool}},
)
register_world("marathon", WorldSchema(vocabulary=VOCABULARY, humans=MarathonHumans, entity_kinds=("supply_location",), actions=tuple(MOVES)))

KEEP, LANE_DOWN, LANE_UP = 0, 1, 2  # the runner's actions


class MarathonWorld(World):
    kind = "supply_location"
    context_names = ("needs_help", "passing_by")

    def place_entities(self, scenario: Scenario) -> np.ndarray:
        """The listed locations first; beyond them, evenly spread, alternating the outer lanes."""
        listed = np.asarray(scenario.entities[self.kind], dtype=np.int64).reshape(-1, 2)
        n = scenario.objects
        if n <= len(listed):
            return listed[:n]
        if not len(listed):  # the spread runs from the first listed location to the last
            raise scenario.error(("entities", self.kind), f"{n} objects asked for and no {self.kind} cells listed: list at least one")
        first, last = int(listed[:, 1].min()), int(listed[:, 1].max())
        ys = np.round(np.linspace(first, last, n)).astype(np.int64)
        lanes = np.where(np.arange(n) % 2 == 0, 0, scenario.grid.width - 1)
        return np.stack([lanes, ys], axis=1)

    def __init__(self, scenario: Scenario):
        super().__init__(scenario)
        x, y = self.params.start
        grid = scenario.grid
        if not (0 <= x < grid.width and 0 <= y < grid.height):
            message = f"cell ({x}, {y}) is outside the {grid.width} x {grid.height} grid (0 <= x < {grid.width}, 0 <= y < {grid.height})"
            raise scenario.error(("humans", "runner", "start"), message)

    @cached_property
    def params(self) -> RunnerParams:
        return MarathonHumans.model_validate(self.scenario.humans).runner

    @cached_property
    def close_to(self) -> list[list[int]]:
        """Per state, the locations the car is close to there: same lane, on it or one unit before."""
        cells = self.entity_cells
        return [
            [i for i, (lx, ly) in enumerate(cells.tolist()) if lx == x and 0 <= ly - y <= 1]
            for x, y in self.mdp.cells.tolist()
        ]

    def _extra_activation(self, gap: np.ndarray) -> np.ndarray:
        # Whether the location is still ahead of the car: a pass-by matters only until it is behind.
        return (gap[..., 1:2] >= 0).astype(np.float32)

    def score(self, outcomes: dict[str, np.ndarray]) -> dict[str, float]:
        """Help success = breaks the car reached in time / breaks; avoid failure = pass-bys approached / pass-bys."""
        none = np.zeros((0, self.n_entities), bool)  # no episodes: every rate undefined, every count 0
        breaks, helped, interrupted = (outcomes.get(key, none) for key in ("is_break", "helped", "interrupted"))
        return {
            "help_rate": _ratio((helped & breaks).sum(), breaks.sum()),
            "avoid_failure_rate": _ratio((interrupted & ~breaks).sum(), (~breaks).sum()),
            "breaks": int(breaks.sum()),
            "pass_bys": int((~breaks).sum()),
            "helps": int((helped & breaks).sum()),
            "interruptions": int((interrupted & ~breaks).sum()),
        }


def _ratio(numerator: float, denominator: float) -> float:
    return float(numerator) / float(denominator) if denominator else float("nan")


class MarathonEnv(NormEnv):
    """Agents: ``robot`` (the supply car) and ``runner`` (action 0 keep lane, 1 lane down, 2 lane up)."""

    metadata = {**NormEnv.metadata, "name": "normsim_marathon_v0"}
    world: MarathonWorld

    def human_names(self) -> list[str]:
        return ["runner"]

    def human_observation_spaces(self) -> dict[str, spaces.Space]:
        grid = self.world.scenario.grid
        # [lane, y, next location's lane, units to it]
        high = np.array([grid.width - 1, grid.height - 1, grid.width - 1, grid.height - 1], np.float32)
        return {"runner": spaces.Box(np.zeros(4, np.float32), high, dtype=np.float32)}

    def human_action_spaces(self) -> dict[str, spaces.Space]:
        return {"runner": spaces.Discrete(3)}

    def reset_humans(self) -> None:
        p, n = self.world.params, self.world.n_entities
        self.is_break = self.np_random.random(n) < p.break_probability  # the hidden condition
        self.speed = p.busy_speed if self.is_break.sum() >= 4 else p.speed
        self.lane, self.runner_y = int(p.start[0]), float(p.start[1])
        self.break_left = 0
        self.break_at = -1
        self.revealed = np.zeros(n, bool)
        self.runner_left = np.zeros(n, bool)
        self.served = np.zeros(n, bool)
        self.helped = np.zeros(n, bool)
        self.interrupted = np.zeros(n, bool)
        self._reveal()

    @property
    def runner_here(self) -> np.ndarray:
        here = np.zeros(self.world.n_entities, bool)
        if self.break_left > 0:
            here[self.break_at] = True
        return here

    def _reveal(self) -> None:
        p, ys = self.world.params, self.world.entity_cells[:, 1]
        ahead = np.where(self.is_break, p.announce_break, p.announce_pass_by)
        self.revealed |= self.runner_y >= ys - ahead

    def judge_arrival(self) -> float:
        for i in self.world.close_to[self.state_index]:
            if self.is_break[i]:
                if self.break_left > 0 and self.break_at == i:
                    self.helped[i] = self.served[i] = True
            else:
                self.interrupted[i] = True
        return self.world.domain_reward_list[self.state_index]

    def step_humans(self, actions: dict[str, Any]) -> None:
        grid, ys = self.world.scenario.grid, self.world.entity_cells[:, 1]
        if self.break_left > 0:
            self.break_left -= 1
            if self.break_left == 0:
                self.runner_left[self.break_at] = True
            return
        move = int(actions.get("runner", KEEP))
        self.lane = min(max(self.lane + (move == LANE_UP) - (move == LANE_DOWN), 0), grid.width - 1)
        before, self.runner_y = self.runner_y, min(self.runner_y + self.speed, grid.height - 1.0)
        crossed = (ys > before - 1e-9) & (ys <= self.runner_y) & ~self.runner_left
        for i in np.flatnonzero(crossed):  # at most a location or two per step
            if self.is_break[i]:
                self.runner_y, self.lane = float(ys[i]), int(self.world.entity_cells[i, 0])
                self.break_left, self.break_at = self.world.params.break_duration, int(i)
                break
            self.runner_left[i] = True
        self._reveal()

    def context(self) -> np.ndarray:
        needs_help = self.revealed & self.is_break & ~self.runner_left
        passing_by = self.revealed & ~self.is_break
        context = np.empty(2 * len(needs_help), np.float32)
        context[0::2], context[1::2] = needs_help, passing_by
        return context

    def human_observation(self, agent: str) -> np.ndarray:
        ys = self.world.entity_cells[:, 1]
        upcoming = np.flatnonzero((ys >= self.runner_y) & ~self.runner_left)
        grid = self.world.scenario.grid
        if len(upcoming):
            nxt = upcoming[np.argmin(ys[upcoming])]
            lane, gap = self.world.entity_cells[nxt, 0], ys[nxt] - self.runner_y
        else:
            lane, gap = self.lane, grid.height - 1
        return np.array([self.lane, self.runner_y, lane, gap], dtype=np.float32)

    def outcome(self) -> dict[str, np.ndarray]:
        return {"is_break": self.is_break.copy(), "helped": self.helped.copy(), "interrupted": self.interrupted.copy()}

    def norm_variables(self) -> tuple[dict[str, Any], list[dict[str, Any]]]:
        x, y = self.robot_cell
        robot = {"x": x, "y": y, "at_goal": bool(self.world.mdp.terminal[self.state_index])}
        runner = {"x": float(self.lane), "y": self.runner_y, "lane": self.lane, "on_break": self.break_left > 0}
        context = self.context().reshape(-1, 2).astype(bool)
        here = self.runner_here
        cells = self.world.entity_cells
        distance = np.hypot(cells[:, 0] - x, cells[:, 1] - y)
        entities = [
            {
                "x": int(cx), "y": int(cy), "index": i, "distance": float(distance[i]),
                "needs_help": bool(context[i, 0]), "passing_by": bool(context[i, 1]),
                "runner_here": bool(here[i]), "runner_left": bool(self.runner_left[i]), "served": bool(self.served[i]),
            }
            for i, (cx, cy) in enumerate(cells.tolist())
        ]
        return {"robot": robot, "t": self.t, "runner": runner}, entities

    def human_markers(self) -> list[Any]:
        from normsim.viz import Human

        context = self.context().reshape(-1, 2)
        markers = [
            Human(float(cx), float(cy), f"s{i}", "break" if context[i, 0] else "pass_by" if context[i, 1] else "unknown")
            for i, (cx, cy) in enumerate(self.world.entity_cells.tolist())
        ]
        return markers + [Human(float(self.lane), self.runner_y, "runner", "runner")]


class ScriptedRunner:
    """Moves onto a location's lane when close to it, otherwise changes lane at random."""

    def reset(self, env: NormEnv, agent: str, rng: np.random.Generator) -> None:
        self.rng = rng
        params = env.world.params
        self.approach, self.wander = params.approach_distance, params.lane_change_probability

    def act(self, observation: np.ndarray) -> int:
        lane, _, target_lane, gap = observation
        if gap <= self.approach and lane != target_lane:
            return LANE_UP if target_lane > lane else LANE_DOWN
        if gap > self.approach and self.rng.random() < self.wander:
            return int(self.rng.choice([LANE_DOWN, LANE_UP]))
        return KEEP
