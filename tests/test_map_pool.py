"""``map_seeds``: a distribution of maps, one drawn per episode from the episode's seed."""

from __future__ import annotations

import numpy as np
import pytest

import fugitive_escape


def test_each_episode_plays_on_a_map_of_the_pool_drawn_from_its_seed():
    env = fugitive_escape.parallel_env(map_seeds=[3, 5], max_timesteps=20)
    drawn = []
    for seed in range(8):
        env.reset(seed=seed)
        drawn.append(env.world.config.map_seed)
        assert env.world.terrain is fugitive_escape.terrain.get_terrain(
            env.config.replace(map_seed=drawn[-1])
        )
    assert set(drawn) == {3, 5}
    again = fugitive_escape.parallel_env(map_seeds=[3, 5], max_timesteps=20)
    for seed in (6, 2):  # the same seed gives the same map and the same episode, in any order
        obs, _ = again.reset(seed=seed)
        want, _ = fugitive_escape.parallel_env(map_seeds=[3, 5], max_timesteps=20).reset(seed=seed)
        assert again.world.config.map_seed == drawn[seed]
        for agent in obs:
            np.testing.assert_array_equal(obs[agent], want[agent])
    assert env.world.layout == env.layout == fugitive_escape.parallel_env(max_timesteps=20).layout


def test_one_map_pool_plays_that_map_and_the_default_is_unchanged():
    pooled = fugitive_escape.parallel_env(map_seeds=[4], max_timesteps=20)
    fixed = fugitive_escape.parallel_env(map_seed=4, max_timesteps=20)
    assert pooled.reset(seed=1)[0].keys() == fixed.reset(seed=1)[0].keys()
    assert pooled.world.config.map_seed == 4
    np.testing.assert_array_equal(pooled.world.terrain.visibility, fixed.world.terrain.visibility)
    assert fugitive_escape.parallel_env().config.map_seeds == ()


@pytest.mark.parametrize("bad", [[-1], [1.5], "12", [True]])
def test_a_bad_pool_is_refused_by_name(bad):
    with pytest.raises(ValueError, match="map_seeds must be a sequence of ints >= 0"):
        fugitive_escape.parallel_env(map_seeds=bad)
