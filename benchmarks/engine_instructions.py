"""Instructions per env step, this code against a baseline checkout: a count that machine load cannot move.

    python benchmarks/engine_instructions.py --baseline /path/to/an/older/checkout [--scenario cocktail_party]
        [--objects 5] [--steps 1000]

Wall-clock rates on a shared machine swing by 2x from one minute to the next (see
``engine_speed.py``, which takes the best of several rounds for that reason). Here valgrind's
callgrind counts the instructions of ``env.step`` (a fixed cycle of 500 random joint actions,
resets included) in a fresh process per code base, at ``--steps`` and at twice as many steps;
the difference divided by ``--steps`` is the cost of one step, with start-up and imports
cancelled out. Needs ``valgrind`` on the PATH (``apt-get install valgrind``); slow (~1 minute
per code base). Writes ``benchmarks/results/engine_instructions.json``.
"""
from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
LOOP = """
import sys
import numpy as np
from normsim.worlds import make_env
env = make_env({scenario!r}, objects={objects})
rng = np.random.default_rng(0)
env.reset(seed=0)
plan = [{{agent: int(rng.integers(env.action_space(agent).n)) for agent in env.possible_agents}} for _ in range(500)]
for i in range({steps}):
    env.step(plan[i % 500])
    if not env.agents:
        env.reset(seed=i)
"""


def instructions(code: Path, scenario: str, objects: int, steps: int) -> int:
    """callgrind's instruction count of a whole process running ``steps`` steps."""
    script = LOOP.format(scenario=scenario, objects=objects, steps=steps)
    env = {**os.environ, "PYTHONPATH": str(code), "OMP_NUM_THREADS": "1"}
    done = subprocess.run(["valgrind", "--tool=callgrind", "--callgrind-out-file=/dev/null", sys.executable, "-c", script],
                          env=env, cwd=code, capture_output=True, text=True, check=True)
    return int(re.search(r"Collected : (\d+)", done.stderr).group(1))


def per_step(code: Path, scenario: str, objects: int, steps: int) -> float:
    return (instructions(code, scenario, objects, 2 * steps) - instructions(code, scenario, objects, steps)) / steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", type=Path, required=True, help="a checkout of the code to compare against")
    parser.add_argument("--scenario", default="cocktail_party")
    parser.add_argument("--objects", type=int, default=5)
    parser.add_argument("--steps", type=int, default=1000)
    args = parser.parse_args()
    if not (args.baseline / "normsim" / "__init__.py").is_file():
        parser.error(f"--baseline {args.baseline}: not a checkout of normsim (no normsim/__init__.py)")
    if shutil.which("valgrind") is None:
        sys.exit("valgrind is not installed (apt-get install valgrind)")
    counts = {name: per_step(code, args.scenario, args.objects, args.steps)
              for name, code in (("this", HERE.parent), ("baseline", args.baseline.resolve()))}
    ratio = counts["this"] / counts["baseline"]
    print(f"{args.scenario}, {args.objects} objects: this {counts['this']:,.0f} instructions/step, "
          f"baseline {counts['baseline']:,.0f} ({ratio:.2f}x)")
    from normsim.files import write_atomic

    write_atomic(HERE / "results" / "engine_instructions.json",
                 json.dumps({"scenario": args.scenario, "objects": args.objects, "steps": args.steps,
                             "baseline": str(args.baseline), "instructions_per_step": counts,
                             "ratio_this_over_baseline": ratio}, indent=2) + "\n")


if __name__ == "__main__":
    main()
