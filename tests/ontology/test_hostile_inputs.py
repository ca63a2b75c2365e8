"""Issue 24: hostile inputs, third round -- hangs, wrapped integers, colliding names, outputs over inputs.

Each test names the issue's numbered reproduction it covers. Every bad input must end in exit 2 with
one-line ``normsim:`` messages (``FILE:LINE:COL: field: message``), no traceback, no hang, and nothing
on disk changed. The last part is a fuzz target over scenario files (``test_fuzz``'s mutations of the
shipped scenarios' YAML trees, plus this issue's hostile values).
"""
from __future__ import annotations

import contextlib
import json
import os
import re
import shutil
import signal
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from hypothesis import given
from hypothesis import strategies as st

import test_fuzz as fz
from normsim.errors import NormsimError
from normsim.ontology import load_scenario
from normsim.ontology.yamlio import parse_yaml
from normsim.validate import validate_paths
from normsim.worlds import make_world
from paths import ROOT
from small_world import SMALL_PARTY, write_small_party

PROGRESS = re.compile(r"\d+/\d+ (\[|\w+ )")


@contextlib.contextmanager
def within(seconds: int, cpu_seconds: float | None = None):
    """Fail (instead of hanging the suite) when the block runs longer than ``seconds`` of wall-clock time,
    or (``cpu_seconds``) computes longer than that: on a shared, loaded machine a wall clock says little
    about a loop, and a CPU clock nothing about a blocked read, so the fuzz target uses both."""
    def expire(signum, frame):
        clock = "CPU " if signum == signal.SIGPROF else ""
        raise TimeoutError(f"still running after {cpu_seconds if clock else seconds} {clock}s")

    old = signal.signal(signal.SIGALRM, expire), signal.signal(signal.SIGPROF, expire)
    signal.alarm(seconds)
    if cpu_seconds is not None:
        signal.setitimer(signal.ITIMER_PROF, cpu_seconds)
    try:
        yield
    finally:
        signal.alarm(0)
        signal.setitimer(signal.ITIMER_PROF, 0)
        signal.signal(signal.SIGALRM, old[0])
        signal.signal(signal.SIGPROF, old[1])


def refused(*argv, seconds: int = 60) -> str:
    """Exit 2, ``normsim:`` lines only (after any progress bar), no traceback; returns the message."""
    with within(seconds):
        code, _, err = fz.run_cli(*(str(a) for a in argv))
    lines = [line for line in err.replace("\r", "\n").splitlines() if line.strip() and not PROGRESS.search(line)]
    assert code == 2, (code, err)
    assert "Traceback" not in err and lines, err
    assert all(line.startswith("normsim: ") or argv[0] == "validate" for line in lines), err
    return "\n".join(lines)


def accepted(*argv, seconds: int = 120) -> str:
    with within(seconds):
        code, out, err = fz.run_cli(*(str(a) for a in argv))
    assert code == 0, (code, err)
    return out


def snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def party_file(folder: Path, replace: dict[str, str] | None = None, norms: str | None = None, append: str = "") -> Path:
    """The small party (6 x 6, 1 guest) with text replaced: each old text must occur."""
    text = SMALL_PARTY
    for old, new in (replace or {}).items():
        assert old in text, old
        text = text.replace(old, new)
    return write_small_party(folder, text + append, norms)


def norms_text(replace: dict[str, str]) -> str:
    text = (ROOT / "norms" / "cocktail_party.yaml").read_text()
    for old, new in replace.items():
        assert old in text, old
        text = text.replace(old, new, 1)
    return text


def load_error(path: Path, overrides=None) -> NormsimError:
    """The NormsimError of loading and building ``path`` (checked to be FILE:LINE:COL lines)."""
    with pytest.raises(NormsimError) as caught, within(30):
        make_world(load_scenario(str(path), overrides))
    fz.check_error(caught.value)
    return caught.value


