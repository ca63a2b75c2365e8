"""Plug-ins: an installed learner, behavioural cloning, the compliance wrapper, norm export, examples.

Training runs on an 8 x 8 party (``SMALL``) so that the whole file takes seconds per test.
Packages are installed with ``pip install --target`` into a temporary folder put on
``PYTHONPATH`` of a subprocess: a real install (wheel build, dist-info, entry points) that
never touches the shared virtual environment, so nothing needs uninstalling and other
processes using the venv never see the throwaway learner.
"""
from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import imageio.v3 as iio
import numpy as np
import pytest
import torch
import yaml
from pettingzoo.test import parallel_api_test

import normsim.cli as cli
from normsim.demos import save_demonstrations
from normsim.evaluation.compliance import ComplianceWrapper, audit
from normsim.evaluation.rollout import RandomPolicy, episode_seed, rollout
from normsim.expert import NormExpert
from normsim.export import compare_exported
from normsim.training import EVAL_SEED_OFFSET, TrainConfig, train
from normsim.worlds import ROBOT, make_env, make_world, scripted_policy

from paths import ROOT

OVERRIDES = {"grid.width": "8", "grid.height": "8", "domain.goal": "[[7, 7]]", "robot.start": "[3, 0]",
             "entities.guest.cells": "[[1, 5], [6, 2], [1, 2], [5, 6]]", "horizon": "60", "params.want_duration": "20"}
SMALL = ["--objects", "2"] + [arg for key, value in OVERRIDES.items() for arg in ("--set", f"{key}={value}")]
COUNTS = ("activated", "fulfilled", "violated")


def small_world():
    return make_world("cocktail_party", objects=2, **OVERRIDES)


