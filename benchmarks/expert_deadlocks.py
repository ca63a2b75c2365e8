"""The expert with and without its deadlock replanning, side by side, on generated and shipped scenarios.

``NormExpert``'s Qbar sums rows planned alone; where it would hold the robot beside a cell a kept prohibition
forbids while it pursues an obligation, the expert replans the obligation around such cells (normsim/expert.py).
Per case: both experts' rates on the same ``--episodes`` episodes of seed 0 (the demonstrations every benchmark
draws) and whether their demonstrations are identical. Generated cases as ``benchmarks/generality.py`` draws them
(at most 10 x 8, 1-3 objects by the seed) and as ``benchmarks/export_generality.py`` does (the generator's objects).
Writes ``--out`` (JSON).

    nice python benchmarks/expert_deadlocks.py --out benchmarks/results/expert_deadlocks.json
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path

import numpy as np

SEEDS = (*range(100, 105), *range(112, 131))
SHIPPED = ("cocktail_party:2", "cocktail_party:5", "cocktail_party:20", "marathon:1", "marathon:5", "hospital_ward:3",
           "concourse:2", "examples/library/scenario.yaml:3")


def world_of(case: str, folder: str):
    """``generality:SEED`` as ``generality.py`` draws it, ``export:SEED`` as ``export_generality.py`` does, or
    ``NAME:OBJECTS``."""
    sys.path.insert(0, str(Path(__file__).resolve().parent))  # its siblings, however this file was loaded
    from export_generality import case_world
    from generality import generated_scenario

    name, _, value = case.rpartition(":")
    where = Path(folder) / case.replace(":", "_").replace("/", "_")
    if name == "generality" and value.isdigit():
        return generated_scenario(int(value), where).world()
    generated = name == "export" and value.isdigit()
    return case_world(f"generated:{value}" if generated else case, where)  # refuses any other form


def compare(case: str, world, episodes: int) -> dict:
    from normsim.evaluation.rollout import rollout
    from normsim.expert import NormExpert

    runs = {name: rollout(world, NormExpert(world, replan_deadlocks=replan), episodes=episodes, seed=0, record=True)
            for name, replan in (("qbar", False), ("replanned", True))}
    same = all(np.array_equal(getattr(runs["qbar"].demos, k), getattr(runs["replanned"].demos, k)) for k in ("states", "actions"))
    return {"case": case, "same_demonstrations": same, **{name: run.metrics for name, run in runs.items()}}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--cases", nargs="*", default=[*SHIPPED, *(f"generality:{s}" for s in SEEDS), *(f"export:{s}" for s in SEEDS)])
    p.add_argument("--out", default="benchmarks/results/expert_deadlocks.json")
    args = p.parse_args(argv)
    from normsim.errors import NormsimError
    from normsim.files import FileRefused, check_output_file, write_atomic

    folder, rows = tempfile.mkdtemp(prefix="deadlocks-"), []
    try:  # a bad case, count or output path is refused before any work
        if args.episodes < 1:
            raise ValueError(f"--episodes {args.episodes}: at least 1")
        try:
            out = check_output_file(args.out)
        except FileRefused as refused:
            raise ValueError(f"--out {args.out}: {refused}") from None
        worlds = {case: world_of(case, folder) for case in args.cases}
    except (NormsimError, ValueError) as error:
        p.error(str(error))
    for case, world in worlds.items():
        rows.append(compare(case, world, args.episodes))
        r = rows[-1]
        print(case, "same" if r["same_demonstrations"] else "changed",
              {k: (round(r["qbar"][k], 4), round(r["replanned"][k], 4)) for k in ("help_rate", "avoid_failure_rate") if k in r["qbar"]}, flush=True)
    generated = [r for r in rows if not r["case"].startswith(SHIPPED)]
    deltas = {k: [r["replanned"][k] - r["qbar"][k] for r in generated if r["qbar"].get(k) is not None]
              for k in ("help_rate", "avoid_failure_rate")}
    summary = {"generated": len(generated), "changed": sum(not r["same_demonstrations"] for r in generated),
               **{f"{k}_change": {"mean": float(np.mean(v)), "min": float(np.min(v)), "max": float(np.max(v))} for k, v in deltas.items() if v},
               "shipped_changed": [r["case"] for r in rows if r["case"].startswith(SHIPPED) and not r["same_demonstrations"]]}
    command = " ".join([Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])])
    write_atomic(out, json.dumps({"command": command, "settings": vars(args), "summary": summary, "rows": rows}, indent=1) + "\n")
    print(json.dumps(summary, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
