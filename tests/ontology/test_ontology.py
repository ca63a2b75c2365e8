"""The norm ontology: shipped files load, every kind of broken file is reported at its place, round trips hold."""
from __future__ import annotations

import pickle
import re
from pathlib import Path

import numpy as np
import pytest

from normsim.errors import CheckpointError, DemonstrationsError, ExpressionError, NormsimError, OntologyError
from normsim.ontology import (
    Norm,
    NormSet,
    Vocabulary,
    compile_expression,
    dump_yaml,
    load_norms,
    load_scenario,
    write_atomic,
)
from normsim.validate import main_validate, validate_paths

from paths import ROOT

NORMS = ROOT / "norms"
SCENARIOS = ROOT / "scenarios"


GOOD_NORMS = """\
norms:
  - id: serve_guest
    description: Bring a drink.
    modality: obligation
    for_each: guest
    applies: "true"
    target: robot.x == self.x && robot.y == self.y
    activation: self.wants
    deactivation: "!self.wants"
    sanction: 3.0
    authority: host
    priority: 1
"""

TOY_SCENARIO = """\
name: toy
norms: toy_norms.yaml
objects: 1
grid: {width: 4, height: 3}
actions: [right, left]
robot:
  start: [0, 0]
domain:
  goal: [[3, 2]]
  reward: 1.0
gamma: 0.9
beta: 5.0
expert_beta: 15.0
horizon: 20
params: {clock: 3}
entities:
  box:
    cells: [[1, 1], [2, 2]]
    status:
      open: {type: bool}
reward_features:
  - name: at_goal
    value: robot.at_goal
  - name: at_box
    for_each: box
    value: robot.x == self.x && robot.y == self.y
demonstrations: {train: 2, test: 2}
"""

TOY_NORMS = """\
norms:
  - id: open_box
    description: Open a box while the clock runs.
    modality: P
    for_each: box
    target: robot.x == self.x
    activation: self.open && params.clock > 2
    deactivation: "!self.open"
    sanction: 0
    authority: keeper
    priority: 2
"""


def where(text: str, needle: str, nth: int = 1) -> tuple[int, int]:
    """1-based (line, col) of the nth occurrence of ``needle`` in ``text``."""
    index = -1
    for _ in range(nth):
        index = text.index(needle, index + 1)
    line = text.count("\n", 0, index) + 1
    return line, index - (text.rfind("\n", 0, index) + 1) + 1


def write(folder: Path, name: str, text: str) -> Path:
    path = folder / name
    path.write_text(text, encoding="utf-8")
    return path


def validate(capsys: pytest.CaptureFixture[str], *paths: Path | str, scenario: str | None = None) -> tuple[int, str, str]:
    code = main_validate([str(p) for p in paths], scenario)
    out, err = capsys.readouterr()
    assert "Traceback" not in out + err
    return code, out, err


def expect_problem(capsys, path: Path, at: tuple[str, int], field: str, *words: str, nth: int = 1,
                   scenario: str | None = None) -> str:
    """Validate ``path`` (as ``scenario``'s norms, if given): exit 2 and a problem line ``FILE:LINE:COL: field: ...`` holding ``words``.

    ``at`` is (text, shift): the position is the nth occurrence of the text in the file, plus shift columns.
    """
    code, out, err = validate(capsys, path, scenario=scenario)
    assert code == 2, err
    assert out == ""
    needle, shift = at
    line, col = where(path.read_text(), needle, nth)
    prefix = f"{path}:{line}:{col + shift}: {field}:"
    lines = [line for line in err.splitlines() if line.startswith(prefix)]
    assert lines, f"no line starts {prefix!r} in:\n{err}"
    for word in words:
        assert word in lines[0], lines[0]
    return err


# --- the shipped files ---------------------------------------------------------


