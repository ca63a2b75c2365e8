"""A display colour changes no episode: provenance ignores it, so demonstrations recorded before the shipped
scenarios declared their colours (or with other colours) still train, while any change to the task is refused."""
from __future__ import annotations

import dataclasses
import shutil

import pytest

from normsim import provenance
from normsim.provenance import demos_provenance
from normsim.errors import DemonstrationsError
from normsim.evaluation.rollout import rollout
from normsim.ontology.scenarios import task_text
from normsim.training.loop import check_provenance
from normsim.worlds import make_world
from paths import ROOT


def _recorded(world, episodes):
    """Demonstrations as ``normsim demos`` records them: with the scenario's provenance."""
    demos = rollout(world, episodes=episodes, seed=0, record=True).demos
    return dataclasses.replace(demos, provenance=demos_provenance(world))


def _party_copy(tmp_path, edit):
    """The shipped party and its norms copied to ``tmp_path``, its scenario text passed through ``edit``."""
    folder = tmp_path / "room"
    (folder / "scenarios").mkdir(parents=True)
    shutil.copytree(ROOT / "norms", folder / "norms")
    text = (ROOT / "scenarios" / "cocktail_party.yaml").read_text()
    edited = edit(text)
    (folder / "scenarios" / "cocktail_party.yaml").write_text(edited)
    return make_world(str(folder / "scenarios" / "cocktail_party.yaml"), objects=2), text != edited


def test_demonstrations_of_another_colour_train_and_of_another_task_do_not(tmp_path):
    world = make_world("cocktail_party", objects=2)
    demos = _recorded(world, 2)
    assert demos.provenance["scenario_digest"]
    recoloured, changed = _party_copy(tmp_path / "a", lambda text: text.replace("#2ca02c", "#123456"))
    assert changed and recoloured.scenario.resolved_yaml() != world.scenario.resolved_yaml()
    assert provenance.scenario_digest(recoloured.scenario) == provenance.scenario_digest(world.scenario)
    check_provenance(demos, recoloured)  # accepted: only a colour differs
    other_task, changed = _party_copy(tmp_path / "b", lambda text: text.replace("gamma: 0.95", "gamma: 0.9"))
    assert changed and provenance.scenario_digest(other_task.scenario) != provenance.scenario_digest(world.scenario)
    with pytest.raises(DemonstrationsError, match="other scenario settings"):
        check_provenance(demos, other_task)


def test_files_from_before_the_colours_keep_their_digest():
    """Then every colour was null: the stored text and digest of such a file are what task_yaml gives now."""
    world = make_world("cocktail_party", objects=2)
    before = world.scenario.task_yaml()
    assert "color: null" in before and "#2ca02c" not in before and "#2ca02c" in world.scenario.resolved_yaml()
    assert task_text(world.scenario.resolved_yaml()) == before and task_text(before) == before
    old = dataclasses.replace(_recorded(world, 1), scenario=before)
    check_provenance(old, world)
    assert task_text("{not: [yaml") == "{not: [yaml"  # a garbled stored text matches no scenario
    for odd in ("entities: {guest: 3}", "entities: [1]", "entities: {guest: {display: 7}}", "- 1", "7"):
        assert task_text(odd) != before  # a stored text of another shape: no crash, and no match
