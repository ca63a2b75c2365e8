"""The PettingZoo environment of every scenario: a robot and the entities its file declares.

One step, in order: the robot moves on the context it saw; the human agents' actions
are taken (each agent's policy chose it from the last observation); every kind's
Python behaviour runs (kind order); then every kind's rules (kind order), which may
read the robot's new cell, ``t``, the agents' actions and every entity. Context
changes only through those statuses (paper, IV-B).

Statuses live as one array per field and kind (``status[kind][field]``, [n]), and every
expression of the file is evaluated once per step for all entities of a kind
(``normsim.ontology.vector``), never once per entity.
"""
from __future__ import annotations

import weakref

from typing import Any, Callable, ClassVar

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from normsim.ontology import CompiledExpression
from normsim.ontology.entities import Bernoulli, Uniform, UniformInt
from normsim.worlds.behaviours import load_behaviour
from normsim.worlds.world import CELL, KindLayout, World

ROBOT = "robot"
_NUMPY = {"bool": np.bool_, "int": np.int64, "float": np.float64}


class NormEnv(ParallelEnv):
    """A ParallelEnv over a ``World``: agents ``robot`` and one per entity of each ``agent: true`` kind."""

    metadata: ClassVar[dict[str, Any]] = {"render_modes": ["rgb_array", "ansi", "human"], "render_fps": 6, "name": "normsim"}

    def __init__(self, world: World, render_mode: str | None = None):
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, not {render_mode!r}")
        self.metadata = {**self.metadata, "name": f"normsim_{world.scenario.name}_v0"}
        self.world = world
        self.render_mode = render_mode
        self.kinds = world.kinds
        self.agent_of: dict[str, tuple[KindLayout, int]] = {
            name: (k, i) for k in self.kinds.values() for i, name in enumerate(k.agents)
        }
        self.possible_agents = [ROBOT, *self.agent_of]
        self.agents: list[str] = []
        self.behaviours = {k.name: load_behaviour(world.scenario, k) for k in self.kinds.values() if k.spec.behaviour}
        mdp, grid = world.mdp, world.scenario.grid
        low = np.zeros(2 + world.context_size, np.float32)
        places = [grid.width - 1, grid.height - 1] * len(world.places.entities)  # moving entities' places, after the statuses
        high = np.concatenate([[grid.width - 1, grid.height - 1], np.ones(world.status_context_size), places]).astype(np.float32)
        robot_space = spaces.Dict({"observation": spaces.Box(low, high, dtype=np.float32),
                                   "action_mask": spaces.Box(0, 1, (mdp.n_actions,), dtype=np.int8)})
        self._observation_spaces = {ROBOT: robot_space, **{a: _status_space(k) for a, (k, _) in self.agent_of.items()}}
        self._action_spaces = {ROBOT: spaces.Discrete(mdp.n_actions),
                               **{a: spaces.Discrete(len(k.spec.actions)) for a, (k, _) in self.agent_of.items()}}
        self._masks = mdp.valid.astype(np.int8)
        self._cells = [(int(x), int(y)) for x, y in mdp.cells.tolist()]
        self._at_goal = world.goal.tolist()
        self._valid = mdp.valid.tolist()
        self._next = mdp.next_state.tolist()
        self._terminal = mdp.terminal.tolist()
        self._params = dict(world.scenario.params)
        self._grid = world.static_scope()["grid"]
        self._expression = world.scenario.expression  # the compiled expressions of the file, by their place in it
        self._rules = {k.name: _compiled_rules(k, self._stepping(k.name)) for k in self.kinds.values()}
        self._policies = {k.name: _compiled_policy(k, self._stepping(k.name)) for k in self.kinds.values()}
        # Per norm world (this env's, or another norm file's being audited): its switches, tabulated; keyed by the
        # world itself, held weakly, so a world that is gone can neither be kept alive nor be mistaken for a new one.
        self._switch_expressions: weakref.WeakKeyDictionary[World, list] = weakref.WeakKeyDictionary()
        self._agent_kinds = [k for k in self.kinds.values() if k.spec.agent]
        self._action_names = {k.name: np.asarray(k.spec.actions) for k in self._agent_kinds}
        self._action_counts = {k.name: len(k.spec.actions) for k in self._agent_kinds}
        self._horizon, self._domain_reward = world.scenario.horizon, world.domain_reward_list
        self._objects = world.scenario.objects
        self._kind_forms = [(k.name, k.spec.single) for k in self.kinds.values()]  # how each kind shows in scopes
        self._with_distance = {k.name for k in self.kinds.values() if _reads_distance(k.name, world)}
        self.np_random = np.random.default_rng()
        self._policy_random: dict[str, np.random.Generator] = {}
        self.t = 0
        self.state_index = mdp.start
        self.trajectory: list[int] = []
        self.status: dict[str, dict[str, np.ndarray]] = {}
        self.actions_taken: dict[str, np.ndarray] = {}
        self._scripted: dict[str, np.ndarray] = {}
        self._scopes: dict[str | None, dict[str, Any]] = {}
        # This step's switches per world: id -> (world, switches); the world held, so its id cannot be reused meanwhile.
        self._switches: dict[int, tuple[World, list[tuple[np.ndarray, np.ndarray]]]] = {}
        # The robot policy's weights over the expert's reward rows, for the pictures; whoever acts for the robot
        # (the expert, a person's session) may set it each step; None draws the domain reward.
        self.reward_weights: np.ndarray | None = None

    # --- PettingZoo API -----------------------------------------------------
    def observation_space(self, agent: str) -> spaces.Space:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space:
        return self._action_spaces[agent]

    @property
    def robot_cell(self) -> tuple[int, int]:
        return self._cells[self.state_index]

    def reset(self, seed: int | None = None, options: dict | None = None):
        if seed is not None:
            self.np_random = np.random.default_rng(seed)
        # Scripted policies draw from generators of their own, so that replacing one never changes the dynamics.
        streams = np.random.SeedSequence(int(self.np_random.integers(2**63))).spawn(len(self.kinds))
        self._policy_random = {name: np.random.default_rng(s) for name, s in zip(self.kinds, streams)}
        self.agents = list(self.possible_agents)
        self.t = 0
        self.state_index = self.world.mdp.start
        self.trajectory = [self.state_index]
        self.status = {}
        self.actions_taken = {}
        self._changed()
        for layout in self.kinds.values():
            self.status[layout.name] = self._initial_status(layout)
            self._changed()
        return self._observations(), {agent: {} for agent in self.agents}

    def step(self, actions: dict[str, Any]):
        action = int(actions[ROBOT])
        if not 0 <= action < len(self._valid[self.state_index]):
            raise ValueError(f"robot action {action} is outside the action space")
        # A masked move (off the grid, across a lane) leaves the robot where it is, as a wall
        # does in a grid world: any sample of the action space is a legal step (PettingZoo's seed test).
        masked = not self._valid[self.state_index][action]
        if not masked:
            self.state_index = self._next[self.state_index][action]
        self.trajectory.append(self.state_index)
        reward = self._domain_reward[self.state_index]
        self.actions_taken = self._human_actions(actions)
        self._changed()
        for name, behaviour in self.behaviours.items():
            behaviour(self, name, self.actions_taken.get(name))
            self._changed()
        for layout in self.kinds.values():
            self._apply_rules(layout)
        self.t += 1
        self._changed()
        done = self._terminal[self.state_index]
        truncated = self.t >= self._horizon and not done
        agents = self.agents
        observations = self._observations()
        rewards = {agent: 0.0 for agent in agents}
        rewards[ROBOT] = reward
        terminations = {agent: done for agent in agents}
        truncations = {agent: truncated for agent in agents}
        infos: dict[str, dict] = {agent: {} for agent in agents}
        if masked:
            infos[ROBOT]["masked_action"] = self.world.mdp.action_names[action]
        if done or truncated:
            self.agents = []
        if self.render_mode == "human":
            print(self.render_ansi())
        return observations, rewards, terminations, truncations, infos

    def _human_actions(self, actions: dict[str, Any]) -> dict[str, np.ndarray]:
        """Per agent kind, each entity's action index this step (an agent that gave none takes its first action)."""
        taken = {}
        get = actions.get
        for layout in self._agent_kinds:
            names, n_actions = layout.agents, self._action_counts[layout.name]
            codes = [int(get(agent, 0)) for agent in names]
            if codes and (min(codes) < 0 or max(codes) >= n_actions):
                agent, code = next((a, c) for a, c in zip(names, codes) if not 0 <= c < n_actions)
                raise ValueError(f"{agent} action {code} is outside its action space (0..{n_actions - 1})")
            taken[layout.name] = np.array(codes, dtype=np.int64)
        return taken

    def _observations(self) -> dict[str, Any]:
        x, y = self.robot_cell
        robot = np.empty(2 + self.world.context_size, np.float32)
        robot[0], robot[1] = x, y
        robot[2:] = self.context()
        obs: dict[str, Any] = {ROBOT: {"observation": robot, "action_mask": self._masks[self.state_index].copy()}}
        for layout in self._agent_kinds:
            fields, rows = self.status[layout.name], np.empty((layout.count, len(layout.status_names)), np.float32)
            for column, name in enumerate(layout.status_names):
                rows[:, column] = fields[name]
            obs.update(zip(layout.agents, rows))
        return obs

    def context(self) -> np.ndarray:
        """The robot's context vector, [C] float32: every context field of every entity, kind by kind."""
        parts = []
        for layout in self.world.context_kinds:
            fields = self.status[layout.name]
            columns = [fields[name] if bounds is None else np.clip((fields[name] - bounds[0]) / (bounds[1] - bounds[0]), 0.0, 1.0)
                       for name, bounds in zip(layout.context_fields, layout.context_ranges)]
            if columns:
                parts.append(columns[0] if len(columns) == 1 else np.column_stack(columns).ravel())
        if self.world.places.moving:
            parts.append(self.world.places.now(self).ravel())
        if not parts:
            return np.zeros(0, np.float32)
        return (parts[0] if len(parts) == 1 else np.concatenate(parts)).astype(np.float32)

    # --- statuses -------------------------------------------------------------
    def _initial_status(self, layout: KindLayout) -> dict[str, np.ndarray]:
        n = layout.count
        fields = {"x": layout.cells[:, 0].copy(), "y": layout.cells[:, 1].copy(), "index": np.arange(n, dtype=np.int64)}
        for name, spec in layout.spec.status.items():  # fields after the one being set hold their default
            fields.setdefault(name, np.full(n, spec.default, dtype=_NUMPY[spec.type]))
        self.status[layout.name] = fields
        for name, spec in layout.spec.status.items():
            dtype, initial = _NUMPY[spec.type], spec.initial
            at = ("entities", layout.name, "status", name, "initial")
            if initial is None:
                value = fields[name]
            elif isinstance(initial, str):
                self._changed()
                value = self._expression(*at)(self.scope(layout.name), rows=n)
            elif isinstance(initial, (UniformInt, Uniform, Bernoulli)):
                value = self._draw(initial, at, n)
            else:
                value = np.full(n, initial)
            fields[name] = np.asarray(value, dtype=dtype).reshape(n)
        return fields

    def _draw(self, draw: UniformInt | Uniform | Bernoulli, at: tuple, n: int) -> np.ndarray:
        names = self.world.static_scope()

        def bound(key: tuple, value: Any) -> Any:
            return self._expression(*at, *key)(names) if isinstance(value, str) else value

        if isinstance(draw, Bernoulli):
            return self.np_random.random(n) < bound(("bernoulli",), draw.bernoulli)
        if isinstance(draw, UniformInt):
            low, high = (int(bound(("uniform_int", i), v)) for i, v in enumerate(draw.uniform_int))
            return self.np_random.integers(low, max(low, high), size=n, endpoint=True)  # (high may be 2**63 - 1)
        low, high = (float(bound(("uniform", i), v)) for i, v in enumerate(draw.uniform))
        return self.np_random.uniform(low, max(low, high), size=n)

    def _apply_rules(self, layout: KindLayout) -> None:
        """The kind's rules in order; each sees what the rules before it set."""
        n, fields = layout.count, self.status[layout.name]
        for when, probability, sets in self._rules[layout.name]:
            scope = self.scope(layout.name)
            mask = None if when is None else when(scope, rows=n)  # None: everywhere
            if probability is not None:  # drawn for every entity, so that the stream does not depend on `when`
                drawn = self.np_random.random(n) < _probability(probability, scope, n)
                mask = drawn if mask is None else mask & drawn
            if mask is not None and not np.count_nonzero(mask):  # (far cheaper than .any() on a few rows)
                continue
            new = [(name, expr(scope, rows=n) if expr is not None else value, expr) for name, expr, value in sets]
            for name, value, expr in new:
                old = fields[name]
                if mask is not None:
                    value = _where(mask, value, old)
                elif not isinstance(value, np.ndarray):  # a constant, everywhere
                    value = np.full(n, value)
                fields[name] = value.astype(old.dtype, copy=False)
                if name in ("x", "y") and expr is not None:  # (constants are checked when the scenario loads)
                    self._on_grid(name, fields[name], expr)
            self._changed(layout.name)

    def _on_grid(self, axis: str, values: np.ndarray, expr: CompiledExpression) -> None:
        """A moving entity stays on the grid: a rule that moves one off it is an error at the rule."""
        grid = self.world.scenario.grid
        size = grid.width if axis == "x" else grid.height
        off = np.flatnonzero((values < 0) | (values >= size))
        if len(off):
            raise expr.error(f"moves entity {off[0]} to {axis} = {values[off[0]]}, off the {grid.width} x {grid.height} grid")

    def scripted_action(self, agent: str) -> int:
        """The action the kind's scripted policy picks for ``agent`` now (all entities of a kind in one evaluation)."""
        layout, i = self.agent_of[agent]
        if layout.name not in self._scripted:
            self._scripted[layout.name] = self._policy(layout)
        return int(self._scripted[layout.name][i])

    def _policy(self, layout: KindLayout) -> np.ndarray:
        n, rng = layout.count, self._policy_random[layout.name]
        scope = self.scope(layout.name)
        chosen = np.full(n, -1, np.int64)
        for when, probability, codes in self._policies[layout.name]:
            holds = chosen < 0 if when is None else when(scope, rows=n) & (chosen < 0)
            if probability is not None:  # drawn for every entity, so that the stream does not depend on `when`
                holds &= rng.random(n) < _probability(probability, scope, n)
            pick = codes[rng.integers(len(codes), size=n)] if len(codes) > 1 else codes[0]
            chosen = np.where(holds, pick, chosen)
            if not np.count_nonzero(chosen < 0):
                break
        return chosen

    def _changed(self, kind: str | None = None) -> None:
        """Statuses (of ``kind``, or the robot and the step) changed: what was computed from them is stale.

        A kind's scope holds its status arrays by reference, so a rule's update shows through it;
        only a single entity (scalars) or a kind whose scope carries ``distance`` is rebuilt.
        """
        self._scripted = {}
        self._switches = {}
        if kind is None or self.kinds[kind].spec.single:
            self._scopes = {}
        elif kind in self._with_distance:
            self._scopes.pop(kind, None)

    def norm_switches(self, world: World | None = None) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per norm of ``world`` (this env's by default; another norm file's to audit): where its
        activation and its deactivation hold now, [instances] each.

        Evaluated once per step for all entities of the norm's kind, and shared by every monitor.
        """
        world = self.world if world is None else world
        cached = self._switches.get(id(world))
        if cached is not None:
            return cached[1]
        expressions = self._switch_expressions.get(world)
        if expressions is None:  # tables from this env's world: its scopes are evaluated
            expressions = self._switch_expressions[world] = [
                (block, kind, self.world.tabulated(on, kind), self.world.tabulated(off, kind))
                for block, kind, on, off in world.norm_switches]
        switches = []
        for block, kind, activation, deactivation in expressions:
            scope, rows = self.scope(kind), block.stop - block.start
            on = np.asarray(activation(scope, rows=rows), bool).reshape(rows)
            off = np.asarray(deactivation(scope, rows=rows), bool).reshape(rows)
            switches.append((on, off))
        self._switches[id(world)] = (world, switches)
        return switches

    def scope(self, kind: str | None) -> dict[str, Any]:
        """The names every expression sees now, with ``self`` bound to all entities of ``kind`` (arrays of [n])."""
        scope = self._scopes.get(kind)
        if scope is not None:
            return scope
        if None not in self._scopes:
            x, y = self.robot_cell
            base: dict[str, Any] = {"robot": {"x": x, "y": y, "at_goal": self._at_goal[self.state_index]},
                                    "t": self.t, "N": self._objects, "params": self._params, "grid": self._grid,
                                    CELL: self.state_index}
            for name, single in self._kind_forms:
                fields = self.status.get(name)
                if fields is not None:
                    base[name] = {f: v[0] for f, v in fields.items()} if single else fields
            self._scopes[None] = base
        scope = self._scopes[None]
        if kind is not None:
            fields = self.status[kind]
            if kind in self._with_distance:
                x, y = self.robot_cell
                fields = {**fields, "distance": np.hypot(fields["x"] - x, fields["y"] - y)}
            scope = {**scope, "self": fields}
            taken = self.actions_taken.get(kind)
            if taken is not None:
                scope["action"] = self._action_names[kind][taken]
            self._scopes[kind] = scope
        return scope

    def _stepping(self, kind: str) -> ExpressionAt:
        """The file's expressions at their places, as evaluated every step with ``self`` bound to ``kind``."""
        return lambda *at: self.world.tabulated(self._expression(*at), kind)

    # --- rendering ----------------------------------------------------------
    def render(self):
        if self.render_mode is None:
            return None
        if self.render_mode == "rgb_array":
            return self.render_rgb()
        text = self.render_ansi()
        if self.render_mode == "human":
            print(text)
            return None
        return text

    def markers(self) -> list[tuple[float, float, str, str, str | None]]:
        """Every entity as (x, y, label, status, colour): status by the kind's ``display`` rules."""
        out = []
        for layout in self.kinds.values():
            fields, spec, n = self.status[layout.name], layout.spec, layout.count
            status = np.full(n, layout.name, dtype=object)
            color = np.full(n, None, dtype=object)
            free = np.ones(n, bool)
            for index, show in enumerate(spec.display):
                when = self._expression("entities", layout.name, "display", index, "when")
                holds = np.asarray(when(self.scope(layout.name), rows=n), bool) & free
                status[holds], color[holds] = show.status, show.color
                free &= ~holds
            for i in range(n):
                label = layout.name if spec.single else f"{layout.name[0]}{i}"
                out.append((float(fields["x"][i]), float(fields["y"][i]), label, str(status[i]), color[i]))
        return out

    def active_reward_map(self) -> np.ndarray | None:
        """[width, height] reward of the robot's current mixture, if an expert is attached."""
        weights = self.reward_weights
        table = self.world.expert_reward_table  # the expert's rows, lifted prohibitions included
        if self.world.places.moving and self.status:  # the rows that follow people, where they are in this frame
            table = self.world.places.expert_table(self.world.places.now(self))
        if weights is None:
            weights = np.zeros(len(table))
            weights[0] = 1.0
        rewards = weights @ table  # [S]
        grid = self.world.scenario.grid
        return rewards.reshape(grid.height, grid.width).T

    def render_rgb(self) -> np.ndarray:
        from normsim.viz import Human, render_frame  # matplotlib only when pictures are asked for

        grid = self.world.scenario.grid
        humans = [Human(x, y, label, status, color) for x, y, label, status, color in self.markers()]
        return render_frame(
            grid.width,
            grid.height,
            self.active_reward_map(),
            self.robot_cell,
            self.world.mdp.cells[np.asarray(self.trajectory)],
            humans,
            self.world.scenario.domain.goal,
            title=f"{self.world.scenario.name}  t={self.t}",
        )

    def render_ansi(self) -> str:
        grid = self.world.scenario.grid
        rows = [["." for _ in range(grid.width)] for _ in range(grid.height)]
        for gx, gy in self.world.scenario.domain.goal:
            rows[gy][gx] = "G"
        for mx, my, _, status, _ in self.markers():
            x, y = int(round(mx)), int(round(my))
            if 0 <= x < grid.width and 0 <= y < grid.height:
                rows[y][x] = status[0].upper() if status else "H"
        x, y = self.robot_cell
        rows[y][x] = "R"
        return "\n".join("".join(row) for row in reversed(rows)) + f"\nt={self.t}"

    def close(self) -> None:
        pass


