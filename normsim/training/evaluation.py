"""A learned policy's rates beside the expert's, on the same held-out episodes."""
from __future__ import annotations

from collections import OrderedDict
from typing import Any

from normsim.evaluation.rollout import EVAL_SEED_OFFSET, rollout
from normsim.worlds import World


def evaluate_policy(world: World, policy: Any, episodes: int, seed: int, progress: bool = False) -> dict[str, Any]:
    """The policy's and the expert's rates on the same held-out episodes (same human plans)."""
    eval_seed = seed + EVAL_SEED_OFFSET
    learned = rollout(world, policy, episodes=episodes, seed=eval_seed, progress=progress)
    expert = expert_rates(world, episodes, eval_seed)
    return {
        **{k: v for k, v in learned.metrics.items()},
        **{f"expert_{k}": expert[k] for k in learned.metrics},  # every declared metric, the expert's beside it
        "episodes": episodes,
        "norms": learned.norms,
        "expert_norms": expert["norms"],
    }


# The expert's rates on the evaluation episodes, the same at every evaluation of a run and across the
# runs of a sweep: kept for the last EXPERT_RATES_KEPT (world, episodes, seed), oldest dropped first.
EXPERT_RATES_KEPT = 128  # a few kB each
_EXPERT_RATES: OrderedDict[tuple[str, str, int, int], dict[str, Any]] = OrderedDict()


def expert_rates(world: World, episodes: int, seed: int) -> dict[str, Any]:
    """The expert's metrics and norm tallies on ``episodes`` episodes from ``seed``, remembered by what they
    depend on: the scenario as resolved (overrides applied), the norms the world was built with, episodes, seed."""
    key = (world.scenario.resolved_yaml(), world.norm_set.model_dump_json(), episodes, seed)
    if key in _EXPERT_RATES:
        _EXPERT_RATES.move_to_end(key)
        return _EXPERT_RATES[key]
    result = rollout(world, episodes=episodes, seed=seed)
    _EXPERT_RATES[key] = rates = {**result.metrics, "norms": result.norms}
    while len(_EXPERT_RATES) > EXPERT_RATES_KEPT:
        _EXPERT_RATES.popitem(last=False)
    return rates
