"""The robot as a single-agent ``gymnasium.Env``: the humans scripted inside, for deep-RL libraries.

``RobotEnv(scenario, objects=N)`` wraps the scenario's PettingZoo ``NormEnv``: each ``step(action)``
moves the robot and lets every human agent take its kind's scripted action, as ``rollout`` does.
Importing this module registers one id per shipped scenario (``normsim/CocktailParty-v0``,
``normsim/HospitalWard-v0``, ``normsim/Marathon-v0``)::

    import gymnasium, normsim.gym
    env = gymnasium.make("normsim/CocktailParty-v0", objects=5)
    # or, without the import: gymnasium.make("normsim.gym:normsim/CocktailParty-v0", objects=5)

Spaces
------
- ``observation_space``: ``Box(float32, [2 + C])`` = ``[x, y, context...]``, the robot's cell then its
  context vector (every context field of every entity, kind by kind, each in [0, 1]) -- the
  ``"observation"`` entry of the PettingZoo robot's observation, without its action mask.
- ``action_space``: ``Discrete(A)``, the scenario's ``actions`` in file order. A move the grid does
  not allow (off the grid, across a lane) leaves the robot where it is; ``action_masks()`` (the form
  sb3-contrib's MaskablePPO reads) and ``info["action_mask"]`` say which moves are allowed.
- reward: the scenario's domain reward (``domain:`` in the scenario file) of the cell the robot
  reaches; ``LearnedReward(env, model_folder)`` replaces it by a trained model's learned reward.
- ``terminated``: the robot reached a terminal goal cell; ``truncated``: the scenario's ``horizon``.
- ``info``: ``state`` (the robot's cell index), ``context`` (the context vector the next action is
  taken on), ``action_mask`` and ``domain_reward``; ``masked_action`` when the move was not allowed.
- for networks: ``CellOneHot(env)`` turns ``[x, y, ...]`` into a one-hot of the cell,
  ``CellThermometer(env)`` into a thermometer code of each coordinate (the context kept as it is);
  ``EntityOffsets(env)`` appends where every entity lies from the robot.

``reset(seed=s)`` plays the same episode (the same guests' wishes and human plans) as
``rollout(world, seed=...)``'s episode whose seed is ``s``, so policies can be compared episode by episode.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from normsim.worlds import ROBOT, NormEnv, World, make_env, make_world

NAMESPACE = "normsim"
VERSION = 0
_CACHE_LIMIT = 2_000  # contexts whose activations are remembered (a context is a few 0/1 fields)
FORMS = ("reward", "advantage")  # what LearnedReward pays: the learned reward of the cell reached, or the model's advantage


class RobotEnv(gymnasium.Env):
    """One scenario's robot as a gymnasium Env; every human agent follows its kind's scripted policy."""

    metadata = {"render_modes": ["rgb_array", "ansi"], "render_fps": NormEnv.metadata["render_fps"]}

    def __init__(self, scenario: str | World = "cocktail_party", objects: int | None = None,
                 render_mode: str | None = None, overrides: dict[str, Any] | None = None) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']}, not {render_mode!r}")
        settings = {**(overrides or {}), **({} if objects is None else {"objects": int(objects)})}
        if isinstance(scenario, World):
            world = make_world(scenario.scenario, **settings) if settings else scenario
        else:
            world = make_world(scenario, **settings)
        self.world = world
        self.render_mode = render_mode
        self.normenv: NormEnv = make_env(world, render_mode=render_mode)
        self.observation_space = self.normenv.observation_space(ROBOT)["observation"]
        self.action_space = spaces.Discrete(world.mdp.n_actions)
        self._humans: list[str] = []

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        inner_seed = seed if seed is not None else int(self.np_random.integers(2**63))
        observations, _ = self.normenv.reset(seed=inner_seed, options=options)
        self._humans = self.normenv.agents[1:]
        return self._observation(observations), self._info(0.0)

    def step(self, action):
        if not self.normenv.agents:
            raise RuntimeError("the episode has ended: call reset()")
        actions = {agent: self.normenv.scripted_action(agent) for agent in self.normenv.agents[1:]}
        actions[ROBOT] = int(action)
        observations, rewards, terminations, truncations, infos = self.normenv.step(actions)
        reward = float(rewards[ROBOT])
        info = self._info(reward)
        if "masked_action" in infos[ROBOT]:
            info["masked_action"] = infos[ROBOT]["masked_action"]
        return self._observation(observations), reward, bool(terminations[ROBOT]), bool(truncations[ROBOT]), info

    def action_masks(self) -> np.ndarray:
        """``[A]`` bool: the moves the grid allows from the robot's cell now."""
        return self.world.mdp.valid[self.normenv.state_index].copy()

    def render(self):
        return self.normenv.render()

    @staticmethod
    def _observation(observations: dict[str, Any]) -> np.ndarray:
        return observations[ROBOT]["observation"]

    def _info(self, domain_reward: float) -> dict[str, Any]:
        return {"state": int(self.normenv.state_index), "context": self.normenv.context(),
                "action_mask": self.action_masks(), "domain_reward": domain_reward}


