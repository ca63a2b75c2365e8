"""The ``normsim`` command: parse, call the library, print."""
from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path
from typing import Any, Callable, Sequence

from normsim.errors import NormsimError


def _overrides(args: argparse.Namespace) -> dict[str, Any]:
    overrides: dict[str, Any] = {}
    for item in args.set or []:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise NormsimError(f"expected KEY=VALUE, got {item!r}", file="<override>", field="--set")
        overrides[key.strip()] = value
    if args.objects is not None:
        overrides["objects"] = args.objects
    return overrides


def _world(args: argparse.Namespace):
    from normsim.worlds import make_world

    return make_world(args.scenario, **_overrides(args))


def _objects(world) -> str:
    """``2 guests``, ``5 supply_locations, 1 runner``."""
    return ", ".join(k.describe() for k in world.kinds.values())


def _print_rates(label: str, metrics: dict[str, Any]) -> None:
    fmt = lambda v: "n/a" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3f}"  # noqa: E731
    print(f"{label:>10}: help {fmt(metrics.get('help_rate'))}  avoid-failure {fmt(metrics.get('avoid_failure_rate'))}")


def _print_meanings(world) -> None:
    """What each rate counts and which way is good, as the scenario file declares it."""
    from normsim.evaluation.metrics import describe

    for name, meaning in describe(world).items():  # labelled as the rate lines label them
        print(f"  {name.removesuffix('_rate').replace('_', '-')}: {meaning}")


# --- commands -----------------------------------------------------------------
def cmd_validate(args: argparse.Namespace) -> int:
    from normsim.validate import main_validate

    return main_validate(args.paths, args.scenario)


def cmd_demos(args: argparse.Namespace) -> int:
    from normsim.demos import save_demonstrations
    from normsim.evaluation.rollout import rollout

    world = _world(args)
    result = rollout(world, episodes=args.episodes, seed=args.seed, record=True, progress=True)
    save_demonstrations(result.demos, args.out)
    print(f"{args.out}: {args.episodes} episodes, {result.demos.n_steps} steps of {world.scenario.name} "
          f"({_objects(world)}), seed {args.seed}")
    _print_rates("expert", result.metrics)
    return 0


def _robot_policy(spec: str, world):
    from normsim.evaluation.rollout import LearnerPolicy, RandomPolicy
    from normsim.expert import NormExpert

    if spec == "expert":
        return NormExpert(world)
    if spec == "random":
        return RandomPolicy()
    if Path(spec).is_dir():
        from normsim.training import load_model

        return LearnerPolicy(load_model(spec, world), world)
    raise NormsimError(f"unknown policy {spec!r}: use expert, random or a trained model folder", field="--policy")


def cmd_rollout(args: argparse.Namespace) -> int:
    from normsim.evaluation.metrics import describe
    from normsim.evaluation.rollout import RandomPolicy, rollout
    from normsim.experiments.sweep import finite

    world = _world(args)
    robot, humans = None, {}
    for item in args.policy or []:
        agent, sep, spec = item.partition("=")
        if not sep:
            raise NormsimError(f"expected AGENT=POLICY, got {item!r}", field="--policy")
        if agent == "robot":
            robot = _robot_policy(spec, world)
        elif spec == "random":
            humans[agent] = RandomPolicy()
        elif spec != "scripted":
            raise NormsimError(f"human agents take 'scripted' or 'random', not {spec!r}", field="--policy")
    result = rollout(world, robot, episodes=args.episodes, seed=args.seed, humans=humans,
                     render_episodes=1 if args.render else 0, progress=True)
    if args.render:
        from normsim.viz import save_gif

        save_gif(result.frames, args.render)
    summary = result.summary()
    if args.json:
        print(json.dumps(finite({**summary, "metric_definitions": describe(world)}), indent=2))
    else:
        _print_rates("robot", result.metrics)
        _print_meanings(world)
        for norm_id, row in result.norms.items():
            print(f"  {norm_id:<20} {row['modality']:<12} activated {row['activated']:>5}  "
                  f"fulfilled {row['fulfilled']:>5}  violated {row['violated']:>5}")
        if args.render:
            print(f"episode 0 saved to {args.render}")
    return 0


