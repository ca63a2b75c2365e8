"""Building a learner from its name and ``--hp`` settings, each checked before the learner is built."""
from __future__ import annotations

import operator
from typing import Any, Callable

import numpy as np

from normsim.errors import CheckpointError, NormsimError
from normsim.learners import Learner, get_learner
from normsim.learners.settings import BOUND, Setting, learner_settings, unknown_setting
from normsim.worlds import World

MAX_NETWORK_GIB = 2.0  # a learner's networks with their gradients and optimiser state, estimated before one is built


def build_learner(world: World, name: str, seed: int, hyperparameters: dict[str, Any], source: str | None = None) -> Learner:
    """The learner ``name``; a bad name or hyperparameter is the command line's fault, or ``source``'s
    (the ``model.json`` they were read from) when given."""
    def fail(field: str, message: str) -> NormsimError:
        if source is None:
            return NormsimError(message, field=f"--{'learner' if field == 'learner' else 'hp'}")
        return CheckpointError(message, file=source, field=field)

    try:
        cls = get_learner(name)
    except ValueError as error:
        raise fail("learner", str(error)) from None
    if not isinstance(hyperparameters, dict) or not all(isinstance(k, str) for k in hyperparameters):
        raise fail("hyperparameters", f"{name}: hyperparameters must map names to values, got {str(hyperparameters)[:120]}")
    unknown = unknown_setting(cls, hyperparameters)  # a typo named, with the valid names
    if unknown:
        raise fail("hyperparameters", f"{name}: {unknown}")
    refused = check_learner_settings(name, hyperparameters, fail)
    if refused is not None:
        raise refused
    settings = _settings(cls)
    hidden = hyperparameters.get("hidden", settings["hidden"].default if "hidden" in settings else None)
    if isinstance(hidden, (list, tuple)) and hidden:
        gib = network_gib(world.problem(), [int(h) for h in hidden])
        if gib > MAX_NETWORK_GIB:
            raise fail("hyperparameters", f"{name}: hidden: layers {list(hidden)[:4]} would need ~{gib:,.1f} GiB for the "
                                          f"networks and their training state, more than the {MAX_NETWORK_GIB:g} GiB allowed")
    try:
        return cls(world.problem(), seed=seed, **hyperparameters)
    except (TypeError, ValueError) as error:  # an unknown name, or a value the learner refuses
        raise fail("hyperparameters", f"{name}: {error}") from None


def check_learner_settings(name: str, hyperparameters: dict[str, Any],
                           fail: Callable[[str, str], NormsimError] | None = None) -> NormsimError | None:
    """A known learner and hyperparameters of the types and ranges it takes (checked without a world,
    as a sweep does before its first job); the error to raise, or None."""
    fail = fail or (lambda field, message: NormsimError(message, field=f"--{'learner' if field == 'learner' else 'hp'}"))
    try:
        cls = get_learner(name)
    except ValueError as error:
        return fail("learner", str(error))
    refused = settings_problem(cls, hyperparameters)
    return fail("hyperparameters", f"{name}: {refused[0]}: {refused[1]}") if refused else None


def settings_problem(cls: type, hyperparameters: dict[str, Any]) -> tuple[str, str] | None:
    """The first setting of ``cls`` that ``hyperparameters`` give a value it does not take, and why; or None
    (names it does not declare are ``unknown_setting``'s to word)."""
    settings = _settings(cls)
    for key, value in hyperparameters.items():
        problem = _hyperparameter_problem(value, settings[key]) if key in settings else None
        if problem:
            return key, problem
    return None


def network_gib(problem: Any, hidden: list[int]) -> float:
    """An upper estimate of a network's memory with ``hidden`` layers: weights, gradients and two Adam moments
    in float64, the input as wide as the state one-hot, context and activation input together."""
    inputs = problem.mdp.n_states + problem.context_size + problem.activation_size
    outputs = problem.n_rewards + problem.mdp.n_actions
    sizes = [inputs, *hidden, outputs]
    parameters = sum((a + 1) * b for a, b in zip(sizes, sizes[1:]))
    return 4 * 8 * parameters / 2**30


# Hyperparameters are checked against the type of their default in the learner's constructor, and
# against the bounds the class declares (its docstring's Settings:, or ``setting_bounds``): a learner would
# otherwise fail deep inside training, or not at all.
_HOLDS = {">": operator.gt, ">=": operator.ge, "<": operator.lt, "<=": operator.le}


def _settings(cls: type) -> dict[str, Setting]:
    """Every setting of the learner (its constructors' keywords), by name."""
    return {setting.name: setting for setting in learner_settings(cls)}


def _bound_problem(bound: str, x: float) -> str | None:
    """``must be > 0, got -1`` where ``x`` is outside ``bound`` (an operator and a number), else None."""
    found = BOUND.fullmatch(bound.strip())
    if found is None:
        raise ValueError(f"a setting's bound must be an operator (>, >=, <, <=) and a number, got {bound!r}")
    op, limit = found[1], float(found[2])
    return None if _HOLDS[op](x, limit) else f"must be {op} {found[2]}, got {x}"


def _hyperparameter_problem(value: Any, setting: Setting) -> str | None:
    """Why ``value`` is no valid value of ``setting`` (by its default's type and its declared bound), or None."""
    default = setting.default

    def number_problem(x: Any, integer: bool) -> str | None:
        if isinstance(x, bool) or not isinstance(x, (int, float)) or (integer and not isinstance(x, int)):
            return f"must be {'an integer' if integer else 'a number'}, got {str(x)[:40]!r}"
        if not np.isfinite(x):
            return f"must be finite, got {x}"
        return _bound_problem(setting.bound, x) if setting.bound else None

    if default == "auto":  # a setting chosen by the world's shape, or given: the learner checks which values it takes
        return None
    if isinstance(default, bool):
        return None if isinstance(value, bool) else f"must be true or false, got {str(value)[:40]!r}"
    if isinstance(default, (int, float)):
        return number_problem(value, integer=isinstance(default, int))
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)) or not value:
            return f"must be a non-empty list, got {str(value)[:40]!r}"
        return next((p for p in (number_problem(v, isinstance(default[0], int) if default else False) for v in value) if p), None)
    if isinstance(default, str) and not isinstance(value, str):
        return f"must be text, got {str(value)[:40]!r}"
    return None
