"""Property tests and fuzzing of every file normsim reads.

(a) Random *valid* files -- variations of the shipped norm and scenario files (modalities,
    sanctions, priorities, CEL expressions drawn from a small grammar over each world's
    vocabulary, 1-4 objects, grid tweaks), demonstrations and model folders -- always load,
    and a norm + scenario pair builds an environment that passes PettingZoo's parallel API
    test and keeps its observations inside their spaces.
(b) Random *corruptions* -- mutated YAML text (deleted, duplicated, swapped or moved lines
    and characters, wrong types, unknown keys, bad tags, truncation, bad bytes), demonstration
    archives with truncated, re-typed, reshaped or missing arrays and wrong versions,
    checkpoints and ``model.json`` / ``metrics.jsonl`` files truncated or garbled -- always
    end in a ``normsim.NormsimError`` whose lines read ``FILE:LINE:COL: field: message`` (or
    ``FILE: field: message``, or ``FILE: message`` for a whole-file fault), with positions
    inside the file; never another exception. A few go through ``normsim.cli.main``: exit
    code 2, one ``normsim: ...`` message on stderr, no traceback.

Example counts: the default run uses the ``normsim-fuzz`` hypothesis profile (a few dozen
examples per test, the whole file in about a minute). ``NORMSIM_FUZZ_PROFILE=slow`` runs the
default tests with the ``normsim-fuzz-slow`` profile (1000 examples each; ``NORMSIM_FUZZ_EXAMPLES=N``
sets another count), and the ``*_slow`` twins (``pytest -m slow tests/ontology/test_fuzz.py``) always do.
``--hypothesis-show-statistics`` prints the counts and times per test.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import re
import shutil
import warnings
import zipfile
from pathlib import Path
from typing import Any, Callable

import numpy as np
import pytest
import torch
import yaml
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from pettingzoo.test import parallel_api_test

import normsim
import normsim.worlds  # noqa: F401  (registers the worlds' vocabularies)
from normsim.cli import main as cli_main
from normsim.demos import FORMAT, FORMAT_VERSION, Demonstrations, load_demonstrations, save_demonstrations
from normsim.errors import CheckpointError, DemonstrationsError, NormsimError
from normsim.evaluation.rollout import RandomPolicy, rollout
from normsim.ontology import load_scenario
from normsim.validate import validate_paths
from normsim.training import TrainConfig, check_demonstrations, load_model, read_model_info, train
from normsim.worlds import ROBOT, make_env, make_world, scripted_policy
from paths import ROOT
from small_world import write_small_party

SHIPPED = ("cocktail_party", "marathon")

# --- hypothesis profiles ---------------------------------------------------------------------

_COMMON = dict(
    deadline=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large, HealthCheck.filter_too_much],
    print_blob=True,
)
if os.environ.get("NORMSIM_FUZZ_NO_SHRINK"):  # for a quick hunt: report the first failure as found
    from hypothesis import Phase

    _COMMON["phases"] = [Phase.explicit, Phase.reuse, Phase.generate]
SLOW_EXAMPLES = int(os.environ.get("NORMSIM_FUZZ_EXAMPLES", "1000"))
settings.register_profile("normsim-fuzz", max_examples=25, **_COMMON)
settings.register_profile("normsim-fuzz-slow", max_examples=SLOW_EXAMPLES, **_COMMON)
_SLOW_BY_DEFAULT = os.environ.get("NORMSIM_FUZZ_PROFILE", "") == "slow"


def fuzz(default: int) -> Callable:
    """Settings of a default-run test: ``default`` examples (the slow profile when asked for)."""
    if _SLOW_BY_DEFAULT:
        return settings(settings.get_profile("normsim-fuzz-slow"))
    return settings(settings.get_profile("normsim-fuzz"), max_examples=default)


slow_fuzz = settings(settings.get_profile("normsim-fuzz-slow"))


# --- checking errors -------------------------------------------------------------------------

_LINE = re.compile(r"^(?P<file>[^:\n]+?)(?::(?P<line>\d+)(?::(?P<col>\d+))?)?: (?P<rest>\S.*)$")


def check_error(error: NormsimError) -> None:
    """Every line of the error reads FILE[:LINE[:COL]]: [field: ]message, at a real place."""
    text = str(error)
    assert text.strip(), "empty error message"
    problems = error.flatten()
    assert len(text.splitlines()) == len(problems), text
    for problem, line in zip(problems, text.splitlines()):
        assert "Traceback" not in line
        found = _LINE.match(line)
        assert found, f"not FILE:LINE:COL: field: message -- {line!r}"
        # A command-line option has no file: its "field" is the option (--hp, --iterations).
        assert problem.file or (problem.field or "").startswith("--"), f"no file in {line!r}"
        assert found["file"] == (problem.file or problem.field), (found["file"], problem.file)
        if problem.field and problem.file:
            assert found["rest"].startswith(f"{problem.field}: "), line
            assert found["rest"][len(problem.field) + 2 :].strip(), f"no message after the field: {line!r}"
        if problem.line is not None and problem.file != "<override>":
            assert problem.line >= 1 and (problem.col is None or problem.col >= 1), line
            path = Path(problem.file)
            if path.is_file():
                # YAML's line breaks (a lone \r too, as most editors show it), as the loader numbers lines
                n_lines = len(re.findall("\r\n|[\r\n\x85\u2028\u2029]", path.read_bytes().decode("utf-8", "replace"))) + 1
                assert problem.line <= n_lines, f"line {problem.line} of a {n_lines}-line file: {line!r}"


def expect_normsim_error(call: Callable[[], Any]) -> Any:
    """``call()``'s value, or the NormsimError it raised (checked); any other exception fails the test."""
    try:
        return call()
    except NormsimError as error:
        check_error(error)
        return error


