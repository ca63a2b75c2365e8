"""Write what a learner recovered back as a norm file: ``normsim export-norms``.

Any learner with per-function reward maps (``rewards()``) and activations
(``activations(states, contexts)``) can be exported; CNIRL has both. The exported file is
an ordinary norm file (``normsim validate`` accepts it) whose expert behaves like the
learned policy. How each part is read off the model:

Which norm a reward function is
    A learner's K reward slots are anonymous: nothing makes slot "serve_guest[0]" learn
    guest 0's obligation (with CNIRL's default ``structured=false`` the slots are interchangeable
    and a trained party routinely permutes them). So slots are
    not read by their labels. Each learned reward ``R_k(s)`` is regressed (least squares,
    over every cell) on an intercept, the scenario's domain reward ``D(s)`` and every
    *target map* the original norm file defines (``applies * target`` per distinct (kind,
    applies, target), "form" below, per entity ``e``, one for a global norm; ``normsim.readout``): ``R_k ~ b_k + d_k D +
    sum_{f,e} C_kfe T_fe``. At a step with activation weights ``w_k(s, c)`` the learned
    mixture then pays ``u_fe = sum_k w_k C_kfe`` for reaching entity e's target of form f
    and ``u_0 = sum_k w_k d_k`` for the domain. (The intercept is dropped: a constant
    reward shifts every action's Q alike.) ``u_fe > 0`` is an obligation, ``< 0`` a
    prohibition: each (form, sign) that the model uses becomes one norm (used: its
    largest status-group mean of ``sign * u``, times ``beta / expert_beta``, reaches
    ``min_sanction``).

Activation (a CEL condition on the entity's status fields)
    The learned policy is rolled out on ``episodes`` held-out episodes (seed stream
    ``seed + EXPORT_SEED_OFFSET``, neither the demonstrations' nor evaluation's). Every
    (step, entity) pair is grouped by the entity's boolean status fields at that step
    (guest: ``wants``, ``served``); a group counts as active when its mean of
    ``sign * u_fe`` is at least ``threshold`` (0.5) times the largest group mean. The
    read-out's condition is the shortest disjunction of at most two conjunctions of status
    literals that misclassifies the fewest pairs (unseen combinations are free). It is one
    candidate: with the fits at 0.25 and 0.75 of the peak, each single literal and ``true``
    (those whose activated pairs the model pays, on average, at least 0.25 of the peak), the
    calibration below keeps the one under which the exported expert best explains the learned
    choices (the pay read-out alone took ``!passing_by`` for the marathon's supply at
    five locations, where the learned policy acts on ``needs_help``). Deactivation is the
    condition's negation, so an exported instance is active exactly while its condition holds.

Sanction (scale: the expert's beta is not the learner's)
    The learner acts on ``beta * Qbar`` with its own beta (scenario ``beta``), the exported
    expert on ``expert_beta / n * sum Q_{expert_beta}(R)`` over its equal-weight mixture of
    n functions, with the scenario's fixed domain reward. Soft value iteration is
    homogeneous, ``Q_beta(c R) = c Q_{c beta}(R)``, so multiplying every learned reward by
    ``beta / expert_beta`` gives a model with the same policy at the expert's temperature;
    but the 1/n weights and the fixed domain reward leave only the *ratio* of a norm's pay
    to the domain's free. Hence two steps:

    1. closed form: ``s = mean(u) / mean(u_0)`` over the held-out pairs where the exported
       instance is active (for obligations, each step's best-paid entity, the one the
       expert pursues): the learned pay for the target relative to the learned pay for the
       domain at the same steps;
    2. calibration: each norm's ``s`` is scaled by a factor in 2^[-3, 3] and its condition
       chosen among the candidates (coordinate ascent, 13 values, 3 sweeps) to maximise the
       mean over the held-out steps of
       ``sum_a p_learned(a) log p_expert(a)``, the exported expert computed exactly as
       ``NormExpert`` does (its mixture weights, soft VI at ``expert_beta``). The linear
       read-out of step 1 ignores that soft VI is not additive over rewards; this step
       matches behaviour directly (each candidate is one batched soft VI: an instance's Q
       depends only on its own sanction).

    ``applies``, ``target``, ``for_each``, ``authority``, ``priority`` and an obligation's ``deadline``
    come from the original norm of that form (they are not learned: a deadline counts steps the
    context does not show). The header records the fit: the
    log-likelihood before and after calibration and the learned policy's own (its
    negative entropy, the best any expert could reach).
"""
from __future__ import annotations

