"""benchmarks/cnirl_compliance.py: bad arguments are refused before any work, and runs of other settings
merge into one results file instead of replacing each other."""
from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / "benchmarks" / "cnirl_compliance.py"


@pytest.fixture(scope="module")
def benchmark():
    spec = importlib.util.spec_from_file_location("cnirl_compliance", SCRIPT)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


def run(benchmark, monkeypatch, *args: str) -> int:
    monkeypatch.setattr("sys.argv", [str(SCRIPT), *args])
    try:
        benchmark.main()
    except SystemExit as exit:
        return int(exit.code)
    return 0


@pytest.mark.parametrize("args, message", [
    (["--cases", "cocktail_party:x"], "expected SCENARIO:N"),
    (["--cases", "no_such_world:2"], "no scenario 'no_such_world'"),
    (["--cases", "cocktail_party:2", "--set", "grid.width=abc"], "grid.width"),
    (["--set", "width"], "expected KEY=VALUE"),
    (["--cases", "cocktail_party:2", "--hp", "no_such=1"], "no_such"),
    (["--cases", "cocktail_party:2", "--hp", "activation=attention"], "activation must be one of"),
])
def test_bad_arguments_are_one_line_and_exit_2(benchmark, monkeypatch, capsys, args, message, tmp_path) -> None:
    assert run(benchmark, monkeypatch, *args, "--results", str(tmp_path / "r.json")) == 2
    error = capsys.readouterr().err.strip().splitlines()[-1]
    assert message in error, error
    assert not (tmp_path / "r.json").exists()


def test_runs_of_other_settings_merge(benchmark, monkeypatch, tmp_path) -> None:
    results = tmp_path / "r.json"
    common = ["--cases", "cocktail_party:1", "--iterations", "2", "--demos", "2", "--episodes", "2",
              "--structured", "true", "--results", str(results), "--out", str(tmp_path / "runs")]
    for activation in ("joint", "per_entity", "per_entity"):  # the second per_entity run replaces the first's row
        assert run(benchmark, monkeypatch, *common, "--seeds", "0", "--activation", activation) == 0
    assert run(benchmark, monkeypatch, *common, "--seeds", "1", "--activation", "joint") == 0  # another seed: kept
    rows = json.loads(results.read_text())["rows"]
    assert sorted((r["activation"], r["seed"]) for r in rows) == [("joint", 0), ("joint", 1), ("per_entity", 0)]
    assert all(r["command"].startswith("python benchmarks/cnirl_compliance.py") for r in rows)
