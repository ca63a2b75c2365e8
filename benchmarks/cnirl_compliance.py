"""Issue 4's acceptance measurement: CNIRL against the expert on held-out episodes.

    python benchmarks/cnirl_compliance.py [--iterations 300] [--episodes 200]

Party at 2 and 5 guests (200 demonstrations), marathon at 1 and 5 supply locations
(500 demonstrations); writes benchmarks/results/cnirl_compliance.json.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import torch

from normsim.evaluation.rollout import LearnerPolicy, rollout
from normsim.files import write_atomic
from normsim.training import TrainConfig, evaluate_policy, train
from normsim.worlds import make_world

CASES = (("cocktail_party", 2, 200), ("cocktail_party", 5, 200), ("marathon", 1, 500), ("marathon", 5, 500))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--iterations", type=int, default=300)
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--out", default="runs/compliance")
    args = parser.parse_args()
    torch.set_num_threads(1)
    rows = []
    for scenario, objects, n_demos in CASES:
        world = make_world(scenario, objects=objects)
        demos = rollout(world, episodes=n_demos, seed=0, record=True).demos
        start = time.perf_counter()
        learner = train(world, demos, Path(args.out) / f"{scenario}_{objects}",
                        TrainConfig(iterations=args.iterations, seed=0, progress=False))
        seconds = time.perf_counter() - start
        result = evaluate_policy(world, LearnerPolicy(learner, world), args.episodes, seed=1)
        row = {"scenario": scenario, "objects": objects, "demonstrations": n_demos, "iterations": args.iterations,
               "train_seconds": seconds, **{k: result[k] for k in ("help_rate", "avoid_failure_rate",
                                                                  "expert_help_rate", "expert_avoid_failure_rate")}}
        row["passes"] = (row["help_rate"] >= 0.95 * row["expert_help_rate"]
                         and row["avoid_failure_rate"] <= row["expert_avoid_failure_rate"] + 0.05)
        rows.append(row)
        print(json.dumps(row), flush=True)
    out = Path(__file__).parent / "results" / "cnirl_compliance.json"
    write_atomic(out, json.dumps({"command": "python benchmarks/cnirl_compliance.py", "episodes": args.episodes,
                                  "rows": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
