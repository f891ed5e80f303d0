"""Bad input gets a clear error naming what was wrong, and corrupts nothing."""

from __future__ import annotations

import numpy as np
import pytest

import fugitive_escape
from fugitive_escape.env import EpisodeOverError


def snapshot(env):
    w = env.world
    return (w.t, w.positions.copy(), w.evader.position.copy(), w.rng.bit_generator.state)


@pytest.fixture
def started():
    env = fugitive_escape.parallel_env()
    env.reset(seed=0)
    return env


def ok_actions(env):
    return {a: np.zeros(2) for a in env.agents}


@pytest.mark.parametrize(
    ("value", "message"),
    [
        (np.array([np.nan, 0.0]), "NaN or inf"),
        (np.array([0.0, np.inf]), "NaN or inf"),
        (np.zeros(3), r"shape \(2,\)"),
        (np.zeros((1, 2)), r"shape \(2,\)"),
        ("left", "not numeric"),
        (np.array(["0.5", "1"]), "not numeric"),
        (np.array([1 + 1j, 0.0]), "complex"),  # numpy would only warn and drop 1j
        (np.array([1 + 0j, 0.0]), "complex"),  # refused by its type, not by its value
        (np.array([1j, 0.0], dtype=object), "not a real number"),
    ],
)
def test_bad_action_raises_naming_the_agent_and_changes_nothing(started, value, message):
    before = snapshot(started)
    actions = ok_actions(started)
    actions["party_3"] = value
    with pytest.raises(ValueError, match=f"party_3.*{message}|{message}.*party_3|'party_3'"):
        started.step(actions)
    after = snapshot(started)
    assert before[0] == after[0]
    np.testing.assert_array_equal(before[1], after[1])
    np.testing.assert_array_equal(before[2], after[2])
    assert before[3] == after[3]


def test_unknown_agent_raises(started):
    actions = ok_actions(started)
    actions["submarine_0"] = np.zeros(2)
    with pytest.raises(ValueError, match="unknown agent 'submarine_0'"):
        started.step(actions)


def test_missing_action_raises(started):
    actions = ok_actions(started)
    del actions["helicopter_0"]
    with pytest.raises(ValueError, match="no action for agent 'helicopter_0'"):
        started.step(actions)


def test_real_actions_of_any_numeric_kind_are_accepted(started):
    actions = {a: [0.5, -0.5] for a in started.agents}  # plain lists
    actions["party_0"] = np.array([1, 0], dtype=np.int8)
    actions["party_1"] = np.array([True, False])
    actions["party_2"] = np.array([0.5, 0.25], dtype=object)
    started.step(actions)
    assert started.world.t == 1


@pytest.mark.parametrize("actions", [{}, {"party_0": np.zeros(2)}], ids=["empty", "some"])
def test_step_after_episode_end_names_the_problem(actions):
    env = fugitive_escape.parallel_env(max_timesteps=1)
    env.reset(seed=0)
    env.step(ok_actions(env))
    assert env.agents == []
    message = r"step\(\) called after the episode is over .*; call reset\(\)"
    with pytest.raises(EpisodeOverError, match=message) as err:
        env.step(actions)  # {} used to fail deep in numpy: "operands could not be broadcast"
    assert isinstance(err.value, RuntimeError) and isinstance(err.value, ValueError)
    env.reset(seed=1)
    env.step(ok_actions(env))  # usable again after reset()


def test_aec_step_after_episode_end_warns_as_pettingzoo_does():
    # PettingZoo's AEC convention (OrderEnforcingWrapper): warn and ignore, no exception
    from pettingzoo.utils.env_logger import EnvLogger

    env = fugitive_escape.env(max_timesteps=1)
    env.reset(seed=0)
    for _agent in env.agent_iter():
        _, _, terminated, truncated, _ = env.last()
        env.step(None if terminated or truncated else np.zeros(2))
    EnvLogger.flush()
    env.step(np.zeros(2))
    assert any("step() called after all agents" in str(m) for m in EnvLogger.mqueue)
    EnvLogger.flush()


def test_step_before_reset_raises():
    with pytest.raises(RuntimeError, match="reset"):
        fugitive_escape.parallel_env().step({})


def test_out_of_range_actions_are_clipped_not_rejected(started):
    actions = ok_actions(started)
    actions["party_0"] = np.array([-7.0, 0.0])
    x0 = started.world.positions[0, 0]
    started.step(actions)
    assert started.world.positions[0, 0] == max(x0 - 20.0, 0.0)


@pytest.mark.parametrize(
    ("kwargs", "name"),
    [
        ({"detection_factor": -1.0}, "detection_factor"),
        ({"detection_factor": float("nan")}, "detection_factor"),
        ({"n_search_parties": 2.5}, "n_search_parties"),
        ({"max_timesteps": 0}, "max_timesteps"),
        ({"n_unknown_hideouts": 11}, "n_unknown_hideouts"),
        ({"mountain_centers": ((5000, 10),)}, "mountain_centers"),
        ({"camera_at_evader_start": 1}, "camera_at_evader_start"),
        ({"terrain_low": 0.9, "terrain_high": 0.5}, "terrain_low"),
        ({"detection_factr": 4.0}, "detection_factr"),
        ({"n_search_parties": 0, "n_helicopters": 0}, "n_search_parties"),
        ({"map_seed": -1}, "map_seed"),  # numpy's "expected non-negative integer" named nothing
        ({"map_seed": 1.5}, "map_seed"),
    ],
)
def test_invalid_arguments_fail_at_construction_naming_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=name):
        fugitive_escape.parallel_env(**kwargs)


def test_invalid_render_mode():
    with pytest.raises(ValueError, match="render_mode"):
        fugitive_escape.parallel_env(render_mode="human")
