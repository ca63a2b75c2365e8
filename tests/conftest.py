"""Shared test settings and fixtures."""
import pytest
import torch

# The same setting as the CLI (normsim.cli.use_threads): small tensors run fastest on one thread.
torch.set_num_threads(1)


@pytest.fixture(scope="module")
def party():
    """The shipped cocktail party at two guests, built once per test module (a module's own ``party`` wins)."""
    from normsim.worlds import make_world

    return make_world("cocktail_party", objects=2)
