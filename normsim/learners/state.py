"""Checkpoint helpers shared by the learners: copying state trees and checking what is loaded."""
from __future__ import annotations

from typing import Any

import torch
from torch import Tensor


def clone_tree(x: Any) -> Any:
    """A deep copy of tensors inside dicts / lists (optimiser states), for state dicts."""
    if isinstance(x, Tensor):
        return x.detach().clone()
    if isinstance(x, dict):
        return {k: clone_tree(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return type(x)(clone_tree(v) for v in x)
    return x


def maybe_clone(t: Tensor | None) -> Tensor | None:
    return None if t is None else t.detach().clone()


def comparable(hyperparameters: dict) -> dict:
    """Hyperparameters as saved (JSON turns tuples into lists) and as given compare equal."""
    return {k: tuple(v) if isinstance(v, list) else v for k, v in hyperparameters.items()}


def check_hyperparameters(saved: dict, ours: dict) -> None:
    theirs, mine = comparable(saved), comparable(ours)
    if theirs != mine:
        diff = sorted(k for k in set(theirs) | set(mine) if theirs.get(k) != mine.get(k))
        raise ValueError(f"state was saved with other hyperparameters: {', '.join(diff)}")


def check_optimizer_state(optimizer: torch.optim.Optimizer, saved: dict) -> None:
    """Refuse a saved optimiser state whose per-parameter tensors do not fit the parameters.

    torch's ``load_state_dict`` checks the number of groups and parameters only, so a
    misshapen moment (Adam's ``exp_avg``) would load and fail at the next step, far from
    its cause. Scalars (``step``) are exempt.
    """
    parameters = [p for group in optimizer.param_groups for p in group["params"]]
    for index, entry in saved.get("state", {}).items():
        if not isinstance(index, int) or not 0 <= index < len(parameters):
            raise ValueError(f"optimizer state for parameter {index!r}: there are {len(parameters)} parameters")
        for name, value in entry.items():
            if isinstance(value, Tensor) and value.dim() and value.shape != parameters[index].shape:
                raise ValueError(f"optimizer state {index}.{name} has shape {tuple(value.shape)}, "
                                 f"its parameter {tuple(parameters[index].shape)}")
