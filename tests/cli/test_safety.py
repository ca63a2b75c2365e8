"""Issue 14: what normsim refuses, locks and checks (README, "What normsim guarantees").

Each test names the issue's reproduction it covers. Every bad input must end in exit 2 with
one-line ``normsim:`` messages, no traceback, and nothing on disk changed or half-written.
"""
from __future__ import annotations

import contextlib
import io
import json
import os
import re
import signal
import socket
import subprocess
import sys
import time
import warnings
import zipfile
from pathlib import Path

import numpy as np
import pytest
import torch

from normsim.cli import main
from normsim.demos import load_demonstrations
from normsim.errors import MAX_LINE, MAX_PROBLEMS
from normsim.learners.cnirl import CNIRL
from paths import ROOT
from small_world import write_small_party

PYTHONPATH = {**os.environ, "PYTHONPATH": os.pathsep.join([str(ROOT), os.environ.get("PYTHONPATH", "")])}


PROGRESS = re.compile(r"\d+/\d+ (\[|\w+ )")  # a progress line: tqdm's bar, or normsim.progress's plain line


def run(*argv) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err), warnings.catch_warnings():
        warnings.simplefilter("ignore")
        code = main([str(a) for a in argv])
    return code, out.getvalue(), err.getvalue()


def refused(*argv) -> str:
    """Exit 2, ``normsim:`` lines only (after any progress bar), no traceback; returns the message."""
    code, _, err = run(*argv)
    lines = [line for line in err.replace("\r", "\n").splitlines() if line.strip() and not PROGRESS.search(line)]
    assert code == 2, (code, err)
    assert "Traceback" not in err and lines and all(line.startswith("normsim: ") for line in lines), err
    return "\n".join(lines)


def snapshot(folder: Path) -> dict[str, bytes]:
    """Every file under ``folder`` (names and bytes): "nothing on disk changed"."""
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def party(tmp_path_factory):
    """The 6 x 6 party with 1 guest: demonstrations (5 and 2 episodes) and a 3-iteration model."""
    folder = tmp_path_factory.mktemp("safety")
    scenario = write_small_party(folder)
    for episodes in (5, 2):
        assert run("demos", scenario, "--episodes", episodes, "--out", folder / f"d{episodes}.npz")[0] == 0
    assert run("train", scenario, "--demos", folder / "d5.npz", "--iterations", 3, "--out", folder / "model")[0] == 0
    return {"folder": folder, "scenario": scenario, "d5": folder / "d5.npz", "d2": folder / "d2.npz",
            "model": folder / "model"}


def copy_model(party, tmp_path: Path) -> Path:
    model = tmp_path / "model"
    model.mkdir()
    for p in party["model"].iterdir():
        (model / p.name).write_bytes(p.read_bytes())
    return model


# --- 1, 2, 4: a model folder is owned by one run ----------------------------------------------------
def test_1_train_refuses_a_folder_that_holds_a_model(party, tmp_path):
    model = copy_model(party, tmp_path)
    before = snapshot(tmp_path)
    message = refused("train", party["scenario"], "--demos", party["d5"], "--iterations", 1, "--out", model)
    assert "already holds a model" in message and "--resume" in message and "--overwrite" in message
    assert snapshot(tmp_path) == before
    code, _, err = run("train", party["scenario"], "--demos", party["d5"], "--iterations", 1, "--out", model, "--overwrite")
    aside = [p for p in tmp_path.iterdir() if p.name.startswith("model.old-")]
    assert code == 0 and len(aside) == 1 and snapshot(aside[0]) == {k[len("model/"):]: v for k, v in before.items()}
    assert json.loads((model / "model.json").read_text())["seed"] == 0 and str(aside[0]) in err