def run_cli(*argv: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        code = cli_main(list(argv))
    return code, out.getvalue(), err.getvalue()


def expect_cli_error(*argv: str) -> str:
    """Exit 2 and problem lines on stderr (``normsim: `` first, except for ``validate``'s own list)."""
    code, _, err = run_cli(*argv)
    assert code == 2, (code, err)
    err = err.rsplit("\r", 1)[-1]  # after the progress bar's last redraw
    assert err.startswith("normsim: ") or argv[0] == "validate", err
    assert "Traceback" not in err
    lines = err.removeprefix("normsim: ").splitlines()
    assert lines and all(_LINE.match(line) for line in lines), err
    return err


# --- CEL expressions from a small grammar over each world's vocabulary ----------------------

_CMP = ("==", "!=", "<", "<=", ">", ">=")


def _int_atoms(static: bool, world: str, bound: bool = True) -> list[str]:
    atoms = ["robot.x", "robot.y"] + (["self.x", "self.y", "self.index"] if bound else [])
    if not static:
        atoms += ["t"]
        if world == "marathon":
            atoms += ["runner.lane"]
    return atoms


def _bool_atoms(static: bool, world: str) -> list[str]:
    atoms = ["robot.at_goal", "true", "false"]
    if not static:
        atoms += (["self.wants", "self.served"] if world == "cocktail_party" else
                  ["self.needs_help", "self.passing_by", "self.runner_here", "self.runner_left", "self.served",
                   "runner.on_break"])
    return atoms


def _double_atoms(static: bool, world: str, bound: bool = True) -> list[str]:
    if static:
        return ["double(robot.x)"] + (["double(robot.y - self.y)"] if bound else [])
    return ["self.distance", "double(t)"] + (["runner.x", "runner.y"] if world == "marathon" else [])


@st.composite
def int_expr(draw, static: bool, world: str, bound: bool = True) -> str:
    atoms = _int_atoms(static, world, bound)
    left = draw(st.sampled_from(atoms))
    if draw(st.booleans()):
        op = draw(st.sampled_from(["+", "-"]))
        left = f"{left} {op} {draw(st.one_of(st.sampled_from(atoms), st.integers(0, 9).map(str)))}"
    return left


@st.composite
def comparison(draw, static: bool, world: str, bound: bool = True) -> str:
    if draw(st.integers(0, 3)) == 0:
        a = draw(st.sampled_from(_double_atoms(static, world, bound)))
        b = f"{draw(st.integers(0, 20))}.{draw(st.integers(0, 9))}"
    else:
        a = draw(int_expr(static, world, bound))
        b = draw(st.one_of(int_expr(static, world, bound), st.integers(-2, 15).map(str)))
    return f"{a} {draw(st.sampled_from(_CMP))} {b}"


def bool_expr(static: bool, world: str, bound: bool = True) -> st.SearchStrategy[str]:
    """``bound``: ``self`` is bound (the expression belongs to a ``for_each``)."""
    leaf = st.one_of(st.sampled_from(_bool_atoms(static, world)), comparison(static, world, bound))
    return st.recursive(
        leaf,
        lambda inner: st.one_of(
            inner.map(lambda e: f"!({e})"),
            st.tuples(inner, st.sampled_from(["&&", "||"]), inner).map(lambda t: f"({t[0]}) {t[1]} ({t[2]})"),
        ),
        max_leaves=4,
    )


@st.composite
def target_expr(draw, world: str, bound: bool = True) -> str:
    """A static expression giving a bool or a number in [0, 1] on every cell."""
    cond = draw(bool_expr(True, world, bound))
    kind = draw(st.integers(0, 2))
    if kind == 0:
        return cond
    low = draw(st.sampled_from(["0.0", "0.25", "0.5"]))
    high = draw(st.sampled_from(["1.0", "0.75"]))
    return f"({cond}) ? {high} : {low}"


# --- valid norm and scenario files -----------------------------------------------------------

_KINDS = {"cocktail_party": "guest", "marathon": "supply_location"}
_MODALITIES = ("obligation", "prohibition", "permission", "O", "F", "P")
_TEXT = st.text(alphabet=st.characters(blacklist_categories=("Cs", "Cc")), min_size=1, max_size=30).filter(str.strip)
_IDS = st.from_regex(r"\A[a-z][a-z0-9_]{0,12}\Z")


@st.composite
def norm_data(draw, world: str, norm_id: str) -> dict[str, Any]:
    norm: dict[str, Any] = {
        "id": norm_id,
        "description": draw(_TEXT),
        "modality": draw(st.sampled_from(_MODALITIES)),
        "for_each": _KINDS[world],
    }
    if draw(st.booleans()):
        norm["applies"] = draw(st.one_of(st.just("true"), bool_expr(True, world)))
    norm["target"] = draw(target_expr(world))
    norm["activation"] = draw(bool_expr(False, world))
    norm["deactivation"] = draw(bool_expr(False, world))
    sanction = draw(st.one_of(st.integers(0, 20), st.floats(0, 1e3, allow_nan=False, allow_infinity=False)))
    norm["sanction"] = sanction
    norm["authority"] = draw(_TEXT)
    norm["priority"] = draw(st.integers(1, 5))
    keys = list(norm)
    return {k: norm[k] for k in draw(st.permutations(keys))}  # key order does not matter


@st.composite
def norms_file(draw, world: str) -> dict[str, Any]:
    """1-4 norms: the shipped ones (perhaps re-weighted) and random ones."""
    shipped = yaml.safe_load((ROOT / "norms" / f"{world}.yaml").read_text())["norms"]
    n = draw(st.integers(1, 4))
    ids = draw(st.lists(_IDS, min_size=n, max_size=n, unique=True))
    norms = []
    for norm_id in ids:
        if draw(st.integers(0, 2)) == 0:
            norm = dict(draw(st.sampled_from(shipped)), id=norm_id)
            norm["modality"] = draw(st.sampled_from(_MODALITIES))
            norm["sanction"] = draw(st.floats(0, 50, allow_nan=False))
            norm["priority"] = draw(st.integers(1, 5))
        else:
            norm = draw(norm_data(world, norm_id))
        norms.append(norm)
    return {"norms": norms}


def _cells(width: int, height: int) -> st.SearchStrategy[list[int]]:
    return st.tuples(st.integers(0, width - 1), st.integers(0, height - 1)).map(list)


@st.composite
def feature_data(draw, world: str, name: str, kind: str) -> dict[str, Any]:
    bound = draw(st.booleans())
    feature = {"name": name, "value": draw(target_expr(world, bound))}
    if bound:
        feature["for_each"] = kind
    return feature


def _unique_cells(width: int, height: int, low_y: int = 0, max_size: int = 6) -> st.SearchStrategy[list[list[int]]]:
    cells = st.tuples(st.integers(0, width - 1), st.integers(low_y, height - 1)).map(list)
    return st.lists(cells, min_size=1, max_size=max_size, unique_by=tuple)


@st.composite
def party_scenario(draw) -> dict[str, Any]:
    data = yaml.safe_load((ROOT / "scenarios" / "cocktail_party.yaml").read_text())
    width, height = draw(st.integers(3, 12)), draw(st.integers(3, 12))
    data["grid"] = {"width": width, "height": height}
    moves = draw(st.lists(st.sampled_from(["right", "left", "up", "down"]), unique=True))
    data["actions"] = draw(st.permutations(moves + ["stay"]))
    data["robot"]["start"] = draw(_cells(width, height))
    data["domain"] = {
        "goal": draw(st.lists(_cells(width, height), min_size=1, max_size=2)),
        "reward": draw(st.one_of(st.floats(-5, 10, allow_nan=False), st.integers(0, 5),
                                 st.builds(lambda w: {"at_goal": w}, st.floats(0, 5)))),
    }
    if draw(st.booleans()):
        data["domain"]["terminal"] = draw(st.booleans())
    cells = draw(_unique_cells(width, height))
    guest = data["entities"]["guest"]
    guest["cells"] = cells
    guest.pop("beyond_listed")  # N <= listed cells: no placement needed
    data["objects"] = draw(st.integers(1, len(cells)))
    data["params"] = {"want_start_per_guest": draw(st.integers(0, 10)), "want_duration": draw(st.integers(1, 50))}
    return data


@st.composite
def marathon_scenario(draw) -> dict[str, Any]:
    data = yaml.safe_load((ROOT / "scenarios" / "marathon.yaml").read_text())
    width, height = draw(st.integers(2, 4)), draw(st.integers(8, 40))
    data["grid"] = {"width": width, "height": height}
    data["actions"] = draw(st.permutations(["lane_up", "lane_down", "forward", "stay"]))
    data["robot"]["start"] = [draw(st.integers(0, width - 1)), 0]
    lanes = draw(st.lists(st.integers(0, width - 1), min_size=1, max_size=width, unique=True))
    data["domain"]["goal"] = [[lane, height - 1] for lane in lanes]
    if draw(st.booleans()):
        data["domain"]["reward"] = {"at_goal": draw(st.floats(0, 5)), "progress": draw(st.floats(0, 5))}
    else:
        data["domain"]["reward"] = draw(st.floats(0, 5))
    locations = draw(_unique_cells(width, height, low_y=1))
    data["entities"]["supply_location"]["cells"] = locations
    data["objects"] = draw(st.integers(1, len(locations)))
    data["entities"]["runner"]["cells"] = [[draw(st.integers(0, width - 1)), draw(st.integers(0, height - 1))]]
    params = data["params"]
    params.update(speed=draw(st.floats(0.3, 2.5)), busy_speed=draw(st.floats(0.3, 2.5)), break_probability=draw(st.floats(0, 1)),
                  break_duration=draw(st.integers(1, 6)), announce_break=draw(st.floats(0, 6)),
                  announce_pass_by=draw(st.floats(0, 6)), lane_change_probability=draw(st.floats(0, 1)),
                  approach_distance=draw(st.floats(0, 3)))
    for feature in data["reward_features"]:
        if feature["name"] == "progress":
            feature["value"] = f"double(robot.y) / {float(height - 1)}"
    return data


@st.composite
def scenario_pair(draw) -> tuple[str, dict[str, Any], dict[str, Any]]:
    """(world, scenario data, norm file data): a valid pair."""
    world = draw(st.sampled_from(SHIPPED))
    scenario = draw(party_scenario() if world == "cocktail_party" else marathon_scenario())
    extra = draw(st.lists(st.sampled_from(["f1", "f2", "f3"]), unique=True, max_size=2))
    scenario["reward_features"] += [draw(feature_data(world, name, _KINDS[world])) for name in extra]
    scenario["gamma"] = draw(st.floats(0.5, 0.99))
    scenario["beta"] = draw(st.floats(0.5, 20))
    scenario["expert_beta"] = draw(st.floats(0.5, 30))
    scenario["horizon"] = draw(st.integers(1, 60))
    scenario["demonstrations"] = {"train": draw(st.integers(1, 500)), "test": draw(st.integers(1, 500))}
    scenario["norms"] = f"../norms/{world}.yaml"
    scenario.pop("metrics")  # they name the shipped norms, which a random norm file may lack
    return world, scenario, draw(norms_file(world))


def write_pair(folder: Path, world: str, scenario: Any, norms: Any) -> tuple[Path, Path]:
    """Write a scenario/norm pair (data are dumped; text is written as is) into ``folder``."""
    (folder / "scenarios").mkdir(parents=True, exist_ok=True)
    (folder / "norms").mkdir(parents=True, exist_ok=True)
    paths = folder / "scenarios" / f"{world}.yaml", folder / "norms" / f"{world}.yaml"
    for path, content in zip(paths, (scenario, norms)):
        if isinstance(content, bytes):
            path.write_bytes(content)
        else:
            path.write_text(content if isinstance(content, str) else yaml.safe_dump(content, sort_keys=False, allow_unicode=True),
                            encoding="utf-8")
    return paths


def check_env(world) -> None:
    """PettingZoo's parallel API test, then one episode with every observation inside its space."""
    env = make_env(world)
    with contextlib.redirect_stdout(io.StringIO()), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        parallel_api_test(env, num_cycles=3)
    observations, _ = env.reset(seed=1)
    rng = np.random.default_rng(1)
    humans = {agent: scripted_policy(env, agent) for agent in env.possible_agents[1:]}
    robot = RandomPolicy()
    robot.reset(env, ROBOT, rng)
    for agent, policy in humans.items():
        policy.reset(env, agent, rng)
    steps = 0
    while env.agents:
        for agent in env.agents:
            assert env.observation_space(agent).contains(observations[agent]), (agent, observations[agent])
        actions = {ROBOT: robot.act(observations[ROBOT]), **{a: humans[a].act(observations[a]) for a in env.agents[1:]}}
        observations, rewards, *_ = env.step(actions)
        assert all(np.isfinite(r) for r in rewards.values())
        steps += 1
        assert steps <= world.scenario.horizon


# --- (a) valid norm and scenario files ----------------------------------------------------------


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("fuzz")


def _fresh(folder: Path) -> Path:
    shutil.rmtree(folder, ignore_errors=True)
    folder.mkdir(parents=True)
    return folder


def _valid_norm_file(data, folder: Path) -> None:
    world = data.draw(st.sampled_from(SHIPPED))
    norms = data.draw(norms_file(world))
    _, norms_path = write_pair(_fresh(folder / "norms_only"), world, "unused: 1\n", norms)
    norm_set = normsim.load_norms(str(norms_path))
    assert norm_set.ids == tuple(n["id"] for n in norms["norms"])
    for norm, written in zip(norm_set.norms, norms["norms"]):
        assert norm.modality in ("obligation", "prohibition", "permission")
        assert norm.sanction == written["sanction"] and norm.priority == written["priority"]
    summaries, problems = validate_paths([str(norms_path)])
    assert problems == [] and len(summaries) == 1
    _, problems = validate_paths([str(norms_path)], scenario=world)  # names, types and every cell: may find faults
    for line in problems:
        assert _LINE.match(line), line


def _valid_pair(data, folder: Path) -> None:
    world, scenario, norms = data.draw(scenario_pair())
    scenario_path, norms_path = write_pair(_fresh(folder / "pair"), world, scenario, norms)
    summaries, problems = validate_paths([str(scenario_path), str(norms_path)])
    assert problems == [], problems
    assert len(summaries) == 2
    loaded = load_scenario(str(scenario_path))
    assert loaded.objects == scenario["objects"] and len(loaded.load_norms().norms) == len(norms["norms"])
    built = make_world(loaded)
    assert built.kinds[_KINDS[world]].count == scenario["objects"]
    assert np.isfinite(built.expert_rewards).all()
    check_env(built)
    if data.draw(st.booleans(), label="expert episode"):
        result = rollout(built, episodes=1, seed=data.draw(st.integers(0, 2**31)))
        assert len(result.lengths) == 1 and 1 <= result.lengths[0] <= scenario["horizon"]


@fuzz(30)
@given(data=st.data())
def test_valid_norm_files_load(data, fuzz_dir):
    _valid_norm_file(data, fuzz_dir)


@fuzz(15)
@given(data=st.data())
def test_valid_scenarios_build_pettingzoo_envs(data, fuzz_dir):
    _valid_pair(data, fuzz_dir)


@pytest.mark.slow
@slow_fuzz
@given(data=st.data())
def test_valid_norm_files_load_slow(data, fuzz_dir):
    _valid_norm_file(data, fuzz_dir)


@pytest.mark.slow
@slow_fuzz
@given(data=st.data())
def test_valid_scenarios_build_pettingzoo_envs_slow(data, fuzz_dir):
    _valid_pair(data, fuzz_dir)


# --- (b) corrupted YAML ----------------------------------------------------------------------

_YAML_CHARS = ":-[]{}!&*#'\"|>?,.%@`\\ \t0123456789aZ_\u00e9"
_WRONG_VALUES = [None, True, False, -1, 0, 1, 2.5, -0.0, "", "text", "1e3", [], {}, [1, 2], [[1, 2]], {"a": 1},
                 {"x": [1]}, ".inf", float("inf"), float("nan"), "!self.wants", "robot.x ==", "2020-01-01"]
_TAGS = ["!!python/object/apply:os.system ['true']", "!!python/name:os.system", "!custom", "!!binary aGk=",
         "!!set {a}", "!!omap [a: 1]", "!!timestamp 2001-12-14", "!!int", "!!str", "!!float 1", "!<tag:x> 1"]


def _paths(node: Any, path: tuple = ()) -> list[tuple]:
    found = [path]
    if isinstance(node, dict):
        for key, value in node.items():
            found += _paths(value, path + (key,))
    elif isinstance(node, list):
        for index, value in enumerate(node):
            found += _paths(value, path + (index,))
    return found


def _get(node: Any, path: tuple) -> Any:
    for part in path:
        node = node[part]
    return node


def mutate_data(data, node: Any) -> Any:
    """A structural corruption of parsed YAML: a wrong value, a deleted or unknown key."""
    paths = _paths(node)
    for _ in range(data.draw(st.integers(1, 3), label="structural edits")):
        path = data.draw(st.sampled_from(paths), label="path")
        if not path:
            continue
        parent, last = _get(node, path[:-1]), path[-1]
        op = data.draw(st.sampled_from(["replace", "delete", "unknown key", "wrap"]), label="op")
        if op == "replace":
            parent[last] = data.draw(st.sampled_from(_WRONG_VALUES), label="value")
        elif op == "delete":
            del parent[last]
        elif op == "unknown key" and isinstance(parent, dict):
            parent[data.draw(st.sampled_from(["bogus", "Id", "sanctoin", "for each", 3, None, True]), label="key")] = 1
        elif op == "wrap":
            parent[last] = [parent[last]] if data.draw(st.booleans()) else {"value": parent[last]}
        paths = _paths(node)
    return node


def mutate_text(data, text: str) -> str | bytes:
    """Line and character edits, bad tags, truncation, bad bytes."""
    lines = text.split("\n")
    for _ in range(data.draw(st.integers(1, 4), label="text edits")):
        op = data.draw(st.sampled_from([
            "delete line", "duplicate line", "swap lines", "move line", "indent", "dedent",
            "delete char", "insert char", "replace char", "swap chars", "truncate", "tag", "value type",
        ]), label="op")
        lines = lines or [""]  # an earlier edit may have emptied the text
        i = data.draw(st.integers(0, len(lines) - 1), label="line")
        line = lines[i]
        if op == "delete line" and lines:
            del lines[i]
        elif op == "duplicate line":
            lines.insert(i, line)
        elif op in ("swap lines", "move line") and lines:
            j = data.draw(st.integers(0, len(lines) - 1), label="other line")
            if op == "swap lines":
                lines[i], lines[j] = lines[j], lines[i]
            else:
                lines.insert(j, lines.pop(i))
        elif op == "indent":
            lines[i] = "  " + line
        elif op == "dedent":
            lines[i] = line[2:] if line.startswith("  ") else line.lstrip()
        elif op in ("delete char", "insert char", "replace char", "swap chars") and line:
            k = data.draw(st.integers(0, len(line) - 1), label="col")
            c = data.draw(st.sampled_from(_YAML_CHARS), label="char")
            if op == "delete char":
                lines[i] = line[:k] + line[k + 1 :]
            elif op == "insert char":
                lines[i] = line[:k] + c + line[k:]
            elif op == "replace char":
                lines[i] = line[:k] + c + line[k + 1 :]
            else:
                j = data.draw(st.integers(0, len(line) - 1), label="other col")
                chars = list(line)
                chars[k], chars[j] = chars[j], chars[k]
                lines[i] = "".join(chars)
        elif op == "truncate":
            joined = "\n".join(lines)
            lines = joined[: data.draw(st.integers(0, len(joined)), label="length")].split("\n")
        elif op in ("tag", "value type") and ":" in line:
            key, _, value = line.partition(":")
            new = data.draw(st.sampled_from(_TAGS), label="tag") + " " + value.strip() if op == "tag" else \
                data.draw(st.sampled_from(["[1, 2]", "{a: 1}", "null", "-1", "0", "1e999", "'x'", "true", "*nope",
                                           "&a 3", "2020-01-01", ".nan", "[[", "}", "|", ">-", "0x1F", "~"]), label="value")
            lines[i] = f"{key}: {new}"
    text = "\n".join(lines)
    if data.draw(st.integers(0, 9), label="bytes?") == 0:
        raw = text.encode("utf-8")
        k = data.draw(st.integers(0, len(raw)), label="byte offset")
        junk = data.draw(st.sampled_from([b"\xff", b"\x00", b"\xef\xbb\xbf", b"\xc3", b"\x80\x80", b"\r", b"\x1b"]), label="junk")
        return raw[:k] + junk + raw[k:]
    return text


_OVERRIDE_VALUES = ["1", "2", "-1", "0", "[1, 2]", "[[0, 0]]", "{a: 1}", "x", "", "null", "!!python/name:os.system",
                    "[[", "0.5", "1e9", ".nan", "true", "!!int x", "robot.x == 1"]


@st.composite
def override_sets(draw, world: str) -> dict[str, Any]:
    """``--set`` overrides: dotted keys of the shipped scenario (or wrong ones), values as typed on a command line."""
    shipped = yaml.safe_load((ROOT / "scenarios" / f"{world}.yaml").read_text())
    keys = [".".join(map(str, path)) for path in _paths(shipped) if path] + ["bogus", "grid.depth", "entities.guest.cells.99"]
    overrides: dict[str, Any] = {}
    for _ in range(draw(st.integers(0, 2))):
        overrides[draw(st.sampled_from(keys))] = draw(st.sampled_from(_OVERRIDE_VALUES))
    objects = draw(st.sampled_from([None, 1, 3]))
    if objects is not None:
        overrides["objects"] = objects
    return overrides


def _corrupt(data, world: str, which: str) -> tuple[str | bytes, str | bytes]:
    """The shipped pair of ``world`` with ``which`` (scenario or norms) corrupted."""
    texts = {"scenario": (ROOT / "scenarios" / f"{world}.yaml").read_text(),
             "norms": (ROOT / "norms" / f"{world}.yaml").read_text()}
    if data.draw(st.integers(0, 3), label="structural?") == 0:
        parsed = yaml.safe_load(texts[which])
        texts[which] = yaml.safe_dump(mutate_data(data, parsed), sort_keys=False)
    else:
        texts[which] = mutate_text(data, texts[which])
    return texts["scenario"], texts["norms"]


def _corrupt_yaml(data, folder: Path) -> None:
    world = data.draw(st.sampled_from(SHIPPED), label="world")
    which = data.draw(st.sampled_from(["scenario", "norms"]), label="file")
    scenario_text, norms_text = _corrupt(data, world, which)
    scenario_path, norms_path = write_pair(_fresh(folder / "corrupt"), world, scenario_text, norms_text)
    overrides = data.draw(override_sets(world), label="overrides")
    loaded = expect_normsim_error(lambda: load_scenario(str(scenario_path), overrides))
    if which == "norms":
        expect_normsim_error(lambda: normsim.load_norms(str(norms_path)))
    summaries, problems = validate_paths([str(scenario_path), str(norms_path)])
    for line in problems:
        assert _LINE.match(line), line
    if isinstance(loaded, NormsimError):
        assert problems or overrides, "validate passed a file that load_scenario refused"
        return
    built = expect_normsim_error(lambda: make_world(loaded))
    if isinstance(built, NormsimError):
        return
    # A corruption that still loads must run: one short episode with a random robot (cheap), and
    # sometimes with the expert (which plans: only on grids of a sane size).
    expect_normsim_error(lambda: rollout(built, RandomPolicy(), episodes=1, seed=0))
    if built.mdp.n_states * len(built.rewards) <= 5000 and data.draw(st.integers(0, 3), label="expert?") == 0:
        expect_normsim_error(lambda: rollout(built, episodes=1, seed=0))


@fuzz(60)
@given(data=st.data())
def test_corrupted_yaml_gives_normsim_errors(data, fuzz_dir):
    _corrupt_yaml(data, fuzz_dir)


@pytest.mark.slow
@slow_fuzz
@given(data=st.data())
def test_corrupted_yaml_gives_normsim_errors_slow(data, fuzz_dir):
    _corrupt_yaml(data, fuzz_dir)


# --- demonstrations ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def small(tmp_path_factory):
    """The small party: its world, a few expert demonstrations, a saved file and a trained model folder."""
    folder = tmp_path_factory.mktemp("small")
    path = write_small_party(folder)
    world = make_world(str(path))
    demos = rollout(world, episodes=6, seed=0, record=True).demos
    demos_file = save_demonstrations(demos, folder / "demos.npz")
    model = folder / "model"
    train(world, demos, model, TrainConfig(iterations=2, checkpoint_every=1, pictures=False, progress=False))
    return Small(folder=folder, scenario=path, world=world, demos=demos, demos_file=demos_file, model=model)


class Small(dict):
    """The small party's pieces; a short repr keeps hypothesis' failure reports readable."""

    def __init__(self, **parts: Any) -> None:
        super().__init__(parts)

    def __repr__(self) -> str:
        return f"Small({self['folder']})"


@st.composite
def demonstrations(draw, n_states: int, n_actions: int, context_size: int, valid: np.ndarray | None = None) -> Demonstrations:
    lengths = draw(st.lists(st.integers(0, 6), min_size=0, max_size=5))
    steps = int(sum(lengths))
    states = np.array(draw(st.lists(st.integers(0, n_states - 1), min_size=steps, max_size=steps)), np.int64)
    if valid is None:
        actions = np.array(draw(st.lists(st.integers(0, n_actions - 1), min_size=steps, max_size=steps)), np.int64)
    else:
        actions = np.array([draw(st.sampled_from(np.flatnonzero(valid[s]).tolist())) for s in states], np.int64)
    contexts = np.array(draw(st.lists(st.lists(st.sampled_from([0.0, 1.0, 0.5]), min_size=context_size, max_size=context_size),
                                      min_size=steps, max_size=steps)), np.float32).reshape(steps, context_size)
    outcomes = {}
    if draw(st.booleans()):
        outcomes["periods"] = np.array(draw(st.lists(st.booleans(), min_size=len(lengths), max_size=len(lengths))), bool).reshape(-1, 1)
    return Demonstrations(np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64), states, contexts, actions, outcomes,
                          # (YAML text has no control characters: numpy would drop a trailing NUL)
                          scenario=draw(st.text(st.characters(blacklist_categories=("Cs", "Cc")), max_size=20)),
                          seed=draw(st.integers(0, 2**62)))


