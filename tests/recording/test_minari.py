"""Demonstrations through Minari: `normsim demos --format minari` writes what minari.load_dataset reads, and
`normsim train --demos DATASET` learns from it exactly what it learns from the .npz of the same seed."""
from __future__ import annotations

import json

import numpy as np
import pytest

minari = pytest.importorskip("minari", reason="Minari is an optional extra: pip install 'normsim[data]'")

from normsim.cli import main  # noqa: E402
from normsim.demos import load_demonstrations  # noqa: E402
from normsim.minari_data import load_minari  # noqa: E402

DATASET = "normsim/party2-expert-v0"
SCENARIO = ["cocktail_party", "--objects", "2"]


@pytest.fixture(autouse=True)
def minari_folder(tmp_path, monkeypatch):
    monkeypatch.setenv("MINARI_DATASETS_PATH", str(tmp_path / "minari"))
    return tmp_path / "minari"


def cli(capsys, *argv: str) -> tuple[int, str, str]:
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_round_trip_learns_the_same_rates(tmp_path, capsys):
    npz = str(tmp_path / "demos.npz")
    assert cli(capsys, "demos", *SCENARIO, "--episodes", "30", "--seed", "0", "--out", npz)[0] == 0
    assert cli(capsys, "demos", *SCENARIO, "--episodes", "30", "--seed", "0", "--format", "minari", "--out", DATASET)[0] == 0

    dataset = minari.load_dataset(DATASET)  # Minari's own reader
    demos = load_demonstrations(npz)
    assert dataset.total_episodes == 30 and dataset.total_steps == demos.n_steps
    for e, episode in enumerate(dataset.iterate_episodes()):
        steps = slice(demos.offsets[e], demos.offsets[e + 1])
        assert np.array_equal(episode.actions, demos.actions[steps])
        assert episode.observations.shape == (len(episode) + 1, 2 + demos.contexts.shape[1])
        assert np.array_equal(episode.infos["context"][:-1], demos.contexts[steps])  # the context the robot acted on
        assert np.array_equal(episode.observations[:, 2:], episode.infos["context"])
        assert episode.terminations[-1] or episode.truncations[-1]
        assert not (episode.terminations[:-1].any() or episode.truncations[:-1].any())
    assert dataset.recover_environment().unwrapped.world.scenario.objects == 2

    back = load_minari(DATASET)
    assert back.provenance == demos.provenance and back.scenario == demos.scenario and back.seed == demos.seed
    rates = {}
    for name, source in (("npz", npz), ("minari", DATASET)):
        out = str(tmp_path / name)
        code, printed, err = cli(capsys, "train", *SCENARIO, "--demos", source, "--iterations", "15", "--seed", "0", "--out", out)
        assert code == 0, err
        code, printed, err = cli(capsys, "evaluate", *SCENARIO, "--model", out, "--episodes", "40", "--json")
        assert code == 0, err
        rates[name] = {key: json.loads(printed)[key] for key in ("help_rate", "avoid_failure_rate")}
    assert rates["minari"] == rates["npz"]
    theta = [__import__("torch").load(tmp_path / name / "checkpoint.pt", weights_only=False) for name in ("npz", "minari")]
    assert str(theta[0]["learner"]) == str(theta[1]["learner"])  # the same parameters, bit for bit


def test_an_existing_dataset_is_refused_without_overwrite(capsys):
    argv = ["demos", *SCENARIO, "--episodes", "2", "--format", "minari", "--out", DATASET]
    assert cli(capsys, *argv)[0] == 0
    code, _, err = cli(capsys, *argv)
    assert code == 2 and "--overwrite" in err and len(err.strip().splitlines()) == 1
    assert cli(capsys, *argv, "--overwrite", "--episodes", "3")[0] == 0
    assert minari.load_dataset(DATASET).total_episodes == 3


def test_a_missing_or_malformed_dataset_is_one_line(capsys, tmp_path):
    code, _, err = cli(capsys, "demos", *SCENARIO, "--episodes", "2", "--format", "minari", "--out", "no/good/id/at/all-vx")
    assert code == 2 and "Minari dataset id" in err and len(err.strip().splitlines()) == 1
    code, _, err = cli(capsys, "train", *SCENARIO, "--demos", "normsim/none-v0", "--iterations", "1", "--out", str(tmp_path / "m"))
    assert code == 2 and "no Minari dataset" in err and len(err.strip().splitlines()) == 1
