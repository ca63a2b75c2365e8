"""Random scenarios: a valid scenario + norm file pair from a seed (``normsim.testing.random_scenario``).

Property tests and the generality benchmark need rooms nobody tuned for. Each call draws one
from ``seed`` and writes it as two YAML files (``scenario.yaml`` naming ``norms.yaml`` beside it)
that are then loaded by ``normsim.load_scenario(path)``: the same path a user's file takes, with
every check a user's file gets.

What is drawn (every choice from one ``numpy`` generator seeded by ``seed``):

* a grid 6-``max_width`` wide (6-12 high), the robot's start in a corner and the goal in the
  opposite one;
* 1-3 entity kinds: always a kind of people (agents with a scripted policy: ask once in a window,
  a policy line with a probability, rules that mark a request served, sometimes a float
  ``patience`` and a ``dozing`` status that rules switch with a probability), then up to two of
  ``exit`` (a fixed thing to keep clear, no statuses), ``hazard`` (an int ``heat`` that a rule
  raises with a probability and a bool ``hot`` the robot sees) and ``task`` (a non-agent place
  that needs a visit, a bool switched on again with a probability);
* norms: per person an obligation to serve and a prohibition on disturbing, sometimes a
  ``deadline`` on serving, a ``repair`` (a disturbed person obliges the robot to step away) and a
  permission that ``lifts`` the prohibition for person 0; per hazard a prohibition while hot, per
  exit one always on, per task an obligation while it needs a visit; sometimes a global
  prohibition of a corner zone (no ``for_each``);
* the metrics ``help_rate`` (serving fulfilled per period) and ``avoid_failure_rate`` (disturbing
  violated per entity), and a third one when there is a second kind or a zone
  (``hazard_touched_rate``, ``exit_blocked_rate``, ``task_done_rate`` or ``zone_entered_rate``).

With ``moving=True`` a ``walker`` kind is added (after every other draw, so the rest of the room is
the one ``moving=False`` gives): 1-2 people whose ``x``/``y`` are status, each pacing its row (a step
along it with a drawn probability, turning at the grid's edges), a prohibition on the cell a walker
is on *now* (#22: the norm follows the person), a reward feature on it, and, when drawn as the third
metric, ``walker_bumped_rate``.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from normsim.ontology.yamlio import dump_yaml

OPTIONAL_KINDS = ("exit", "hazard", "task")
THIRD_METRIC = {"exit": "exit_blocked_rate", "hazard": "hazard_touched_rate", "task": "task_done_rate",
                "walker": "walker_bumped_rate"}


@dataclass
class GeneratedScenario:
    """A generated pair of files, the loaded scenario and what was drawn (for messages and tables)."""

    seed: int
    scenario_path: Path
    norms_path: Path
    traits: dict[str, Any] = field(default_factory=dict)

    @property
    def scenario(self):
        """The scenario as a user's file is loaded (name lookup, overrides and every check)."""
        from normsim import load_scenario

        return load_scenario(str(self.scenario_path))

    def world(self, **overrides: Any):
        from normsim.worlds import make_world

        return make_world(str(self.scenario_path), **overrides)