def _valid_demos(data, small) -> None:
    world = small["world"]
    demos = data.draw(demonstrations(world.mdp.n_states, world.mdp.n_actions, world.context_size, world.mdp.valid))
    path = save_demonstrations(demos, small["folder"] / "valid_demos" / "d.npz")
    loaded = load_demonstrations(path)
    for key in ("offsets", "states", "contexts", "actions"):
        assert np.array_equal(getattr(loaded, key), getattr(demos, key)) and getattr(loaded, key).dtype == getattr(demos, key).dtype
    assert loaded.scenario == demos.scenario and loaded.seed == demos.seed
    assert loaded.outcomes.keys() == demos.outcomes.keys()
    if demos.n_steps:
        check_demonstrations(loaded, world)
        assert loaded.episodes(np.arange(loaded.n_episodes)).n_steps == loaded.n_steps
    else:
        with pytest.raises(DemonstrationsError):
            check_demonstrations(loaded, world)


_DTYPES = [np.int8, np.int32, np.int64, np.uint8, np.uint64, np.float16, np.float32, np.float64, np.bool_, "U4", "S4", np.complex64]


def mutate_arrays(data, arrays: dict[str, np.ndarray]) -> dict[str, Any]:
    arrays = dict(arrays)
    for _ in range(data.draw(st.integers(1, 3), label="array edits")):
        key = data.draw(st.sampled_from(sorted(arrays) + ["outcome.extra"]), label="key")
        value = arrays.get(key, np.zeros((2, 1)))
        op = data.draw(st.sampled_from(["drop", "retype", "reshape", "truncate", "extend", "poke", "scalar", "replace"]), label="op")
        if op == "drop":
            arrays.pop(key, None)
            continue
        try:
            if op == "retype":
                value = value.astype(data.draw(st.sampled_from(_DTYPES), label="dtype"))
            elif op == "reshape":
                value = data.draw(st.sampled_from([value.reshape(-1), value[None], value.reshape(*value.shape, 1),
                                                   value.T, np.zeros((0,) + value.shape[1:], value.dtype)]), label="shape")
            elif op == "truncate" and value.ndim:
                value = value[: data.draw(st.integers(0, max(len(value) - 1, 0)), label="length")]
            elif op == "extend" and value.ndim:
                value = np.concatenate([value, value[:1]])
            elif op == "poke" and value.size:
                value = value.copy()
                flat = value.reshape(-1)
                i = data.draw(st.integers(0, flat.size - 1), label="index")
                new = data.draw(st.sampled_from([-1, 10**6, 2**40, -(2**62), np.nan, np.inf, 0, 3]), label="new value")
                with np.errstate(all="ignore"), warnings.catch_warnings():
                    warnings.simplefilter("ignore")
                    flat[i] = new
            elif op == "scalar":
                value = np.array(data.draw(st.sampled_from([0, 1, 2, -1, 1.0, "1", "normsim.demonstrations", b"x", True]), label="scalar"))
            elif op == "replace":
                value = data.draw(st.sampled_from([
                    np.array(FORMAT_VERSION + 1), np.array(0), np.array([FORMAT_VERSION]), np.array("normsim.demos"),
                    np.array([FORMAT]), np.zeros((3, 0)), np.arange(5), np.array([0, 5, 3]), np.array([[0, 1]]),
                    np.array([object()], dtype=object),
                ]), label="replacement")
        except (ValueError, TypeError, OverflowError):
            continue  # an edit numpy itself refuses: leave the array be
        arrays[key] = value
    return arrays


