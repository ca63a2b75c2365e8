"""A learned norm drives another agent: Stable-Baselines3 trained ONLY on CNIRL's learned reward.

    pip install -c constraints.txt -e ".[rl]"
    python examples/deep_rl.py                       # the cocktail party at 5 guests, DQN on the model's advantage
    python examples/deep_rl.py --algo ppo --reward learned --timesteps 300000 --obs onehot   # the per-cell reward
    python examples/deep_rl.py --model runs/deep_rl/cnirl --episodes 50 --timesteps 50000 --results ""  # quick

1. 200 expert demonstrations of the party (seed 0) and CNIRL on them (300 iterations, seed 0).
2. DQN (or PPO) on ``normsim.gym``'s robot env whose reward comes from the CNIRL model alone
   (``LearnedReward``): the domain reward and the norm file are never shown to it. By default the reward is
   the model's advantage on the context acted on (``form="advantage"``: the learned reward carried forward by
   the model's own value iteration, 0 for the move it ranks first), with no discount of the agent's own
   (gamma 0: the advantage holds the long run already), and the observation is the cell one-hot plus where
   each guest lies from the robot (``CellOneHot``, ``EntityOffsets``). ``--reward learned`` pays the learned
   reward of the cell reached instead (shaped by ``(1 - gamma) max_a Qbar`` as a potential): PPO and DQN stop
   near help 0.5 on it; docs/results.md says why.
3. Both the deep-RL policy and the norm expert are judged by ``ComplianceWrapper`` on the same
   200 held-out episodes (seed 1; training episodes draw other seeds), with the scenario's rates.

It writes a JSON row (``--results``, by default ``benchmarks/results/deep_rl.json``) with the rates,
the bar (help >= 0.9 x the expert's, avoid failure <= the expert's + 0.05) and the training wall time.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
HELP_RATIO, AVOID_MARGIN = 0.9, 0.05


def parse() -> argparse.Namespace:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0], formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    p.add_argument("--scenario", default="cocktail_party")
    p.add_argument("--objects", type=int, default=5)
    p.add_argument("--algo", choices=["ppo", "dqn"], default="dqn")
    p.add_argument("--reward", choices=["advantage", "learned"], default="advantage",
                   help="what the agent is paid: the model's advantage (LearnedReward form='advantage') or the learned "
                        "reward of the cell reached (form='reward')")
    p.add_argument("--timesteps", type=int, default=150_000, help="environment steps of deep-RL training")
    p.add_argument("--gamma", type=float, default=None,
                   help="the agent's discount (and the shaping's); default 0 for --reward advantage, else the scenario's")
    p.add_argument("--lr", type=float, default=3e-4, help="the agent's learning rate")
    p.add_argument("--ent-coef", type=float, default=0.01, help="PPO's entropy bonus")
    p.add_argument("--n-steps", type=int, default=256, help="PPO's steps per env (8 envs) between updates")
    p.add_argument("--batch-size", type=int, default=256, help="PPO's minibatch")
    p.add_argument("--gae-lambda", type=float, default=0.95, help="PPO's GAE lambda")
    p.add_argument("--net", default="64,64", help="hidden layer sizes of the policy and value networks")
    p.add_argument("--demos", type=int, default=200, help="expert demonstration episodes for CNIRL")
    p.add_argument("--iterations", type=int, default=300, help="CNIRL iterations")
    p.add_argument("--episodes", type=int, default=200, help="held-out episodes judged by ComplianceWrapper")
    p.add_argument("--seed", type=int, default=0, help="demonstrations, CNIRL and the deep-RL run")
    p.add_argument("--shaping", choices=["on", "off"], default=None,
                   help="add the learned model's own value as a potential (LearnedReward(shaping=True)); default on "
                        "for --reward learned, off (and only off) for --reward advantage")
    p.add_argument("--potential-scale", type=float, default=None,
                   help="the potential's factor (default 1 - the scenario's gamma: the model's value per step; "
                        "see LearnedReward)")
    p.add_argument("--obs", choices=["onehot+offsets", "onehot", "thermometer", "xy"], default="onehot+offsets",
                   help="the robot's cell one-hot (normsim.gym.CellOneHot) with or without each entity's offset from "
                        "the robot (EntityOffsets), a thermometer code of x and y (CellThermometer) or x, y rescaled")
    p.add_argument("--model", default="", help="an existing CNIRL model folder to use instead of training one")
    p.add_argument("--eval-seed", type=int, default=1, help="the held-out episodes' seed stream")
    p.add_argument("--out", default="runs/deep_rl", help="folder for the CNIRL model and the deep-RL policy")
    p.add_argument("--results", default=str(ROOT / "benchmarks" / "results" / "deep_rl.json"),
                   help="the JSON row to write ('' for none)")
    args = p.parse_args()
    args.shaping = args.shaping or ("on" if args.reward == "learned" else "off")
    if args.reward == "advantage" and args.shaping == "on":
        p.error("--reward advantage holds the model's value already: no --shaping on with it")
    if args.gamma is None and args.reward == "advantage":
        args.gamma = 0.0
    return args


def learn_the_norm(world, out: Path, args) -> Path:
    """CNIRL's model folder: ``--model``'s, or one trained here on fresh demonstrations."""
    from normsim.evaluation.rollout import rollout
    from normsim.training import TrainConfig, train

    if args.model:
        return Path(args.model)
    model = out / "cnirl"
    demos = rollout(world, episodes=args.demos, seed=args.seed, record=True, progress=True).demos
    train(world, demos, model, TrainConfig(iterations=args.iterations, seed=args.seed), if_exists="overwrite")
    return model


def make_training_env(world, model: Path, args):
    """The robot env on the learned reward, its cell encoded as ``--obs`` says."""
    from gymnasium.wrappers import RescaleObservation

    from normsim.gym import CellOneHot, CellThermometer, EntityOffsets, LearnedReward, RobotEnv

    learned = LearnedReward(RobotEnv(world), model, shaping=args.shaping == "on", potential_scale=args.potential_scale,
                            gamma=args.gamma, form="advantage" if args.reward == "advantage" else "reward")
    encodings = {"thermometer": CellThermometer, "onehot": CellOneHot, "onehot+offsets": lambda env: EntityOffsets(CellOneHot(env)),
                 "xy": lambda env: RescaleObservation(env, -1.0, 1.0)}
    return encodings[args.obs](learned)


def coder(env):
    """``(raw, status) ->`` the agent's observation of a PettingZoo robot observation, coded as in training."""
    from normsim.gym import EntityOffsets

    if isinstance(env, EntityOffsets):
        return env.encode
    return lambda raw, status: env.observation(raw)


