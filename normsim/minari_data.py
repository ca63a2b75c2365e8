"""Demonstrations as Minari datasets (Farama's format of offline data, beside Gymnasium and PettingZoo).

``save_minari(world, demos, "normsim/party5-expert-v0")`` writes the robot's demonstrations as a
Minari dataset in Minari's datasets folder (``$MINARI_DATASETS_PATH``, else ``~/.minari/datasets``),
so that ``minari.load_dataset("normsim/party5-expert-v0")`` reads it; ``load_minari`` reads one
back as ``Demonstrations`` (``normsim train --demos`` takes a dataset id or folder for a ``.npz``).

Each Minari episode is the ``normsim.gym`` view of one demonstration episode, replayed from its
seed (``reset(seed=episode_seed(demos.seed, e))``, the recorded actions):

- ``observations`` ``[T + 1, 2 + C]`` float32: ``[x, y, context...]`` (``normsim.gym.RobotEnv``'s space)
- ``actions`` ``[T]``; ``rewards`` ``[T]`` (the domain reward); ``terminations``, ``truncations`` ``[T]``
- ``infos`` (``[T + 1]`` each, the reset's first): ``state`` (cell index), ``context`` ``[C]``,
  ``action_mask`` ``[A]``, ``domain_reward``

The dataset's metadata holds what a ``.npz`` holds besides the steps: ``normsim_scenario`` (the
resolved scenario YAML), ``normsim_seed``, ``normsim_provenance`` and ``normsim_outcomes``, and its
``env_spec`` rebuilds the env (``dataset.recover_environment()``).
"""
from __future__ import annotations

import os
import warnings
from pathlib import Path
from typing import Any

import numpy as np

from normsim.demos import Demonstrations, load_demonstrations
from normsim.errors import DemonstrationsError, NormsimError

FORMATS = ("npz", "minari")
_META = "normsim_"  # prefix of our metadata keys


def minari_available() -> bool:
    try:
        import minari  # noqa: F401
    except ImportError:
        return False
    return True


def _minari():
    try:
        import minari
    except ImportError:
        raise NormsimError("Minari datasets need the minari package: pip install 'normsim[data]'", field="--format") from None
    return minari


def dataset_folder(dataset_id: str) -> Path:
    """Where Minari keeps ``dataset_id`` (its ``$MINARI_DATASETS_PATH`` rule)."""
    from minari.storage.datasets_root_dir import get_dataset_path

    return Path(get_dataset_path(dataset_id))


def check_dataset_id(dataset_id: str, overwrite: bool = False, flag: str = "--out") -> str:
    """A well-formed Minari id that is free (or ``overwrite``), checked before any work."""
    _minari()
    from minari.dataset.minari_dataset import parse_dataset_id

    try:
        parse_dataset_id(dataset_id)
    except Exception as error:  # minari's word for a malformed id is a ValueError or an AssertionError
        raise NormsimError(f"not a Minari dataset id ({str(error).splitlines()[0][:200]}); e.g. normsim/party5-expert-v0",
                           file=dataset_id, field=flag) from None
    if dataset_folder(dataset_id).exists() and not overwrite:
        raise NormsimError(f"a Minari dataset of this id exists in {dataset_folder(dataset_id).parent}; "
                           "pass --overwrite to replace it", file=dataset_id, field=flag)
    return dataset_id


def save_minari(world, demos: Demonstrations, dataset_id: str, overwrite: bool = False):
    """Write ``demos`` (recorded on ``world`` from ``demos.seed``'s episode seeds) as a Minari dataset."""
    minari = _minari()
    from minari.data_collector import EpisodeBuffer

    check_dataset_id(dataset_id, overwrite)
    env = _env(world)
    replayed = [_episode_buffer(env, demos, e) for e in range(demos.n_episodes)]  # all checked before anything is replaced
    buffers = [EpisodeBuffer(id=e, seed=seed, **data) for e, (seed, data) in enumerate(replayed)]
    if dataset_folder(dataset_id).exists():
        minari.delete_dataset(dataset_id)
    with warnings.catch_warnings():  # minari warns of each metadata field left out (permalink, e-mail, ...)
        warnings.simplefilter("ignore")
        dataset = minari.create_dataset_from_buffers(
            dataset_id, buffers, env=env, algorithm_name="normsim NormExpert", author="normsim",
            description=f"Expert demonstrations of the robot in normsim's {world.scenario.name} "
                        f"({world.scenario.objects} objects), seed {demos.seed}; infos hold the robot's context")
    dataset.storage.update_metadata({
        f"{_META}scenario": demos.scenario, f"{_META}seed": int(demos.seed), f"{_META}provenance": dict(demos.provenance),
        f"{_META}outcomes": {key: np.asarray(value).tolist() for key, value in demos.outcomes.items()},
    })
    return dataset


