"""Fig. 6 of the paper: seconds per training iteration against the number of objects.

For each scenario and learner, the number of objects N grows until the learner's
iteration passes the time budget (``budget`` seconds: 10 in full mode, 0.5 in quick
mode) or its context-augmented state space passes the memory guard
(``normsim.learners.augmented``: ``max_states`` / ``max_gib``); the baselines (MLIRL,
MaxEnt IRL, BIRL) run on S x C with |C| = k^N, CNIRL on S with K = 2N + 1 reward
functions. Where a learner stops, the JSON gets ``{"objects": n, "seconds": null,
"stopped": reason}`` (``n`` the first size not measured), drawn by ``viz.plot_scaling``.

Each (learner, N) is one ``iteration_time`` sweep job (``normsim.experiments.tasks``); a
learner's sizes form a chain that ends where it stops, so a parallel executor measures the
learners side by side (each job on one core of its own) and ``--resume`` skips measured sizes.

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
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from normsim.experiments.sweep import Job, SweepOptions, SweepResult, require_complete, sweep
from normsim.files import write_atomic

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


def chains(scenario: str, setting: ScalingSetting, series: dict[str, tuple[str, dict[str, Any]]],
           seed: int = 0) -> dict[str, list[Job]]:
    """``{label: jobs}``: one ``iteration_time`` job per size, run in order until the learner stops."""
    out = {}
    for label, (name, hyper) in series.items():
        objects = setting.cnirl_objects if name == "cnirl" else setting.baseline_objects
        hyper = dict(hyper) if name == "cnirl" else {"max_gib": setting.max_gib, **hyper}
        out[label] = [Job("iteration_time", scenario, name, n, seed,
                          {"demos": setting.demos, "timed": setting.timed, "budget": setting.budget,
                           "hyperparameters": hyper, "label": label}) for n in objects]
    return out


def rows_of(chain: list[Job], result: SweepResult) -> list[dict]:
    """The measured rows of one learner, then where and why it stopped."""
    rows: list[dict] = []
    for i, job in enumerate(chain):
        done = result.of(job)
        if done is None:
            break
        row = done["timing"]
        rows.append(row)
        if done.get("stop") and row["seconds"] is not None and i + 1 < len(chain):  # over the time budget
            rows.append({"objects": chain[i + 1].objects, "seconds": None, "stopped": done["stop"],
                         "detail": f"{row['seconds']:.3f} s per iteration at N={job.objects}"})
        if done.get("stop"):
            break
    return rows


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


def run(out: Path, quick: bool = False, options: SweepOptions = SweepOptions(),
        scenarios: tuple[str, ...] = ("cocktail_party", "marathon"), setting: ScalingSetting | None = None) -> list[Path]:
    from normsim.viz import plot_scaling

    setting = setting or (QUICK if quick else FULL)
    out.mkdir(parents=True, exist_ok=True)
    series = SERIES if quick else FULL_SERIES
    planned = {scenario: chains(scenario, setting, series) for scenario in scenarios}
    result = sweep([chain for by_label in planned.values() for chain in by_label.values()], out, options, desc="fig6")
    require_complete(result, out)
    results = {scenario: {label: rows_of(chain, result) for label, chain in by_label.items()}
               for scenario, by_label in planned.items()}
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
        "machine": {"platform": platform.platform(), "processor": platform.processor(), "torch_threads": 1,
                    "executor": options.executor},
        **{scenario: {"rows": rows, "growth": {name: growth(r) for name, r in rows.items()}}
           for scenario, rows in results.items()},
    }
    summary["checks"] = {scenario: checks(rows) for scenario, rows in results.items()}
    numbers = out / "fig6.json"
    write_atomic(numbers, json.dumps(summary, indent=2) + "\n")
    return [numbers, *paths]
