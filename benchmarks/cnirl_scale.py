"""CNIRL seconds per iteration on the shipped worlds, today's full batch beside minibatches.

    python benchmarks/cnirl_scale.py [--scenarios cocktail_party marathon] [--objects 1 2 5 10 20 50]
        [--demos 200] [--iterations 15] [--warmup 5] [--batch-size 1024] [--rounds 1] [--demos-dir DIR]
        [--baseline REF]

Per scenario and number of objects: ``make_world``, 200 expert demonstrations
(``rollout(record=True)``, seed 0; ``--demos-dir`` caches them as .npz), and three learners
side by side in this one process, stepped in turn so that a shared machine slows all alike:

* ``baseline`` (with ``--baseline REF``): CNIRL with its defaults as the git commit REF has it,
  timed on the same demonstrations in a process of its own over a ``git worktree`` of REF (no
  frozen copy of old code is kept here), right after this code's learners at the same size;
* ``full_batch``: ``normsim.learners.cnirl.CNIRL(batch_size=None, activation="joint", structured=False)``,
  the defaults before ``auto``, on today's code (the speed-up of the iteration itself);
* ``minibatch``: ``normsim.learners.cnirl.CNIRL(batch_size=B)``: B demonstration steps drawn
  per iteration (the full batch where the merged rows are fewer than B);
* ``per_entity``: the same with ``activation="per_entity", structured=True`` (the settings
  README advises for large rooms: one activation network per kind, shared by its entities);
* ``default``: ``CNIRL()``, its ``auto`` settings chosen by the world's shape (docs/generality.md).

Reported per learner: the median seconds of ``train_step`` after ``--warmup`` steps, the
demonstration rows (merged (state, context) pairs; per iteration B for minibatches), and the
split of the median step into planning (the soft VI forward and its adjoint), the activation
network's forward, and the rest (likelihood, the network's backward, Adam). ``--rounds R``
measures every size R times over, one sweep over the sizes after another, and reports each
figure's median over the rounds (each round's seconds kept in ``rounds_seconds``): a shared
machine's slow spells last minutes and can hit one size of one sweep, which would move the
t(N) / t(5) ratios. One torch thread. Writes benchmarks/results/cnirl_scale.json and
cnirl_scale.png (log-log).
"""
from __future__ import annotations

import argparse
import contextlib
import itertools
import json
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any, Callable

import torch

ROOT = Path(__file__).resolve().parents[1]

import normsim.planning as planning
from normsim.cliargs import count
from normsim.demos import Demonstrations, load_demonstrations, save_demonstrations
from normsim.evaluation.rollout import rollout
from normsim.errors import NormsimError
from normsim.files import FileRefused, check_output_file, check_output_folder, write_atomic
from normsim.learners.cnirl import CNIRL
from normsim.worlds import make_world

RESULTS = ROOT / "benchmarks" / "results"
LEARNERS = ("baseline", "full_batch", "minibatch", "per_entity", "default")


# Run in the baseline checkout's own interpreter state: only the public API every version has.
BASELINE_STEP = """
import json, statistics, sys, time, torch
torch.set_num_threads({threads})
from normsim.demos import load_demonstrations
from normsim.learners.cnirl import CNIRL
from normsim.worlds import make_world
learner = CNIRL(make_world({scenario!r}, objects={objects}).problem(), seed=0)
learner.setup(load_demonstrations({demos!r}))
for _ in range({warmup}):
    learner.train_step()
seconds = []
for _ in range({iterations}):
    start = time.perf_counter()
    learner.train_step()
    seconds.append(time.perf_counter() - start)
print(json.dumps(seconds))
"""


@contextlib.contextmanager
def checkout(ref: str) -> Any:
    """A detached ``git worktree`` of ``ref`` in a temporary folder, removed afterwards."""
    with tempfile.TemporaryDirectory(prefix="normsim-baseline-") as tmp:
        folder = Path(tmp) / "checkout"
        subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "--quiet", str(folder), ref],
                       check=True, capture_output=True, text=True)
        try:
            yield folder
        finally:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(folder)], capture_output=True)