def mutate_bytes(data, raw: bytes) -> bytes:
    op = data.draw(st.sampled_from(["truncate", "flip", "delete", "append", "garbage", "empty", "header"]), label="byte op")
    if op == "truncate":
        return raw[: data.draw(st.integers(0, len(raw) - 1), label="length")]
    if op == "flip" and raw:
        i = data.draw(st.integers(0, len(raw) - 1), label="offset")
        return raw[:i] + bytes([raw[i] ^ data.draw(st.integers(1, 255), label="mask")]) + raw[i + 1 :]
    if op == "delete" and raw:
        i = data.draw(st.integers(0, len(raw) - 1), label="offset")
        return raw[:i] + raw[i + data.draw(st.integers(1, 64), label="count") :]
    if op == "append":
        return raw + data.draw(st.binary(min_size=1, max_size=64), label="tail")
    if op == "garbage":
        return data.draw(st.binary(max_size=256), label="garbage")
    if op == "header":
        return data.draw(st.sampled_from([b"\x93NUMPY\x01\x00v\x00{'descr': '<i8', 'fortran_order': False, 'shape': (3,), }",
                                          b"PK\x03\x04", b"PK\x05\x06" + bytes(18), b"\x80\x04K\x01.", b"{}"]), label="header")
    return b""


