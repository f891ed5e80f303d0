"""PettingZoo API compliance, seeding, pickling and registration of the env."""

from __future__ import annotations

import pickle

import numpy as np
import pytest
from conftest import random_actions
from pettingzoo.test import api_test, parallel_api_test

import fugitive_escape
from fugitive_escape import fugitive_escape_v0


def test_parallel_api(env):
    parallel_api_test(env, num_cycles=400)


def test_aec_api_checks_observations_in_spaces():
    api_test(fugitive_escape_v0.env(), num_cycles=200)


def test_metadata_and_spaces(env):
    assert env.metadata["name"] == "fugitive_escape_v0"
    assert "rgb_array" in env.metadata["render_modes"]
    assert env.metadata["render_fps"] > 0
    assert env.possible_agents == [f"party_{i}" for i in range(5)] + ["helicopter_0"]
    space = env.observation_space("helicopter_0")
    assert space is env.observation_space("helicopter_0")  # cached
    assert space.shape == (env.layout.size,)
    assert env.action_space("party_0").shape == (2,)
    with pytest.raises(ValueError, match="unknown agent 'nobody'"):
        env.observation_space("nobody")


def rollout(env, seed: int, steps: int, action_seed: int = 0):
    """Observations, rewards and evader positions of ``steps`` steps (resetting on done)."""
    rng = np.random.default_rng(action_seed)
    obs, infos = env.reset(seed=seed)
    obs_log, rew_log, pos_log = [np.stack(list(obs.values()))], [], []
    for _ in range(steps):
        if not env.agents:
            obs, infos = env.reset()
            obs_log.append(np.stack(list(obs.values())))
        obs, rew, _, _, infos = env.step(random_actions(env, rng))
        obs_log.append(np.stack(list(obs.values())))
        rew_log.append(list(rew.values()))
        pos_log.append(next(iter(infos.values()))["evader_position"])
    return np.stack(obs_log), np.array(rew_log), np.stack(pos_log)


def test_same_seed_same_trajectory_over_many_steps(env):
    other = fugitive_escape.parallel_env()
    a = rollout(env, seed=7, steps=400)  # crosses at least one episode boundary
    b = rollout(other, seed=7, steps=400)
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x, y)


def test_different_seeds_differ(env):
    a = rollout(env, seed=1, steps=30)
    b = rollout(env, seed=2, steps=30)
    assert not np.array_equal(a[0], b[0])
    assert not np.array_equal(a[2], b[2])


def test_reset_with_seed_restarts_the_stream(env):
    a = rollout(env, seed=3, steps=50)
    rollout(env, seed=4, steps=10)
    b = rollout(env, seed=3, steps=50)
    np.testing.assert_array_equal(a[0], b[0])


def test_no_global_rng_is_used(env):
    np.random.seed(0)
    a = rollout(env, seed=5, steps=40)
    np.random.seed(123)
    np.random.random(17)
    b = rollout(env, seed=5, steps=40)
    np.testing.assert_array_equal(a[0], b[0])


def test_pickle_round_trip_continues_identically(env):
    rng = np.random.default_rng(0)
    env.reset(seed=11)
    for _ in range(20):
        env.step(random_actions(env, rng))
    clone = pickle.loads(pickle.dumps(env))
    assert len(pickle.dumps(env)) < 2_000_000  # the map is rebuilt from the cache, not pickled
    actions = [random_actions(env, rng) for _ in range(30)]
    for act in actions:
        o1, r1, *_ = env.step(act)
        o2, r2, *_ = clone.step(act)
        np.testing.assert_array_equal(np.stack(list(o1.values())), np.stack(list(o2.values())))
        assert r1 == r2


def test_registered_id_builds_the_env():
    assert "FugitiveEscape-v0" in fugitive_escape.registered_ids()
    e = fugitive_escape.make("FugitiveEscape-v0", detection_factor=7.0)
    assert e.config.detection_factor == 7.0
    with pytest.raises(ValueError, match="unknown env id"):
        fugitive_escape.make("FugitiveEscape-v9")


