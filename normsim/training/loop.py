"""The training loop: a model folder claimed and locked, iterations with checkpoints and rows, signals held
between iterations, divergence stopped, resume refused on other inputs."""
from __future__ import annotations

import contextlib
import json
import signal
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np

from normsim import files, provenance
from normsim.core.demonstrations import Demonstrations, demonstration_problems
from normsim.errors import CheckpointError, DemonstrationsError, NormsimError
from normsim.evaluation.rollout import LearnerPolicy
from normsim.files import FileRefused, folder_lock, lock_holder, write_atomic
from normsim.learners import Learner
from normsim.learners.state import clone_tree
from normsim.ontology.scenarios import task_text
from normsim.progress import progress
from normsim.training.evaluation import evaluate_policy
from normsim.training.folder import (MODEL_FILES, MODEL_FORMAT, load_checkpoint, non_finite, read_metrics, read_model_info,
                                     save_state)
from normsim.training.hyperparameters import build_learner
from normsim.training.pictures import save_pictures
from normsim.worlds import World

# How train() treats a folder that already holds a model (unless resuming): the library's callers
# (sweeps, quickstart) reuse their own folders; `normsim train` refuses or moves the old one aside.
IF_EXISTS = ("reuse", "refuse", "overwrite")


@dataclass(frozen=True)
class TrainConfig:
    learner: str = "cnirl"
    iterations: int = 300
    seed: int = 0
    eval_every: int = 0  # 0: no evaluation during training
    eval_episodes: int = 50
    checkpoint_every: int = 10
    hyperparameters: tuple[tuple[str, Any], ...] = ()
    pictures: bool = True
    progress: bool = True


def check_demonstrations(demos: Demonstrations, world: World, source: str = "demonstrations") -> None:
    """Demonstrations must come from this scenario's shapes: a clear error instead of an index fault."""
    problems = demonstration_problems(demos, world.problem())
    if problems:
        field, message = problems[0]
        origin = f"; these are demonstrations of {provenance.describe(demos.provenance)}" if demos.provenance else ""
        raise DemonstrationsError(f"{message} (made with a different scenario or --objects?{origin})", file=source, field=field)


def check_provenance(demos: Demonstrations, world: World, source: str = "demonstrations", force: bool = False) -> None:
    """Demonstrations must come from this scenario: by name and size always, by the digest of its
    scenario and norm files unless ``force``. (Files without provenance, version 1, are not checked.)"""
    recorded = demos.provenance
    if not recorded:
        return
    mismatch = provenance.shape_mismatch(recorded, world)
    if mismatch:
        raise DemonstrationsError(f"demonstrations of {mismatch}", file=source, field="provenance")
    digest = provenance.scenario_digest(world.scenario)
    if not force and recorded.get("scenario_digest") not in (None, digest):
        raise DemonstrationsError(f"made with other scenario settings or norm files (digest {recorded['scenario_digest']}, "
                                  f"this scenario's {digest}); pass --force to train on them anyway",
                                  file=source, field="scenario_digest")
    if not force and demos.scenario and task_text(demos.scenario) != world.scenario.task_yaml():
        # the digest says these settings, the scenario text stored beside it says others: one of them was edited
        raise DemonstrationsError("the scenario text stored with the demonstrations differs from this scenario's, though "
                                  "their digest says otherwise (an edited file?); pass --force to train on them anyway",
                                  file=source, field="scenario")


class TrainingInterrupted(KeyboardInterrupt):
    """Training stopped by SIGINT or SIGTERM; ``saved`` is the iteration the checkpoint holds (None: none)."""

    def __init__(self, saved: int | None, complete: bool):
        super().__init__()
        self.saved = saved
        self.complete = complete  # whether the checkpoint holds the last complete iteration


class TrainingDiverged(NormsimError):
    """A non-finite loss, gradient or optimiser state: training stopped, the last good checkpoint kept."""