def random_scenario(seed: int, folder: str | Path, *, max_width: int = 20, max_height: int = 12, objects: int | None = None,
                    kinds: int | None = None, moving: bool = False) -> GeneratedScenario:
    """Draw scenario ``seed`` and write it under ``folder`` (``scenario.yaml``, ``norms.yaml``).

    ``max_width`` (6-20) and ``max_height`` bound the grid; ``objects`` (default 1-3 drawn) is the number
    of people; ``kinds`` (1-3, default drawn) the number of entity kinds besides walkers; ``moving=True``
    adds the ``walker`` kind (people who pace a row: their norm follows where they are).
    """
    if not 6 <= max_width <= 20 or not 6 <= max_height <= 20:
        raise ValueError(f"grids are 6-20 cells a side, got max_width={max_width}, max_height={max_height}")
    rng = np.random.default_rng([seed, 23])
    width, height = int(rng.integers(6, max_width + 1)), int(rng.integers(6, max_height + 1))
    n = int(objects if objects is not None else rng.integers(1, 4))
    n_kinds = int(kinds if kinds is not None else rng.integers(1, 4))
    if not 1 <= n_kinds <= 3:
        raise ValueError(f"kinds must be 1-3, got {kinds}")
    extra = [str(k) for k in rng.choice(OPTIONAL_KINDS, size=n_kinds - 1, replace=False)]
    corner = int(rng.integers(4))
    start = (0 if corner in (0, 3) else width - 1, 0 if corner in (0, 1) else height - 1)
    goal = (width - 1 - start[0], height - 1 - start[1])
    draw = _Drawer(rng, width, height, {start, goal})
    zone = _zone(rng, width, height, start) if rng.random() < 0.5 else None
    if zone is not None:  # nothing stands in it
        draw.taken |= {(x, y) for x in range(zone[0], zone[1] + 1) for y in range(zone[2], zone[3] + 1)}

    traits: dict[str, Any] = {"grid": [width, height], "objects": n, "kinds": ["person", *extra],
                              "zone": zone is not None}
    people, person_norms, params = _person_kind(rng, draw, n, width + height, traits)
    entities, norms = {"person": people}, list(person_norms)
    metrics = {
        "help_rate": _metric("serve_person", "fulfilled", "period", "higher", "requests served, of all requests"),
        "avoid_failure_rate": _metric("do_not_disturb", "violated", "entity", "lower",
                                      "people disturbed at least once while they did not ask, of all such people"),
    }
    features = [{"name": "at_goal", "value": "robot.at_goal"},
                {"name": "at_person", "for_each": "person", "value": _on_cell()}]
    for kind in extra:
        _add_kind(kind, _KINDS[kind](rng, draw), entities, norms, params, features)
    if zone is not None:
        norms.append(_zone_norm(zone, rng))
        features.append({"name": "in_zone", "value": _zone_text(zone)})
    third = [k for k in extra] + (["zone"] if zone is not None else [])
    if moving:  # drawn last: the room without walkers is the one moving=False gives
        _add_kind("walker", _walker_kind(rng, draw), entities, norms, params, features)
        traits["kinds"].append("walker")
        third.append("walker")
    if third:  # a third declared metric, to keep every metric treated alike (CLI lines, JSON, CSV)
        kind = third[int(rng.integers(len(third)))]
        metrics[THIRD_METRIC.get(kind, "zone_entered_rate")] = _third_metric(kind)
        traits["third_metric"] = kind
    traits["norms"] = [norm["id"] for norm in norms]

    scenario = {
        "name": f"generated_{seed}",
        "description": f"Generated scenario {seed}: {', '.join(traits['kinds'])} on a {width} x {height} grid.",
        "norms": "norms.yaml",
        "objects": n,
        "grid": {"width": width, "height": height},
        "actions": ["right", "left", "up", "down", "stay"],
        "robot": {"start": list(start)},
        "domain": {"goal": [list(goal)], "reward": 1.0, "terminal": True},
        "gamma": 0.95,
        "beta": 5.0,
        "expert_beta": 15.0,
        "horizon": int(min(200, 6 * (width + height))),
        "params": params,
        "entities": entities,
        "metrics": metrics,
        "reward_features": features,
        "demonstrations": {"train": 200, "test": 200},
    }
    return _write(Path(folder), seed, traits, scenario, {"conflicts": "priority", "norms": norms})


def _write(folder: Path, seed: int, traits: dict[str, Any], scenario: dict[str, Any],
           norm_file: dict[str, Any]) -> GeneratedScenario:
    """``scenario.yaml`` and ``norms.yaml`` under ``folder``, each headed by the seed and its traits."""
    folder.mkdir(parents=True, exist_ok=True)
    norms_path, scenario_path = folder / "norms.yaml", folder / "scenario.yaml"
    header = f"# Generated by normsim.testing.random_scenario({seed}); traits: {traits}\n"
    norms_path.write_text(header + dump_yaml(norm_file))
    scenario_path.write_text(header + dump_yaml({k: v for k, v in scenario.items() if v != {}}))
    return GeneratedScenario(seed, scenario_path, norms_path, traits)


