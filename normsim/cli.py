"""The ``normsim`` command: parse, call the library, print."""
from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any, Callable, Sequence

from normsim import cliargs, clihelp
from normsim.cliargs import count, output_file, output_folder, print_rates, seed
from normsim.errors import MAX_LINE, NormsimError, bounded


# --- commands -----------------------------------------------------------------
def cmd_validate(args: argparse.Namespace) -> int:
    from normsim.validate import main_validate

    return main_validate(args.paths, args.scenario, strict=args.strict)


def cmd_demos(args: argparse.Namespace) -> int:
    from dataclasses import replace

    from normsim.demos import save_demonstrations
    from normsim.evaluation.rollout import rollout
    from normsim.provenance import demos_provenance

    if args.format == "minari":
        from normsim.minari_data import check_dataset_id, save_minari

        check_dataset_id(args.out, overwrite=args.overwrite)
    else:
        output_file(args.out, overwrite=args.overwrite)
    world = cliargs.world(args)
    result = rollout(world, episodes=args.episodes, seed=args.seed, record=True, progress=True)
    demos = replace(result.demos, provenance=demos_provenance(world))
    if args.format == "minari":
        save_minari(world, demos, args.out, overwrite=args.overwrite)
    else:
        save_demonstrations(demos, args.out)
    print(f"{args.out}: {args.episodes} episodes, {result.demos.n_steps} steps of {world.scenario.name} "
          f"({cliargs.objects(world)}), seed {args.seed}")
    print_rates("expert", result.metrics)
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
    from normsim.worlds import make_env

    if args.render:
        if args.episodes < 1:
            raise NormsimError("--render needs at least one episode", field="--episodes")
        output_file(args.render, "--render", overwrite=args.overwrite, suffix=".gif")
    world = cliargs.world(args)
    agents = list(make_env(world).possible_agents)
    robot, humans = None, {}
    for item in args.policy or []:
        agent, sep, spec = item.partition("=")
        if not sep:
            raise NormsimError(f"expected AGENT=POLICY, got {item[:120]!r}", field="--policy")
        if agent not in agents:
            raise NormsimError(f"no agent {agent[:60]!r} in this scenario (agents: {', '.join(agents)})", field="--policy")
        if agent == "robot":
            robot = _robot_policy(spec, world)
        elif spec == "random":
            humans[agent] = RandomPolicy()
        elif spec != "scripted":
            raise NormsimError(f"human agents take 'scripted' or 'random', not {spec[:60]!r}", field="--policy")
    result = rollout(world, robot, episodes=args.episodes, seed=args.seed, humans=humans,
                     render_episodes=1 if args.render else 0, progress=True)
    if args.render:
        from normsim.viz import save_gif

        try:
            save_gif(result.frames, args.render)
        except OSError as error:
            raise NormsimError(f"cannot write: {error.strerror or error}", file=args.render, field="--render") from None
    summary = result.summary()
    if args.json:
        print(json.dumps(finite({**summary, "metric_definitions": describe(world)}), indent=2))
    else:
        print_rates("robot", result.metrics)
        cliargs.print_meanings(world)
        for norm_id, row in result.norms.items():
            print(f"  {norm_id:<20} {row['modality']:<12} activated {row['activated']:>5}  "
                  f"fulfilled {row['fulfilled']:>5}  violated {row['violated']:>5}  dropped {row['dropped']:>5}")
        if args.render:
            print(f"episode 0 saved to {args.render}")
    return 0