def train(world: World, demos: Demonstrations, out: str | Path, config: TrainConfig, resume: bool = False,
          on_row: Callable[[dict], None] | None = None, *, if_exists: str = "reuse", force: bool = False) -> Learner:
    """Train ``config.learner`` on ``demos``; writes the model folder ``out`` as it goes, holding its lock.

    ``if_exists`` says what a fresh run does to a folder that already holds a model: ``reuse`` it,
    ``refuse`` it, or ``overwrite`` it (the old folder is moved aside to ``OUT.old-TIMESTAMP``).
    ``resume`` continues the folder's checkpoint when the demonstrations, scenario and learner
    settings are the ones it was trained with (``force``: resume, or train, anyway).
    """
    if if_exists not in IF_EXISTS:
        raise ValueError(f"if_exists must be one of {IF_EXISTS}, got {if_exists!r}")
    _check_config(config)
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise CheckpointError("is a file; the model folder must be a folder", file=str(out), field="--out")
    check_demonstrations(demos, world)
    check_provenance(demos, world, force=force)
    hyper = dict(config.hyperparameters)
    model_file, checkpoint, metrics_file = out / "model.json", out / "checkpoint.pt", out / "metrics.jsonl"
    saved = read_model_info(out) if resume else None
    if saved is not None:
        if saved["learner"] != config.learner or saved["seed"] != config.seed:
            raise CheckpointError(f"was trained as {saved['learner']} seed {saved['seed']}", file=str(model_file))
        hyper = hyper or saved["hyperparameters"]  # --resume alone continues with the saved settings
    digests = {"demos": provenance.demos_digest(demos), "scenario": provenance.scenario_digest(world.scenario),
               "learner": provenance.learner_digest(config.learner, config.seed, hyper)}
    forced = _check_resume(saved, world, digests, force, str(model_file)) if saved is not None else []
    learner = build_learner(world, config.learner, config.seed, hyper, source=str(model_file) if resume else None)
    if not resume:
        _claim_folder(out, if_exists)
    made = next((folder for folder in reversed([out, *out.parents]) if not folder.exists()), None)  # the topmost one made
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:  # an unwritable place, or a file by that name
        raise CheckpointError(f"cannot make the model folder: {error.strerror or error}", file=str(out)) from None
    fresh = not resume and not files.holds_model(out)
    with _folder_taken_back(out, made), _owned(out), _no_half_made_model(fresh, model_file, checkpoint, metrics_file):
        learner.setup(demos)
        if resume:
            load_checkpoint(learner, checkpoint)
        info = {"format": MODEL_FORMAT, "learner": config.learner, "seed": config.seed, "hyperparameters": hyper,
                "scenario": world.scenario.resolved_yaml(), "demonstrations": demos.n_episodes,
                "shape": provenance.world_shape(world), "digests": digests}
        if forced or (saved or {}).get("forced"):
            info["forced"] = sorted(set((saved or {}).get("forced", [])) | set(forced))
        write_atomic(model_file, json.dumps(info, indent=2) + "\n")
        rows = read_metrics(metrics_file, learner.iteration)
        write_atomic(metrics_file, "".join(json.dumps(r) + "\n" for r in rows))
        _loop(world, learner, config, checkpoint, metrics_file, on_row, saved=learner.iteration if resume else None)
        if config.pictures:
            save_pictures(world, learner, demos, out)
    return learner


