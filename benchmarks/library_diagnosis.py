"""Why CNIRL's joint network misses the library's bar, and how far the per-entity one gets (docs/generality.md).

The library (``examples/library/``, 3 readers, 3 shelves), 200 expert demonstrations (seed 0), CNIRL for
``--iterations`` with ``activation=joint`` (``structured=false``) and ``activation=per_entity``
(``structured=true``, the default from 6 watched statuses; ``per_entity_additive``: the same with the signed
weights' old additive steps, ``signed_steps=additive``) at learner seeds ``--seeds``, each scored beside the
expert on 200 held-out episodes (``evaluate_policy``) and read on the expert's own held-out states: the expected
number of steps that enter the 3 x 3 square of a reader who studies (``P(such an action)`` summed over the
steps), split by whether the step's (cell, statuses) pair occurs in the demonstrations, and the expected steps
that stay in such a square where the robot already is (a reader began to study beside it). Each row also gives
the training log-likelihood at iterations 100, 200, ... and the learnt size of each ``let_study[k]`` weight on its
``near_reader[k]`` feature (the expert's reward there: -10, acted on at ``expert_beta`` 15 against the learner's
``beta`` 5); the expert's row, the mean log-likelihood of its own choices in the 200 demonstrations (what an exact
model would score).

    nice -n 10 python benchmarks/library_diagnosis.py --seeds 0 1 2 3 4 --forms per_entity per_entity_additive \
        --joint-seeds 0 --out benchmarks/results/library_diagnosis.json
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parents[1]
LIBRARY = str(ROOT / "examples" / "library" / "scenario.yaml")
FORMS = {"joint": {"activation": "joint", "structured": False}, "per_entity": {"activation": "per_entity", "structured": True},
         # the per-entity form with the signed weights' old additive steps (before signed_steps=multiplicative)
         "per_entity_additive": {"activation": "per_entity", "structured": True, "signed_steps": "additive"}}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--forms", nargs="+", choices=list(FORMS), default=["joint", "per_entity"])
    p.add_argument("--joint-seeds", type=int, nargs="*", default=[0], help="the other forms' seeds (the joint network is slow to score)")
    p.add_argument("--iterations", type=int, default=300)
    p.add_argument("--episodes", type=int, default=200)
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "library_diagnosis.json"))
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    from normsim.evaluation.rollout import LearnerPolicy, rollout
    from normsim.training import EVAL_SEED_OFFSET, build_learner, evaluate_policy
    from normsim.worlds import make_world

    world = make_world(LIBRARY, objects=3)
    demos = rollout(world, episodes=200, seed=0, record=True).demos
    held_out = rollout(world, episodes=args.episodes, seed=EVAL_SEED_OFFSET, record=True).demos
    probes = square_probes(world, demos, held_out)
    expert_took = probes["enter"][np.arange(held_out.n_steps), held_out.actions]
    rows = [{"form": "expert", "enters": int(expert_took.sum()), "log_likelihood": expert_log_likelihood(world),
             "stays": int(probes["stay"][np.arange(held_out.n_steps), held_out.actions].sum()),
             "caught_inside_steps": int(probes["stay"].any(1).sum())}]
    for form in args.forms:
        for seed in (args.seeds if form == "per_entity" else args.joint_seeds):
            learner = build_learner(world, "cnirl", seed, dict(FORMS[form]))
            learner.setup(demos)
            curve = [learner.train_step()["log_likelihood"] for _ in range(args.iterations)]
            rates = evaluate_policy(world, LearnerPolicy(learner, world), args.episodes, seed=0)
            p_act = learner.action_probabilities(held_out.states, held_out.contexts)
            enter = (p_act * probes["enter"]).sum(1)
            weights = (learner.theta * learner._theta_mask).detach().numpy()
            let_study = [float(weights[k, np.flatnonzero(np.asarray(learner.problem.feature_entities, dtype=object) == spec.entity)[0]])
                         for k, spec in enumerate(learner.problem.rewards) if spec.norm_id == "let_study"]
            rows.append({"form": form, "seed": seed, "iterations": args.iterations, "log_likelihood": curve[-1],
                         "log_likelihood_every_100": curve[99::100], "let_study_weights": let_study,
                         **{k: rates[k] for k in ("help_rate", "avoid_failure_rate", "door_blocked_rate",
                                                  "expert_help_rate", "expert_avoid_failure_rate")},
                         "enters": float(enter.sum()), "enters_seen": float(enter[probes["seen"]].sum()),
                         "enters_unseen": float(enter[~probes["seen"]].sum()),
                         "enters_by_studying": [float(enter[probes["studying"] == k].sum()) for k in range(4)],
                         "stays": float((p_act * probes["stay"]).sum())})
            print(json.dumps(rows[-1]), flush=True)
    result = {"command": " ".join(["python", "benchmarks/library_diagnosis.py", *(argv if argv is not None else sys.argv[1:])]),
              "held_out_steps": int(held_out.n_steps), "seen_steps": int(probes["seen"].sum()), "rows": rows}
    Path(args.out).write_text(json.dumps(result, indent=1) + "\n")
    return 0


def expert_log_likelihood(world) -> float:
    """The mean log-probability the expert gave its own choices in the 200 demonstrations (seed 0, replayed)."""
    from normsim.evaluation.rollout import rollout
    from normsim.expert import NormExpert

    logs: list[float] = []

    class Logged(NormExpert):
        def act(self, observation) -> int:
            p = self.action_probabilities()
            action = int(self.rng.choice(len(p), p=p))
            logs.append(float(np.log(p[action])))
            return action

    rollout(world, Logged(world), episodes=200, seed=0)
    return float(np.mean(logs))


def square_probes(world, demos, held_out) -> dict[str, np.ndarray]:
    """Per held-out step: which actions enter / stay in a studying reader's square, whether its (cell, statuses)
    pair is in the demonstrations, and how many readers study."""
    cells, following = world.mdp.cells, world.mdp.next_state
    layout = {k.name: k for k in world.context_kinds}
    readers = np.asarray(layout["reader"].cells)
    column = sum(k.count * len(k.spec.context_fields) for k in world.context_kinds[:list(layout).index("reader")])
    studying = held_out.contexts[:, column:column + len(readers)] > 0.5  # the reader kind's one status, studying
    square = lambda xy: (np.abs(xy[..., None, :] - readers) <= 1).all(-1)  # noqa: E731  [..., readers]
    after, now = square(cells[following[held_out.states]]), square(cells[held_out.states])  # [T, A, R], [T, R]
    seen = {(int(s), c.tobytes()) for s, c in zip(demos.states, demos.contexts)}
    return {"enter": (after & studying[:, None] & ~now[:, None]).any(-1),
            "stay": (after & studying[:, None] & now[:, None]).any(-1),
            "seen": np.array([(int(s), c.tobytes()) in seen for s, c in zip(held_out.states, held_out.contexts)]),
            "studying": studying.sum(1)}


if __name__ == "__main__":
    raise SystemExit(main())