def write_npz(path: Path, arrays: dict[str, Any], data) -> None:
    """np.savez (compressed or not); a member may be written as raw bytes instead of a .npy."""
    path.parent.mkdir(parents=True, exist_ok=True)
    save = np.savez_compressed if data.draw(st.booleans(), label="compressed") else np.savez
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        save(path, **arrays)
    if arrays and data.draw(st.integers(0, 5), label="raw member?") == 0:
        victim = data.draw(st.sampled_from(sorted(arrays)), label="raw member")
        with zipfile.ZipFile(path) as old:
            members = {name: old.read(name) for name in old.namelist()}
        members[f"{victim}.npy"] = data.draw(st.binary(max_size=40), label="raw bytes")
        with zipfile.ZipFile(path, "w") as new:
            for name, content in members.items():
                new.writestr(name, content)


def _corrupt_demos(data, small) -> None:
    path = small["folder"] / "corrupt_demos" / "d.npz"
    shutil.rmtree(path.parent, ignore_errors=True)
    path.parent.mkdir(parents=True)
    with np.load(small["demos_file"]) as archive:
        arrays = {key: archive[key] for key in archive.files}
    kind = data.draw(st.sampled_from(["arrays", "arrays", "bytes", "missing", "folder"]), label="corruption")
    if kind == "arrays":
        write_npz(path, mutate_arrays(data, arrays), data)
    elif kind == "bytes":
        path.write_bytes(mutate_bytes(data, small["demos_file"].read_bytes()))
    elif kind == "folder":
        path.mkdir()
    loaded = expect_normsim_error(lambda: load_demonstrations(path))
    if isinstance(loaded, NormsimError):
        assert isinstance(loaded, DemonstrationsError) and loaded.file == str(path)
        return
    assert isinstance(loaded, Demonstrations)
    checked = expect_normsim_error(lambda: check_demonstrations(loaded, small["world"], str(path)))
    if isinstance(checked, NormsimError):
        return
    from normsim.training import build_learner

    learner = build_learner(small["world"], "cnirl", 0, {})
    learner.setup(loaded)  # what passes the checks is fit to learn from


