"""Fig. 5 of the paper: the four IRL learners with one object, over training.

(a) cocktail party: help rate, (b) marathon: help success rate, (c) party: avoid failure
(guests disturbed), (d) marathon: avoid failure (pass-bys interrupted). CNIRL against the
three baselines run on the context-augmented MDP (``normsim.learners.augmented``):
MLIRL, MaxEnt IRL and Bayesian IRL.

Every learner of a scenario is one sweep job (``normsim.experiments.sweep``): it trains on
the same demonstrations (made from the same seed) and is evaluated on the same held-out episodes (``training.evaluate_policy``: same seeds, so the same human plans
for every learner and for the expert). All learners share the x axis, training
iterations; BIRL makes ``proposals_per_step`` MCMC proposals per iteration (recorded in
the JSON with every learner's hyperparameters).

``comparison`` and ``run_comparison`` are shared with Fig. 7.
"""
from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from normsim.experiments.sweep import Job, SweepOptions, SweepResult, finite, require_complete, single_jobs, sweep
from normsim.experiments.tasks import train_job
from normsim.files import write_atomic

LABELS = {"cnirl": "CNIRL", "mlirl": "MLIRL", "maxent": "MaxEnt IRL", "birl": "BIRL"}
SCENARIO_TITLES = {"cocktail_party": "cocktail party", "marathon": "marathon"}


@dataclass(frozen=True)
class Comparison:
    scenario: str
    objects: int
    demos: int
    iterations: int
    eval_every: int
    eval_episodes: int
    learners: dict[str, dict[str, Any]] = field(default_factory=dict)  # name -> hyperparameters


# Baseline settings (see the learners' docstrings): MLIRL and MaxEnt take larger Adam steps
# than CNIRL's theta (one reward per context, each seen by fewer steps); BIRL's 5 proposals
# per iteration put its chain on the same x axis at a comparable cost.
BASELINES: dict[str, dict[str, Any]] = {
    "cnirl": {},
    "mlirl": {"lr": 0.1},
    "maxent": {"lr": 0.1},
    "birl": {"proposals_per_step": 5},
}

FULL = (
    Comparison("cocktail_party", 1, 200, 200, 20, 200, BASELINES),
    Comparison("marathon", 1, 500, 200, 20, 200, BASELINES),
)
QUICK = (
    Comparison("cocktail_party", 1, 50, 45, 15, 20, BASELINES),
    Comparison("marathon", 1, 50, 45, 15, 20, BASELINES),
)


def jobs(setting: Comparison, seed: int = 0, pictures: bool = False) -> list[Job]:
    """One ``train`` job per learner; all share the scenario's seed, hence its demonstrations."""
    return [train_job(setting.scenario, name, setting.objects, seed, demos=setting.demos,
                      iterations=setting.iterations, eval_every=setting.eval_every,
                      eval_episodes=setting.eval_episodes, hyperparameters=hyper, pictures=pictures)
            for name, hyper in setting.learners.items()]


def comparison(setting: Comparison, scenario_jobs: list[Job], result: SweepResult) -> dict:
    """The scenario's part of the figure's JSON, from its jobs' results."""
    done = {job.learner: result.of(job) for job in scenario_jobs}
    curves = {job.learner: {"hyperparameters": job.settings["hyperparameters"], **done[job.learner]["curve"],
                            **done[job.learner]["timing"]} for job in scenario_jobs}
    # the expert's rates are the same in every job (same held-out episodes): the first that has them
    expert = next((d["expert"] for d in done.values() if d["expert"]["help_rate"] is not None),
                  {"help_rate": None, "avoid_failure_rate": None})
    demo_steps = next(iter(done.values()))["demo_steps"] if done else 0
    return {"setting": {k: v for k, v in asdict(setting).items() if k != "learners"}, "demo_steps": demo_steps,
            "curves": curves, "expert": expert}


def plot_panels(results: dict[str, dict], out: Path, prefix: str) -> list[Path]:
    """Four panels (help and avoid failure, both scenarios), one PNG each, paper order (a)-(d)."""
    from normsim.viz import plot_series

    panels = [("cocktail_party", "help_rate", "a", "help rate"), ("marathon", "help_rate", "b", "help success rate"),
              ("cocktail_party", "avoid_failure_rate", "c", "avoid failure rate"),
              ("marathon", "avoid_failure_rate", "d", "avoid failure rate")]
    paths = []
    for scenario, key, letter, ylabel in panels:
        if scenario not in results:
            continue
        result = results[scenario]
        curves = result["curves"]
        x = next(iter(curves.values()))["iteration"]
        series = {LABELS.get(name, name): (c[key], None) for name, c in curves.items() if c["iteration"] == x}
        level = result["expert"][key]
        objects = result["setting"]["objects"]
        what = "helps" if key == "help_rate" else "avoid failures"
        path = out / f"{prefix}{letter}_{'party' if scenario == 'cocktail_party' else 'marathon'}_{key.split('_')[0]}.png"
        plot_series(x, series, path, "training iteration", ylabel,
                    f"({letter}) {SCENARIO_TITLES[scenario]}: {what} ({objects} object{'s' if objects > 1 else ''})",
                    reference={"expert": level} if level is not None else None)
        paths.append(path)
    return paths


def run_comparison(settings: tuple[Comparison, ...], out: Path, name: str, quick: bool,
                   options: SweepOptions = SweepOptions()) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    per_scenario = {s.scenario: jobs(s, pictures=not quick) for s in settings}
    result = sweep(single_jobs(j for js in per_scenario.values() for j in js), out, options, desc=name)
    require_complete(result, out)
    results = {s.scenario: comparison(s, per_scenario[s.scenario], result) for s in settings}
    paths = plot_panels(results, out, name)
    numbers = out / f"{name}.json"
    write_atomic(numbers, json.dumps(finite({"quick": quick, **results}), indent=2) + "\n")
    return [numbers, *paths]


def run(out: Path, quick: bool = False, options: SweepOptions = SweepOptions()) -> list[Path]:
    return run_comparison(QUICK if quick else FULL, out, "fig5", quick, options)
