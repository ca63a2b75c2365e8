"""Fig. 6 of the paper: seconds per training iteration against the number of objects.

For each scenario and learner, the number of objects N grows until the learner's
iteration passes the time budget (``budget`` seconds: 10 in full mode, 0.5 in quick
mode) or its context-augmented state space passes the memory guard
(``normsim.learners.augmented``: ``max_states`` / ``max_gib``); the baselines (MLIRL,
MaxEnt IRL, BIRL) run on S x C with |C| = k^N, CNIRL on S with K = 2N + 1 reward
functions. Where a learner stops, the JSON gets ``{"objects": n, "seconds": null,
"stopped": reason}`` (``n`` the first size not measured), drawn by ``viz.plot_scaling``.

Measurement: for each N, demonstrations of the expert (``demos`` episodes, the same for
every learner), ``setup`` (for the baselines: estimating the context model; the first
iteration builds the transitions, timed apart as ``first_seconds``), one warm-up
iteration, then the mean of at least ``timed`` iterations and at least ``budget / 2``
seconds of them (``time.perf_counter``; the median is kept too). One
iteration is each learner's ``train_step``: CNIRL and MLIRL one soft value iteration
plus its adjoint, MaxEnt one soft value iteration plus the forward visitation, BIRL one
PolicyWalk proposal with its policy iteration. Torch runs on one thread (as the CLI
sets it): timings then do not depend on what else shares the machine's cores.
``growth`` in the JSON lists t(N+1)/t(N) for consecutive measured N.

``benchmarks/scaling.py`` runs the same measurement from the command line.
"""
from __future__ import annotations

import json
import platform
import statistics
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import torch

from normsim.errors import NormsimError
from normsim.evaluation.rollout import rollout
from normsim.ontology import write_atomic
from normsim.worlds import make_world

# Series of the figure: label -> (learner, hyperparameters). The baselines use their default
# (sparse) transitions; the full run adds BIRL on the factored ones (what Fig. 7 runs).
SERIES: dict[str, tuple[str, dict[str, Any]]] = {
    "CNIRL": ("cnirl", {}), "MLIRL": ("mlirl", {}), "MaxEnt IRL": ("maxent", {}), "BIRL": ("birl", {}),
}
FULL_SERIES = {**SERIES, "BIRL (factored)": ("birl", {"representation": "factored"})}


@dataclass(frozen=True)
class ScalingSetting:
    budget: float  # seconds per iteration past which a learner stops growing
    baseline_objects: tuple[int, ...]
    cnirl_objects: tuple[int, ...]
    demos: int
    timed: int
    max_gib: float  # the augmented MDP's memory guard


FULL = ScalingSetting(budget=10.0, baseline_objects=tuple(range(1, 16)), demos=50, timed=5, max_gib=6.0,
                      cnirl_objects=(1, 2, 3, 4, 5, 6, 8, 10, 12, 15, 20))
QUICK = ScalingSetting(budget=0.5, baseline_objects=tuple(range(1, 9)), demos=10, timed=2, max_gib=1.0,
                       cnirl_objects=(1, 2, 5, 10, 20))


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
    row: dict[str, Any] = {"objects": world.n_entities, "seconds": statistics.fmean(timed_samples),
                           "median_seconds": statistics.median(timed_samples), "iterations_timed": len(timed_samples),
                           "setup_seconds": setup, "first_seconds": first, "stopped": None}
    aug = getattr(learner, "aug", None)
    if aug is not None:
        row.update(augmented_states=aug.n_states, contexts=aug.n_contexts, transition_entries=aug.n_entries(),
                   representation=aug.representation)
    else:
        row.update(reward_functions=world.problem().n_rewards)
    return row


