"""A world: a scenario and its norm file compiled into tables.

``World`` holds everything static: the robot's domain MDP, the entities norms
bind to, one reward function per norm instance, and the expert's reward tables.
The PettingZoo environment (``NormEnv``) simulates it; the expert and every
learner read it. Nothing here steps time.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any, ClassVar

import numpy as np

from normsim.ontology import CompiledExpression, Norm, NormSet, Scenario
from normsim.worlds.tabular import LearningProblem, RewardSpec, TabularMDP

# Grid moves by action name: (dx, dy).
MOVES: dict[str, tuple[int, int]] = {
    "right": (1, 0),
    "left": (-1, 0),
    "up": (0, 1),
    "down": (0, -1),
    "stay": (0, 0),
    "lane_up": (1, 0),
    "lane_down": (-1, 0),
    "forward": (0, 1),
}


@dataclass(frozen=True)
class NormInstance:
    """One norm bound to one entity: reward function ``index`` of the world."""

    index: int  # k in 1..K
    norm: Norm
    entity: int
    activation: CompiledExpression
    deactivation: CompiledExpression

    @property
    def name(self) -> str:
        return f"{self.norm.id}[{self.entity}]"


class World:
    """The static part of a scenario, built once and shared by env, expert and learners."""

    kind: ClassVar[str]  # the entity kind norms bind to, e.g. "guest"
    context_names: ClassVar[tuple[str, ...]]  # per-entity context columns

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.norm_set: NormSet = scenario.load_norms()
        self.entity_cells = self.place_entities(scenario)  # [N, 2] int64
        self.mdp = self._build_mdp()
        self.instances = self._bind_norms()

    # --- geometry ---------------------------------------------------------
    @property
    def n_entities(self) -> int:
        return len(self.entity_cells)

    def place_entities(self, scenario: Scenario) -> np.ndarray:
        """The first N listed cells of the world's entity kind (worlds extend past the list)."""
        cells = np.asarray(scenario.entities[self.kind], dtype=np.int64).reshape(-1, 2)
        if scenario.objects > len(cells):
            raise scenario.error(("entities", self.kind), f"{scenario.objects} objects asked for, {len(cells)} cells listed")
        return cells[: scenario.objects]

    def state_of(self, x: int, y: int) -> int:
        return int(y) * self.scenario.grid.width + int(x)

    def _build_mdp(self) -> TabularMDP:
        sc = self.scenario
        width, height = sc.grid.width, sc.grid.height
        ys, xs = np.divmod(np.arange(width * height), width)
        cells = np.stack([xs, ys], axis=1).astype(np.int64)
        goal = np.zeros(len(cells), bool)
        for gx, gy in sc.domain.goal:
            goal[self.state_of(gx, gy)] = True
        moves = np.array([MOVES[a] for a in sc.actions], dtype=np.int64)  # [A, 2]
        target = cells[:, None, :] + moves[None, :, :]  # [S, A, 2]
        inside = (target[..., 0] >= 0) & (target[..., 0] < width) & (target[..., 1] >= 0) & (target[..., 1] < height)
        next_state = np.where(inside, target[..., 1] * width + target[..., 0], np.arange(len(cells))[:, None])
        valid = inside.copy()
        terminal = goal if sc.domain.terminal else np.zeros_like(goal)
        # Absorbing terminal states: one self-loop action (the first that stays put).
        loop = int(np.argmin(np.abs(moves).sum(1)))
        next_state[terminal] = np.arange(len(cells))[terminal, None]
        valid[terminal] = False
        valid[terminal, loop] = True
        stuck = np.flatnonzero(~valid.any(1))
        if len(stuck):  # the planners need an action in every state
            x, y = (int(v) for v in cells[stuck[0]])
            raise sc.error(("actions",), f"cell ({x}, {y}) has no valid action ({len(stuck)} cells in all): add 'stay' or the moves that leave it")
        features, names = self._reward_features(cells, goal)
        return TabularMDP(
            next_state=next_state.astype(np.int64),
            valid=valid,
            features=features,
            feature_names=names,
            cells=cells,
            terminal=terminal,
            start=self.state_of(*sc.robot.start),
            gamma=sc.gamma,
            action_names=tuple(sc.actions),
        )

    def _static_env(self, cell: np.ndarray, at_goal: bool, entity: int | None) -> dict[str, Any]:
        env: dict[str, Any] = {"robot": {"x": int(cell[0]), "y": int(cell[1]), "at_goal": bool(at_goal)}}
        if entity is not None:
            ex, ey = self.entity_cells[entity]
            env["self"] = {"x": int(ex), "y": int(ey), "index": entity}
        return env

    def evaluate_on_cells(self, expr: CompiledExpression, cells: np.ndarray, goal: np.ndarray, entity: int | None) -> np.ndarray:
        """A static expression (robot and self only) on every robot cell, as floats in [0, 1]."""
        values = np.empty(len(cells))
        for s, cell in enumerate(cells):  # CEL has no batch form; this runs once per world
            value = expr.evaluate(self._static_env(cell, goal[s], entity))
            if isinstance(value, bool):
                value = float(value)
            if not isinstance(value, (int, float)) or not 0.0 <= value <= 1.0:
                where = tuple(int(v) for v in cell)
                raise expr.error(f"must give a boolean or a number in [0, 1], gave {value!r} at robot cell {where}")
            values[s] = value
        return values

    def _reward_features(self, cells: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, tuple[str, ...]]:
        columns, names = [], []
        for i, feature in enumerate(self.scenario.reward_features):
            expr = self.scenario.compiled_feature(i)
            entities = range(self.n_entities) if feature.for_each else [None]
            for e in entities:
                columns.append(self.evaluate_on_cells(expr, cells, goal, e))
                names.append(feature.name if e is None else f"{feature.name}[{e}]")
        return np.stack(columns, axis=1), tuple(names)

    # --- norms --------------------------------------------------------------
    def _bind_norms(self) -> tuple[NormInstance, ...]:
        instances = []
        for n, norm in enumerate(self.norm_set.norms):
            for e in range(self.n_entities):
                instances.append(
                    NormInstance(
                        index=len(instances) + 1,
                        norm=norm,
                        entity=e,
                        activation=self.norm_set.compiled(n, "activation"),
                        deactivation=self.norm_set.compiled(n, "deactivation"),
                    )
                )
        return tuple(instances)

    @property
    def rewards(self) -> tuple[RewardSpec, ...]:
        """Index 0 the domain task, then one per norm instance."""
        return (RewardSpec("domain"),) + tuple(
            RewardSpec(i.name, norm_id=i.norm.id, entity=i.entity, modality=i.norm.modality) for i in self.instances
        )

    @cached_property
    def targets(self) -> np.ndarray:
        """[K + 1, S]: applies * target of each instance on every cell; row 0 the goal."""
        mdp, goal = self.mdp, self._goal_mask()
        rows = [goal.astype(float)]
        for inst in self.instances:
            n = self.norm_set.index_of(inst.norm.id)
            applies = self.evaluate_on_cells(self.norm_set.compiled(n, "applies"), mdp.cells, goal, inst.entity)
            target = self.evaluate_on_cells(self.norm_set.compiled(n, "target"), mdp.cells, goal, inst.entity)
            rows.append(applies * target)
        return np.stack(rows)

    def _goal_mask(self) -> np.ndarray:
        goal = np.zeros(self.mdp.n_states, bool)
        for gx, gy in self.scenario.domain.goal:
            goal[self.state_of(gx, gy)] = True
        return goal

    @cached_property
    def domain_reward(self) -> np.ndarray:
        """[S]: the domain task's reward, a number on the goal cells or weights on named features."""
        reward = self.scenario.domain.reward
        if not isinstance(reward, dict):
            return reward * self._goal_mask()
        names = list(self.mdp.feature_names)
        return sum(weight * self.mdp.features[:, names.index(name)] for name, weight in reward.items())

    @cached_property
    def domain_reward_list(self) -> list[float]:
        return [float(r) for r in self.domain_reward]

    @cached_property
    def expert_rewards(self) -> np.ndarray:
        """[K + 1, S]: the domain reward, then sign * sanction * target of each instance."""
        scale = np.array([i.norm.sign * i.norm.sanction for i in self.instances])
        return np.vstack([self.domain_reward[None, :], scale[:, None] * self.targets[1:]])

    # --- the learner's view -------------------------------------------------
    @property
    def context_size(self) -> int:
        return len(self.context_names) * self.n_entities

    def activation_features(self, states: np.ndarray, contexts: np.ndarray) -> np.ndarray:
        """Per entity: its context columns and its Euclidean distance to the robot (scaled to [0, 1])."""
        robot = self.mdp.cells[np.asarray(states, dtype=np.int64)].astype(np.float32)  # [T, 2]
        gap = self.entity_cells[None, :, :].astype(np.float32) - robot[:, None, :]  # [T, N, 2]
        diagonal = np.hypot(self.scenario.grid.width - 1, self.scenario.grid.height - 1) or 1.0
        distance = np.sqrt((gap**2).sum(-1)) / diagonal  # [T, N]
        status = np.asarray(contexts, dtype=np.float32).reshape(len(robot), self.n_entities, -1)
        return np.concatenate([status, distance[..., None], self._extra_activation(gap)], axis=-1).reshape(len(robot), -1)

    def _extra_activation(self, gap: np.ndarray) -> np.ndarray:
        """World-specific extra activation inputs per entity, [T, N, E]."""
        return np.zeros(gap.shape[:2] + (0,), np.float32)

    @property
    def activation_size(self) -> int:
        probe = self.activation_features(np.zeros(1, np.int64), np.zeros((1, self.context_size), np.float32))
        return probe.shape[1]

    def problem(self) -> LearningProblem:
        return LearningProblem(
            mdp=self.mdp,
            rewards=self.rewards,
            beta=self.scenario.beta,
            context_size=self.context_size,
            activation_size=self.activation_size,
            activation_features=self.activation_features,
            feature_entities=self.feature_entities,
            entity_reached=self.entity_reached,
            context_names=self.context_names,
        )

    @property
    def feature_entities(self) -> tuple[int | None, ...]:
        entities: list[int | None] = []
        for feature in self.scenario.reward_features:
            entities += list(range(self.n_entities)) if feature.for_each else [None]
        return tuple(entities)

    @cached_property
    def entity_reached(self) -> np.ndarray:
        """[N, S]: some norm instance bound to entity i has its full target value in state s."""
        reached = np.zeros((self.n_entities, self.mdp.n_states), bool)
        for inst in self.instances:
            reached[inst.entity] |= self.targets[inst.index] >= 1.0
        return reached
