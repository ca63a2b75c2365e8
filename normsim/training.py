"""Train any learner on demonstrations: progress, checkpoints, resume, curves and pictures.

A model folder holds:

    model.json        learner name, hyperparameters, seed, the scenario it was trained on, the world's
                      shape and the digests of the demonstrations, scenario + norm files and learner settings
    .lock             while a run owns the folder: its pid and host
    checkpoint.pt     the learner's state_dict (written atomically; tensors and plain data only)
    metrics.jsonl     one row per iteration; every ``eval_every`` rows also carry the learned
                      policy's help and avoid-failure rates beside the expert's, on held-out episodes
    *.png             reward maps, activation along an episode, the training curve
"""
from __future__ import annotations

import contextlib
import io
import json
import pickle
import re
import signal
import sys
import threading
import time
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch

from normsim import files, provenance
from normsim.core.demonstrations import Demonstrations, demonstration_problems
from normsim.errors import CheckpointError, DemonstrationsError, NormsimError
from normsim.evaluation.rollout import EVAL_SEED_OFFSET, LearnerPolicy, rollout
from normsim.files import FileRefused, folder_lock, lock_holder, read_regular, write_atomic
from normsim.learners import Learner, get_learner
from normsim.learners.state import clone_tree
from normsim.progress import progress
from normsim.worlds import World

MODEL_FORMAT = 1
MAX_MODEL_JSON_BYTES = 1024 * 1024
MAX_JSON_DEPTH = 64  # model.json nesting: json.loads recurses per level
MAX_CHECKPOINT_BYTES = 4 * 2**30
MAX_METRICS_BYTES = 256 * 2**20  # metrics.jsonl: a row per iteration of a few hundred bytes
MAX_NETWORK_GIB = 2.0  # a learner's networks with their gradients and optimiser state, estimated before one is built
# How train() treats a folder that already holds a model (unless resuming): the library's callers
# (sweeps, quickstart) reuse their own folders; `normsim train` refuses or moves the old one aside.
IF_EXISTS = ("reuse", "refuse", "overwrite")
MODEL_FILES = files.MODEL_FILES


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
    if not force and demos.scenario and demos.scenario != world.scenario.resolved_yaml():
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


def evaluate_policy(world: World, policy: Any, episodes: int, seed: int, progress: bool = False) -> dict[str, Any]:
    """The policy's and the expert's rates on the same held-out episodes (same human plans)."""
    eval_seed = seed + EVAL_SEED_OFFSET
    learned = rollout(world, policy, episodes=episodes, seed=eval_seed, progress=progress)
    expert = expert_rates(world, episodes, eval_seed)
    return {
        **{k: v for k, v in learned.metrics.items()},
        **{f"expert_{k}": expert[k] for k in learned.metrics},  # every declared metric, the expert's beside it
        "episodes": episodes,
        "norms": learned.norms,
        "expert_norms": expert["norms"],
    }


_EXPERT_RATES: dict[tuple[str, int, int], dict[str, Any]] = {}


def expert_rates(world: World, episodes: int, seed: int) -> dict[str, Any]:
    key = (world.scenario.resolved_yaml(), episodes, seed)
    if key not in _EXPERT_RATES:
        result = rollout(world, episodes=episodes, seed=seed)
        _EXPERT_RATES[key] = {**result.metrics, "norms": result.norms}
    return _EXPERT_RATES[key]