def test_shipped_files_validate(capsys, monkeypatch):
    monkeypatch.chdir(ROOT)
    code, out, err = validate(capsys, "norms", "scenarios")
    assert (code, err) == (0, "")
    assert out.splitlines() == [
        "norms/cocktail_party.yaml: 2 norms (serve_guest obligation, do_not_disturb prohibition)",
        "norms/concourse.yaml: 2 norms (serve_kiosk obligation, give_way prohibition)",
        "norms/hospital_ward.yaml: 4 norms (answer_call obligation, let_sleep prohibition, keep_exit_clear prohibition, "
        "stay_out_of_pharmacy prohibition)",
        "norms/marathon.yaml: 2 norms (supply_runner obligation, do_not_interrupt prohibition)",
        "scenarios/cocktail_party.yaml: scenario cocktail_party, 2 guests, 5 reward functions",
        "scenarios/concourse.yaml: scenario concourse, 2 commuters, 2 kiosks, 5 reward functions",
        "scenarios/hospital_ward.yaml: scenario hospital_ward, 3 patients, 1 fire_exit, 9 reward functions",
        "scenarios/marathon.yaml: scenario marathon, 5 supply_locations, 1 runner, 11 reward functions",
    ]


def test_shipped_scenario_contents():
    party = load_scenario("cocktail_party")
    assert party.grid.width == 15 and party.robot.start == (4, 0) and party.domain.goal == ((14, 14),)
    assert party.params["want_duration"] == 40 and party.entities["guest"].context_fields == ("wants",)
    assert party.norms_path == (SCENARIOS / "../norms/cocktail_party.yaml").resolve()
    norm_set = party.load_norms()
    assert norm_set.ids == ("serve_guest", "do_not_disturb")
    assert [n.sign for n in norm_set.norms] == [1, -1]
    marathon = load_scenario(SCENARIOS / "marathon.yaml")
    assert marathon.params["speed"] == 1.1 and marathon.entities["runner"].single
    assert len(marathon.entities["supply_location"].cells) == 5


def test_compiled_expressions_point_into_the_norm_file():
    norm_set = load_scenario("marathon").load_norms()
    text = (NORMS / "marathon.yaml").read_text()
    target = norm_set.compiled("supply_runner", "target")
    assert (target.line, target.col) == where(text, "robot.x == self.x && robot.y == self.y ? 1.0")
    assert Path(target.file).resolve() == NORMS / "marathon.yaml"
    near = {"robot": {"x": 0, "y": 3}, "self": {"x": 0, "y": 9}}
    assert target.evaluate({"robot": {"x": 0, "y": 9}, "self": {"x": 0, "y": 9}}) == 1.0
    assert target.evaluate(near) == 0.5
    assert norm_set.compiled(1, "deactivation").evaluate({"robot": {"y": 10}, "self": {"y": 9}}) is True
    assert pickle.loads(pickle.dumps(target)).evaluate(near) == 0.5


def test_feature_values_compile():
    party = load_scenario("cocktail_party")
    at_guest = party.compiled_feature("at_guest")
    assert at_guest.evaluate({"robot": {"x": 1, "y": 10}, "self": {"x": 1, "y": 10}}) is True
    assert party.compiled_feature(0).evaluate({"robot": {"at_goal": False}}) is False


@pytest.mark.parametrize("name", ["cocktail_party", "marathon"])
def test_norm_round_trip(tmp_path, name):
    first = load_norms(NORMS / f"{name}.yaml")
    copy = write(tmp_path, "copy.yaml", dump_yaml(first.model_dump(mode="json")))
    again = load_norms(copy)
    assert again == first and hash(again) == hash(first)
    assert again.source_path == copy.resolve() and first.source_path == NORMS / f"{name}.yaml"


@pytest.mark.parametrize("name", ["cocktail_party", "marathon"])
def test_scenario_round_trip(tmp_path, name):
    first = load_scenario(name)
    (tmp_path / "scenarios").mkdir()
    (tmp_path / "norms").mkdir()
    write(tmp_path / "norms", f"{name}.yaml", (NORMS / f"{name}.yaml").read_text())
    again = load_scenario(write(tmp_path / "scenarios", f"{name}.yaml", first.resolved_yaml()))
    assert again == first
    assert again.load_norms() == first.load_norms()


# --- overrides -----------------------------------------------------------------


def test_override_objects():
    assert load_scenario("cocktail_party", overrides={"objects": 5}).objects == 5


