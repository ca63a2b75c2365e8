"""A world: a scenario's declaration and its norm file compiled into tables.

``World`` holds everything static: the robot's domain MDP, where every entity stands,
one reward function per norm instance, and the expert's reward tables. ``NormEnv``
simulates it; the expert and every learner read it. Nothing here steps time.

Entities are numbered across kinds in declaration order (``entity_cells`` rows); a
norm instance names its entity both ways: ``entity`` (that global row) and ``local``
(its index within its kind, as in ``serve_guest[1]`` and ``self.index``).
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property

import numpy as np

from normsim.ontology import CompiledExpression, Norm, NormSet, Scenario
from normsim.ontology.entities import EntityKind
from normsim.ontology.expressions import GRID_FIELDS, ROBOT_FIELDS
from normsim.ontology.scenarios import ROBOT_MOVES, check_world_limits
from normsim.ontology.vector import ExprError, compile_vector
from normsim.core.problem import ActivationBlock, LearningProblem, PlaceColumns, RewardSpec, TabularMDP
from normsim.worlds.places import Places

# Above this many cells x objects x actions a world would need gigabytes: refused before building.
MAX_WORLD_SIZE = 20_000_000
# A stepping scope's robot state index, by which ``World.tabulated`` expressions look up their fixed parts.
CELL = "@cell"


@dataclass(frozen=True)
class KindLayout:
    """Where the entities of one kind stand and which rows of ``entity_cells`` they are."""

    name: str
    spec: EntityKind
    cells: np.ndarray  # [n, 2] int64, their (start) cells
    offset: int  # their first row in the world's entity numbering

    @cached_property
    def count(self) -> int:
        return len(self.cells)

    @property
    def rows(self) -> slice:
        return slice(self.offset, self.offset + self.count)

    @cached_property
    def context_fields(self) -> tuple[str, ...]:
        return self.spec.context_fields

    @cached_property
    def context_ranges(self) -> tuple[tuple[float, float] | None, ...]:
        return tuple(self.spec.status[name].range for name in self.context_fields)

    @cached_property
    def status_names(self) -> tuple[str, ...]:
        return tuple(self.spec.status)

    def describe(self) -> str:
        """``2 guests``, ``1 runner``."""
        if self.count == 1:
            return f"1 {self.name}"
        return f"{self.count} {self.name}{'es' if self.name.endswith(('s', 'x', 'ch', 'sh')) else 's'}"

    @cached_property
    def agents(self) -> tuple[str, ...]:
        """Its entities' PettingZoo agent names (none unless ``agent: true``)."""
        if not self.spec.agent:
            return ()
        return (self.name,) if self.spec.single else tuple(f"{self.name}_{i}" for i in range(self.count))


@dataclass(frozen=True)
class NormInstance:
    """One norm bound to one entity (or, without ``for_each``, the one global instance)."""

    index: int  # k in 1..K: its reward function
    norm: Norm
    kind: str | None
    local: int | None  # its entity's index within the kind
    entity: int | None  # its entity's row in the world's numbering

    @property
    def name(self) -> str:
        return self.norm.id if self.local is None else f"{self.norm.id}[{self.local}]"