def test_2_a_second_run_is_refused_naming_the_holder_and_4_sigterm_keeps_the_last_iteration(party, tmp_path):
    out = tmp_path / "busy"
    command = [sys.executable, "-m", "normsim.cli", "train", str(party["scenario"]), "--demos", str(party["d5"]),
               "--iterations", "5000", "--out", str(out), "--checkpoint-every", "1000"]
    first = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=PYTHONPATH)
    try:
        deadline = time.monotonic() + 60
        while not (out / "metrics.jsonl").exists() or len((out / "metrics.jsonl").read_text().splitlines()) < 3:
            assert first.poll() is None and time.monotonic() < deadline, first.communicate()
            time.sleep(0.02)
        message = refused("train", party["scenario"], "--demos", party["d5"], "--iterations", 2, "--out", out, "--seed", 1)
        assert f"pid {first.pid}" in message
        message = refused("train", party["scenario"], "--demos", party["d5"], "--iterations", 5000, "--out", out, "--resume")
        assert f"pid {first.pid}" in message
        first.send_signal(signal.SIGTERM)  # held like a first Ctrl-C: the iteration in hand is finished and saved
        _, err = first.communicate(timeout=60)
    finally:
        if first.poll() is None:
            first.kill()
    rows = len((out / "metrics.jsonl").read_text().splitlines())
    saved = torch.load(out / "checkpoint.pt", weights_only=True)["iteration"]
    assert first.returncode == 130 and saved == rows >= 3, err
    assert f"holds iteration {saved} (the last complete iteration" in err
    assert json.loads((out / "model.json").read_text())["seed"] == 0 and not (out / ".lock").exists()


def test_2_a_stale_lock_is_taken_over(party, tmp_path):
    gone = subprocess.Popen([sys.executable, "-c", "pass"])
    gone.wait()
    out = tmp_path / "stale"
    out.mkdir()
    (out / ".lock").write_text(json.dumps({"pid": gone.pid, "host": socket.gethostname()}))
    assert run("train", party["scenario"], "--demos", party["d2"], "--iterations", 1, "--out", out)[0] == 0
    assert not (out / ".lock").exists()


def test_4_a_second_ctrl_c_inside_a_step_saves_the_last_complete_iteration_and_says_so(party, tmp_path, monkeypatch):
    real_step = CNIRL.train_step

    def interrupted(self):
        stats = real_step(self)
        if self.iteration == 5:
            self.iteration -= 1  # a second Ctrl-C between optimizer.step() and iteration += 1
            raise KeyboardInterrupt
        return stats

    monkeypatch.setattr(CNIRL, "train_step", interrupted)
    out = tmp_path / "m"
    code, _, err = run("train", party["scenario"], "--demos", party["d5"], "--iterations", 20, "--out", out,
                       "--checkpoint-every", 10)
    assert code == 130 and torch.load(out / "checkpoint.pt", weights_only=True)["iteration"] == 4
    assert "holds iteration 4 (the last complete iteration" in err


# --- 3, 12: non-finite numbers never reach a file -------------------------------------------------------------
def test_3_12_settings_that_overflow_planning_are_refused_up_front(party, tmp_path):
    text = (ROOT / "norms" / "cocktail_party.yaml").read_text()
    huge = write_small_party(tmp_path / "huge", norms=text.replace("sanction: 3.0", "sanction: 1.0e+200", 1))
    cases = [(party["scenario"], "beta=1e160", "beta"), (party["scenario"], "expert_beta=1e300", "expert_beta"),
             (huge, "gamma=0.9", "expert_beta")]
    for scenario, setting, field in cases:
        message = refused("train", scenario, "--demos", party["d5"], "--iterations", 2, "--out", tmp_path / "m", "--set", setting)
        assert f"{field}: the" in message and "more than the 1e+100 allowed" in message
        message = refused("demos", scenario, "--episodes", 1, "--out", tmp_path / "d.npz", "--set", setting)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["huge"]