def _add_kind(kind: str, drawn: tuple[dict, list, dict], entities: dict, norms: list, params: dict, features: list) -> None:
    """A drawn kind (its spec, norms and params) into the room, with a reward feature on its cells."""
    spec, kind_norms, kind_params = drawn
    entities[kind] = spec
    norms += kind_norms
    params.update(kind_params)
    features.append({"name": f"at_{kind}", "for_each": kind, "value": _on_cell()})


# --- cells ---------------------------------------------------------------------------------
class _Drawer:
    """Distinct free cells, away from the start, the goal and each other."""

    def __init__(self, rng: np.random.Generator, width: int, height: int, taken: set[tuple[int, int]]):
        self.rng, self.width, self.height, self.taken = rng, width, height, set(taken)

    def cells(self, count: int) -> list[list[int]]:
        free = [(x, y) for y in range(self.height) for x in range(self.width) if (x, y) not in self.taken]
        picked = [free[i] for i in self.rng.choice(len(free), size=count, replace=False)]
        self.taken |= set(picked)
        return [list(map(int, c)) for c in picked]


def _on_cell() -> str:
    return "robot.x == self.x && robot.y == self.y"


def _zone(rng: np.random.Generator, width: int, height: int, start: tuple[int, int]) -> tuple[int, int, int, int]:
    """A 2-3 cell square in the corner beside the start (start and goal are opposite corners, so it holds
    neither): (x low, x high, y low, y high)."""
    size = int(rng.integers(2, 4))
    x0 = 0 if start[0] != 0 else width - size
    y0 = 0 if start[1] == 0 else height - size
    return (x0, x0 + size - 1, y0, y0 + size - 1)


def _zone_text(zone: tuple[int, int, int, int]) -> str:
    x0, x1, y0, y1 = zone
    return f"robot.x >= {x0} && robot.x <= {x1} && robot.y >= {y0} && robot.y <= {y1}"


