"""The learning problem: what every planner and learner reads of a world, and nothing of its simulation.

A world exposes its robot's domain MDP once (states are robot cells, context
excluded) and a pure function from (state, context) to the activation
network's input, so that no learner re-derives geometry. Imports only numpy.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np


@dataclass(frozen=True)
class TabularMDP:
    """A deterministic domain MDP over the robot's cells.

    Invalid actions point back to their own state and are masked by ``valid``.
    Terminal states are absorbing: one self-loop action is valid there.
    """

    next_state: np.ndarray  # [S, A] int64
    valid: np.ndarray  # [S, A] bool, at least one True per row
    features: np.ndarray  # [S, D] float64, phi(s)
    feature_names: tuple[str, ...]
    cells: np.ndarray  # [S, 2] int64, (x, y) of each state
    terminal: np.ndarray  # [S] bool
    start: int
    gamma: float
    action_names: tuple[str, ...]

    @property
    def n_states(self) -> int:
        return self.next_state.shape[0]

    @property
    def n_actions(self) -> int:
        return self.next_state.shape[1]

    @property
    def n_features(self) -> int:
        return self.features.shape[1]


MODALITY_SIGN = {"obligation": 1, "prohibition": -1, "permission": 0}
SHORT_MODALITY = {"O": "obligation", "F": "prohibition", "P": "permission"}


def modality_sign(modality: str) -> int:
    """The sign a modality gives its sanction: +1 obligation, -1 prohibition, 0 permission (long or short name)."""
    return MODALITY_SIGN[SHORT_MODALITY.get(modality, modality)]


@dataclass(frozen=True)
class RewardSpec:
    """One reward function of a world: index 0 is the domain task, then one per norm instance."""

    name: str  # "domain" or "<norm_id>[<entity index>]"
    norm_id: str | None = None
    entity: int | None = None
    modality: str | None = None


ActivationFeatures = Callable[[np.ndarray, np.ndarray], np.ndarray]


@dataclass(frozen=True)
class ActivationBlock:
    """Columns of the activation input that describe the entities of one kind, ``width`` per entity.

    Columns ``column + i * width`` .. ``+ width`` are entity ``entity + i``'s (``i < count``), in the
    same index space as ``RewardSpec.entity``; every entity of the block has the same fields in the same order.
    """

    column: int
    entity: int
    count: int
    width: int


@dataclass(frozen=True)
class PlaceColumns:
    """Where a demonstration step's places of moving entities are, and the features that follow them.

    Columns ``column + 2 m`` and ``column + 2 m + 1`` of a step's context hold moving entity m's
    (x, y) then. Each pair in ``feature_columns`` is (a column d of ``mdp.features``, the moving
    entity m it follows): that column is ``feature_column(d, place[2])`` ([S]) with m at ``place``,
    not the tabulated one.
    """

    column: int
    count: int  # M
    feature_columns: tuple[tuple[int, int], ...]
    feature_column: Callable[[int, np.ndarray], np.ndarray]

    def of(self, contexts: np.ndarray) -> np.ndarray:
        """[T, M, 2] float64: the places in ``contexts`` [T, C]."""
        contexts = np.asarray(contexts).reshape(len(contexts), -1)
        return contexts[:, self.column:self.column + 2 * self.count].astype(np.float64).reshape(len(contexts), self.count, 2)


@dataclass(frozen=True)
class LearningProblem:
    """Everything a learner needs from a world, and nothing of its simulation."""

    mdp: TabularMDP
    rewards: tuple[RewardSpec, ...]  # K + 1
    beta: float  # the learner's Boltzmann temperature
    context_size: int  # C: length of a step's context vector
    activation_size: int  # F: length of the activation network's input
    activation_features: ActivationFeatures  # (states [T], contexts [T, C]) -> [T, F] float32
    feature_entities: tuple[int | None, ...] = ()  # per phi column: the entity it belongs to, or None if shared
    entity_reached: np.ndarray | None = None  # [N, S] bool: the robot reaches entity i's target in state s
    context_names: tuple[str, ...] = ()  # per entity, its context columns (C = N * len)
    activation_blocks: tuple[ActivationBlock, ...] = ()  # which activation columns describe which entity
    places: PlaceColumns | None = None  # moving entities' places in the contexts; None: every row is static

    @property
    def n_rewards(self) -> int:
        return len(self.rewards)