def _load_checkpoint(learner: Learner, path: Path) -> None:
    try:  # a regular file of bounded size, read without blocking (a FIFO is refused, not waited on)
        data = read_regular(path, MAX_CHECKPOINT_BYTES)
    except FileRefused as error:
        message = "no checkpoint to resume from" if str(error) == "no such file" else str(error)
        raise CheckpointError(message, file=str(path)) from None
    try:
        with warnings.catch_warnings():  # (torch warns about pickle protocols on stderr: the error below says it all)
            warnings.simplefilter("ignore")
            state = torch.load(io.BytesIO(data), weights_only=True)  # no pickled code: tensors and plain data only
    except pickle.UnpicklingError:  # (torch's advice, to load it with weights_only=False, is no advice for a stranger's file)
        raise CheckpointError("unreadable checkpoint: it holds objects other than tensors and plain data, which "
                              "normsim never loads", file=str(path)) from None
    except Exception as error:
        raise CheckpointError(f"unreadable checkpoint ({_brief(error)})", file=str(path)) from None
    poisoned = _non_finite(state)
    if poisoned:  # a garbled number would turn every probability into NaN later, far from the cause
        raise CheckpointError(f"non-finite values in {', '.join(poisoned[:3])}", file=str(path), field=poisoned[0])
    try:
        learner.load_state_dict(state)
    except Exception as error:
        raise CheckpointError(f"unreadable checkpoint ({_brief(error)})", file=str(path)) from None


def _brief(error: BaseException) -> str:
    """``Type: first line`` of an exception: torch's messages run to several paragraphs."""
    lines = [line.strip() for line in str(error).splitlines() if line.strip() and "weights_only" not in line]
    text = lines[0] if lines else ""
    return f"{type(error).__name__}: {text[:300]}" if text else type(error).__name__


def _non_finite(state: Any, name: str = "") -> list[str]:
    """The dotted names of the floating-point tensors in ``state`` that hold NaN or infinity."""
    if isinstance(state, torch.Tensor):
        finite = not state.is_floating_point() or bool(torch.isfinite(state).all())
        return [] if finite else [name or "state"]
    if isinstance(state, dict):
        return [bad for key, value in state.items() for bad in _non_finite(value, f"{name}.{key}" if name else str(key))]
    if isinstance(state, (list, tuple)):
        return [bad for i, value in enumerate(state) for bad in _non_finite(value, f"{name}[{i}]")]
    return []


def _read_metrics(path: Path, upto: int) -> list[dict]:
    """The rows up to iteration ``upto``; a last row cut short (a run killed mid-write) is dropped."""
    if not path.exists():
        return []
    try:  # a regular file of bounded size, read without blocking
        text = read_regular(path, MAX_METRICS_BYTES).decode("utf-8")
    except FileRefused as error:
        raise CheckpointError(str(error), file=str(path)) from None
    except (OSError, UnicodeDecodeError) as error:
        raise CheckpointError(f"unreadable metrics ({error})", file=str(path)) from None
    _check_json_depth(text, path)
    lines = text.split("\n")
    complete = lines[:-1]  # the text after the last newline is an unfinished row, or nothing
    rows = []
    for number, line in enumerate(complete, start=1):
        if not line.strip():
            continue
        try:
            row = json.loads(line)
        except json.JSONDecodeError as error:
            raise CheckpointError(f"unreadable row ({error.msg})", file=str(path), line=number, col=error.colno) from None
        if not isinstance(row, dict) or not isinstance(row.get("iteration"), int):
            raise CheckpointError("a row must be an object with an integer iteration", file=str(path), line=number, col=1)
        rows.append(row)
    return [row for row in rows if row["iteration"] <= upto]


def build_learner(world: World, name: str, seed: int, hyperparameters: dict[str, Any], source: str | None = None) -> Learner:
    """The learner ``name``; a bad name or hyperparameter is the command line's fault, or ``source``'s
    (the ``model.json`` they were read from) when given."""
    def fail(field: str, message: str) -> NormsimError:
        if source is None:
            return NormsimError(message, field=f"--{'learner' if field == 'learner' else 'hp'}")
        return CheckpointError(message, file=source, field=field)

    from normsim.learners.settings import unknown_setting

    try:
        cls = get_learner(name)
    except ValueError as error:
        raise fail("learner", str(error)) from None
    if not isinstance(hyperparameters, dict) or not all(isinstance(k, str) for k in hyperparameters):
        raise fail("hyperparameters", f"{name}: hyperparameters must map names to values, got {str(hyperparameters)[:120]}")
    unknown = unknown_setting(cls, hyperparameters)  # a typo named, with the valid names
    if unknown:
        raise fail("hyperparameters", f"{name}: {unknown}")
    refused = check_learner_settings(name, hyperparameters, fail)
    if refused is not None:
        raise refused
    hidden = hyperparameters.get("hidden", _defaults(cls).get("hidden"))
    if isinstance(hidden, (list, tuple)) and hidden:
        gib = network_gib(world.problem(), [int(h) for h in hidden])
        if gib > MAX_NETWORK_GIB:
            raise fail("hyperparameters", f"{name}: hidden: layers {list(hidden)[:4]} would need ~{gib:,.1f} GiB for the "
                                          f"networks and their training state, more than the {MAX_NETWORK_GIB:g} GiB allowed")
    try:
        return cls(world.problem(), seed=seed, **hyperparameters)
    except (TypeError, ValueError) as error:  # an unknown name, or a value the learner refuses
        raise fail("hyperparameters", f"{name}: {error}") from None