# --- kinds -----------------------------------------------------------------------------------
def _person_kind(rng: np.random.Generator, draw: _Drawer, n: int, span: int, traits: dict[str, Any]):
    """People who ask once for the robot (agents), with the norms about them.

    Moving people (#22) would declare ``x``/``y`` here and a policy that moves them.
    """
    patience = bool(rng.random() < 0.5)
    dozing = bool(rng.random() < 0.4)
    deadline = bool(n <= 2 and rng.random() < 0.3)
    repair = bool(rng.random() < 0.3)
    lifts = bool(rng.random() < 0.25)
    traits.update(patience=patience, dozing=dozing, deadline=deadline, repair=repair, lifts=lifts)
    duration = float(int(2 * span + rng.integers(0, span)))
    params: dict[str, Any] = {"start_spread": int(rng.integers(2, 6)), "want_duration": duration,
                              "fidget_probability": round(float(rng.uniform(0.05, 0.3)), 2)}
    status: dict[str, Any] = {
        "want_start": {"type": "int", "initial": {"uniform_int": [0, "params.start_spread * N"]},
                       "description": "the step at which the person starts asking (hidden)"},
    }
    window_end = "double(self.want_start) + params.want_duration"
    if patience:
        status["patience"] = {"type": "float", "initial": {"uniform": [0.6, 1.0]}, "description": "share of the window it waits"}
        window_end = "double(self.want_start) + params.want_duration * self.patience"
    status["wants"] = {"type": "bool", "context": True, "initial": "self.want_start == 0", "description": "asks now"}
    status["served"] = {"type": "bool", "description": "the robot came"}
    rules: list[dict[str, Any]] = [
        {"when": f"{_on_cell()} && self.wants", "set": {"served": True}},
        {"set": {"wants": "action == 'ask' && !self.served"}},
    ]
    quiet = "!self.wants"
    if dozing:
        params["doze_probability"] = round(float(rng.uniform(0.05, 0.2)), 2)
        status["dozing"] = {"type": "bool", "context": True, "initial": {"bernoulli": 0.5}, "description": "asleep"}
        rules.append({"when": "!self.wants && self.distance >= 1.0", "probability": "params.doze_probability",
                      "set": {"dozing": "!self.dozing"}})
        rules.append({"when": "self.wants", "set": {"dozing": False}})
        quiet = "self.dozing"
    policy = [
        {"when": f"!self.served && t + 1 >= self.want_start && double(t + 1) < {window_end}", "action": "ask"},
        {"probability": "params.fidget_probability", "action": ["fidget", "rest"]},
        {"action": "rest"},
    ]
    person = {"description": "A person on a fixed spot who asks for the robot once.", "cells": draw.cells(n),
              "beyond_listed": "free", "agent": True, "status": status, "actions": ["rest", "fidget", "ask"],
              "policy": policy, "rules": rules,
              "display": [{"when": "self.wants", "status": "asks"}, {"when": "self.served", "status": "served"},
                          {"status": "quiet"}]}
    serve = _norm("serve_person", "Go to a person who asks, while the request lasts.", "obligation", "person",
                  "self.wants", "!self.wants", 3.0)
    if deadline:
        serve["deadline"] = int(span + rng.integers(0, span))
    disturb = _norm("do_not_disturb", "Keep off the spot of a person who does not ask.", "prohibition", "person",
                    quiet, "!" + quiet if not quiet.startswith("!") else quiet[1:], float(rng.choice([5.0, 10.0])))
    norms = [serve, disturb]
    if repair:
        disturb["repair"] = "step_away"
        away = "(robot.x - self.x) * (robot.x - self.x) + (robot.y - self.y) * (robot.y - self.y) >= 4"
        norms.append({**_norm("step_away", "Having disturbed a person, step two cells away.", "obligation", "person",
                              "false", away, 3.0), "target": away, "deadline": 5})
    if lifts:
        honour = "robot.x == self.x && robot.y == self.y && self.index == 0"
        norms.append({**_norm("approach_person_0", "Person 0 may be approached when quiet.", "permission", "person",
                              f"{quiet} && self.index == 0", "!(" + quiet + ")", 0.0),
                      "applies": "self.index == 0", "target": honour, "lifts": ["do_not_disturb"]})
    return person, norms, params


def _exit_kind(rng: np.random.Generator, draw: _Drawer):
    count = int(rng.integers(1, 3))
    spec = {"description": "A door that must stay clear.", "count": count, "cells": draw.cells(count),
            "display": [{"status": "exit", "color": "#d32f2f"}]}
    return spec, [_norm("keep_exit_clear", "Never stand in an exit.", "prohibition", "exit", "true", "false",
                        float(rng.choice([5.0, 10.0])), priority=2)], {}


def _hazard_kind(rng: np.random.Generator, draw: _Drawer):
    count = int(rng.integers(1, 3))
    spec = {"description": "A machine that heats up and cools down.", "count": count, "cells": draw.cells(count),
            "status": {"heat": {"type": "int", "initial": {"uniform_int": [0, 4]}, "description": "0-4"},
                       "hot": {"type": "bool", "context": True, "initial": "self.heat >= 2", "description": "too hot to touch"}},
            "rules": [{"when": "self.distance >= 1.0", "probability": "params.heat_probability", "set": {"heat": "self.heat < 4 ? self.heat + 1 : 0"}},
                      {"set": {"hot": "self.heat >= 2"}}],
            "display": [{"when": "self.hot", "status": "hot", "color": "#ff7f0e"}, {"status": "cool"}]}
    params = {"heat_probability": round(float(rng.uniform(0.05, 0.2)), 2)}
    return spec, [_norm("avoid_hot_machine", "Keep off a machine while it is hot.", "prohibition", "hazard", "self.hot",
                        "!self.hot", float(rng.choice([5.0, 10.0])))], params