def train_agent(env, model: Path, args):
    from stable_baselines3 import DQN, PPO

    gamma = env.unwrapped.world.scenario.gamma if args.gamma is None else args.gamma  # the shaping's too
    net = [int(size) for size in args.net.split(",")]
    if args.algo == "ppo":
        from stable_baselines3.common.env_util import make_vec_env

        envs = make_vec_env(lambda: make_training_env(env.unwrapped.world, model, args), n_envs=8, seed=args.seed)
        agent = PPO("MlpPolicy", envs, gamma=gamma, learning_rate=args.lr, n_steps=args.n_steps, batch_size=args.batch_size,
                    gae_lambda=args.gae_lambda, ent_coef=args.ent_coef, policy_kwargs={"net_arch": net}, seed=args.seed,
                    device="cpu", verbose=0)
    else:
        agent = DQN("MlpPolicy", env, gamma=gamma, learning_rate=args.lr, policy_kwargs={"net_arch": net},
                    learning_starts=5_000, buffer_size=200_000, exploration_fraction=0.2, target_update_interval=2_000,
                    seed=args.seed, device="cpu", verbose=0)
    started = time.perf_counter()
    agent.learn(total_timesteps=args.timesteps, progress_bar=False)
    return agent, time.perf_counter() - started


class _Robot:
    """A robot policy for ComplianceWrapper's loop: reset per episode, then act on the robot's observation."""

    def __init__(self, act):
        self.act_on = act

    def reset(self, env, agent, rng):
        self.env, self.rng = env, rng

    def act(self, observation):
        return int(self.act_on(self, observation))


