"""Shared fixtures: one env per module (the map is built once per process and cached)."""

from __future__ import annotations

import os

import numpy as np
import pytest
import torch
from postgres_server import find_bin_dir, postgres_server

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


#: CI sets this (.ci/run): there the PostgreSQL tests must run, never skip
REQUIRE_POSTGRES = os.environ.get("SB3_PMC_REQUIRE_POSTGRES") == "1"


@pytest.fixture(scope="session")
def postgres_url():
    """A real PostgreSQL server for the session (started here, stopped after): its URL."""
    bin_dir = find_bin_dir()
    if bin_dir is None:
        if REQUIRE_POSTGRES:
            pytest.fail(
                "SB3_PMC_REQUIRE_POSTGRES=1 but no PostgreSQL server binaries (apt-get install postgresql)"
            )
        pytest.skip("no PostgreSQL server binaries (apt-get install postgresql)")
    with postgres_server(bin_dir) as url:
        yield url


# the SQLite variants under -m slow (they repeat the PostgreSQL ones' work on the other
# storage; together they cost about a minute of the default run)
@pytest.fixture(params=[pytest.param("sqlite", marks=pytest.mark.slow), "postgresql"])
def storage_url(request, tmp_path):
    """An Optuna storage URL: a SQLite file in ``tmp_path``, or the PostgreSQL server (each
    test uses its own study names; the SQLite variant is a slow test)."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'optuna.db'}"
    return request.getfixturevalue("postgres_url")
