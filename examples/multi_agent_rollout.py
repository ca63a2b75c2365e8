"""A multi-agent rollout with a policy per agent, saved as a GIF.

The robot follows the norm expert (or a trained model folder), guest 0 acts at random
(it asks for a drink and changes its mind whenever it likes) and the other guests follow
their script. Any object with ``reset(env, agent, rng)`` and ``act(observation)`` can
stand in for any agent.

    python examples/multi_agent_rollout.py --out party.gif [--guests 3] [--episodes 10] [--robot expert|random|MODEL_DIR]

The last line printed is JSON (the test reads it).
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from normsim.evaluation.rollout import LearnerPolicy, RandomPolicy, rollout
from normsim.expert import NormExpert
from normsim.viz import save_gif
from normsim.worlds import make_world


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", default="party.gif")
    parser.add_argument("--guests", type=int, default=3)
    parser.add_argument("--episodes", type=int, default=10)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--robot", default="expert", help="expert, random, or a folder written by `normsim train`")
    args = parser.parse_args(argv)

    world = make_world("cocktail_party", objects=args.guests)
    if args.robot == "expert":
        robot = NormExpert(world)
    elif args.robot == "random":
        robot = RandomPolicy()
    else:
        from normsim.training import load_model

        robot = LearnerPolicy(load_model(args.robot, world), world)
    # Agents not named here keep their scripted policy.
    humans = {"guest_0": RandomPolicy()}
    result = rollout(world, robot, episodes=args.episodes, seed=args.seed, humans=humans, render_episodes=1)
    save_gif(result.frames, args.out)  # episode 0, one frame per step

    print(f"robot={args.robot}, guest_0=random, guest_1..{args.guests - 1}=scripted, {args.episodes} episodes")
    print(f"help rate {result.metrics['help_rate']:.2f}, avoid-failure rate {result.metrics['avoid_failure_rate']:.2f}")
    for norm_id, row in result.norms.items():
        print(f"  {norm_id:<16} activated {row['activated']:>4}  fulfilled {row['fulfilled']:>4}  violated {row['violated']:>4}")
    print(json.dumps({"gif": str(Path(args.out)), "frames": len(result.frames), **result.metrics}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
