"""Train any learner on demonstrations: progress, checkpoints, resume, curves and pictures.

A model folder holds:

    model.json        learner name, hyperparameters, seed, the scenario it was trained on
    checkpoint.pt     the learner's state_dict (written atomically; tensors and plain data only)
    metrics.jsonl     one row per iteration; every ``eval_every`` rows also carry the learned
                      policy's help and avoid-failure rates beside the expert's, on held-out episodes
    *.png             reward maps, activation along an episode, the training curve
"""
from __future__ import annotations

import contextlib
import json
import os
import signal
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

import numpy as np
import torch
from tqdm.auto import tqdm

from normsim.demos import Demonstrations
from normsim.errors import CheckpointError, DemonstrationsError, NormsimError
from normsim.evaluation.rollout import LearnerPolicy, rollout
from normsim.learners import Learner, get_learner
from normsim.ontology import write_atomic
from normsim.worlds import World

MODEL_FORMAT = 1
# Held-out evaluation episodes use their own seed stream, never the demonstrations'.
EVAL_SEED_OFFSET = 1_000_003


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
    mdp = world.mdp
    problems = []
    if not demos.n_steps:
        problems.append(("states", f"no steps to learn from ({demos.n_episodes} episodes, all empty)"))
    if demos.contexts.ndim != 2 or demos.contexts.shape[1] != world.context_size:
        columns = demos.contexts.shape[1] if demos.contexts.ndim == 2 else demos.contexts.shape
        problems.append(("contexts", f"{columns} context columns, the scenario has {world.context_size}"))
    for key, size in (("states", mdp.n_states), ("actions", mdp.n_actions)):
        values = getattr(demos, key)
        if demos.n_steps and (values.min() < 0 or values.max() >= size):
            bad = values.max() if values.max() >= size else values.min()
            problems.append((key, f"{key[:-1]} {bad} outside the scenario's {size} {key}"))
    if not problems and not mdp.valid[demos.states, demos.actions].all():  # (indices checked above)
        problems.append(("actions", "some actions are invalid in their states: demonstrations of another scenario?"))
    if problems:
        field, message = problems[0]
        raise DemonstrationsError(f"{message} (made with a different scenario or --objects?)", file=source, field=field)