def baseline_seconds(code: Path, scenario: str, objects: int, demos: Path, args: argparse.Namespace) -> list[float]:
    script = BASELINE_STEP.format(threads=args.threads, scenario=scenario, objects=objects, demos=str(demos),
                                  warmup=args.warmup, iterations=args.iterations)
    env = {**os.environ, "PYTHONPATH": str(code), "OMP_NUM_THREADS": str(args.threads)}
    done = subprocess.run([sys.executable, "-c", script], env=env, cwd=code, capture_output=True, text=True, check=True)
    return json.loads(done.stdout.strip().splitlines()[-1])


def demonstrations(scenario: str, objects: int, n_demos: int, cache: Path) -> tuple[Demonstrations, Path]:
    path = cache / f"{scenario}_{objects}_{n_demos}.npz"
    if path.exists():
        return load_demonstrations(path), path
    demos = rollout(make_world(scenario, objects=objects), episodes=n_demos, seed=0, record=True).demos
    path.parent.mkdir(parents=True, exist_ok=True)
    save_demonstrations(demos, path)
    return demos, path


class Split:
    """Seconds spent in the planning functions and the activation network while it is the active clock."""

    def __init__(self, module: Any) -> None:
        self.active: dict[str, float] | None = None
        for name in ("_soft_forward", "_soft_adjoint"):
            setattr(module, name, self._timed(getattr(module, name), "planning"))

    def _timed(self, f: Callable, key: str) -> Callable:
        def timed(*args: Any, **kwargs: Any) -> Any:
            start = time.perf_counter()
            try:
                return f(*args, **kwargs)
            finally:
                if self.active is not None:
                    self.active[key] = self.active.get(key, 0.0) + time.perf_counter() - start
        return timed

    def watch(self, learner: Any) -> None:
        learner._activation_T = self._timed(learner._activation_T, "activation")


def measure(scenario: str, objects: int, args: argparse.Namespace, split: Split, baseline: Path | None) -> list[dict]:
    world = make_world(scenario, objects=objects)
    demos, demos_path = demonstrations(scenario, objects, args.demos, args.demos_dir)
    problem = world.problem()
    make = {"full_batch": lambda: CNIRL(problem, seed=0, batch_size=None, activation="joint", structured=False),
            "minibatch": lambda: CNIRL(problem, seed=0, batch_size=args.batch_size, activation="joint", structured=False),
            "per_entity": lambda: CNIRL(problem, seed=0, batch_size=args.batch_size, activation="per_entity",
                                        structured=True),
            "default": lambda: CNIRL(problem, seed=0)}  # the ``auto`` settings, by the world's shape
    learners = {name: build() for name, build in make.items() if name in args.learners}
    for learner in learners.values():
        learner.setup(demos)
        split.watch(learner)
        for _ in range(args.warmup):
            learner.train_step()
    steps: dict[str, list[dict[str, float]]] = {name: [] for name in learners}
    for _ in range(args.iterations):
        for name, learner in learners.items():  # in turn: both see the same load
            split.active = {}
            start = time.perf_counter()
            learner.train_step()
            steps[name].append({"total": time.perf_counter() - start, **split.active})
            split.active = None
    rows = []
    for name, learner in learners.items():
        timed = steps[name]
        totals = [t["total"] for t in timed]
        parts = {key: statistics.median(t.get(key, 0.0) for t in timed) for key in ("planning", "activation")}
        merged = int(learner._demos["states"].shape[0])
        batch = getattr(learner, "uses_minibatches", lambda: False)()
        rows.append({
            "scenario": scenario, "objects": objects, "learner": name, "reward_functions": learner.n_rewards,
            "demonstration_steps": int(demos.n_steps), "demonstration_rows": merged,
            "rows_per_iteration": args.batch_size if batch else merged,
            "seconds_per_iteration": statistics.median(totals), "mean_seconds": sum(totals) / len(totals),
            "planning_seconds": parts["planning"], "activation_seconds": parts["activation"],
            "rest_seconds": max(statistics.median(totals) - parts["planning"] - parts["activation"], 0.0),
        })
        print(json.dumps(rows[-1]), flush=True)
    if baseline is not None:
        totals = baseline_seconds(baseline, scenario, objects, demos_path, args)
        rows.append({**rows[0], "learner": "baseline", "seconds_per_iteration": statistics.median(totals),
                     "mean_seconds": sum(totals) / len(totals), "planning_seconds": None, "activation_seconds": None,
                     "rest_seconds": None, "ref": args.baseline})
        print(json.dumps(rows[-1]), flush=True)
    return rows