def test_3_training_stops_at_the_first_non_finite_number_and_keeps_the_last_good_checkpoint(party, tmp_path):
    out = tmp_path / "m"
    message = refused("train", party["scenario"], "--demos", party["d5"], "--iterations", 5, "--out", out,
                      "--checkpoint-every", 1, "--hp", "lr_alpha=1e300")
    assert "training diverged at iteration 2" in message and "keeps iteration 1" in message
    state = torch.load(out / "checkpoint.pt", weights_only=True)
    assert state["iteration"] == 1
    rows = [json.loads(line) for line in (out / "metrics.jsonl").read_text().splitlines()]
    assert [r["iteration"] for r in rows] == [1] and all(np.isfinite(v) for v in rows[0].values())
    assert run("evaluate", party["scenario"], "--model", out, "--episodes", 1)[0] == 0  # what is kept is usable


# --- 5, 6: inputs that do not belong together -----------------------------------------------------------------
def test_5_demonstrations_of_another_scenario_are_refused(party, tmp_path):
    marathon = tmp_path / "dmar1.npz"
    assert run("demos", "marathon", "--objects", 1, "--episodes", 1, "--out", marathon)[0] == 0
    assert load_demonstrations(marathon).provenance["scenario"] == "marathon"
    message = refused("train", "cocktail_party", "--objects", 1, "--demos", marathon, "--iterations", 1, "--out", tmp_path / "m")
    assert "demonstrations of marathon with 1 supply_location" in message
    message = refused("train", party["scenario"], "--demos", party["d5"], "--iterations", 1, "--out", tmp_path / "m",
                      "--set", "params.want_duration=5")
    assert "scenario_digest" in message and "--force" in message
    assert not (tmp_path / "m").exists()


def test_6_resume_refuses_other_demos_scenario_or_settings_naming_them(party, tmp_path):
    model = copy_model(party, tmp_path)
    before = snapshot(model)
    base = ("train", party["scenario"], "--iterations", 4, "--out", model, "--resume")
    assert "demos: --resume: demos differ" in refused(*base, "--demos", party["d2"])
    assert "other scenario settings" in refused(*base, "--demos", party["d5"], "--set", "gamma=0.5")
    assert "learner: --resume: the learner settings differ" in refused(*base, "--demos", party["d5"], "--hp", "lr_theta=0.3")
    assert snapshot(model) == before  # model.json does not claim the new settings
    assert run(*base, "--demos", party["d2"], "--force")[0] == 0
    assert json.loads((model / "model.json").read_text())["forced"] == ["demos"]


def test_6_evaluate_and_export_refuse_a_model_of_another_shape(party, tmp_path):
    for command in (("evaluate", "--episodes", 1), ("export-norms", "--out", tmp_path / "n.yaml")):
        message = refused(command[0], party["scenario"], "--model", party["model"], "--objects", 2, *command[1:])
        assert "trained on small_party with 1 guest; this is small_party with 2 guests" in message
    code, _, err = run("evaluate", party["scenario"], "--model", party["model"], "--episodes", 1, "--set", "gamma=0.5")
    assert code == 0 and "differ from those" in err


# --- 7: agents ----------------------------------------------------------------------------------------------------
def test_7_policies_for_agents_that_do_not_exist_are_refused(party):
    for spec in ("robbot=random", "guest_5=random"):
        message = refused("rollout", party["scenario"], "--policy", spec, "--episodes", 1)
        assert "agents: robot, guest_0" in message


