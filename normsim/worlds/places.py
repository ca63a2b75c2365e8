"""Places that change: the rows of a world that follow an entity who moves.

An entity kind that declares ``x``/``y`` moves, and every static expression that binds ``self``
to it and reads ``self.x`` or ``self.y`` (a norm's ``applies`` and ``target``, a reward feature
``for_each`` it, an activation input) is evaluated on the entity's *current* place, never on
the cell it started on. What is fixed per robot cell stays tabulated once (``World.targets``,
``mdp.features``); a row that reads a moving place is looked up per place from a bounded cache
here (one [S] row per (expression, entity, place)), so a walk over a few cells costs a few rows.

Who reads it: the norm monitor (each step's arrival judged on the places after the step),
the expert (the Q of a moving instance's row re-planned per place, model-predictive control),
the env's pictures (the reward map of the frame's places) and the learners (the places of a
demonstration step are context columns, ``World.context_columns`` ``pedestrian[0].x``).

Nothing here imports ``World``: it is handed one.
"""
from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

PLACE_FIELDS = (("self", "x"), ("self", "y"))
# The cache holds at most this many bytes of rows (targets, features) and of planned Q tables.
CACHE_BYTES = 64 * 2**20


def reads_place(expr: Any) -> bool:
    """Whether a compiled expression reads ``self.x`` or ``self.y``."""
    vector = getattr(expr, "vector", None)
    return vector is not None and any(f in vector.fields for f in PLACE_FIELDS)


def reads_index(expr: Any) -> bool:
    vector = getattr(expr, "vector", None)
    return vector is not None and ("self", "index") in vector.fields


@dataclass(frozen=True)
class PlaceRow:
    """A row of a world's table that depends on moving entities' places: how to compute it at given places."""

    row: int  # its index in the table it belongs to (``expert_reward_table``, ``targets`` or ``features``' columns)
    entities: tuple[int, ...]  # the moving entities (positions in ``Places.entities``) whose places it reads


