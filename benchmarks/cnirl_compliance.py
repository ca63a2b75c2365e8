"""CNIRL against the expert on held-out episodes, with and without the priors that read the norm file.

    python benchmarks/cnirl_compliance.py [--iterations 300] [--demos 200] [--episodes 200] [--seeds 0 1 2]
        [--cases SCENARIO:N ...] [--set KEY=VALUE ...] [--batch-size B] [--structured true false]
        [--activation joint per_entity] [--hp NAME=VALUE ...]

Party at 2 and 5 guests, marathon at 1 and 5 supply locations, the hospital ward at 3 patients; each case is run with
``structured=True`` (each reward function restricted to its own entity's features, its
weights started with the sign of the norm's modality read from the norm file) and
``structured=False`` (K + 1 interchangeable functions, a random start), on the same
seeds: seed s draws the demonstrations, the learner's initialisation and the held-out
episodes. ``--activation`` picks CNIRL's activation network (``joint``, the paper's, by default; ``per_entity``
one network per norm shared by its instances). ``--batch-size B`` trains on minibatches of B demonstration steps
(CNIRL's ``batch_size``); rows record both. Writes benchmarks/results/cnirl_compliance.json (every run, and per
case and settings the mean and the range over seeds). ``--set`` overrides scenario values for every case, as
``normsim --set`` does (``--set grid.width=40 --set grid.height=40``: the party on a 40 x 40 floor); ``--hp``
sets any other CNIRL hyperparameter, as ``normsim train --hp`` does (rows record them).
"""
from __future__ import annotations

import argparse
import fcntl
import itertools
import json
import time
from pathlib import Path
from typing import Any

import torch

from normsim.cliargs import count, hyperparameters, output_folder, overrides
from normsim.evaluation.rollout import LearnerPolicy, rollout
from normsim.errors import NormsimError
from normsim.files import FileRefused, check_output_file, write_atomic
from normsim.learners.activation import ACTIVATIONS
from normsim.training import TrainConfig, build_learner, evaluate_policy, train
from normsim.worlds import make_world

CASES = (("cocktail_party", 2), ("cocktail_party", 5), ("marathon", 1), ("marathon", 5), ("hospital_ward", 3))
RATES = ("help_rate", "avoid_failure_rate", "expert_help_rate", "expert_avoid_failure_rate")


def case(text: str) -> tuple[str, int]:
    scenario, sep, objects = text.rpartition(":")
    if not sep or not scenario or not objects.isdigit() or int(objects) < 1:
        raise argparse.ArgumentTypeError(f"expected SCENARIO:N with N >= 1, got {text[:80]!r}")
    return scenario, int(objects)


def case_world(scenario: str, objects: int, args: argparse.Namespace):
    return make_world(scenario, **overrides(argparse.Namespace(set=args.set, objects=objects)))  # as normsim --set


def settings(structured: bool, activation: str, args: argparse.Namespace) -> tuple[tuple[str, Any], ...]:
    return (("structured", structured), ("batch_size", args.batch_size), ("activation", activation), *args.hp)


def row_settings(scenario: str, objects: int, structured: bool, activation: str, args: argparse.Namespace) -> dict:
    """The part of a row that names its case and settings (what ``settings_of`` reads back)."""
    return {"scenario": scenario, "objects": objects, "set": args.set, "structured": structured, "activation": activation,
            "batch_size": args.batch_size, "hp": dict(args.hp)}


def run_case(scenario: str, objects: int, structured: bool, activation: str, seed: int, args: argparse.Namespace) -> dict:
    world = case_world(scenario, objects, args)
    demos = rollout(world, episodes=args.demos, seed=seed, record=True).demos
    config = TrainConfig(iterations=args.iterations, seed=seed, progress=False, pictures=False,
                         hyperparameters=settings(structured, activation, args))
    start = time.perf_counter()
    run = "_".join(map(str, (scenario, objects, *args.set, structured, activation, args.batch_size,
                             *(f"{k}={v}" for k, v in args.hp), seed))).replace("/", "-").replace(" ", "")
    learner = train(world, demos, Path(args.out) / run, config)
    seconds = time.perf_counter() - start
    result = evaluate_policy(world, LearnerPolicy(learner, world), args.episodes, seed=seed)
    return {**row_settings(scenario, objects, structured, activation, args), "seed": seed, "demonstrations": args.demos,
            "iterations": args.iterations, "episodes": args.episodes, "train_seconds": seconds,
            **{k: result[k] for k in RATES}}


def settings_of(row: dict) -> tuple:
    """What a row was run with (rows from before the activation choice used the joint network)."""
    return (row["scenario"], row["objects"], tuple(row.get("set", ())), row["structured"], row.get("activation", "joint"),
            row.get("batch_size"), json.dumps(row.get("hp", {}), sort_keys=True))


