"""Shared fixtures: one env per module (the map is built once per process and cached)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import fugitive_escape

# Tiny networks: one thread is fastest, and keeps the suite steady on a loaded 2-core box.
torch.set_num_threads(1)


@pytest.fixture
def env():
    """A fresh default ParallelEnv (cheap after the first: the map is cached)."""
    e = fugitive_escape.parallel_env()
    yield e
    e.close()


def random_actions(env, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Uniform random actions for every live agent."""
    return {a: rng.uniform(-1, 1, size=2).astype(np.float32) for a in env.agents}