@fuzz(20)
@given(data=st.data())
def test_valid_demonstrations_round_trip(data, small):
    _valid_demos(data, small)


@fuzz(80)
@given(data=st.data())
def test_corrupted_demonstrations_give_normsim_errors(data, small):
    _corrupt_demos(data, small)


@pytest.mark.slow
@slow_fuzz
@given(data=st.data())
def test_valid_demonstrations_round_trip_slow(data, small):
    _valid_demos(data, small)


@pytest.mark.slow
@slow_fuzz
@given(data=st.data())
def test_corrupted_demonstrations_give_normsim_errors_slow(data, small):
    _corrupt_demos(data, small)


# --- checkpoints and model folders ----------------------------------------------------------


# Entries whose shape and type only the learner knows: CNIRL.load_state_dict does not check them, and a
# misshapen one fails at the next train_step (reported to the learners' owner; see the xfail test below).
# Here they are only poisoned (NaN, inf) or dropped whole (down to one parameter's optimiser state).
_LEARNER_CHECKED = ("optimizer", "warm_start", "input_mean", "input_std")


def mutate_state(data, state: dict) -> dict:
    """A checkpoint that torch still loads, with an entry dropped, re-typed, reshaped or poisoned."""
    paths = [p for p in _paths(state) if p]
    for _ in range(data.draw(st.integers(1, 2), label="state edits")):
        path = data.draw(st.sampled_from(paths), label="entry")
        parent, last = _get(state, path[:-1]), path[-1]
        value = parent[last]
        if path[0] in _LEARNER_CHECKED:
            ops = ["drop", "poison"] if len(path) <= 3 else ["poison"]
        else:
            ops = ["drop", "replace", "reshape", "poison", "retype"]
        op = data.draw(st.sampled_from(ops), label="op")
        if op == "drop":
            del parent[last]
        elif op == "replace":
            parent[last] = data.draw(st.sampled_from([None, 0, -1, "x", 1.5, [], {}, torch.zeros(2), torch.tensor(3)]), label="value")
        elif op == "reshape" and isinstance(value, torch.Tensor):
            parent[last] = value.reshape(-1)[:-1] if value.numel() > 1 else value.reshape(1, 1, -1)
        elif op == "poison" and isinstance(value, torch.Tensor) and value.is_floating_point() and value.numel():
            value = value.clone()
            value.view(-1)[data.draw(st.integers(0, value.numel() - 1), label="index")] = data.draw(
                st.sampled_from([float("nan"), float("inf"), -float("inf")]), label="poison")
            parent[last] = value
        elif op == "retype" and isinstance(value, torch.Tensor):
            parent[last] = value.to(data.draw(st.sampled_from([torch.float32, torch.int64, torch.bool, torch.float16]), label="dtype"))
        paths = [p for p in _paths(state) if p]
    return state


_INFO_VALUES = [None, 0, 1, 2, -1, "1", "cnirl", "nope", [], {}, [1], {"a": 1}, 1.5, True, {"lr_theta": "fast"},
                {"hidden": "abc"}, {"dtype": "float16"}, {"bogus": 1}, {"vi_max_iter": -3}, {"l2": [1]}]


def _corrupt_model(data, small) -> None:
    folder = small["folder"] / "corrupt_model"
    shutil.rmtree(folder, ignore_errors=True)
    shutil.copytree(small["model"], folder)
    target = data.draw(st.sampled_from(["checkpoint bytes", "checkpoint state", "model.json text", "model.json data",
                                        "metrics.jsonl", "missing"]), label="corruption")
    checkpoint, info_file, metrics = folder / "checkpoint.pt", folder / "model.json", folder / "metrics.jsonl"
    if target == "checkpoint bytes":
        checkpoint.write_bytes(mutate_bytes(data, checkpoint.read_bytes()))
    elif target == "checkpoint state":
        torch.save(mutate_state(data, torch.load(checkpoint, weights_only=True)), checkpoint)
    elif target == "model.json text":
        text = mutate_text(data, info_file.read_text())
        info_file.write_bytes(text if isinstance(text, bytes) else text.encode())
    elif target == "model.json data":
        info = json.loads(info_file.read_text())
        for _ in range(data.draw(st.integers(1, 2), label="edits")):
            key = data.draw(st.sampled_from(["format", "learner", "seed", "hyperparameters", "scenario"]), label="key")
            if data.draw(st.booleans(), label="delete?"):
                info.pop(key, None)
            else:
                info[key] = data.draw(st.sampled_from(_INFO_VALUES), label="value")
        if data.draw(st.integers(0, 4), label="not a mapping?") == 0:
            info = data.draw(st.sampled_from([[info], 5, "text", None]), label="top level")
        info_file.write_text(json.dumps(info))
    elif target == "metrics.jsonl":
        text = mutate_text(data, metrics.read_text())
        metrics.write_bytes(text if isinstance(text, bytes) else text.encode())
    else:
        data.draw(st.sampled_from([checkpoint, info_file]), label="deleted").unlink()
    world = small["world"]
    learner = expect_normsim_error(lambda: load_model(folder, world))
    if not isinstance(learner, NormsimError):
        demos = small["demos"]
        p = learner.action_probabilities(demos.states, demos.contexts)
        assert np.isfinite(p).all() and np.allclose(p.sum(1), 1.0)
    info = expect_normsim_error(lambda: read_model_info(folder))
    if isinstance(info, NormsimError):
        assert isinstance(info, CheckpointError)
    iterations = data.draw(st.integers(2, 3), label="iterations")
    config = TrainConfig(iterations=iterations, checkpoint_every=1, pictures=False, progress=False)
    resumed = expect_normsim_error(lambda: train(world, small["demos"], folder, config, resume=True))
    if not isinstance(resumed, NormsimError):
        assert resumed.iteration == iterations