# --- 10, 11: tracebacks, hangs, resource exhaustion -----------------------------------------------------------------
def test_10_deep_yaml_symlink_loops_and_fifos_are_refused(party, tmp_path):
    deep = tmp_path / "deep.yaml"
    deep.write_text("a: " + "[" * 600 + "]" * 600 + "\n")
    code, _, err = run("validate", deep)
    assert code == 2 and "nested more than 64 deep" in err and "Traceback" not in err
    assert "nested more than 64 deep" in refused("rollout", party["scenario"], "--episodes", 1,
                                                 "--set", "params=" + "[" * 600 + "]" * 600)
    (tmp_path / "a").symlink_to(tmp_path / "b")
    (tmp_path / "b").symlink_to(tmp_path / "a")
    looped = tmp_path / "loop.yaml"
    looped.write_text(party["scenario"].read_text().replace("../norms/small_party.yaml", str(tmp_path / "a")))
    assert "symlink loop" in refused("rollout", looped, "--episodes", 1)
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    done = subprocess.run([sys.executable, "-m", "normsim.cli", "validate", str(fifo)], capture_output=True, text=True,
                          timeout=30, env=PYTHONPATH)
    assert done.returncode == 2 and "not a regular file (a FIFO)" in done.stderr


def test_11_a_zip_bomb_is_refused_from_the_zip_directory(party, tmp_path):
    bomb = tmp_path / "bomb.npz"
    with zipfile.ZipFile(party["d5"]) as real, zipfile.ZipFile(bomb, "w", zipfile.ZIP_DEFLATED) as z:
        for name in real.namelist():
            z.writestr(name, real.read(name))
        with z.open("padding.npy", "w", force_zip64=True) as f:
            for _ in range(17):
                f.write(bytes(1 << 24))  # 272 MiB of zeros, a few hundred KiB packed
    assert bomb.stat().st_size < 2_000_000
    message = refused("train", party["scenario"], "--demos", bomb, "--iterations", 1, "--out", tmp_path / "m")
    assert "unpacks to" in message and "more than the 268435456 allowed" in message


def test_11_an_archive_naming_an_unknown_zip_version_is_one_line(party, tmp_path):
    """A flipped bit in the zip directory's "version needed" makes zipfile raise NotImplementedError
    (found by tests/ontology/test_fuzz.py); it is a bad archive like any other."""
    corrupt = tmp_path / "corrupt.npz"
    data = bytearray(Path(party["d5"]).read_bytes())
    directory = data.find(b"PK\x01\x02")
    data[directory + 6] = 109  # version 10.9
    corrupt.write_bytes(bytes(data))
    message = refused("train", party["scenario"], "--demos", corrupt, "--iterations", 1, "--out", tmp_path / "m")
    assert "not a readable .npz archive (NotImplementedError)" in message


def test_11_worlds_too_big_and_unbounded_files_are_refused_before_work(party, tmp_path):
    start = time.perf_counter()
    assert "cells x" in refused("demos", party["scenario"], "--set", "grid.width=1000000", "--out", tmp_path / "d.npz")
    assert "cells x" in refused("demos", "marathon", "--objects", 1_000_000_000, "--out", tmp_path / "d.npz")
    assert time.perf_counter() - start < 10
    model = copy_model(party, tmp_path)
    (model / "model.json").unlink()
    (model / "model.json").symlink_to("/dev/zero")
    assert "not a regular file" in refused("evaluate", party["scenario"], "--model", model, "--episodes", 1)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["model"]


# --- 13: numbers --------------------------------------------------------------------------------------------------
@pytest.mark.parametrize("argv, needle", [
    (("demos", "--seed", "-1"), "a seed must be in [0, 2**63)"),
    (("demos", "--seed", str(2**70)), "a seed must be in [0, 2**63)"),
    (("demos", "--episodes", "-1"), "must be an integer >= 1"),
    (("demos", "--episodes", "0"), "must be an integer >= 1"),
    (("rollout", "--episodes", "0", "--render", "r.gif"), "--render needs at least one episode"),
    (("train", "--hp", "lr_theta=nan"), "lr_theta: must be finite"),
    (("train", "--hp", "lr_theta=-1"), "lr_theta: must be > 0"),
    (("train", "--hp", "hidden=[-3]"), "hidden: must be >= 1"),
    (("train", "--hp", "vi_max_iter=0"), "vi_max_iter: must be >= 1"),
    (("evaluate", "--seed", "-1"), "a seed must be in [0, 2**63)"),
])
def test_13_numbers_are_checked_before_work(party, tmp_path, monkeypatch, argv, needle):
    monkeypatch.chdir(tmp_path)
    command, rest = argv[0], argv[1:]
    extra = {"demos": ("--out", "d.npz"), "rollout": (), "train": ("--demos", party["d5"], "--out", "m"),
             "evaluate": ("--model", party["model"])}[command]
    assert needle in refused(command, party["scenario"], *extra, *rest)
    assert list(tmp_path.iterdir()) == []


