"""Interrupted training: ``normsim train`` killed by SIGINT or SIGKILL keeps its last complete checkpoint,
and ``--resume`` ends at exactly the parameters of an uninterrupted run with the same seed.

The comparison is exact (``torch.equal`` on every tensor of the checkpoint, optimiser state,
warm starts and RNG included): the value-iteration warm starts travel in the checkpoint, so a
resumed run repeats the uninterrupted one bit for bit.
"""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
import torch

from normsim.cli import main as cli_main
from normsim.learners.cnirl import CNIRL
from normsim.demos import load_demonstrations
from normsim.testing import tensors_equal
from normsim.training import TrainConfig, load_model, train
from normsim.worlds import make_world
from small_world import write_small_party

ITERATIONS = 400  # long enough that a signal lands before the end (an iteration takes ~10 ms)


def run_cli(*argv: str) -> int:
    return cli_main([str(a) for a in argv])


def checkpoint(folder: Path) -> dict:
    return torch.load(folder / "checkpoint.pt", weights_only=True)


def metrics_rows(folder: Path) -> list[dict]:
    path = folder / "metrics.jsonl"
    if not path.exists():
        return []
    return [json.loads(line) for line in path.read_text().split("\n")[:-1] if line.strip()]


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    folder = tmp_path_factory.mktemp("interrupt")
    scenario = write_small_party(folder)
    demos = folder / "demos.npz"
    assert run_cli("demos", scenario, "--episodes", "12", "--seed", "5", "--out", demos) == 0
    reference = folder / "reference"
    world = make_world(str(scenario))
    train(world, load_demonstrations(demos), reference, TrainConfig(iterations=ITERATIONS, seed=3, pictures=False, progress=False))
    return {"folder": folder, "scenario": scenario, "demos": demos, "reference": checkpoint(reference), "world": world}


def start_training(setup, out: Path) -> subprocess.Popen:
    command = [sys.executable, "-m", "normsim.cli", "train", str(setup["scenario"]), "--demos", str(setup["demos"]),
               "--iterations", str(ITERATIONS), "--out", str(out), "--checkpoint-every", "1", "--seed", "3"]
    # SIGINT back to its default in the child: a shell's background job (`cmd &`) starts with it
    # ignored, and Python would then keep ignoring it
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env={**os.environ, "PYTHONUNBUFFERED": "1"},
                            preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))


def wait_for_rows(process: subprocess.Popen, out: Path, rows: int, timeout: float = 120.0) -> None:
    deadline = time.monotonic() + timeout
    while len(metrics_rows(out)) < rows:
        assert process.poll() is None, process.communicate()
        assert time.monotonic() < deadline, "training made no progress"
        time.sleep(0.01)


def resume_and_compare(setup, out: Path, cli: bool = True) -> None:
    """Resume to the end (``normsim train --resume``, or ``train(resume=True)`` without pictures)."""
    if cli:
        assert run_cli("train", setup["scenario"], "--demos", setup["demos"], "--iterations", ITERATIONS, "--out", out,
                       "--checkpoint-every", "1", "--seed", "3", "--resume") == 0
    else:
        config = TrainConfig(iterations=ITERATIONS, seed=3, checkpoint_every=1, pictures=False, progress=False)
        train(setup["world"], load_demonstrations(setup["demos"]), out, config, resume=True)
    final = checkpoint(out)
    assert final["iteration"] == ITERATIONS
    assert tensors_equal(final, setup["reference"]) == []
    rows = metrics_rows(out)
    assert [row["iteration"] for row in rows] == list(range(1, ITERATIONS + 1))


def check_intact(setup, out: Path) -> int:
    """The checkpoint on disk loads (file and learner) and is one of the iterations the run finished."""
    state = checkpoint(out)
    learner = load_model(out, make_world(str(setup["scenario"])))
    assert learner.iteration == state["iteration"] >= 1
    assert learner.iteration <= len(metrics_rows(out))
    return learner.iteration


def test_sigint_stops_cleanly_and_resume_is_exact(setup, tmp_path, rows=3):
    out = tmp_path / "model"
    process = start_training(setup, out)
    wait_for_rows(process, out, rows)
    process.send_signal(signal.SIGINT)
    _, err = process.communicate(timeout=120)
    assert process.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err and "KeyboardInterrupt" not in err, err
    done = check_intact(setup, out)
    # A first Ctrl-C lets the iteration in hand finish and saves it: the checkpoint is the last row.
    assert done == len(metrics_rows(out)) >= rows
    assert not list(out.glob(".checkpoint.pt.*.tmp"))
    resume_and_compare(setup, out)