def _status_space(layout: KindLayout) -> spaces.Box:
    """A human agent observes its own statuses, in declaration order."""
    low, high = [], []
    for spec in layout.spec.status.values():
        bounds = (0.0, 1.0) if spec.type == "bool" else spec.range or (-np.inf, np.inf)
        low.append(bounds[0])
        high.append(bounds[1])
    return spaces.Box(np.array(low, np.float32), np.array(high, np.float32), dtype=np.float32)


def _where(mask: np.ndarray, value: Any, old: np.ndarray) -> np.ndarray:
    """``value`` where ``mask`` holds, else ``old`` (a constant bool as one logical operation)."""
    if value is True:
        return old | mask
    if value is False:
        return old & ~mask
    return np.where(mask, value, old)


def _probability(probability: CompiledExpression | float, scope: dict[str, Any], rows: int) -> Any:
    if not isinstance(probability, CompiledExpression):
        return probability
    value = probability(scope, rows=rows)
    bad = ~((value >= 0.0) & (value <= 1.0))  # NaN too
    if bad.any():
        raise probability.error(f"gives {np.asarray(value).reshape(-1)[np.flatnonzero(bad)[0]]}: a probability must lie in [0, 1]")
    return value


ExpressionAt = Callable[..., CompiledExpression]  # ``Scenario.expression``: a compiled expression by its place