import argparse
import itertools
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from normsim import cliargs
from normsim.cliargs import count, output_file, print_rates, scenario_args, seed
from normsim.errors import NormsimError
from normsim.readout import SIGNED, forms as _forms, held_out as _held_out, read_rewards as _read_rewards, reward_labels  # noqa: F401

if TYPE_CHECKING:  # the rest is imported where it is used: `normsim` builds this parser for every command
    from normsim.worlds import World



@dataclass
class ExportResult:
    path: Path
    norms: list[dict[str, Any]]  # as written
    fit: dict[str, float]  # mean log-likelihood of the learned policy's choices: closed_form, calibrated, self
    steps: int  # held-out (step) rows the activations were fitted on
    header: str = field(repr=False, default="")


# --- fitting a condition ----------------------------------------------------------------
# A condition is a tuple of terms (a disjunction); a term is one value per status field:
# 1 (the field holds), 0 (it does not) or -1 (not tested). () is "false", ((-1, ...),) "true".
Condition = tuple[tuple[int, ...], ...]


def _fit_condition(keys: np.ndarray, labels: np.ndarray, counts: np.ndarray) -> Condition:
    """Fewest weighted misclassified rows, then fewest literals, over DNFs of at most two terms.

    ``keys`` [G, F] bool: the status combinations seen; ``labels`` [G] bool; ``counts`` [G].
    """
    F = keys.shape[1]
    listed = list(itertools.product((-1, 1, 0), repeat=F))
    terms = np.array(listed, np.int64).reshape(len(listed), F)  # [T, F]
    as_term = lambda i: tuple(int(v) for v in terms[i])  # noqa: E731
    match = ((terms[:, None, :] < 0) | (terms[:, None, :] == keys[None].astype(np.int64))).all(-1)  # [T, G]
    size = (terms >= 0).sum(1)
    single_err = (match != labels) @ counts  # [T]
    best: tuple[float, int, Condition] = (float(labels @ counts), 0, ())  # "false"
    i = int(np.lexsort((size, single_err))[0])
    best = min(best, (float(single_err[i]), int(size[i]), (as_term(i),)))
    if 0 < F <= 5:  # pairs: 3^F squared candidates, a few tens of thousands at most
        either = match[:, None, :] | match[None, :, :]  # [T, T, G]
        pair_err = (either != labels) @ counts
        pair_size = size[:, None] + size[None, :] + 1
        upper = np.triu(np.ones_like(pair_err, bool), 1)
        flat = np.flatnonzero(upper)
        j = flat[np.lexsort((pair_size.ravel()[flat], pair_err.ravel()[flat]))[0]]
        a, b = divmod(int(j), len(terms))
        best = min(best, (float(pair_err.ravel()[j]), int(pair_size.ravel()[j]), (as_term(a), as_term(b))))
    return best[2]


def _literals(n_fields: int) -> list[Condition]:
    """Every condition of one status literal: ``self.f`` and ``!self.f`` for each field."""
    return [(tuple(value if i == f else -1 for i in range(n_fields)),) for f in range(n_fields) for value in (1, 0)]


def _mean_where(condition: Condition, keys: np.ndarray, means: np.ndarray, counts: np.ndarray) -> float:
    """The mean over the pairs ``condition`` holds for of their group means (0 where it holds for none)."""
    on = _holds(condition, keys)
    return float(means[on] @ counts[on] / max(1, counts[on].sum()))


def _holds(condition: Condition, statuses: np.ndarray) -> np.ndarray:
    """The condition on statuses [..., F] bool."""
    out = np.zeros(statuses.shape[:-1], bool)
    for term in condition:
        t = np.asarray(term)
        out |= ((t < 0) | (t == statuses)).all(-1)
    return out


