"""CNIRL's activation networks: standardised inputs ``[F, B]`` (steps last) to logits ``[K+1, B]``.

* ``joint`` (the paper's): one MLP over the whole activation input, an output per reward function.
  Its size is fixed by N: at 20 guests a 10-unit layer must carry which of 20 guests want a drink.
* ``per_entity``: per kind the robot sees, one MLP reads one entity's columns and a summary of
  the room (per kind, the mean of its entities' columns and a smooth maximum over them of a few
  learnt functions: "how near is the nearest guest who asks") and scores each norm bound to the
  kind for that entity; the same MLP runs on every entity of the kind, and the softmax over the
  K + 1 scores picks. Its parameters do not grow with N, and "serve the guest who asks, if no
  one who asks is nearer" is one function of one guest, learnt from every guest's steps. It
  reads which norm each function belongs to and which columns describe which entity
  (``LearningProblem.activation_blocks``): structure the baselines are not given. Pair it with
  CNIRL's ``structured=True`` (function k then rewards only its own entity's features, the one
  whose columns score it); without it, the K + 1 interchangeable rewards can settle on other
  entities than the ones that score them (party, 20 guests, 3 seeds: help 0.54-0.73 without it,
  0.70-0.73 with it; README, "Compliance at scale").
"""
from __future__ import annotations

import numpy as np
import torch
from torch import Tensor

from normsim.core.problem import ActivationBlock, RewardSpec

NONLINEARITIES = {"tanh": torch.nn.Tanh, "relu": torch.nn.ReLU}
ACTIVATIONS = ("joint", "per_entity")
SUMMARY = 8  # learnt functions per kind whose smooth maximum over the entities tells every score of the others


def mlp(sizes: tuple[int, ...], nonlinearity: str, dtype: torch.dtype, generator: torch.Generator) -> torch.nn.Sequential:
    """Linear layers of ``sizes`` with ``nonlinearity`` between them, initialised from ``generator``
    (PyTorch's default ranges, so a seed fixes the network)."""
    layers: list[torch.nn.Module] = []
    for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:])):
        lin = torch.nn.Linear(a, b, dtype=dtype)
        bound = 1.0 / np.sqrt(a) if a else 0.0
        with torch.no_grad():
            lin.weight.uniform_(-bound, bound, generator=generator)
            lin.bias.uniform_(-bound, bound, generator=generator)
        layers.append(lin)
        if i < len(sizes) - 2:
            layers.append(NONLINEARITIES[nonlinearity]())
    return torch.nn.Sequential(*layers)


def mlp_T(network: torch.nn.Sequential, h: Tensor) -> Tensor:
    """``network`` applied to columns: ``[in, B] -> [out, B]`` (one addmm a layer, steps last)."""
    for layer in network:
        h = torch.addmm(layer.bias.unsqueeze(1), layer.weight, h) if isinstance(layer, torch.nn.Linear) else layer(h)
    return h


def tied_moments(x: Tensor, blocks: tuple[ActivationBlock, ...]) -> tuple[Tensor, Tensor]:
    """Per column mean and std of ``x [T, F]``, pooled over the entities of each block, so that one
    field (a guest's distance) is scaled alike for every entity and a shared network reads it alike."""
    mean, std = x.mean(0), x.std(0, unbiased=False)
    for b in blocks:
        part = x[:, b.column:b.column + b.count * b.width].reshape(len(x), b.count, b.width)
        columns = slice(b.column, b.column + b.count * b.width)
        mean[columns] = part.mean((0, 1)).repeat(b.count)
        std[columns] = part.std((0, 1), unbiased=False).repeat(b.count)
    return mean, std


