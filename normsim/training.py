"""Train any learner on demonstrations: progress, checkpoints, resume, curves and pictures.

A model folder holds:

    model.json        learner name, hyperparameters, seed, the scenario it was trained on
    checkpoint.pt     the learner's state_dict (written atomically; tensors and plain data only)
    metrics.jsonl     one row per iteration; every ``eval_every`` rows also carry the learned
                      policy's help and avoid-failure rates beside the expert's, on held-out episodes
    *.png             reward maps, activation along an episode, the training curve
"""
from __future__ import annotations

import json
import os
import tempfile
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
    if demos.contexts.shape[1] != world.context_size:
        problems.append(("contexts", f"{demos.contexts.shape[1]} context columns, the scenario has {world.context_size}"))
    if demos.n_steps and demos.states.max() >= mdp.n_states:
        problems.append(("states", f"state {demos.states.max()} outside the scenario's {mdp.n_states} states"))
    if demos.n_steps and demos.actions.max() >= mdp.n_actions:
        problems.append(("actions", f"action {demos.actions.max()} outside the scenario's {mdp.n_actions} actions"))
    if demos.n_steps and not mdp.valid[demos.states, demos.actions].all():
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
        learner.load_state_dict(state)
    except FileNotFoundError:
        raise CheckpointError("no checkpoint to resume from", file=str(path)) from None
    except Exception as error:
        raise CheckpointError(f"unreadable checkpoint ({type(error).__name__}: {error})", file=str(path)) from None


def _read_metrics(path: Path, upto: int) -> list[dict]:
    if not path.exists():
        return []
    rows = [json.loads(line) for line in path.read_text().splitlines() if line.strip()]
    return [row for row in rows if row["iteration"] <= upto]


def build_learner(world: World, name: str, seed: int, hyperparameters: dict[str, Any]) -> Learner:
    try:
        cls = get_learner(name)
    except ValueError as error:
        raise NormsimError(str(error), field="--learner") from None
    try:
        return cls(world.problem(), seed=seed, **hyperparameters)
    except TypeError as error:
        raise NormsimError(f"{name}: {error}", field="--hp") from None


def train(world: World, demos: Demonstrations, out: str | Path, config: TrainConfig, resume: bool = False,
          on_row: Callable[[dict], None] | None = None) -> Learner:
    """Train ``config.learner`` on ``demos``; writes the model folder ``out`` as it goes."""
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    check_demonstrations(demos, world)
    hyper = dict(config.hyperparameters)
    model_file, checkpoint, metrics_file = out / "model.json", out / "checkpoint.pt", out / "metrics.jsonl"
    if resume:
        saved = read_model_info(out)
        if saved["learner"] != config.learner or saved["seed"] != config.seed:
            raise CheckpointError(f"was trained as {saved['learner']} seed {saved['seed']}", file=str(model_file))
        hyper = saved["hyperparameters"]
    learner = build_learner(world, config.learner, config.seed, hyper)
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
        with metrics_file.open("a") as log:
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
                if learner.iteration % config.checkpoint_every == 0 or learner.iteration == config.iterations:
                    _save_checkpoint(learner, checkpoint)
    except KeyboardInterrupt:
        bar.close()
        _save_checkpoint(learner, checkpoint)  # the iteration in hand is complete: keep it
        raise
    bar.close()
    if not checkpoint.exists() or learner.iteration % config.checkpoint_every:
        _save_checkpoint(learner, checkpoint)
    if config.pictures:
        save_pictures(world, learner, demos, out)
    return learner


def read_model_info(folder: str | Path) -> dict[str, Any]:
    path = Path(folder) / "model.json"
    try:
        info = json.loads(path.read_text())
    except FileNotFoundError:
        raise CheckpointError("not a model folder (no model.json)", file=str(path)) from None
    except json.JSONDecodeError as error:
        raise CheckpointError(f"unreadable ({error})", file=str(path), line=error.lineno, col=error.colno) from None
    for key in ("format", "learner", "seed", "hyperparameters"):
        if key not in info:
            raise CheckpointError("missing", file=str(path), field=key)
    if info["format"] != MODEL_FORMAT:
        raise CheckpointError(f"format {info['format']}, expected {MODEL_FORMAT}", file=str(path), field="format")
    return info


def load_model(folder: str | Path, world: World) -> Learner:
    """A trained learner, rebuilt on ``world`` (which must match the one it was trained on)."""
    info = read_model_info(folder)
    learner = build_learner(world, info["learner"], info["seed"], info["hyperparameters"])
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
                         entity_cells=[tuple(c) for c in world.entity_cells.tolist()])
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
