"""Fig. 4 of the paper: CNIRL's behaviour over training against the expert.

(a) cocktail party: help rate; (b) marathon: help success; (c) marathon: avoid failure.
The paper plots the party's average number of helps per episode; normsim plots the
help rate (helps / wants that arose), which is the same count normalised. Each scenario
is one ``train`` sweep job (``fig5.jobs``), kept with its pictures under ``OUT/runs``.
"""
from __future__ import annotations

import json
from pathlib import Path

from normsim.experiments.fig5 import Comparison, jobs
from normsim.experiments.sweep import SweepOptions, require_complete, single_jobs, sweep
from normsim.files import write_atomic

CNIRL = {"cnirl": {}}
FULL = (Comparison("cocktail_party", 2, 200, 300, 10, 200, CNIRL), Comparison("marathon", 5, 500, 300, 10, 200, CNIRL))
QUICK = (Comparison("cocktail_party", 2, 60, 60, 15, 30, CNIRL), Comparison("marathon", 2, 60, 60, 15, 30, CNIRL))


def run(out: Path, quick: bool = False, options: SweepOptions = SweepOptions()) -> list[Path]:
    from normsim.viz import plot_series

    out.mkdir(parents=True, exist_ok=True)
    settings = QUICK if quick else FULL
    learning = [jobs(s, pictures=True)[0] for s in settings]
    result = sweep(single_jobs(learning), out, options, desc="fig4")
    require_complete(result, out)
    party, marathon = ({"setting": {"scenario": job.scenario, "objects": job.objects, **job.settings},
                        **result.of(job)["curve"],
                        **{f"expert_{k}": v for k, v in result.of(job)["expert"].items()}} for job in learning)
    panels = [
        (party, "help_rate", "fig4a_party_help.png", "help rate", "(a) cocktail party: helps"),
        (marathon, "help_rate", "fig4b_marathon_help.png", "help success rate", "(b) marathon: help success"),
        (marathon, "avoid_failure_rate", "fig4c_marathon_avoid.png", "avoid failure rate", "(c) marathon: avoid failure"),
    ]
    paths = []
    for curve, key, name, ylabel, title in panels:
        objects = curve["setting"]["objects"]
        plot_series(curve["iteration"], {"CNIRL": (curve[key], None)}, out / name, "training iteration", ylabel,
                    f"{title} ({objects} objects)", reference={"expert": curve[f"expert_{key}"]})
        paths.append(out / name)
    numbers = out / "fig4.json"
    write_atomic(numbers, json.dumps({"quick": quick, "cocktail_party": party, "marathon": marathon}, indent=2) + "\n")
    return [numbers, *paths]
