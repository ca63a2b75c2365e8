"""What one sweep job does, by ``Job.task``: pure functions of the job (and a folder for its files).

``train``          demonstrations of the expert, then the learner trained on them with a
                   held-out evaluation every ``eval_every`` iterations (Fig. 4, 5, 7, ``normsim sweep``)
``iteration_time`` demonstrations, then seconds per training iteration (Fig. 6)

Each job makes its own world and its own demonstrations from its seed: the same seed gives
the same demonstrations wherever the job runs, and jobs share nothing. What depends on
the machine (seconds) is kept under ``"timing"``; the rest is equal across executors.
A result with a true ``"stop"`` ends its chain (``sweep.run_sweep``).
"""
from __future__ import annotations

import statistics
import time
from pathlib import Path
from typing import Any, Callable

from normsim.errors import NormsimError
from normsim.evaluation.rollout import rollout
from normsim.experiments.jobs import Job
from normsim.worlds import make_world


def world_and_demos(job: Job):
    world = make_world(job.scenario, objects=job.objects, **dict(job.settings.get("overrides", {})))
    demos = rollout(world, episodes=job.settings["demos"], seed=job.seed, record=True).demos
    return world, demos


def train_job(scenario: str, learner: str, objects: int, seed: int, *, demos: int, iterations: int, eval_every: int,
              eval_episodes: int, hyperparameters: dict[str, Any] | None = None, pictures: bool = False,
              overrides: dict[str, Any] | None = None) -> Job:
    """A ``train`` job: the one place that spells out the settings ``train_task`` reads
    (``overrides``: the scenario's ``--set`` values, recorded only when given, so other jobs keep their ids)."""
    settings = {"demos": demos, "iterations": iterations, "eval_every": eval_every, "eval_episodes": eval_episodes,
                "hyperparameters": dict(hyperparameters or {}), "pictures": pictures}
    if overrides:
        settings["overrides"] = dict(overrides)
    return Job("train", scenario, learner, objects, seed, settings)


def train_task(job: Job, workdir: Path) -> dict[str, Any]:
    """Learning curve of one learner: rates of the learned policy and of the expert on held-out episodes."""
    from normsim.training import TrainConfig, train

    s = job.settings
    world, demos = world_and_demos(job)
    iterations = s["iterations"]
    config = TrainConfig(learner=job.learner, iterations=iterations, seed=job.seed, eval_every=s["eval_every"],
                         eval_episodes=s["eval_episodes"], hyperparameters=tuple(sorted(s.get("hyperparameters", {}).items())),
                         checkpoint_every=max(iterations, 1), pictures=s.get("pictures", False), progress=False)
    rows: list[dict] = []
    start = time.perf_counter()
    train(world, demos, workdir, config, on_row=rows.append)
    wall = time.perf_counter() - start
    evaluated = [r for r in rows if "help_rate" in r]
    last = evaluated[-1] if evaluated else {}
    return {
        "demo_steps": demos.n_steps,
        "curve": {key: [r.get(key) for r in evaluated] for key in ("iteration", "log_likelihood", *world.scenario.metrics)},
        "expert": {name: last.get(f"expert_{name}") for name in world.scenario.metrics},  # every declared metric
        "timing": {"seconds_per_iteration": sum(r["seconds"] for r in rows) / max(len(rows), 1), "wall_seconds": wall},
    }


def time_learner(world, demos, name: str, timed: int, budget: float, hyperparameters: dict[str, Any] | None = None,
                 seed: int = 0) -> dict[str, Any]:
    """One measurement: setup, the first (build) iteration, one warm-up, then at least ``timed``
    iterations and at least ``budget / 2`` seconds of them (at most 50), reported by their mean."""
    from normsim.learners import get_learner

    learner = get_learner(name)(world.problem(), seed=seed, **(hyperparameters or {}))
    start = time.perf_counter()
    learner.setup(demos)
    setup = time.perf_counter() - start
    start = time.perf_counter()
    learner.train_step()  # builds the augmented transitions on first use; starts BIRL's chain
    first = time.perf_counter() - start
    samples: list[float] = []
    while True:  # samples[0] is the warm-up
        start = time.perf_counter()
        learner.train_step()
        samples.append(time.perf_counter() - start)
        timed_samples = samples[1:]
        spent = sum(timed_samples)
        if len(timed_samples) >= timed and (spent >= budget / 2 or len(timed_samples) >= 50):
            break
        if len(samples) >= 2 and sum(samples) > 3 * budget:  # clearly over budget: enough
            break
    row: dict[str, Any] = {"objects": world.scenario.objects, "seconds": statistics.fmean(timed_samples),
                           "median_seconds": statistics.median(timed_samples), "iterations_timed": len(timed_samples),
                           "setup_seconds": setup, "first_seconds": first, "stopped": None}
    aug = getattr(learner, "aug", None)
    if aug is not None:
        row.update(augmented_states=aug.n_states, contexts=aug.n_contexts, transition_entries=aug.n_entries(),
                   representation=aug.representation)
    else:
        row.update(reward_functions=world.problem().n_rewards)
    return row


def iteration_time_task(job: Job, workdir: Path) -> dict[str, Any]:
    """Seconds per iteration at ``job.objects``; stops the chain past the time budget or the memory guard."""
    s = job.settings
    hyper = dict(s.get("hyperparameters", {}))
    world, demos = world_and_demos(job)
    try:
        row = time_learner(world, demos, job.learner, s["timed"], s["budget"], hyper, job.seed)
    except NormsimError as error:  # the augmented MDP's memory guard
        if error.field not in ("max_states", "max_bytes"):
            raise
        what = "state space" if error.field == "max_states" else f"transitions > {hyper.get('max_gib', 0):g} GiB"
        reason = f"memory guard ({what})"
        return {"timing": {"objects": job.objects, "seconds": None, "stopped": reason, "detail": error.message},
                "stop": reason}
    over = row["seconds"] > s["budget"]
    return {"timing": row, "stop": f"time budget ({row['seconds']:.1f} s > {s['budget']:g} s)" if over else None}


TASKS: dict[str, Callable[[Job, Path], dict[str, Any]]] = {"train": train_task, "iteration_time": iteration_time_task}


def _number(x: Any) -> bool:
    return x is None or (isinstance(x, (int, float)) and not isinstance(x, bool))


def _numbers(group: Any, keys: tuple[str, ...], lists: bool = False) -> bool:
    return isinstance(group, dict) and all(
        key in group and (isinstance(group[key], list) and all(map(_number, group[key])) if lists else _number(group[key]))
        for key in keys)


# What a saved result must hold for the figures to read it; a resumed sweep runs a job again otherwise.
RESULT_CHECKS: dict[str, Callable[[dict[str, Any]], bool]] = {
    "train": lambda r: (_numbers(r.get("curve"), ("iteration", "log_likelihood", "help_rate", "avoid_failure_rate"), lists=True)
                        and _numbers(r.get("expert"), ("help_rate", "avoid_failure_rate"))
                        and _numbers(r.get("timing"), ("seconds_per_iteration", "wall_seconds"))
                        and _number(r.get("demo_steps"))),
    "iteration_time": lambda r: (_numbers(r.get("timing"), ("objects", "seconds"))
                                 and (r.get("stop") is None or isinstance(r.get("stop"), str))),
}