def _hyperparameters(items: list[str] | None) -> tuple[tuple[str, Any], ...]:
    import yaml

    pairs = []
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep:
            raise NormsimError(f"expected NAME=VALUE, got {item!r}", field="--hp")
        try:
            pairs.append((key.strip(), yaml.safe_load(value)))
        except yaml.YAMLError as error:
            raise NormsimError(f"{key.strip()}: not a YAML value ({error})", field="--hp") from None
    return tuple(pairs)


def cmd_train(args: argparse.Namespace) -> int:
    from normsim.demos import load_demonstrations
    from normsim.training import TrainConfig, train

    world = _world(args)
    demos = load_demonstrations(args.demos)
    config = TrainConfig(learner=args.learner, iterations=args.iterations, seed=args.seed, eval_every=args.eval_every,
                         eval_episodes=args.eval_episodes, checkpoint_every=args.checkpoint_every,
                         hyperparameters=_hyperparameters(args.hp))
    try:
        learner = train(world, demos, args.out, config, resume=args.resume)
    except KeyboardInterrupt:
        print(f"normsim: interrupted; the last complete iteration is saved in {args.out}/checkpoint.pt "
              f"(continue with --resume)", file=sys.stderr)
        return 130
    print(f"{args.out}: {learner.name} trained for {learner.iteration} iterations on {demos.n_episodes} demonstrations")
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    from normsim.evaluation.metrics import describe
    from normsim.evaluation.rollout import LearnerPolicy
    from normsim.experiments.sweep import finite
    from normsim.training import evaluate_policy, load_model

    world = _world(args)
    learner = load_model(args.model, world)
    result = evaluate_policy(world, LearnerPolicy(learner, world), args.episodes, args.seed, progress=not args.json)
    result = {"learner": learner.name, "iterations": learner.iteration, **result}
    if args.json:
        print(json.dumps(finite({**result, "metric_definitions": describe(world)}), indent=2))
    else:
        _print_rates(learner.name, result)
        _print_rates("expert", {"help_rate": result["expert_help_rate"], "avoid_failure_rate": result["expert_avoid_failure_rate"]})
        _print_meanings(world)
    return 0


def cmd_export_norms(args: argparse.Namespace) -> int:
    from normsim.export import cmd_export_norms as export_norms_command

    return export_norms_command(args)


def cmd_learners(args: argparse.Namespace) -> int:
    from normsim.learners import available_learners

    for name, cls in available_learners().items():
        print(f"{name:<12} {cls.description}")
    return 0