@pytest.fixture(scope="module")
def party(tmp_path_factory):
    """The small party: its scenario, 3 demonstration episodes and a 2-iteration model."""
    folder = tmp_path_factory.mktemp("hostile")
    scenario = write_small_party(folder)
    accepted("demos", scenario, "--episodes", 3, "--out", folder / "d.npz")
    accepted("train", scenario, "--demos", folder / "d.npz", "--iterations", 2, "--out", folder / "model")
    return {"folder": folder, "scenario": scenario, "demos": folder / "d.npz", "model": folder / "model"}


def copy_model(party, tmp_path: Path) -> Path:
    model = tmp_path / "model"
    shutil.copytree(party["model"], model)
    return model


# --- 1: a FIFO checkpoint --------------------------------------------------------------------------


def test_1_fifo_checkpoint_is_refused_without_blocking(party, tmp_path):
    model = copy_model(party, tmp_path)
    (model / "checkpoint.pt").unlink()
    os.mkfifo(model / "checkpoint.pt")
    message = refused("evaluate", party["scenario"], "--model", model, "--episodes", 1, seconds=30)
    assert "checkpoint.pt" in message and "FIFO" in message
    message = refused("train", party["scenario"], "--demos", party["demos"], "--iterations", 3, "--out", model,
                      "--resume", seconds=30)
    assert "FIFO" in message


def test_13_unreadable_checkpoint_never_suggests_weights_only_false(party, tmp_path):
    import pickle

    model = copy_model(party, tmp_path)
    for content in (pickle.dumps({"theta": 1}), pickle.dumps(Path("x"))):  # torch: "Re-running with weights_only=False ..."
        (model / "checkpoint.pt").write_bytes(content)
        message = refused("evaluate", party["scenario"], "--model", model, "--episodes", 1)
        assert "checkpoint.pt" in message and "weights_only" not in message and "tensors" in message


# --- 2: self-referencing aliases --------------------------------------------------------------------


@pytest.mark.parametrize("text", ["params: &p {a: 1, me: *p}", "extra: &x [*x]", "a: &a [1, [2, *a]]"])
def test_2_self_referencing_alias_is_refused(text):
    with pytest.raises(NormsimError) as caught, within(10):
        parse_yaml(text, file="f.yaml")
    fz.check_error(caught.value)
    assert "alias" in caught.value.message and caught.value.line == 1


def test_2_self_referencing_alias_in_files_and_options(party, tmp_path):
    norms = norms_text({"authority: host": "authority: &au [*au]"})
    path = party_file(tmp_path, norms=norms)
    assert "alias" in refused("validate", path, path.parent.parent / "norms" / "small_party.yaml")
    assert "alias" in refused("rollout", party["scenario"], "--episodes", 1, "--set", "params.want_duration=&a [*a]")
    assert "alias" in refused("train", party["scenario"], "--demos", party["demos"], "--iterations", 1,
                              "--out", tmp_path / "m", "--hp", "hidden=&a [*a]")
    assert not (tmp_path / "m").exists()


def test_2_aliases_cannot_nest_past_the_depth_limit():
    lines = ["l0: &l0 [x]"] + [f"l{i}: &l{i} [*l{i - 1}]" for i in range(1, 700)]
    with pytest.raises(NormsimError) as caught, within(10):
        parse_yaml("\n".join(lines), file="deep.yaml")
    assert "deep" in caught.value.message


def test_2_billion_laughs_is_still_refused():
    lines = ["a0: &a0 [x, x, x, x, x, x, x, x, x, x]"] + [
        f"a{i}: &a{i} [" + ", ".join([f"*a{i - 1}"] * 10) + "]" for i in range(1, 8)]
    with pytest.raises(NormsimError) as caught:
        parse_yaml("\n".join(lines), file="laughs.yaml")
    assert "nodes" in caught.value.message


# --- 3: 64-bit integer overflow ---------------------------------------------------------------------


