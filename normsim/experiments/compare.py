"""``normsim sweep``: learners x scenarios x numbers of objects x seeds, one ``train`` job each.

Each job trains one learner on its own seed's demonstrations and scores it beside the
expert on held-out episodes. The table (``results.json``, ``results.csv``) has one row per
job; the pictures (``sweep_<scenario>.png``) show the last evaluation's help and
avoid-failure rates against the number of objects, mean over seeds with the seeds' range
as a band.
"""
from __future__ import annotations

import csv
import io
import json
import statistics
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Sequence

from normsim.experiments.sweep import Job, SweepOptions, SweepResult, finite, single_jobs, sweep
from normsim.experiments.tasks import train_job
from normsim.files import write_atomic

COLUMNS = ("scenario", "learner", "objects", "seed", "help_rate", "avoid_failure_rate", "expert_help_rate",
           "expert_avoid_failure_rate", "log_likelihood", "seconds_per_iteration", "status")


@dataclass(frozen=True)
class Grid:
    scenarios: Sequence[str]
    learners: Sequence[str]
    objects: Sequence[int]
    seeds: Sequence[int] = (0,)
    demos: int = 100
    iterations: int = 100
    eval_every: int = 0  # 0: evaluate once, after the last iteration
    eval_episodes: int = 50
    hyperparameters: dict[str, dict[str, Any]] = field(default_factory=dict)  # learner -> its hyperparameters
    overrides: dict[str, Any] = field(default_factory=dict)  # the scenarios' --set values, for every job

    def jobs(self) -> list[Job]:
        return [train_job(scenario, learner, n, seed, demos=self.demos, iterations=self.iterations,
                          eval_every=self.eval_every or self.iterations, eval_episodes=self.eval_episodes,
                          hyperparameters=self.hyperparameters.get(learner), overrides=self.overrides)
                for scenario in self.scenarios for learner in self.learners for n in self.objects for seed in self.seeds]


def table(jobs: Sequence[Job], result: SweepResult) -> list[dict[str, Any]]:
    """One row per job: its last evaluation, or its status if it has none."""
    rows = []
    for job in jobs:
        row: dict[str, Any] = {"scenario": job.scenario, "learner": job.learner, "objects": job.objects, "seed": job.seed}
        done = result.of(job)
        if done is None:
            row["status"] = f"failed: {result.failed.get(job.id, 'not run')}"
        else:
            curve = done["curve"]
            last = lambda key: curve[key][-1] if curve[key] else None  # noqa: E731
            for name in done["expert"]:  # every declared metric: the learner's last evaluation and the expert's
                row.update({name: last(name) if name in curve else None, f"expert_{name}": done["expert"][name]})
            row.update(log_likelihood=last("log_likelihood"),
                       seconds_per_iteration=done["timing"]["seconds_per_iteration"], status="done")
        rows.append(row)
    return rows


def columns(rows: Sequence[dict[str, Any]]) -> tuple[str, ...]:
    """``COLUMNS``, with every further declared metric (a scenario's third) and its expert's value before the log-likelihood."""
    extra = [k for r in rows for k in r if k.endswith("_rate") and not k.startswith("expert_") and k not in COLUMNS]
    extra = list(dict.fromkeys(extra))
    at = COLUMNS.index("log_likelihood")
    return (*COLUMNS[:at], *(c for name in extra for c in (name, f"expert_{name}")), *COLUMNS[at:])


def _band(values: list[float]) -> tuple[float, float, float]:
    return statistics.fmean(values), min(values), max(values)


def plot(rows: list[dict[str, Any]], out: Path) -> list[Path]:
    """Per scenario: help and avoid failure against objects, mean over seeds, the seeds' range shaded."""
    from normsim.viz import plot_series

    paths = []
    for scenario in dict.fromkeys(r["scenario"] for r in rows):
        mine = [r for r in rows if r["scenario"] == scenario and r["status"] == "done"]
        objects = sorted({r["objects"] for r in mine})
        if not objects:
            continue
        for key, what in (("help_rate", "help"), ("avoid_failure_rate", "avoid")):
            series = {}
            for who in [*dict.fromkeys(r["learner"] for r in mine), "expert"]:
                column = key if who != "expert" else f"expert_{key}"
                source = mine if who == "expert" else [r for r in mine if r["learner"] == who]
                points = [[r[column] for r in source if r["objects"] == n and r[column] is not None] for n in objects]
                if not all(points):
                    continue
                mean, low, high = zip(*(_band(p) for p in points))
                series[who] = (list(mean), [[m - lo for m, lo in zip(mean, low)], [hi - m for m, hi in zip(mean, high)]])
            path = out / f"sweep_{Path(scenario).stem}_{what}.png"
            seeds = len({r["seed"] for r in mine})
            plot_series(objects, series, path, "objects", key.replace("_", " "),
                        f"{Path(scenario).stem}: {key.replace('_', ' ')} after training ({seeds} seed{'s' * (seeds > 1)})",
                        dashed=("expert",))
            paths.append(path)
    return paths


def run(grid: Grid, out: str | Path, options: SweepOptions = SweepOptions()) -> tuple[list[Path], SweepResult]:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    jobs = grid.jobs()
    result = sweep(single_jobs(jobs), out, options, desc="sweep")
    rows = table(jobs, result)
    numbers, sheet = out / "results.json", out / "results.csv"
    write_atomic(numbers, json.dumps(finite({"grid": grid.__dict__, "rows": rows}), indent=1, default=list) + "\n")
    text = io.StringIO()
    writer = csv.DictWriter(text, fieldnames=columns(rows), extrasaction="ignore", lineterminator="\n")
    writer.writeheader()
    writer.writerows(rows)
    write_atomic(sheet, text.getvalue())
    return [numbers, sheet, *plot(rows, out)], result