def scaling(scenario: str, setting: ScalingSetting, series: dict[str, tuple[str, dict[str, Any]]] | None = None,
            seed: int = 0, log=print) -> dict[str, list[dict]]:
    """``{label: rows}`` for one scenario (see the module docstring)."""
    series = SERIES if series is None else series
    demos_cache: dict[int, Any] = {}

    def world_and_demos(n: int):
        if n not in demos_cache:
            world = make_world(scenario, objects=n)
            demos_cache[n] = (world, rollout(world, episodes=setting.demos, seed=seed, record=True).demos)
        return demos_cache[n]

    results: dict[str, list[dict]] = {}
    for label, (name, hyper) in series.items():
        objects = setting.cnirl_objects if name == "cnirl" else setting.baseline_objects
        hyper = dict(hyper)
        if name != "cnirl":
            hyper.setdefault("max_gib", setting.max_gib)
        rows: list[dict] = []
        for i, n in enumerate(objects):
            world, demos = world_and_demos(n)
            try:
                row = time_learner(world, demos, name, setting.timed, setting.budget, hyper, seed)
            except NormsimError as error:  # the augmented MDP's memory guard
                what = "state space" if error.field == "max_states" else f"transitions > {setting.max_gib:g} GiB"
                rows.append({"objects": n, "seconds": None, "stopped": f"memory guard ({what})", "detail": error.message})
                log(f"{scenario} {label} N={n}: stopped, {error.message}")
                break
            rows.append(row)
            log(f"{scenario} {label} N={n}: {row['seconds']:.4f} s/iteration")
            if row["seconds"] > setting.budget:
                if i + 1 < len(objects):
                    rows.append({"objects": objects[i + 1], "seconds": None,
                                 "stopped": f"time budget ({row['seconds']:.1f} s > {setting.budget:g} s)",
                                 "detail": f"{row['seconds']:.3f} s per iteration at N={n}"})
                break
        results[label] = rows
    return results


def growth(rows: list[dict]) -> list[dict]:
    """t(N') / t(N) for consecutive measured sizes (per object when they are more than one apart)."""
    measured = [(r["objects"], r["seconds"]) for r in rows if r.get("seconds")]
    out = []
    for (n0, t0), (n1, t1) in zip(measured, measured[1:]):
        ratio = t1 / t0 if t0 > 0 else None
        out.append({"from": n0, "to": n1, "ratio": ratio,
                    "per_object": ratio ** (1 / (n1 - n0)) if ratio and n1 > n0 else None})
    return out


def checks(rows: dict[str, list[dict]]) -> dict[str, Any]:
    """The figure's claims in numbers: CNIRL at 10 objects against each baseline at 5, and the
    baselines' growth per object from N = 3 on."""
    def at(label: str, n: int) -> float | None:
        return next((r["seconds"] for r in rows.get(label, []) if r["objects"] == n and r.get("seconds")), None)

    cnirl10 = at("CNIRL", 10)
    out: dict[str, Any] = {"cnirl_seconds_at_10": cnirl10, "baselines_at_5": {}, "baseline_growth_from_3": {}}
    for label, r in rows.items():
        if label == "CNIRL":
            continue
        five = at(label, 5)
        stop = next((x["stopped"] for x in r if x.get("stopped")), None)
        out["baselines_at_5"][label] = {"seconds": five, "cnirl_at_10_faster": (cnirl10 < five) if cnirl10 and five else None,
                                        "stopped": stop if five is None else None}
        out["baseline_growth_from_3"][label] = [g for g in growth(r) if g["from"] >= 3]
    return out


def run(out: Path, quick: bool = False, scenarios: tuple[str, ...] = ("cocktail_party", "marathon"),
        setting: ScalingSetting | None = None) -> list[Path]:
    from normsim.viz import plot_scaling

    setting = setting or (QUICK if quick else FULL)
    out.mkdir(parents=True, exist_ok=True)
    threads = torch.get_num_threads()
    torch.set_num_threads(1)
    try:
        series = SERIES if quick else FULL_SERIES
        results = {scenario: scaling(scenario, setting, series) for scenario in scenarios}
    finally:
        torch.set_num_threads(threads)
    paths = []
    for scenario, rows in results.items():
        short = "party" if scenario == "cocktail_party" else scenario
        path = out / f"fig6_{short}.png"
        plot_scaling(rows, path,
                     f"Fig. 6 ({'cocktail party' if scenario == 'cocktail_party' else scenario}): seconds per training iteration")
        paths.append(path)
    summary = {
        "quick": quick,
        "setting": asdict(setting),
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "torch_threads": 1},
        **{scenario: {"rows": rows, "growth": {name: growth(r) for name, r in rows.items()}}
           for scenario, rows in results.items()},
    }
    summary["checks"] = {scenario: checks(rows) for scenario, rows in results.items()}
    numbers = out / "fig6.json"
    write_atomic(numbers, json.dumps(summary, indent=2) + "\n")
    return [numbers, *paths]
