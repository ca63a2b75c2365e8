"""The model folder's format: ``model.json``, ``checkpoint.pt``, ``metrics.jsonl``, read with bounds.

A model folder holds:

    model.json        learner name, hyperparameters, seed, the scenario it was trained on, the world's
                      shape and the digests of the demonstrations, scenario + norm files and learner settings
    .lock             while a run owns the folder: its pid and host
    checkpoint.pt     the learner's state_dict (written atomically; tensors and plain data only)
    metrics.jsonl     one row per iteration; every ``eval_every`` rows also carry the learned
                      policy's help and avoid-failure rates beside the expert's, on held-out episodes
    *.png             reward maps, activation along an episode, the training curve (``pictures``)
"""
from __future__ import annotations

import io
import json
import pickle
import re
import warnings
from pathlib import Path
from typing import Any

import torch

from normsim import files, provenance
from normsim.errors import CheckpointError
from normsim.files import FileRefused, read_regular, write_atomic
from normsim.learners import Learner
from normsim.training.hyperparameters import build_learner
from normsim.worlds import World

MODEL_FORMAT = 1
MAX_MODEL_JSON_BYTES = 1024 * 1024
MAX_JSON_DEPTH = 64  # model.json nesting: json.loads recurses per level
MAX_CHECKPOINT_BYTES = 4 * 2**30
MAX_METRICS_BYTES = 256 * 2**20  # metrics.jsonl: a row per iteration of a few hundred bytes
MODEL_FILES = files.MODEL_FILES


def load_checkpoint(learner: Learner, path: Path) -> None:
    """Load ``checkpoint.pt`` into ``learner``: tensors and plain data only, every float finite."""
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
    poisoned = non_finite(state)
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


def non_finite(state: Any, name: str = "") -> list[str]:
    """The dotted names of the floating-point tensors in ``state`` that hold NaN or infinity."""
    if isinstance(state, torch.Tensor):
        finite = not state.is_floating_point() or bool(torch.isfinite(state).all())
        return [] if finite else [name or "state"]
    if isinstance(state, dict):
        return [bad for key, value in state.items() for bad in non_finite(value, f"{name}.{key}" if name else str(key))]
    if isinstance(state, (list, tuple)):
        return [bad for i, value in enumerate(state) for bad in non_finite(value, f"{name}[{i}]")]
    return []


def read_metrics(path: Path, upto: int) -> list[dict]:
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


def save_state(state: Any, path: Path) -> None:
    """``checkpoint.pt``, written atomically (a reader sees the old file or the new one)."""
    write_atomic(path, lambda tmp: torch.save(state, tmp))


# model.json keys and the types they must have (bool is no seed or format, though Python says it is an int).
_MODEL_KEYS: dict[str, type] = {"format": int, "learner": str, "seed": int, "hyperparameters": dict}


def read_model_info(folder: str | Path) -> dict[str, Any]:
    """``model.json``, read with bounds and its keys' types checked."""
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
    load_checkpoint(learner, Path(folder) / "checkpoint.pt")
    return learner


def scenario_changed(folder: str | Path, world: World) -> bool:
    """Whether ``world``'s scenario or norm files differ from those the model was trained on (same shape)."""
    digests = read_model_info(folder).get("digests")
    recorded = digests.get("scenario") if isinstance(digests, dict) else None
    return recorded is not None and recorded != provenance.scenario_digest(world.scenario)
