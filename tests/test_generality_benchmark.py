"""benchmarks/generality.py at tiny settings: every learner row is written (or its refusal recorded), the summary
gives the distribution (min, quartiles, max) per learner and names the cases that miss the bar, and the plot shows data."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

from normsim.testing import check_plot

BENCHMARK = Path(__file__).resolve().parents[1] / "benchmarks" / "generality.py"


def test_generality_benchmark_smoke(tmp_path):
    spec = importlib.util.spec_from_file_location("generality", BENCHMARK)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    out = tmp_path / "generality.json"
    assert module.main(["--generated", "1", "--shipped", "cocktail_party:1", "--demos", "8", "--episodes", "4",
                        "--iterations", "3", "--maxent-iterations", "2", "--learners", "joint", "per_entity", "bc", "maxent",
                        "--time-to-quality", "--checkpoints", "2", "--out", str(out)]) == 0
    result = json.loads(out.read_text())
    rows = result["rows"]
    assert {r["case"] for r in rows} == {"generated_100", "cocktail_party:1"}
    assert {r["learner"] for r in rows} == {"joint", "per_entity", "bc", "maxent"}
    for r in rows:
        assert r["status"] == "done" or r["status"].startswith("refused"), r
        if r["status"] == "done":
            assert set(r["metrics"]) == set(r["expert"]) and "help_rate" in r["metrics"]
    default = [r for r in rows if r["learner"] == r["default_variant"]]
    assert default and all("time_to_quality" in r for r in default)
    quartiles = result["summary"]["default/generated"]["help_ratio"]
    assert set(quartiles) >= {"min", "q1", "median", "q3", "max"} and quartiles["min"] <= quartiles["max"]
    assert isinstance(result["summary"]["default/generated"]["misses"], list)
    check_plot(out.with_suffix(".png"), min_coloured=50)
    assert "| default/generated |" in out.with_suffix(".md").read_text()