@fuzz(40)
@given(data=st.data())
def test_corrupted_model_folders_give_normsim_errors(data, small):
    _corrupt_model(data, small)


@pytest.mark.slow
@slow_fuzz
@given(data=st.data())
def test_corrupted_model_folders_give_normsim_errors_slow(data, small):
    _corrupt_model(data, small)


# --- through the command line ------------------------------------------------------------------


def test_cli_reports_corrupted_files_without_tracebacks(small, tmp_path):
    scenario = str(small["scenario"])
    bad_yaml = tmp_path / "bad" / "scenarios" / "small_party.yaml"
    write_small_party(tmp_path / "bad", small["scenario"].read_text().replace("  start: [0, 0]", "  start: [0, 0"))
    expect_cli_error("validate", str(bad_yaml))
    expect_cli_error("demos", str(bad_yaml), "--episodes", "1", "--out", str(tmp_path / "d.npz"))
    unknown_action = tmp_path / "act"
    write_small_party(unknown_action, small["scenario"].read_text().replace("[right, left, up, down, stay]", "[right, jump, stay]"))
    err = expect_cli_error("rollout", str(unknown_action / "scenarios" / "small_party.yaml"), "--episodes", "1")
    assert "jump" in err
    truncated = tmp_path / "truncated.npz"
    truncated.write_bytes(small["demos_file"].read_bytes()[:100])
    expect_cli_error("train", scenario, "--demos", str(truncated), "--iterations", "1", "--out", str(tmp_path / "m1"))
    with np.load(small["demos_file"]) as archive:
        arrays = {key: archive[key] for key in archive.files}
    np.savez(tmp_path / "v2.npz", **{**arrays, "version": np.array(FORMAT_VERSION + 1)})
    assert "version" in expect_cli_error("train", scenario, "--demos", str(tmp_path / "v2.npz"), "--out", str(tmp_path / "m2"))
    model = tmp_path / "model"
    shutil.copytree(small["model"], model)
    (model / "checkpoint.pt").write_bytes((model / "checkpoint.pt").read_bytes()[:-200])
    expect_cli_error("evaluate", scenario, "--model", str(model), "--episodes", "1")
    expect_cli_error("rollout", scenario, "--policy", f"robot={model}", "--episodes", "1")
    expect_cli_error("train", scenario, "--demos", str(small["demos_file"]), "--out", str(model), "--iterations", "3", "--resume")
    (model / "model.json").write_text('{"format": 1, "learner": ["cnirl"], "seed": 0, "hyperparameters": {}}')
    expect_cli_error("evaluate", scenario, "--model", str(model), "--episodes", "1")
    (model / "model.json").write_bytes(b"\xff\xfe{}")
    expect_cli_error("evaluate", scenario, "--model", str(model), "--episodes", "1")
    for hp in ("dtype=float16", "hidden=abc", "bogus=1", "lr_theta=[1]"):
        expect_cli_error("train", scenario, "--demos", str(small["demos_file"]), "--out", str(tmp_path / "m3"),
                         "--iterations", "1", "--hp", hp)
    expect_cli_error("train", scenario, "--demos", str(small["demos_file"]), "--out", str(tmp_path / "m4"),
                     "--iterations", "2", "--checkpoint-every", "0")


@fuzz(10)
@given(data=st.data())
def test_cli_on_corrupted_yaml(data, fuzz_dir):
    """``normsim validate`` and ``normsim rollout`` on corrupted pairs: 0 or 2, never a traceback."""
    world = data.draw(st.sampled_from(SHIPPED), label="world")
    scenario_text, norms_text = _corrupt(data, world, data.draw(st.sampled_from(["scenario", "norms"]), label="file"))
    scenario_path, norms_path = write_pair(_fresh(fuzz_dir / "cli"), world, scenario_text, norms_text)
    code, _, err = run_cli("validate", str(scenario_path), str(norms_path))
    assert code in (0, 2) and "Traceback" not in err
    code, _, err = run_cli("rollout", str(scenario_path), "--episodes", "1", "--objects", "1", "--policy", "robot=random")
    assert code in (0, 2) and "Traceback" not in err
    if code == 2:
        assert err.startswith("normsim: ")
        assert all(_LINE.match(line) for line in err.removeprefix("normsim: ").splitlines()), err


# --- regressions found by the fuzzing ---------------------------------------------------------


def _party_text(**replace: str) -> str:
    text = (ROOT / "scenarios" / "cocktail_party.yaml").read_text()
    for old, new in replace.items():
        assert old in text
        text = text.replace(old, new)
    return text


def _write(folder: Path, scenario: str, world: str = "cocktail_party") -> Path:
    norms = (ROOT / "norms" / f"{world}.yaml").read_text()
    return write_pair(folder, world, scenario, norms)[0]


def test_regression_unknown_action_is_an_error_at_its_place(tmp_path):
    text = _party_text(**{"[right, left, up, down, stay]": "[right, left, jump, down, stay]"})
    path = _write(tmp_path, text)
    with pytest.raises(NormsimError) as caught:
        load_scenario(str(path))
    check_error(caught.value)
    line = text.splitlines().index("actions: [right, left, jump, down, stay]") + 1
    assert any(p.field == "actions[2]" and p.line == line and "jump" in p.message for p in caught.value.flatten()), str(caught.value)


def test_regression_a_cell_without_any_valid_action_is_an_error(tmp_path):
    # With only `right`, the right column (but the goal) is a dead end: no action is valid there.
    text = _party_text(**{"[right, left, up, down, stay]": "[right]"})
    path = _write(tmp_path, text)
    with pytest.raises(NormsimError) as caught:
        make_world(str(path))
    check_error(caught.value)
    assert caught.value.field == "actions" and "cell (14, 0) has no valid action" in caught.value.message
    assert caught.value.line == text.splitlines().index("actions: [right]") + 1


def test_regression_marathon_without_listed_locations(tmp_path):
    text = (ROOT / "scenarios" / "marathon.yaml").read_text()
    text = text.replace("cells: [[0, 9], [2, 16], [0, 23], [2, 30], [0, 37]]", "cells: []")
    path = _write(tmp_path, text, "marathon")
    with pytest.raises(NormsimError) as caught:
        make_world(str(path))
    check_error(caught.value)
    assert caught.value.field == "entities.supply_location.cells"


def test_regression_marathon_runner_start_outside_the_grid(tmp_path):
    text = (ROOT / "scenarios" / "marathon.yaml").read_text().replace("cells: [[1, 2]]", "cells: [[7, 2]]")
    path = _write(tmp_path, text, "marathon")
    with pytest.raises(NormsimError) as caught:
        make_world(str(path))
    check_error(caught.value)
    assert caught.value.flatten()[0].field == "entities.runner.cells[0]"


