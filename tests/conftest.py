"""Shared test settings."""
import torch

# The same setting as the CLI (normsim.cli.use_threads): small tensors run fastest on one thread.
torch.set_num_threads(1)