def test_dotted_and_string_overrides():
    scenario = load_scenario("cocktail_party", {"params.want_duration": 25, "gamma": "0.9", "domain.goal": "[[3, 3]]"})
    assert scenario.params["want_duration"] == 25
    assert scenario.gamma == 0.9 and scenario.domain.goal == ((3, 3),)
    assert "want_duration: 25" in scenario.resolved_yaml()
    assert scenario.overrides["params.want_duration"] == 25
    assert load_scenario(scenario.source_path, scenario.overrides) == scenario
    assert load_scenario("cocktail_party").params["want_duration"] == 40


def test_override_of_a_missing_key():
    with pytest.raises(OntologyError) as caught:
        load_scenario("cocktail_party", {"params.want_durration": 4})
    assert str(caught.value).startswith("<override>: --set params.want_durration: ")
    assert "did you mean 'want_duration'?" in str(caught.value)


def test_bad_override_values_name_the_override():
    with pytest.raises(OntologyError) as caught:
        load_scenario("cocktail_party", {"objects": 0, "gamma": "[1, 2]", "horizon": "!!python/object:os.system x"})
    lines = str(caught.value).splitlines()
    assert lines[0].startswith("<override>: --set horizon: tag !!python/object:os.system is not allowed"), lines
    with pytest.raises(OntologyError) as caught:
        load_scenario("cocktail_party", {"objects": 0, "gamma": "[1, 2]"})
    lines = str(caught.value).splitlines()
    assert lines[0].startswith("<override>: objects: Input should be greater than or equal to 1")
    assert lines[1].startswith("<override>: gamma: ")


def test_scenario_lookup():
    with pytest.raises(OntologyError, match="no scenario 'cocktail_partie'.*did you mean 'cocktail_party'"):
        load_scenario("cocktail_partie")


def test_scenario_name_prefers_the_current_folder(tmp_path, monkeypatch):
    write(tmp_path, "toy_norms.yaml", TOY_NORMS)
    (tmp_path / "scenarios").mkdir()
    write(tmp_path / "scenarios", "cocktail_party.yaml", TOY_SCENARIO.replace("toy_norms.yaml", "../toy_norms.yaml"))
    monkeypatch.chdir(tmp_path)
    assert load_scenario("cocktail_party").name == "toy"


# --- broken files: one test per kind ---------------------------------------------


def test_yaml_syntax_error(tmp_path, capsys):
    path = write(tmp_path, "n.yaml", GOOD_NORMS.replace("description: Bring a drink.", "description: Bring: a drink."))
    code, _, err = validate(capsys, path)
    line, col = where(path.read_text(), ": a drink")
    assert (code, err.strip()) == (2, f"{path}:{line}:{col}: YAML syntax error: mapping values are not allowed here")


def test_unknown_field_with_hint(tmp_path, capsys):
    path = write(tmp_path, "n.yaml", GOOD_NORMS.replace("modality:", "modalty:"))
    err = expect_problem(capsys, path, ("modalty", 0), "norms[0].modalty", "unknown field 'modalty'", "did you mean 'modality'?")
    line, col = where(GOOD_NORMS, "id: serve_guest")
    assert f"{path}:{line}:{col}: norms[0].modality: required field is missing" in err  # every problem, not the first


def test_missing_field(tmp_path, capsys):
    path = write(tmp_path, "n.yaml", GOOD_NORMS.replace("    authority: host\n", ""))
    expect_problem(capsys, path, ("id: serve_guest", 0), "norms[0].authority", "required field is missing")


def test_wrong_type(tmp_path, capsys):
    path = write(tmp_path, "n.yaml", GOOD_NORMS.replace("sanction: 3.0", "sanction: lots"))
    expect_problem(capsys, path, ("sanction", 0), "norms[0].sanction", "valid number", "'lots'")


def test_unknown_modality(tmp_path, capsys):
    path = write(tmp_path, "n.yaml", GOOD_NORMS.replace("modality: obligation", "modality: duty"))
    expect_problem(capsys, path, ("modality", 0), "norms[0].modality", "unknown modality 'duty'")


def test_priority_zero(tmp_path, capsys):
    path = write(tmp_path, "n.yaml", GOOD_NORMS.replace("priority: 1", "priority: 0"))
    expect_problem(capsys, path, ("priority", 0), "norms[0].priority", "greater than or equal to 1")


