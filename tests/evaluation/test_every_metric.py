"""Every declared metric is treated alike: a scenario's third metric (the library's ``door_blocked_rate``) is on
the ``robot:`` / learner / ``expert:`` lines, has its ``expert_*`` value in evaluate's JSON, and a column (with
the expert's) in the sweep's CSV."""
from __future__ import annotations

import csv
import json

import pytest

from normsim import cli
from normsim.evaluation.rollout import rollout
from normsim.demos import save_demonstrations
from normsim.experiments import compare
from normsim.worlds import make_world

from paths import ROOT

LIBRARY = str(ROOT / "examples" / "library" / "scenario.yaml")
SMALL = ["--objects", "1"]


@pytest.fixture(scope="module")
def model(tmp_path_factory):
    folder = tmp_path_factory.mktemp("library")
    world = make_world(LIBRARY, objects=1)
    demos = folder / "demos.npz"
    save_demonstrations(rollout(world, episodes=6, seed=0, record=True).demos, demos)
    assert cli.main(["train", LIBRARY, *SMALL, "--demos", str(demos), "--iterations", "3", "--out", str(folder / "m")]) == 0
    return folder / "m"


def test_the_rate_lines_carry_every_metric(model, capsys):
    assert cli.main(["rollout", LIBRARY, *SMALL, "--episodes", "2"]) == 0
    robot = next(line for line in capsys.readouterr().out.splitlines() if line.strip().startswith("robot:"))
    assert "help " in robot and "avoid-failure " in robot and "door-blocked " in robot
    assert cli.main(["evaluate", LIBRARY, *SMALL, "--model", str(model), "--episodes", "2"]) == 0
    lines = capsys.readouterr().out.splitlines()
    for label in ("cnirl:", "expert:"):
        line = next(x for x in lines if x.strip().startswith(label))
        assert "door-blocked " in line and "n/a" not in line.split("door-blocked ")[1], line


def test_evaluate_json_has_every_expert_metric(model, capsys):
    assert cli.main(["evaluate", LIBRARY, *SMALL, "--model", str(model), "--episodes", "2", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    for name in ("help_rate", "avoid_failure_rate", "door_blocked_rate"):
        assert name in result and f"expert_{name}" in result, name
    assert set(result["metric_definitions"]) == {"help_rate", "avoid_failure_rate", "door_blocked_rate"}


def test_the_sweep_csv_has_a_column_per_metric(tmp_path):
    grid = compare.Grid(scenarios=[LIBRARY], learners=["cnirl"], objects=[1], seeds=[0], demos=4, iterations=2,
                        eval_episodes=2)
    compare.run(grid, tmp_path / "sweep")
    with open(tmp_path / "sweep" / "results.csv") as f:
        rows = list(csv.DictReader(f))
    assert {"door_blocked_rate", "expert_door_blocked_rate"} <= set(rows[0])
    assert rows[0]["expert_door_blocked_rate"] != "" and rows[0]["status"] == "done"
