"""Python behaviours: the escape hatch for what a kind's rules cannot say.

A behaviour is a class installed under the entry-point group ``normsim.behaviours``
(normsim's own are declared in its pyproject). A kind names it (``behaviour: NAME``,
with ``behaviour_settings``); it is built once per env as ``Behaviour(settings)`` and
called every step, before the rules, as ``behaviour(env, kind, actions)``, where
``actions`` holds each entity's action index (None for a kind that is no agent). It
updates ``env.status[kind]`` (one array per declared field) and nothing else; the
fields it writes are declared in the scenario file and listed in ``fields``, so that a
missing or mistyped declaration is an error when the env is built.
"""
from __future__ import annotations

from typing import Any, ClassVar, Mapping

import numpy as np

from normsim.errors import OntologyError
from normsim.ontology import Scenario
from normsim.ontology.scenarios import available_behaviours


class Behaviour:
    """The base of Python behaviours: ``fields`` it needs (name -> bool/int/float), ``settings`` it takes
    (name -> type) and the scenario ``params`` it reads."""

    fields: ClassVar[Mapping[str, str]] = {}
    settings: ClassVar[Mapping[str, type]] = {}
    params: ClassVar[tuple[str, ...]] = ()

    def __init__(self, settings: Mapping[str, Any]) -> None:
        self.options = dict(settings)

    @classmethod
    def problems(cls, scenario: Scenario, settings: Mapping[str, Any]) -> list[str]:
        """What else this behaviour needs of the scenario, said in words (none by default)."""
        return []

    def __call__(self, env: Any, kind: str, actions: np.ndarray | None) -> None:
        raise NotImplementedError


def load_behaviour(scenario: Scenario, layout: Any) -> Behaviour:
    """The kind's behaviour, checked against its declared fields and settings."""
    spec, where = layout.spec, ("entities", layout.name, "behaviour")
    point = available_behaviours().get(spec.behaviour)
    if point is None:  # validated when the scenario loaded; uninstalled since
        raise scenario.error(where, f"behaviour '{spec.behaviour}' is not installed")
    cls = point.load()
    problems = []
    for name, kind in cls.fields.items():
        declared = spec.status.get(name)
        if declared is None or declared.type != kind:
            have = f"declared as {declared.type}" if declared else "not declared"
            problems.append(OntologyError(f"behaviour '{spec.behaviour}' needs a {kind} status field '{name}' ({have})",
                                          file=str(scenario.source_path), field=f"entities.{layout.name}.status"))
    for name, kind in cls.settings.items():
        if not isinstance(spec.behaviour_settings.get(name), kind):
            problems.append(OntologyError(f"behaviour '{spec.behaviour}' needs the setting '{name}' ({kind.__name__})",
                                          file=str(scenario.source_path), field=f"entities.{layout.name}.behaviour_settings"))
    for name in cls.params:
        if name not in scenario.params:
            problems.append(OntologyError(f"behaviour '{spec.behaviour}' reads params.{name}: declare it under `params`",
                                          file=str(scenario.source_path), field="params"))
    if not problems:
        problems += [OntologyError(message, file=str(scenario.source_path), field=f"entities.{layout.name}.behaviour_settings")
                     for message in cls.problems(scenario, spec.behaviour_settings)]
    if problems:
        raise OntologyError("invalid behaviour", problems=problems)
    return cls(spec.behaviour_settings)


class MarathonRunner(Behaviour):
    """A runner: changes lane by its action, runs its ``speed`` in units per step, and stops for
    ``params.break_duration`` steps at the first break location it reaches (the ``stops_at`` kind's
    entities with ``is_break`` and not ``runner_left``)."""

    fields = {"x": "float", "y": "float", "lane": "int", "speed": "float", "on_break": "bool",
              "break_at": "int", "break_until": "int"}
    settings = {"stops_at": str}
    params = ("break_duration",)

    @classmethod
    def problems(cls, scenario: Scenario, settings: Mapping[str, Any]) -> list[str]:
        stops = scenario.entities.get(settings["stops_at"])
        if stops is None:
            return [f"stops_at: no entity kind '{settings['stops_at']}' (kinds: {', '.join(scenario.entities)})"]
        return [f"stops_at: {settings['stops_at']} needs a bool status field '{name}'"
                for name in ("is_break", "runner_left") if getattr(stops.status.get(name), "type", None) != "bool"]

    def __call__(self, env: Any, kind: str, actions: np.ndarray | None) -> None:
        me, stops = env.status[kind], env.status[self.options["stops_at"]]
        grid, duration = env.world.scenario.grid, int(env.world.scenario.params["break_duration"])
        action_names = env.kinds[kind].spec.actions
        for i in range(len(me["y"])):
            if env.t < me["break_until"][i]:  # on a break: it does not move
                me["on_break"][i] = env.t + 1 < me["break_until"][i]
                continue
            move = action_names[actions[i]] if actions is not None else "keep"
            lane = int(me["lane"][i]) + (move == "lane_up") - (move == "lane_down")
            me["lane"][i] = min(max(lane, 0), grid.width - 1)
            before, after = float(me["y"][i]), min(float(me["y"][i]) + float(me["speed"][i]), grid.height - 1.0)
            ys = stops["y"].astype(float)
            reached = (ys > before - 1e-9) & (ys <= after) & stops["is_break"] & ~stops["runner_left"]
            if reached.any():
                first = int(np.flatnonzero(reached)[0])  # the nearest ahead, since locations run along the track
                after, me["lane"][i] = float(ys[first]), int(stops["x"][first])
                me["break_at"][i], me["break_until"][i] = first, env.t + 1 + duration
            me["y"][i], me["x"][i] = after, float(me["lane"][i])
            me["on_break"][i] = env.t + 1 < me["break_until"][i]