def evaluate_policy(world: World, policy: Any, episodes: int, seed: int, progress: bool = False) -> dict[str, Any]:
    """The policy's and the expert's rates on the same held-out episodes (same human plans)."""
    eval_seed = seed + EVAL_SEED_OFFSET
    learned = rollout(world, policy, episodes=episodes, seed=eval_seed, progress=progress)
    expert = expert_rates(world, episodes, eval_seed)
    return {
        **{k: v for k, v in learned.metrics.items()},
        "expert_help_rate": expert["help_rate"],
        "expert_avoid_failure_rate": expert["avoid_failure_rate"],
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


def _save_checkpoint(learner: Learner, path: Path) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    os.close(fd)
    try:
        torch.save(learner.state_dict(), tmp)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def _load_checkpoint(learner: Learner, path: Path) -> None:
    try:
        state = torch.load(path, weights_only=True)  # no pickled code: tensors and plain data only
    except FileNotFoundError:
        raise CheckpointError("no checkpoint to resume from", file=str(path)) from None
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
    lines = [line.strip() for line in str(error).splitlines() if line.strip()]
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
    try:
        text = path.read_bytes().decode("utf-8")
    except (OSError, UnicodeDecodeError) as error:
        raise CheckpointError(f"unreadable metrics ({error})", file=str(path)) from None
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

    try:
        cls = get_learner(name)
    except ValueError as error:
        raise fail("learner", str(error)) from None
    if not isinstance(hyperparameters, dict) or not all(isinstance(k, str) for k in hyperparameters):
        raise fail("hyperparameters", f"{name}: hyperparameters must map names to values, got {hyperparameters!r}")
    try:
        return cls(world.problem(), seed=seed, **hyperparameters)
    except (TypeError, ValueError) as error:  # an unknown name, or a value the learner refuses
        raise fail("hyperparameters", f"{name}: {error}") from None


def train(world: World, demos: Demonstrations, out: str | Path, config: TrainConfig, resume: bool = False,
          on_row: Callable[[dict], None] | None = None) -> Learner:
    """Train ``config.learner`` on ``demos``; writes the model folder ``out`` as it goes."""
    _check_config(config)
    out = Path(out)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:  # an unwritable place, or a file by that name
        raise CheckpointError(f"cannot make the model folder: {error.strerror or error}", file=str(out)) from None
    check_demonstrations(demos, world)
    hyper = dict(config.hyperparameters)
    model_file, checkpoint, metrics_file = out / "model.json", out / "checkpoint.pt", out / "metrics.jsonl"
    if resume:
        saved = read_model_info(out)
        if saved["learner"] != config.learner or saved["seed"] != config.seed:
            raise CheckpointError(f"was trained as {saved['learner']} seed {saved['seed']}", file=str(model_file))
        hyper = saved["hyperparameters"]
    learner = build_learner(world, config.learner, config.seed, hyper, source=str(model_file) if resume else None)
    learner.setup(demos)
    if resume:
        _load_checkpoint(learner, checkpoint)
    info = {"format": MODEL_FORMAT, "learner": config.learner, "seed": config.seed, "hyperparameters": hyper,
            "scenario": world.scenario.resolved_yaml(), "demonstrations": demos.n_episodes}
    write_atomic(model_file, json.dumps(info, indent=2) + "\n")
    rows = _read_metrics(metrics_file, learner.iteration)
    write_atomic(metrics_file, "".join(json.dumps(r) + "\n" for r in rows))
    policy = LearnerPolicy(learner, world)
    bar = tqdm(total=config.iterations, initial=learner.iteration, desc=f"{config.learner}", unit="it",
               disable=not config.progress, dynamic_ncols=True)
    try:
        with _interrupt_between_iterations() as interrupted, metrics_file.open("a") as log:
            while learner.iteration < config.iterations:
                start = time.perf_counter()
                stats = learner.train_step()
                row = {"iteration": learner.iteration, **{k: float(v) for k, v in stats.items()},
                       "seconds": time.perf_counter() - start}
                if config.eval_every and learner.iteration % config.eval_every == 0:
                    rates = evaluate_policy(world, policy, config.eval_episodes, config.seed)
                    row.update({k: rates[k] for k in ("help_rate", "avoid_failure_rate", "expert_help_rate",
                                                      "expert_avoid_failure_rate")})
                log.write(json.dumps(row) + "\n")
                log.flush()
                if on_row:
                    on_row(row)
                bar.set_postfix(loglik=f"{row['log_likelihood']:.4f}", **(
                    {"help": f"{row['help_rate']:.2f}", "avoid_fail": f"{row['avoid_failure_rate']:.2f}"}
                    if "help_rate" in row else {}))
                bar.update(1)
                due = learner.iteration % config.checkpoint_every == 0 or learner.iteration == config.iterations
                if due or interrupted:
                    _save_checkpoint(learner, checkpoint)
                if interrupted:
                    raise KeyboardInterrupt
    except KeyboardInterrupt:
        # A first Ctrl-C stops after the iteration in hand, saved above. Any other KeyboardInterrupt
        # (a second Ctrl-C) may land inside a step, with the parameters half updated: saving them would
        # make --resume diverge, so the checkpoint on disk (the last complete one) is left as it is.
        bar.close()
        raise
    bar.close()
    if not checkpoint.exists() or learner.iteration % config.checkpoint_every:
        _save_checkpoint(learner, checkpoint)
    if config.pictures:
        save_pictures(world, learner, demos, out)
    return learner


@contextlib.contextmanager
def _interrupt_between_iterations():
    """Hold a first SIGINT until the iteration in hand is done; a second one interrupts at once.

    Yields a list that is non-empty once a SIGINT arrived. Outside the main thread, or when SIGINT
    is not Python's KeyboardInterrupt (ignored, or someone else's handler), nothing changes.
    """
    caught: list[int] = []
    if threading.current_thread() is not threading.main_thread() or signal.getsignal(signal.SIGINT) is not signal.default_int_handler:
        yield caught
        return

    def hold(signum, frame):
        if caught:
            raise KeyboardInterrupt
        caught.append(signum)

    signal.signal(signal.SIGINT, hold)
    try:
        yield caught
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)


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
    try:
        info = json.loads(path.read_bytes().decode("utf-8"))
    except FileNotFoundError:
        raise CheckpointError("not a model folder (no model.json)", file=str(path)) from None
    except json.JSONDecodeError as error:
        raise CheckpointError(f"unreadable ({error})", file=str(path), line=error.lineno, col=error.colno) from None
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


def load_model(folder: str | Path, world: World) -> Learner:
    """A trained learner, rebuilt on ``world`` (which must match the one it was trained on)."""
    info = read_model_info(folder)
    learner = build_learner(world, info["learner"], info["seed"], info["hyperparameters"], source=str(Path(folder) / "model.json"))
    _load_checkpoint(learner, Path(folder) / "checkpoint.pt")
    return learner


def save_pictures(world: World, learner: Learner, demos: Demonstrations, out: Path) -> list[Path]:
    """Reward maps of every reward function, the activation along one episode, the training curve."""
    from normsim.viz import plot_activation, plot_reward_maps, plot_training_curve

    grid, names = world.scenario.grid, [r.name for r in world.rewards]
    saved = []
    try:
        maps = learner.rewards().reshape(len(names), grid.height, grid.width).transpose(0, 2, 1)
        plot_reward_maps(maps, names, out / "reward_maps.png", goal_cells=world.scenario.domain.goal,
                         entity_cells=[tuple(c) for c in world.fixed_cells.tolist()])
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