class Places:
    """Which entities move and are read by static expressions, and their rows at any place."""

    def __init__(self, world: Any):
        self.world = world
        kinds = []
        for layout in world.kinds.values():
            if layout.spec.moves and any(reads_place(e) for e in self._static_expressions(layout.name)):
                kinds.append(layout)
        self.kinds = tuple(kinds)  # the tracked kinds, in declaration order
        self.entities = tuple(e for k in self.kinds for e in range(k.offset, k.offset + k.count))  # global rows [M]
        self._position = {e: m for m, e in enumerate(self.entities)}
        self.moving = bool(self.entities)  # whether any row follows a moving entity (else the static fast path)
        self._cache: dict[tuple, np.ndarray] = {}
        self._cache_bytes = 0
        self._last_targets: tuple[bytes, np.ndarray] | None = None  # the monitor and the expert ask for one step's twice

    def _static_expressions(self, kind: str) -> list[Any]:
        w, ns = self.world, self.world.norm_set
        found = [ns.compiled(n, f) for n, norm in enumerate(ns.norms) if norm.for_each == kind for f in ("applies", "target")]
        found += [w.scenario.compiled_feature(i) for i, f in enumerate(w.scenario.reward_features) if f.for_each == kind]
        found += [w.scenario.expression("entities", kind, "activation_inputs", name)
                  for name in w.kinds[kind].spec.activation_inputs]
        return found

    def position(self, entity: int | None) -> int | None:
        """The entity's position among the tracked ones (None: it does not move, or is read nowhere)."""
        return None if entity is None else self._position.get(entity)

    # --- the places now -----------------------------------------------------------------
    def now(self, env: Any) -> np.ndarray:
        """[M, 2] float64: the tracked entities' places in ``env`` now."""
        if not self.kinds:
            return np.zeros((0, 2))
        status = env.unwrapped.status
        parts = [np.stack([status[k.name]["x"], status[k.name]["y"]], axis=1) for k in self.kinds]
        places = np.concatenate(parts).astype(np.float64)
        self.check_inside(places)
        return places

    def check_inside(self, places: np.ndarray) -> None:
        """A tracked entity off the grid has no row to read: said, with the entity, rather than judged wrongly."""
        grid = self.world.scenario.grid
        off = ~((places[:, 0] >= 0) & (places[:, 0] <= grid.width - 1) & (places[:, 1] >= 0) & (places[:, 1] <= grid.height - 1))
        if off.any():
            m = int(np.flatnonzero(off)[0])
            kind, local = self.entity_name(m)
            raise self.world.scenario.error(("entities", kind, "rules"), f"{kind} {local} moved to ({places[m, 0]:g}, {places[m, 1]:g}), "
                                            f"off the {grid.width} x {grid.height} grid: its rules must keep x in 0..{grid.width - 1} "
                                            f"and y in 0..{grid.height - 1}")

    def entity_name(self, m: int) -> tuple[str, int]:
        e = self.entities[m]
        layout = next(k for k in self.kinds if k.offset <= e < k.offset + k.count)
        return layout.name, e - layout.offset

    # --- rows per place -----------------------------------------------------------------
    @cached_property
    def target_rows(self) -> tuple[PlaceRow, ...]:
        """The rows of ``World.targets`` (1..K) that follow a moving entity."""
        ns, rows = self.world.norm_set, []
        for inst in self.world.instances:
            n = ns.index_of(inst.norm.id)
            m = self.position(inst.entity)
            if m is not None and (reads_place(ns.compiled(n, "applies")) or reads_place(ns.compiled(n, "target"))):
                rows.append(PlaceRow(inst.index, (m,)))
        return tuple(rows)

    @cached_property
    def expert_rows(self) -> tuple[PlaceRow, ...]:
        """The rows of ``World.expert_reward_table`` that follow a moving entity (lifted rows: both instances')."""
        by_target = {r.row: r.entities for r in self.target_rows}
        rows = [PlaceRow(r.row, r.entities) for r in self.target_rows]
        K = len(self.world.instances)
        for pair, (j, m) in enumerate(self.world.lift_pairs):
            entities = tuple(sorted(set(by_target.get(1 + j, ()) + by_target.get(1 + m, ()))))
            if entities:
                rows.append(PlaceRow(1 + K + pair, entities))
        return tuple(rows)

    @cached_property
    def feature_columns(self) -> tuple[PlaceRow, ...]:
        """The columns of ``mdp.features`` that follow a moving entity (``row`` is the column)."""
        columns, d = [], 0
        for i, feature in enumerate(self.world.scenario.reward_features):
            expr = self.world.scenario.compiled_feature(i)
            if feature.for_each is None:
                d += 1
                continue
            layout = self.world.kinds[feature.for_each]
            for local in range(layout.count):
                m = self.position(layout.offset + local)
                if m is not None and reads_place(expr):
                    columns.append(PlaceRow(d, (m,)))
                d += 1
        return tuple(columns)

    def _remember(self, key: tuple, value: np.ndarray) -> np.ndarray:
        if self._cache_bytes + value.nbytes > CACHE_BYTES:  # bounded: start again (places seen again are re-computed)
            self._cache.clear()
            self._cache_bytes = 0
        self._cache[key] = value
        self._cache_bytes += value.nbytes
        return value

    def on_places(self, expr: Any, kind: str, local: int, places: np.ndarray, unit: bool = True) -> np.ndarray:
        """[P, S]: a static expression with ``self`` the entity ``local`` of ``kind`` standing at each of ``places`` [P, 2]."""
        w = self.world
        cells, goal = w.mdp.cells, w.goal
        names = {**w.static_scope(), "robot": {"x": cells[None, :, 0], "y": cells[None, :, 1], "at_goal": goal[None, :]}}
        x, y = places[:, 0][:, None], places[:, 1][:, None]
        if w.kinds[kind].spec.status.get("x", None) is None or w.kinds[kind].spec.status["x"].type == "int":
            x, y = x.astype(np.int64), y.astype(np.int64)
        names["self"] = {"x": x, "y": y, "index": int(local)}
        with np.errstate(all="ignore"):
            values = np.broadcast_to(np.asarray(expr(names, rows=None), dtype=float), (len(places), len(cells)))
        if unit:
            bad = np.argwhere(~((values >= 0.0) & (values <= 1.0)))
            if len(bad):
                p, s = bad[0]
                raise expr.error(f"must give a boolean or a number in [0, 1], gave {values[p, s]:g} at robot cell "
                                 f"{tuple(int(v) for v in cells[s])} with {kind} {local} at ({places[p, 0]:g}, {places[p, 1]:g})")
        return np.ascontiguousarray(values)

    @cached_property
    def instance_positions(self) -> tuple[np.ndarray, np.ndarray]:
        """(the instances bound to a tracked entity, that entity's position among the tracked ones)."""
        pairs = [(j, self.position(inst.entity)) for j, inst in enumerate(self.world.instances) if self.position(inst.entity) is not None]
        return np.array([j for j, _ in pairs], np.int64), np.array([m for _, m in pairs], np.int64)

    @cached_property
    def _row_expressions(self) -> dict[int, tuple[Any, Any, int, int]]:
        """Per instance j with a moving row: its applies, its target, its norm and the local index its rows key on."""
        ns, out = self.world.norm_set, {}
        for r in self.target_rows:
            inst = self.world.instances[r.row - 1]
            n = ns.index_of(inst.norm.id)
            applies, target = ns.compiled(n, "applies"), ns.compiled(n, "target")
            out[r.row - 1] = (applies, target, n, inst.local if reads_index(applies) or reads_index(target) else -1)
        return out

    def _norm_row(self, j: int, place: np.ndarray) -> np.ndarray:
        """[S] applies * target of instance j (0-based) with its entity at ``place``."""
        inst = self.world.instances[j]
        applies, target, n, local = self._row_expressions[j]
        key = ("target", n, local, float(place[0]), float(place[1]))
        row = self._cache.get(key)
        if row is None:
            at = place[None, :]
            row = self._remember(key, (self.on_places(applies, inst.kind, inst.local, at) * self.on_places(target, inst.kind, inst.local, at))[0])
        return row

    def targets(self, places: np.ndarray) -> np.ndarray:
        """[K + 1, S]: ``World.targets`` with every moving instance's row on ``places``."""
        table = self.world.targets
        if not self.target_rows:
            return table
        stamp = places.tobytes()
        if self._last_targets is not None and self._last_targets[0] == stamp:
            return self._last_targets[1]
        table = table.copy()
        for r in self.target_rows:
            table[r.row] = self._norm_row(r.row - 1, places[r.entities[0]])
        table.flags.writeable = False  # shared by the callers of one step
        self._last_targets = (stamp, table)
        return table

    def expert_row(self, row: int, places: np.ndarray, targets: np.ndarray | None = None) -> np.ndarray:
        """[S]: row ``row`` of ``World.expert_reward_table`` on ``places``."""
        w = self.world
        K = len(w.instances)
        targets = self.targets(places) if targets is None else targets
        if row <= K:
            inst = w.instances[row - 1]
            return inst.norm.sign * inst.norm.sanction * targets[row]
        j, m = w.lift_pairs[row - 1 - K]
        inst = w.instances[j]
        return inst.norm.sign * inst.norm.sanction * targets[1 + j] * (1.0 - targets[1 + m])

    def expert_table(self, places: np.ndarray) -> np.ndarray:
        """[K + 1 + L, S]: ``World.expert_reward_table`` on ``places``."""
        table = self.world.expert_reward_table
        if not self.expert_rows:
            return table
        table, targets = table.copy(), self.targets(places)
        for r in self.expert_rows:
            table[r.row] = self.expert_row(r.row, places, targets)
        return table

    def place_key(self, row: PlaceRow, places: np.ndarray) -> tuple:
        return (row.row,) + tuple(float(v) for m in row.entities for v in places[m])

    def expert_q(self, rows: list[PlaceRow], places: np.ndarray, solve, ahead: np.ndarray | None = None) -> list[np.ndarray]:
        """[S, A] soft Q of each expert row on ``places``, planned once per place (``solve(R[n, S]) -> Q[n, S, A]``).

        ``ahead`` [M, 2]: where the entities are expected after the step; a row's target is then the larger of
        its targets on the two (the robot keeps off both the cell a person is on and the one it steps to).
        """
        keys = [("q",) + self.place_key(r, places) + (() if ahead is None else self.place_key(r, ahead)[1:]) for r in rows]
        missing = [i for i, key in enumerate(keys) if key not in self._cache]
        if missing:
            targets = self.targets(places)
            if ahead is not None:
                targets = np.maximum(targets, self.targets(ahead))
            solved = solve(np.stack([self.expert_row(rows[i].row, places, targets) for i in missing]))
            for i, q in zip(missing, solved):
                self._remember(keys[i], np.ascontiguousarray(q))
        return [self._cache[key] for key in keys]

    def feature_column(self, column: int, place: np.ndarray) -> np.ndarray:
        """[S] reward feature ``column`` (a moving entity's) with its entity at ``place``."""
        key = ("feature", column, float(place[0]), float(place[1]))
        value = self._cache.get(key)
        if value is None:
            index, local = self._feature_origin(column)
            feature = self.world.scenario.reward_features[index]
            value = self._remember(key, self.on_places(self.world.scenario.compiled_feature(index), feature.for_each, local, place[None, :])[0])
        return value

    def _feature_origin(self, column: int) -> tuple[int, int]:
        d = 0
        for i, feature in enumerate(self.world.scenario.reward_features):
            count = 1 if feature.for_each is None else self.world.kinds[feature.for_each].count
            if column < d + count:
                return i, column - d
            d += count
        raise IndexError(column)

    def features(self, places: np.ndarray) -> np.ndarray:
        """[S, D]: ``mdp.features`` on ``places``."""
        phi = self.world.mdp.features
        if not self.feature_columns:
            return phi
        phi = phi.copy()
        for c in self.feature_columns:
            phi[:, c.row] = self.feature_column(c.row, places[c.entities[0]])
        return phi

    def check_every_place(self, limit: int = 4_000_000) -> None:
        """Every moving row on every grid cell as the entity's place (as ``validate`` checks static rows on every cell)."""
        w = self.world
        cells = w.mdp.cells.astype(np.float64)
        if len(cells) ** 2 > limit:  # a large grid: every place along one row and one column of the grid
            grid = w.scenario.grid
            cells = np.array([(x, 0) for x in range(grid.width)] + [(0, y) for y in range(grid.height)], np.float64)
        ns = w.norm_set
        for r in self.target_rows:
            inst = w.instances[r.row - 1]
            n = ns.index_of(inst.norm.id)
            for field in ("applies", "target"):
                self.on_places(ns.compiled(n, field), inst.kind, inst.local, cells)
        for c in self.feature_columns:
            index, local = self._feature_origin(c.row)
            self.on_places(w.scenario.compiled_feature(index), w.scenario.reward_features[index].for_each, local, cells)