def run(*args: str, env: dict | None = None, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """A fresh interpreter (entry points are read anew); fails the test with its stderr."""
    done = subprocess.run([sys.executable, *args], capture_output=True, text=True, env=env, cwd=cwd, timeout=300)
    assert done.returncode == 0, f"{' '.join(args)} exited {done.returncode}:\n{done.stderr[-3000:]}"
    return done


SEPARATOR = "\x1e"  # between the outputs of the commands of one run_normsim call


def run_normsim(*argvs: list[str], env: dict | None = None) -> list[str]:
    """``normsim`` commands in one fresh interpreter (entry points read anew): the stdout of each."""
    script = (f"import json, sys, normsim.cli as cli\n"
              f"for argv in json.loads(sys.argv[1]):\n"
              f"    code = cli.main(argv)\n"
              f"    print({SEPARATOR!r}, flush=True)\n"
              f"    if code:\n"
              f"        sys.exit(code)\n")
    return run("-c", script, json.dumps(argvs), env=env).stdout.split(SEPARATOR + "\n")[:-1]


def pip_install_into(source: Path, target: Path) -> dict:
    """Install ``source`` (copied first: a build writes into its folder) into ``target``; the env to see it."""
    copy = target.parent / f"{source.name}-build"
    shutil.copytree(source, copy, ignore=shutil.ignore_patterns("build", "*.egg-info", "__pycache__"))
    run("-m", "pip", "install", "--no-deps", "--no-build-isolation", "--no-index", "--quiet", "--target", str(target), str(copy))
    return {**os.environ, "PYTHONPATH": os.pathsep.join(filter(None, [str(target), os.environ.get("PYTHONPATH")]))}


def last_json(stdout: str) -> dict:
    return json.loads(stdout.strip().splitlines()[-1])


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    return tmp_path_factory.mktemp("plugins")


@pytest.fixture(scope="module")
def demos_file(folder) -> Path:
    path = folder / "demos.npz"
    save_demonstrations(rollout(small_world(), episodes=60, seed=0, record=True).demos, path)
    return path


# --- (1) an installed entry point ---------------------------------------------------------
THROWAWAY = '''
    """A throwaway learner: uniform over the valid actions."""
    import numpy as np
    from normsim.learners import Learner


    class Uniform(Learner):
        name = "throwaway"
        description = "a learner from an installed package (tests)"

        def setup(self, demos):
            self.valid = self.problem.mdp.valid.astype(float)

        def train_step(self):
            self.iteration += 1
            return {"log_likelihood": 0.0}

        def action_probabilities(self, states, contexts):
            p = self.valid[np.asarray(states, dtype=np.int64)]
            return p / p.sum(1, keepdims=True)

        def state_dict(self):
            return {"iteration": self.iteration}

        def load_state_dict(self, state):
            self.iteration = int(state["iteration"])
'''


def test_an_installed_learner_is_listed_and_trained_by_the_cli(tmp_path, demos_file, capsys):
    package = tmp_path / "throwaway"
    (package / "normsim_throwaway").mkdir(parents=True)
    (package / "normsim_throwaway" / "__init__.py").write_text(textwrap.dedent(THROWAWAY))
    (package / "pyproject.toml").write_text(textwrap.dedent('''
        [build-system]
        requires = ["setuptools>=68"]
        build-backend = "setuptools.build_meta"
        [project]
        name = "normsim-throwaway"
        version = "0.0.1"
        [project.entry-points."normsim.learners"]
        throwaway = "normsim_throwaway:Uniform"
        [tool.setuptools]
        packages = ["normsim_throwaway"]
    '''))
    env = pip_install_into(package, tmp_path / "site")
    model = tmp_path / "model"
    listed, _ = run_normsim(["learners"], ["train", "cocktail_party", *SMALL, "--learner", "throwaway", "--demos",
                                           str(demos_file), "--iterations", "3", "--out", str(model)], env=env)
    assert re.search(r"^throwaway\s+a learner from an installed package", listed, re.M), listed
    assert re.search(r"^cnirl\s", listed, re.M) and re.search(r"^bc\s", listed, re.M)
    assert json.loads((model / "model.json").read_text())["learner"] == "throwaway"
    assert cli.main(["learners"]) == 0 and "throwaway" not in capsys.readouterr().out  # this venv never saw it


# --- (2) behavioural cloning -----------------------------------------------------------------
@pytest.fixture(scope="module")
def bc_model(folder, demos_file) -> Path:
    model = folder / "bc"
    assert cli.main(["train", "cocktail_party", *SMALL, "--learner", "bc", "--demos", str(demos_file),
                     "--iterations", "60", "--out", str(model)]) == 0
    return model


def test_bc_trains_and_evaluates_through_the_cli(bc_model, capsys):
    capsys.readouterr()
    assert cli.main(["evaluate", "cocktail_party", *SMALL, "--model", str(bc_model), "--episodes", "100", "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert result["learner"] == "bc" and result["iterations"] == 60
    assert result["help_rate"] >= 0.9 and result["avoid_failure_rate"] <= 0.1, result
    state = torch.load(bc_model / "checkpoint.pt", weights_only=True)
    assert state["format"] == "normsim.bc" and state["iteration"] == 60


def test_bc_resume_is_exact(tmp_path):
    world = small_world()
    demos = rollout(world, episodes=10, seed=0, record=True).demos
    config = TrainConfig(learner="bc", iterations=6, checkpoint_every=3, progress=False, pictures=False)
    straight = train(world, demos, tmp_path / "a", config)
    train(world, demos, tmp_path / "b", dataclasses.replace(config, iterations=3))
    resumed = train(world, demos, tmp_path / "b", config, resume=True)
    for key, value in straight.net.state_dict().items():
        assert torch.equal(value, resumed.net.state_dict()[key]), key


# --- (3) the compliance wrapper ----------------------------------------------------------------
@pytest.mark.parametrize("name", ["cocktail_party", "marathon"])
def test_compliance_wrapper_passes_the_parallel_api_test(name):
    parallel_api_test(ComplianceWrapper(make_env(make_world(name, objects=2))), num_cycles=200)


@pytest.mark.parametrize("robot", ["expert", "random"])
def test_compliance_infos_agree_with_rollout(robot):
    world = make_world("cocktail_party", objects=3)
    policy = NormExpert(world) if robot == "expert" else RandomPolicy()
    reference = rollout(world, policy, episodes=8, seed=5).norms
    env = ComplianceWrapper(make_env(world))
    inner = env.unwrapped
    policies = {ROBOT: policy, **{a: scripted_policy(inner, a) for a in inner.possible_agents[1:]}}
    counted = {norm: dict.fromkeys(COUNTS, 0) for norm in reference}
    for episode in range(8):  # rollout's own loop, reading only the wrapper's infos
        s = episode_seed(5, episode)
        observations, _ = env.reset(seed=s)
        for i, (agent, p) in enumerate(policies.items()):
            p.reset(inner, agent, np.random.default_rng([s, i]))
        while env.agents:
            observations, _, _, _, infos = env.step({a: policies[a].act(observations[a]) for a in env.agents})
            active = {(a["norm"], a["entity"]) for a in infos[ROBOT]["norms"]["active"]}
            for event in infos[ROBOT]["norms"]["events"]:
                if event["event"] in COUNTS:
                    counted[event["norm"]][event["event"]] += 1
                if event["event"] in ("activated", "deactivated"):  # switched before the robot acted
                    assert ((event["norm"], event["entity"]) in active) == (event["event"] == "activated"), event
    assert counted == {norm: {k: row[k] for k in COUNTS} for norm, row in reference.items()}
    assert counted == {norm: {k: row[k] for k in COUNTS} for norm, row in env.report().items()}


def test_audit_against_another_norm_file():
    world = make_world("cocktail_party", objects=3)
    norms = ROOT / "examples" / "norms" / "guest_of_honour.yaml"
    first_valid = lambda observation: int(np.argmax(observation["action_mask"]))  # noqa: E731  (any obs -> action)

    class FirstValid(RandomPolicy):
        def act(self, observation):
            return first_valid(observation)

    report = audit(ComplianceWrapper(make_env(world), norms=norms), first_valid, episodes=4, seed=2)
    judged_by_file = rollout(make_world("cocktail_party", objects=3, norms=str(norms)), FirstValid(), episodes=4, seed=2)
    assert set(report) == {"serve_guest", "do_not_disturb", "serve_guest_of_honour"}
    assert {n: {k: r[k] for k in COUNTS} for n, r in report.items()} == \
        {n: {k: r[k] for k in COUNTS} for n, r in judged_by_file.norms.items()}


# --- (4) export round trip -------------------------------------------------------------------
@pytest.fixture(scope="module")
def cnirl_model(folder, demos_file) -> Path:
    model = folder / "cnirl"
    assert cli.main(["train", "cocktail_party", *SMALL, "--demos", str(demos_file), "--iterations", "100",
                     "--out", str(model)]) == 0
    return model


def test_export_round_trip(cnirl_model, folder, capsys):
    out = folder / "exported.yaml"
    assert cli.main(["export-norms", "cocktail_party", *SMALL, "--model", str(cnirl_model), "--out", str(out),
                         "--episodes", "60"]) == 0
    assert cli.main(["validate", str(out)]) == 0
    text = out.read_text()
    assert text.startswith("# Exported by `normsim export-norms` from the model")
    norms = {n["id"]: n for n in yaml.safe_load(text)["norms"]}
    assert norms["serve_guest"]["modality"] == "obligation" and norms["serve_guest"]["activation"] == "self.wants"
    assert norms["do_not_disturb"]["modality"] == "prohibition" and norms["do_not_disturb"]["activation"] == "!self.wants"
    assert all(n["sanction"] > 0 for n in norms.values())
    world = small_world()
    rates = compare_exported(world, cnirl_model, out, episodes=200)
    for key in ("help_rate", "avoid_failure_rate"):
        assert abs(rates["exported"][key] - rates["learned"][key]) <= 0.05, rates
    # ... and what was learned is the expert's behaviour, not merely some behaviour the export copies
    expert = rollout(world, NormExpert(world), episodes=200, seed=EVAL_SEED_OFFSET).metrics
    assert rates["learned"]["help_rate"] >= 0.95 * expert["help_rate"], (rates, expert)
    assert rates["learned"]["avoid_failure_rate"] <= expert["avoid_failure_rate"] + 0.05, (rates, expert)


def test_export_refuses_a_learner_without_norms(bc_model, folder, capsys):
    capsys.readouterr()
    assert cli.main(["export-norms", "cocktail_party", *SMALL, "--model", str(bc_model),
                         "--out", str(folder / "bc.yaml")]) == 2
    assert "no per-norm rewards and activations" in capsys.readouterr().err
    assert not (folder / "bc.yaml").exists()


# --- (5) the examples ----------------------------------------------------------------------------
def test_example_write_a_norm():
    result = last_json(run(str(ROOT / "examples" / "write_a_norm.py"), "--guests", "5", "--episodes", "12").stdout)
    before, after = result["wait_guest0"]
    assert after < before - 2, result  # the guest of honour waits less ...
    assert result["wait_others"][1] > result["wait_others"][0] and result["served"][1] >= 0.8  # ... at the others' cost


def test_example_multi_agent_rollout(tmp_path):
    gif = tmp_path / "party.gif"
    result = last_json(run(str(ROOT / "examples" / "multi_agent_rollout.py"), "--out", str(gif), "--guests", "2",
                           "--episodes", "1").stdout)
    frames = iio.imread(gif, index=None)
    assert result["frames"] > 1 and 1 < len(frames) <= result["frames"] and frames.shape[-1] in (3, 4)


def test_example_custom_learner(tmp_path, demos_file):
    env = pip_install_into(ROOT / "examples" / "custom_learner", tmp_path / "site")
    model = tmp_path / "counting"
    listed, _, evaluated = run_normsim(
        ["learners"],
        ["train", "cocktail_party", *SMALL, "--learner", "counting", "--demos", str(demos_file), "--iterations", "1",
         "--out", str(model)],
        ["evaluate", "cocktail_party", *SMALL, "--model", str(model), "--episodes", "50", "--json"], env=env)
    assert re.search(r"^counting\s", listed, re.M), listed
    result = json.loads(evaluated)
    assert result["learner"] == "counting" and result["help_rate"] >= 0.8, result
