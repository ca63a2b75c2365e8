"""benchmarks/imperfect_demos.py: the noisy expert, the summary's "episodes needed", and a tiny end-to-end run."""
from __future__ import annotations

import importlib.util
import json

import numpy as np

from normsim.evaluation.rollout import rollout
from normsim.worlds import make_world

from paths import ROOT

BENCHMARK = ROOT / "benchmarks" / "imperfect_demos.py"


def load():
    spec = importlib.util.spec_from_file_location("imperfect_demos", BENCHMARK)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


def test_the_noisy_expert():
    bench, world = load(), make_world("cocktail_party", objects=2)
    expert = rollout(world, episodes=10, seed=2, record=True)
    clean = rollout(world, bench.NoisyExpert(world, 0.0), episodes=10, seed=2, record=True)
    assert clean.metrics == expert.metrics  # epsilon 0: the expert's policy (its draws from another stream)
    expert = expert.demos
    noisy = rollout(world, bench.NoisyExpert(world, 1.0), episodes=2, seed=2, record=True).demos
    assert world.mdp.valid[noisy.states, noisy.actions].all()  # random, but valid
    assert not np.array_equal(noisy.actions[:20], expert.actions[:20])


def test_episodes_needed_is_the_size_from_which_every_larger_one_is_within():
    bench = load()
    summary = [{"learner": "cnirl", "epsilon": 0.1, "demos": n, "within_tolerance": ok}
               for n, ok in ((10, True), (25, False), (50, True), (200, True))]
    assert bench.episodes_needed(summary, "cnirl", 0.1) == 50
    summary[-1]["within_tolerance"] = False
    assert bench.episodes_needed(summary, "cnirl", 0.1) is None


def test_a_tiny_run_writes_rows_summary_and_plot(tmp_path):
    bench = load()
    out, plot = tmp_path / "r.json", tmp_path / "p.png"
    assert bench.main(["--epsilons", "0.1", "--demos", "2", "3", "--iterations", "2", "--bc-iterations", "1",
                       "--episodes", "2", "--out", str(out), "--plot", str(plot)]) == 0
    result = json.loads(out.read_text())
    assert len(result["rows"]) == 4 and {r["learner"] for r in result["rows"]} == {"cnirl", "bc"}
    assert set(result["episodes_needed"]) == {"cnirl", "bc"} and plot.read_bytes()[:4] == b"\x89PNG"