def test_regression_zero_episodes_score_as_undefined():
    world = make_world("cocktail_party", objects=1)
    result = rollout(world, episodes=0)
    assert np.isnan(result.metrics["help_rate"]) and result.norms["serve_guest"]["activated"] == 0


def test_regression_demos_seed_and_raw_members(small, tmp_path):
    with np.load(small["demos_file"]) as archive:
        arrays = {key: archive[key] for key in archive.files}
    for seed in (np.array("abc"), np.array([1, 2]), np.array(1.5)):
        np.savez(tmp_path / "seed.npz", **{**arrays, "seed": seed})
        with pytest.raises(DemonstrationsError) as caught:
            load_demonstrations(tmp_path / "seed.npz")
        assert caught.value.field == "seed"
    np.savez(tmp_path / "raw.npz", **arrays)
    with zipfile.ZipFile(tmp_path / "raw.npz") as old:
        members = {name: old.read(name) for name in old.namelist()}
    members["format.npy"] = b"not an array"
    with zipfile.ZipFile(tmp_path / "raw.npz", "w") as new:
        for name, content in members.items():
            new.writestr(name, content)
    with pytest.raises(DemonstrationsError) as caught:
        load_demonstrations(tmp_path / "raw.npz")
    assert caught.value.field == "format"


def test_regression_demos_without_steps_are_refused(small):
    empty = Demonstrations(np.zeros(1, np.int64), np.zeros(0, np.int64), np.zeros((0, small["world"].context_size), np.float32),
                           np.zeros(0, np.int64))
    with pytest.raises(DemonstrationsError) as caught:
        check_demonstrations(empty, small["world"])
    assert caught.value.field == "states"


def test_regression_model_json_types_and_bytes(small, tmp_path):
    model = tmp_path / "model"
    shutil.copytree(small["model"], model)
    for text in (b"5", b'"text"', b"\xff\xfe", b'{"format": 1, "learner": ["x"], "seed": 0, "hyperparameters": {}}',
                 b'{"format": 1, "learner": "cnirl", "seed": "zero", "hyperparameters": {}}',
                 b'{"format": 1, "learner": "cnirl", "seed": 0, "hyperparameters": [1]}'):
        (model / "model.json").write_bytes(text)
        with pytest.raises(CheckpointError) as caught:
            load_model(model, small["world"])
        check_error(caught.value)


def test_regression_bad_hyperparameter_values_are_normsim_errors(small, tmp_path):
    for hyper in ({"dtype": "float16"}, {"hidden": "abc"}, {"nonlinearity": "sigmoid"}):
        config = TrainConfig(iterations=1, pictures=False, progress=False, hyperparameters=tuple(hyper.items()))
        with pytest.raises(NormsimError) as caught:
            train(small["world"], small["demos"], tmp_path / "m", config)
        assert caught.value.field == "--hp"


def test_regression_poisoned_checkpoint_is_refused(small, tmp_path):
    model = tmp_path / "model"
    shutil.copytree(small["model"], model)
    state = torch.load(model / "checkpoint.pt", weights_only=True)
    state["theta"][0, 0] = float("nan")
    torch.save(state, model / "checkpoint.pt")
    with pytest.raises(CheckpointError) as caught:
        load_model(model, small["world"])
    assert "theta" in str(caught.value)


def test_regression_garbled_metrics_on_resume(small, tmp_path):
    model = tmp_path / "model"
    shutil.copytree(small["model"], model)
    rows = (model / "metrics.jsonl").read_text().splitlines()
    config = TrainConfig(iterations=3, checkpoint_every=1, pictures=False, progress=False)
    # A half-written last row (a run killed while writing it) is dropped, not an error.
    (model / "metrics.jsonl").write_text("\n".join(rows) + "\n" + rows[-1][:10])
    assert train(small["world"], small["demos"], model, config, resume=True).iteration == 3
    (model / "metrics.jsonl").write_text("{garbled\n" + "\n".join(rows) + "\n")
    with pytest.raises(CheckpointError) as caught:
        train(small["world"], small["demos"], model, TrainConfig(iterations=4, pictures=False, progress=False), resume=True)
    check_error(caught.value)
    assert caught.value.line == 1


def test_regression_train_config_is_checked(small, tmp_path):
    for config, field in ((TrainConfig(iterations=2, checkpoint_every=0), "--checkpoint-every"),
                          (TrainConfig(iterations=-1), "--iterations"),
                          (TrainConfig(iterations=2, eval_every=-1), "--eval-every"),
                          (TrainConfig(iterations=2, eval_every=1, eval_episodes=0), "--eval-episodes")):
        with pytest.raises(NormsimError) as caught:
            train(small["world"], small["demos"], tmp_path / "m", config)
        assert caught.value.field == field


def test_known_issue_misshapen_optimizer_state_is_refused_at_load(small, tmp_path):
    model = tmp_path / "model"
    shutil.copytree(small["model"], model)
    state = torch.load(model / "checkpoint.pt", weights_only=True)
    moments = state["optimizer"]["state"][0]
    moments["exp_avg"] = moments["exp_avg"].reshape(-1)[:-1]
    torch.save(state, model / "checkpoint.pt")
    config = TrainConfig(iterations=3, pictures=False, progress=False)
    with pytest.raises(NormsimError):
        train(small["world"], small["demos"], model, config, resume=True)


def test_regression_unwritable_outputs_are_normsim_errors(small, tmp_path):
    blocker = tmp_path / "a_file"
    blocker.write_text("not a folder")
    expect_cli_error("demos", str(small["scenario"]), "--episodes", "1", "--out", str(blocker / "d.npz"))
    (tmp_path / "folder.npz").mkdir()
    expect_cli_error("demos", str(small["scenario"]), "--episodes", "1", "--out", str(tmp_path / "folder.npz"))
    expect_cli_error("train", str(small["scenario"]), "--demos", str(small["demos_file"]), "--iterations", "1",
                     "--out", str(blocker / "model"))


def test_regression_control_characters_and_bad_explicit_tags(tmp_path):
    """PyYAML's reader error (raised while the loader is built) and its constructors' ValueError/KeyError
    on ``!!int x`` escaped as raw exceptions; both are now errors at their line and column."""
    text = (ROOT / "norms" / "cocktail_party.yaml").read_text()
    cases = {
        "ctrl.yaml": (text.replace("authority: host", "authority: ho\x1bst"), "authority: ho", "#x001b"),
        "int.yaml": (text.replace("priority: 1", "priority: !!int one", 1), "priority: ", "!!int"),
        "float.yaml": (text.replace("sanction: 3.0", "sanction: !!float 0x1F", 1), "sanction: ", "!!float"),
        "bool.yaml": (text.replace("priority: 1", "priority: !!bool 1", 1), "priority: ", "!!bool"),
    }
    for name, (bad, needle, word) in cases.items():  # the fault starts right after `needle`
        path = tmp_path / name
        path.write_text(bad, encoding="utf-8")
        with pytest.raises(NormsimError) as caught:
            normsim.load_norms(str(path))
        check_error(caught.value)
        offset = bad.index(needle) + len(needle)
        line, col = bad.count("\n", 0, offset) + 1, offset - bad.rfind("\n", 0, offset)
        assert (caught.value.line, caught.value.col) == (line, col), (name, str(caught.value))
        assert word in caught.value.message