class LearnedReward(gymnasium.Wrapper):
    """A ``RobotEnv`` whose reward is a trained model's learned reward instead of the domain's.

    For CNIRL (and any learner with per-function ``rewards()`` and ``activations()``) the step from
    cell ``s`` on context ``c`` to cell ``s'`` earns ``sum_k alpha_k(s, c) R_k(s')``: the K+1 learned
    reward maps at the cell reached, mixed by the activation the robot acted on. That is how the
    learner's own policy weighs a move (``Qbar(s, a | c) = sum_k alpha_k(s, c) Q_k(s, a)``, where
    ``Q_k(s, a) = R_k(s) + gamma V_k(s')`` differs between actions only through what they reach).
    Mixing at the cell acted in instead (``alpha(s', c') R(s')``) pays a served guest's cell with
    the activation that follows the serving, and an RL agent then learned to skip the guests
    (party, 5 guests: help 0.011 against the expert's 0.985). ``info["learned_reward"]`` holds the
    step's reward too; the domain's stays in ``info["domain_reward"]``.

    ``shaping=True`` adds the potential-based term ``gamma Phi(s', c') - Phi(s, c)`` (``gamma``: the
    agent's discount, the scenario's unless given; Ng, Harada & Russell 1999: any potential of the
    state leaves the optimal policies as they are, for an agent that discounts by the same gamma),
    ``Phi = 0`` once the episode has terminated, and ``Phi(s, c) = potential_scale * max_a Qbar(s, a | c)``:
    the learned model's own value on the context of that step. It turns the learned reward, paid only at the cells the norms name, into a
    signal at every step, all of it from the model. The scale defaults to ``1 - gamma``, the value per
    step: the planner's model keeps a context for ever and its goal absorbing, so a cell's reward is
    earned there every step (values near ``R / (1 - gamma)``, 20x at gamma 0.95), while this env pays
    it once (serving a guest ends its wish, the goal ends the episode). Unscaled, Phi's fall on serving
    made the serving step pay about -20 against -1.5 for any other move (party, 5 guests, 20 expert
    episodes), and PPO learned to serve nobody and to keep off the goal.

    ``form="advantage"`` pays instead the model's own advantage on the context acted on,
    ``Qbar(s, a | c) - max_a' Qbar(s, a' | c)``: 0 for the move the learned model ranks first, less for
    every other (a move the grid does not allow, which leaves the robot where it is, the least of the
    allowed ones). ``Qbar`` is the learned reward carried forward by the model's value iteration and
    mixed by its activation, so this is still the learned norm and nothing else; it already holds the
    long-run value, so an agent needs no discount of its own (``gamma=0`` for the agent). PPO and DQN
    on the per-cell form stop near help 0.5 on the party (docs/results.md); DQN on this form meets the
    bar. No shaping with it (the value is in it already).
    """

    def __init__(self, env: gymnasium.Env, model: str | Path | Any, shaping: bool = False,
                 potential_scale: float | None = None, gamma: float | None = None, form: str = "reward") -> None:
        super().__init__(env)
        inner = env.unwrapped
        if not isinstance(inner, RobotEnv):
            raise TypeError(f"LearnedReward needs a normsim RobotEnv, got {type(inner).__name__}")
        if isinstance(model, (str, Path)):
            from normsim.training import load_model  # torch and the learners only when a model is loaded

            model = load_model(model, inner.world)
        self.learner = model
        try:
            self.reward_maps = np.asarray(model.rewards(), np.float64)  # [K+1, S]
            model.activations(np.zeros(1, np.int64), np.zeros((1, inner.world.context_size), np.float32))
        except NotImplementedError:
            raise TypeError(f"{type(model).__name__} has no per-function rewards and activations to mix") from None
        self._cache: dict[bytes, np.ndarray] = {}
        self._acting: tuple[int, np.ndarray] | None = None
        self.shaping = bool(shaping)
        planner_gamma = inner.world.scenario.gamma
        self.potential_scale = 1.0 - planner_gamma if potential_scale is None else float(potential_scale)
        self.gamma = planner_gamma if gamma is None else float(gamma)
        if not np.isfinite(self.potential_scale):
            raise ValueError(f"potential_scale must be a finite number, not {potential_scale!r}")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], not {gamma!r}")
        if form not in FORMS:
            raise ValueError(f"form must be one of {', '.join(FORMS)}, not {form!r}")
        if form == "advantage" and self.shaping:
            raise ValueError("form='advantage' already holds the model's value: use it without shaping")
        self.form = form
        if self.shaping or form == "advantage":
            q_values = getattr(model, "_current_q", None)
            if q_values is None:
                raise TypeError(f"{type(model).__name__} has no per-function Q values to shape with")
            self.q_maps = np.asarray(q_values().detach().double().numpy())  # [K+1, S, A]
            self.valid = inner.world.mdp.valid
            self._potentials: dict[bytes, np.ndarray] = {}

    def reset(self, **kwargs):
        observation, info = self.env.reset(**kwargs)
        self._acting = (info["state"], info["context"])
        return observation, info

    def step(self, action):
        state, context = self._acting
        observation, _, terminated, truncated, info = self.env.step(action)
        if self.form == "advantage":
            reward = self.advantage(state, context, int(action))
        else:
            reward = self.learned_reward(state, context, info["state"])
        if self.shaping:
            after = 0.0 if terminated else self.potential(info["state"], info["context"])
            reward += self.gamma * after - self.potential(state, context)
        info["learned_reward"] = reward
        self._acting = (info["state"], info["context"])
        return observation, reward, terminated, truncated, info

    def learned_reward(self, state: int, context: np.ndarray, reached: int) -> float:
        """``sum_k alpha_k(state, context) R_k(reached)``."""
        return float(self.activations_on(context)[state] @ self.reward_maps[:, reached])

    def advantage(self, state: int, context: np.ndarray, action: int) -> float:
        """``Qbar(s, a | c) - max_a' Qbar(s, a' | c)`` over the allowed moves; a move not allowed: the least of them."""
        mixed = self.activations_on(context)[state] @ self.q_maps[:, state]  # [A]
        allowed = mixed[self.valid[state]]
        taken = mixed[action] if self.valid[state, action] else allowed.min()
        return float(taken - allowed.max())

    def potential(self, state: int, context: np.ndarray) -> float:
        """``Phi(s, c) = potential_scale * max_a sum_k alpha_k(s, c) Q_k(s, a)`` over the valid actions
        (per context, remembered)."""
        key = np.asarray(context, np.float32).tobytes()
        phi = self._potentials.get(key)
        if phi is None:
            mixed = np.einsum("sk,ksa->sa", self.activations_on(context), self.q_maps)
            phi = np.where(self.valid, mixed, -np.inf).max(1)
            if len(self._potentials) < _CACHE_LIMIT:
                self._potentials[key] = phi
        return self.potential_scale * float(phi[state])

    def activations_on(self, context: np.ndarray) -> np.ndarray:
        """``[S, K+1]``: the activation of every cell on ``context``, one batched forward pass per context
        (remembered: contexts are few, while the activation network costs more than a step of the env)."""
        context = np.asarray(context, np.float32)
        key = context.tobytes()
        alpha = self._cache.get(key)
        if alpha is None:
            states = np.arange(self.reward_maps.shape[1], dtype=np.int64)
            alpha = self.learner.activations(states, np.broadcast_to(context, (len(states), len(context))))
            if len(self._cache) < _CACHE_LIMIT:
                self._cache[key] = alpha
        return alpha