class World:
    """The static part of a scenario, built once and shared by env, expert and learners."""

    def __init__(self, scenario: Scenario):
        self.scenario = scenario
        self.norm_set: NormSet = scenario.load_norms()
        check_world_limits(scenario)  # counts and expression costs, before anything of that size is made
        self.kinds = self._place_entities()
        self.entity_cells = np.concatenate([k.cells for k in self.kinds.values()]).astype(np.int64).reshape(-1, 2)
        self._check_size()
        self.mdp = self._build_mdp()
        self.instances = self._bind_norms()

    # --- geometry ---------------------------------------------------------
    @property
    def n_entities(self) -> int:
        """Entities of every kind."""
        return len(self.entity_cells)

    @property
    def fixed_cells(self) -> np.ndarray:
        """[n, 2] the cells of the entities that stand still (those of moving kinds are only their start)."""
        rows = [k.cells for k in self.kinds.values() if not k.spec.moves]
        return np.concatenate(rows).reshape(-1, 2) if rows else np.zeros((0, 2), np.int64)

    def state_of(self, x: int, y: int) -> int:
        return int(y) * self.scenario.grid.width + int(x)

    def _place_entities(self) -> dict[str, KindLayout]:
        sc = self.scenario
        taken = {tuple(sc.robot.start)} | {tuple(g) for g in sc.domain.goal}
        taken |= {tuple(cell) for spec in sc.entities.values() for cell in spec.cells}
        kinds, offset = {}, 0
        for name, spec in sc.entities.items():
            count = self._count(name, spec)
            cells = _cells(sc, name, spec, count, taken)
            kinds[name] = KindLayout(name, spec, cells, offset)
            offset += count
        standing = [(tuple(c), k.name) for k in kinds.values() if not k.spec.moves for c in k.cells.tolist()]
        seen: dict[tuple, str] = {}
        for cell, kind in standing:
            if cell in seen:
                raise sc.error(("entities", kind, "cells"), f"two entities on cell {cell} ({seen[cell]} and {kind}): each needs its own cell")
            seen[cell] = kind
        return kinds

    def _count(self, name: str, spec: EntityKind) -> int:
        if isinstance(spec.count, int):
            count = spec.count
        else:
            count = int(self.scenario.expression("entities", name, "count")(self.static_scope()))
        if count < 1:
            raise self.scenario.error(("entities", name, "count"), f"gives {count} entities: a kind has at least 1")
        return count

    def static_scope(self) -> dict:
        """The names every expression may read before anything moves: ``params``, ``N`` and ``grid``."""
        sc = self.scenario
        return {"params": dict(sc.params), "N": sc.objects, "grid": {"width": sc.grid.width, "height": sc.grid.height}}

    def _check_size(self) -> None:
        sc = self.scenario
        cells = sc.grid.width * sc.grid.height
        size = cells * max(1, self.n_entities) * len(sc.actions)
        if size > MAX_WORLD_SIZE:
            gib = size * 8 * 4 / 2**30  # a few float64 tables of that size
            raise sc.error(("grid",), f"{cells} cells x {self.n_entities} entities x {len(sc.actions)} actions = {size:,} "
                           f"is over the limit of {MAX_WORLD_SIZE:,} (it would need ~{gib:.0f} GiB): use a smaller grid or fewer objects")

    def _build_mdp(self) -> TabularMDP:
        sc = self.scenario
        width, height = sc.grid.width, sc.grid.height
        ys, xs = np.divmod(np.arange(width * height), width)
        cells = np.stack([xs, ys], axis=1).astype(np.int64)
        goal = self._goal_mask(len(cells))
        moves = np.array([ROBOT_MOVES[a] for a in sc.actions], dtype=np.int64)  # [A, 2]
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

    @cached_property
    def goal(self) -> np.ndarray:
        """[S] bool: the goal cells (``robot.at_goal``)."""
        return self._goal_mask(self.mdp.n_states)

    def _goal_mask(self, n_states: int) -> np.ndarray:
        goal = np.zeros(n_states, bool)
        for gx, gy in self.scenario.domain.goal:
            goal[self.state_of(gx, gy)] = True
        return goal

    def on_cells(self, expr: CompiledExpression, kind: str | None, local: int | None, cells: np.ndarray | None = None,
                 goal: np.ndarray | None = None, unit: bool = True) -> np.ndarray:
        """A static expression (robot, self's place, params, N) on every robot cell: floats, in [0, 1] if ``unit``."""
        cells = self.mdp.cells if cells is None else cells
        goal = self._goal_mask(len(cells)) if goal is None else goal
        names = {**self.static_scope(), "robot": {"x": cells[:, 0], "y": cells[:, 1], "at_goal": goal}}
        if kind is not None:
            x, y = self.kinds[kind].cells[local]
            names["self"] = {"x": int(x), "y": int(y), "index": int(local)}
        values = np.asarray(expr(names, rows=len(cells)), dtype=float)
        if unit:
            bad = np.flatnonzero(~((values >= 0.0) & (values <= 1.0)))
            if len(bad):
                where = tuple(int(v) for v in cells[bad[0]])
                raise expr.error(f"must give a boolean or a number in [0, 1], gave {values[bad[0]]:g} at robot cell {where}")
        return values

    def tabulated(self, expr: CompiledExpression, kind: str | None) -> CompiledExpression:
        """The expression for stepping, with ``self`` bound to all of ``kind``: each part that is fixed per
        robot cell (it reads only the robot, ``grid``, ``N``, ``params`` and the places of entities that do
        not move) is read from a table over all cells, computed once per world and shared by its envs."""
        if expr.vector is None or expr.types is None:
            return expr
        key = (id(expr), kind)
        held = self._tabulated.get(key)
        if held is None or held[0] is not expr:  # (the expression is held, so its id is never reused for another)
            names, static, shape = self._cell_tables(kind)

            def tabulate(run):
                with np.errstate(all="ignore"):
                    table = np.broadcast_to(run(names, None), shape)
                if table.ndim == 1:
                    values = table.tolist()
                    return lambda env, mask: values[env[CELL]]
                table = np.ascontiguousarray(table)
                return lambda env, mask: table[env[CELL]]

            try:  # the tables are computed here: an int overflow on some cell is this expression's fault
                typed = compile_vector(expr.source, expr.types, static, tabulate)
            except ExprError as exc:
                raise expr.error(f"evaluation failed: {exc.message}") from None
            held = self._tabulated[key] = (expr, replace(expr, vector=typed))
        return held[1]

    @cached_property
    def _tabulated(self) -> dict[tuple[int, str | None], tuple[CompiledExpression, CompiledExpression]]:
        return {}

    def _cell_tables(self, kind: str | None) -> tuple[dict, list[tuple[str, str | None]], tuple[int, ...]]:
        """What ``tabulated`` evaluates fixed parts on: the static names over all robot cells (x entities of
        ``kind``), which of them are static, and the tables' shape."""
        cells, goal = self.mdp.cells, self.goal
        column = (slice(None), None) if kind is not None else slice(None)  # [S, 1] against [1, n] entities
        names = {**self.static_scope(), "robot": {"x": cells[:, 0][column], "y": cells[:, 1][column], "at_goal": goal[column]}}
        static = [("robot", f) for f in ROBOT_FIELDS] + [("grid", f) for f in GRID_FIELDS] + [("N", None)] + [
            ("params", p) for p in self.scenario.params]
        if kind is None:
            return names, static, (len(cells),)
        layout = self.kinds[kind]
        me = {"index": np.arange(layout.count)[None]}
        if not layout.spec.moves:  # (a behaviour writes only declared fields: without x/y it cannot move them)
            x, y = layout.cells[:, 0][None], layout.cells[:, 1][None]
            me.update(x=x, y=y, distance=np.hypot(x - names["robot"]["x"], y - names["robot"]["y"]))
        names["self"] = me
        return names, static + [("self", f) for f in me], (len(cells), layout.count)

    def _reward_features(self, cells: np.ndarray, goal: np.ndarray) -> tuple[np.ndarray, tuple[str, ...]]:
        columns, names, entities = [], [], []
        for i, feature in enumerate(self.scenario.reward_features):
            expr = self.scenario.compiled_feature(i)
            if feature.for_each is None:
                columns.append(self.on_cells(expr, None, None, cells, goal))
                names.append(feature.name)
                entities.append(None)
                continue
            layout = self.kinds[feature.for_each]
            for local in range(layout.count):
                columns.append(self.on_cells(expr, layout.name, local, cells, goal))
                names.append(f"{feature.name}[{local}]")
                entities.append(layout.offset + local)
        self._feature_entities = tuple(entities)
        return np.stack(columns, axis=1), tuple(names)

    # --- norms --------------------------------------------------------------
    def _bind_norms(self) -> tuple[NormInstance, ...]:
        """Each norm once per entity of its ``for_each`` kind (a block of consecutive instances), or once globally."""
        instances: list[NormInstance] = []
        for norm in self.norm_set.norms:
            if norm.for_each is None:
                instances.append(NormInstance(len(instances) + 1, norm, None, None, None))
                continue
            layout = self.kinds[norm.for_each]
            for local in range(layout.count):
                instances.append(NormInstance(len(instances) + 1, norm, layout.name, local, layout.offset + local))
        return tuple(instances)

    @cached_property
    def norm_blocks(self) -> tuple[tuple[int, slice], ...]:
        """Per norm (file order): its position in the norm file and its instances' slice of ``instances``."""
        blocks, start = [], 0
        for n, norm in enumerate(self.norm_set.norms):
            count = 1 if norm.for_each is None else self.kinds[norm.for_each].count
            blocks.append((n, slice(start, start + count)))
            start += count
        return tuple(blocks)

    @cached_property
    def norm_switches(self) -> tuple[tuple[slice, str | None, CompiledExpression, CompiledExpression], ...]:
        """Per norm: its instances' slice, its kind, and its compiled activation and deactivation."""
        ns = self.norm_set
        return tuple((block, ns.norms[n].for_each, ns.compiled(n, "activation"), ns.compiled(n, "deactivation"))
                     for n, block in self.norm_blocks)

    @property
    def rewards(self) -> tuple[RewardSpec, ...]:
        """Index 0 the domain task, then one per norm instance."""
        return (RewardSpec("domain"),) + tuple(
            RewardSpec(i.name, norm_id=i.norm.id, entity=i.entity, modality=i.norm.modality) for i in self.instances
        )

    @cached_property
    def targets(self) -> np.ndarray:
        """[K + 1, S]: applies * target of each instance on every cell; row 0 the goal."""
        rows = [self._goal_mask(self.mdp.n_states).astype(float)]
        for inst in self.instances:
            n = self.norm_set.index_of(inst.norm.id)
            applies = self.on_cells(self.norm_set.compiled(n, "applies"), inst.kind, inst.local)
            target = self.on_cells(self.norm_set.compiled(n, "target"), inst.kind, inst.local)
            rows.append(applies * target)
        return np.stack(rows)

    @cached_property
    def domain_reward(self) -> np.ndarray:
        """[S]: the domain task's reward, a number on the goal cells or weights on named features."""
        reward = self.scenario.domain.reward
        if not isinstance(reward, dict):
            return reward * self._goal_mask(self.mdp.n_states)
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

    @cached_property
    def deadline_expressions(self) -> tuple[tuple[slice, str | None, CompiledExpression], ...]:
        """Per norm with a ``deadline``: its instances' slice, its kind, its compiled deadline (steps from activation)."""
        ns = self.norm_set
        return tuple((block, ns.norms[n].for_each, ns.compiled(n, "deadline"))
                     for n, block in self.norm_blocks if ns.norms[n].deadline is not None)

    @cached_property
    def lift_pairs(self) -> tuple[tuple[int, int], ...]:
        """(prohibition instance, permission instance) pairs, 0-based, where the permission's ``lifts`` names the
        prohibition: the same entity when both bind to one kind, else every pair."""
        pairs = []
        for m, permission in enumerate(self.instances):
            for j, prohibition in enumerate(self.instances):
                same_kind = permission.kind is not None and permission.kind == prohibition.kind
                if prohibition.norm.id in permission.norm.lifts and (not same_kind or permission.local == prohibition.local):
                    pairs.append((j, m))
        return tuple(pairs)

    @cached_property
    def expert_reward_table(self) -> np.ndarray:
        """[K + 1 + L, S]: ``expert_rewards``, then per lift pair the prohibition's reward off the permission's target."""
        lifted = [self.expert_rewards[1 + j] * (1.0 - self.targets[1 + m]) for j, m in self.lift_pairs]
        return np.vstack([self.expert_rewards, *lifted]) if lifted else self.expert_rewards

    @cached_property
    def target_overlap(self) -> np.ndarray:
        """[K, K] bool: instances whose targets are both above 0 on some cell (where an obligation and a prohibition clash)."""
        positive = (self.targets[1:] > 0).astype(np.float64)
        return (positive @ positive.T) > 0

    @cached_property
    def instance_cells(self) -> np.ndarray:
        """[K, 2] float: the cell of each instance's entity (NaN for a global instance)."""
        cells = np.full((len(self.instances), 2), np.nan)
        for j, inst in enumerate(self.instances):
            if inst.entity is not None:
                cells[j] = self.entity_cells[inst.entity]
        return cells

    @cached_property
    def places(self) -> Places:
        """The entities that move and are read by static expressions, and the rows that follow them."""
        return Places(self)

    # --- the learner's view -------------------------------------------------
    @cached_property
    def context_kinds(self) -> tuple[KindLayout, ...]:
        """The kinds whose statuses (or, moving, places) the robot sees, in declaration order (the context vector's layout)."""
        tracked = {k.name for k in self.places.kinds}
        return tuple(k for k in self.kinds.values() if k.context_fields or k.name in tracked)

    @cached_property
    def status_context_size(self) -> int:
        """The context columns of statuses; after them, the moving entities' places (x, y each)."""
        return sum(k.count * len(k.context_fields) for k in self.context_kinds)

    @cached_property
    def context_size(self) -> int:
        return self.status_context_size + 2 * len(self.places.entities)

    @property
    def context_names(self) -> tuple[str, ...]:
        """Per entity, its context columns (the learners' view: one context kind)."""
        kinds = self.context_kinds
        return kinds[0].spec.context_fields if len(kinds) == 1 else ()

    @property
    def context_columns(self) -> tuple[str, ...]:
        """The name of every column of the context vector, e.g. ``guest[1].wants``."""
        statuses = tuple(f"{k.name}[{i}].{f}" for k in self.context_kinds for i in range(k.count) for f in k.spec.context_fields)
        return statuses + tuple(f"{k.name}[{i}].{f}" for k in self.places.kinds for i in range(k.count) for f in ("x", "y"))

    @cached_property
    def _activation_tables(self) -> list[np.ndarray | None]:
        """Per context kind, [n, S, E]: its declared activation inputs on every robot cell (None: on its moving places)."""
        tables = []
        tracked = {k.name for k in self.places.kinds}
        for k in self.context_kinds:
            if k.name in tracked:
                tables.append(None)
                continue
            columns = [
                np.stack([self.on_cells(self.scenario.expression("entities", k.name, "activation_inputs", name), k.name, i, unit=False)
                          for i in range(k.count)])
                for name in k.spec.activation_inputs
            ]
            shape = (k.count, self.mdp.n_states, 0)
            tables.append(np.stack(columns, axis=-1).astype(np.float32) if columns else np.zeros(shape, np.float32))
        return tables

    def activation_features(self, states: np.ndarray, contexts: np.ndarray) -> np.ndarray:
        """Per context entity: its context columns, its distance to the robot (scaled to [0, 1]) and its declared inputs."""
        states = np.asarray(states, dtype=np.int64)
        robot = self.mdp.cells[states].astype(np.float32)  # [T, 2]
        contexts = np.asarray(contexts, dtype=np.float32).reshape(len(states), -1)
        diagonal = np.hypot(self.scenario.grid.width - 1, self.scenario.grid.height - 1) or 1.0
        parts, column = [], 0
        places = self.step_places(contexts)  # [T, M, 2]
        for k, table in zip(self.context_kinds, self._activation_tables):
            width = k.count * len(k.spec.context_fields)
            status = contexts[:, column:column + width].reshape(len(states), k.count, -1)
            column += width
            if table is None:  # a moving kind: where it is now, and its place relative to the robot
                at = places[:, [self.places.position(k.offset + i) for i in range(k.count)]]  # [T, n, 2]
                gap = at.astype(np.float32) - robot[:, None, :]
                extra = self._moving_inputs(k, states, at)
                relative = gap / np.float32(diagonal)
            else:
                gap = k.cells[None, :, :].astype(np.float32) - robot[:, None, :]  # [T, n, 2]
                extra = table[:, states, :].transpose(1, 0, 2)  # [T, n, E]
                relative = np.zeros((len(states), k.count, 0), np.float32)
            distance = np.sqrt((gap**2).sum(-1)) / diagonal  # [T, n]
            parts.append(np.concatenate([status, distance[..., None], extra, relative], axis=-1).reshape(len(states), -1))
        return np.concatenate(parts, axis=1).astype(np.float32, copy=False) if parts else np.zeros((len(states), 0), np.float32)

    def step_places(self, contexts: np.ndarray) -> np.ndarray:
        """[T, M, 2]: the moving entities' places, read from the context columns after the statuses."""
        contexts = np.asarray(contexts).reshape(len(contexts), -1)
        return contexts[:, self.status_context_size:self.context_size].astype(np.float64).reshape(len(contexts), -1, 2)

    def _moving_inputs(self, k: KindLayout, states: np.ndarray, at: np.ndarray) -> np.ndarray:
        """[T, n, E]: a moving kind's declared activation inputs, each step on its entities' places then."""
        out = np.zeros((len(states), k.count, len(k.spec.activation_inputs)), np.float32)
        for e, name in enumerate(k.spec.activation_inputs):
            expr = self.scenario.expression("entities", k.name, "activation_inputs", name)
            for i in range(k.count):
                distinct, inverse = np.unique(at[:, i], axis=0, return_inverse=True)
                rows = self.places.on_places(expr, k.name, i, distinct, unit=False)  # [P, S]
                out[:, i, e] = rows[inverse.reshape(-1), states]
        return out

    @property
    def activation_size(self) -> int:
        probe = self.activation_features(np.zeros(1, np.int64), np.zeros((1, self.context_size), np.float32))
        return probe.shape[1]

    @cached_property
    def activation_blocks(self) -> tuple[ActivationBlock, ...]:
        """Per context kind, which columns of ``activation_features`` describe which entity."""
        blocks, column = [], 0
        tracked = {m.name for m in self.places.kinds}
        for k in self.context_kinds:
            # statuses, distance, inputs (and, for a moving kind, its place relative to the robot)
            width = len(k.spec.context_fields) + 1 + len(k.spec.activation_inputs) + 2 * (k.name in tracked)
            blocks.append(ActivationBlock(column, k.offset, k.count, width))
            column += k.count * width
        return tuple(blocks)

    def problem(self) -> LearningProblem:
        return LearningProblem(
            mdp=self.mdp,
            rewards=self.rewards,
            beta=self.scenario.beta,
            context_size=self.context_size,
            activation_size=self.activation_size,
            activation_features=self.activation_features,
            feature_entities=self._feature_entities,
            entity_reached=self.entity_reached,
            context_names=self.context_names,
            activation_blocks=self.activation_blocks,
            places=self._place_columns() if self.places.moving else None,
        )

    def _place_columns(self) -> PlaceColumns:
        return PlaceColumns(
            column=self.status_context_size,
            count=len(self.places.entities),
            feature_columns=tuple((c.row, c.entities[0]) for c in self.places.feature_columns),
            feature_column=self.places.feature_column,
        )

    @property
    def feature_entities(self) -> tuple[int | None, ...]:
        return self._feature_entities

    @cached_property
    def entity_reached(self) -> np.ndarray:
        """[n, S] for the (first) context kind: some norm instance bound to entity i has its full target in state s."""
        kinds = self.context_kinds
        if not kinds:
            return np.zeros((0, self.mdp.n_states), bool)
        layout = kinds[0]
        reached = np.zeros((layout.count, self.mdp.n_states), bool)
        for inst in self.instances:
            if inst.kind == layout.name:
                reached[inst.local] |= self.targets[inst.index] >= 1.0
        return reached


