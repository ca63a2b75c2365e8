"""Write a norm, check it, and measure how the expert's behaviour changes.

The new norm is in ``examples/norms/guest_of_honour.yaml``: the party's two norms plus
"serve the guest of honour (guest 0) before anyone else who is waiting". No Python
changes: the expert reads the file. This script

1. validates the file (as ``normsim validate`` does),
2. runs the expert with the scenario's own norms and with the new file on the same
   episodes (same human plans), judging both with a ``ComplianceWrapper``, and
3. measures, from the wrapper's norm events, how long each guest waits for a drink.

    python examples/write_a_norm.py [--guests 5] [--episodes 40]

The last line printed is JSON (the test reads it).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from normsim.evaluation.compliance import ComplianceWrapper
from normsim.evaluation.rollout import episode_seed
from normsim.expert import NormExpert
from normsim.validate import validate_paths
from normsim.worlds import ROBOT, World, make_env, make_world, scripted_policy

NORMS = Path(__file__).resolve().parent / "norms" / "guest_of_honour.yaml"


def waiting_times(world: World, episodes: int, seed: int) -> tuple[np.ndarray, float]:
    """Mean steps from 'wants a drink' to 'served', per guest, and the help rate."""
    env = ComplianceWrapper(make_env(world))
    inner = env.unwrapped
    policies = {ROBOT: NormExpert(world), **{a: scripted_policy(inner, a) for a in inner.possible_agents[1:]}}
    waits: list[list[int]] = [[] for _ in range(world.kinds["guest"].count)]
    for episode in range(episodes):
        s = episode_seed(seed, episode)  # the same human plans for both norm files
        observations, _ = env.reset(seed=s)
        for i, (agent, policy) in enumerate(policies.items()):
            policy.reset(inner, agent, np.random.default_rng([s, i]))
        asked: dict[int, int] = {}
        while env.agents:
            t = inner.t
            observations, _, _, _, infos = env.step({a: policies[a].act(observations[a]) for a in env.agents})
            for event in infos[ROBOT]["norms"]["events"]:  # what the wrapper adds: (event, norm, entity)
                if event["norm"] == "serve_guest" and event["event"] == "activated":
                    asked[event["entity"]] = t
                elif event["norm"] == "serve_guest" and event["event"] == "fulfilled":
                    waits[event["entity"]].append(t - asked[event["entity"]])
    serve = env.report()["serve_guest"]
    return np.array([np.mean(w) if w else np.nan for w in waits]), serve["fulfilled"] / max(serve["activated"], 1)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--guests", type=int, default=5)
    parser.add_argument("--episodes", type=int, default=40)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)

    # 1. A typo here (say `self.want`) would be reported as FILE:LINE:COL: field: message.
    summaries, problems = validate_paths([str(NORMS)], scenario="cocktail_party")
    print("\n".join(summaries + problems))
    if problems:
        return 2

    # 2. The same scenario with its own norm file, and with the new one (`--set norms=...` on the CLI).
    before = make_world("cocktail_party", objects=args.guests)
    after = make_world("cocktail_party", objects=args.guests, norms=str(NORMS))
    wait_before, help_before = waiting_times(before, args.episodes, args.seed)
    wait_after, help_after = waiting_times(after, args.episodes, args.seed)

    # 3. Guest 0 waits less; the others pay for it.
    print(f"{'':>22} {'guest 0':>8} {'others':>8} {'served':>7}")
    print(f"{'scenario norms':>22} {wait_before[0]:8.1f} {np.nanmean(wait_before[1:]):8.1f} {help_before:7.2f}")
    print(f"{'+ guest of honour':>22} {wait_after[0]:8.1f} {np.nanmean(wait_after[1:]):8.1f} {help_after:7.2f}")
    print(json.dumps({"wait_guest0": [float(wait_before[0]), float(wait_after[0])],
                      "wait_others": [float(np.nanmean(wait_before[1:])), float(np.nanmean(wait_after[1:]))],
                      "served": [help_before, help_after]}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
