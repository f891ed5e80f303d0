"""Bad input gets a clear error naming what was wrong, and corrupts nothing."""

from __future__ import annotations

import numpy as np
import pytest

import fugitive_escape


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


def test_step_after_episode_end_names_the_problem():
    env = fugitive_escape.parallel_env(max_timesteps=1)
    env.reset(seed=0)
    env.step(ok_actions(env))
    with pytest.raises(ValueError, match="episode is over"):
        env.step({"party_0": np.zeros(2)})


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
    ],
)
def test_invalid_arguments_fail_at_construction_naming_the_argument(kwargs, name):
    with pytest.raises(ValueError, match=name):
        fugitive_escape.parallel_env(**kwargs)


def test_invalid_render_mode():
    with pytest.raises(ValueError, match="render_mode"):
        fugitive_escape.parallel_env(render_mode="human")