def test_3_huge_deadline_does_not_wrap(tmp_path):
    from normsim.evaluation.rollout import rollout

    norms = norms_text({"    activation: self.wants\n": "    activation: self.wants\n    deadline: 9223372036854775807\n"})
    world = make_world(str(party_file(tmp_path, norms=norms)))
    result = rollout(world, episodes=4, seed=0)
    assert result.norms["serve_guest"]["violated"] == 0 and result.norms["serve_guest"]["fulfilled"] > 0


def test_3_overflowing_static_bound_is_an_error_at_load(tmp_path):
    path = party_file(tmp_path)
    for value in ("9223372036854775807", str(2**62)):
        error = load_error(path, {"params.want_start_per_guest": value, "objects": 2})
        assert "overflow" in str(error), str(error)
        assert any("want_start" in (p.field or "") for p in error.flatten()), str(error)


def test_3_overflowing_target_is_an_error_at_load(tmp_path):
    norms = norms_text({"target: robot.x == self.x && robot.y == self.y":
                        "target: robot.x * 9223372036854775807 * 2 > 0"})
    path = party_file(tmp_path, norms=norms)
    message = refused("validate", path)
    assert "overflow" in message and "target" in message


def test_3_overflow_at_run_time_names_the_expression(tmp_path):
    from normsim.evaluation.rollout import rollout

    path = party_file(tmp_path, {"t + 1 < self.want_start + params.want_duration":
                                 "t * 4611686018427387904 * 4 < self.want_start + params.want_duration"})
    world = make_world(str(path))
    with pytest.raises(NormsimError) as caught, within(30):
        rollout(world, episodes=1, seed=0)
    fz.check_error(caught.value)
    assert "overflow" in caught.value.message and caught.value.field == "entities.guest.policy[0].when"


def test_3_vector_int_arithmetic_raises_on_overflow():
    from normsim.ontology import vector

    big = np.array([2**62, 1, -(2**63)], np.int64)
    for source, env in (("x * 4 > 0", {"x": big}), ("x + x > 0", {"x": big}), ("x - 9223372036854775807 < 0", {"x": -big}),
                        ("-x < 0", {"x": np.array([-(2**63)])}), ("x / -1 > 0", {"x": np.array([-(2**63)])}),
                        ("x * 4 > 0", {"x": 2**62}), ("-x < 0", {"x": -(2**63)})):
        expression = vector.compile_vector(source, {"x": vector.INT})
        with pytest.raises(vector.ExprEvaluationError, match="overflow"):
            expression(env)
    assert vector.compile_vector("x * 2 + 1", {"x": vector.INT})({"x": np.array([3, -4])}).tolist() == [7, -7]
    with pytest.raises(vector.ExprError, match="overflow"):  # constants: at compile time
        vector.compile_vector("9223372036854775807 + 1 > 0", {})


# --- 4: colliding agent names -----------------------------------------------------------------------

GUEST_0 = """\
  guest_0:
    count: 1
    cells: [[3, 3]]
    agent: true
    actions: [wait]
    policy:
      - action: wait
"""


def test_4_kind_named_like_another_kinds_agent_is_refused(tmp_path):
    path = party_file(tmp_path, {"metrics:": GUEST_0 + "metrics:"})
    message = refused("validate", path)
    assert "guest_0" in message and "entities.guest_0" in message
    line = (SMALL_PARTY.replace("metrics:", GUEST_0 + "metrics:")).splitlines().index("  guest_0:") + 1
    assert f"small_party.yaml:{line}:" in message


# --- 5: deep expressions ----------------------------------------------------------------------------


@pytest.mark.parametrize("expression", ["!" * 1000 + "true", " || ".join(["true"] * 1000), "-" * 30000 + "1 > 0",
                                        "(" * 100 + "true" + ")" * 100])