def _cel(fields: list[str], condition: Condition, negate: bool = False) -> str:
    """The condition (or its negation) as CEL on ``self``'s status fields."""
    def literal(f: str, v: int, flip: bool) -> str:
        return f"self.{f}" if bool(v) != flip else f"!self.{f}"

    terms = [[(f, v) for f, v in zip(fields, term) if v >= 0] for term in condition]
    if not terms:
        return "true" if negate else "false"
    if not all(terms):  # a term without literals: always true
        return "false" if negate else "true"
    if len(terms) == 1 and len(terms[0]) == 1:
        return literal(*terms[0][0], negate)
    conjunctions = [" && ".join(literal(f, v, False) for f, v in t) for t in terms]
    text = " || ".join(c if len(conjunctions) == 1 or " && " not in c else f"({c})" for c in conjunctions)
    return f"!({text})" if negate else text


# The activation of an exported norm is chosen among conditions fitted at the threshold and at these shares of the
# peak pay, each single status literal and "true", by the calibration's likelihood of the learned choices.
CANDIDATE_SHARES = (0.25, 0.75)


# --- the export ------------------------------------------------------------------------------
def export_norms(model_dir: str | Path, world: World, out_path: str | Path, *, episodes: int = 100, seed: int = 0,
                 threshold: float = 0.5, min_sanction: float = 0.05) -> ExportResult:
    """Write the norm file a trained model amounts to (see the module docstring); atomically."""
    from normsim.files import write_atomic
    from normsim.ontology import dump_yaml
    from normsim.evaluation.rollout import EXPORT_SEED_OFFSET
    from normsim.training import read_model_info
    from normsim.worlds import make_world

    learner, rewards = _exportable(model_dir, world)
    info = read_model_info(model_dir)
    states, contexts, statuses = _held_out(world, learner, episodes, seed + EXPORT_SEED_OFFSET)
    weights = learner.activations(states, contexts)  # [T, K+1]
    forms = _forms(world)
    d, C = _read_rewards(world, rewards, np.concatenate([form.maps for form in forms]))
    U = weights @ C.T  # [T, M]: learned pay for each form's target of each of its entities
    u0 = weights @ d
    betas = world.scenario.beta, world.scenario.expert_beta
    found = _used_forms(forms, statuses, U, len(states), betas, threshold, min_sanction)
    originals = {(norm.for_each, norm.applies, norm.target, norm.modality): norm for norm in world.norm_set.norms}
    norms_out = [_norm_entry(x, originals, u0, learner.name, min_sanction) for x in found]
    if not norms_out:
        raise NormsimError("the model pays no norm target with either sign: nothing to export", field="--model")

    out_path = Path(out_path).absolute()  # the provisional norm file is named to the scenario by absolute path
    out_path.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=out_path.parent) as tmp:  # a provisional file, to build its world
        provisional = Path(tmp) / "norms.yaml"
        write_atomic(provisional, dump_yaml({"norms": norms_out}))
        exported = make_world(world.scenario, norms=str(provisional))
        options = [[c["active"] for c in x["candidates"]] for x in found]  # per norm [T, n_m] each, instance order
        fit = _calibrate(exported, norms_out, states, options, learner.action_probabilities(states, contexts))
    for norm, x, sanction, pick in zip(norms_out, found, fit.pop("sanctions"), fit.pop("conditions")):
        chosen = x["candidates"][pick]
        norm["sanction"] = round(float(sanction), 4)
        norm["activation"], norm["deactivation"] = chosen["condition"], chosen["deactivation"]
        norm["description"] = _description(learner.name, x, chosen["condition"])
    header = _header(model_dir, world, learner, info, fit, len(states), episodes, seed, threshold)
    write_atomic(out_path, header + dump_yaml({"norms": norms_out}))
    return ExportResult(out_path, norms_out, fit, len(states), header)