def test_sigkill_leaves_the_last_complete_checkpoint(setup, tmp_path, rows=8):
    out = tmp_path / "model"
    process = start_training(setup, out)
    wait_for_rows(process, out, rows)
    process.kill()
    process.communicate(timeout=60)
    assert process.returncode == -signal.SIGKILL
    done = check_intact(setup, out)
    assert done >= rows - 1  # the row of an iteration is written just before its checkpoint
    resume_and_compare(setup, out)


def test_regression_interrupt_inside_a_step_keeps_the_previous_checkpoint(setup, tmp_path, monkeypatch):
    """A KeyboardInterrupt raised inside train_step (after the optimiser moved the parameters, before
    the iteration count did) used to be saved as if the iteration were complete, and --resume then
    repeated a step: now the last complete checkpoint stays on disk."""
    real_step = CNIRL.train_step

    def interrupted_step(self):
        stats = real_step(self)
        if self.iteration == 5:
            self.iteration -= 1  # the state a signal between optimizer.step() and iteration += 1 leaves
            raise KeyboardInterrupt
        return stats

    out = tmp_path / "model"
    monkeypatch.setattr(CNIRL, "train_step", interrupted_step)
    code = run_cli("train", setup["scenario"], "--demos", setup["demos"], "--iterations", ITERATIONS, "--out", out,
                   "--checkpoint-every", "1", "--seed", "3")
    assert code == 130
    assert checkpoint(out)["iteration"] == 4
    monkeypatch.setattr(CNIRL, "train_step", real_step)
    resume_and_compare(setup, out, cli=False)


@pytest.fixture
def sigint_as_in_a_terminal():
    """Python's own SIGINT handler, whatever started pytest (a background job starts with SIGINT ignored)."""
    previous = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, previous)


@pytest.mark.usefixtures("sigint_as_in_a_terminal")
def test_regression_first_sigint_finishes_the_iteration_in_hand(setup, tmp_path, monkeypatch):
    """SIGINT arriving in the middle of a step is held until the step (and its checkpoint) is done."""
    real_step = CNIRL.train_step

    def step_with_signal(self):
        if self.iteration == 6:
            os.kill(os.getpid(), signal.SIGINT)  # delivered at the next bytecode, mid-step
        return real_step(self)

    out = tmp_path / "model"
    monkeypatch.setattr(CNIRL, "train_step", step_with_signal)
    code = run_cli("train", setup["scenario"], "--demos", setup["demos"], "--iterations", ITERATIONS, "--out", out,
                   "--checkpoint-every", "5", "--seed", "3")
    assert code == 130
    assert checkpoint(out)["iteration"] == 7  # finished, and saved though 7 is no multiple of 5
    assert len(metrics_rows(out)) == 7
    monkeypatch.setattr(CNIRL, "train_step", real_step)
    resume_and_compare(setup, out, cli=False)


@pytest.mark.slow
@pytest.mark.parametrize("how", ["SIGINT", "SIGKILL"])
def test_many_interruptions_at_random_moments(setup, tmp_path, how):
    """Ten runs, each stopped at a random moment (a random number of rows plus a random delay)."""
    import random

    rng = random.Random(how)
    for run in range(10):
        out = tmp_path / f"model{run}"
        process = start_training(setup, out)
        wait_for_rows(process, out, rng.randint(2, ITERATIONS - 5))  # row 2 is after checkpoint 1
        time.sleep(rng.random() * 0.05)
        process.send_signal(signal.SIGINT if how == "SIGINT" else signal.SIGKILL)
        _, err = process.communicate(timeout=120)
        if process.returncode == 0:
            continue  # finished before the signal landed
        if how == "SIGINT":
            assert process.returncode == 130 and "Traceback" not in err, err
            assert check_intact(setup, out) == len(metrics_rows(out))
        else:
            assert process.returncode == -signal.SIGKILL
            check_intact(setup, out)
        resume_and_compare(setup, out, cli=run % 3 == 0)