def test_5_deep_expressions_are_refused_in_one_line(tmp_path, expression):
    norms = norms_text({"activation: self.wants": f"activation: \"{expression}\""})
    path = party_file(tmp_path, norms=norms)
    message = refused("validate", path, seconds=20)
    assert "serve_guest" in message or "activation" in message
    assert "deep" in message and "ParseError" not in message and len(message.splitlines()) == 1, message


# --- 6: expression cost -----------------------------------------------------------------------------


def _nested_exists(depth: int) -> str:
    reads = " && ".join(f"v{k}.wants" for k in range(depth))
    text = reads
    for k in reversed(range(depth)):
        text = f"guest.exists(v{k}, {text})"
    return text


def test_6_expression_cost_is_bounded_at_load_time(tmp_path):
    norms = norms_text({"activation: self.wants": f"activation: \"self.wants && {_nested_exists(6)}\""})
    scenario = party_file(tmp_path, {"grid: {width: 6, height: 6}": "grid: {width: 10, height: 10}",
                                     "    cells: [[1, 4], [4, 1], [2, 2], [4, 3]]\n":
                                     "    cells: [[1, 4], [4, 1], [2, 2], [4, 3]]\n    beyond_listed: free\n"}, norms=norms)
    message = refused("rollout", scenario, "--objects", 20, "--episodes", 1, seconds=30)
    assert "cost" in message and "activation" in message, message
    accepted("validate", scenario)  # with 1 guest it is cheap
    norms = norms_text({"activation: self.wants": f"activation: \"self.wants && {_nested_exists(2)}\""})
    (scenario.parent.parent / "norms" / "small_party.yaml").write_text(norms)
    accepted("rollout", scenario, "--objects", 20, "--episodes", 1)


# --- 7: count 0 -------------------------------------------------------------------------------------


def test_7_count_zero_is_refused(party, tmp_path):
    path = party_file(tmp_path, {"    cells: [[1, 4]": "    count: 0\n    cells: [[1, 4]"})
    assert "entities.guest.count" in refused("validate", path)
    assert "entities.guest.count" in refused("rollout", path, "--episodes", 1)
    assert "entities.guest.count" in refused("train", path, "--demos", party["demos"], "--out", tmp_path / "m")
    assert "entities.guest.count" in refused("sweep", "--scenario", path, "--learner", "cnirl", "--out", tmp_path / "s")
    assert not (tmp_path / "s").exists()
    path = party_file(tmp_path, {"    cells: [[1, 4]": "    count: N - 1\n    cells: [[1, 4]"})
    assert "entities.guest.count" in refused("validate", path)


# --- 8: integers beyond int64 -----------------------------------------------------------------------


def test_8_integers_beyond_int64_are_refused(party, tmp_path):
    message = refused("rollout", party["scenario"], "--episodes", 1, "--set", "params.want_duration=100000000000000000000000")
    assert "params.want_duration" in message and "int64" in message
    path = party_file(tmp_path, {'uniform_int: [0, "params.want_start_per_guest * N"]':
                                 "uniform_int: [0, 100000000000000000000000]"})
    assert "uniform_int" in refused("validate", path)


def test_8_largest_int64_bound_draws(tmp_path):
    path = party_file(tmp_path, {"served: {type: bool}": "served: {type: bool}\n"
                                 "      big: {type: int, initial: {uniform_int: [9223372036854775806, 9223372036854775807]}}"})
    accepted("rollout", path, "--episodes", 1)


# --- 9: network memory and half-made model folders ---------------------------------------------------


def test_9_huge_network_is_refused_before_any_work(party, tmp_path):
    start = time.perf_counter()
    message = refused("train", party["scenario"], "--demos", party["demos"], "--iterations", 1, "--out", tmp_path / "m",
                      "--hp", "hidden=[100000000]", seconds=30)
    assert time.perf_counter() - start < 20
    assert "hidden" in message and "GiB" in message and "Traceback" not in message
    assert not (tmp_path / "m").exists()