def test_bad_id(tmp_path, capsys):
    path = write(tmp_path, "n.yaml", GOOD_NORMS.replace("id: serve_guest", "id: ServeGuest"))
    expect_problem(capsys, path, ("id: ServeGuest", 0), "norms[0].id", "snake_case")


def test_duplicate_ids(tmp_path, capsys):
    path = write(tmp_path, "n.yaml", GOOD_NORMS + GOOD_NORMS.removeprefix("norms:\n"))
    expect_problem(capsys, path, ("id: serve_guest", 0), "norms[1].id", "duplicate norm id 'serve_guest'", nth=2)


def test_duplicate_yaml_keys(tmp_path, capsys):
    path = write(tmp_path, "n.yaml", GOOD_NORMS.replace("    priority: 1\n", "    priority: 1\n    sanction: 2.0\n"))
    code, _, err = validate(capsys, path)
    line, col = where(path.read_text(), "sanction", 2)
    assert (code, err.strip()) == (2, f"{path}:{line}:{col}: duplicate key 'sanction'")


def test_cel_syntax_error_column(tmp_path, capsys):
    # Plain, double-quoted and folded scalars: the column is that of the offending token in the file.
    text = GOOD_NORMS.replace("activation: self.wants", "activation: self.wants && && true")
    path = write(tmp_path, "plain.yaml", text)
    expect_problem(capsys, path, ("&& true", 0), "norms[0].activation", "CEL syntax error")
    path = write(tmp_path, "quoted.yaml", GOOD_NORMS.replace('"!self.wants"', '"!self.wants )"'))
    expect_problem(capsys, path, (" )", 1), "norms[0].deactivation", "CEL syntax error")
    folded = "target: >-\n      robot.x == self.x &&\n      robot.y == self.y || || false"
    path = write(tmp_path, "folded.yaml", GOOD_NORMS.replace("target: robot.x == self.x && robot.y == self.y", folded))
    expect_problem(capsys, path, ("|| false", 0), "norms[0].target", "CEL syntax error")


def test_cel_undefined_name(tmp_path, capsys):
    path = write(tmp_path, "n.yaml", GOOD_NORMS.replace("activation: self.wants", "activation: self.wants && party_started"))
    expect_problem(capsys, path, ("party_started", 0), "norms[0].activation", "unknown name 'party_started'", "known:",
                   scenario="cocktail_party")


def test_cel_misspelt_field(tmp_path, capsys):
    path = write(tmp_path, "n.yaml", GOOD_NORMS.replace("activation: self.wants", "activation: self.wantz"))
    expect_problem(capsys, path, ("self.wantz", 0), "norms[0].activation", "unknown field 'self.wantz'", "fields of self:", "'self.wants'",
                   scenario="cocktail_party")


def test_comprehension_variables_are_not_names():
    vocabulary = Vocabulary({"guest": {"wants": bool, "index": int}}, {}, lists=("guest",))
    compiled = compile_expression("guest.exists(g, g.wants) && guest.all(h, h.index >= 0)", allowed=vocabulary, kind="guest")
    guests = [{"wants": True, "index": 0}, {"wants": False, "index": 1}]
    assert compiled.evaluate({"guest": guests}) is True
    assert compiled({"guest": {"wants": np.array([True, False]), "index": np.array([0, 1])}}) is True


def test_static_expressions_see_only_the_robot_cell(tmp_path, capsys):
    path = write(tmp_path, "n.yaml", GOOD_NORMS.replace("target: robot.x == self.x", "target: self.wants && t > 0"))
    expect_problem(capsys, path, ("self.wants && t", 0), "norms[0].target", "`target` may only use robot, self.x/self.y/self.index",
                   scenario="cocktail_party")
    expect_problem(capsys, path, ("t > 0", 0), "norms[0].target", "evaluated once per robot cell", scenario="cocktail_party")


