"""Learning from people: CNIRL and BC trained on imperfect demonstrations, scored against the expert.

    nice -n 10 python benchmarks/imperfect_demos.py [--scenario cocktail_party --objects 2]
        [--epsilons 0.1 0.2 0.3] [--demos 10 25 50 200] [--seeds 0] [--iterations 200]
        [--bc-iterations 50] [--episodes 60] [--out benchmarks/results/imperfect_demos.json]
        [--plot docs/results/learning_from_people.png]

People are not the expert: they slip, hesitate and take a wrong turn. A stand-in for that is
the norm expert with probability epsilon of a uniformly random valid action at each step
(the demonstrator's own rates are recorded too). For each epsilon and seed s, 200 (the largest
``--demos``) episodes are drawn with seed s, and each smaller set is their first N episodes (so
the curves run over nested data). Each learner is trained on them with seed s (``normsim.training.train``,
as ``normsim train`` does) and scored on ``--episodes`` held-out episodes (``evaluate_policy``:
the learned policy and the expert on the same worlds, seeds never used for demonstrations).

The headline: the fewest episodes from which CNIRL's help and avoid-failure rates are both within
0.05 of the expert's (mean over seeds), at that size and every larger one, per epsilon.
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

import numpy as np
import torch

from normsim.evaluation.rollout import LearnerPolicy, rollout
from normsim.expert import NormExpert
from normsim.files import write_atomic
from normsim.training import TrainConfig, evaluate_policy, train
from normsim.worlds import make_world

ROOT = Path(__file__).resolve().parents[1]
TOLERANCE = 0.05
RATES = ("help_rate", "avoid_failure_rate")


class NoisyExpert:
    """The norm expert, but with probability ``epsilon`` each step a uniformly random valid action.

    The expert is asked every step (its norm monitor follows the episode either way). The noise has a
    generator of its own, drawn from the episode's first, so epsilon 0 is the expert's policy, not its
    very draws."""

    def __init__(self, world: Any, epsilon: float):
        self.expert, self.epsilon, self.valid = NormExpert(world), epsilon, world.mdp.valid

    def reset(self, env: Any, agent: str, rng: np.random.Generator) -> None:
        self.env = env
        self.expert.reset(env, agent, rng)
        self.noise = np.random.default_rng(rng.integers(2**63))

    def act(self, observation: Any) -> int:
        action = self.expert.act(observation)
        if self.noise.random() < self.epsilon:
            action = int(self.noise.choice(np.flatnonzero(self.valid[self.env.state_index])))
        return action


def run_one(world: Any, demos: Any, learner: str, iterations: int, seed: int, episodes: int) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as folder:
        start = time.perf_counter()
        model = train(world, demos, Path(folder) / "model",
                      TrainConfig(learner=learner, iterations=iterations, seed=seed, checkpoint_every=max(1, iterations),
                                  pictures=False, progress=False))
        seconds = time.perf_counter() - start
    scores = evaluate_policy(world, LearnerPolicy(model, world), episodes, seed=seed)
    row = {rate: scores[rate] for rate in RATES}
    row.update({f"expert_{rate}": scores[f"expert_{rate}"] for rate in RATES})
    row.update({f"{rate}_gap": row[rate] - row[f"expert_{rate}"] for rate in RATES})
    return {**row, "train_seconds": round(seconds, 2)}


def summarise(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Mean over seeds per (learner, epsilon, demos)."""
    groups: dict[tuple, list[dict]] = {}
    for row in rows:
        groups.setdefault((row["learner"], row["epsilon"], row["demos"]), []).append(row)
    summary = []
    for (learner, epsilon, demos), group in sorted(groups.items()):
        mean = {key: float(np.mean([r[key] for r in group])) for key in
                (*RATES, *(f"expert_{r}" for r in RATES), *(f"{r}_gap" for r in RATES), "demonstrator_help_rate",
                 "demonstrator_avoid_failure_rate")}
        worst = max(abs(mean[f"{r}_gap"]) for r in RATES)
        summary.append({"learner": learner, "epsilon": epsilon, "demos": demos, "seeds": len(group), **mean,
                        "worst_gap": worst, "within_tolerance": worst <= TOLERANCE})
    return summary


def episodes_needed(summary: list[dict[str, Any]], learner: str, epsilon: float) -> int | None:
    """The fewest demos from which this learner stays within the tolerance at every larger size of the grid."""
    sizes = sorted((s["demos"], s["within_tolerance"]) for s in summary if s["learner"] == learner and s["epsilon"] == epsilon)
    needed = None
    for demos, ok in reversed(sizes):
        if not ok:
            break
        needed = demos
    return needed