def median_rows(rounds: list[list[dict]]) -> list[dict]:
    """One row per (scenario, objects, learner): each timing's median over the rounds, and the rounds' seconds."""
    groups: dict[tuple, list[dict]] = {}
    for row in itertools.chain.from_iterable(rounds):
        groups.setdefault((row["scenario"], row["objects"], row["learner"]), []).append(row)
    return [{**runs[0], **{key: statistics.median(r[key] for r in runs) for key in runs[0]
                           if (key.endswith("seconds") or key == "seconds_per_iteration") and runs[0][key] is not None},
             "rounds_seconds": [r["seconds_per_iteration"] for r in runs]} for runs in groups.values()]


def ratios(rows: list[dict]) -> dict:
    """t(N) / t(5) per scenario and learner, and baseline / learner per size (the speed-ups)."""
    out: dict[str, Any] = {}
    table = {(r["scenario"], r["learner"], r["objects"]): r["seconds_per_iteration"] for r in rows}
    for scenario in sorted({r["scenario"] for r in rows}):
        for learner in LEARNERS:
            base = table.get((scenario, learner, 5))
            if base:
                out[f"{scenario}/{learner}/t(N)/t(5)"] = {str(n): table[(s, l, n)] / base for (s, l, n) in table
                                                          if s == scenario and l == learner}
        for learner in LEARNERS[1:]:
            out[f"{scenario}/speedup(baseline/{learner})"] = {
                str(n): table[(s, "baseline", n)] / table[(s, learner, n)]
                for (s, l, n) in table if s == scenario and l == learner and (s, "baseline", n) in table}
    return out


