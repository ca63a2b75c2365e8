"""CNIRL against the expert on held-out episodes, with and without its structured prior.

    python benchmarks/cnirl_compliance.py [--iterations 300] [--demos 200] [--episodes 200] [--seeds 0 1 2]
        [--cases SCENARIO:N ...] [--batch-size B] [--structured true false]

Party at 2 and 5 guests, marathon at 1 and 5 supply locations, the hospital ward at 3 patients; each case is run with
``structured=True`` (each reward function restricted to its own entity's features, its
weights started with the sign of the norm's modality read from the norm file) and
``structured=False`` (K + 1 interchangeable functions, a random start), on the same
seeds: seed s draws the demonstrations, the learner's initialisation and the held-out
episodes. ``--batch-size B`` trains on minibatches of B demonstration steps (CNIRL's
``batch_size``); rows record it. Writes benchmarks/results/cnirl_compliance.json (every run,
and per case, setting and batch size the mean and the range over seeds).
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from normsim.cliargs import count
from normsim.evaluation.rollout import LearnerPolicy, rollout
from normsim.files import write_atomic
from normsim.training import TrainConfig, evaluate_policy, train
from normsim.worlds import make_world

CASES = (("cocktail_party", 2), ("cocktail_party", 5), ("marathon", 1), ("marathon", 5), ("hospital_ward", 3))
RATES = ("help_rate", "avoid_failure_rate", "expert_help_rate", "expert_avoid_failure_rate")


def run_case(scenario: str, objects: int, structured: bool, seed: int, args: argparse.Namespace) -> dict:
    world = make_world(scenario, objects=objects)
    demos = rollout(world, episodes=args.demos, seed=seed, record=True).demos
    config = TrainConfig(iterations=args.iterations, seed=seed, progress=False, pictures=False,
                         hyperparameters=(("structured", structured), ("batch_size", args.batch_size)))
    start = time.perf_counter()
    learner = train(world, demos, Path(args.out) / f"{scenario}_{objects}_{structured}_{args.batch_size}_{seed}", config)
    seconds = time.perf_counter() - start
    result = evaluate_policy(world, LearnerPolicy(learner, world), args.episodes, seed=seed)
    return {"scenario": scenario, "objects": objects, "structured": structured, "batch_size": args.batch_size, "seed": seed,
            "demonstrations": args.demos, "iterations": args.iterations, "train_seconds": seconds,
            **{k: result[k] for k in RATES}}


def summary(rows: list[dict]) -> list[dict]:
    """Per (scenario, objects, structured): the mean and [min, max] of each rate over seeds."""
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault((row["scenario"], row["objects"], row["structured"], row.get("batch_size")), []).append(row)
    out = []
    for (scenario, objects, structured, batch_size), group in groups.items():
        entry = {"scenario": scenario, "objects": objects, "structured": structured, "batch_size": batch_size,
                 "seeds": [r["seed"] for r in group]}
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
    parser.add_argument("--out", default="runs/compliance")
    parser.add_argument("--results", default=str(Path(__file__).parent / "results" / "cnirl_compliance.json"))
    parser.add_argument("--cases", nargs="+", metavar="SCENARIO:N",
                        help="run only these cases and replace their rows in --results (the others are kept)")
    parser.add_argument("--batch-size", type=count(1), default=None, help="CNIRL's batch_size (default: the full batch)")
    parser.add_argument("--structured", nargs="+", default=["true", "false"], choices=["true", "false"])
    args = parser.parse_args()
    torch.set_num_threads(1)
    cases = CASES if not args.cases else [(c.split(":")[0], int(c.split(":")[1])) for c in args.cases]
    rows = []
    results = Path(args.results)
    settings = [s == "true" for s in args.structured]
    if args.cases and results.is_file():  # keep every other case's rows
        rerun = {(*case, structured, args.batch_size) for case in cases for structured in settings}
        rows = [r for r in json.loads(results.read_text())["rows"]
                if (r["scenario"], r["objects"], r["structured"], r.get("batch_size")) not in rerun]
    for scenario, objects in cases:
        for structured in settings:
            for seed in args.seeds:
                rows.append(run_case(scenario, objects, structured, seed, args))
                print(json.dumps(rows[-1]), flush=True)
    command = (f"python benchmarks/cnirl_compliance.py --iterations {args.iterations} --demos {args.demos} "
               f"--episodes {args.episodes} --seeds {' '.join(map(str, args.seeds))}"
               + (f" --batch-size {args.batch_size}" if args.batch_size else "")
               + (f" --structured {' '.join(args.structured)}" if len(settings) == 1 else "")
               + (f" --cases {' '.join(args.cases)} (other rows kept from an earlier run)" if args.cases else ""))
    write_atomic(results, json.dumps({"command": command, "episodes": args.episodes, "summary": summary(rows),
                                                 "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
