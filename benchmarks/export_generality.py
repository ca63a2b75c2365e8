"""``export-norms`` on every kind of scenario: the ward, the party, the marathon and generated ones.

Each case: 200 expert demonstrations (seed 0), CNIRL with its default settings for ``--iterations``, the export
(``--episodes`` held-out episodes of the learned policy), ``validate --scenario`` of the exported file, then the
learned policy and the exported norms' expert on ``--compare`` held-out episodes (``compare_exported``), with the
scenario's own expert on the same episodes beside them. Writes ``--out`` (JSON: per case every metric of the three, the
largest gap between the learned policy and the export, the exported norms' ids); a run of some ``--cases`` replaces
those rows of an existing ``--out`` and keeps the others.

    nice -n 10 python benchmarks/export_generality.py --out benchmarks/results/export_generality.json
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import tempfile
import time
from pathlib import Path

CASES = ("hospital_ward:3", "cocktail_party:2", "cocktail_party:5", "marathon:1", "marathon:5", "generated:100",
         "generated:101", "generated:102", "generated:103", "generated:104")


def training_arguments(p: argparse.ArgumentParser) -> None:
    """The arguments of a case's training and export, shared with ``export_stalls.py``."""
    p.add_argument("--demos", type=int, default=200)
    p.add_argument("--iterations", type=int, default=300)
    p.add_argument("--episodes", type=int, default=100, help="held-out episodes the export is fitted on")
    p.add_argument("--compare", type=int, default=200, help="held-out episodes each robot is then scored on")


def case_world(case: str, folder: Path):
    """The world of ``case``: ``NAME:OBJECTS``, or ``generated:SEED`` (at most 10 x 8, the generator's objects),
    written into ``folder``; a case of neither form is a ``ValueError``."""
    from normsim.testing import random_scenario
    from normsim.worlds import make_world

    name, colon, value = case.rpartition(":")
    if not (name and colon and value.isdigit()):
        raise ValueError(f"case {case!r}: expected NAME:OBJECTS or generated:SEED")
    if name == "generated":
        return random_scenario(int(value), folder, max_width=10, max_height=8).world()
    return make_world(name, objects=int(value))


def checked_inputs(parser: argparse.ArgumentParser, cases: list[str], args: argparse.Namespace, folder: Path):
    """``(worlds by case, the output path)``, or a one-line refusal (exit 2) of a bad case, count or ``--out``,
    before any work."""
    from normsim.errors import NormsimError
    from normsim.files import FileRefused, check_output_file

    try:
        for name in ("demos", "iterations", "episodes", "compare"):
            if getattr(args, name) < 1:
                raise ValueError(f"--{name} {getattr(args, name)}: at least 1")
        try:
            out = check_output_file(args.out)
        except FileRefused as refused:
            raise ValueError(f"--out {args.out}: {refused}") from None
        worlds = {case: case_world(case, folder / case.replace(":", "_").replace("/", "_") / "scenario") for case in cases}
    except (NormsimError, ValueError) as error:
        parser.error(str(error))
    return worlds, out


def train_and_export(world, work: Path, args: argparse.Namespace):
    """``world`` trained (``args.demos`` expert demonstrations of seed 0, CNIRL's defaults for ``args.iterations``)
    and exported into ``work``: the ``ExportResult``."""
    from normsim.evaluation.rollout import rollout
    from normsim.export import export_norms
    from normsim.training import TrainConfig, train

    demos = rollout(world, episodes=args.demos, seed=0, record=True).demos
    train(world, demos, work / "model", TrainConfig(iterations=args.iterations, pictures=False, progress=False))
    return export_norms(work / "model", world, work / "learned.yaml", episodes=args.episodes)


def main(argv: list[str] | None = None) -> int:
    import torch

    from normsim.errors import NormsimError
    from normsim.evaluation.rollout import EVAL_SEED_OFFSET, rollout
    from normsim.export import compare_exported
    from normsim.files import write_atomic
    from normsim.validate import validate

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--cases", nargs="*", default=list(CASES), help="NAME:OBJECTS or generated:SEED")
    training_arguments(p)
    p.add_argument("--out", default="benchmarks/results/export_generality.json")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    folder = Path(tempfile.mkdtemp(prefix="export-generality-"))
    worlds, out = checked_inputs(p, args.cases, args, folder)
    try:
        before = json.loads(out.read_text()) if out.exists() else {"rows": []}
        kept = [row for row in before.get("rows", []) if row["case"] not in args.cases]  # each row says its "run"
    except (ValueError, KeyError, TypeError, AttributeError, UnicodeDecodeError):
        p.error(f"--out {args.out}: not a results file of this benchmark; move it or pass another --out")
    rows = []
    for case, world in worlds.items():
        work = folder / case.replace(":", "_").replace("/", "_")
        start = time.perf_counter()
        try:
            exported = train_and_export(world, work, args)
        except NormsimError as error:  # e.g. a model too short-trained to pay any norm: nothing to export
            p.error(f"{case}: {error}")
        found = validate([str(exported.path)], scenario=str(world.scenario.source_path))
        rates = compare_exported(world, work / "model", exported.path, args.compare)
        expert = rollout(world, episodes=args.compare, seed=EVAL_SEED_OFFSET).metrics  # compare_exported's episodes
        gaps = {k: abs(rates["exported"][k] - rates["learned"][k]) for k in rates["learned"]
                if not (math.isnan(rates["learned"][k]) or math.isnan(rates["exported"][k]))}
        rows.append({"case": case, "run": {k: getattr(args, k) for k in ("demos", "iterations", "episodes", "compare")},
                     "validates": not found.problems, "problems": found.problems[:3],
                     "norms": [n["id"] for n in exported.norms], "learned": rates["learned"], "exported": rates["exported"], "expert": expert,
                     "largest_gap": max(gaps.values()) if gaps else None, "seconds": time.perf_counter() - start})
        print(json.dumps(rows[-1]), flush=True)
    command = " ".join([Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])])
    rows = sorted(kept + rows, key=lambda row: CASES.index(row["case"]) if row["case"] in CASES else len(CASES))
    runs = before.get("runs", [{"command": before["command"], "settings": before["settings"]}] if "command" in before else [])
    write_atomic(out, json.dumps({"runs": [*runs, {"command": command, "settings": vars(args)}], "rows": rows,
                                  **({"note": before["note"]} if "note" in before else {})}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