# --- 14: sweeps ---------------------------------------------------------------------------------------------------
def test_14_sweep_resume_runs_again_a_job_whose_result_is_malformed(party, tmp_path):
    argv = ("sweep", "--scenario", party["scenario"], "--learner", "cnirl", "--iterations", 1, "--demos", 2,
            "--eval-episodes", 1, "--out", tmp_path / "s")
    assert run(*argv)[0] == 0
    [job] = (tmp_path / "s" / "jobs").glob("*.json")
    for broken in ({}, {"curve": "strings", "expert": "x", "timing": "y", "demo_steps": "z"}):
        record = json.loads(job.read_text())
        record["result"] = broken
        job.write_text(json.dumps(record))
        code, out, err = run(*argv, "--resume")
        assert code == 0 and "1 jobs ran, 0 were already done" in out, err
        assert isinstance(json.loads(job.read_text())["result"]["curve"]["help_rate"], list)


# --- 15: relative output paths ------------------------------------------------------------------------------------
def test_15_export_norms_to_a_relative_path_in_a_missing_folder(party, tmp_path, monkeypatch):
    demos, model = tmp_path / "d.npz", tmp_path / "trained"
    assert run("demos", party["scenario"], "--episodes", 20, "--out", demos)[0] == 0
    assert run("train", party["scenario"], "--demos", demos, "--iterations", 30, "--out", model)[0] == 0
    monkeypatch.chdir(tmp_path)
    code, _, err = run("export-norms", party["scenario"], "--model", model, "--out", "new/learned.yaml", "--episodes", 5)
    assert code == 0, err
    assert run("validate", "new/learned.yaml")[0] == 0


# --- 16: bounded error output -------------------------------------------------------------------------------------
def test_16_errors_quote_at_most_one_cut_line_of_a_file_and_a_bounded_number_of_problems(party, tmp_path):
    secret = tmp_path / "secret.txt"
    secret.write_text("".join(f"secret{i}:{'x' * 300}:0:99999\n" for i in range(40)))
    pointed = tmp_path / "pointed.yaml"
    pointed.write_text(party["scenario"].read_text().replace("../norms/small_party.yaml", str(secret)))
    message = refused("rollout", pointed, "--episodes", 1)
    assert message.count("secret") <= 2 and all(len(line) <= len("normsim: ") + MAX_LINE + 4 for line in message.splitlines())
    aliased = tmp_path / "aliased.yaml"
    aliased.write_text(party["scenario"].read_text().replace(
        "actions: [right, left, up, down, stay]",
        f"strings: &s [{', '.join(['x' * 200] * 50)}]\nactions: [{', '.join(['*s'] * 200)}]"))
    for command in (("rollout", aliased, "--episodes", 1), ("validate", aliased)):
        code, _, err = run(*command)
        assert code == 2 and len(err) < 20_000 and len(err.splitlines()) <= MAX_PROBLEMS + 1, err[:500]


