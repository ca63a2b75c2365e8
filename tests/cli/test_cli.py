"""The command line end to end: demos -> train -> evaluate, rollouts, files and their errors."""
from __future__ import annotations

import json

import imageio.v3 as iio
import numpy as np
import pytest

from normsim.cli import main
from normsim.demos import FORMAT_VERSION, load_demonstrations, save_demonstrations
from normsim.errors import DemonstrationsError


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_validate_shipped_files(capsys):
    code, out, err = run(capsys, "validate", "norms", "scenarios")
    assert code == 0 and len(out.strip().splitlines()) == 8 and not err  # 4 scenarios, 4 norm files


def test_demos_file_round_trip(tmp_path, capsys):
    path = tmp_path / "demos.npz"
    code, out, _ = run(capsys, "demos", "cocktail_party", "--objects", "3", "--episodes", "4", "--seed", "7", "--out", str(path))
    assert code == 0 and "4 episodes" in out
    demos = load_demonstrations(path)
    assert demos.n_episodes == 4 and demos.contexts.shape == (demos.n_steps, 3) and demos.seed == 7
    assert demos.outcomes["fulfilled"].shape == (4, 6) and "name: cocktail_party" in demos.scenario  # [episodes, norm instances]


def test_demos_loader_names_the_problem(tmp_path, capsys):
    path = tmp_path / "demos.npz"
    run(capsys, "demos", "marathon", "--episodes", "2", "--out", str(path))
    demos = load_demonstrations(path)
    arrays = dict(np.load(path))
    arrays["version"] = np.array(FORMAT_VERSION + 1)
    np.savez(tmp_path / "future.npz", **arrays)
    with pytest.raises(DemonstrationsError, match=r"future.npz: version: expected version 1"):
        load_demonstrations(tmp_path / "future.npz")
    arrays["version"] = np.array(FORMAT_VERSION)
    arrays["actions"] = arrays["actions"][:-1]
    np.savez(tmp_path / "short.npz", **arrays)
    with pytest.raises(DemonstrationsError, match=r"short.npz: actions: must match states"):
        load_demonstrations(tmp_path / "short.npz")
    save_demonstrations(demos, tmp_path / "again.npz")
    assert (tmp_path / "again.npz").read_bytes() == path.read_bytes()


def test_rollout_json_and_gif(tmp_path, capsys):
    gif = tmp_path / "episode.gif"
    code, out, _ = run(capsys, "rollout", "marathon", "--objects", "2", "--policy", "robot=expert", "--episodes", "3",
                       "--render", str(gif), "--json")
    assert code == 0
    report = json.loads(out)
    assert {"help_rate", "avoid_failure_rate", "episodes", "norms"} <= set(report) and report["episodes"] == 3
    assert set(report["norms"]) == {"supply_runner", "do_not_interrupt"}
    frames = iio.imread(gif, index=None)
    assert frames.ndim == 4 and frames.shape[0] > 3


def test_rollout_with_a_random_guest(capsys):
    code, out, _ = run(capsys, "rollout", "cocktail_party", "--policy", "robot=random", "--policy", "guest_0=random",
                       "--episodes", "2", "--json")
    assert code == 0 and json.loads(out)["episodes"] == 2


def test_bad_override_is_a_clean_error(capsys):
    code, _, err = run(capsys, "rollout", "cocktail_party", "--set", "gamma=2", "--episodes", "1")
    assert code == 2 and "gamma" in err and "Traceback" not in err


def test_train_then_evaluate(tmp_path, capsys):
    demos, model = tmp_path / "demos.npz", tmp_path / "model"
    run(capsys, "demos", "cocktail_party", "--episodes", "20", "--out", str(demos))
    code, out, _ = run(capsys, "train", "cocktail_party", "--demos", str(demos), "--iterations", "6", "--out", str(model),
                       "--eval-every", "3", "--eval-episodes", "3")
    assert code == 0 and "6 iterations" in out
    rows = [json.loads(line) for line in (model / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1, 2, 3, 4, 5, 6]
    assert "help_rate" in rows[2] and "expert_help_rate" in rows[5] and "help_rate" not in rows[0]
    for picture in ("reward_maps.png", "activation.png", "training_curve.png"):
        assert (model / picture).stat().st_size > 1000
    code, out, _ = run(capsys, "evaluate", "cocktail_party", "--model", str(model), "--episodes", "4", "--json")
    report = json.loads(out)
    assert code == 0 and report["episodes"] == 4 and report["iterations"] == 6
    assert {"help_rate", "avoid_failure_rate", "expert_help_rate", "expert_avoid_failure_rate", "norms"} <= set(report)


def test_demos_of_another_scenario_are_refused(tmp_path, capsys):
    demos = tmp_path / "demos.npz"
    run(capsys, "demos", "cocktail_party", "--objects", "3", "--episodes", "2", "--out", str(demos))
    code, _, err = run(capsys, "train", "cocktail_party", "--demos", str(demos), "--iterations", "1", "--out", str(tmp_path / "m"))
    assert code == 2 and "contexts" in err and "--objects" in err


def test_resume_continues_the_curve(tmp_path, capsys):
    demos, model = tmp_path / "demos.npz", tmp_path / "model"
    run(capsys, "demos", "cocktail_party", "--episodes", "10", "--out", str(demos))
    run(capsys, "train", "cocktail_party", "--demos", str(demos), "--iterations", "4", "--out", str(model))
    code, _, _ = run(capsys, "train", "cocktail_party", "--demos", str(demos), "--iterations", "7", "--out", str(model), "--resume")
    rows = [json.loads(line) for line in (model / "metrics.jsonl").read_text().splitlines()]
    assert code == 0 and [r["iteration"] for r in rows] == list(range(1, 8))


def test_learners_lists_cnirl(capsys):
    code, out, _ = run(capsys, "learners")
    assert code == 0 and any(line.startswith("cnirl ") for line in out.splitlines())