def plot(summary: list[dict[str, Any]], path: Path, title: str) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(10, 4), dpi=110)
    FigureCanvasAgg(figure)
    epsilons = sorted({s["epsilon"] for s in summary})
    palette = iter(("#1f77b4", "#ff7f0e", "#d62728", "#9467bd", "#8c564b", "#17becf"))
    colors = {e: "#222222" if e == 0 else next(palette, "#7f7f7f") for e in epsilons}  # (black: the expert itself)
    for panel, rate in enumerate(RATES):
        axes = figure.add_subplot(1, 2, panel + 1)
        axes.axhspan(-TOLERANCE, TOLERANCE, color="#dddddd", zorder=0, label=f"within {TOLERANCE} of the expert")
        for learner, style in (("cnirl", "-o"), ("bc", "--s")):
            for epsilon in epsilons:
                points = sorted((s["demos"], s[f"{rate}_gap"]) for s in summary if s["learner"] == learner and s["epsilon"] == epsilon)
                if points:
                    xs, ys = zip(*points)
                    axes.plot(xs, ys, style, color=colors[epsilon], markersize=4, linewidth=1.4,
                              label=f"{learner}, epsilon {epsilon:g}")
        axes.set_xscale("log")
        sizes = sorted({s["demos"] for s in summary})
        axes.set_xticks(sizes)
        axes.set_xticklabels([str(n) for n in sizes])
        axes.axhline(0, color="black", linewidth=0.6)
        axes.set_xlabel("demonstration episodes")
        axes.set_ylabel(f"{rate.replace('_', ' ')}: learner - expert")
        axes.set_title(f"{rate.replace('_', ' ')} ({'higher' if rate == 'help_rate' else 'lower'} is better)", fontsize=10)
        if panel == 1:
            axes.legend(fontsize=7, loc="best")
    figure.suptitle(title, fontsize=10)
    figure.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, lambda tmp: figure.savefig(tmp, format="png"))


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--scenario", default="cocktail_party")
    p.add_argument("--objects", type=int, default=2)
    p.add_argument("--epsilons", type=float, nargs="+", default=[0.1, 0.2, 0.3])
    p.add_argument("--demos", type=int, nargs="+", default=[10, 25, 50, 200])
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--learners", nargs="+", default=["cnirl", "bc"])
        # The defaults fit ~15 minutes on two shared cores: fewer CNIRL iterations than `normsim train`'s 300 (200),
    # 50 BC epochs, one seed, 60 held-out episodes (120 requests of 2 guests).
    p.add_argument("--iterations", type=int, default=200, help="CNIRL iterations")
    p.add_argument("--bc-iterations", type=int, default=50, help="BC epochs")
    p.add_argument("--episodes", type=int, default=60, help="held-out episodes per score")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "imperfect_demos.json"))
    p.add_argument("--plot", default=str(ROOT / "docs" / "results" / "learning_from_people.png"))
    p.add_argument("--plot-only", action="store_true", help="draw --plot from the rows already in --out")
    args = p.parse_args(argv)
    if args.plot_only:
        saved = json.loads(Path(args.out).read_text())
        plot(saved["summary"], Path(args.plot), saved["title"])
        return 0
    torch.set_num_threads(1)
    world = make_world(args.scenario, objects=args.objects)
    command = "python benchmarks/imperfect_demos.py " + " ".join(argv if argv is not None else sys.argv[1:])
    rows: list[dict[str, Any]] = []
    started = time.perf_counter()
    for epsilon in args.epsilons:
        for seed in args.seeds:
            made = rollout(world, NoisyExpert(world, epsilon), episodes=max(args.demos), seed=seed, record=True)
            for n in sorted(args.demos):
                demos = made.demos.episodes(slice(0, n))
                for learner in args.learners:
                    iterations = args.iterations if learner == "cnirl" else args.bc_iterations
                    row = {"learner": learner, "epsilon": epsilon, "demos": n, "seed": seed, "iterations": iterations,
                           "episodes": args.episodes, "demonstrator_help_rate": made.metrics["help_rate"],
                           "demonstrator_avoid_failure_rate": made.metrics["avoid_failure_rate"],
                           **run_one(world, demos, learner, iterations, seed, args.episodes)}
                    rows.append(row)
                    print(json.dumps(row), flush=True)
                    _write(args, world, rows, command, started)
    result = _write(args, world, rows, command, started)
    plot(result["summary"], Path(args.plot), result["title"])
    print(json.dumps(result["episodes_needed"], indent=2))
    return 0


def _write(args: argparse.Namespace, world: Any, rows: list[dict], command: str, started: float) -> dict[str, Any]:
    summary = summarise(rows)
    needed = {learner: {f"{e:g}": episodes_needed(summary, learner, e) for e in args.epsilons} for learner in args.learners}
    seeds = f"{len(args.seeds)} seed{'s' if len(args.seeds) > 1 else ''}"
    title = (f"{args.scenario} with {', '.join(k.describe() for k in world.kinds.values())}: learners trained on the expert "
             f"with epsilon random actions, scored on {args.episodes} held-out episodes ({seeds})")
    result = {"scenario": args.scenario, "objects": args.objects, "command": command, "title": title, "tolerance": TOLERANCE,
              "seconds": round(time.perf_counter() - started, 1), "episodes_needed": needed, "summary": summary, "rows": rows}
    write_atomic(Path(args.out), json.dumps(result, indent=1))
    return result


if __name__ == "__main__":
    sys.exit(main())