def _condition(line: Any, at: tuple, expression: ExpressionAt) -> tuple[Any, Any]:
    """A rule's or a policy line's ``when`` (None: every entity) and probability (None when 1, a number, or an expression)."""
    when = None if line.when.strip() == "true" else expression(*at, "when")
    probability = None if line.probability == 1.0 else (
        expression(*at, "probability") if isinstance(line.probability, str) else float(line.probability))
    return when, probability


def _compiled_rules(layout: KindLayout, expression: ExpressionAt) -> list[tuple[Any, Any, list[tuple[str, Any, Any]]]]:
    """Per rule: its condition (``_condition``) and per field it sets, (field, expression, None), or
    (field, None, value) for a constant (``served: true`` is never evaluated)."""
    rules = []
    for index, rule in enumerate(layout.spec.rules):
        at = ("entities", layout.name, "rules", index)
        sets = [(name, expression(*at, "set", name)) for name in rule.set]
        sets = [(name, None, expr({})) if expr.vector.constant else (name, expr, None) for name, expr in sets]
        rules.append((*_condition(rule, at, expression), sets))
    return rules


def _compiled_policy(layout: KindLayout, expression: ExpressionAt) -> list[tuple[Any, Any, np.ndarray]]:
    """Per policy line: its condition (``_condition``) and the action indices it picks from."""
    spec = layout.spec
    return [(*_condition(line, ("entities", layout.name, "policy", index), expression),
             np.array([spec.actions.index(a) for a in line.choices])) for index, line in enumerate(spec.policy)]


def _reads_distance(kind: str, world: World) -> bool:
    """Whether any expression that binds ``self`` to this kind reads ``self.distance`` (else it is never computed)."""
    norms = [world.norm_set.compiled(n, field) for n, norm in enumerate(world.norm_set.norms) if norm.for_each == kind
             for field in ("activation", "deactivation")]
    declared = [expr for path, expr in world.scenario.expressions.items() if path[:2] == ("entities", kind)]
    return any(expr.vector is not None and ("self", "distance") in expr.vector.fields for expr in norms + declared)


class ScriptedPolicy:
    """The policy a kind's file declares for one agent (``reset(env, agent, rng)``, then ``act(observation)``)."""

    def reset(self, env: NormEnv, agent: str, rng: np.random.Generator) -> None:
        self.env, self.agent = env.unwrapped, agent

    def act(self, observation: Any) -> int:
        return self.env.scripted_action(self.agent)
