"""CNIRL's training log-likelihood with default settings, iteration by iteration, on the generality benchmark's cases.

Per case (the generated rooms of ``benchmarks/generality.py``, same seeds and sizes, and shipped ``NAME:OBJECTS``),
200 expert demonstrations (seed 0), CNIRL seed 0 with default settings for ``--iterations``; per case the
log-likelihood at 300 and at the end, its best and where, the gain over the ``--window`` iterations before 300 and
before the end, and the iterations after the first 50 where it fell by more than 0.01 in one step (Adam's late
instabilities). Written to ``--out`` (JSON, the summary only; ``--curves`` also keeps every value). What a stopping
rule on the likelihood would read (docs/generality.md, "The library").

    nice -n 10 python benchmarks/training_curves.py --iterations 600 --out benchmarks/results/training_curves.json
"""
from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

GENERATED = (*range(100, 105), *range(112, 131))
SHIPPED = ("cocktail_party:2", "cocktail_party:5", "marathon:1", "marathon:5", "hospital_ward:3")
FALL = 0.01  # a one-step fall of the log-likelihood counted as an instability


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--generated", type=int, nargs="*", default=list(GENERATED))
    p.add_argument("--shipped", nargs="*", default=list(SHIPPED))
    p.add_argument("--iterations", type=int, default=600)
    p.add_argument("--window", type=int, default=50)
    p.add_argument("--out", default="benchmarks/results/training_curves.json")
    p.add_argument("--curves", action="store_true", help="keep every iteration's log-likelihood")
    args = p.parse_args(argv)
    import torch

    torch.set_num_threads(1)
    folder = Path(tempfile.mkdtemp(prefix="curves-"))
    rows = []
    for case in [f"generated_{s}" for s in args.generated] + list(args.shipped):
        world = case_world(case, folder)
        rows.append(curve_row(case, world, args.iterations, args.window, args.curves))
        print(json.dumps({k: v for k, v in rows[-1].items() if k != "curve"}), flush=True)
    result = {"command": " ".join(["python", "benchmarks/training_curves.py", *(argv if argv is not None else sys.argv[1:])]),
              "rows": rows}
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    return 0


def case_world(case: str, folder: Path):
    """A case of the generality benchmark, built as it builds it."""
    from normsim.testing import random_scenario
    from normsim.worlds import make_world

    if case.startswith("generated_"):
        seed = int(case.split("_")[1])
        objects = int(np.random.default_rng([seed, 1]).integers(1, 4))  # generality.py's --max-objects 3
        return random_scenario(seed, folder / f"g{seed}", max_width=10, max_height=8, objects=objects).world()
    name, objects = case.rsplit(":", 1)
    return make_world(name, objects=int(objects))


def curve_row(case: str, world, iterations: int, window: int, keep: bool) -> dict:
    from normsim.evaluation.rollout import rollout
    from normsim.training import build_learner

    demos = rollout(world, episodes=200, seed=0, record=True).demos
    learner = build_learner(world, "cnirl", 0, {})
    learner.setup(demos)
    start = time.perf_counter()
    curve = np.array([learner.train_step()["log_likelihood"] for _ in range(iterations)])
    gain = lambda end: float(curve[end - 1] - curve[end - 1 - window]) if end > window else None  # noqa: E731
    falls = np.flatnonzero(np.diff(curve) < -FALL) + 2  # the iteration whose likelihood fell
    row = {"case": case, "activation": learner.activation, "minibatches": learner.uses_minibatches(),
           "seconds": time.perf_counter() - start,
           "at_300": float(curve[min(300, iterations) - 1]), "at_end": float(curve[-1]),
           "best": float(curve.max()), "best_at": int(curve.argmax()) + 1,
           "gain_before_300": gain(min(300, iterations)), "gain_before_end": gain(iterations),
           "falls_after_50": [int(i) for i in falls if i > 50]}
    if keep:
        row["curve"] = curve.tolist()
    return row


if __name__ == "__main__":
    raise SystemExit(main())