def _env(world):
    """The dataset's env: ``normsim.gym.RobotEnv`` of this world, with a spec that rebuilds it."""
    from gymnasium.envs.registration import EnvSpec

    from normsim.gym import RobotEnv, env_id
    from normsim.ontology.scenarios import shipped_root

    scenario = world.scenario
    shipped = scenario.source_path.parent == (shipped_root() / "scenarios").resolve()
    kwargs: dict[str, Any] = {"scenario": scenario.name if shipped else str(scenario.source_path),
                              "overrides": {key: value for key, value in scenario.overrides.items()}}
    env = RobotEnv(world)
    env.spec = EnvSpec(env_id(scenario.name), entry_point="normsim.gym:RobotEnv", kwargs=kwargs)
    return env


def _episode_buffer(env, demos: Demonstrations, episode: int) -> tuple[int, dict[str, Any]]:
    """One episode replayed on ``normsim.gym``'s ``env``: its seed and Minari's per-step arrays."""
    from normsim.evaluation.rollout import episode_seed

    steps = slice(int(demos.offsets[episode]), int(demos.offsets[episode + 1]))
    seed = episode_seed(demos.seed, episode)
    observation, info = env.reset(seed=seed)
    observations, infos = [observation], [info]
    rewards, terminations, truncations = [], [], []
    for action in demos.actions[steps]:
        observation, reward, terminated, truncated, info = env.step(int(action))
        observations.append(observation)
        infos.append(info)
        rewards.append(reward)
        terminations.append(terminated)
        truncations.append(truncated)
    states = np.array([i["state"] for i in infos[:-1]], np.int64)
    contexts = np.array([i["context"] for i in infos[:-1]], np.float32).reshape(len(states), -1)
    if not (np.array_equal(states, demos.states[steps]) and np.array_equal(contexts, demos.contexts[steps])):
        raise DemonstrationsError(f"episode {episode} does not replay from its seed on this scenario "
                                  "(recorded elsewhere, or by another version)", field="seed")
    return seed, {
        "observations": np.stack(observations), "actions": demos.actions[steps].copy(),
        "rewards": np.asarray(rewards, np.float64), "terminations": np.asarray(terminations, bool),
        "truncations": np.asarray(truncations, bool),
        "infos": {"state": np.array([i["state"] for i in infos], np.int64),
                  "context": np.stack([i["context"] for i in infos]).astype(np.float32),
                  "action_mask": np.stack([i["action_mask"] for i in infos]),
                  "domain_reward": np.array([i["domain_reward"] for i in infos], np.float64)},
    }


def is_minari_source(source: str) -> bool:
    """A Minari dataset folder (one holding ``data/``), or a name that is no file here (a dataset id)."""
    path = Path(source)
    if path.is_dir():
        return (path / "data").is_dir() or (path / "metadata.json").is_file()
    return not path.exists() and path.suffix != ".npz"


def load_minari(source: str) -> Demonstrations:
    """A Minari dataset (an id in Minari's folder, or a dataset folder) as ``Demonstrations``."""
    minari = _minari()
    from minari import MinariDataset

    fail = lambda message: DemonstrationsError(message, file=source, field="--demos")  # noqa: E731
    path = Path(source)
    try:
        if path.is_dir():
            dataset = MinariDataset(path / "data" if (path / "data").is_dir() else path)
        else:
            dataset = minari.load_dataset(source)
    except FileNotFoundError:
        raise fail(f"no .npz file, and no Minari dataset of this id in {dataset_folder('')}") from None
    except Exception as error:  # a corrupt or foreign folder: minari raises many kinds
        raise fail(f"not a readable Minari dataset ({type(error).__name__}: {str(error).splitlines()[0][:200] if str(error) else ''})") from None
    metadata = dataset.storage.metadata
    states, contexts, actions, lengths = [], [], [], []
    for episode in dataset.iterate_episodes():
        infos = episode.infos
        if "state" not in infos or "context" not in infos:
            raise fail("its infos have no 'state' and 'context' (not written by normsim)")
        n = len(episode.actions)
        states.append(np.asarray(infos["state"][:n], np.int64))
        contexts.append(np.asarray(infos["context"][:n], np.float32).reshape(n, -1))
        actions.append(np.asarray(episode.actions, np.int64).reshape(n))
        lengths.append(n)
    if not lengths:
        raise fail("the dataset holds no episode")
    outcomes = {key: np.asarray(value) for key, value in (metadata.get(f"{_META}outcomes") or {}).items()}
    return Demonstrations(
        offsets=np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64),
        states=np.concatenate(states), contexts=np.concatenate(contexts), actions=np.concatenate(actions),
        outcomes=outcomes, scenario=str(metadata.get(f"{_META}scenario", "")), seed=int(metadata.get(f"{_META}seed", 0)),
        provenance=dict(metadata.get(f"{_META}provenance") or {}))


def read_demonstrations(source: str | os.PathLike) -> Demonstrations:
    """``--demos``: a ``.npz`` file written by ``normsim demos``, or a Minari dataset (id or folder)."""
    source = str(source)
    if is_minari_source(source) and minari_available():
        return load_minari(source)
    return load_demonstrations(source)
