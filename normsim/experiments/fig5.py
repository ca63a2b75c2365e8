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
    extra_seeds: dict[str, tuple[int, ...]] = field(default_factory=dict)  # name -> seeds run besides seed 0 (their range)


# Baseline settings (see the learners' docstrings): MLIRL and MaxEnt take larger Adam steps
# than CNIRL's theta (one reward per context, each seen by fewer steps); BIRL's 5 proposals
# per iteration put its chain on the same x axis at a comparable cost.
BASELINES: dict[str, dict[str, Any]] = {
    "cnirl": {},
    "mlirl": {"lr": 0.1},
    "maxent": {"lr": 0.1},
    "birl": {"proposals_per_step": 5},
}

# BIRL's chain varies most from seed to seed (marathon help 0.88 on one seed, 0.67 on another): its rows are
# given over seeds 0, 1 and 2 (each seed draws the demonstrations, the chain and the held-out episodes), the
# curve of seed 0 with the seeds' range as a band, and each seed's last rates in the JSON.
SEEDED = {"birl": (1, 2)}
FULL = (
    Comparison("cocktail_party", 1, 200, 200, 20, 200, BASELINES, SEEDED),
    Comparison("marathon", 1, 500, 200, 20, 200, BASELINES, SEEDED),
)
QUICK = (
    Comparison("cocktail_party", 1, 50, 45, 15, 20, BASELINES, SEEDED),
    Comparison("marathon", 1, 50, 45, 15, 20, BASELINES, SEEDED),
)


def jobs(setting: Comparison, seed: int = 0, pictures: bool = False) -> list[Job]:
    """One ``train`` job per learner; all share the scenario's seed, hence its demonstrations."""
    return [train_job(setting.scenario, name, setting.objects, seed, demos=setting.demos,
                      iterations=setting.iterations, eval_every=setting.eval_every,
                      eval_episodes=setting.eval_episodes, hyperparameters=hyper, pictures=pictures)
            for name, hyper in setting.learners.items()]


def seed_jobs(setting: Comparison, pictures: bool = False) -> list[Job]:
    """The extra seeds' jobs of the learners in ``setting.extra_seeds``."""
    return [job for seed in sorted({s for seeds in setting.extra_seeds.values() for s in seeds})
            for job in jobs(setting, seed, pictures) if seed in setting.extra_seeds.get(job.learner, ())]


def _over_seeds(key_jobs: list[Job], result: SweepResult) -> dict:
    """Per learner run on several seeds: each seed's last rates, their range, and per iteration the range (band)."""
    found: dict[str, dict] = {}
    for job in key_jobs:
        curve = result.of(job)["curve"]
        entry = found.setdefault(job.learner, {"seeds": [], "last": {}, "curves": {}})
        entry["seeds"].append(job.seed)
        entry["last"][str(job.seed)] = {k: curve[k][-1] if curve[k] else None for k in ("help_rate", "avoid_failure_rate")}
        entry["curves"][str(job.seed)] = {k: curve[k] for k in ("iteration", "help_rate", "avoid_failure_rate")}
    for entry in found.values():
        for key in ("help_rate", "avoid_failure_rate"):
            values = [v[key] for v in entry["last"].values() if v[key] is not None]
            entry.setdefault("range", {})[key] = [min(values), max(values)] if values else None
    return found


def comparison(setting: Comparison, scenario_jobs: list[Job], result: SweepResult, extra: list[Job] = ()) -> dict:
    """The scenario's part of the figure's JSON, from its jobs' results (``extra``: other seeds' jobs)."""
    done = {job.learner: result.of(job) for job in scenario_jobs}
    curves = {job.learner: {"hyperparameters": job.settings["hyperparameters"], **done[job.learner]["curve"],
                            **done[job.learner]["timing"]} for job in scenario_jobs}
    seeded = _over_seeds([*(j for j in scenario_jobs if j.learner in setting.extra_seeds), *extra], result)
    # the expert's rates are the same in every job (same held-out episodes): the first that has them
    expert = next((d["expert"] for d in done.values() if d["expert"]["help_rate"] is not None),
                  {"help_rate": None, "avoid_failure_rate": None})
    demo_steps = next(iter(done.values()))["demo_steps"] if done else 0
    return {"setting": {k: v for k, v in asdict(setting).items() if k != "learners"}, "demo_steps": demo_steps,
            "curves": curves, "expert": expert, "over_seeds": seeded}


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
        series = {LABELS.get(name, name): (c[key], _band(result.get("over_seeds", {}).get(name), key, c[key]))
                  for name, c in curves.items() if c["iteration"] == x}
        level = result["expert"][key]
        objects = result["setting"]["objects"]
        what = "helps" if key == "help_rate" else "avoid failures"
        path = out / f"{prefix}{letter}_{'party' if scenario == 'cocktail_party' else 'marathon'}_{key.split('_')[0]}.png"
        plot_series(x, series, path, "training iteration", ylabel,
                    f"({letter}) {SCENARIO_TITLES[scenario]}: {what} ({objects} object{'s' if objects > 1 else ''})",
                    reference={"expert": level} if level is not None else None)
        paths.append(path)
    return paths


def _band(seeded: dict | None, key: str, values: list) -> list[list[float]] | None:
    """[below, above] the seed-0 curve: the range over the seeds at each iteration (None: one seed)."""
    if not seeded or len(seeded["curves"]) < 2:
        return None
    runs = [c[key] for c in seeded["curves"].values() if len(c[key]) == len(values)]
    if len(runs) < 2 or any(v is None for run in runs for v in run):
        return None
    low, high = [min(col) for col in zip(*runs)], [max(col) for col in zip(*runs)]
    return [[max(v - lo, 0.0) for v, lo in zip(values, low)], [max(hi - v, 0.0) for v, hi in zip(values, high)]]


def run_comparison(settings: tuple[Comparison, ...], out: Path, name: str, quick: bool,
                   options: SweepOptions = SweepOptions()) -> list[Path]:
    out.mkdir(parents=True, exist_ok=True)
    per_scenario = {s.scenario: jobs(s, pictures=not quick) for s in settings}
    extra = {s.scenario: seed_jobs(s) for s in settings}
    every = [*(j for js in per_scenario.values() for j in js), *(j for js in extra.values() for j in js)]
    result = sweep(single_jobs(every), out, options, desc=name)
    require_complete(result, out)
    results = {s.scenario: comparison(s, per_scenario[s.scenario], result, extra[s.scenario]) for s in settings}
    paths = plot_panels(results, out, name)
    numbers = out / f"{name}.json"
    write_atomic(numbers, json.dumps(finite({"quick": quick, **results}), indent=2) + "\n")
    return [numbers, *paths]


def run(out: Path, quick: bool = False, options: SweepOptions = SweepOptions()) -> list[Path]:
    return run_comparison(QUICK if quick else FULL, out, "fig5", quick, options)