def _exportable(model_dir: str | Path, world: World) -> tuple[Any, np.ndarray]:
    """The trained learner and its reward maps, or a NormsimError saying why it cannot be exported."""
    from normsim.training import load_model

    if world.places.moving:  # its reward maps would be read at the start places: said, not done
        raise NormsimError(f"export-norms reads each reward on fixed entity cells; {world.scenario.name}'s norms follow "
                           "moving entities' places", field="norms")
    learner = load_model(model_dir, world)
    try:
        rewards = np.asarray(learner.rewards(), np.float64)
        learner.activations(np.array([world.mdp.start]), np.zeros((1, world.context_size), np.float32))
    except NotImplementedError:
        raise NormsimError(f"learner {learner.name!r} has no per-norm rewards and activations to export; "
                           f"export-norms reads models such as cnirl", field="--model") from None
    return learner, rewards


def _used_forms(forms: list, statuses: dict, U: np.ndarray, n_steps: int, betas: tuple[float, float], threshold: float,
                min_sanction: float) -> list[dict[str, Any]]:
    """Each (form, modality) the model pays enough, with its fitted condition and where that holds."""
    from normsim.core.problem import modality_sign

    beta, beta_e = betas  # the learner's and the expert's
    bounds = np.cumsum([0] + [len(form.maps) for form in forms])
    found: list[dict[str, Any]] = []
    for f, form in enumerate(forms):
        norm, fields = form.norm, form.fields
        status = statuses[form.kind] if form.kind is not None else np.zeros((n_steps, 1, 0), bool)  # [T, n, F]
        codes = status @ (1 << np.arange(len(fields)))  # [T, n] one integer per status combination
        for modality, sign in ((m, float(modality_sign(m))) for m in SIGNED):
            score = sign * U[:, bounds[f]:bounds[f + 1]]
            groups, inverse, counts = np.unique(codes.ravel(), return_inverse=True, return_counts=True)
            means = np.bincount(inverse, weights=score.ravel()) / counts
            peak = means.max()
            if peak * beta / beta_e < min_sanction:  # in the expert's units (soft VI homogeneity)
                continue  # the model never pays this form with this sign: no such norm
            keys = ((groups[:, None] >> np.arange(len(fields))) & 1).astype(bool)
            fitted = [_fit_condition(keys, means >= share * peak, counts) for share in (threshold, *CANDIDATE_SHARES)]
            conditions = list(dict.fromkeys([*fitted, *_literals(len(fields)), ((-1,) * len(fields),)]))
            # a candidate must switch the norm on where the model pays it, with its sign: the mean pay over the
            # pairs it activates at least the lowest share of the peak (the read-out's own fit is always kept)
            conditions = [c for i, c in enumerate(conditions)
                          if i == 0 or _mean_where(c, keys, means, counts) >= min(CANDIDATE_SHARES) * peak]
            candidates = [{"condition": _cel(fields, c), "deactivation": _cel(fields, c, negate=True),
                           "active": _holds(c, status)} for c in conditions]
            found.append({"norm": norm, "modality": modality, "score": score, **candidates[0], "candidates": candidates})
    return found


def _norm_entry(x: dict[str, Any], originals: dict, u0: np.ndarray, learner_name: str,
                min_sanction: float) -> dict[str, Any]:
    """One used form as a norm file entry, its sanction the closed form (calibrated later)."""
    norm, active = x["norm"], x["active"]
    if x["modality"] == "obligation":  # per step, the best-paid active entity: the one the expert pursues
        steps = np.flatnonzero(active.any(1))
        paid = np.where(active, x["score"], -np.inf)[steps].max(1)
    else:
        steps, entities = np.nonzero(active)
        paid = x["score"][steps, entities]
    ratio = paid.mean() / u0[steps].mean() if steps.size and u0[steps].mean() > 0 else 0.0
    same = originals.get((norm.for_each, norm.applies, norm.target, x["modality"]))
    return {
        "id": same.id if same else f"learned_{x['modality']}_{norm.id}",
        "description": _description(learner_name, x, x["condition"]),
        "modality": x["modality"], **({"for_each": norm.for_each} if norm.for_each else {}),
        "applies": norm.applies, "target": norm.target,
        "activation": x["condition"], "deactivation": x["deactivation"],
        "sanction": float(ratio) if ratio > min_sanction else 1.0,  # the closed form; calibrated below
        "authority": (same or norm).authority, "priority": (same or norm).priority,
        **({"deadline": same.deadline} if same is not None and same.deadline is not None else {}),
    }


