"""Why deep RL on the party's learned reward needs the potential scaled: the serving step's shaped reward.

    python benchmarks/deep_rl_shaping.py [--model runs/deep_rl/cnirl] [--agent runs/deep_rl/ppo.zip] [--episodes 20]

On the expert's episodes of the held-out seed stream (seed 1), with a CNIRL model of the party at
5 guests (``python examples/deep_rl.py`` leaves one in runs/deep_rl/cnirl):
- the shaped reward of each step on which a guest's wish ends (the robot serves it), against the best
  other move from the same cell (the wish kept), for the potential unscaled and scaled by 1 - gamma;
- the discounted learned reward (no shaping) of the expert's episodes and of a rush to the kitchen
  (right to x = 14, then up), at the scenario's gamma and at 0.99: does the reward prefer serving?
- with ``--agent`` (the PPO policy examples/deep_rl.py saved, cell one-hot): its own discounted learned
  reward and its episodes' mean length, beside the expert's.
Writes benchmarks/results/deep_rl_shaping.json.
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from normsim.evaluation.rollout import episode_seed, rollout
from normsim.files import write_atomic
from normsim.gym import LearnedReward, RobotEnv
from normsim.worlds import make_world

ROOT = Path(__file__).resolve().parents[1]
RUSH = [0] * 10 + [2] * 14  # the party's start (4, 0) to the kitchen (14, 14)


def serving_steps(world, model, demos, scale: float, seed: int) -> dict[str, float]:
    """Mean shaped reward of the steps that end a wish, and of the best other move from the same cell."""
    env = LearnedReward(RobotEnv(world), model, shaping=True, potential_scale=scale)
    gamma, next_state, valid = world.scenario.gamma, world.mdp.next_state, world.mdp.valid
    served, other = [], []
    for episode in range(len(demos.offsets) - 1):
        _, info = env.reset(seed=episode_seed(seed, episode))
        for action in demos.actions[demos.offsets[episode]:demos.offsets[episode + 1]]:
            state, context = info["state"], info["context"]
            _, reward, _, _, info = env.step(int(action))
            if not ((context > 0.5) & (info["context"] < 0.5)).any() or info["state"] == state:
                continue
            kept = np.maximum(info["context"], context)  # the wish had it not been served
            served.append(reward)
            other.append(max(env.learned_reward(state, context, next_state[state, a])
                             + gamma * env.potential(next_state[state, a], kept) - env.potential(state, context)
                             for a in np.flatnonzero(valid[state]) if next_state[state, a] != info["state"]))
    return {"serving_step": float(np.mean(served)), "best_other_move": float(np.mean(other)), "steps": len(served)}


def discounted(world, model, plays, gamma: float, seed: int) -> float:
    """Mean discounted learned reward (no shaping) of each episode's action list."""
    env = LearnedReward(RobotEnv(world), model)
    returns = []
    for episode, actions in enumerate(plays):
        env.reset(seed=episode_seed(seed, episode))
        total = 0.0
        for t, action in enumerate(actions):
            _, reward, terminated, truncated, _ = env.step(int(action))
            total += gamma**t * reward
            if terminated or truncated:
                break
        returns.append(total)
    return float(np.mean(returns))


def agent_play(world, model, agent_file: str, episodes: int, seed: int) -> tuple[list[list[int]], float]:
    """The saved PPO policy's actions on each held-out episode (deterministic, as judged), and their mean length."""
    from stable_baselines3 import PPO

    from normsim.gym import CellOneHot

    agent, env = PPO.load(agent_file, device="cpu"), CellOneHot(LearnedReward(RobotEnv(world), model))
    plays = []
    for episode in range(episodes):
        observation, _ = env.reset(seed=episode_seed(seed, episode))
        actions, done = [], False
        while not done:
            actions.append(int(agent.predict(observation, deterministic=True)[0]))
            observation, _, terminated, truncated, _ = env.step(actions[-1])
            done = terminated or truncated
        plays.append(actions)
    return plays, float(np.mean([len(actions) for actions in plays]))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--model", default="runs/deep_rl/cnirl", help="a CNIRL model folder of the party at 5 guests")
    p.add_argument("--agent", default="runs/deep_rl/ppo.zip", help="a saved PPO policy ('' for none)")
    p.add_argument("--episodes", type=int, default=20)
    p.add_argument("--seed", type=int, default=1, help="the held-out episodes' seed stream")
    args = p.parse_args()
    world = make_world("cocktail_party", objects=5)
    demos = rollout(world, episodes=args.episodes, seed=args.seed, record=True).demos
    expert = [demos.actions[demos.offsets[e]:demos.offsets[e + 1]] for e in range(args.episodes)]
    gamma, rush = world.scenario.gamma, [RUSH] * args.episodes
    row = {"command": "python benchmarks/deep_rl_shaping.py " + " ".join(f"--{k} {v}" for k, v in vars(args).items()),
           "data": f"the expert's {args.episodes} episodes of seed {args.seed}, cocktail_party at 5 guests",
           "shaped_unscaled": serving_steps(world, args.model, demos, 1.0, args.seed),
           "shaped_scaled_1_minus_gamma": serving_steps(world, args.model, demos, 1.0 - gamma, args.seed),
           "learned_return": {str(g): {"expert": discounted(world, args.model, expert, g, args.seed),
                                       "rush_to_kitchen": discounted(world, args.model, rush, g, args.seed)}
                              for g in (gamma, 0.99)}}
    if args.agent and Path(args.agent).is_file():
        plays, length = agent_play(world, args.model, args.agent, args.episodes, args.seed)
        row["agent"] = {"file": args.agent, "mean_length": length,
                        "expert_mean_length": float(np.mean([len(actions) for actions in expert])),
                        "learned_return": {str(g): discounted(world, args.model, plays, g, args.seed) for g in (gamma, 0.99)}}
    print(json.dumps(row, indent=2))
    write_atomic(ROOT / "benchmarks" / "results" / "deep_rl_shaping.json", json.dumps(row, indent=2) + "\n")


if __name__ == "__main__":
    main()