def test_9_diverged_run_leaves_no_model(party, tmp_path):
    message = refused("train", party["scenario"], "--demos", party["demos"], "--iterations", 3, "--out", tmp_path / "m",
                      "--hp", "lr_theta=1e300")
    assert "diverged" in message
    assert not any((tmp_path / "m" / name).exists() for name in ("model.json", "checkpoint.pt", "metrics.jsonl"))
    accepted("train", party["scenario"], "--demos", party["demos"], "--iterations", 1, "--out", tmp_path / "m")


# --- 10: model.json nesting -------------------------------------------------------------------------


def test_10_deeply_nested_model_json_is_refused(party, tmp_path):
    model = copy_model(party, tmp_path)
    (model / "model.json").write_text("[" * 100_000 + "]" * 100_000)
    message = refused("evaluate", party["scenario"], "--model", model, "--episodes", 1)
    assert "model.json" in message and "deep" in message


def test_10_metrics_rows_are_bounded_and_read_without_blocking(party, tmp_path):
    model = copy_model(party, tmp_path)
    (model / "metrics.jsonl").write_text('{"iteration": 1}\n' + "[" * 100_000 + "]" * 100_000 + "\n")
    message = refused("train", party["scenario"], "--demos", party["demos"], "--iterations", 3, "--out", model, "--resume")
    assert "metrics.jsonl:2:" in message and "deep" in message
    (model / "metrics.jsonl").unlink()
    os.mkfifo(model / "metrics.jsonl")
    message = refused("train", party["scenario"], "--demos", party["demos"], "--iterations", 3, "--out", model,
                      "--resume", seconds=30)
    assert "metrics.jsonl" in message and "FIFO" in message


# --- 11: ranges of draws and probabilities ------------------------------------------------------------


@pytest.mark.parametrize("replace, field", [
    ({"served: {type: bool}": "served: {type: bool, initial: {bernoulli: 1.5}}"}, "bernoulli"),
    ({"served: {type: bool}": "served: {type: bool, initial: {bernoulli: -0.5}}"}, "bernoulli"),
    ({"        action: ask\n": "        action: ask\n        probability: 7.0\n"}, "probability"),
    ({"        action: ask\n": "        action: ask\n        probability: -1.0\n"}, "probability"),
    ({'uniform_int: [0, "params.want_start_per_guest * N"]': "uniform_int: [9, 2]"}, "uniform_int"),
    ({'uniform_int: [0, "params.want_start_per_guest * N"]': 'uniform_int: [9, "N"]'}, "uniform_int"),
    ({"served: {type: bool}": "served: {type: bool}\n      level: {type: float, initial: {uniform: [5.0, 1.0]}}"}, "uniform"),
    ({"served: {type: bool}": "served: {type: bool}\n      level: {type: float, initial: {uniform: [0.0, \"1e308 * 10.0\"]}}"},
     "uniform"),
])
def test_11_out_of_range_draws_are_refused(tmp_path, replace, field):
    message = refused("validate", party_file(tmp_path, replace))
    assert field in message, message


@pytest.mark.parametrize("probability", ["0.0 - 0.5", "double(t) / 0.0 - double(t) / 0.0", "2.0"])
def test_11_probability_out_of_range_at_run_time(tmp_path, probability):
    path = party_file(tmp_path, {"        action: ask\n": f"        action: ask\n        probability: \"{probability}\"\n"})
    message = refused("rollout", path, "--episodes", 1)
    assert "entities.guest.policy[0].probability" in message and "[0, 1]" in message


def test_11_string_probability_stays_refused(tmp_path):
    path = party_file(tmp_path, {"        action: ask\n": "        action: ask\n        probability: \"'0.5'\"\n"})
    assert "probability" in refused("validate", path)


# --- 12: deadlines below 1 at run time ---------------------------------------------------------------