def _cells(sc: Scenario, name: str, spec: EntityKind, count: int, taken: set) -> np.ndarray:
    """The first ``count`` listed cells of a kind; beyond them, placed by ``beyond_listed``."""
    listed = [tuple(c) for c in spec.cells]
    if count <= len(listed):
        return np.asarray(listed[:count], dtype=np.int64).reshape(-1, 2)
    where = ("entities", name, "cells")
    if spec.beyond_listed is None:
        raise sc.error(where, f"{count} {name} entities asked for, {len(listed)} cells listed (list more, or set `beyond_listed: free`)")
    if spec.beyond_listed == "spread":
        if not listed:
            raise sc.error(where, f"{count} {name} entities asked for and no cells listed: `spread` runs from the first listed cell to the last")
        xs, ys = np.asarray(listed).T
        y = np.round(np.linspace(ys.min(), ys.max(), count)).astype(np.int64)
        x = np.where(np.arange(count) % 2 == 0, xs.min(), xs.max())
        return np.stack([x, y], axis=1)
    grid = sc.grid
    free = [(x, y) for y in range(grid.height) for x in range(grid.width) if (x, y) not in taken]
    if count - len(listed) > len(free):
        raise sc.error(("objects",) if spec.count == "N" else ("entities", name, "count"), f"{count} {name} entities asked for, but the grid has only {len(listed) + len(free)} cells "
                       f"for them (the others hold the robot's start, the goals and other entities)")
    order = np.random.default_rng(0).permutation(len(free))  # fixed: worlds are reproducible
    extra = [free[i] for i in order[: count - len(listed)]]
    taken.update(extra)
    return np.asarray(listed + extra, dtype=np.int64)
