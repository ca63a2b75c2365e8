"""Hyperparameters are checked by what the learner class declares (its settings' types and ``setting_bounds``),
not guessed from their names: a plug-in's ``lr_decay = 0`` is no learning rate, its own bound is kept."""
from __future__ import annotations

from typing import ClassVar

import pytest

from normsim.learners import Learner, available_learners
from normsim.learners.settings import declared, documented_settings, learner_settings, settings_table
from normsim.training.hyperparameters import settings_problem
from test_learner_contract import example_plugin


class Decaying(Learner):  # a plug-in: settings whose names the old guesses misread
    name: ClassVar[str] = "decaying"
    description: ClassVar[str] = "a learner of the tests"
    setting_bounds: ClassVar[dict[str, str]] = {"window": ">= 2", "momentum": "< 1"}

    def __init__(self, problem, *, seed: int = 0, lr_decay: float = 0.0, step_scale: int = 0, window: int = 4,
                 momentum: float = 0.5) -> None:
        super().__init__(problem, seed=seed, lr_decay=lr_decay, step_scale=step_scale, window=window, momentum=momentum)


@pytest.mark.parametrize("name, cls", sorted({**available_learners(), "counting": example_plugin()}.items()))
def test_every_declared_bound_names_a_setting_and_reads(name, cls):
    settings = {s.name: s for s in learner_settings(cls)}
    bounds = declared(cls, "setting_bounds")
    assert set(bounds) <= set(settings), f"{name} bounds settings it does not have: {set(bounds) - set(settings)}"
    for key, setting in settings.items():
        assert setting.bound == bounds.get(key, "")
        if setting.bound and isinstance(setting.default, (int, float)) and not isinstance(setting.default, bool):
            assert settings_problem(cls, {key: setting.default}) is None, f"{name}: its own default breaks {key}'s bound"


def test_a_plug_in_is_checked_by_its_declarations_not_by_its_names():
    # names starting "lr" or "step" were once taken for step sizes (> 0) and counts (>= 1)
    assert settings_problem(Decaying, {"lr_decay": 0.0, "step_scale": 0}) is None
    assert settings_problem(Decaying, {"window": 1}) == ("window", "must be >= 2, got 1")
    assert settings_problem(Decaying, {"momentum": 1.0}) == ("momentum", "must be < 1, got 1.0")
    assert settings_problem(Decaying, {"window": 2.5}) == ("window", "must be an integer, got '2.5'")


def test_built_in_bounds_refuse_what_the_learners_cannot_use():
    cnirl, bc = available_learners()["cnirl"], available_learners()["bc"]
    assert settings_problem(cnirl, {"lr_theta": -1}) == ("lr_theta", "must be > 0, got -1")
    assert settings_problem(cnirl, {"hidden": [8, 0]}) == ("hidden", "must be >= 1, got 0")
    assert settings_problem(cnirl, {"anderson": 0, "l2": 0.0, "theta_init": -0.5}) is None
    assert settings_problem(bc, {"batch_size": 0}) == ("batch_size", "must be >= 1, got 0")


def test_normsim_learners_lists_each_bound_with_its_type():
    rows = {line.split()[0]: line for line in settings_table(available_learners()["cnirl"])[2:-1]}
    assert " float > 0 " in rows["lr_theta"] and " int >= 1 " in rows["vi_max_iter"]
    assert " float " in rows["theta_init"] and ">" not in rows["theta_init"].split("  ")[1]


class Documented(Learner):
    """A learner of the tests, its settings documented where a reader looks first.

    Settings:
        window (>= 2): how many steps it averages over, a meaning long enough
            to go on to a second line
        momentum: no bound
    """

    name: ClassVar[str] = "documented"

    def __init__(self, problem, *, seed: int = 0, window: int = 4, momentum: float = 0.5) -> None:
        super().__init__(problem, seed=seed, window=window, momentum=momentum)


def test_a_docstrings_settings_section_gives_meanings_bounds_and_the_description():
    settings = {s.name: s for s in learner_settings(Documented)}
    assert Documented.description == "A learner of the tests, its settings documented where a reader looks first."
    assert settings["window"].meaning == "how many steps it averages over, a meaning long enough to go on to a second line"
    assert (settings["window"].bound, settings["momentum"].bound, settings["momentum"].meaning) == (">= 2", "", "no bound")
    assert settings_problem(Documented, {"window": 1}) == ("window", "must be >= 2, got 1")
    with pytest.raises(ValueError, match="name \\(bound\\): meaning"):
        documented_settings("One line.\n\n    Settings:\n        a sentence without a colon\n")
    with pytest.raises(ValueError, match="a bound is an operator"):
        documented_settings("One line.\n\n    Settings:\n        window (int): a type is no bound\n")
    with pytest.raises(ValueError, match="documented twice"):
        documented_settings("One line.\n\n    Settings:\n        a: one\n        a (> 0): two\n")
    spaced = documented_settings("One line.\n\n    Settings:\n        a: one\n\n        b (< 1e-3): two\n\n    Notes: not a setting\n")
    assert spaced == {"a": ("one", ""), "b": ("two", "< 1e-3")}
    with pytest.raises(ValueError, match="Misdocumented's docstring: a Settings: line must read"):
        class Misdocumented(Learner):  # refused where it is defined (a plug-in's load then warns, naming it)
            """A learner of the tests.

            Settings:
                window >= 2 steps
            """


@pytest.mark.parametrize("name, cls", sorted(available_learners().items()))
def test_every_shipped_setting_has_a_meaning(name, cls):
    assert cls.description and not cls.description.endswith(":")
    assert all(s.meaning for s in learner_settings(cls)), [s.name for s in learner_settings(cls) if not s.meaning]
