"""The Ray executor against the serial one on the same sweep, side by side in one run.

    python benchmarks/sweep_speedup.py [--seeds 0 1 2 3] [--objects 1 2] [--learners cnirl bc]
                                       [--iterations 100] [--demos 100] [--out DIR]

The sweep is ``normsim sweep``'s grid: by default CNIRL and behavioural cloning on the
cocktail party with 1 and 2 guests and 4 seeds, 16 ``train`` jobs of 100 demonstrations
and 100 iterations, evaluated on 50 held-out episodes. It runs three ways, one after
another: serially in this process; on a local Ray with one worker per core (Ray's
start-up and shutdown inside its time); and, as the machine's ceiling for any executor,
as two independent ``normsim sweep --executor serial`` processes side by side, each with
half the seeds. Writes the wall-clock times, the speed-ups and whether Ray gave the
serial results to benchmarks/results/sweep_speedup.json.
"""
from __future__ import annotations

import argparse
import json
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from normsim.experiments import compare
from normsim.experiments.sweep import SweepOptions
from normsim.files import write_atomic


def two_processes(args: argparse.Namespace, root: Path) -> float:
    """Wall-clock seconds of the same jobs as two serial sweeps running at once."""
    halves = [args.seeds[: len(args.seeds) // 2], args.seeds[len(args.seeds) // 2:]]
    start = time.perf_counter()
    processes = [
        subprocess.Popen([sys.executable, "-m", "normsim.cli", "sweep", "--scenario", "cocktail_party",
                          *[x for name in args.learners for x in ("--learner", name)],
                          "--objects", *map(str, args.objects), "--seeds", *map(str, seeds),
                          "--demos", str(args.demos), "--iterations", str(args.iterations), "--eval-episodes", "50",
                          "--out", str(root / f"half{i}")], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        for i, seeds in enumerate(halves)]
    if any(p.wait() for p in processes):
        raise SystemExit("a two-process sweep failed")
    return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2, 3])
    parser.add_argument("--objects", type=int, nargs="+", default=[1, 2])
    parser.add_argument("--learners", nargs="+", default=["cnirl", "bc"])
    parser.add_argument("--iterations", type=int, default=100)
    parser.add_argument("--demos", type=int, default=100)
    parser.add_argument("--out", help="where the sweeps go (default: a temporary folder)")
    args = parser.parse_args()
    grid = compare.Grid(scenarios=("cocktail_party",), learners=args.learners, objects=args.objects,
                        seeds=args.seeds, demos=args.demos, iterations=args.iterations, eval_episodes=50)
    with tempfile.TemporaryDirectory() as scratch:
        root = Path(args.out or scratch)
        seconds, results = {}, {}
        for executor in ("serial", "ray"):
            start = time.perf_counter()
            _, result = compare.run(grid, root / executor, SweepOptions(executor=executor))
            seconds[executor] = time.perf_counter() - start
            results[executor] = {i: {k: v for k, v in r.items() if k != "timing"} for i, r in result.results.items()}
            print(f"{executor}: {seconds[executor]:.1f} s for {len(result.results)} jobs", flush=True)
        seconds["two_processes"] = two_processes(args, root)
        print(f"two serial processes side by side: {seconds['two_processes']:.1f} s", flush=True)
    summary = {
        "command": "python benchmarks/sweep_speedup.py " + " ".join(sys.argv[1:]),
        "jobs": len(grid.jobs()), "grid": {k: list(v) if isinstance(v, tuple) else v for k, v in grid.__dict__.items()},
        "machine": {"platform": platform.platform(), "cpus": os.cpu_count(), "load_average": os.getloadavg()},
        "seconds": seconds,
        "ray_speedup": seconds["serial"] / seconds["ray"],
        "two_process_speedup": seconds["serial"] / seconds["two_processes"],
        "equal_results": results["serial"] == results["ray"],
    }
    print(f"Ray {summary['ray_speedup']:.2f}x, two plain processes {summary['two_process_speedup']:.2f}x "
          f"on {os.cpu_count()} CPUs; equal results: {summary['equal_results']}")
    write_atomic(Path(__file__).parent / "results" / "sweep_speedup.json", json.dumps(summary, indent=2) + "\n")


if __name__ == "__main__":
    main()