def test_cel_type_errors_at_load_time(tmp_path, capsys):
    path = write(tmp_path, "n.yaml", GOOD_NORMS.replace("activation: self.wants", "activation: self.x + 2.5 > 1"))
    expect_problem(capsys, path, ("+ 2.5", 0), "norms[0].activation", "never mixes int and double", scenario="cocktail_party")
    path = write(tmp_path, "m.yaml", GOOD_NORMS.replace("activation: self.wants", "activation: self.x"))
    expect_problem(capsys, path, ("activation: self.x", 12), "norms[0].activation", "must give bool, but gives int",
                   scenario="cocktail_party")
    path = write(tmp_path, "k.yaml", GOOD_NORMS.replace("activation: self.wants", "activation: \"self['wnats']\""))
    expect_problem(capsys, path, ("'wnats'", 0), "norms[0].activation", "unknown field", "did you mean", scenario="cocktail_party")


def test_for_each_the_scenario_lacks(tmp_path, capsys):
    norms = write(tmp_path, "toy_norms.yaml", TOY_NORMS.replace("for_each: box", "for_each: crate"))
    scenario = write(tmp_path, "toy.yaml", TOY_SCENARIO)
    code, _, err = validate(capsys, scenario)
    line, col = where(norms.read_text(), "for_each")
    assert code == 2 and err.startswith(f"{norms}:{line}:{col}: norms[0].for_each: 'crate' is not an entity kind here (kinds: box)"), err


def test_feature_for_each_the_scenario_lacks(tmp_path, capsys):
    write(tmp_path, "toy_norms.yaml", TOY_NORMS)
    scenario = write(tmp_path, "toy.yaml", TOY_SCENARIO.replace("for_each: box", "for_each: boxes"))
    expect_problem(capsys, scenario, ("for_each", 0), "reward_features[1].for_each", "did you mean 'box'?")


def test_python_tag_is_refused(tmp_path, capsys):
    marker = tmp_path / "MARKER"
    text = GOOD_NORMS.replace("description: Bring a drink.", f'description: !!python/object/apply:os.system ["touch {marker}"]')
    path = write(tmp_path, "n.yaml", text)
    code, _, err = validate(capsys, path)
    line, col = where(text, "!!python")
    assert code == 2 and err.startswith(f"{path}:{line}:{col}: tag !!python/object/apply:os.system is not allowed")
    assert not marker.exists()


def test_empty_file(tmp_path, capsys):
    path = write(tmp_path, "n.yaml", "# nothing but a comment\n")
    code, _, err = validate(capsys, path)
    assert (code, err.strip()) == (2, f"{path}: file is empty (no YAML document)")


