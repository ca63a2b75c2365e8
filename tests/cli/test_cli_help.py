"""The CLI explains itself: learners' settings, --hp typos, every default in --help, the scenarios found,
one --hp/--set syntax (sweep too), the files train wrote, the dropped column."""
from __future__ import annotations

import argparse
import inspect
import sys
from pathlib import Path

import pytest

from normsim import clihelp
from normsim.cli import build_parser, main
from normsim.errors import NormsimError
from normsim.experiments import compare
from normsim.experiments.tasks import world_and_demos
from normsim.learners import CNIRL
from normsim.learners.settings import format_default, learner_settings

from paths import ROOT

SMALL = ["--objects", "1"]


def run(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_learners_cnirl_prints_every_setting_with_its_default(capsys):
    code, out, _ = run(capsys, "learners", "cnirl")
    assert code == 0
    keywords = [p for p in inspect.signature(CNIRL.__init__).parameters.values()
                if p.default is not inspect.Parameter.empty and p.name != "seed"]
    assert len(keywords) >= 15
    rows = {line.split()[0]: line for line in out.splitlines()[2:] if line.strip()}
    for parameter in keywords:
        row = rows[parameter.name]
        assert f" {format_default(parameter.default)} " in row, row
        assert len(row.split("  ")[-1].strip()) > 5, f"{parameter.name} has no meaning: {row}"


def test_an_unknown_learner_is_named(capsys):
    code, _, err = run(capsys, "learners", "cnril")
    assert code == 2 and "no learner 'cnril'" in err and "cnirl" in err


def test_the_example_plug_in_declares_its_settings(monkeypatch):
    monkeypatch.syspath_prepend(str(ROOT / "examples" / "custom_learner"))
    from normsim_counting import CountingLearner

    (setting,) = learner_settings(CountingLearner)
    assert (setting.name, setting.type, setting.default) == ("smoothing", "float", 0.1) and "pseudo-count" in setting.meaning


def test_an_hp_typo_names_the_setting_meant_and_lists_them(capsys, tmp_path):
    code, _, err = run(capsys, "train", "cocktail_party", *SMALL, "--demos", str(tmp_path / "none.npz"),
                       "--out", str(tmp_path / "m"), "--hp", "batchsize=1")
    assert code == 2 and len(err.strip().splitlines()) == 1  # before the missing demos file: before any work
    assert "unknown setting 'batchsize' (did you mean 'batch_size'?)" in err
    assert all(s.name in err for s in learner_settings(CNIRL))


def _options(parser: argparse.ArgumentParser):
    for action in clihelp._actions(parser):
        if isinstance(action, (argparse._HelpAction, argparse._SubParsersAction, argparse._StoreTrueAction)):
            continue
        if action.option_strings and not action.required:
            yield action


def test_help_shows_every_default(capsys):
    options = list(_options(build_parser()))
    assert len(options) > 40
    missing = [action.option_strings[0] for action in options if "default" not in (action.help or "")]
    assert not missing, missing
    assert main(["rollout", "--help"]) == 0 and "(default: 1)" in capsys.readouterr().out  # rollout's seed
    assert main(["demos", "--help"]) == 0 and "(default: 0)" in capsys.readouterr().out  # demos' seed


def test_help_names_the_scenarios_found(capsys, tmp_path, monkeypatch):
    (tmp_path / "scenarios").mkdir()
    (tmp_path / "scenarios" / "my_world.yaml").write_text("name: my_world\n")
    monkeypatch.chdir(tmp_path)
    assert main(["train", "--help"]) == 0
    out = " ".join(capsys.readouterr().out.split())
    shipped = sorted(p.stem for p in (ROOT / "scenarios").glob("*.yaml"))
    assert f"a scenario name ({', '.join(sorted(shipped + ['my_world']))})" in out
    assert "guests or supply locations" not in out


def test_one_hp_syntax_for_train_and_sweep():
    assert clihelp.learner_hyperparameters(["lr=0.1"], ["bc", "mlirl"]) == {"bc": {"lr": 0.1}, "mlirl": {"lr": 0.1}}
    assert clihelp.learner_hyperparameters(["bc.lr=0.1"], ["bc", "mlirl"]) == {"bc": {"lr": 0.1}}
    assert clihelp.learner_hyperparameters(["lr_theta=0.2"], ["cnirl", "bc"]) == {"cnirl": {"lr_theta": 0.2}}
    with pytest.raises(NormsimError, match=r"unknown setting 'lr_thta' \(did you mean 'lr_theta'\?\)"):
        clihelp.learner_hyperparameters(["lr_thta=0.2"], ["cnirl"])
    with pytest.raises(NormsimError, match="not a --learner here"):
        clihelp.learner_hyperparameters(["birl.delta=0.2"], ["cnirl"])


def test_sweep_takes_set_for_every_job(capsys, tmp_path):
    assert clihelp.sweep_overrides(["gamma=0.9"], ["cocktail_party", "marathon"]) == {"gamma": "0.9"}
    with pytest.raises(NormsimError):
        clihelp.sweep_overrides(["no_such_key=1"], ["cocktail_party"])
    grid = compare.Grid(scenarios=["cocktail_party"], learners=["bc"], objects=[1], demos=2, iterations=1,
                        overrides={"gamma": "0.9"})
    (job,) = grid.jobs()
    assert world_and_demos(job)[0].scenario.gamma == 0.9
    plain = compare.Grid(scenarios=["cocktail_party"], learners=["bc"], objects=[1], demos=2, iterations=1)
    assert "overrides" not in plain.jobs()[0].settings  # the jobs of a sweep without --set keep their ids
    code, _, err = run(capsys, "sweep", "--scenario", "cocktail_party", "--learner", "bc", "--set", "nope=1",
                       "--out", str(tmp_path / "sweep"))
    assert code == 2 and "nope" in err and not (tmp_path / "sweep").exists()  # refused before any job


def test_train_lists_the_files_it_wrote(capsys, tmp_path):
    demos = str(tmp_path / "demos.npz")
    assert run(capsys, "demos", "cocktail_party", *SMALL, "--episodes", "3", "--out", demos)[0] == 0
    code, out, err = run(capsys, "train", "cocktail_party", *SMALL, "--demos", demos, "--iterations", "2",
                         "--out", str(tmp_path / "model"))
    assert code == 0, err
    listed = {Path(line.strip()).name for line in out.split("wrote:")[1].splitlines() if line.strip()}
    assert {"model.json", "checkpoint.pt", "reward_maps.png"} <= listed
    assert listed == {p.name for p in (tmp_path / "model").rglob("*") if p.is_file()}


def test_the_plain_rollout_table_has_dropped(capsys):
    code, out, _ = run(capsys, "rollout", "cocktail_party", *SMALL, "--episodes", "2")
    assert code == 0
    rows = [line for line in out.splitlines() if "activated" in line]
    assert rows and all("dropped" in line for line in rows)