def check_learner_settings(name: str, hyperparameters: dict[str, Any],
                           fail: Callable[[str, str], NormsimError] | None = None) -> NormsimError | None:
    """A known learner and hyperparameters of the types and ranges it takes (checked without a world,
    as a sweep does before its first job); the error to raise, or None."""
    fail = fail or (lambda field, message: NormsimError(message, field=f"--{'learner' if field == 'learner' else 'hp'}"))
    try:
        cls = get_learner(name)
    except ValueError as error:
        return fail("learner", str(error))
    defaults = _defaults(cls)
    for key, value in hyperparameters.items():
        problem = _hyperparameter_problem(key, value, defaults[key]) if key in defaults else None
        if problem:
            return fail("hyperparameters", f"{name}: {key}: {problem}")
    return None


def network_gib(problem: Any, hidden: list[int]) -> float:
    """An upper estimate of a network's memory with ``hidden`` layers: weights, gradients and two Adam moments
    in float64, the input as wide as the state one-hot, context and activation input together."""
    inputs = problem.mdp.n_states + problem.context_size + problem.activation_size
    outputs = problem.n_rewards + problem.mdp.n_actions
    sizes = [inputs, *hidden, outputs]
    parameters = sum((a + 1) * b for a, b in zip(sizes, sizes[1:]))
    return 4 * 8 * parameters / 2**30


# Hyperparameters are checked against the type of their default in the learner's constructor,
# and these ranges by name (a learner would otherwise fail deep inside training, or not at all).
_POSITIVE = ("lr", "tol", "delta", "r_max", "std", "pseudo_count", "max_gib")  # name starts or ends so: > 0
_AT_LEAST_ONE = ("iter", "size", "states", "step", "rounds", "hidden")  # integers >= 1
_NON_NEGATIVE = ("l2", "anderson", "pseudo_count")


def _defaults(cls: type) -> dict[str, Any]:
    """Every setting of the learner (its constructors' keywords) with its default."""
    from normsim.learners.settings import learner_settings

    return {setting.name: setting.default for setting in learner_settings(cls)}


