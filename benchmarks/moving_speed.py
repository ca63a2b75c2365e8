"""People who move, and what they cost, side by side in one run (issue #22).

    python benchmarks/moving_speed.py --baseline /path/to/a/checkout/of/3ef616d [--repeats 2] [--iterations 20]

Measures, each in a fresh process (``PYTHONPATH`` picks the code base), alternating the code bases
so that both see the same machine load:

* a demonstration step: ``rollout(world, episodes=200, seed=0, record=True)``'s wall time over its
  steps (the expert, the monitor, the env), after one warm-up episode;
* a CNIRL iteration: the median ``train_step`` (default settings) over ``--iterations`` after 5
  warm-up ones, on those 200 demonstrations;
* the expert's rates on 50 episodes of seed 1 (``same_rates``: identical in both code bases).

Times are the worker's CPU seconds (``time.process_time``, one thread): on a shared machine, wall time
swings by 1.5x between two runs of the same code, CPU time by a few percent.

Cases: the concourse at 2 commuters (this tree only: the scenario is new) against the party at 5
guests, and the party (5 guests) and the ward (3 patients) in both code bases (their figures must
not move: static worlds take the old path). Writes ``benchmarks/results/moving_speed.json``: every
repeat, the medians and the ratios the issue asks for.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
TREE = HERE.parent
WORKER = """
import json, statistics, time
from normsim.worlds import make_world
from normsim.evaluation.rollout import rollout
from normsim.learners.cnirl import CNIRL
world = make_world({scenario!r}, objects={objects})
rollout(world, episodes=1, seed=99)
start = time.process_time()
demos = rollout(world, episodes=200, seed=0, record=True).demos
step = (time.process_time() - start) / demos.n_steps
metrics = rollout(world, episodes=50, seed=1).metrics  # the same rates on the same seeds, in both code bases
learner = CNIRL(world.problem(), seed=0)
learner.setup(demos)
for _ in range(5):
    learner.train_step()
times = []
for _ in range({iterations}):
    start = time.process_time()
    learner.train_step()
    times.append(time.process_time() - start)
print(json.dumps({{"demo_step_s": step, "steps": int(demos.n_steps), "cnirl_iteration_s": statistics.median(times), "metrics": metrics}}))
"""
CASES = {"party": ("cocktail_party", 5), "ward": ("hospital_ward", 3), "concourse": ("concourse", 2)}


def measure(code: Path, case: str, iterations: int) -> dict:
    scenario, objects = CASES[case]
    env = {**os.environ, "PYTHONPATH": str(code), "OMP_NUM_THREADS": "1"}
    script = WORKER.format(scenario=scenario, objects=objects, iterations=iterations)
    done = subprocess.run([sys.executable, "-c", script], env=env, capture_output=True, text=True, check=True, cwd=code)
    return json.loads(done.stdout.strip().splitlines()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", type=Path, required=True, help="a checkout of the code before moving people (3ef616d)")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--iterations", type=int, default=20)
    parser.add_argument("--out", type=Path, default=HERE / "results" / "moving_speed.json")
    args = parser.parse_args()
    runs: dict[str, list[dict]] = {"party": [], "ward": [], "concourse": [], "party_baseline": [], "ward_baseline": []}
    for repeat in range(args.repeats):
        for case in ("party", "ward"):  # alternating the code bases, so that both see the same load
            runs[f"{case}_baseline"].append(measure(args.baseline, case, args.iterations))
            runs[case].append(measure(TREE, case, args.iterations))
        runs["concourse"].append(measure(TREE, "concourse", args.iterations))
        print(f"repeat {repeat + 1}/{args.repeats} done", flush=True)
    median = {name: {key: statistics.median(r[key] for r in rows) for key in ("demo_step_s", "cnirl_iteration_s")}
              for name, rows in runs.items()}
    ratios = {
        "concourse_demo_step_over_party5": median["concourse"]["demo_step_s"] / median["party"]["demo_step_s"],
        "concourse_cnirl_iteration_over_party5": median["concourse"]["cnirl_iteration_s"] / median["party"]["cnirl_iteration_s"],
        **{f"{case}_{key}_over_baseline": median[case][key] / median[f"{case}_baseline"][key]
           for case in ("party", "ward") for key in ("demo_step_s", "cnirl_iteration_s")},
    }
    same_rates = {case: all(r["metrics"] == runs[f"{case}_baseline"][0]["metrics"] for r in runs[case] + runs[f"{case}_baseline"])
                  for case in ("party", "ward")}
    report = {"command": " ".join(["python", "benchmarks/moving_speed.py", *sys.argv[1:]]), "clock": "process_time, 1 thread", "cases": {k: list(v) for k, v in CASES.items()},
              "runs": runs, "median": median, "ratios": ratios, "same_rates": same_rates}
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(report, indent=1) + "\n")
    print(json.dumps({"median": median, "ratios": ratios, "same_rates": same_rates}, indent=1))


if __name__ == "__main__":
    main()