def _loop(world: World, learner: Learner, config: TrainConfig, checkpoint: Path, metrics_file: Path,
          on_row: Callable[[dict], None] | None, saved: int | None) -> None:
    """The iterations: a row each, a checkpoint every ``checkpoint_every`` and at the end.

    A first SIGINT or SIGTERM stops after the iteration in hand (saved); a second one, which may land
    inside a step with the parameters half updated, saves the last complete iteration instead. A
    non-finite loss or state stops training before anything of that iteration reaches a file.
    """
    policy = LearnerPolicy(learner, world)
    good, good_iteration = clone_tree(learner.state_dict()), learner.iteration
    bar = progress(total=config.iterations, initial=learner.iteration, desc=f"{config.learner}", unit="it",
                   disable=not config.progress, dynamic_ncols=True)
    try:
        with _interrupt_between_iterations() as interrupted, metrics_file.open("a") as log:
            while learner.iteration < config.iterations:
                start = time.perf_counter()
                stats = learner.train_step()
                state = learner.state_dict()
                _stop_if_non_finite(stats, state, learner.iteration, saved, checkpoint)
                row = {"iteration": learner.iteration, **{k: float(v) for k, v in stats.items()},
                       "seconds": time.perf_counter() - start}
                if config.eval_every and learner.iteration % config.eval_every == 0:
                    rates = evaluate_policy(world, policy, config.eval_episodes, config.seed)
                    row.update({k: rates[k] for k in (*world.scenario.metrics, *(f"expert_{m}" for m in world.scenario.metrics))})
                log.write(json.dumps(row) + "\n")
                log.flush()
                good, good_iteration = clone_tree(state), learner.iteration  # complete: its row is written
                if on_row:
                    on_row(row)
                bar.set_postfix(loglik=f"{row['log_likelihood']:.4f}", **(
                    {"help": f"{row['help_rate']:.2f}", "avoid_fail": f"{row['avoid_failure_rate']:.2f}"}
                    if "help_rate" in row else {}))
                bar.update(1)
                last = learner.iteration == config.iterations
                if last or interrupted or learner.iteration % config.checkpoint_every == 0:
                    save_state(good, checkpoint)
                    saved = good_iteration
                if interrupted:
                    raise TrainingInterrupted(saved, complete=True)
    except TrainingInterrupted:
        raise
    except KeyboardInterrupt:  # a second signal, inside a step: save the last complete iteration
        try:
            if saved != good_iteration:
                save_state(good, checkpoint)
                saved = good_iteration
        except KeyboardInterrupt:  # a third: the save was abandoned (atomically: the old file stays)
            raise TrainingInterrupted(saved, complete=False) from None
        raise TrainingInterrupted(saved, complete=True) from None
    finally:
        bar.close()
    if saved != learner.iteration:
        save_state(good, checkpoint)


def _stop_if_non_finite(stats: dict[str, Any], state: Any, iteration: int, saved: int | None, checkpoint: Path) -> None:
    bad = [key for key, value in stats.items() if not np.isfinite(float(value))] + non_finite(state)
    if bad:
        kept = f"the checkpoint keeps iteration {saved}" if saved is not None else "no checkpoint was saved"
        more = f" and {len(bad) - 1} more" if len(bad) > 1 else ""
        raise TrainingDiverged(f"training diverged at iteration {iteration} (non-finite {bad[0]}{more}); {kept} "
                               f"(try a smaller learning rate or beta)", file=str(checkpoint), field="--hp")


def _check_resume(saved: dict[str, Any], world: World, digests: dict[str, str], force: bool, source: str) -> list[str]:
    """Refuse to resume on other inputs than the model was trained on; returns what ``force`` let through."""
    shape = saved.get("shape")
    mismatch = provenance.shape_mismatch(shape, world) if isinstance(shape, dict) else None
    if mismatch:
        raise CheckpointError(f"--resume: the model was trained on {mismatch}", file=source, field="shape")
    what = {"demos": "demos differ from the ones", "scenario": "the scenario or norm files differ from the ones",
            "learner": "the learner settings differ from the ones"}
    recorded = saved.get("digests") if isinstance(saved.get("digests"), dict) else {}
    forced = []
    for key, text in what.items():
        if recorded.get(key) not in (None, digests[key]):
            if not force:
                raise CheckpointError(f"--resume: {text} this model was trained on (digest {str(recorded[key])[:16]}, "
                                      f"now {digests[key]}); pass --force to resume anyway", file=source, field=key)
            forced.append(key)
    return forced