# --- every command's output paths ---------------------------------------------------------------------------------
def test_every_command_takes_missing_refuses_misplaced_and_reports_unwritable_output_paths(party, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    scenario, model = str(party["scenario"]), str(party["model"])
    commands = {  # the command with its output path as {}
        "demos": ("demos", scenario, "--episodes", 1, "--out", "{}/d.npz"),
        "rollout": ("rollout", scenario, "--episodes", 1, "--render", "{}/r.gif"),
        "train": ("train", scenario, "--demos", party["d2"], "--iterations", 1, "--out", "{}/m"),
        "export-norms": ("export-norms", scenario, "--model", model, "--out", "{}/n.yaml"),
        "reproduce": ("reproduce", "fig4", "--quick", "--out", "{}/fig"),
        "sweep": ("sweep", "--scenario", scenario, "--learner", "cnirl", "--iterations", 1, "--demos", 2,
                  "--eval-episodes", 1, "--out", "{}/s"),
    }
    (tmp_path / "a_file").write_text("not a folder")
    for name, argv in commands.items():
        fill = lambda base: [str(a).replace("{}", base) for a in argv]  # noqa: E731
        assert "is a file, not a folder" in refused(*fill("a_file")), name  # a file where a folder must be
        target = fill("elsewhere")[-1]
        Path(target).parent.mkdir(parents=True, exist_ok=True)
        (Path(target).mkdir if name in ("demos", "rollout", "export-norms") else Path(target).write_text)(*(() if name in ("demos", "rollout", "export-norms") else ("x",)))
        assert "is a folder" in refused(*fill("elsewhere")) or "is a file" in refused(*fill("elsewhere")), name
        if os.geteuid() == 0:
            continue  # root writes anywhere: a read-only folder refuses nothing (and the command would run)
        locked = tmp_path / f"ro_{name}"
        locked.mkdir()
        locked.chmod(0o555)
        try:
            assert "permission denied" in refused(*fill(str(locked))), name
        finally:
            locked.chmod(0o755)
    for name in ("reproduce", "sweep"):  # a file named jobs where the sweep keeps its results
        (tmp_path / f"with_jobs_{name}").mkdir()
        (tmp_path / f"with_jobs_{name}" / "jobs").write_text("x")
        assert "jobs: --out: is a file" in refused(*[str(a).replace("{}", f"with_jobs_{name}") for a in commands[name]][:-1],
                                                   str(tmp_path / f"with_jobs_{name}"))
    for name in ("demos", "rollout", "train", "export-norms", "sweep"):  # missing folders are made (reproduce: too slow)
        code, _, err = run(*[str(a).replace("{}", f"missing/{name}/deeper") for a in commands[name]])
        assert code in (0, 2) and "Traceback" not in err, (name, err)
        if name != "export-norms":  # (a 3-iteration model may pay no norm: nothing to export)
            assert code == 0 and (tmp_path / "missing" / name / "deeper").exists(), (name, err)
    assert not list(tmp_path.rglob(".*.tmp*"))


def test_an_existing_output_file_is_replaced_only_when_asked(party, tmp_path):
    """demos --out, rollout --render, export-norms --out: an existing file is refused, untouched, without --overwrite."""
    demos, gif = tmp_path / "d.npz", tmp_path / "e.gif"
    assert run("demos", party["scenario"], "--episodes", 1, "--out", demos)[0] == 0
    assert run("rollout", party["scenario"], "--episodes", 1, "--render", gif)[0] == 0
    before = snapshot(tmp_path)
    assert "exists; pass --overwrite to replace it" in refused("demos", party["scenario"], "--episodes", 2, "--out", demos)
    assert "--render: exists" in refused("rollout", party["scenario"], "--episodes", 1, "--render", gif)
    assert "--out: exists" in refused("export-norms", party["scenario"], "--model", party["model"], "--out", demos)
    assert snapshot(tmp_path) == before
    assert run("demos", party["scenario"], "--episodes", 2, "--out", demos, "--overwrite")[0] == 0
    assert snapshot(tmp_path) != before


def test_a_parameter_that_is_no_number_is_one_line_at_its_place(party):
    message = refused("rollout", party["scenario"], "--episodes", 1, "--set", "params.want_duration=soon")
    assert message == "normsim: <override>: params.want_duration: must be a number or a bool, got 'soon'"
