"""What the ``normsim`` command says about itself: defaults in ``--help``, learners' settings, one ``--hp`` syntax.

Kept apart from ``normsim.cli`` (which parses and calls) so that commands can be added there
without touching this, and this changed without touching them.
"""
from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any, Iterable

from normsim import cliargs
from normsim.errors import NormsimError

# Meanings of the options that carry none of their own, by destination (every command alike).
_MEANINGS = {
    "episodes": "episodes to run",
    "seed": "seed of the episodes (and of training): the same seed gives the same run",
    "iterations": "training iterations",
    "eval_episodes": "held-out episodes per evaluation",
    "checkpoint_every": "save a checkpoint every this many iterations",
    "out": "the output folder",
    "demos": "expert demonstration episodes",
    "figure": "fig4, fig5, fig6 or fig7",
    "objects": "objects of each job (repeatable values)",
    "seeds": "seeds of the jobs",
}


def explain(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Give every option of every command a help text that ends with its default (``--help`` shows all of them)."""
    for action in _actions(parser):
        if action.help is argparse.SUPPRESS or isinstance(action, (argparse._HelpAction, argparse._SubParsersAction)):
            continue
        text = action.help or _MEANINGS.get(action.dest, "")
        if isinstance(action, (argparse._StoreTrueAction, argparse._StoreFalseAction)) or "default" in text \
                or action.required:
            action.help = text or None
            continue
        default = "none" if action.default is None else ("%(default)s" if not isinstance(action.default, list)
                                                         else " ".join(map(str, action.default)))
        action.help = f"{text} (default: {default})" if text else f"(default: {default})"
    return parser


def _actions(parser: argparse.ArgumentParser) -> Iterable[argparse.Action]:
    for action in parser._actions:
        yield action
        if isinstance(action, argparse._SubParsersAction):
            for sub in dict.fromkeys(action.choices.values()):  # aliases once
                yield from _actions(sub)


def scenario_names() -> str:
    """``cocktail_party, hospital_ward, marathon``: the scenarios a bare name finds here (for help texts)."""
    from normsim.ontology.scenarios import known_scenarios

    return ", ".join(known_scenarios()) or "none found"


# --- learners' settings ------------------------------------------------------------------------
def print_learners(name: str | None) -> int:
    """``normsim learners [NAME]``: every learner in a line, or one learner's settings."""
    from normsim.learners import available_learners
    from normsim.learners.settings import settings_table

    learners = available_learners()
    if name is None:
        for known, cls in learners.items():
            print(f"{known:<12} {cls.description}")
        print("settings of one: normsim learners NAME")
        return 0
    if name not in learners:
        from normsim.ontology.expressions import hint

        raise NormsimError(f"no learner '{name[:60]}' (learners: {', '.join(learners)}){hint(name, list(learners))}",
                           field="learner")
    for line in settings_table(learners[name]):
        print(line)
    return 0


def check_settings(learner: str, names: Iterable[str]) -> None:
    """An unknown ``--hp`` name is refused before any work, with the valid names."""
    from normsim.learners import available_learners
    from normsim.learners.settings import unknown_setting

    cls = available_learners().get(learner)
    problem = unknown_setting(cls, list(names)) if cls is not None else None
    if problem:
        raise NormsimError(f"{learner}: {problem}", field="--hp")


def learner_hyperparameters(items: list[str] | None, learners: list[str]) -> dict[str, dict[str, Any]]:
    """``--hp NAME=VALUE`` (for every given learner that has the setting) or ``--hp LEARNER.NAME=VALUE`` (for that
    one): the one ``--hp`` syntax of ``train`` and ``sweep``. Each learner's own settings, checked."""
    from normsim.learners import available_learners
    from normsim.learners.settings import learner_settings

    known = available_learners()
    out: dict[str, dict[str, Any]] = {learner: {} for learner in learners}
    for key, value in cliargs.hyperparameters(items):
        learner, dot, name = key.rpartition(".")
        if dot:
            if learner not in learners:
                raise NormsimError(f"--hp for {learner[:60]!r}, which is not a --learner here ({', '.join(learners)})",
                                   field="--hp")
            check_settings(learner, [name])
            out[learner][name] = value
            continue
        having = [l for l in learners if l in known and name in {s.name for s in learner_settings(known[l])}]
        if not having:
            check_settings(learners[0], [name])  # words the typo against the first learner's names
            raise NormsimError(f"no --learner here has a setting '{name[:60]}'", field="--hp")
        for learner in having:
            out[learner][name] = value
    return {learner: values for learner, values in out.items() if values}


def sweep_overrides(items: list[str] | None, scenarios: list[str]) -> dict[str, Any]:
    """``sweep --set KEY=VALUE``: one override for every scenario of the sweep, checked on each before any job."""
    from normsim.ontology import load_scenario

    values = cliargs.overrides(argparse.Namespace(set=items, objects=None))
    if values:
        for scenario in scenarios:
            load_scenario(scenario, values)
    return values


# --- what a command wrote ------------------------------------------------------------------------
def print_written(folder: str | Path, since: float) -> None:
    """The files of ``folder`` written at or after ``since`` (a time.time()), one a line."""
    files = sorted(path for path in Path(folder).rglob("*") if path.is_file() and path.stat().st_mtime >= since - 1)
    if files:
        print("wrote:")
        for path in files:
            print(f"  {path}")
