"""Reading a learned model's reward functions by the norm targets they pay (``export-norms`` and the reward maps).

A learner's K + 1 reward slots are anonymous (with CNIRL's ``structured=false`` they are interchangeable),
so they are read by what they pay: each learned reward is regressed on the domain reward and every
*target map* of the original norm file (one per distinct (kind, applies, target) "form", per entity).
``normsim.export`` writes a norm file from that read-out; ``reward_labels`` names reward-map panels by it.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from normsim.ontology import Norm
    from normsim.worlds import World

SIGNED = ("obligation", "prohibition")  # the modalities a reward can be read as (sign from modality_sign)


# --- held-out data ------------------------------------------------------------------------
@dataclass
class Form:
    """One distinct (kind, applies, target) of the original norms: the slots a learned reward can pay.

    ``maps`` [n, S]: its target on every cell for each of its n entities (one row for a global norm);
    ``fields``: the kind's bool status fields, the words its activation is written in (none globally)."""

    norm: Norm
    kind: str | None
    maps: np.ndarray
    fields: list[str]


def status_fields(world: World, kind: str | None) -> list[str]:
    """The bool statuses an exported activation may read: those the robot sees (``context: true``) where the
    kind has any, since the learned activation is a function of them alone; else every bool status. (The
    marathon's hidden ``served`` and ``runner_left`` explained more of the learned choices, the staying, and the
    exported obligation then missed the approach: help 0.22 against the learned 1.00.)"""
    if kind is None:
        return []
    bools = {name: spec for name, spec in world.kinds[kind].spec.status.items() if spec.type == "bool"}
    seen = [name for name, spec in bools.items() if spec.context]
    return seen or list(bools)


def held_out(world: World, learner: Any, episodes: int, seed: int) -> tuple[np.ndarray, np.ndarray, dict[str, np.ndarray]]:
    """The learned policy's own steps: states [T], contexts [T, C], per kind its entities' bool statuses [T, n, F]."""
    from normsim.evaluation.rollout import LearnerPolicy, play
    from normsim.worlds import ROBOT, make_env, scripted_policy

    fields = {kind: status_fields(world, kind) for kind in world.kinds}
    env = make_env(world)
    robot = LearnerPolicy(learner, world)
    humans = {agent: scripted_policy(env, agent) for agent in env.possible_agents[1:]}
    states, contexts = [], []
    statuses: dict[str, list[np.ndarray]] = {kind: [] for kind in world.kinds}
    for _, observations, _ in play(env, {ROBOT: robot, **humans}, seed, episodes):
        for kind, names in fields.items():
            n, status = world.kinds[kind].count, env.status[kind]
            statuses[kind].append(np.stack([np.asarray(status[f], bool).reshape(n) for f in names], axis=1)
                                  if names else np.zeros((n, 0), bool))
        states.append(env.state_index)
        contexts.append(observations[ROBOT]["observation"][2:])
    T = len(states)
    return (np.asarray(states, np.int64), np.asarray(contexts, np.float32).reshape(T, -1),
            {kind: np.asarray(rows, bool).reshape(T, world.kinds[kind].count, len(fields[kind]))
             for kind, rows in statuses.items()})


# --- the reward read-out ------------------------------------------------------------------
def forms(world: World) -> list[Form]:
    """Distinct (kind, applies, target) triples of the original norms, in file order, with their target maps."""
    found: dict[tuple[str | None, str, str], Form] = {}
    for inst in world.instances:
        key = (inst.kind, inst.norm.applies, inst.norm.target)
        if key not in found:
            count = 1 if inst.kind is None else world.kinds[inst.kind].count
            found[key] = Form(inst.norm, inst.kind, np.zeros((count, world.mdp.n_states)), status_fields(world, inst.kind))
        form = found[key]
        if form.norm.id == inst.norm.id:
            form.maps[inst.local or 0] = world.targets[inst.index]
    return list(found.values())


def read_rewards(world: World, rewards: np.ndarray, maps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Least squares ``R_k ~ b + d D + sum C T`` over the target maps [M, S] (every form's entity):
    domain coefficients [K+1], target ones [M, K+1]. A map equal to an earlier one (a permission's target on
    one entity, the same cells as an obligation's) is not a second regressor: its coefficient stays 0."""
    M, S = maps.shape
    keep = [m for m in range(M) if maps[m].any() and not any(np.array_equal(maps[m], maps[j]) for j in range(m))]
    X = np.column_stack([np.ones(S), world.domain_reward, maps[keep].T])  # [S, 2 + M']
    coef, *_ = np.linalg.lstsq(X, rewards.T, rcond=None)  # [2 + M', K+1]
    C = np.zeros((M, rewards.shape[0]))
    C[keep] = coef[2:]
    return coef[1], C


def reward_labels(world: World, rewards: np.ndarray) -> list[str]:
    """A name for each learned reward function ``rewards`` [K+1, S], by what it pays (as the export reads it).

    A function is named where it peaks: the cell of its largest deviation from its median, up (it pays
    there: an obligation, or the domain on a goal cell) or down (a prohibition). Among the original norms
    whose target is full on that cell and whose modality has that sign, the one whose target map the
    function's least-squares read-out (``read_rewards``) weighs most with that sign names it
    (``serve_guest[2]``); the domain task names a function that peaks up on a goal cell and pays the domain
    reward. Otherwise it is ``function k (unlabelled)``. Labels are not unique: two functions may pay
    the same target."""
    from normsim.core.problem import modality_sign

    found = forms(world)
    maps = np.concatenate([form.maps for form in found])  # [M, S]
    d, C = read_rewards(world, rewards, maps)
    owner = [(form, i) for form in found for i in range(len(form.maps))]
    by_form = {(n.for_each, n.applies, n.target, n.modality): n for n in world.norm_set.norms}
    labels = []
    for k, reward in enumerate(np.asarray(rewards, np.float64)):
        deviation = reward - np.median(reward)
        peak = int(np.argmax(np.abs(deviation)))
        sign = 1.0 if deviation[peak] > 0 else -1.0
        label = f"function {k} (unlabelled)"
        if abs(deviation[peak]) > 1e-9:
            best = 0.0
            if sign > 0 and world.goal[peak] and d[k] > 0:
                label, best = "domain", d[k] * world.domain_reward[peak]
            for m in np.flatnonzero(maps[:, peak] >= 1.0):
                form, local = owner[m]
                for modality in SIGNED:
                    norm = by_form.get((form.kind, form.norm.applies, form.norm.target, modality))
                    pay = sign * C[m, k]
                    if norm is not None and modality_sign(modality) == sign and pay > best:
                        best = pay
                        label = norm.id if form.kind is None else f"{norm.id}[{local}]"
        labels.append(label)
    return labels


