"""Where an exported expert and the learned policy part: missed requests and stalls, per policy, on one case.

For one case of ``benchmarks/export_generality.py`` (the same demonstrations, training and export), three robots
on the same ``--compare`` held-out episodes (compare_exported's), each judged by the scenario's own norms (``ComplianceWrapper``):
the scenario's expert, the learned policy, the exported norms' expert. Per robot: the episodes in which an
obligation period was missed (violated, dropped or left open), and the *stalls*: steps on which the robot stayed on its
cell (by choice, or by a move the grid refused) while an obligation was active and not met on that step, with the
cells it stalled on most.
Writes ``--out`` (JSON).

    nice -n 10 python benchmarks/export_stalls.py --case generated:102 --out benchmarks/results/export_stalls.json
"""
from __future__ import annotations

import argparse
import collections
import json
import sys
import tempfile
from pathlib import Path


def tally(env, robot, modalities: dict[str, str], seed: int, episodes: int) -> dict:
    """Missed-obligation episodes and stalls of ``robot`` on ``env`` (a ComplianceWrapper; ``modalities`` by norm id)."""
    from normsim.evaluation.rollout import start_episode
    from normsim.worlds import ROBOT, scripted_policy

    inner = env.unwrapped
    policies = {ROBOT: robot, **{a: scripted_policy(inner, a) for a in inner.possible_agents[1:]}}
    missed, stalls, where = 0, 0, collections.Counter()
    for episode in range(episodes):
        observations = start_episode(env, policies, seed, episode)
        pending: set = set()  # obligation instances active and not yet met
        miss = False
        while env.agents:
            before = inner.robot_cell
            actions = {agent: policies[agent].act(observations[agent]) for agent in env.agents}
            observations, _, _, _, infos = env.step(actions)
            # A step's events: first the switches on the state the robot acted on (activated, dropped, an
            # obligation's deadline passed: violated), then the verdict on where it arrived (fulfilled).
            events = [(e["event"], (e["norm"], e["entity"])) for e in infos[ROBOT]["norms"]["events"]
                      if modalities[e["norm"]] == "obligation"]
            for event, key in events:
                if event == "activated":
                    pending.add(key)
                elif event in ("violated", "dropped"):
                    pending.discard(key)
                    miss = True  # the request ended unmet
            met = {key for event, key in events if event == "fulfilled"}
            if pending - met and inner.robot_cell == before:
                stalls += 1
                where[str(before)] += 1
            pending -= met
        missed += miss or bool(pending)
    return {"episodes_with_a_miss": missed, "stall_steps": stalls, "stalled_most_on": where.most_common(3)}


def main(argv: list[str] | None = None) -> int:
    import torch

    sys.path.insert(0, str(Path(__file__).resolve().parent))  # its sibling, however this file was loaded
    from export_generality import checked_inputs, train_and_export, training_arguments
    from normsim.evaluation.compliance import ComplianceWrapper
    from normsim.errors import NormsimError
    from normsim.evaluation.rollout import EVAL_SEED_OFFSET, LearnerPolicy
    from normsim.expert import NormExpert
    from normsim.files import write_atomic
    from normsim.training import load_model
    from normsim.worlds import make_env, make_world

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--case", default="generated:102", help="NAME:OBJECTS or generated:SEED")
    training_arguments(p)
    p.add_argument("--out", default="benchmarks/results/export_stalls.json")
    args = p.parse_args(argv)
    torch.set_num_threads(1)
    work = Path(tempfile.mkdtemp(prefix="export-stalls-"))
    worlds, out = checked_inputs(p, [args.case], args, work)
    world = worlds[args.case]
    try:
        exported = train_and_export(world, work, args)
    except NormsimError as error:  # e.g. a model too short-trained to pay any norm: nothing to export
        p.error(f"{args.case}: {error}")
    exported_world = make_world(world.scenario, norms=str(exported.path))
    robots = {"expert": (world, NormExpert(world)),
              "learned": (world, LearnerPolicy(load_model(work / "model", world), world)),
              "exported": (exported_world, NormExpert(exported_world))}
    rows = {}
    for who, (acting, robot) in robots.items():
        env = ComplianceWrapper(make_env(acting), norms=world)  # judged by the scenario's own norms
        rows[who] = tally(env, robot, {n.id: n.modality for n in world.norm_set.norms}, EVAL_SEED_OFFSET, args.compare)
        print(who, json.dumps(rows[who]), flush=True)
    command = " ".join([Path(sys.argv[0]).name, *(argv if argv is not None else sys.argv[1:])])
    write_atomic(out, json.dumps({"command": command, "settings": vars(args),
                                  "sanctions": {n["id"]: n["sanction"] for n in exported.norms}, "robots": rows}, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