def test_12_negative_deadline_at_run_time_is_an_error(tmp_path):
    norms = norms_text({"    activation: self.wants\n": "    activation: self.wants\n    deadline: \"0 - self.want_start - 5\"\n"})
    path = party_file(tmp_path, norms=norms)
    message = refused("rollout", path, "--episodes", 2)
    assert "deadline" in message and ">= 1" in message


# --- 13: outputs over inputs and into model folders ---------------------------------------------------


def test_13_outputs_into_a_model_folder_or_over_an_input_are_refused(party, tmp_path):
    model = copy_model(party, tmp_path)
    scenario = party_file(tmp_path / "pair")
    norm_file = scenario.parent.parent / "norms" / "small_party.yaml"
    before = snapshot(tmp_path)
    base = ("--objects", 1)
    cases = [
        ("export-norms", party["scenario"], "--model", model, "--out", model / "model.json", "--overwrite"),
        ("export-norms", party["scenario"], "--model", model, "--out", model / "learned.yaml", "--overwrite"),
        ("rollout", party["scenario"], "--episodes", 1, "--render", model / "checkpoint.pt", "--overwrite"),
        ("rollout", party["scenario"], "--episodes", 1, "--render", tmp_path / "episode.png"),
        ("demos", party["scenario"], "--episodes", 1, "--out", model / "metrics.jsonl", "--overwrite"),
        ("export-norms", scenario, *base, "--model", model, "--out", norm_file, "--overwrite"),
        ("demos", scenario, "--episodes", 1, "--out", scenario, "--overwrite"),
    ]
    for argv in cases:
        message = refused(*argv)
        assert "--out" in message or "--render" in message, message
    assert snapshot(tmp_path) == before


# --- 14: horizon and steps x episodes ---------------------------------------------------------------


def test_14_huge_horizon_is_refused(party, tmp_path):
    message = refused("demos", party["scenario"], "--episodes", 1, "--out", tmp_path / "d.npz",
                      "--set", "horizon=1000000000", "--set", "domain.terminal=false", seconds=30)
    assert "horizon" in message
    message = refused("rollout", party["scenario"], "--episodes", 1_000_000, "--set", "horizon=100", seconds=30)
    assert "--episodes" in message and "steps" in message
    assert not (tmp_path / "d.npz").exists()


# --- 15: quiet ones -----------------------------------------------------------------------------------


def test_15_validate_refuses_an_unknown_engine(tmp_path):
    path = party_file(tmp_path, {"name: small_party\n": "name: small_party\nengine: os:system\n"})
    assert "engine" in refused("validate", path)


def test_15_moving_entity_must_start_inside_the_grid(tmp_path):
    text = {"served: {type: bool}": "served: {type: bool}\n      x: {type: int, initial: 100}"}
    assert "entities.guest.status.x" in refused("validate", party_file(tmp_path, text))


def test_15_rules_cannot_move_an_entity_off_the_grid(tmp_path):
    moving = {"served: {type: bool}": "served: {type: bool}\n      x: {type: int, initial: 1}",
              "      - set: {wants: \"action == 'ask' && !self.served\"}":
              "      - set: {wants: \"action == 'ask' && !self.served\"}\n      - set: {x: REPLACE}"}
    literal = {k: v.replace("REPLACE", "100") for k, v in moving.items()}
    assert "entities.guest.rules[2].set.x" in refused("validate", party_file(tmp_path / "a", literal))
    walking = {k: v.replace("REPLACE", '"self.x + 1"') for k, v in moving.items()}
    path = party_file(tmp_path / "b", walking)
    accepted("validate", path)
    message = refused("rollout", path, "--episodes", 1)
    assert "entities.guest.rules[2].set.x" in message and "off the 6 x 6 grid" in message


@pytest.mark.parametrize("name", ["My-Kind", "in", "true", "int", "size"])
def test_15_kind_names_must_be_nameable_in_expressions(tmp_path, name):
    kind = GUEST_0.replace("guest_0", f"'{name}'")  # quoted: YAML's own true is no text
    path = party_file(tmp_path, {"metrics:": kind + "metrics:"})
    assert f"entities.{name}" in refused("validate", path)


