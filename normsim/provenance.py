"""What a file was made from: digests of scenarios, demonstrations and learner settings, and a
world's shape, so that inputs that do not belong together are refused by name.

Worlds are read only through ``world.scenario`` (name, objects, resolved YAML, norm file),
``world.kinds``, ``world.context_columns`` and ``world.mdp``.
"""
from __future__ import annotations

import hashlib
import json
from typing import Any

import numpy as np

from normsim.files import FileRefused, read_regular

MAX_NORM_BYTES = 1024 * 1024  # as the YAML loader allows


def _sha(*parts: bytes) -> str:
    digest = hashlib.sha256()
    for part in parts:
        digest.update(len(part).to_bytes(8, "little"))
        digest.update(part)
    return digest.hexdigest()[:16]


def scenario_digest(scenario: Any) -> str:
    """The resolved scenario (overrides applied, display colours left out) and the bytes of its norm file."""
    try:
        norms = read_regular(scenario.norms_path, MAX_NORM_BYTES)
    except FileRefused:
        norms = b""
    return _sha(scenario.task_yaml().encode("utf-8"), norms)


def demos_digest(demos: Any) -> str:
    """The demonstrations' steps (offsets, states, contexts, actions), wherever they were stored."""
    return _sha(*(np.ascontiguousarray(getattr(demos, key)).tobytes()
                  for key in ("offsets", "states", "contexts", "actions")))


def learner_digest(name: str, seed: int, hyperparameters: dict[str, Any]) -> str:
    return _sha(json.dumps({"learner": name, "seed": seed, "hyperparameters": hyperparameters},
                           sort_keys=True, default=str).encode("utf-8"))


def world_shape(world: Any) -> dict[str, Any]:
    """What a model or demonstration must share with a world to be used on it."""
    return {"scenario": world.scenario.name, "objects": world.scenario.objects,
            "entities": ", ".join(k.describe() for k in world.kinds.values()),
            "states": world.mdp.n_states, "actions": world.mdp.n_actions, "context_size": len(world.context_columns),
            "context_columns": list(world.context_columns)}


def describe(shape: dict[str, Any]) -> str:
    """``cocktail_party with 2 guests``."""
    return f"{shape.get('scenario')} with {shape.get('entities', shape.get('objects'))}"


def shape_mismatch(recorded: dict[str, Any], world: Any) -> str | None:
    """``trained on X; this is Y`` when a recorded shape is not this world's, else None."""
    here = world_shape(world)
    differs = [key for key in here if key in recorded and recorded[key] != here[key]]
    if not differs:
        return None
    shown = [k for k in differs if k != "context_columns"]
    detail = "" if {"scenario", "objects"} & set(differs) or not shown else f" ({', '.join(f'{k} {recorded[k]} vs {here[k]}' for k in shown)})"
    return f"{describe(recorded)}; this is {describe(here)}{detail}"


def demos_provenance(world: Any) -> dict[str, Any]:
    """Stored with demonstrations: the world's shape and the digest of its scenario and norm files."""
    return {**world_shape(world), "scenario_digest": scenario_digest(world.scenario)}
