"""Fig. 4 of the paper: CNIRL's behaviour over training against the expert.

(a) cocktail party: help rate; (b) marathon: help success; (c) marathon: avoid failure.
The paper plots the party's average number of helps per episode; normsim plots the
help rate (helps / wants that arose), which is the same count normalised.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from normsim.evaluation.rollout import rollout
from normsim.ontology import write_atomic
from normsim.training import TrainConfig, train
from normsim.worlds import make_world


@dataclass(frozen=True)
class Setting:
    scenario: str
    objects: int
    demos: int
    iterations: int
    eval_every: int
    eval_episodes: int


FULL = (Setting("cocktail_party", 2, 200, 300, 10, 200), Setting("marathon", 5, 500, 300, 10, 200))
QUICK = (Setting("cocktail_party", 2, 60, 60, 15, 30), Setting("marathon", 2, 60, 60, 15, 30))


def learning_curve(setting: Setting, out: Path, seed: int = 0) -> dict:
    """Demonstrations, then CNIRL with held-out evaluation every ``eval_every`` iterations."""
    world = make_world(setting.scenario, objects=setting.objects)
    demos = rollout(world, episodes=setting.demos, seed=seed, record=True, progress=True).demos
    rows: list[dict] = []
    config = TrainConfig(iterations=setting.iterations, seed=seed, eval_every=setting.eval_every,
                         eval_episodes=setting.eval_episodes)
    train(world, demos, out / f"{setting.scenario}_model", config, on_row=rows.append)
    evaluated = [r for r in rows if "help_rate" in r]
    return {
        "setting": setting.__dict__,
        "iteration": [r["iteration"] for r in evaluated],
        "log_likelihood": [r["log_likelihood"] for r in evaluated],
        "help_rate": [r["help_rate"] for r in evaluated],
        "avoid_failure_rate": [r["avoid_failure_rate"] for r in evaluated],
        "expert_help_rate": evaluated[-1]["expert_help_rate"] if evaluated else None,
        "expert_avoid_failure_rate": evaluated[-1]["expert_avoid_failure_rate"] if evaluated else None,
    }


def run(out: Path, quick: bool = False) -> list[Path]:
    from normsim.viz import plot_series

    out.mkdir(parents=True, exist_ok=True)
    party, marathon = (learning_curve(s, out) for s in (QUICK if quick else FULL))
    panels = [
        (party, "help_rate", "fig4a_party_help.png", "help rate", "(a) cocktail party: helps"),
        (marathon, "help_rate", "fig4b_marathon_help.png", "help success rate", "(b) marathon: help success"),
        (marathon, "avoid_failure_rate", "fig4c_marathon_avoid.png", "avoid failure rate", "(c) marathon: avoid failure"),
    ]
    paths = []
    for curve, key, name, ylabel, title in panels:
        objects = curve["setting"]["objects"]
        plot_series(curve["iteration"], {"CNIRL": (curve[key], None)}, out / name, "training iteration", ylabel,
                    f"{title} ({objects} objects)", reference={"expert": curve[f"expert_{key}"]})
        paths.append(out / name)
    numbers = out / "fig4.json"
    write_atomic(numbers, json.dumps({"quick": quick, "cocktail_party": party, "marathon": marathon}, indent=2) + "\n")
    return [numbers, *paths]