def _coded_space(inner: spaces.Box, n_code: int) -> spaces.Box:
    """``inner`` ([x, y, context...]) with x, y replaced by ``n_code`` inputs in [0, 1]."""
    return spaces.Box(np.concatenate([np.zeros(n_code, np.float32), inner.low[2:]]),
                      np.concatenate([np.ones(n_code, np.float32), inner.high[2:]]), dtype=np.float32)


class CellOneHot(gymnasium.ObservationWrapper):
    """``[x, y, context...]`` -> ``[one-hot of the robot's cell (S), context...]``, ``Box(float32, [S + C])``.

    A network reads a cell as one input of its own, where from ``x, y`` an MLP has to carve every
    guest's cell out of two numbers (PPO on the party's learned reward, 5 guests, 150,000 steps:
    help 0.50 one-hot, 0.39 from x, y; docs/results.md).
    ``observation(obs)`` also maps a PettingZoo robot observation's ``"observation"`` entry.
    """

    def __init__(self, env: gymnasium.Env) -> None:
        super().__init__(env)
        cells = np.asarray(env.unwrapped.world.mdp.cells, np.int64)
        self._cell_index = np.full(tuple(cells.max(0) + 1), -1, np.int64)
        self._cell_index[cells[:, 0], cells[:, 1]] = np.arange(len(cells))
        self.n_cells = len(cells)
        self.observation_space = _coded_space(env.observation_space, self.n_cells)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        encoded = np.zeros(self.observation_space.shape, np.float32)
        encoded[self._cell_index[int(observation[0]), int(observation[1])]] = 1.0
        encoded[self.n_cells:] = observation[2:]
        return encoded