def _claim_folder(out: Path, if_exists: str) -> None:
    """A fresh run's folder: free of other runs, and without a model unless ``reuse`` says so."""
    holder = lock_holder(out) if out.is_dir() else None
    if holder is not None:
        raise CheckpointError(f"in use by another run (pid {holder.get('pid')} on {holder.get('host')})",
                              file=str(out), field="--out")
    if if_exists == "reuse" or not any((out / name).exists() for name in MODEL_FILES):
        return
    if if_exists == "refuse":
        raise CheckpointError("already holds a model: add --resume to continue it, --overwrite to move it aside "
                              "and start afresh, or choose another --out", file=str(out), field="--out")
    aside = out.with_name(f"{out.name}.old-{time.strftime('%Y%m%d-%H%M%S')}")
    for n in range(1, 1000):
        if not aside.exists():
            break
        aside = out.with_name(f"{out.name}.old-{time.strftime('%Y%m%d-%H%M%S')}-{n}")
    try:
        out.rename(aside)
    except OSError as error:
        raise CheckpointError(f"cannot move the old model aside: {error.strerror or error}", file=str(out)) from None
    print(f"normsim: the old model in {out} was moved to {aside}", file=sys.stderr)


@contextlib.contextmanager
def _no_half_made_model(fresh: bool, model_file: Path, checkpoint: Path, metrics_file: Path):
    """A fresh run that fails (diverges, runs out of memory, is interrupted) before its first checkpoint
    takes back its model.json and metrics.jsonl: the folder must not read as holding a model."""
    try:
        yield
    except BaseException:
        if fresh and not checkpoint.exists():
            for path in (model_file, metrics_file):
                path.unlink(missing_ok=True)
        raise


@contextlib.contextmanager
def _folder_taken_back(out: Path, made: Path | None):
    """The folders this run made (``out`` up to ``made``, the topmost), where a failure left them empty (refused by the
    learner's setup, say), are removed: no trace of a refusal."""
    try:
        yield
    except BaseException:
        if made is not None:
            for folder in [out, *out.parents][:len(out.parents) - len(made.parents) + 1]:
                if not folder.is_dir() or any(folder.iterdir()):
                    break
                folder.rmdir()
        raise


@contextlib.contextmanager
def _owned(out: Path):
    """The folder's lock for the run's lifetime (``files.folder_lock``), refusals as CheckpointError."""
    lock = folder_lock(out)
    try:
        lock.__enter__()
    except FileRefused as error:
        raise CheckpointError(str(error), file=str(out), field="--out") from None
    try:
        yield
    finally:
        lock.__exit__(None, None, None)


@contextlib.contextmanager
def _interrupt_between_iterations():
    """Hold a first SIGINT or SIGTERM until the iteration in hand is done; a second one interrupts at once.

    Yields a list that is non-empty once a signal arrived. Outside the main thread nothing changes;
    SIGINT is held only where it is Python's KeyboardInterrupt, SIGTERM only where it has its
    default action (not ignored, no one else's handler).
    """
    caught: list[int] = []
    if threading.current_thread() is not threading.main_thread():
        yield caught
        return

    def hold(signum, frame):
        if caught:
            raise KeyboardInterrupt
        caught.append(signum)

    defaults = {signal.SIGINT: signal.default_int_handler, signal.SIGTERM: signal.SIG_DFL}
    taken = [s for s, default in defaults.items() if signal.getsignal(s) is default]
    for signum in taken:
        signal.signal(signum, hold)
    try:
        yield caught
    finally:
        for signum in taken:
            signal.signal(signum, defaults[signum])


def _check_config(config: TrainConfig) -> None:
    """Settings that would fail deep inside the loop (a modulo by zero, a rate of no episodes)."""
    checks = (("--iterations", config.iterations, 0), ("--checkpoint-every", config.checkpoint_every, 1),
              ("--eval-every", config.eval_every, 0), ("--eval-episodes", config.eval_episodes, 1 if config.eval_every else 0))
    for field, value, least in checks:
        if not isinstance(value, int) or value < least:
            raise NormsimError(f"must be an integer >= {least}, got {value!r}", field=field)
