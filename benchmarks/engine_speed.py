"""The generic engine against a baseline checkout, side by side: random play and expert demonstrations.

    python benchmarks/engine_speed.py --baseline /path/to/an/older/checkout [--objects 5] [--repeats 3]

Each measurement runs in a fresh process per code base (``PYTHONPATH`` picks it), alternating
the two, so both see the same machine load: random-play steps per second (every agent random,
``benchmarks/env_throughput.py``'s loop; in each process the best of ``--rounds`` runs, as
timeit does, since a shared machine's slow spells last seconds), and the wall time of a whole
``normsim demos cocktail_party --episodes 200`` process. Writes
``benchmarks/results/engine_speed.json`` with every repeat and the medians' ratios.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
THROUGHPUT = """
import sys
sys.path.insert(0, {bench!r})
from env_throughput import steps_per_second
print(steps_per_second({scenario!r}, {objects}, {steps}, rounds={rounds}))
"""


def _env(code: Path) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(code), "OMP_NUM_THREADS": "1"}


def throughput(code: Path, scenario: str, objects: int, steps: int, rounds: int) -> float:
    script = THROUGHPUT.format(bench=str(HERE), scenario=scenario, objects=objects, steps=steps, rounds=rounds)
    done = subprocess.run([sys.executable, "-c", script], env=_env(code), capture_output=True, text=True, check=True, cwd=code)
    return float(done.stdout.strip().splitlines()[-1])


def demos_seconds(code: Path, scenario: str, objects: int, episodes: int) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        command = [sys.executable, "-m", "normsim.cli", "demos", scenario, "--objects", str(objects),
                   "--episodes", str(episodes), "--seed", "0", "--out", str(Path(tmp) / "d.npz")]
        start = time.perf_counter()
        subprocess.run(command, env=_env(code), capture_output=True, text=True, check=True, cwd=code)
        return time.perf_counter() - start


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", type=Path, required=True, help="a checkout of the code to compare against")
    parser.add_argument("--objects", type=int, default=5)
    parser.add_argument("--steps", type=int, default=10_000, help="steps per round of random play")
    parser.add_argument("--rounds", type=int, default=5, help="rounds per process: the best counts")
    parser.add_argument("--episodes", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    if not (args.baseline / "normsim" / "__init__.py").is_file():
        parser.error(f"--baseline {args.baseline}: not a checkout of normsim (no normsim/__init__.py)")
    codes = {"this": HERE.parent, "baseline": args.baseline.resolve()}
    rows: dict[str, dict[str, list[float]]] = {name: {"party_steps_per_s": [], "marathon_steps_per_s": [], "party_demos_s": []}
                                               for name in codes}
    for repeat in range(args.repeats):
        for name, code in codes.items():
            rows[name]["party_steps_per_s"].append(throughput(code, "cocktail_party", args.objects, args.steps, args.rounds))
            rows[name]["marathon_steps_per_s"].append(throughput(code, "marathon", args.objects, args.steps, args.rounds))
            rows[name]["party_demos_s"].append(demos_seconds(code, "cocktail_party", args.objects, args.episodes))
        print(f"repeat {repeat + 1}/{args.repeats}: " + ", ".join(f"{n} {r['party_steps_per_s'][-1]:,.0f} steps/s, "
                                                              f"{r['party_demos_s'][-1]:.1f} s demos" for n, r in rows.items()))
    median = {name: {key: statistics.median(v) for key, v in r.items()} for name, r in rows.items()}
    ratios = {key: median["this"][key] / median["baseline"][key] for key in median["this"]}
    for key, ratio in ratios.items():
        print(f"{key:<22} this {median['this'][key]:>10,.2f}  baseline {median['baseline'][key]:>10,.2f}  ratio {ratio:.2f}")
    out = HERE / "results" / "engine_speed.json"
    out.parent.mkdir(exist_ok=True)
    from normsim.files import write_atomic

    write_atomic(out, json.dumps({"objects": args.objects, "steps": args.steps, "rounds": args.rounds, "episodes": args.episodes,
                                  "baseline": str(args.baseline), "runs": rows, "median": median,
                                  "ratio_this_over_baseline": ratios}, indent=2) + "\n")


if __name__ == "__main__":
    main()