def _hyperparameter_problem(key: str, value: Any, default: Any) -> str | None:
    """Why ``value`` is no valid ``key`` (whose default is ``default``), or None."""
    def number_problem(x: Any, integer: bool) -> str | None:
        if isinstance(x, bool) or not isinstance(x, (int, float)) or (integer and not isinstance(x, int)):
            return f"must be {'an integer' if integer else 'a number'}, got {str(x)[:40]!r}"
        if not np.isfinite(x):
            return f"must be finite, got {x}"
        if any(key.startswith(w) or key.endswith(w) for w in _AT_LEAST_ONE) and integer and x < 1:
            return f"must be >= 1, got {x}"
        if any(key.startswith(w) or key.endswith(w) for w in _POSITIVE) and x <= 0:
            return f"must be > 0, got {x}"
        if key in _NON_NEGATIVE and x < 0:
            return f"must be >= 0, got {x}"
        return None

    if default == "auto":  # a setting chosen by the world's shape, or given: the learner checks which values it takes
        return None
    if isinstance(default, bool):
        return None if isinstance(value, bool) else f"must be true or false, got {str(value)[:40]!r}"
    if isinstance(default, (int, float)):
        return number_problem(value, integer=isinstance(default, int))
    if isinstance(default, tuple):
        if not isinstance(value, (list, tuple)) or not value:
            return f"must be a non-empty list, got {str(value)[:40]!r}"
        return next((p for p in (number_problem(v, isinstance(default[0], int) if default else False) for v in value) if p), None)
    if isinstance(default, str) and not isinstance(value, str):
        return f"must be text, got {str(value)[:40]!r}"
    return None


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
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:  # an unwritable place, or a file by that name
        raise CheckpointError(f"cannot make the model folder: {error.strerror or error}", file=str(out)) from None
    fresh = not resume and not files.holds_model(out)
    with _owned(out), _no_half_made_model(fresh, model_file, checkpoint, metrics_file):
        learner.setup(demos)
        if resume:
            _load_checkpoint(learner, checkpoint)
        info = {"format": MODEL_FORMAT, "learner": config.learner, "seed": config.seed, "hyperparameters": hyper,
                "scenario": world.scenario.resolved_yaml(), "demonstrations": demos.n_episodes,
                "shape": provenance.world_shape(world), "digests": digests}
        if forced or (saved or {}).get("forced"):
            info["forced"] = sorted(set((saved or {}).get("forced", [])) | set(forced))
        write_atomic(model_file, json.dumps(info, indent=2) + "\n")
        rows = _read_metrics(metrics_file, learner.iteration)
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
                    _save_state(good, checkpoint)
                    saved = good_iteration
                if interrupted:
                    raise TrainingInterrupted(saved, complete=True)
    except TrainingInterrupted:
        raise
    except KeyboardInterrupt:  # a second signal, inside a step: save the last complete iteration
        try:
            if saved != good_iteration:
                _save_state(good, checkpoint)
                saved = good_iteration
        except KeyboardInterrupt:  # a third: the save was abandoned (atomically: the old file stays)
            raise TrainingInterrupted(saved, complete=False) from None
        raise TrainingInterrupted(saved, complete=True) from None
    finally:
        bar.close()
    if saved != learner.iteration:
        _save_state(good, checkpoint)


def _stop_if_non_finite(stats: dict[str, Any], state: Any, iteration: int, saved: int | None, checkpoint: Path) -> None:
    bad = [key for key, value in stats.items() if not np.isfinite(float(value))] + _non_finite(state)
    if bad:
        kept = f"the checkpoint keeps iteration {saved}" if saved is not None else "no checkpoint was saved"
        more = f" and {len(bad) - 1} more" if len(bad) > 1 else ""
        raise TrainingDiverged(f"training diverged at iteration {iteration} (non-finite {bad[0]}{more}); {kept} "
                               f"(try a smaller learning rate or beta)", file=str(checkpoint), field="--hp")


def _save_state(state: Any, path: Path) -> None:
    write_atomic(path, lambda tmp: torch.save(state, tmp))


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


# model.json keys and the types they must have (bool is no seed or format, though Python says it is an int).
_MODEL_KEYS: dict[str, type] = {"format": int, "learner": str, "seed": int, "hyperparameters": dict}


def read_model_info(folder: str | Path) -> dict[str, Any]:
    path = Path(folder) / "model.json"
    if not path.exists() and not path.is_symlink():
        raise CheckpointError("not a model folder (no model.json)", file=str(path))
    try:
        text = read_regular(path, MAX_MODEL_JSON_BYTES).decode("utf-8")
        _check_json_depth(text, path)
        info = json.loads(text)
    except FileRefused as error:
        raise CheckpointError(str(error), file=str(path)) from None
    except json.JSONDecodeError as error:
        raise CheckpointError(f"unreadable ({error.msg})", file=str(path), line=error.lineno, col=error.colno) from None
    except UnicodeDecodeError as error:
        raise CheckpointError(f"not UTF-8 text ({error.reason} at byte {error.start})", file=str(path)) from None
    except OSError as error:
        raise CheckpointError(f"cannot read file: {error.strerror}", file=str(path)) from None
    if not isinstance(info, dict):
        raise CheckpointError(f"must be a JSON object, found {type(info).__name__}", file=str(path))
    for key, kind in _MODEL_KEYS.items():
        if key not in info:
            raise CheckpointError("missing", file=str(path), field=key)
        if not isinstance(info[key], kind) or isinstance(info[key], bool):
            raise CheckpointError(f"must be {kind.__name__}, found {info[key]!r}", file=str(path), field=key)
    if info["format"] != MODEL_FORMAT:
        raise CheckpointError(f"format {info['format']}, expected {MODEL_FORMAT}", file=str(path), field="format")
    return info