def plot(rows: list[dict], path: Path, batch_size: int) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    scenarios = sorted({r["scenario"] for r in rows})
    fig, axes = plt.subplots(1, len(scenarios), figsize=(5.5 * len(scenarios), 4.2), squeeze=False)
    for ax, scenario in zip(axes[0], scenarios):
        labels = {"baseline": "CNIRL at --baseline REF", "full_batch": "full batch", "minibatch": f"batch_size={batch_size}",
                  "per_entity": f"batch_size={batch_size}, per_entity", "default": "default (auto)"}
        for learner, style in zip(LEARNERS, ("o--", "x-", "s-", "^-", "D-")):
            pts = sorted((r["objects"], r["seconds_per_iteration"]) for r in rows
                         if r["scenario"] == scenario and r["learner"] == learner)
            if pts:
                ax.loglog(*zip(*pts), style, label=labels[learner])
        pts = sorted((r["objects"], r["seconds_per_iteration"]) for r in rows
                     if r["scenario"] == scenario and r["learner"] == "minibatch")
        if pts:
            n0, t0 = next(((n, t) for n, t in pts if n == 5), pts[0])
            xs = [p[0] for p in pts]
            ax.loglog(xs, [t0 * n / n0 for n in xs], ":", color="grey", label="linear in N (through N=5)")
            ax.loglog(xs, [t0 * (n / n0) ** 2 for n in xs], ":", color="black", label="quadratic in N")
        ax.set_title(f"{scenario}: 200 demonstrations")
        ax.set_xlabel("objects N (2N + 1 reward functions on the party)")
        ax.set_ylabel("seconds per train_step (median)")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def refuse_bad_output(parser: argparse.ArgumentParser, flag: str, path: Path, check: Callable[[Path], Path]) -> None:
    try:
        check(path)
    except FileRefused as error:
        parser.error(f"{flag} {path}: {error}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scenarios", nargs="+", default=["cocktail_party", "marathon"])
    parser.add_argument("--objects", type=count(1), nargs="+", default=[1, 2, 5, 10, 20, 50])
    parser.add_argument("--demos", type=count(1), default=200)
    parser.add_argument("--iterations", type=count(1), default=15)
    parser.add_argument("--warmup", type=count(0), default=5)
    parser.add_argument("--batch-size", type=count(1), default=1024)
    parser.add_argument("--rounds", type=count(1), default=1, help="sweeps over the sizes; figures are medians over them")
    parser.add_argument("--threads", type=count(1), default=1)
    parser.add_argument("--demos-dir", type=Path, default=None, help="where the demonstrations are cached (default: a temporary folder)")
    parser.add_argument("--baseline", default=None, metavar="REF", help="a git commit to time CNIRL's defaults of, side by side")
    parser.add_argument("--learners", nargs="+", choices=LEARNERS[1:], default=list(LEARNERS[1:]),
                        help="which of this code's learners to time (e.g. only default)")
    parser.add_argument("--out", type=Path, default=RESULTS / "cnirl_scale.json")
    args = parser.parse_args()
    try:  # bad scenarios and output paths are refused before any work
        for scenario in args.scenarios:
            make_world(scenario, objects=1)
    except NormsimError as error:
        parser.error(str(error))
    refuse_bad_output(parser, "--out", args.out, check_output_file)
    refuse_bad_output(parser, "--out", args.out.with_suffix(".png"), check_output_file)  # (--out is a file: it has a name)
    if args.demos_dir is not None:
        refuse_bad_output(parser, "--demos-dir", args.demos_dir, check_output_folder)
    torch.set_num_threads(args.threads)
    with contextlib.ExitStack() as stack:
        if args.demos_dir is None:
            args.demos_dir = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="normsim-demos-")))
        baseline = None
        if args.baseline is not None:
            try:
                baseline = stack.enter_context(checkout(args.baseline))
            except subprocess.CalledProcessError as error:
                parser.error(f"--baseline {args.baseline}: not a commit of this repository ({error.stderr.strip()[:200]})")
        run(parser, args, Split(planning), baseline)


def run(parser: argparse.ArgumentParser, args: argparse.Namespace, split: Split, baseline: Path | None) -> None:
    sizes = [(scenario, objects) for scenario in args.scenarios for objects in args.objects]
    refused: list[dict] = []
    rounds: list[list[dict]] = []
    for _ in range(args.rounds):
        rounds.append([])
        for scenario, objects in sizes:
            try:
                rounds[-1] += measure(scenario, objects, args, split, baseline)
            except NormsimError as error:  # a size the world refuses (e.g. more locations than cells) is reported, not fatal
                refused.append({"scenario": scenario, "objects": objects, "error": f"{type(error).__name__}: {error}"})
                print(json.dumps(refused[-1]), flush=True)
        sizes = [size for size in sizes if size not in {(r["scenario"], r["objects"]) for r in refused}]
    measured = median_rows(rounds)
    rows = measured + refused
    if not measured:
        parser.exit(2, f"{parser.prog}: error: no size could be measured ({rows[0]['error'] if rows else 'none given'})\n")
    result = {
        "command": "python " + " ".join(["benchmarks/cnirl_scale.py", *sys.argv[1:]]),
        "date": datetime.now(timezone.utc).isoformat(timespec="seconds"),
        "machine": {"platform": platform.platform(), "python": platform.python_version(), "torch": torch.__version__,
                    "threads": args.threads},
        "demonstrations": args.demos, "iterations": args.iterations, "warmup": args.warmup, "batch_size": args.batch_size,
        "rounds": args.rounds, "baseline": args.baseline,
        "ratios": ratios(measured), "rows": rows,
    }
    args.out.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(args.out, json.dumps(result, indent=2) + "\n")
    plot(measured, args.out.with_suffix(".png"), args.batch_size)
    print(json.dumps(result["ratios"], indent=2))


if __name__ == "__main__":
    main()
