"""benchmarks/cnirl_compliance.py: bad arguments are refused before any work, and runs of other settings
merge into one results file instead of replacing each other; benchmarks/cnirl_scale.py refuses bad input
before any work too, and times a baseline git commit beside today's learners."""
from __future__ import annotations

import importlib.util
import json

import pytest

from paths import ROOT


BENCHMARKS = ROOT / "benchmarks"


def load(name: str):
    spec = importlib.util.spec_from_file_location(name, BENCHMARKS / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)  # type: ignore[union-attr]
    return module


@pytest.fixture(scope="module")
def benchmark():
    return load("cnirl_compliance")


def run(benchmark, monkeypatch, *args: str) -> int:
    monkeypatch.setattr("sys.argv", [benchmark.__file__, *args])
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


def test_output_paths_are_checked_before_work(benchmark, monkeypatch, capsys, tmp_path) -> None:
    """A folder or a file of something else at --results is refused before any training and left as it was;
    a --results in a folder that does not exist yet is made (relative to where the command runs)."""
    common = ["--cases", "cocktail_party:1", "--seeds", "0", "--iterations", "2", "--demos", "2", "--episodes", "2",
              "--structured", "true", "--out", str(tmp_path / "runs")]
    other = tmp_path / "notes.json"
    other.write_text('{"mine": 1}')
    for results, needle in ((tmp_path, "is a folder"), (other, "not a results file")):
        assert run(benchmark, monkeypatch, *common, "--results", str(results)) == 2
        assert needle in capsys.readouterr().err.strip().splitlines()[-1]
    assert other.read_text() == '{"mine": 1}' and not (tmp_path / "runs").exists()
    monkeypatch.chdir(tmp_path)
    assert run(benchmark, monkeypatch, *common, "--results", "new/folder/r.json") == 0
    assert len(json.loads((tmp_path / "new/folder/r.json").read_text())["rows"]) == 1


@pytest.mark.parametrize("args, message", [
    (["--objects", "0"], "must be an integer >= 1"),
    (["--scenarios", "no_such_world"], "no scenario 'no_such_world'"),
    (["--out", "."], "--out .: is a folder"),
    (["--demos-dir", __file__], "is a file; a folder is expected"),
    (["--scenarios", "cocktail_party", "--objects", "100000"], "no size could be measured"),
])
def test_scale_benchmark_refuses_bad_input(monkeypatch, capsys, args, message) -> None:
    assert run(load("cnirl_scale"), monkeypatch, *args) == 2
    assert message in capsys.readouterr().err.strip().splitlines()[-1]


def test_scale_benchmark_times_a_baseline_checkout_beside_todays_learners(monkeypatch, tmp_path) -> None:
    """``--baseline REF`` times CNIRL as a git commit has it, in a process over a worktree of that commit (no
    frozen copy of old code); planning time is measured for today's learners, and rounds merge into one row
    per learner and size."""
    out = tmp_path / "scale.json"
    assert run(load("cnirl_scale"), monkeypatch, "--scenarios", "cocktail_party", "--objects", "1", "--demos", "3",
               "--iterations", "2", "--warmup", "1", "--rounds", "2", "--baseline", "HEAD", "--out", str(out)) == 0
    result = json.loads(out.read_text())
    rows = {row["learner"]: row for row in result["rows"]}
    assert set(rows) == {"baseline", "full_batch", "minibatch", "per_entity", "default"} and len(result["rows"]) == 5
    assert all(rows[name]["planning_seconds"] > 0 for name in ("full_batch", "minibatch", "per_entity", "default"))
    for row in rows.values():  # one row per learner and size: the median over the rounds
        assert len(row["rounds_seconds"]) == 2 and min(row["rounds_seconds"]) <= row["seconds_per_iteration"]
    assert "1" in result["ratios"]["cocktail_party/speedup(baseline/full_batch)"]
    assert out.with_suffix(".png").is_file()
    assert result["baseline"] == "HEAD"


def test_scale_benchmark_refuses_a_baseline_that_is_no_commit(monkeypatch, capsys, tmp_path) -> None:
    assert run(load("cnirl_scale"), monkeypatch, "--objects", "1", "--baseline", "no-such-ref-anywhere",
               "--out", str(tmp_path / "s.json")) == 2
    assert "not a commit of this repository" in capsys.readouterr().err


