"""Scenarios as data: entity kinds, statuses, scripted humans and metrics declared in YAML, one engine for all."""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from normsim.errors import NormsimError
from normsim.evaluation.rollout import RandomPolicy, rollout
from normsim.validate import validate_paths
from normsim.worlds import make_env, make_world

from paths import ROOT

WARD = ROOT / "scenarios" / "hospital_ward.yaml"


def ward_copy(tmp_path: Path, edit=lambda text: text) -> Path:
    """The hospital ward's scenario and norms in tmp_path, the scenario text edited by ``edit``."""
    (tmp_path / "scenarios").mkdir(exist_ok=True)
    (tmp_path / "norms").mkdir(exist_ok=True)
    (tmp_path / "norms" / "hospital_ward.yaml").write_text((ROOT / "norms" / "hospital_ward.yaml").read_text())
    path = tmp_path / "scenarios" / "hospital_ward.yaml"
    path.write_text(edit(WARD.read_text()))
    return path


def test_each_norm_binds_to_its_own_kind():
    """Two kinds: a norm for patients has one instance per patient, a norm for the fire exit one, a global norm one."""
    world = make_world("hospital_ward", objects=3)
    names = [r.name for r in world.rewards]
    assert names == ["domain", "answer_call[0]", "answer_call[1]", "answer_call[2]", "let_sleep[0]", "let_sleep[1]",
                     "let_sleep[2]", "keep_exit_clear[0]", "stay_out_of_pharmacy"]
    exit_cell = tuple(world.kinds["fire_exit"].cells[0])
    exit_row = world.targets[names.index("keep_exit_clear[0]")]
    assert exit_row[world.state_of(*exit_cell)] == 1 and exit_row.sum() == 1  # the exit's cell, not patient 0's
    patient = tuple(world.kinds["patient"].cells[0])
    assert world.targets[names.index("answer_call[0]")][world.state_of(*patient)] == 1
    pharmacy = world.targets[names.index("stay_out_of_pharmacy")]
    assert pharmacy.sum() == 3 * 2 and pharmacy[world.state_of(9, 0)] == 1  # x >= 7, y <= 1
    assert world.instances[-1].entity is None and world.instances[-1].kind is None


def test_the_declaration_is_the_one_home_of_a_status_field():
    world = make_world("marathon", objects=2)
    assert world.context_columns == ("supply_location[0].needs_help", "supply_location[0].passing_by",
                                     "supply_location[1].needs_help", "supply_location[1].passing_by")
    vocabulary = world.scenario.vocabulary
    assert {"needs_help", "runner_left", "is_break"} <= set(vocabulary.entity_fields["supply_location"])
    assert vocabulary.globals["runner"]["y"] is float  # a single entity: named by its kind
    # Activation inputs per location: its 2 context columns, its distance, its declared `ahead`.
    assert world.activation_size == 2 * (2 + 1 + 1)
    env = make_env(world)
    env.reset(seed=0)
    observed = env._observations()["robot"]["observation"][2:]
    assert observed.tolist() == env.context().tolist() and len(observed) == world.context_size


def test_same_seed_same_episode_and_policies_never_change_the_dynamics():
    """A replaced policy changes only its own agent's actions: the others' statuses follow the same draws."""
    world = make_world("hospital_ward", objects=3)

    def run(random_first: bool) -> tuple[np.ndarray, list]:
        env = make_env(world)
        env.reset(seed=5)
        start = {f: v.copy() for f, v in env.status["patient"].items()}
        rng, seen = np.random.default_rng(1), []
        for _ in range(25):
            actions = {"robot": 4}  # the robot stays put: only the humans move things
            for agent in env.agents[1:]:
                actions[agent] = int(rng.integers(2)) if random_first and agent == "patient_0" else env.scripted_action(agent)
            env.step(actions)
            seen.append((env.status["patient"]["calling"][1:].copy(), env.status["patient"]["asleep"][1:].copy()))
            if not env.agents:
                break
        return start, seen

    first, again, replaced = run(False), run(False), run(True)
    for field in first[0]:
        assert np.array_equal(first[0][field], again[0][field]) and np.array_equal(first[0][field], replaced[0][field])
    for a, b, c in zip(first[1], again[1], replaced[1]):
        assert all(np.array_equal(x, y) and np.array_equal(x, z) for x, y, z in zip(a, b, c))