class CellThermometer(gymnasium.ObservationWrapper):
    """``[x, y, context...]`` -> ``[x >= 1, ..., x >= W-1, y >= 1, ..., y >= H-1, context...]`` (0/1),
    ``Box(float32, [W - 1 + H - 1 + C])``: a thermometer code of each coordinate.

    "Left of column k" is then one input, so a unit of an MLP reads "this guest lies to my right"
    from one weight, and what it learns in one cell carries to its neighbours, where a one-hot cell
    carries nothing (measured on the party: help 0.40 against the one-hot's 0.50; docs/results.md).
    ``observation(obs)`` also maps a PettingZoo robot observation's ``"observation"``.
    """

    def __init__(self, env: gymnasium.Env) -> None:
        super().__init__(env)
        cells = np.asarray(env.unwrapped.world.mdp.cells, np.int64)
        self._steps = [np.arange(1, size, dtype=np.float32) for size in cells.max(0) + 1]  # thresholds per axis
        self.observation_space = _coded_space(env.observation_space, sum(len(steps) for steps in self._steps))

    def observation(self, observation: np.ndarray) -> np.ndarray:
        codes = [(observation[axis] >= steps).astype(np.float32) for axis, steps in enumerate(self._steps)]
        return np.concatenate([*codes, np.asarray(observation[2:], np.float32)])


def entity_offsets(world: World, status: dict[str, dict[str, np.ndarray]], cell: np.ndarray) -> np.ndarray:
    """``[2 M]`` float32 in [-1, 1]: every entity's ``(x_e - x, y_e - y)`` from the robot's ``cell``, over the
    grid's width and height, kind by kind in the scenario's order (``status``: the env's, so a moving one is read now)."""
    grid = world.scenario.grid
    span = np.array([max(grid.width - 1, 1), max(grid.height - 1, 1)], np.float64)
    places = [np.stack([status[kind]["x"], status[kind]["y"]], axis=1) for kind in world.kinds]
    if not places:
        return np.zeros(0, np.float32)
    return ((np.concatenate(places) - np.asarray(cell, np.float64)) / span).ravel().astype(np.float32)


class EntityOffsets(gymnasium.ObservationWrapper):
    """Appends ``entity_offsets``: where each entity lies from the robot, as the paper's activation reads each
    guest's distance. One weight then reads "this guest is to my right" in every cell, so a policy learns one
    move toward a guest instead of one per cell (DQN on the party: docs/results.md).

    Wrap it outermost (``EntityOffsets(CellOneHot(...))``); ``encode(raw, status)`` codes a PettingZoo robot
    observation's ``"observation"`` the same way, with the inner wrappers' coding, for a policy acting outside.
    """

    def __init__(self, env: gymnasium.Env) -> None:
        super().__init__(env)
        robot_env = env.unwrapped
        self.world = robot_env.world
        n = 2 * self.world.n_entities
        inner = env.observation_space
        self.observation_space = spaces.Box(np.concatenate([inner.low, -np.ones(n, np.float32)]),
                                            np.concatenate([inner.high, np.ones(n, np.float32)]), dtype=np.float32)

    def observation(self, observation: np.ndarray) -> np.ndarray:
        normenv = self.env.unwrapped.normenv
        cell = self.world.mdp.cells[normenv.state_index]
        return np.concatenate([observation, entity_offsets(self.world, normenv.status, cell)]).astype(np.float32)

    def encode(self, raw: np.ndarray, status: dict[str, dict[str, np.ndarray]]) -> np.ndarray:
        """A PettingZoo robot observation (``[x, y, context...]``) coded as this env's observations are."""
        inner = self.env.observation(raw) if isinstance(self.env, gymnasium.ObservationWrapper) else raw
        return np.concatenate([inner, entity_offsets(self.world, status, raw[:2])]).astype(np.float32)


def env_id(scenario: str) -> str:
    """``cocktail_party`` -> ``normsim/CocktailParty-v0``."""
    camel = "".join(part.capitalize() for part in re.split(r"[_\W]+", scenario) if part)
    return f"{NAMESPACE}/{camel}-v{VERSION}"


def shipped_scenarios() -> list[str]:
    from normsim.ontology.scenarios import shipped_root

    return sorted(path.stem for path in (shipped_root() / "scenarios").glob("*.yaml"))


def register_envs() -> list[str]:
    """Register one gymnasium id per shipped scenario (again: a no-op); the ids."""
    ids = []
    for scenario in shipped_scenarios():
        ids.append(env_id(scenario))
        if ids[-1] not in gymnasium.registry:
            gymnasium.register(ids[-1], entry_point=f"{__name__}:RobotEnv", kwargs={"scenario": scenario})
    return ids


ENV_IDS = register_envs()

__all__ = ["CellOneHot", "CellThermometer", "ENV_IDS", "EntityOffsets", "FORMS", "LearnedReward", "RobotEnv", "entity_offsets", "env_id",
           "register_envs"]