class EntityActivation(torch.nn.Module):
    """The ``per_entity`` network (module docstring): logits ``[K+1, B]`` from inputs ``[F, B]``.

    Per block (a kind the robot sees), one MLP from an entity's ``width`` columns and the room's
    summary to one score per norm bound to every entity of the kind, run on each entity of the block;
    one more MLP from the summary scores the rest (the domain task, global norms, norms on kinds the
    robot does not see). The summary, per block: the mean of its entities' columns and a smooth
    maximum (log-mean-exp) over its entities of ``SUMMARY`` learnt linear functions of their columns,
    so a score can compare its entity with the others ("the nearest of the guests who ask").
    """

    def __init__(self, rewards: tuple[RewardSpec, ...], blocks: tuple[ActivationBlock, ...], hidden: tuple[int, ...],
                 nonlinearity: str, dtype: torch.dtype, generator: torch.Generator) -> None:
        super().__init__()
        if not any(b.count for b in blocks):
            raise ValueError("activation='per_entity' needs a problem that declares its activation_blocks")
        self.blocks = blocks = tuple(b for b in blocks if b.count)
        self.summaries = torch.nn.ModuleList(mlp((b.width, SUMMARY), nonlinearity, dtype, generator) for b in blocks)
        n_pooled = sum(b.width + SUMMARY for b in blocks)
        position: dict[int, int] = {}  # reward -> its row in the concatenated scores
        self.kind_networks = torch.nn.ModuleList()
        self._scored: list[ActivationBlock] = []  # the blocks with a network, in its order
        for b in blocks:
            by_norm: dict[str, dict[int, int]] = {}  # norm -> {entity of the block: reward}
            for k, spec in enumerate(rewards):
                if spec.norm_id is not None and spec.entity is not None and 0 <= spec.entity - b.entity < b.count:
                    by_norm.setdefault(spec.norm_id, {})[spec.entity - b.entity] = k
            norms = [instances for instances in by_norm.values() if len(instances) == b.count]
            offset = len(position)
            for j, instances in enumerate(norms):
                position.update({k: offset + j * b.count + i for i, k in instances.items()})
            if norms:
                self._scored.append(b)
                self.kind_networks.append(mlp((b.width + n_pooled, *hidden, len(norms)), nonlinearity, dtype, generator))
        rest = [k for k in range(len(rewards)) if k not in position]  # the domain at least
        self.room_network = mlp((n_pooled, *hidden, len(rest)), nonlinearity, dtype, generator)
        position.update({k: len(position) + r for r, k in enumerate(rest)})
        self._order = torch.as_tensor([position[k] for k in range(len(rewards))])

    def forward(self, inputs_T: Tensor) -> Tensor:
        B = inputs_T.shape[1]
        entities = {b: _entity_columns(inputs_T, b) for b in self.blocks}  # [width, count * B] each
        pooled = torch.cat([self._summary(entities[b], b, summary) for b, summary in zip(self.blocks, self.summaries)])
        parts = []
        for b, network in zip(self._scored, self.kind_networks):
            own = entities[b]
            first = network[0]  # split: the pooled half once per step, not once per entity
            h = (first.weight[:, :b.width] @ own).reshape(-1, b.count, B) + torch.addmm(
                first.bias.unsqueeze(1), first.weight[:, b.width:], pooled).unsqueeze(1)
            parts.append(mlp_T(network[1:], h.reshape(-1, b.count * B)).reshape(-1, B))  # row j * count + i
        parts.append(mlp_T(self.room_network, pooled))
        return torch.cat(parts).index_select(0, self._order)

    @staticmethod
    def _summary(own: Tensor, block: ActivationBlock, summary: torch.nn.Sequential) -> Tensor:
        """``[width + SUMMARY, B]``: the block's mean columns and the log-mean-exp of the learnt functions."""
        B = own.shape[1] // block.count
        mean = own.reshape(block.width, block.count, B).mean(1)
        smooth_max = torch.logsumexp(mlp_T(summary, own).reshape(SUMMARY, block.count, B), dim=1) - np.log(block.count)
        return torch.cat([mean, smooth_max])


def _entity_columns(inputs_T: Tensor, block: ActivationBlock) -> Tensor:
    """The block's columns as ``[width, count * B]``: entity-major, each entity a run of B steps."""
    B = inputs_T.shape[1]
    own = inputs_T[block.column:block.column + block.count * block.width].reshape(block.count, block.width, B)
    return own.transpose(0, 1).reshape(block.width, block.count * B)
