"""Seeds decide everything: the same seed gives byte-identical demonstration files and identical
learned parameters (every tensor of the checkpoint, compared exactly); another seed differs.

``normsim demos`` runs twice in this process and twice more in fresh processes (with different
hash seeds), so that nothing leaks from process state; ``normsim train`` runs twice in this process.
"""
from __future__ import annotations

import hashlib
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from normsim.cli import main as cli_main
from normsim.demos import load_demonstrations
from normsim.testing import tensors_equal
from normsim.training import TrainConfig, train
from normsim.worlds import make_world
from small_world import write_small_party


def run_cli(*argv) -> None:
    assert cli_main([str(a) for a in argv]) == 0


def digest(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


@pytest.fixture(scope="module")
def scenario(tmp_path_factory) -> Path:
    return write_small_party(tmp_path_factory.mktemp("determinism"))


@pytest.fixture(scope="module")
def demo_files(scenario) -> dict[str, Path]:
    folder = scenario.parents[1]
    files = {}
    for name, seed in (("a", 11), ("b", 11), ("c", 12)):
        files[name] = folder / f"demos_{name}.npz"
        run_cli("demos", scenario, "--episodes", "15", "--seed", seed, "--out", files[name], "--objects", "2")
    return files


def test_same_seed_byte_identical_demonstrations(demo_files):
    assert demo_files["a"].read_bytes() == demo_files["b"].read_bytes()
    a, c = load_demonstrations(demo_files["a"]), load_demonstrations(demo_files["c"])
    assert demo_files["a"].read_bytes() != demo_files["c"].read_bytes()
    assert a.seed == 11 and c.seed == 12
    assert not (a.n_steps == c.n_steps and np.array_equal(a.states, c.states) and np.array_equal(a.contexts, c.contexts))


def test_demonstrations_identical_across_processes(demo_files, scenario, tmp_path):
    outputs = []
    for hash_seed in ("0", "12345"):
        out = tmp_path / f"demos_{hash_seed}.npz"
        command = [sys.executable, "-m", "normsim.cli", "demos", str(scenario), "--episodes", "15", "--seed", "11",
                   "--out", str(out), "--objects", "2"]
        done = subprocess.run(command, capture_output=True, text=True, env={**os.environ, "PYTHONHASHSEED": hash_seed},
                              timeout=300)
        assert done.returncode == 0, done.stderr
        outputs.append(digest(out))
    assert outputs[0] == outputs[1] == digest(demo_files["a"])


def test_same_seed_identical_parameters(demo_files, scenario, tmp_path):
    models = {name: tmp_path / name for name in "abc"}
    for name in "ab":
        run_cli("train", scenario, "--objects", "2", "--demos", demo_files["a"], "--iterations", "6", "--seed", 4,
                "--out", models[name], "--checkpoint-every", "2")
    world = make_world(str(scenario), objects=2)
    train(world, load_demonstrations(demo_files["a"]), models["c"], TrainConfig(iterations=6, seed=5, pictures=False, progress=False))
    load = lambda name: torch.load(models[name] / "checkpoint.pt", weights_only=True)  # noqa: E731
    a, b, c = load("a"), load("b"), load("c")
    assert a["iteration"] == 6
    assert tensors_equal(a, b) == []
    differ = tensors_equal(a, c)
    assert ".theta" in differ and ".seed" in differ
    rows = lambda name: [{k: v for k, v in json.loads(line).items() if k != "seconds"}  # noqa: E731
                         for line in (models[name] / "metrics.jsonl").read_text().splitlines()]
    assert rows("a") == rows("b") != rows("c")
    assert (models["a"] / "model.json").read_text() == (models["b"] / "model.json").read_text()


def test_different_demonstrations_give_different_parameters(demo_files, scenario, tmp_path):
    world = make_world(str(scenario), objects=2)
    for name in ("a", "c"):
        train(world, load_demonstrations(demo_files[name]), tmp_path / name, TrainConfig(iterations=3, seed=4, pictures=False, progress=False))
    a, c = (torch.load(tmp_path / name / "checkpoint.pt", weights_only=True) for name in ("a", "c"))
    assert not torch.equal(a["theta"], c["theta"])