def test_observations_never_hold_the_true_evader_position(env):
    """No field of the layout holds the evader's true position, absolute or relative to the
    searcher, but for a detection record of this very step."""
    rng = np.random.default_rng(1)
    layout, size = env.layout, env.config.map_size
    env.reset(seed=0)
    checked = set()
    for _ in range(150):
        if not env.agents:
            env.reset()
        obs, _, _, _, infos = env.step(random_actions(env, rng))
        truth = next(iter(infos.values()))["evader_position"] / size
        seen_now = env.world.last_detection is not None and env.world.last_detection[0] == env.world.t
        for o in obs.values():
            own = layout.get(o, "own_position")
            for name, f in layout.fields.items():
                if name == "last_detection" and seen_now:
                    continue  # a searcher or camera saw it this step: legitimately current
                values = o[f.slice].astype(np.float64)
                if len(values) < 2:
                    continue
                pairs = np.lib.stride_tricks.sliding_window_view(values, 2)  # every (x, y) window
                for target in (truth, truth - own):  # absolute, and relative to the searcher
                    hit = np.all(np.abs(pairs - target) < 1e-5, axis=1)
                    assert not hit.any(), f"field {name!r} holds the true evader position at t={env.world.t}"
                checked.add(name)
    assert checked == {n for n, f in layout.fields.items() if f.size >= 2}  # every field looked at


def test_episode_end_infos_carry_metrics(env):
    rng = np.random.default_rng(2)
    env.reset(seed=0)
    infos = {}
    while env.agents:
        _, _, term, _trunc, infos = env.step(random_actions(env, rng))
    m = next(iter(infos.values()))["episode_metrics"]
    assert set(m) == {"detection_rate", "closest_distance", "reward", "length", "reached_hideout"}
    assert m["length"] == env.world.t
    assert 0 <= m["detection_rate"] <= 1
    assert m["reached_hideout"] == all(term.values())


def test_info_arrays_shared_between_agents_are_read_only(env):
    _, infos = env.reset(seed=0)
    with pytest.raises(ValueError, match="read-only"):
        infos["party_0"]["evader_position"][0] = -1.0
    np.testing.assert_array_equal(infos["party_1"]["evader_position"], env.world.evader.position)


def test_pettingzoo_render_test_passes_with_human_and_rgb_array():
    import matplotlib
    import matplotlib.pyplot as plt
    from pettingzoo.test import render_test

    matplotlib.use("Agg")  # the window is drawn off screen (no display needed)
    before = set(plt.get_fignums())
    assert fugitive_escape_v0.FugitiveEscapeEnv.metadata["render_modes"] == ["human", "rgb_array"]
    render_test(lambda render_mode=None: fugitive_escape_v0.env(render_mode=render_mode))
    assert set(plt.get_fignums()) == before  # render_test's close() closed the window


def test_human_window_shows_the_rgb_array_frame_at_every_step():
    import matplotlib
    import matplotlib.pyplot as plt

    matplotlib.use("Agg")
    before = set(plt.get_fignums())
    human = fugitive_escape.parallel_env(render_mode="human", max_timesteps=5)
    rgb = fugitive_escape.parallel_env(render_mode="rgb_array", max_timesteps=5)
    human.reset(seed=3)
    rgb.reset(seed=3)
    np.testing.assert_array_equal(human.window.frame, rgb.render())  # reset drew the window
    assert human.window.figure.canvas.get_width_height() == (512, 512)  # pixel for pixel
    rng = np.random.default_rng(0)
    while human.agents:
        actions = random_actions(human, rng)
        human.step(actions)
        rgb.step(actions)
        np.testing.assert_array_equal(human.window.frame, rgb.render())  # step drew it
    assert human.render() is None
    other = fugitive_escape.parallel_env(render_mode="human", max_timesteps=5)
    other.reset(seed=4)
    assert other.window.figure is not human.window.figure  # one window per env
    other.close()
    np.testing.assert_array_equal(human.window.frame, rgb.render())  # untouched by the other
    clone = pickle.loads(pickle.dumps(human))  # the window is not copied
    assert clone.window is None
    human.close()
    assert human.window is None and set(plt.get_fignums()) == before
