"""A scenario's headline metrics, computed from norm events as its file declares them (``metrics:``).

They are judged by the norms the scenario file names, whatever norm file the robot follows
(``--set norms=FILE`` changes the robot and the compliance report, not what success means):
``judge(world)`` is the world whose ``NormMonitor`` counts them.

``per: period``: the ``count`` events (fulfilled or violated) over the norm's activation
periods. ``per: entity``: the (episode, entity) pairs with at least one such event over
those whose instance was active at least once. Both read the per-episode, per-instance
counts that ``NormMonitor.episode_counts`` gives, stacked over episodes ([E, K]).
"""
from __future__ import annotations

import weakref

import numpy as np

from normsim.worlds import World, make_world

_JUDGES: "weakref.WeakKeyDictionary[World, World]" = weakref.WeakKeyDictionary()


def judge(world: World) -> World:
    """The world whose norms define the metrics: ``world`` itself unless its norm file was replaced."""
    if world.scenario.judged_by_own_norms:
        return world
    if world not in _JUDGES:
        _JUDGES[world] = make_world(world.scenario.with_own_norms())
    return _JUDGES[world]


def score(world: World, counts: dict[str, np.ndarray]) -> dict[str, float]:
    """Every declared metric (NaN when nothing was counted), from ``judge(world)``'s counts of shape [episodes, K]."""
    k = len(world.instances)
    periods = counts.get("periods", np.zeros((0, k), np.int64))
    blocks = {world.norm_set.norms[n].id: block for n, block in world.norm_blocks}
    rates: dict[str, float] = {}
    for name, metric in world.scenario.metrics.items():
        block = blocks[metric.norm]
        events, opened = counts.get(metric.count, np.zeros_like(periods))[:, block], periods[:, block]
        if metric.per == "period":
            rates[name] = _ratio(events.sum(), opened.sum())
        else:
            rates[name] = _ratio(((events > 0) & (opened > 0)).sum(), (opened > 0).sum())
    return rates


def describe(world: World) -> dict[str, str]:
    """Each metric in words, with the direction that is good (for reports)."""
    return {name: f"{m.description} ({m.better} is better)" for name, m in world.scenario.metrics.items()}


def _ratio(numerator: float, denominator: float) -> float:
    return float(numerator) / float(denominator) if denominator else float("nan")