def summary(rows: list[dict]) -> list[dict]:
    """Per case and settings: the mean and [min, max] of each rate over seeds."""
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault(settings_of(row), []).append(row)
    out = []
    for (scenario, objects, overrides, structured, activation, batch_size, hp), group in groups.items():
        entry = {"scenario": scenario, "objects": objects, "set": list(overrides), "structured": structured,
                 "activation": activation, "batch_size": batch_size, "hp": json.loads(hp), "seeds": [r["seed"] for r in group]}
        for key in (*RATES, "train_seconds"):
            values = [r[key] for r in group]
            entry[key] = {"mean": sum(values) / len(values), "min": min(values), "max": max(values)}
        out.append(entry)
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=300)
    parser.add_argument("--demos", type=int, default=200)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--out", default="runs/compliance",
                        help="the runs' model folders (a rerun of a case, its settings and seed trains into its folder again)")
    parser.add_argument("--results", default=str(Path(__file__).parent / "results" / "cnirl_compliance.json"))
    parser.add_argument("--cases", nargs="+", metavar="SCENARIO:N", type=case,
                        help="run only these cases and replace their rows in --results (the others are kept)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="override a scenario value in every case (as normsim's --set)")
    parser.add_argument("--batch-size", type=count(1), default=None, help="CNIRL's batch_size (default: the full batch)")
    parser.add_argument("--structured", nargs="+", default=["true", "false"], choices=["true", "false"])
    parser.add_argument("--activation", nargs="+", default=["joint"], choices=list(ACTIVATIONS))
    parser.add_argument("--hp", action="append", default=[], metavar="NAME=VALUE", help="another CNIRL hyperparameter")
    args = parser.parse_args()
    torch.set_num_threads(1)
    cases = args.cases or CASES
    grid = list(itertools.product([s == "true" for s in args.structured], args.activation))
    results = Path(args.results)
    try:  # a bad case, --set, --hp or output path is refused before any work
        args.hp = list(hyperparameters(args.hp))
        for scenario, objects in cases:
            world = case_world(scenario, objects, args)
            for structured, activation in grid:
                build_learner(world, "cnirl", 0, dict(settings(structured, activation, args)))
        output_folder(args.out)
        try:
            check_output_file(results)
        except FileRefused as refused:
            raise ValueError(f"--results {results}: {refused}") from None
        saved_rows(results)
    except (NormsimError, ValueError, TypeError) as exc:
        parser.error(str(exc))
    command = (f"python benchmarks/cnirl_compliance.py --iterations {args.iterations} --demos {args.demos} "
               f"--episodes {args.episodes} --seeds {' '.join(map(str, args.seeds))}"
               + (f" --batch-size {args.batch_size}" if args.batch_size else "")
               + f" --structured {' '.join(args.structured)} --activation {' '.join(args.activation)}"
               + (f" --cases {' '.join(f'{c}:{n}' for c, n in args.cases)}" if args.cases else "")
               + "".join(f" --set '{item}'" for item in args.set)
               + "".join(f" --hp {k}={json.dumps(v)}" for k, v in args.hp))
    rerun = {(settings_of(row_settings(*case, structured, activation, args)), seed)
             for case in cases for structured, activation in grid for seed in args.seeds}
    rows: list[dict] = []
    for scenario, objects in cases:
        for structured, activation in grid:
            for seed in args.seeds:
                rows.append({**run_case(scenario, objects, structured, activation, seed, args), "command": command})
                print(json.dumps(rows[-1]), flush=True)
                save(results, rows, rerun)


def save(results: Path, rows: list[dict], rerun: set[tuple]) -> None:
    """Merge ``rows`` into the results file: its rows of other cases, settings and seeds are kept (other runs,
    even ones still going, save the same way; the lock makes each merge whole)."""
    results.parent.mkdir(parents=True, exist_ok=True)
    with open(results.with_suffix(".lock"), "w") as lock:
        fcntl.flock(lock, fcntl.LOCK_EX)
        kept = saved_rows(results)
        merged = [r for r in kept if (settings_of(r), r["seed"]) not in rerun] + rows
        write_atomic(results, json.dumps({"summary": summary(merged), "rows": merged}, indent=2) + "\n")


def saved_rows(results: Path) -> list[dict]:
    """The rows already in the results file (none if there is no file); a file that is not one is refused."""
    if not results.is_file():
        return []
    try:
        rows = json.loads(results.read_text())["rows"]
        if not isinstance(rows, list) or not all(isinstance(r, dict) and "seed" in r and "scenario" in r for r in rows):
            raise ValueError
    except (ValueError, KeyError, TypeError, UnicodeDecodeError):
        raise ValueError(f"{results}: not a results file of this benchmark (rows of runs); move it or pass --results") from None
    return rows


if __name__ == "__main__":
    main()