def cmd_quickstart(args: argparse.Namespace) -> int:
    """The small end-to-end job of README's first command: what it did, what the numbers mean, what next."""
    from normsim.demos import save_demonstrations
    from normsim.evaluation.rollout import LearnerPolicy, rollout
    from normsim.training import TrainConfig, evaluate_policy, train
    from normsim.worlds import make_world

    out = Path(args.out)
    world = make_world("cocktail_party", objects=2)
    print(f"1/3 expert demonstrations: {args.demos} episodes of the cocktail party with 2 guests")
    demos = rollout(world, episodes=args.demos, seed=0, record=True, progress=True).demos
    save_demonstrations(demos, out / "demos.npz")
    eval_every = max(1, args.iterations // 6)  # a few points on training_curve.png
    print(f"2/3 CNIRL, {args.iterations} iterations (evaluated every {eval_every} on 30 episodes)")
    learner = train(world, demos, out / "model", TrainConfig(iterations=args.iterations, seed=0, eval_every=eval_every,
                                                             eval_episodes=30))
    print(f"3/3 evaluation on {args.episodes} held-out episodes (never seen in training)")
    result = evaluate_policy(world, LearnerPolicy(learner, world), args.episodes, seed=1)
    _print_rates("cnirl", result)
    _print_rates("expert", {"help_rate": result["expert_help_rate"], "avoid_failure_rate": result["expert_avoid_failure_rate"]})
    _print_meanings(world)  # as the scenario file declares them
    print("  the expert's rates are the bar: a good learner is close to them")
    print(f"pictures in {out / 'model'}:")
    for picture in sorted((out / "model").glob("*.png")):
        print(f"  {picture}")
    model = out / "model"
    print("next:")
    print(f"  normsim evaluate cocktail_party --objects 2 --model {model} --episodes 200   # more held-out episodes")
    print(f"  normsim export-norms cocktail_party --objects 2 --model {model} --out {out / 'learned.yaml'}   # what it learned, as a norm file")
    print(f"  normsim reproduce fig4 --quick --out {out / 'fig4'}   # the paper's Fig. 4, small")
    return 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from normsim.experiments import FIGURES

    if args.figure not in FIGURES:
        raise NormsimError(f"unknown figure {args.figure!r} (known: {', '.join(FIGURES)})", field="figure")
    paths = FIGURES[args.figure](Path(args.out), quick=args.quick, options=_sweep_options(args))
    for path in paths:
        print(path)
    return 0


def _sweep_options(args: argparse.Namespace):
    from normsim.experiments.executors import make_executor
    from normsim.experiments.sweep import SweepOptions

    make_executor(args.executor, args.address)  # a missing Ray or a stray --address: said before any work
    return SweepOptions(executor=args.executor, address=args.address, resume=args.resume, retries=args.retries)


def _learner_hyperparameters(items: list[str] | None) -> dict[str, dict[str, Any]]:
    """``--hp LEARNER.NAME=VALUE`` for a sweep: each learner its own hyperparameters."""
    out: dict[str, dict[str, Any]] = {}
    for key, value in _hyperparameters(items):
        learner, dot, name = key.partition(".")
        if not dot or not learner or not name:
            raise NormsimError(f"expected LEARNER.NAME=VALUE, got {key!r}", field="--hp")
        out.setdefault(learner, {})[name] = value
    return out


def cmd_sweep(args: argparse.Namespace) -> int:
    from normsim.experiments.compare import Grid, run

    hyperparameters = _learner_hyperparameters(args.hp)
    stray = sorted(set(hyperparameters) - set(args.learner))
    if stray:
        raise NormsimError(f"--hp for {', '.join(stray)}, which is not a --learner of this sweep", field="--hp")
    unique = lambda values: list(dict.fromkeys(values))  # noqa: E731  (--seeds 0 0 is one seed)
    grid = Grid(scenarios=unique(args.scenario), learners=unique(args.learner), objects=unique(args.objects),
                seeds=unique(args.seeds), demos=args.demos, iterations=args.iterations, eval_every=args.eval_every,
                eval_episodes=args.eval_episodes, hyperparameters=hyperparameters)
    paths, result = run(grid, args.out, _sweep_options(args))
    for path in paths:
        print(path)
    print(f"{len(result.ran)} jobs ran, {len(result.resumed)} were already done, {len(result.failed)} failed")
    for job_id, error in result.failed.items():
        print(f"  failed: {job_id}: {error}", file=sys.stderr)
    return 1 if result.failed else 0


COMMANDS: dict[str, Callable[[argparse.Namespace], int]] = {
    "validate": cmd_validate,
    "demos": cmd_demos,
    "rollout": cmd_rollout,
    "train": cmd_train,
    "evaluate": cmd_evaluate,
    "export-norms": cmd_export_norms,
    "learners": cmd_learners,
    "quickstart": cmd_quickstart,
    "reproduce": cmd_reproduce,
    "sweep": cmd_sweep,
}


def _scenario_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("scenario", help="a scenario name (cocktail_party, marathon) or a scenario file's path")
    p.add_argument("--objects", type=int, help="number of guests or supply locations")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a scenario value, e.g. gamma=0.9")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="normsim", description="Robots that learn social norms from demonstrations.")
    sub = parser.add_subparsers(dest="command", required=True)

    p = sub.add_parser("validate", help="check norm and scenario files")
    p.add_argument("paths", nargs="+", help="files or folders (every YAML file inside)")
    p.add_argument("--scenario", help="check norm files as this scenario's norms (its vocabulary, every cell)")

    p = sub.add_parser("demos", help="write expert demonstrations")
    _scenario_args(p)
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="the .npz file to write")

    p = sub.add_parser("rollout", help="run multi-agent episodes with a policy per agent")
    _scenario_args(p)
    p.add_argument("--policy", action="append", metavar="AGENT=POLICY",
                   help="robot=expert|random|MODEL_DIR; a human agent =scripted|random")
    p.add_argument("--episodes", type=int, default=100)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--render", metavar="FILE.gif", help="save the first episode as an animated GIF")
    p.add_argument("--json", action="store_true", help="print one JSON object")

    p = sub.add_parser("train", help="fit a learner to demonstrations")
    _scenario_args(p)
    p.add_argument("--learner", default="cnirl", help="see `normsim learners`")
    p.add_argument("--demos", required=True, help="a file written by `normsim demos`")
    p.add_argument("--iterations", type=int, default=300)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", required=True, help="the model folder")
    p.add_argument("--eval-every", type=int, default=0, metavar="K",
                   help="every K iterations, score the learned policy beside the expert on held-out episodes")
    p.add_argument("--eval-episodes", type=int, default=50)
    p.add_argument("--checkpoint-every", type=int, default=10)
    p.add_argument("--resume", action="store_true", help="continue from the folder's checkpoint")
    p.add_argument("--hp", action="append", metavar="NAME=VALUE", help="a learner hyperparameter")

    p = sub.add_parser("evaluate", help="score a trained model beside the expert on held-out episodes")
    _scenario_args(p)
    p.add_argument("--model", required=True, help="a folder written by `normsim train`")
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--seed", type=int, default=1)
    p.add_argument("--json", action="store_true", help="print one JSON object")

    from normsim.export import add_export_parser

    add_export_parser(sub)

    sub.add_parser("learners", help="list the learners (built in and installed)")

    p = sub.add_parser("quickstart", help="a small end-to-end run: demonstrations, CNIRL, evaluation")
    p.add_argument("--out", default="runs/quickstart")
    p.add_argument("--demos", type=int, default=100)
    p.add_argument("--iterations", type=int, default=150)
    p.add_argument("--episodes", type=int, default=100)

    p = sub.add_parser("reproduce", help="a figure of the paper: fig4, fig5, fig6 or fig7")
    p.add_argument("figure")
    p.add_argument("--quick", action="store_true", help="a small version that runs in minutes")
    p.add_argument("--out", required=True)
    _executor_args(p)

    p = sub.add_parser("sweep", help="train and score learners over scenarios x objects x seeds")
    p.add_argument("--scenario", action="append", required=True, help="repeatable: a scenario name or file")
    p.add_argument("--learner", action="append", required=True, help="repeatable: see `normsim learners`")
    p.add_argument("--objects", type=int, nargs="+", default=[1], metavar="N")
    p.add_argument("--seeds", type=int, nargs="+", default=[0], metavar="SEED")
    p.add_argument("--demos", type=int, default=100, help="demonstration episodes per job")
    p.add_argument("--iterations", type=int, default=100)
    p.add_argument("--eval-every", type=int, default=0, metavar="K", help="0: evaluate after the last iteration only")
    p.add_argument("--eval-episodes", type=int, default=50)
    p.add_argument("--hp", action="append", metavar="LEARNER.NAME=VALUE", help="a learner's hyperparameter")
    p.add_argument("--out", required=True)
    _executor_args(p)
    return parser


def _executor_args(p: argparse.ArgumentParser) -> None:
    from normsim.experiments.executors import EXECUTORS

    p.add_argument("--executor", choices=EXECUTORS, default="serial",
                   help="serial: one job after another here; ray: each job a Ray task (pip install 'normsim[ray]')")
    p.add_argument("--address", help="an existing Ray cluster (e.g. auto, or HOST:6379); default: a local Ray")
    p.add_argument("--resume", action="store_true", help="keep the jobs already saved in --out and run the rest")
    p.add_argument("--retries", type=int, default=2, help="times a failing job is tried again (default 2)")


def use_threads() -> None:
    """One torch thread unless NORMSIM_THREADS says otherwise.

    normsim's tensors are small ([K+1, S, A] with S in the hundreds); on them thread
    start-up and hand-off cost more than the work, and on a loaded 2-core machine a
    2-thread elementwise op was measured 600x slower than the same op on one thread.
    """
    import os

    import torch

    torch.set_num_threads(int(os.environ.get("NORMSIM_THREADS", "1")))


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    if args.command not in {"validate", "learners"}:
        use_threads()
    try:
        return COMMANDS[args.command](args)
    except NormsimError as error:
        print(f"normsim: {error}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("normsim: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
