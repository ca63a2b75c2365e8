"""examples/deep_rl.py end to end at toy size: CNIRL, then SB3 on its learned reward only, judged by ComplianceWrapper.
(The real run is a benchmark: benchmarks/results/deep_rl.json; no timing here.)"""
from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from paths import ROOT

pytest.importorskip("stable_baselines3", reason="Stable-Baselines3 is an optional extra: pip install 'normsim[rl]'")


@pytest.mark.parametrize("algo", ["ppo", "dqn"])
def test_deep_rl_example_runs_and_writes_its_row(tmp_path, algo):
    results = tmp_path / "row.json"
    command = [sys.executable, str(ROOT / "examples" / "deep_rl.py"), "--objects", "1", "--algo", algo,
               "--timesteps", "256", "--demos", "5", "--iterations", "2", "--episodes", "3",
               "--out", str(tmp_path / "run"), "--results", str(results)]
    env = {**os.environ, "PYTHONPATH": str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", "")}
    done = subprocess.run(command, capture_output=True, text=True, timeout=900, env=env, cwd=tmp_path)
    assert done.returncode in (0, 1), done.stderr[-2000:]  # 1: the bar not met, as expected of 256 steps
    row = json.loads(results.read_text())
    assert row["algo"] == algo and row["timesteps"] == 256 and row["episodes"] == 3
    for rates in (row["deep_rl"], row["expert"]):
        assert 0.0 <= rates["help_rate"] <= 1.0 and 0.0 <= rates["avoid_failure_rate"] <= 1.0
    assert row["passed"]["help"] == (row["deep_rl"]["help_rate"] >= 0.9 * row["expert"]["help_rate"])
    assert (tmp_path / "run" / f"{algo}.zip").is_file() and (tmp_path / "run" / "cnirl" / "model.json").is_file()
    assert ("bar: help" in done.stdout) and (done.returncode == 0) == all(row["passed"].values())
