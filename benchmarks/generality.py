"""Learning that holds on scenarios nobody tuned for: CNIRL, BC and MaxEnt IRL against the expert.

On ``--generated`` scenarios from ``normsim.testing.random_scenario`` (seeds ``--first-seed`` on, grids
at most ``--max-width`` x ``--max-height``) and the shipped ones (``--shipped``), each case: ``--demos``
expert demonstrations (seed 0), each learner trained for ``--iterations`` (MaxEnt: ``--maxent-iterations``;
it is refused, and recorded as such, where the context-augmented space is over its limit), then scored
beside the expert on ``--episodes`` held-out episodes (``evaluate_policy``: the same human plans for both).
CNIRL runs in both of its forms: ``joint`` (the paper's network, ``structured=false``) and ``per_entity``
(``structured=true``); ``default`` is the one CNIRL's ``auto`` rule picks for the world's shape (the same
run: the rule resolves to one of the two). ``--time-to-quality`` also scores the default at iterations
``--checkpoints`` on the same held-out episodes and records the training wall time until it first meets
the bar (help >= 0.97x the expert's, avoid failure <= the expert's + 0.01).

Writes ``--out`` (JSON: every row, the summary with min / quartiles / max per learner, the misses) and a
box plot beside it. Cases run in ``--jobs`` processes, one torch thread each.

    nice -n 10 python benchmarks/generality.py --generated 24 --jobs 2 --out benchmarks/results/generality.json
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import tempfile
import time
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

import numpy as np

from normsim.experiments.jobs import finite  # NaN as null, as every results file of the package

HELP_RATIO, AVOID_MARGIN = 0.97, 0.01  # the bar on >= 90% of the scenarios
HELP_FLOOR, AVOID_CEILING = 0.9, 0.05  # ... and on every one
VARIANTS = {"joint": {"activation": "joint", "structured": False}, "per_entity": {"activation": "per_entity", "structured": True}}
SHIPPED = ("cocktail_party:2", "cocktail_party:5", "marathon:1", "marathon:5", "hospital_ward:3",
           "examples/library/scenario.yaml:3")
AUTHORS_SECONDS_PER_ITERATION = {2: 6.0, 5: 12.0}  # the authors' published code (the issue's figures)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--generated", type=int, default=24)
    p.add_argument("--first-seed", type=int, default=100)
    p.add_argument("--seeds", type=int, nargs="+", help="these generated seeds instead of --generated from --first-seed")
    p.add_argument("--max-width", type=int, default=10)
    p.add_argument("--max-height", type=int, default=8)
    p.add_argument("--max-objects", type=int, default=3)
    p.add_argument("--shipped", nargs="*", default=list(SHIPPED), help="NAME:OBJECTS")
    p.add_argument("--demos", type=int, default=200)
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--iterations", type=int, default=300)
    p.add_argument("--maxent-iterations", type=int, default=50)
    p.add_argument("--bc-iterations", type=int, default=None, help="BC's iterations (default: --iterations)")
    p.add_argument("--learners", nargs="*", default=["joint", "per_entity", "bc", "maxent"])
    p.add_argument("--time-to-quality", action="store_true")
    p.add_argument("--checkpoints", type=int, nargs="*", default=[100, 200])
    p.add_argument("--jobs", type=int, default=1)
    p.add_argument("--out", default="benchmarks/results/generality.json")
    p.add_argument("--from-rows", nargs="+", help="summarise the rows of runs (finished JSON or a cut-short run's "
                   ".partial.json) instead of running; a later file's row replaces an earlier one of the same case and learner")
    args = p.parse_args(argv)
    if args.from_rows:
        try:
            rows = merged_rows(args.from_rows)
        except (OSError, ValueError, KeyError, TypeError) as error:  # a missing, cut or foreign file: one line, exit 2
            print(f"generality.py: --from-rows: cannot read rows: {type(error).__name__}: {error}", file=sys.stderr)
            return 2
        result = {"command": " ".join([Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])]),
                  "cut_short": True, "summary": summarise(rows), "rows": rows}
        Path(args.out).write_text(json.dumps(finite(result), indent=1) + "\n")
        Path(args.out).with_suffix(".md").write_text(markdown(result["summary"], rows))
        plot(rows, Path(args.out).with_suffix(".png"))
        print(json.dumps(result["summary"], indent=1))
        return 0

    folder = Path(tempfile.mkdtemp(prefix="generality-"))
    seeds = args.seeds or range(args.first_seed, args.first_seed + args.generated)
    cases = [("generated", seed) for seed in seeds]
    cases += [("shipped", spec) for spec in args.shipped]
    settings = {k: v for k, v in vars(args).items() if k not in ("out",)}
    start = time.perf_counter()
    rows = []
    if args.jobs <= 1:  # in this process (a test loads this file by path: nothing to pickle for workers)
        results = (run_case(kind, spec, settings, str(folder)) for kind, spec in cases)
    else:
        pool = ProcessPoolExecutor(max_workers=args.jobs)
        results = (f.result() for f in [pool.submit(run_case, kind, spec, settings, str(folder)) for kind, spec in cases])
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    for case_rows in results:
        rows += case_rows
        print(_brief(case_rows), flush=True)
        out.with_suffix(".partial.json").write_text(json.dumps(finite(rows)) + "\n")  # a cut-short run keeps its cases
    summary = summarise(rows)
    result = {"command": " ".join([Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])]),
              "settings": settings, "machine": {"cpus": os.cpu_count(), "python": platform.python_version()},
              "wall_seconds": time.perf_counter() - start, "summary": summary, "rows": rows}
    out.write_text(json.dumps(finite(result), indent=1) + "\n")
    out.with_suffix(".partial.json").unlink(missing_ok=True)
    out.with_suffix(".md").write_text(markdown(summary, rows))
    plot(rows, out.with_suffix(".png"))
    print(json.dumps(summary, indent=1))
    return 0


def merged_rows(paths: list[str]) -> list[dict]:
    """The rows of several runs, a later file's row replacing an earlier one of the same (case, learner); each
    row's ``default_variant`` read again from today's rule on its recorded shape (the rule may have moved since)."""
    from normsim.learners.cnirl import activation_for_statuses

    merged: dict[tuple[str, str], dict] = {}
    for path in paths:
        rows = json.loads(Path(path).read_text())
        for row in rows["rows"] if isinstance(rows, dict) else rows:  # a finished run's JSON, or a cut-short run's rows
            merged[(row["case"], row["learner"])] = row
    rows = list(merged.values())
    for row in rows:
        shape = row["shape"]  # (rows before "statuses" was recorded: static worlds, whose context is all statuses)
        row["default_variant"] = activation_for_statuses(shape.get("statuses", shape["context"]))
    return rows


# --- one case -------------------------------------------------------------------------------
def generated_scenario(seed: int, folder: Path, max_width: int = 10, max_height: int = 8, max_objects: int = 3):
    """Generated scenario ``seed`` as this benchmark draws it: 1 to ``max_objects`` objects by the seed."""
    from normsim.testing import random_scenario

    objects = int(np.random.default_rng([seed, 1]).integers(1, max_objects + 1))
    return random_scenario(seed, folder, max_width=max_width, max_height=max_height, objects=objects)


def run_case(kind: str, spec, settings: dict, folder: str) -> list[dict]:
    import torch

    torch.set_num_threads(1)
    from normsim.evaluation.rollout import LearnerPolicy, rollout
    from normsim.learners.cnirl import auto_activation, watched_statuses
    from normsim.training import build_learner, evaluate_policy
    from normsim.worlds import make_world

    if kind == "generated":
        generated = generated_scenario(spec, Path(folder) / f"g{spec}", settings["max_width"], settings["max_height"],
                                       settings["max_objects"])
        world, name, traits = generated.world(), f"generated_{spec}", generated.traits
    else:
        scenario, objects = spec.rsplit(":", 1)
        world, name, traits = make_world(scenario, objects=int(objects)), spec, {}
    t0 = time.perf_counter()
    demos = rollout(world, episodes=settings["demos"], seed=0, record=True).demos
    demo_seconds = time.perf_counter() - t0
    default = auto_activation(world.problem())
    shape = {"cells": int(world.mdp.n_states), "rewards": len(world.rewards), "context": int(world.context_size),
             "watched": int(sum(b.count for b in world.activation_blocks)), "kinds": len(world.kinds),
             "statuses": watched_statuses(world.problem())}
    rows = []
    for learner in settings["learners"]:
        row = {"case": name, "kind": kind, "learner": learner, "traits": traits, "shape": shape,
               "default_variant": default, "demo_steps": int(demos.n_steps), "demo_seconds": demo_seconds}
        if learner in VARIANTS:
            cls, hp, iterations = "cnirl", dict(VARIANTS[learner]), settings["iterations"]
        elif learner == "maxent":
            cls, hp, iterations = "maxent", {}, settings["maxent_iterations"]
        elif learner == "bc" and settings.get("bc_iterations"):
            cls, hp, iterations = learner, {}, settings["bc_iterations"]
        else:
            cls, hp, iterations = learner, {}, settings["iterations"]
        try:
            model = build_learner(world, cls, 0, hp)
            model.setup(demos)
        except Exception as error:  # MaxEnt's augmented space over its limit: recorded, not fatal
            rows.append({**row, "status": f"refused: {str(error)[:200]}"})
            continue
        checkpoints = set(settings["checkpoints"]) if settings["time_to_quality"] and learner == default else set()
        curve, seconds = [], 0.0
        for i in range(1, iterations + 1):
            t = time.perf_counter()
            model.train_step()
            seconds += time.perf_counter() - t
            if i in checkpoints:
                rates = evaluate_policy(world, LearnerPolicy(model, world), settings["episodes"], seed=0)
                curve.append({"iteration": i, "train_seconds": seconds, **_rates(world, rates)})
        rates = evaluate_policy(world, LearnerPolicy(model, world), settings["episodes"], seed=0)
        final = _rates(world, rates)
        curve.append({"iteration": iterations, "train_seconds": seconds, **final})
        row.update(status="done", iterations=iterations, train_seconds=seconds, **final)
        if getattr(model, "effective_batch_size", None):
            row["batch_size"] = model.effective_batch_size()
        if checkpoints:
            met = next((c for c in curve if _meets(c)), None)
            row["time_to_quality"] = {"curve": curve, "iteration": met and met["iteration"],
                                      "train_seconds": met and met["train_seconds"]}
        rows.append(row)
    return rows


def _rates(world, rates: dict) -> dict:
    names = list(world.scenario.metrics)
    return {"metrics": {n: rates[n] for n in names}, "expert": {n: rates[f"expert_{n}"] for n in names}}


def _meets(row: dict, ratio: float = HELP_RATIO, margin: float = AVOID_MARGIN) -> bool:
    help_ratio, avoid_gap = _gaps(row)
    return (help_ratio is None or help_ratio >= ratio) and (avoid_gap is None or avoid_gap <= margin)


def _gaps(row: dict) -> tuple[float | None, float | None]:
    """(learner help / expert help, learner avoid failure - expert's); None where undefined."""
    m, e = row["metrics"], row["expert"]
    h, eh = m.get("help_rate"), e.get("help_rate")
    a, ea = m.get("avoid_failure_rate"), e.get("avoid_failure_rate")
    ok = lambda v: v is not None and not math.isnan(v)  # noqa: E731
    help_ratio = h / eh if ok(h) and ok(eh) and eh > 0 else None
    avoid_gap = a - ea if ok(a) and ok(ea) else None
    return help_ratio, avoid_gap


# --- the summary --------------------------------------------------------------------------------
def summarise(rows: list[dict]) -> dict:
    done = [r for r in rows if r.get("status") == "done"]
    by_learner: dict[str, list[dict]] = {}
    for r in done:
        by_learner.setdefault(r["learner"], []).append(r)
        if r["learner"] == r["default_variant"]:
            by_learner.setdefault("default", []).append(r)
    summary = {}
    for learner, mine in by_learner.items():
        for kind in ("generated", "shipped"):
            part = [r for r in mine if r["kind"] == kind]
            if not part:
                continue
            gaps = [_gaps(r) for r in part]
            ratios = [g[0] for g in gaps if g[0] is not None]
            avoid = [g[1] for g in gaps if g[1] is not None]
            summary[f"{learner}/{kind}"] = {
                "cases": len(part),
                "help_ratio": _quartiles(ratios), "avoid_gap": _quartiles(avoid),
                "meets_bar": sum(_meets(r) for r in part), "meets_floor": sum(_meets(r, HELP_FLOOR, AVOID_CEILING) for r in part),
                "misses": [{"case": r["case"], "help_ratio": _gaps(r)[0], "avoid_gap": _gaps(r)[1], "traits": r["traits"]}
                           for r in part if not _meets(r)],
                "train_seconds": _quartiles([r["train_seconds"] for r in part]),
            }
    return summary


def markdown(summary: dict, rows: list[dict]) -> str:
    """The distribution table (min / q1 / median / q3 / max) per learner and the per-case table, as Markdown."""
    f = lambda q, key: "-" if not q else f"{q[key]:.3f}"  # noqa: E731
    lines = ["| learner / scenarios | cases | help / expert's: min / q1 / median / q3 / max | avoid failure - expert's: "
             "min / q1 / median / q3 / max | meet the bar | meet the floor | training s (median) |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for name, s in summary.items():
        h, a = s["help_ratio"], s["avoid_gap"]
        lines.append(f"| {name} | {s['cases']} | {' / '.join(f(h, k) for k in ('min', 'q1', 'median', 'q3', 'max'))} | "
                     f"{' / '.join(f(a, k) for k in ('min', 'q1', 'median', 'q3', 'max'))} | {s['meets_bar']} | "
                     f"{s['meets_floor']} | {f(s['train_seconds'], 'median')} |")
    lines += ["", "| case | shape (cells, reward functions, watched entities, kinds) | learner | help (expert) | "
              "avoid failure (expert) | other metrics (expert) | training s |", "| --- | --- | --- | --- | --- | --- | --- |"]
    n = lambda v: "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.3f}"  # noqa: E731
    for r in rows:
        if r.get("status") != "done":
            continue
        shape = r["shape"]
        m, e = r["metrics"], r["expert"]
        others = ", ".join(f"{k} {n(m[k])} ({n(e[k])})" for k in m if k not in ("help_rate", "avoid_failure_rate"))
        lines.append(f"| {r['case']} | {shape['cells']}, {shape['rewards']}, {shape['watched']}, {shape['kinds']} | "
                     f"{r['learner']}{' (default)' if r['learner'] == r['default_variant'] else ''} | "
                     f"{n(m.get('help_rate'))} ({n(e.get('help_rate'))}) | {n(m.get('avoid_failure_rate'))} "
                     f"({n(e.get('avoid_failure_rate'))}) | {others or '-'} | {r['train_seconds']:.1f} |")
    return "\n".join(lines) + "\n"


def _quartiles(values: list[float]) -> dict:
    if not values:
        return {}
    q = np.quantile(np.asarray(values, float), [0, 0.25, 0.5, 0.75, 1])
    return {"min": q[0], "q1": q[1], "median": q[2], "q3": q[3], "max": q[4], "mean": float(np.mean(values)), "n": len(values)}


def _brief(rows: list[dict]) -> str:
    parts = []
    for r in rows:
        if r.get("status") != "done":
            parts.append(f"{r['learner']} {r['status'][:40]}")
            continue
        h, a = _gaps(r)
        parts.append(f"{r['learner']} {'-' if h is None else f'{h:.3f}'}x/{'-' if a is None else f'{a:+.3f}'} "
                     f"({r['train_seconds']:.0f}s)")
    return f"{rows[0]['case']}: " + ", ".join(parts)


# --- the picture ---------------------------------------------------------------------------------
def plot(rows: list[dict], path: Path) -> None:
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    done = [r for r in rows if r.get("status") == "done"]
    learners = list(dict.fromkeys(r["learner"] for r in done))
    columns = learners + ["default"]
    pick = lambda name: [r for r in done if r["learner"] == name or (name == "default" and r["learner"] == r["default_variant"])]  # noqa: E731
    fig = Figure(figsize=(10, 4.2), dpi=110, layout="constrained")
    FigureCanvasAgg(fig)
    left, right = fig.subplots(1, 2)
    for ax, index, label, line in ((left, 0, "help / expert's help", HELP_RATIO), (right, 1, "avoid failure - expert's", AVOID_MARGIN)):
        data = [[g for g in (_gaps(r)[index] for r in pick(c)) if g is not None] for c in columns]
        ax.boxplot([d or [np.nan] for d in data], tick_labels=columns, whis=(0, 100))
        for i, d in enumerate(data, start=1):
            ax.plot(np.full(len(d), i) + np.linspace(-0.15, 0.15, len(d)), d, ".", alpha=0.5, color="C0")
        ax.axhline(line, color="C3", linestyle="--", linewidth=1, label="the bar")
        ax.set_ylabel(label)
        ax.legend(loc="best", fontsize=8)
    cases = len({r["case"] for r in done})
    fig.suptitle(f"Generality: {cases} scenarios (generated and shipped), held-out episodes; box: min, quartiles, max")
    fig.savefig(path)


if __name__ == "__main__":
    raise SystemExit(main())