def cmd_train(args: argparse.Namespace) -> int:
    from normsim.minari_data import read_demonstrations as load_demonstrations  # a .npz or a Minari dataset
    from normsim.training import TrainConfig, TrainingInterrupted, check_demonstrations, check_provenance, train

    if args.resume and args.overwrite:
        raise NormsimError("--resume continues the model, --overwrite moves it aside: choose one", field="--overwrite")
    output_folder(args.out)
    hyperparameters = clihelp.learner_hyperparameters(args.hp, [args.learner]).get(args.learner, {})  # before any work
    started = time.time()
    world = cliargs.world(args)
    demos = load_demonstrations(args.demos)
    check_demonstrations(demos, world, source=args.demos)  # (train checks them too; here the file is named)
    check_provenance(demos, world, source=args.demos, force=args.force)
    config = TrainConfig(learner=args.learner, iterations=args.iterations, seed=args.seed, eval_every=args.eval_every,
                         eval_episodes=args.eval_episodes, checkpoint_every=args.checkpoint_every,
                         hyperparameters=tuple(hyperparameters.items()))
    try:
        learner = train(world, demos, args.out, config, resume=args.resume, force=args.force,
                        if_exists="overwrite" if args.overwrite else "refuse")
    except TrainingInterrupted as stop:
        if stop.saved is None:
            saved = "no checkpoint was saved yet"
        else:
            last = "the last complete iteration" if stop.complete else "an earlier iteration"
            saved = f"{args.out}/checkpoint.pt holds iteration {stop.saved} ({last}; continue with --resume)"
        print(f"normsim: interrupted; {saved}", file=sys.stderr)
        return 130
    print(f"{args.out}: {learner.name} trained for {learner.iteration} iterations on {demos.n_episodes} demonstrations")
    clihelp.print_written(args.out, started)
    return 0


def cmd_evaluate(args: argparse.Namespace) -> int:
    from normsim.evaluation.metrics import describe
    from normsim.evaluation.rollout import LearnerPolicy
    from normsim.experiments.sweep import finite
    from normsim.training import evaluate_policy, load_model, scenario_changed

    world = cliargs.world(args)
    learner = load_model(args.model, world)
    if scenario_changed(args.model, world):
        print(f"normsim: note: the scenario or norm files differ from those {args.model} was trained on "
              f"(--set or edited files); the scores are of the model in this world", file=sys.stderr)
    result = evaluate_policy(world, LearnerPolicy(learner, world), args.episodes, args.seed, progress=not args.json)
    result = {"learner": learner.name, "iterations": learner.iteration, **result}
    if args.json:
        print(json.dumps(finite({**result, "metric_definitions": describe(world)}), indent=2))
    else:
        print_rates(learner.name, result)
        print_rates("expert", cliargs.expert_part(result))
        cliargs.print_meanings(world)
    return 0


def cmd_demos_import(args: argparse.Namespace) -> int:
    from normsim.recording.importing import cmd_demos_import as demos_import_command

    return demos_import_command(args)


def cmd_play(args: argparse.Namespace) -> int:
    from normsim.recording.play import cmd_play as play_command

    return play_command(args)


def cmd_export_norms(args: argparse.Namespace) -> int:
    from normsim.export import cmd_export_norms as export_norms_command

    return export_norms_command(args)


def cmd_learners(args: argparse.Namespace) -> int:
    return clihelp.print_learners(args.name)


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
    print_rates("cnirl", result)
    print_rates("expert", cliargs.expert_part(result))
    cliargs.print_meanings(world)  # as the scenario file declares them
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
        raise NormsimError(f"unknown figure {args.figure[:60]!r} (known: {', '.join(FIGURES)})", field="figure")
    _sweep_folder(args.out)
    paths = FIGURES[args.figure](Path(args.out), quick=args.quick, options=_sweep_options(args))
    for path in paths:
        print(path)
    return 0


def _sweep_folder(out: str) -> None:
    """A sweep's folder and the folders it writes (``jobs``, ``runs``), checked before the first job."""
    folder = output_folder(out)
    for name in ("jobs", "runs"):
        output_folder(str(folder / name))


def _sweep_options(args: argparse.Namespace):
    from normsim.experiments.executors import make_executor
    from normsim.experiments.sweep import SweepOptions

    make_executor(args.executor, args.address)  # a missing Ray or a stray --address: said before any work
    return SweepOptions(executor=args.executor, address=args.address, resume=args.resume, retries=args.retries)


