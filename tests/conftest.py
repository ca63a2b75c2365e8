"""Shared test settings and fixtures.

tests/ mirrors normsim/ (tests/ontology/ tests normsim/ontology/, tests/cli/ the command line, ...).
pytest puts this folder on sys.path (it holds conftest.py and no __init__.py), so the helpers beside
it (paths, small_world, play_plan) import by bare name from every subfolder; a subfolder never takes
the name of a module some library imports (normsim/gym.py's tests are in tests/rl/: Stable-Baselines3
tries ``import gym``, and a folder of that name would answer it)."""
import pytest
import torch

# The same setting as the CLI (normsim.cli.use_threads): small tensors run fastest on one thread.
torch.set_num_threads(1)


@pytest.fixture(scope="module")
def party():
    """The shipped cocktail party at two guests, built once per test module (a module's own ``party`` wins)."""
    from normsim.worlds import make_world

    return make_world("cocktail_party", objects=2)