def _description(learner_name: str, x: dict[str, Any], condition: str) -> str:
    return f"Exported from {learner_name}: {x['modality']} on the target of {x['norm'].id}, active while {condition}."


def _header(model_dir: str | Path, world: World, learner: Any, info: dict, fit: dict[str, float], n_steps: int,
            episodes: int, seed: int, threshold: float) -> str:
    """The exported file's comment lines: where it came from and how well it fits."""
    return (
        f"# Exported by `normsim export-norms` from the model {Path(model_dir)} ({learner.name}, "
        f"{learner.iteration} iterations, seed {info['seed']}),\n"
        f"# trained on scenario {world.scenario.name} with {', '.join(k.describe() for k in world.kinds.values())} "
        f"(norm file {world.scenario.norms_path.name}). Read off the model, not written by hand.\n"
        f"# Fitted on {n_steps} steps of {episodes} held-out episodes of the learned policy (seed {seed}): activations read\n"
        f"# at threshold {threshold:g} among other candidates, chosen with the sanctions at expert_beta {world.scenario.expert_beta:g}. Mean log-likelihood of\n"
        f"# the learned policy's choices under this expert: {fit['calibrated']:.4f} (closed form {fit['closed_form']:.4f}; "
        f"the policy itself {fit['self']:.4f}).\n"
    )