def test_15_count_true_is_refused(tmp_path):
    path = party_file(tmp_path, {"    cells: [[1, 4]": "    count: true\n    cells: [[1, 4]"})
    assert "entities.guest.count" in refused("validate", path)


def test_15_validate_folder_reports_special_yaml_files(tmp_path):
    folder = tmp_path / "files"
    folder.mkdir()
    os.mkfifo(tmp_path / "fifo")
    (folder / "a_fifo.yaml").symlink_to(tmp_path / "fifo")
    (folder / "b_device.yaml").symlink_to("/dev/null")
    (folder / "c_loop.yaml").symlink_to(folder / "c_loop.yaml")
    message = refused("validate", folder, seconds=20)
    assert all(name in message for name in ("a_fifo.yaml", "b_device.yaml", "c_loop.yaml")), message


def test_15_sweep_refuses_unknown_learner_and_bad_hp_before_jobs(party, tmp_path):
    assert "nosuch" in refused("sweep", "--scenario", party["scenario"], "--learner", "nosuch", "--out", tmp_path / "s")
    message = refused("sweep", "--scenario", party["scenario"], "--learner", "cnirl", "--hp", "cnirl.hidden=[0]",
                      "--out", tmp_path / "s")
    assert "hidden" in message
    assert not (tmp_path / "s" / "jobs").exists() or not any((tmp_path / "s" / "jobs").iterdir())


def test_15_absurd_demonstrations_are_refused(party, tmp_path):
    from normsim.demos import load_demonstrations, save_demonstrations
    from dataclasses import replace

    demos = load_demonstrations(party["demos"])
    save_demonstrations(replace(demos, contexts=demos.contexts * np.float32(1e30)), tmp_path / "big.npz")
    assert "contexts" in refused("train", party["scenario"], "--demos", tmp_path / "big.npz", "--out", tmp_path / "m")
    other = party_file(tmp_path / "other", {"want_duration: 10": "want_duration: 3"})
    accepted("demos", other, "--episodes", 2, "--out", tmp_path / "short.npz")
    provenance = dict(load_demonstrations(tmp_path / "short.npz").provenance)
    tampered = replace(load_demonstrations(tmp_path / "short.npz"),
                       provenance={**provenance, "scenario_digest": json.loads(json.dumps(
                           load_demonstrations(party["demos"]).provenance))["scenario_digest"]})
    save_demonstrations(tampered, tmp_path / "tampered.npz")
    message = refused("train", party["scenario"], "--demos", tmp_path / "tampered.npz", "--out", tmp_path / "m")
    assert "scenario" in message
    assert not (tmp_path / "m").exists()


def test_15_validate_norms_alone_says_names_were_not_checked(tmp_path):
    norms = norms_text({"activation: self.wants": "activation: zz_unknown_name > 3"})
    (tmp_path / "n.yaml").write_text(norms)
    out = accepted("validate", tmp_path / "n.yaml")
    assert "not checked" in out


# --- 16: messages -------------------------------------------------------------------------------------


def test_16_uniform_int_with_a_float_bound_is_blamed_on_uniform_int(tmp_path):
    message = refused("validate", party_file(tmp_path, {'uniform_int: [0, "params.want_start_per_guest * N"]':
                                                          "uniform_int: [0, 2.5]"}))
    assert "uniform_int" in message and "bernoulli" not in message.lower(), message


def test_16_too_large_count_is_blamed_on_count(tmp_path):
    big = party_file(tmp_path, {"    cells: [[1, 4]": "    count: 100\n    beyond_listed: free\n    cells: [[1, 4]"})
    message = refused("rollout", big, "--episodes", 1)
    assert "entities.guest.count" in message and ": objects:" not in message, message