@pytest.mark.parametrize("scenario, objects", [("cocktail_party", 5), ("marathon", 5), ("hospital_ward", 3)])
def test_tables_of_fixed_parts_change_no_episode(scenario, objects, monkeypatch):
    """Rules, policies and norm switches read their fixed parts (``robot.x == self.x``) from tables over
    all cells: the episodes, norm events and recorded steps are those of plain evaluation."""
    world = make_world(scenario, objects=objects)
    humans = {name: RandomPolicy() for name in make_env(world).possible_agents[1:2]}  # one random human, the rest scripted
    tabulated = rollout(world, episodes=6, seed=3, humans=humans, record=True)
    monkeypatch.setattr(type(world), "tabulated", lambda self, expr, kind: expr)
    plain = rollout(make_world(scenario, objects=objects), episodes=6, seed=3, humans=humans, record=True)
    assert tabulated.norms == plain.norms and tabulated.metrics == plain.metrics
    for name in ("offsets", "states", "contexts", "actions"):
        assert np.array_equal(getattr(tabulated.demos, name), getattr(plain.demos, name)), name


def test_metrics_are_the_norm_report_read_as_declared():
    world = make_world("hospital_ward", objects=3)
    result = rollout(world, episodes=30, seed=2, humans={"patient_1": RandomPolicy()})
    answer, sleep = result.norms["answer_call"], result.norms["let_sleep"]
    assert result.metrics["help_rate"] == pytest.approx(answer["fulfilled"] / answer["activated"])
    periods, violated = result.outcomes["periods"], result.outcomes["violated"]
    block = slice(3, 6)  # let_sleep's instances
    woken = ((violated[:, block] > 0) & (periods[:, block] > 0)).sum() / (periods[:, block] > 0).sum()
    assert result.metrics["avoid_failure_rate"] == pytest.approx(woken)
    assert sleep["violated"] >= ((violated[:, block] > 0)).sum()


def test_the_ward_expert_meets_the_bar():
    result = rollout(make_world("hospital_ward"), episodes=100, seed=0)
    assert result.metrics["help_rate"] >= 0.9 and result.metrics["avoid_failure_rate"] <= 0.05


def test_a_longer_track_is_a_setting_away():
    """Expressions read the grid's size (``grid.height``): a 120-unit marathon needs no edit of the file."""
    world = make_world("marathon", objects=15, horizon=200, **{"grid.height": 120, "domain.goal": [[0, 119], [1, 119], [2, 119]]})
    progress = world.mdp.features[:, list(world.mdp.feature_names).index("progress")]
    assert progress.min() == 0.0 and progress.max() == 1.0
    result = rollout(world, episodes=3, seed=0)
    assert result.lengths.max() > 110 and result.norms["supply_runner"]["fulfilled"] > 0
    assert make_world("marathon").mdp.features[:, 1].max() == 1.0  # the shipped track: y / 39 as before


def test_grid_is_a_reserved_name(tmp_path):
    text = (ROOT / "scenarios" / "hospital_ward.yaml").read_text().replace("  patient:", "  grid:", 1)
    path = tmp_path / "ward.yaml"
    path.write_text(text.replace("../norms/", str(ROOT / "norms") + "/"))
    assert "'grid' is a built-in name of expressions" in _problem(path)


def _problem(path: Path) -> str:
    with pytest.raises(NormsimError) as caught:
        make_world(str(path))
    return str(caught.value)


BAD_DECLARATIONS = [
    # (edit of the ward's scenario text, the message it must give, the line it must point at)
    (lambda t: t.replace("set: {answered: true}", "set: {answred: true}"), "sets undeclared status field 'answred'", "set: {answred"),
    (lambda t: t.replace("set: {answered: true}", "set: {answered: 3}"), "must give bool, but gives int", "set: {answered: 3}"),
    (lambda t: t.replace("    cells: [[4, 4]]\n", ""), "1 fire_exit entities asked for, 0 cells listed", "fire_exit:"),
    (lambda t: t.replace("        action: call\n", "        action: shout\n"), "unknown action 'shout'", "action: shout"),
    (lambda t: t.replace("self.asleep && !self.answered", "self.aslep && !self.answered"), "unknown field 'self.aslep'", "self.aslep"),
    (lambda t: t.replace('      - {when: self.asleep, status: asleep, color: "#3f51b5"}', '      - {when: self.call_at, status: asleep}'),
     "must give bool, but gives int", "self.call_at, status"),
]


@pytest.mark.parametrize("edit, message, marker", BAD_DECLARATIONS, ids=["undeclared", "bool-to-int", "no-cells", "unknown-action",
                                                                         "unknown-field", "display-not-bool"])
def test_bad_declarations_are_errors_at_their_place(tmp_path, edit, message, marker):
    path = ward_copy(tmp_path, edit)
    text = _problem(path)
    assert message in text, text
    found = re.search(r"hospital_ward\.yaml:(\d+):(\d+):", text)
    assert found, text
    line = path.read_text().splitlines()[int(found[1]) - 1]
    assert marker.split(":")[0].strip("- {") in line or marker in line, (line, text)