def _calibrate(exported: World, norms_out: list[dict[str, Any]], states: np.ndarray, options: list[list[np.ndarray]],
               learned: np.ndarray, steps: int = 13, sweeps: int = 3) -> dict[str, Any]:
    """Choose each norm's activation among ``options`` (per norm, its candidates' active masks [T, n_m], the
    first the read-out's fit) and scale its sanction (a factor of its closed form) by coordinate ascent, to
    maximise the mean over held-out steps of sum_a p_learned(a) log p_expert(a): the exported expert's own
    mixture weights and soft Q at expert_beta. Per-instance Q's are separable in their sanction, so each
    factor is solved once (one batched soft VI); a condition changes only the mixture weights."""
    from normsim.expert import norm_weights
    from normsim.core.problem import modality_sign
    from normsim.planning import solve_q

    factors = 2.0 ** np.linspace(-3, 3, steps)
    mdp, beta_e = exported.mdp, exported.scenario.expert_beta
    cells = [tuple(c) for c in mdp.cells[states].tolist()]
    M, G = len(norms_out), len(factors)
    base = np.array([modality_sign(n["modality"]) * n["sanction"] for n in norms_out])  # [M]
    blocks = [block for _, block in exported.norm_blocks]  # each norm's instances (its kind's entities, or one)
    maps = [exported.targets[1:][block] for block in blocks]  # per norm [n_m, S]
    R = np.concatenate([exported.domain_reward[None], *((base[m] * factors[:, None, None] * maps[m][None]).reshape(-1, mdp.n_states)
                                                         for m in range(M))])
    Q = solve_q(mdp, R, beta_e)[:, states]  # [1 + sum_m G n_m, T, A]
    offsets = np.cumsum([1] + [G * len(maps[m]) for m in range(M)])
    valid = mdp.valid[states]

    def mixture(pick: list[int]) -> tuple[np.ndarray, np.ndarray]:
        """The domain's and each (norm, factor)'s share of Qbar under the conditions ``pick``: [T, A], [M, G, T, A]."""
        active = np.concatenate([options[m][pick[m]] for m in range(M)], axis=1)
        w = np.stack([norm_weights(exported, a, c) for a, c in zip(active, cells)])  # [T, K'+1], the expert's rule
        parts = np.stack([np.einsum("tn,gnta->gta", w[:, 1:][:, blocks[m]],
                                    Q[offsets[m]:offsets[m + 1]].reshape(G, len(maps[m]), len(states), -1))
                          for m in range(M)])
        return w[:, :1] * Q[0], parts

    def score(choice: list[int], shares: tuple[np.ndarray, np.ndarray]) -> float:
        domain, parts = shares
        logits = np.where(valid, beta_e * (domain + sum(parts[m, g] for m, g in enumerate(choice))), -np.inf)
        log_p = logits - logits.max(1, keepdims=True)
        log_p = np.where(valid, log_p - np.log(np.exp(log_p).sum(1, keepdims=True)), 0.0)
        return float((learned * log_p).sum(1).mean())

    choice, pick = [G // 2] * M, [0] * M  # factor 1 (the closed form) and the read-out's conditions
    shares = mixture(pick)
    closed = score(choice, shares)
    for _ in range(sweeps):
        for m in range(M):
            choice[m] = max(range(G), key=lambda g: score(choice[:m] + [g] + choice[m + 1:], shares))
            best = score(choice, shares)
            for c in (c for c in range(len(options[m])) if c != pick[m]):
                trial = mixture(pick[:m] + [c] + pick[m + 1:])
                if (trial_score := score(choice, trial)) > best:
                    pick[m], shares, best = c, trial, trial_score
    own = float(np.where(learned > 0, learned * np.log(np.where(learned > 0, learned, 1.0)), 0.0).sum(1).mean())
    return {"sanctions": np.abs(base) * factors[choice], "conditions": pick, "closed_form": closed,
            "calibrated": score(choice, shares), "self": own}


def compare_exported(world: World, model_dir: str | Path, norm_file: str | Path, episodes: int, seed: int = 0) -> dict[str, dict]:
    """The learned policy's and the exported norms' expert's rates on the same held-out episodes."""
    from normsim.evaluation.rollout import LearnerPolicy, rollout
    from normsim.expert import NormExpert
    from normsim.evaluation.rollout import EVAL_SEED_OFFSET
    from normsim.training import load_model
    from normsim.worlds import make_world

    eval_seed = seed + EVAL_SEED_OFFSET
    learned = rollout(world, LearnerPolicy(load_model(model_dir, world), world), episodes=episodes, seed=eval_seed)
    exported_world = make_world(world.scenario, norms=str(Path(norm_file).resolve()))
    exported = rollout(exported_world, NormExpert(exported_world), episodes=episodes, seed=eval_seed)
    return {"learned": learned.metrics, "exported": exported.metrics}


# --- the command (wired into normsim.cli) ----------------------------------------------------
def add_export_parser(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    p = subparsers.add_parser("export-norms", help="write a trained model back as a norm file")
    scenario_args(p)
    p.add_argument("--model", required=True, help="a folder written by `normsim train` (a learner with rewards and activations)")
    p.add_argument("--out", required=True, help="the norm file to write (YAML)")
    p.add_argument("--overwrite", action="store_true", help="replace --out if it exists")
    p.add_argument("--episodes", type=count(1), default=100, help="held-out episodes of the learned policy to fit activations on")
    p.add_argument("--seed", type=seed, default=0)
    p.add_argument("--threshold", type=_share, default=0.5,
                   help="the read-out's activation (one candidate of several): a status is active at this share of the peak pay")
    p.add_argument("--compare", type=count(0), default=0, metavar="N",
                   help="then score the exported expert beside the learned policy on N held-out episodes")
    return p


def _share(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"not a number: {text[:40]!r}") from None
    if not 0 < value <= 1:
        raise argparse.ArgumentTypeError(f"must be in (0, 1], got {text[:40]}")
    return value


def cmd_export_norms(args: argparse.Namespace) -> int:
    output_file(args.out, overwrite=args.overwrite)
    world = cliargs.world(args)
    result = export_norms(args.model, world, args.out, episodes=args.episodes, seed=args.seed, threshold=args.threshold)
    print(f"{result.path}: {len(result.norms)} norms from {args.model} "
          f"(fitted on {result.steps} held-out steps; log-likelihood of the learned choices {result.fit['calibrated']:.4f}, "
          f"the policy's own {result.fit['self']:.4f})")
    for norm in result.norms:
        print(f"  {norm['id']:<20} {norm['modality']:<12} sanction {norm['sanction']:<8g} activation {norm['activation']}")
    if args.compare:
        rates = compare_exported(world, args.model, args.out, args.compare, args.seed)
        print_rates("learned", rates["learned"])
        print_rates("exported", rates["exported"])
    return 0