def cmd_sweep(args: argparse.Namespace) -> int:
    from normsim.experiments.compare import Grid, run

    unique = lambda values: list(dict.fromkeys(values))  # noqa: E731  (--seeds 0 0 is one seed)
    hyperparameters = clihelp.learner_hyperparameters(args.hp, unique(args.learner))
    overrides = clihelp.sweep_overrides(args.set, unique(args.scenario))
    from normsim.ontology.scenarios import check_world_limits, load_scenario
    from normsim.training import check_learner_settings

    for learner in unique(args.learner):  # an unknown learner or a bad value: said before the first job
        refused = check_learner_settings(learner, hyperparameters.get(learner, {}))
        if refused is not None:
            raise refused
    for scenario in unique(args.scenario):  # so is a bad scenario file, at its FILE:LINE:COL
        for objects in unique(args.objects):
            check_world_limits(load_scenario(scenario, {**overrides, "objects": objects}))
    grid = Grid(scenarios=unique(args.scenario), learners=unique(args.learner), objects=unique(args.objects),
                seeds=unique(args.seeds), demos=args.demos, iterations=args.iterations, eval_every=args.eval_every,
                eval_episodes=args.eval_episodes, hyperparameters=hyperparameters, overrides=overrides)
    _sweep_folder(args.out)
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
    "demos-import": cmd_demos_import,
    "play": cmd_play,
    "rollout": cmd_rollout,
    "train": cmd_train,
    "evaluate": cmd_evaluate,
    "export-norms": cmd_export_norms,
    "learners": cmd_learners,
    "quickstart": cmd_quickstart,
    "reproduce": cmd_reproduce,
    "sweep": cmd_sweep,
}


class _Parser(argparse.ArgumentParser):
    """argparse with its errors as one line (``normsim: argument --seed: ...``) and exit 2."""

    def error(self, message: str):  # type: ignore[override]
        self.exit(2, f"normsim: {message[:MAX_LINE]} (see {self.prog} --help)\n")


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(prog="normsim", description="Robots that learn social norms from demonstrations.")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_Parser)
    _add_validate(sub)
    _add_demos(sub)

    from normsim.recording.importing import add_import_parser
    from normsim.recording.play import add_play_parser

    add_import_parser(sub)  # `normsim demos import FILE ...` (main routes it here)
    add_play_parser(sub)
    _add_rollout(sub)
    _add_train(sub)
    _add_evaluate(sub)

    from normsim.export import add_export_parser

    add_export_parser(sub)
    _add_learners_and_quickstart(sub)
    _add_reproduce(sub)
    _add_sweep(sub)
    return clihelp.explain(parser)  # every option's default in --help


def _add_validate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("validate", help="check norm and scenario files")
    p.add_argument("paths", nargs="+", help="files or folders (every YAML file inside)")
    p.add_argument("--scenario", help="check norm files as this scenario's norms (its vocabulary, every cell)")
    p.add_argument("--strict", action="store_true", help="treat warnings (e.g. an undeclared obligation/prohibition clash) as errors: exit 2")