def judge(world, robot, episodes: int, seed: int) -> dict[str, float]:
    """The scenario's rates of ``robot`` over ``episodes`` held-out episodes, read from ComplianceWrapper's verdicts."""
    from normsim.evaluation.compliance import ComplianceWrapper
    from normsim.evaluation.metrics import score
    from normsim.evaluation.rollout import start_episode
    from normsim.worlds import ROBOT, make_env, scripted_policy

    env = ComplianceWrapper(make_env(world))
    inner = env.unwrapped
    humans = {agent: scripted_policy(inner, agent) for agent in inner.possible_agents[1:]}
    counts = []
    for episode in range(episodes):
        observations = start_episode(env, {ROBOT: robot, **humans}, seed, episode)
        while env.agents:
            actions = {agent: humans[agent].act(observations[agent]) for agent in env.agents[1:]}
            actions[ROBOT] = robot.act(observations[ROBOT])
            observations, *_ = env.step(actions)
        counts.append(env.monitor.episode_counts())  # this episode's verdicts, per norm instance
    return score(world, {key: np.stack([c[key] for c in counts]) for key in counts[0]})


def main() -> int:
    args = parse()
    os.environ.setdefault("NORMSIM_THREADS", "1")
    import torch

    torch.set_num_threads(int(os.environ["NORMSIM_THREADS"]))
    from normsim.expert import NormExpert
    from normsim.worlds import make_world

    out = Path(args.out)
    world = make_world(args.scenario, objects=args.objects)
    print(f"1/3 CNIRL on {args.demos} expert demonstrations of {args.scenario} ({args.objects} objects)")
    model = learn_the_norm(world, out, args)
    print(f"2/3 {args.algo.upper()} for {args.timesteps} steps on the {args.reward} form of {model}")
    env = make_training_env(world, model, args)
    agent, seconds = train_agent(env, model, args)
    agent.save(out / args.algo)
    print(f"    trained in {seconds:.1f} s")
    print(f"3/3 ComplianceWrapper on {args.episodes} held-out episodes (seed {args.eval_seed})")
    encode = coder(env)  # the observation map the agent was trained on
    deep = judge(world, _Robot(lambda robot, obs: agent.predict(encode(obs["observation"], robot.env.unwrapped.status),
                                                                 deterministic=True)[0]), args.episodes, args.eval_seed)
    expert = NormExpert(world)
    expert_rates = judge(world, expert, args.episodes, args.eval_seed)
    passed = {"help": deep["help_rate"] >= HELP_RATIO * expert_rates["help_rate"],
              "avoid_failure": deep["avoid_failure_rate"] <= expert_rates["avoid_failure_rate"] + AVOID_MARGIN}
    for label, rates in ((args.algo, deep), ("expert", expert_rates)):
        print(f"{label:>10}: help {rates['help_rate']:.3f}  avoid-failure {rates['avoid_failure_rate']:.3f}")
    print(f"bar: help >= {HELP_RATIO} x expert ({'met' if passed['help'] else 'NOT met'}), "
          f"avoid failure <= expert + {AVOID_MARGIN} ({'met' if passed['avoid_failure'] else 'NOT met'})")
    row = {"command": "python examples/deep_rl.py " + " ".join(sys.argv[1:]), "scenario": args.scenario,
           "objects": args.objects, "algo": args.algo, "reward": args.reward, "timesteps": args.timesteps, "seed": args.seed,
           "lr": args.lr,
           "shaping": args.shaping, "potential_scale": args.potential_scale, "obs": args.obs, "net": args.net,
           "gamma": args.gamma, "ent_coef": args.ent_coef, "n_steps": args.n_steps, "batch_size": args.batch_size,
           "gae_lambda": args.gae_lambda,
           "demos": args.demos, "cnirl_iterations": args.iterations, "episodes": args.episodes,
           "eval_seed": args.eval_seed, "deep_rl": deep, "expert": expert_rates, "passed": passed,
           "train_seconds": round(seconds, 1), "machine": f"{platform.machine()}, {os.cpu_count()} cores",
           "date": time.strftime("%Y-%m-%d")}
    if args.results:
        Path(args.results).parent.mkdir(parents=True, exist_ok=True)
        Path(args.results).write_text(json.dumps(row, indent=2) + "\n")
        print(f"row written to {args.results}")
    return 0 if all(passed.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
