"""The game of ``normsim play``, free of any user interface: a person drives the robot, one action a step.

``PlaySession`` runs episodes exactly as ``rollout`` does (the same env, scripted humans, norm
monitor and per-episode seeds), with the robot's action coming from ``step(action)`` instead of a
policy; each step returns the norm events it caused, in words. A finished episode is appended to
the ``EpisodeStore`` (when recording) before anything else happens. The browser page
(``normsim.recording.web``) and the text view (``normsim.recording.terminal``) both drive this class.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from normsim.demos import Demonstrations
from normsim.errors import NormsimError
from normsim.evaluation.metrics import describe, judge, score
from normsim.evaluation.rollout import episode_seed
from normsim.evaluation.judging import NormMonitor
from normsim.expert import norm_weights
from normsim.ontology.scenarios import ROBOT_MOVES
from normsim.recording.store import EpisodeStore
from normsim.worlds import ROBOT, make_env, scripted_policy

# Keys (as browsers name them; the text view maps its own keys to these) -> the move they ask for.
KEY_MOVES: dict[str, tuple[int, int]] = {
    "ArrowRight": (1, 0), "d": (1, 0), "ArrowLeft": (-1, 0), "a": (-1, 0),
    "ArrowUp": (0, 1), "w": (0, 1), "ArrowDown": (0, -1), "s": (0, -1),
    " ": (0, 0), "x": (0, 0),
}
KEY_NAMES = {"ArrowRight": "→", "ArrowLeft": "←", "ArrowUp": "↑", "ArrowDown": "↓", " ": "space"}
MAX_EVENTS = 200  # event lines kept for the view


class PlayError(NormsimError):
    """A request the game cannot take (a key that is no action, a finished episode, ...); nothing is lost."""


@dataclass
class EpisodeSummary:
    index: int  # in the file (or this session, when not recording)
    steps: int
    metrics: dict[str, float]  # this episode's declared metrics (NaN: nothing counted)
    saved_to: str | None
    episodes_saved: int


@dataclass
class _Steps:
    states: list[int] = field(default_factory=list)
    contexts: list[np.ndarray] = field(default_factory=list)
    actions: list[int] = field(default_factory=list)


class PlaySession:
    """``reset()`` starts an episode, ``step(action)`` plays one action and returns its events,
    the episode finishes (and is saved) when the robot reaches the goal or the horizon."""

    def __init__(self, world: Any, store: EpisodeStore | None = None, episodes: int | None = None, seed: int = 0):
        self.world, self.store, self.limit = world, store, episodes
        self.seed = store.seed if store is not None else seed
        self.env = make_env(world, render_mode="rgb_array")
        self.humans = {agent: scripted_policy(self.env, agent) for agent in self.env.possible_agents[1:]}
        self.monitor = NormMonitor(world)
        referee = judge(world)  # the metrics' norms: the scenario's own, as in rollout
        self.referee = referee
        self.judging = self.monitor if referee is world else NormMonitor(referee)
        self.moves = {name: ROBOT_MOVES[name] for name in world.mdp.action_names}
        self.keys = {key: self._action_of_move(move) for key, move in KEY_MOVES.items()}
        self.keys = {key: action for key, action in self.keys.items() if action is not None}
        self.played = 0  # episodes finished in this session
        self.events: list[str] = []
        self.last: EpisodeSummary | None = None
        self.episode = -1
        self.finished = True
        self.over = False
        self._unsaved: Demonstrations | None = None

    # --- the game ---------------------------------------------------------------------------
    @property
    def first_episode(self) -> int:
        return self.store.episodes if self.store is not None else 0

    def reset(self) -> None:
        """Start the next episode (its world seeded by its index in the file, as ``rollout`` seeds episode e)."""
        if self.over:
            raise PlayError(f"all {self.limit} episodes are recorded; start `normsim play` again for more")
        if not self.finished:
            raise PlayError(f"episode {self.episode} is not finished yet")
        self.episode = self.first_episode + (0 if self.store is not None else self.played)
        s = episode_seed(self.seed, self.episode)
        self.observations, _ = self.env.reset(seed=s)
        for i, (agent, policy) in enumerate(self.humans.items(), start=1):
            policy.reset(self.env, agent, np.random.default_rng([s, i]))
        for m in self._monitors:
            m.reset()
        self.steps = _Steps()
        self.finished = False
        self._say(f"episode {self.episode} begins")
        self._observe()

    @property
    def _monitors(self) -> list[NormMonitor]:
        return [self.monitor] if self.judging is self.monitor else [self.monitor, self.judging]

    def _observe(self) -> None:
        for m in self._monitors:
            m.observe(self.env)
        self._report_events()
        self.env.reward_weights = norm_weights(self.world, self.monitor.active, self.env.robot_cell, self.monitor.due)

    def action_for_key(self, key: str) -> int:
        if key not in self.keys:
            shown = ", ".join(f"{KEY_NAMES.get(k, k)} {self.world.mdp.action_names[a]}" for k, a in self.keys.items())
            raise PlayError(f"key {key[:20]!r} is no action (keys: {shown})")
        return self.keys[key]

    def step(self, action: int | str, episode: int | None = None) -> list[str]:
        """Play one action (its index or name) in ``episode`` (default: the current one); returns the events it caused."""
        if episode is not None and episode != self.episode:
            state = "finished and saved" if episode < self.episode or (episode == self.episode and self.finished) else "not begun"
            raise PlayError(f"episode {episode} is {state}; this is episode {self.episode}")
        if self._unsaved is not None:  # the last save failed: try again, nothing else
            before = len(self.events)
            self._save()
            return self.events[before:]
        if self.finished:
            raise PlayError(f"episode {self.episode} is finished{' and saved' if self.store else ''}; start the next one")
        a = self._action_index(action)
        s = self.env.state_index
        if not self.world.mdp.valid[s, a]:
            x, y = self.env.robot_cell
            raise PlayError(f"'{self.world.mdp.action_names[a]}' is not possible at ({x}, {y}): the grid ends there")
        actions = {agent: self.humans[agent].act(self.observations[agent]) for agent in self.env.agents if agent != ROBOT}
        actions[ROBOT] = a
        self.steps.states.append(s)
        self.steps.contexts.append(self.observations[ROBOT]["observation"][2:].copy())
        self.steps.actions.append(a)
        before = len(self.events)
        self.observations, *_ = self.env.step(actions)
        for m in self._monitors:
            m.judge(self.env.state_index)
        self._report_events()
        if self.env.agents:
            self._observe()
        else:
            self._finish()
        return self.events[before:]

    def _action_index(self, action: int | str) -> int:
        names = self.world.mdp.action_names
        if isinstance(action, str):
            if action not in names:
                raise PlayError(f"{action[:20]!r} is no action of this scenario (actions: {', '.join(names)})")
            return names.index(action)
        if not 0 <= int(action) < len(names):
            raise PlayError(f"action {action} is outside 0..{len(names) - 1}")
        return int(action)

    def _finish(self) -> None:
        for m in self._monitors:
            m.finish()
        self._report_events()
        counts = self.judging.episode_counts()
        self._metrics = score(self.referee, {key: value[None] for key, value in counts.items()})
        self._unsaved = self._episode_demos(counts)
        self._save()

    def _save(self) -> None:
        """Append the finished episode (a full disk raises, and the next ``step`` tries again); then it counts as finished."""
        saved = None
        if self.store is not None:
            self.store.append(self._unsaved)
            saved = str(self.store.path)
        self._unsaved = None
        self.finished = True
        self.played += 1
        self.over = self.limit is not None and self.played >= self.limit
        self.last = EpisodeSummary(self.episode, len(self.steps.actions), self._metrics, saved,
                                   self.store.episodes if self.store is not None else 0)
        rates = ", ".join(f"{name} {_rate(v)}" for name, v in self._metrics.items())
        where = f"; saved to {saved} ({self.last.episodes_saved} episodes)" if saved else ""
        self._say(f"episode {self.episode} finished after {self.last.steps} steps: {rates}{where}")

    def _episode_demos(self, counts: dict[str, np.ndarray]) -> Demonstrations:
        n = len(self.steps.actions)
        return Demonstrations(
            offsets=np.array([0, n], np.int64),
            states=np.asarray(self.steps.states, np.int64),
            contexts=np.asarray(self.steps.contexts, np.float32).reshape(n, self.world.context_size),
            actions=np.asarray(self.steps.actions, np.int64),
            outcomes={key: value[None] for key, value in counts.items()},
            scenario=self.world.scenario.resolved_yaml(),
            seed=self.seed,
        )

    # --- what a view shows ----------------------------------------------------------------------
    def _report_events(self) -> None:
        kinds = {inst.norm.id: inst.kind for inst in self.world.instances}
        for what, norm_id, local in self.monitor.events:
            on = "" if local is None else f" on {kinds[norm_id]} {local}"
            self._say(f"t={self.env.t}: {what} {norm_id}{on}")
        self.monitor.events = []

    def _say(self, line: str) -> None:
        self.events.append(line)
        del self.events[:-MAX_EVENTS]

    def active_norms(self) -> list[str]:
        return [inst.norm.id if inst.local is None else f"{inst.norm.id} on {inst.kind} {inst.local}"
                for inst, on in zip(self.world.instances, self.monitor.active) if on]

    def entities(self) -> list[dict[str, Any]]:
        rows = []
        markers = self.env.markers()
        j = 0
        for layout in self.world.kinds.values():
            fields = self.env.status[layout.name]
            for i in range(layout.count):
                x, y, label, status, _ = markers[j]
                j += 1
                values = {name: _plain(fields[name][i]) for name in layout.spec.status}
                rows.append({"kind": layout.name, "index": i, "label": label, "status": status,
                             "x": _plain(x), "y": _plain(y), "fields": values})
        return rows

    def state(self) -> dict[str, Any]:
        """Everything a view shows, as plain JSON values."""
        x, y = self.env.robot_cell if self.episode >= 0 else self.world.scenario.robot.start
        return {
            "scenario": self.world.scenario.name,
            "episode": self.episode,
            "t": int(self.env.t) if self.episode >= 0 else 0,
            "horizon": self.world.scenario.horizon,
            "robot": [int(x), int(y)],
            "finished": self.finished,
            "over": self.over,
            "played": self.played,
            "limit": self.limit,
            "recording": str(self.store.path) if self.store is not None else None,
            "saved": self.store.episodes if self.store is not None else 0,
            "entities": self.entities() if self.episode >= 0 else [],
            "active": self.active_norms() if self.episode >= 0 else [],
            "events": list(self.events[-60:]),
            "last": None if self.last is None else {"episode": self.last.index, "steps": self.last.steps,
                                                     "metrics": {k: _finite(v) for k, v in self.last.metrics.items()}},
            "metric_meanings": describe(self.world),
            "keys": {KEY_NAMES.get(k, k): self.world.mdp.action_names[a] for k, a in self.keys.items()},
        }

    def frame(self) -> np.ndarray:
        """The grid as the GIF frames draw it (``normsim.viz.frames``): [H, W, 3] uint8."""
        return self.env.render_rgb()

    def _action_of_move(self, move: tuple[int, int]) -> int | None:
        for name, m in self.moves.items():
            if m == move:
                return self.world.mdp.action_names.index(name)
        return None


def _rate(value: float) -> str:
    return "n/a" if value != value else f"{value:.2f}"


def _finite(value: float) -> float | None:
    return None if value != value else float(value)


def _plain(value: Any) -> Any:
    if isinstance(value, (np.bool_, bool)):
        return bool(value)
    if isinstance(value, (np.integer,)):
        return int(value)
    if isinstance(value, (np.floating, float)):
        return round(float(value), 3)
    return value