def _check_json_depth(text: str, path: Path) -> None:
    """Refuse JSON nested deeper than MAX_JSON_DEPTH (counted on the brackets outside strings, without recursion)."""
    depth = 0
    for found in re.finditer(r'"(?:[^"\\]|\\.)*"|[\[\]{}]', text):
        bracket = found[0]
        if bracket in "[{":
            depth += 1
            if depth > MAX_JSON_DEPTH:
                line = text.count("\n", 0, found.start()) + 1
                col = found.start() - (text.rfind("\n", 0, found.start()) + 1) + 1
                raise CheckpointError(f"nested more than {MAX_JSON_DEPTH} deep", file=str(path), line=line, col=col)
        elif bracket in "]}":
            depth -= 1


def load_model(folder: str | Path, world: World) -> Learner:
    """A trained learner, rebuilt on ``world`` (which must have the shape of the one it was trained on)."""
    info = read_model_info(folder)
    shape = info.get("shape")
    mismatch = provenance.shape_mismatch(shape, world) if isinstance(shape, dict) else None
    if mismatch:
        raise CheckpointError(f"the model was trained on {mismatch}", file=str(Path(folder) / "model.json"), field="shape")
    learner = build_learner(world, info["learner"], info["seed"], info["hyperparameters"], source=str(Path(folder) / "model.json"))
    _load_checkpoint(learner, Path(folder) / "checkpoint.pt")
    return learner


def scenario_changed(folder: str | Path, world: World) -> bool:
    """Whether ``world``'s scenario or norm files differ from those the model was trained on (same shape)."""
    digests = read_model_info(folder).get("digests")
    recorded = digests.get("scenario") if isinstance(digests, dict) else None
    return recorded is not None and recorded != provenance.scenario_digest(world.scenario)


def save_pictures(world: World, learner: Learner, demos: Demonstrations, out: Path) -> list[Path]:
    """Reward maps of every reward function, the activation along one episode, the training curve."""
    from normsim.viz import plot_activation, plot_reward_maps, plot_training_curve

    from normsim.readout import reward_labels

    grid, names = world.scenario.grid, [r.name for r in world.rewards]
    saved = []
    try:
        rewards = learner.rewards()
        maps = rewards.reshape(len(names), grid.height, grid.width).transpose(0, 2, 1)
        # each panel named by the norm target its function pays, not by its slot (slots are interchangeable)
        plot_reward_maps(maps, reward_labels(world, rewards), out / "reward_maps.png", goal_cells=world.scenario.domain.goal,
                         entity_cells={k.name: k.cells.tolist() for k in world.kinds.values() if not k.spec.moves})
        saved.append(out / "reward_maps.png")
    except NotImplementedError:
        pass
    try:
        episode = int(np.argmax(np.diff(demos.offsets)))  # the longest demonstration shows most switches
        steps = slice(demos.offsets[episode], demos.offsets[episode + 1])
        plot_activation(learner.activations(demos.states[steps], demos.contexts[steps]), names,
                        out / "activation.png", title=f"learned activation along demonstration {episode}")
        saved.append(out / "activation.png")
    except NotImplementedError:
        pass
    rows = _read_metrics(out / "metrics.jsonl", learner.iteration)
    if rows:
        plot_training_curve(rows, out / "training_curve.png", title=f"{learner.name} on {world.scenario.name}")
        saved.append(out / "training_curve.png")
    return saved