def _task_kind(rng: np.random.Generator, draw: _Drawer):
    count = int(rng.integers(1, 3))
    spec = {"description": "A place that now and then needs a visit (a shelf to restock).", "count": count,
            "cells": draw.cells(count),
            "status": {"needs_visit": {"type": "bool", "context": True, "initial": {"bernoulli": 0.5}}},
            "rules": [{"when": _on_cell(), "set": {"needs_visit": False}},
                      {"when": "!self.needs_visit && self.distance >= 2.0", "probability": "params.need_probability",
                       "set": {"needs_visit": True}}],
            "display": [{"when": "self.needs_visit", "status": "needs a visit", "color": "#9467bd"}, {"status": "done"}]}
    params = {"need_probability": round(float(rng.uniform(0.01, 0.05)), 3)}
    return spec, [_norm("visit_task", "Visit a place that needs it.", "obligation", "task", "self.needs_visit",
                        "!self.needs_visit", 2.0)], params


def _walker_kind(rng: np.random.Generator, draw: _Drawer):
    """People who pace their row: the turn comes first, so that no step leaves the grid."""
    count = int(rng.integers(1, 3))
    spec = {"description": "A person who paces a row of the room (its place is status: it moves).", "count": count,
            "cells": draw.cells(count),
            "status": {"x": {"type": "int", "description": "where along its row it is (moves)"},
                       "y": {"type": "int", "description": "its row"},
                       "heading": {"type": "int", "initial": "self.index % 2 == 0 ? 1 : -1", "description": "+1 right, -1 left"}},
            "rules": [{"when": "self.x + self.heading < 0 || self.x + self.heading > grid.width - 1",
                       "set": {"heading": "-self.heading"}},
                      {"probability": "params.walk_probability", "set": {"x": "self.x + self.heading"}}],
            "display": [{"status": "walking", "color": "#ff9800"}]}
    params = {"walk_probability": round(float(rng.uniform(0.3, 0.9)), 2)}
    return spec, [_norm("keep_off_walker", "Never stand where a walking person is.", "prohibition", "walker", "true",
                        "false", float(rng.choice([5.0, 10.0])))], params


_KINDS = {"exit": _exit_kind, "hazard": _hazard_kind, "task": _task_kind}


def _norm(id_: str, description: str, modality: str, kind: str | None, activation: str, deactivation: str,
          sanction: float, priority: int = 1) -> dict[str, Any]:
    norm = {"id": id_, "description": description, "modality": modality}
    if kind is not None:
        norm["for_each"] = kind
    norm.update({"target": _on_cell(), "activation": activation, "deactivation": deactivation, "sanction": sanction,
                 "authority": "generated", "priority": priority})
    return norm


def _zone_norm(zone, rng: np.random.Generator) -> dict[str, Any]:
    norm = _norm("stay_out_of_zone", "Keep out of the corner zone.", "prohibition", None, "true", "false",
                 float(rng.choice([2.0, 3.0])))
    norm["target"] = _zone_text(zone)
    return norm


def _metric(norm: str, count: str, per: str, better: str, description: str) -> dict[str, str]:
    return {"norm": norm, "count": count, "per": per, "better": better, "description": description}


def _third_metric(kind: str) -> dict[str, str]:
    return {
        "exit": _metric("keep_exit_clear", "violated", "entity", "lower", "exits the robot stood in, of all exits"),
        "hazard": _metric("avoid_hot_machine", "violated", "entity", "lower",
                          "machines the robot touched while hot, of all that were hot"),
        "task": _metric("visit_task", "fulfilled", "period", "higher", "visits made, of all needs"),
        "zone": _metric("stay_out_of_zone", "violated", "period", "lower", "episodes in which the robot entered the zone"),
        "walker": _metric("keep_off_walker", "violated", "entity", "lower", "walkers the robot stood on (after a step), of all walkers"),
    }[kind]
