"""``export-norms`` on scenarios whose norms bind to several kinds and to none (the ward: patients, the fire
exit and the global pharmacy; generated rooms): the file validates as that scenario's norms, keeps each norm's
kind (or none), and its expert behaves like the learned policy (within 0.05 on every declared metric)."""
from __future__ import annotations

import math

import pytest
import yaml

from normsim.evaluation.rollout import rollout
from normsim.export import compare_exported, export_norms
from normsim.testing import random_scenario
from normsim.training import TrainConfig, train
from normsim.validate import validate
from normsim.worlds import make_world


def export_and_compare(world, scenario_path: str, folder, iterations: int = 200, compare: int = 100,
                       demos: int = 150, fit: int = 60) -> dict:
    """Train on ``demos`` demonstrations for ``iterations``, export (fitted on ``fit`` held-out episodes), validate,
    and compare both experts on ``compare`` episodes; the exported file's norms."""
    recorded = rollout(world, episodes=demos, seed=0, record=True).demos
    train(world, recorded, folder / "model", TrainConfig(iterations=iterations, pictures=False, progress=False))
    result = export_norms(folder / "model", world, folder / "learned.yaml", episodes=fit)
    found = validate([str(result.path)], scenario=scenario_path)
    assert found.problems == [], found.problems
    rates = compare_exported(world, folder / "model", result.path, compare)
    for name in world.scenario.metrics:
        learned, exported = rates["learned"][name], rates["exported"][name]
        if not (math.isnan(learned) and math.isnan(exported)):
            assert abs(learned - exported) <= 0.05, (name, rates)
    return yaml.safe_load(result.path.read_text())


def test_the_ward_exports(tmp_path):
    world = make_world("hospital_ward", objects=3)
    norms = export_and_compare(world, str(world.scenario.source_path), tmp_path)
    kinds = {n.get("for_each") for n in norms["norms"]}
    assert kinds == {"patient", "fire_exit", None}, kinds  # every kind the file binds to, and the global norm
    assert any(n["id"] == "stay_out_of_pharmacy" and n["modality"] == "prohibition" for n in norms["norms"])


@pytest.mark.slow
@pytest.mark.parametrize("seed", (100, 101, 102))
def test_generated_scenarios_export(seed, tmp_path):
    """At the settings of ``benchmarks/export_generality.py``, README's table (CNIRL's default 300 iterations)."""
    generated = random_scenario(seed, tmp_path / "scenario", max_width=10, max_height=8)
    export_and_compare(generated.world(), str(generated.scenario_path), tmp_path, iterations=300, compare=200, demos=200, fit=100)


def test_an_exported_activation_reads_the_statuses_the_robot_sees():
    """The learned activation is a function of the context alone, so the exported one is fitted on the bool
    statuses the robot sees; with the marathon's hidden ``served`` / ``runner_left`` the exported obligation
    became ``!runner_left && served`` (the staying only) and its expert helped 0.22 where the learned policy 1.00."""
    from normsim.readout import status_fields

    assert status_fields(make_world("marathon", objects=1), "supply_location") == ["needs_help", "passing_by"]
    assert status_fields(make_world("hospital_ward", objects=3), "patient") == ["asleep", "calling"]
    assert status_fields(make_world("hospital_ward", objects=3), "fire_exit") == []


def test_an_exported_obligation_keeps_its_deadline(tmp_path):
    """What is not learned comes from the original norm of the form: a deadline too (the file would otherwise say
    that serving late is fine, and its expert would rank obligations by nearness alone)."""
    import numpy as np

    from normsim.export import _norm_entry

    world = random_scenario(102, tmp_path / "scenario", max_width=10, max_height=8).world()
    serve = next(n for n in world.norm_set.norms if n.id == "serve_person")
    assert serve.deadline == 25  # the generated room has one (if the generator changes, pick another seed)
    originals = {(n.for_each, n.applies, n.target, n.modality): n for n in world.norm_set.norms}
    steps, people = 4, 2
    found = {"norm": serve, "modality": "obligation", "score": np.ones((steps, people)),
             "active": np.ones((steps, people), bool), "condition": "self.wants", "deactivation": "!self.wants"}
    entry = _norm_entry(found, originals, np.ones(steps), "cnirl", 0.05)
    assert (entry["id"], entry["deadline"]) == ("serve_person", 25)
    no_deadline = next(n for n in world.norm_set.norms if n.id == "do_not_disturb")
    entry = _norm_entry({**found, "norm": no_deadline, "modality": "prohibition"}, originals, np.ones(steps), "cnirl", 0.05)
    assert "deadline" not in entry


def test_the_marathon_exports(tmp_path):
    """Two norms whose targets overlap on the location (supply there, do not interrupt there): the exported
    expert still supplies the runner (help within 0.05 of the learned policy's)."""
    world = make_world("marathon", objects=1)
    norms = export_and_compare(world, str(world.scenario.source_path), tmp_path, iterations=300)
    supply = next(n for n in norms["norms"] if n["id"] == "supply_runner")
    assert supply["modality"] == "obligation" and supply["activation"] == "self.needs_help", supply


def test_the_marathon_with_five_locations_exports(tmp_path):
    """Five locations: the read-out's condition for the supply obligation (pay at >= half the peak) was
    ``!self.passing_by``, every idle location, and that expert helped 0.32 against the learned 0.96. The
    activation is now chosen among candidate conditions by the likelihood of the learned choices."""
    world = make_world("marathon", objects=5)
    norms = export_and_compare(world, str(world.scenario.source_path), tmp_path, iterations=300)
    supply = next(n for n in norms["norms"] if n["id"] == "supply_runner")
    assert supply["activation"] == "self.needs_help", supply
