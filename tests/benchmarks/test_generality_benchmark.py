"""benchmarks/generality.py at tiny settings: every learner row is written (or its refusal recorded), the summary
gives the distribution (min, quartiles, max) per learner and names the cases that miss the bar, and the plot shows data."""
from __future__ import annotations

import importlib.util
import json

from normsim.testing import check_plot

from paths import ROOT

BENCHMARK = ROOT / "benchmarks" / "generality.py"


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


def test_rows_of_several_runs_merge_and_follow_todays_rule(tmp_path):
    """--from-rows A B: B's row replaces A's of the same (case, learner), and each row's default is read again
    from today's rule on its recorded shape (a row measured under an older rule says what that rule chose)."""
    spec = importlib.util.spec_from_file_location("generality", BENCHMARK)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    row = lambda case, learner, help_rate, watched: {  # noqa: E731
        "case": case, "kind": "generated", "learner": learner, "status": "done", "default_variant": "joint",
        "shape": {"cells": 9, "rewards": 3, "watched": watched, "context": watched, "kinds": 1}, "traits": {}, "train_seconds": 1.0,
        "metrics": {"help_rate": help_rate, "avoid_failure_rate": 0.0}, "expert": {"help_rate": 1.0, "avoid_failure_rate": 0.0}}
    first, second = tmp_path / "a.json", tmp_path / "b.partial.json"
    first.write_text(json.dumps({"rows": [row("g1", "joint", 0.5, 2), row("g2", "per_entity", 0.5, 6)]}))
    second.write_text(json.dumps([row("g2", "per_entity", 1.0, 6)]))
    rows = {(r["case"], r["learner"]): r for r in module.merged_rows([str(first), str(second)])}
    assert rows[("g2", "per_entity")]["metrics"]["help_rate"] == 1.0 and len(rows) == 2
    assert rows[("g1", "joint")]["default_variant"] == "joint" and rows[("g2", "per_entity")]["default_variant"] == "per_entity"
    out = tmp_path / "merged.json"
    assert module.main(["--from-rows", str(first), str(second), "--out", str(out)]) == 0
    default = json.loads(out.read_text())["summary"]["default/generated"]
    assert (default["cases"], default["meets_bar"]) == (2, 1)  # g1 (joint, help 0.5x) misses, g2 (per_entity) meets


def test_library_diagnosis_smoke(tmp_path):
    """benchmarks/library_diagnosis.py at tiny settings: the expert's row and one row per form and seed, whose
    expected entries into a studying reader's square split into seen and unseen (cell, statuses) steps."""
    spec = importlib.util.spec_from_file_location("library_diagnosis", BENCHMARK.parent / "library_diagnosis.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    out = tmp_path / "diagnosis.json"
    assert module.main(["--seeds", "0", "--iterations", "2", "--episodes", "3", "--out", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [r["form"] for r in rows] == ["expert", "joint", "per_entity"]
    assert rows[0]["caught_inside_steps"] >= rows[0]["stays"] >= 0
    for r in rows[1:]:
        assert abs(r["enters"] - r["enters_seen"] - r["enters_unseen"]) < 1e-9 and r["enters"] >= 0
        assert abs(sum(r["enters_by_studying"]) - r["enters"]) < 1e-9
        assert len(r["let_study_weights"]) == 3 and all(w < 0 for w in r["let_study_weights"])  # a prohibition each
    assert rows[0]["log_likelihood"] < 0  # the expert's own choices, replayed
