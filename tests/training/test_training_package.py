"""normsim.training is a package of one module per concern, and its names stay where callers import them from;
the expert's rates it remembers are keyed by what they depend on (the norms' content too) and bounded."""
from __future__ import annotations

import ast
from pathlib import Path

from normsim.evaluation.rollout import rollout
from normsim.training import evaluation
from normsim.training.evaluation import expert_rates
from normsim.worlds import make_world
from paths import ROOT
from small_world import write_small_party


def test_every_name_imported_from_normsim_training_is_there():
    import normsim.training

    names = set()
    for folder in ("normsim", "tests", "examples", "benchmarks"):
        for path in (ROOT / folder).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, ast.ImportFrom) and node.module == "normsim.training":
                    names |= {alias.name for alias in node.names}
    assert {"TrainConfig", "train", "load_model", "evaluate_policy"} <= names
    assert [name for name in sorted(names) if not hasattr(normsim.training, name)] == []
    assert sorted(set(normsim.training.__all__) - set(dir(normsim.training))) == []


def test_expert_rates_follow_the_norm_file_content(tmp_path):
    path = write_small_party(tmp_path)
    before = expert_rates(make_world(str(path), objects=2), episodes=4, seed=3)
    norms = tmp_path / "norms" / "small_party.yaml"
    # serving is worth almost nothing now: same scenario text, another expert
    norms.write_text(norms.read_text().replace("sanction: 3.0\n    authority: host", "sanction: 0.01\n    authority: host"))
    world = make_world(str(path), objects=2)
    after = expert_rates(world, episodes=4, seed=3)
    fresh = rollout(world, episodes=4, seed=3)
    assert after == {**fresh.metrics, "norms": fresh.norms}
    assert after["help_rate"] < before["help_rate"]


def test_expert_rates_keep_a_bounded_number(tmp_path, monkeypatch):
    monkeypatch.setattr(evaluation, "EXPERT_RATES_KEPT", 3)
    world = make_world(str(write_small_party(tmp_path)))
    for seed in range(5):
        expert_rates(world, episodes=1, seed=seed)
    expert_rates(world, episodes=1, seed=2)  # a hit: the newest now, so seed 3 is the next to go
    expert_rates(world, episodes=1, seed=5)
    assert [key[2:] for key in evaluation._EXPERT_RATES] == [(1, 4), (1, 2), (1, 5)]


def test_the_package_is_split_by_concern():
    package = Path(__import__("normsim.training").training.__file__).parent
    assert {p.stem for p in package.glob("*.py")} == {"__init__", "loop", "folder", "hyperparameters", "evaluation",
                                                       "pictures"}
