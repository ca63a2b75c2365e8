"""Environment throughput: steps per second of random play (all agents random).

    python benchmarks/env_throughput.py [--objects 5] [--steps 50000]

Writes benchmarks/results/env_throughput.json.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from normsim.files import write_atomic
from normsim.worlds import make_env


def steps_per_second(scenario: str, objects: int, steps: int, seed: int = 0, rounds: int = 1) -> float:
    """Random play's rate: the best of ``rounds`` runs of ``steps`` steps each (the least disturbed, as timeit takes)."""
    env = make_env(scenario, objects=objects)
    return max(_play(env, steps, seed + r) for r in range(rounds))


def _play(env, steps: int, seed: int) -> float:
    rng = np.random.default_rng(seed)
    spaces = {agent: env.action_space(agent) for agent in env.possible_agents}
    observations, _ = env.reset(seed=seed)
    start, done = time.perf_counter(), 0
    while done < steps:
        actions = {}
        for agent in env.agents:
            obs = observations[agent]
            if isinstance(obs, dict):  # the robot: sample a valid move
                actions[agent] = int(rng.choice(np.flatnonzero(obs["action_mask"])))
            else:
                actions[agent] = int(rng.integers(spaces[agent].n))
        observations, *_ = env.step(actions)
        done += 1
        if not env.agents:
            observations, _ = env.reset(seed=int(rng.integers(2**31)))
    return done / (time.perf_counter() - start)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--objects", type=int, default=5)
    parser.add_argument("--steps", type=int, default=50_000)
    args = parser.parse_args()
    results = {name: steps_per_second(name, args.objects, args.steps) for name in ("cocktail_party", "marathon")}
    for name, rate in results.items():
        print(f"{name:<16} {args.objects} objects: {rate:>10,.0f} steps/s")
    out = Path(__file__).parent / "results" / "env_throughput.json"
    out.parent.mkdir(exist_ok=True)
    write_atomic(out, json.dumps({"objects": args.objects, "steps": args.steps, "steps_per_second": results}, indent=2) + "\n")


if __name__ == "__main__":
    main()