def _add_demos(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demos", help="write expert demonstrations (`normsim demos import FILE`: logged ones)")
    cliargs.scenario_args(p)
    p.add_argument("--episodes", type=count(1), default=200)
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--out", required=True, help="the .npz file to write, or with --format minari a Minari dataset id")
    p.add_argument("--format", choices=("npz", "minari"), default="npz",
                   help="npz: normsim's file; minari: a Minari dataset in $MINARI_DATASETS_PATH (pip install 'normsim[data]')")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")


def _add_rollout(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("rollout", help="run multi-agent episodes with a policy per agent")
    cliargs.scenario_args(p)
    p.add_argument("--policy", action="append", metavar="AGENT=POLICY",
                   help="robot=expert|random|MODEL_DIR; a human agent =scripted|random")
    p.add_argument("--episodes", type=count(0), default=100)
    p.add_argument("--seed", type=seed, default=1)
    p.add_argument("--render", metavar="FILE.gif", help="save the first episode as an animated GIF")
    p.add_argument("--overwrite", action="store_true", help="replace --render's file if it exists")
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _add_train(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("train", help="fit a learner to demonstrations")
    cliargs.scenario_args(p)
    p.add_argument("--learner", default="cnirl", help="see `normsim learners`")
    p.add_argument("--demos", required=True, help="a file written by `normsim demos`, or a Minari dataset (id or folder)")
    p.add_argument("--iterations", type=count(0), default=300)
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--out", required=True, help="the model folder (refused if it holds a model: see --resume, --overwrite)")
    p.add_argument("--eval-every", type=count(0), default=0, metavar="K",
                   help="every K iterations, score the learned policy beside the expert on held-out episodes")
    p.add_argument("--eval-episodes", type=count(1), default=50)
    p.add_argument("--checkpoint-every", type=count(1), default=10)
    p.add_argument("--resume", action="store_true", help="continue from the folder's checkpoint")
    p.add_argument("--overwrite", action="store_true", help="move a model already in --out aside (to OUT.old-TIME), then train")
    p.add_argument("--force", action="store_true",
                   help="resume (or train) although demos, scenario or learner settings differ from the recorded ones")
    p.add_argument("--hp", action="append", metavar="NAME=VALUE", help=HP_HELP)


def _add_evaluate(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("evaluate", help="score a trained model beside the expert on held-out episodes")
    cliargs.scenario_args(p)
    p.add_argument("--model", required=True, help="a folder written by `normsim train`")
    p.add_argument("--episodes", type=count(1), default=200)
    p.add_argument("--seed", type=seed, default=1)
    p.add_argument("--json", action="store_true", help="print one JSON object")


def _add_learners_and_quickstart(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("learners", help="list the learners (built in and installed), or one learner's settings")
    p.add_argument("name", nargs="?", help="a learner: list its settings with type, default and meaning")

    p = sub.add_parser("quickstart", help="a small end-to-end run: demonstrations, CNIRL, evaluation")
    p.add_argument("--out", default="runs/quickstart")
    p.add_argument("--demos", type=int, default=100)
    p.add_argument("--iterations", type=int, default=150)
    p.add_argument("--episodes", type=int, default=100)


def _add_reproduce(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("reproduce", help="a figure of the paper: fig4, fig5, fig6 or fig7")
    p.add_argument("figure")
    p.add_argument("--quick", action="store_true", help="a small version that runs in minutes")
    p.add_argument("--out", required=True)
    _executor_args(p)


def _add_sweep(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("sweep", help="train and score learners over scenarios x objects x seeds")
    p.add_argument("--scenario", action="append", required=True, help="repeatable: a scenario name or file")
    p.add_argument("--learner", action="append", required=True, help="repeatable: see `normsim learners`")
    p.add_argument("--objects", type=count(1), nargs="+", default=[1], metavar="N")
    p.add_argument("--seeds", type=seed, nargs="+", default=[0], metavar="SEED")
    p.add_argument("--demos", type=count(1), default=100, help="demonstration episodes per job")
    p.add_argument("--iterations", type=count(0), default=100)
    p.add_argument("--eval-every", type=count(0), default=0, metavar="K", help="0: evaluate after the last iteration only")
    p.add_argument("--eval-episodes", type=count(1), default=50)
    p.add_argument("--hp", action="append", metavar="NAME=VALUE", help=HP_HELP + "; LEARNER.NAME=VALUE: for that learner only")
    p.add_argument("--set", action="append", metavar="KEY=VALUE", help="override a value of every scenario, e.g. gamma=0.9")
    p.add_argument("--out", required=True)
    _executor_args(p)


HP_HELP = "repeatable: a learner setting as a YAML value (see `normsim learners NAME`)"


def _executor_args(p: argparse.ArgumentParser) -> None:
    from normsim.experiments.executors import EXECUTORS

    p.add_argument("--executor", choices=EXECUTORS, default="serial",
                   help="serial: one job after another here; ray: each job a Ray task (pip install 'normsim[ray]')")
    p.add_argument("--address", help="an existing Ray cluster (e.g. auto, or HOST:6379); default: a local Ray")
    p.add_argument("--resume", action="store_true", help="keep the jobs already saved in --out and run the rest")
    p.add_argument("--retries", type=count(0), default=2, help="times a failing job is tried again (default 2)")


def use_threads() -> None:
    """One torch thread unless NORMSIM_THREADS says otherwise.

    normsim's tensors are small ([K+1, S, A] with S in the hundreds); on them thread
    start-up and hand-off cost more than the work, and on a loaded 2-core machine a
    2-thread elementwise op was measured 600x slower than the same op on one thread.
    """
    import os

    import torch

    torch.set_num_threads(int(os.environ.get("NORMSIM_THREADS", "1")))


def report(error: NormsimError) -> str:
    """The error as ``normsim: ...`` lines, bounded (``errors.bounded``)."""
    return "\n".join(bounded((problem.one_line() for problem in error.flatten()), prefix="normsim: "))


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv[:2] == ["demos", "import"]:  # a sub-action beside `demos SCENARIO`, parsed on its own
        argv = ["demos-import", *argv[2:]]
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as stop:  # a usage error (exit 2, said in one line) or --help (0): a code, as for any command
        return stop.code if isinstance(stop.code, int) else 2
    if args.command not in {"validate", "learners"}:
        use_threads()
    try:
        return COMMANDS[args.command](args)
    except NormsimError as error:
        print(report(error), file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("normsim: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