def test_export_stalls_counts_a_robot_that_never_moves():
    """benchmarks/export_stalls.py's tally: a robot that only stays stalls on every step an obligation is open and
    misses every request; the expert, on the same episodes, stalls less and misses fewer."""
    from normsim.evaluation.compliance import ComplianceWrapper
    from normsim.evaluation.rollout import CallablePolicy
    from normsim.expert import NormExpert
    from normsim.worlds import make_env, make_world

    stalls = load("export_stalls")
    world = make_world("cocktail_party", objects=2)
    modalities = {n.id: n.modality for n in world.norm_set.norms}
    stay = world.scenario.actions.index("stay")
    still = stalls.tally(ComplianceWrapper(make_env(world)), CallablePolicy(lambda observation: stay), modalities, 7, 4)
    expert = stalls.tally(ComplianceWrapper(make_env(world)), NormExpert(world), modalities, 7, 4)
    assert still["episodes_with_a_miss"] == 4 and still["stall_steps"] > 0
    assert still["stalled_most_on"][0][0] == str(tuple(world.scenario.robot.start))
    assert expert["episodes_with_a_miss"] < 4 and expert["stall_steps"] < still["stall_steps"]


def test_expert_deadlocks_compares_both_experts_on_the_same_episodes(tmp_path):
    """benchmarks/expert_deadlocks.py: on generated 102 (an exit on the way to a person) the paper's Qbar alone
    and the replanning expert part, the replanning one helping more; on the party at 2 guests they are one."""
    deadlocks = load("expert_deadlocks")
    out = tmp_path / "d.json"
    assert deadlocks.main(["--cases", "export:102", "cocktail_party:2", "--episodes", "40", "--out", str(out)]) == 0
    rows = {r["case"]: r for r in json.loads(out.read_text())["rows"]}
    assert not rows["export:102"]["same_demonstrations"]
    assert rows["export:102"]["replanned"]["help_rate"] > rows["export:102"]["qbar"]["help_rate"]
    assert rows["cocktail_party:2"]["same_demonstrations"]


@pytest.mark.parametrize("args, message", [
    (["--cases", "cocktail_party:x"], "expected NAME:OBJECTS"),
    (["--cases", "generality:x"], "expected NAME:OBJECTS"),
    (["--cases", "no_such_world:2"], "no scenario 'no_such_world'"),
    (["--cases", "cocktail_party:2", "--episodes", "0"], "--episodes 0: at least 1"),
])
def test_expert_deadlocks_refuses_bad_input_before_any_work(capsys, tmp_path, args, message):
    out = tmp_path / "d.json"
    with pytest.raises(SystemExit) as exit:
        load("expert_deadlocks").main([*args, "--out", str(out)])
    assert exit.value.code == 2 and message in capsys.readouterr().err and not out.exists()


@pytest.mark.parametrize("name, option", [("export_generality", "--cases"), ("export_stalls", "--case")])
@pytest.mark.parametrize("args, message", [
    (["cocktail_party:x"], "expected NAME:OBJECTS or generated:SEED"),
    (["no_such_world:2"], "no scenario 'no_such_world'"),
    (["cocktail_party:2", "--demos", "0"], "--demos 0: at least 1"),
])
def test_export_benchmarks_refuse_bad_input_before_any_work(capsys, tmp_path, name, option, args, message):
    out = tmp_path / "e.json"
    with pytest.raises(SystemExit) as exit:
        load(name).main([option, *args, "--out", str(out)])
    assert exit.value.code == 2 and message in capsys.readouterr().err and not out.exists()


def test_export_generality_refuses_an_output_that_is_not_its_results_file(capsys, tmp_path):
    out = tmp_path / "e.json"
    out.write_text('{"rows": 3}')
    with pytest.raises(SystemExit) as exit:
        load("export_generality").main(["--cases", "cocktail_party:2", "--out", str(out)])
    assert exit.value.code == 2 and "not a results file of this benchmark" in capsys.readouterr().err
    assert out.read_text() == '{"rows": 3}'