def test_big_file_is_refused_unread(tmp_path, capsys, monkeypatch):
    path = write(tmp_path, "n.yaml", GOOD_NORMS + "# padding\n" * (2 * 1024 * 1024 // 10))
    assert path.stat().st_size > 2 * 1000 * 1000

    def no_reading(self):
        raise AssertionError("read a file that is too big")

    monkeypatch.setattr(Path, "read_bytes", no_reading)
    code, _, err = validate(capsys, path)
    assert code == 2 and err.startswith(f"{path}: file is ") and "more than the 1 MiB allowed" in err


def test_cell_outside_the_grid(tmp_path, capsys):
    write(tmp_path, "toy_norms.yaml", TOY_NORMS)
    scenario = write(tmp_path, "toy.yaml", TOY_SCENARIO.replace("cells: [[1, 1], [2, 2]]", "cells: [[1, 1], [2, 7]]"))
    expect_problem(capsys, scenario, ("[2, 7]", 0), "entities.box.cells[1]", "cell (2, 7) is outside the 4 x 3 grid")


def test_unknown_behaviour(tmp_path, capsys):
    write(tmp_path, "toy_norms.yaml", TOY_NORMS)
    scenario = write(tmp_path, "toy.yaml", TOY_SCENARIO.replace("    status:\n", "    behaviour: marathon_runer\n    status:\n"))
    expect_problem(capsys, scenario, ("behaviour", 0), "entities.box.behaviour", "unknown behaviour 'marathon_runer'",
                   "did you mean 'marathon_runner'?")


def test_bad_kind_settings(tmp_path, capsys):
    write(tmp_path, "toy_norms.yaml", TOY_NORMS)
    scenario = write(tmp_path, "toy.yaml", TOY_SCENARIO.replace("    status:\n", "    statuss: {}\n    status:\n"))
    expect_problem(capsys, scenario, ("statuss", 0), "entities.box.statuss", "did you mean 'status'?")


def test_not_a_norm_file_or_scenario(tmp_path, capsys):
    path = write(tmp_path, "n.yaml", "- just\n- a list\n")
    code, _, err = validate(capsys, path)
    assert code == 2 and err.startswith(f"{path}:1:1: neither a norm file")


def test_missing_path(tmp_path, capsys):
    code, _, err = validate(capsys, tmp_path / "nope.yaml")
    assert (code, err.strip()) == (2, f"{tmp_path / 'nope.yaml'}: no such file or folder")


def test_folder_of_toy_files(tmp_path, capsys):
    write(tmp_path, "toy_norms.yaml", TOY_NORMS)
    write(tmp_path, "toy.yaml", TOY_SCENARIO)
    summaries, problems = validate_paths([str(tmp_path)])
    assert problems == []
    assert summaries == [
        f"{tmp_path / 'toy.yaml'}: scenario toy, 1 box, 2 reward functions",
        f"{tmp_path / 'toy_norms.yaml'}: 1 norm (open_box permission)",
    ]


# --- models and errors -----------------------------------------------------------


def test_norm_models():
    fields = dict(id="a", description="", for_each="guest", target="true", activation="true", deactivation="false",
                  sanction=1.0, authority="x", priority=1)
    assert [Norm(modality=m, **fields).modality for m in "OFP"] == ["obligation", "prohibition", "permission"]
    assert [Norm(modality=m, **fields).sign for m in "OFP"] == [1, -1, 0]
    with pytest.raises(Exception, match="duplicate norm id 'a'"):
        NormSet(norms=(Norm(modality="O", **fields), Norm(modality="F", **fields)))
    with pytest.raises(Exception, match="frozen"):
        Norm(modality="O", **fields).priority = 2
    norm_set = NormSet(norms=(Norm(modality="O", **fields),))
    assert norm_set.compiled("a", "activation").evaluate({}) is True


def test_scenario_equality_ignores_the_source(tmp_path):
    write(tmp_path, "toy_norms.yaml", TOY_NORMS)
    first = load_scenario(write(tmp_path, "a.yaml", TOY_SCENARIO))
    second = load_scenario(write(tmp_path, "b.yaml", "# another file\n\n" + TOY_SCENARIO))
    assert first.source_path != second.source_path and first == second and hash(first) == hash(second)
    assert first != load_scenario(tmp_path / "a.yaml", {"objects": 3})


def test_error_formatting():
    assert str(NormsimError("bad", file="f.yaml", line=3, col=4, field="a.b")) == "f.yaml:3:4: a.b: bad"
    assert str(NormsimError("bad", file="f.yaml", field="a.b")) == "f.yaml: a.b: bad"
    assert str(NormsimError("bad")) == "bad"
    parent = OntologyError("two", problems=[OntologyError("x", file="f", line=1), ExpressionError("y", file="g")])
    assert str(parent) == "f:1: x\ng: y" and parent.file == "f" and len(parent.flatten()) == 2
    again = pickle.loads(pickle.dumps(parent))
    assert type(again) is OntologyError and str(again) == str(parent)
    assert issubclass(ExpressionError, OntologyError) and issubclass(DemonstrationsError, NormsimError)
    assert issubclass(CheckpointError, NormsimError)


def test_runtime_errors_are_expression_errors():
    compiled = compile_expression("self.x / self.y > 1", file="f.yaml", line=2, col=5, field="norms[0].activation")
    with pytest.raises(ExpressionError, match=re.escape("f.yaml:2:5: norms[0].activation: evaluation failed")):
        compiled.evaluate({"self": {"x": 1, "y": 0}})


def test_write_atomic(tmp_path):
    target = tmp_path / "out.yaml"
    write_atomic(target, "a: 1\n")
    write_atomic(target, dump_yaml({"b": [1, 2]}))
    assert target.read_text() == "b:\n- 1\n- 2\n"
    assert [p.name for p in tmp_path.iterdir()] == ["out.yaml"]