def test_validate_with_a_scenario_evaluates_every_cell(tmp_path):
    norms = tmp_path / "bad.yaml"
    norms.write_text((ROOT / "norms" / "hospital_ward.yaml").read_text().replace(
        "target: robot.x >= 7 && robot.y <= 1", 'target: "2.5"'))
    _, problems = validate_paths([str(norms)])
    assert problems == []  # alone: schema and syntax only
    _, problems = validate_paths([str(norms)], scenario="hospital_ward")
    assert len(problems) == 1 and re.match(rf"{re.escape(str(norms))}:\d+:\d+: norms\[3\]\.target: .*2\.5", problems[0])
    norms.write_text(norms.read_text().replace('target: "2.5"', "target: robot.x / (robot.y - robot.y) > 1"))
    _, problems = validate_paths([str(norms)], scenario="hospital_ward")
    assert len(problems) == 1 and "division by zero" in problems[0]


def test_shipped_files_validate():
    summaries, problems = validate_paths([str(ROOT / "scenarios"), str(ROOT / "norms")])
    assert problems == [] and len(summaries) == 8  # 4 scenarios, 4 norm files


def test_the_ward_runs_through_every_command(tmp_path, capsys):
    """The YAML-only scenario, by name, through validate, rollout --render, demos, train, evaluate and sweep."""
    import imageio.v3 as iio

    from normsim.cli import main

    def run(*argv) -> str:
        code = main([str(a) for a in argv])
        out = capsys.readouterr()
        assert code == 0, out.err
        return out.out

    assert "scenario hospital_ward, 3 patients, 1 fire_exit" in run("validate", WARD)
    gif = tmp_path / "ward.gif"
    out = run("rollout", "hospital_ward", "--episodes", 1, "--render", gif, "--json")
    assert "answer_call" in out and "lower is better" in out
    assert iio.imread(gif, index=None).shape[0] > 2
    run("demos", "hospital_ward", "--episodes", 8, "--out", tmp_path / "d.npz")
    run("train", "hospital_ward", "--demos", tmp_path / "d.npz", "--iterations", 3, "--out", tmp_path / "m")
    assert "help" in run("evaluate", "hospital_ward", "--model", tmp_path / "m", "--episodes", 4)
    run("sweep", "--scenario", "hospital_ward", "--learner", "cnirl", "--objects", 1, "--seeds", 0, "--demos", 5,
        "--iterations", 3, "--eval-episodes", 3, "--out", tmp_path / "sweep")
    assert (tmp_path / "sweep" / "results.csv").read_text().count("hospital_ward") == 1


def test_a_python_world_is_named_by_engine(tmp_path, monkeypatch):
    """`engine: NAME` builds the World subclass installed under normsim.worlds (here a stand-in entry point)."""
    import normsim.worlds as worlds

    class Walled(worlds.World):
        """A stand-in for a Python world: a World subclass with whatever it overrides."""

    class Point:
        name = "walled_ward"

        def load(self):
            return Walled

    monkeypatch.setattr(worlds, "available_worlds", lambda: {"walled_ward": Point()})
    path = ward_copy(tmp_path, lambda text: text.replace("name: hospital_ward\n", "name: hospital_ward\nengine: walled_ward\n"))
    assert type(worlds.make_world(str(path))) is Walled
    assert isinstance(worlds.make_env(str(path)), worlds.NormEnv)
    missing = ward_copy(tmp_path, lambda text: text.replace("name: hospital_ward\n", "name: hospital_ward\nengine: nowhere\n"))
    with pytest.raises(NormsimError, match="no world 'nowhere' in the entry-point group normsim.worlds"):
        worlds.make_world(str(missing))


@pytest.mark.parametrize("scenario", ["cocktail_party", "marathon", "hospital_ward"])
def test_activation_blocks_name_the_columns_each_entity_moves(scenario):
    """The blocks tile the activation input, and an entity's context moves only its own block's columns
    (what the per_entity network relies on)."""
    world = make_world(scenario, objects=3)
    blocks, columns = world.activation_blocks, 0
    for block in blocks:
        assert block.column == columns
        columns += block.count * block.width
    assert columns == world.activation_size
    rng = np.random.default_rng(0)
    states = rng.integers(world.mdp.n_states, size=20)
    contexts = np.zeros((20, world.context_size), np.float32)
    base = world.activation_features(states, contexts)
    for j, name in enumerate(world.context_columns):
        kind, entity = name.split("[")[0], int(name.split("[")[1].split("]")[0])
        block = next(b for b in blocks if b.entity == world.kinds[kind].offset)
        changed = contexts.copy()
        changed[:, j] = 1.0
        moved = np.flatnonzero((world.activation_features(states, changed) != base).any(0))
        own = block.column + entity * block.width
        assert moved.size and set(moved) <= set(range(own, own + block.width)), (name, moved)