def test_16_exponent_numbers_in_set_are_numbers(party):
    message = refused("rollout", party["scenario"], "--episodes", 1, "--set", "params.want_start_per_guest=1e308")
    assert "number or a bool" not in message and "want_start_per_guest" in message, message
    message = refused("rollout", party["scenario"], "--episodes", 1, "--set", "params.want_start_per_guest=1e999")
    assert "finite" in message or "inf" in message, message


def test_16_norm_file_that_is_no_regular_file_is_not_called_missing(party, tmp_path):
    os.mkfifo(tmp_path / "fifo")
    for target in (tmp_path, tmp_path / "fifo", Path("/dev/zero")):
        message = refused("rollout", party["scenario"], "--episodes", 1, "--set", f"norms={target}", seconds=20)
        assert "does not exist" not in message and "not a regular file" in message, message


# --- the fuzz target over scenario files --------------------------------------------------------------

_HOSTILE = [9223372036854775807, -9223372036854775808, 2**62, 10**23, 0, -1, 1e308, -1e308, True, 1.5, -0.5,
            "My-Kind", "in", "size", "0 - 5", "guest.exists(a, guest.exists(b, a.wants && b.wants))",
            "!" * 300 + "true", "(" * 40 + "1" + ")" * 40, "t * 9223372036854775807", "os:system",
            {"uniform_int": [9, 2]}, {"bernoulli": 1.5}, {"uniform": [5.0, 1.0]}, 1_000_000_000]


def _hostile_edit(data, tree):
    """Replace one value of the parsed scenario by one of this issue's hostile values."""
    paths = [p for p in fz._paths(tree) if p]
    path = data.draw(st.sampled_from(paths), label="hostile path")
    parent = fz._get(tree, path[:-1])
    value = data.draw(st.sampled_from(_HOSTILE), label="hostile value")
    if data.draw(st.booleans(), label="rename key?") and isinstance(parent, dict) and isinstance(value, str):
        parent[value] = parent.pop(path[-1])
    else:
        parent[path[-1]] = value
    return tree


def _fuzz_scenario(data, folder: Path) -> None:
    world = data.draw(st.sampled_from(fz.SHIPPED), label="world")
    text = (ROOT / "scenarios" / f"{world}.yaml").read_text()
    how = data.draw(st.sampled_from(["tree", "hostile", "text"]), label="how")
    if how == "text":
        scenario = fz.mutate_text(data, text)
    else:
        tree = yaml.safe_load(text)
        tree = fz.mutate_data(data, tree) if how == "tree" else _hostile_edit(data, tree)
        scenario = yaml.safe_dump(tree, sort_keys=False)
    norms = (ROOT / "norms" / f"{world}.yaml").read_text()
    scenario_path, _ = fz.write_pair(fz._fresh(folder / "scenario_fuzz"), world, scenario, norms)
    with within(120, cpu_seconds=10):  # "no hang past 10 s": 10 s of computing (the wall clock only against a block)
        summaries, problems = validate_paths([str(scenario_path)])
        for line in problems:
            assert fz._LINE.match(line), line
        code, _, err = fz.run_cli("rollout", str(scenario_path), "--episodes", "1", "--policy", "robot=random")
    assert code in (0, 2) and "Traceback" not in err, err
    if code == 2:
        last = err.replace("\r", "\n").splitlines()
        lines = [line for line in last if line.strip() and not PROGRESS.search(line)]
        assert lines and all(line.startswith("normsim: ") for line in lines), err


@fz.fuzz(20)
@given(data=st.data())
def test_fuzz_scenario_files(data, tmp_path_factory):
    _fuzz_scenario(data, tmp_path_factory.getbasetemp())


@pytest.mark.slow
@fz.slow_fuzz
@given(data=st.data())
def test_fuzz_scenario_files_slow(data, tmp_path_factory):
    _fuzz_scenario(data, tmp_path_factory.getbasetemp())
