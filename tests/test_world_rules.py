"""Rules of the world: termination at a hideout, truncation, the helicopter battery, rewards."""

from __future__ import annotations

import numpy as np

import fugitive_escape
from fugitive_escape.world import helicopters_grounded


def zero_actions(env):
    return {a: np.zeros(2) for a in env.agents}


def test_evader_at_a_hideout_terminates_everyone():
    env = fugitive_escape.parallel_env()
    env.reset(seed=0)
    w = env.world
    target = w.unknown_hideouts[0]
    w.evader.position = target + np.array([60.0, 0.0])  # just outside the 50-cell radius
    w.evader.goal = int(w.unknown_targets[0])
    done = False
    for _ in range(5):
        _, _, term, trunc, infos = env.step(zero_actions(env))
        if all(term.values()):
            done = True
            break
        assert not any(trunc.values())
    assert done
    assert env.agents == []
    assert np.linalg.norm(infos["party_0"]["evader_position"] - target) <= 50.0
    assert infos["party_0"]["episode_metrics"]["reached_hideout"] is True


def test_truncation_at_max_timesteps():
    env = fugitive_escape.parallel_env(max_timesteps=7)
    env.reset(seed=0)
    for _t in range(7):
        _, _, term, trunc, infos = env.step(zero_actions(env))
    assert all(trunc.values()) and not any(term.values())
    assert infos["helicopter_0"]["episode_metrics"]["length"] == 7
    assert infos["helicopter_0"]["episode_metrics"]["reached_hideout"] is False


def test_helicopter_flies_200_steps_then_is_grounded_for_40():
    env = fugitive_escape.parallel_env(max_timesteps=600)
    env.reset(seed=0)
    w = env.world
    heli = env.possible_agents.index("helicopter_0")
    moved, can_detect = [], []
    for _ in range(245):
        w.evader.position = w.positions[heli].copy()  # keep it right under the helicopter
        w.evader.goal = int(w.unknown_targets[0])
        before = w.positions[heli].copy()
        act = zero_actions(env)
        act["helicopter_0"] = np.array([0.3, 0.3]) * (1 if w.t % 2 == 0 else -1)
        _, _, _, _, _infos = env.step(act)
        moved.append(not np.array_equal(before, w.positions[heli]))
        can_detect.append(not w.grounded()[heli])
    moved = np.array(moved)
    assert moved[:200].all()
    assert not moved[200:240].any()  # grounded: does not move
    assert moved[240:].all()
    # grounded steps: the detection at t in [200, 240) is impossible for the helicopter
    grounded_t = np.arange(1, 246)[~np.array(can_detect)]
    np.testing.assert_array_equal(grounded_t, np.arange(200, 240))


def test_grounding_schedule_is_the_helicopter_state_over_a_rollout():
    env = fugitive_escape.parallel_env(
        max_timesteps=600, helicopter_flight_steps=30, helicopter_recharge_steps=7
    )
    env.reset(seed=2)
    w, c = env.world, env.world.config
    heli = w.is_helicopter
    schedule, state, moved = [], [], []
    for _ in range(100):
        schedule.append(helicopters_grounded(c, w.t))
        state.append(w.grounded())
        before = w.positions.copy()
        env.step({a: np.array([0.6, -0.6]) * (1 if w.t % 2 == 0 else -1) for a in env.agents})
        moved.append((w.positions != before).any(axis=1))
    schedule, state, moved = np.array(schedule), np.array(state), np.array(moved)
    assert schedule.any() and not schedule.all()  # both phases, several cycles
    np.testing.assert_array_equal(state, schedule[:, None] & heli)  # parties never ground
    np.testing.assert_array_equal(moved[:, heli], ~schedule[:, None])  # grounded: stays put
    # vectorised over steps: the same schedule
    np.testing.assert_array_equal(helicopters_grounded(c, np.arange(100)), schedule)
    np.testing.assert_array_equal(np.flatnonzero(schedule[:37]), np.arange(30, 37))


def test_grounded_helicopter_does_not_detect_even_on_top_of_the_evader():
    env = fugitive_escape.parallel_env(max_timesteps=600)
    env.reset(seed=1)
    w = env.world
    heli = env.possible_agents.index("helicopter_0")
    for _ in range(205):
        env.step(zero_actions(env)) if env.agents else None
        if not env.agents:
            break
    w.t = 210  # inside the grounded window
    w.positions[heli] = w.evader.position
    w._team_detect()
    assert not w.searcher_detected[heli]
    w.t = 100  # flying
    w._team_detect()
    assert w.searcher_detected[heli]


def test_reward_is_detection_bonus_minus_distance_shaping():
    env = fugitive_escape.parallel_env()
    env.reset(seed=3)
    _, rew, _, _, infos = env.step(zero_actions(env))
    w = env.world
    d = np.linalg.norm(w.positions - infos["party_0"]["evader_position"], axis=1) / 2428
    expected = 3.0 * infos["party_0"]["detected_by"] - 0.5 * d
    np.testing.assert_allclose([rew[a] for a in env.possible_agents], expected)


def test_searchers_are_blocked_by_the_mountain():
    env = fugitive_escape.parallel_env()
    env.reset(seed=0)
    w = env.world
    w.positions[0] = [1600.0 - 110.0, 1800.0]  # just west of the plus-shaped mountain
    for _ in range(20):
        act = zero_actions(env)
        act["party_0"] = np.array([1.0, 0.0])
        env.step(act)
        assert not w.terrain.mountain[int(w.positions[0, 0]), int(w.positions[0, 1])]


def test_action_norm_is_capped_and_components_clipped():
    env = fugitive_escape.parallel_env()
    env.reset(seed=0)
    w = env.world
    w.positions[0] = [300.0, 300.0]
    act = zero_actions(env)
    act["party_0"] = np.array([5.0, 5.0])  # clipped to (1, 1), then scaled to norm 1
    env.step(act)
    np.testing.assert_allclose(w.positions[0], np.rint([300 + 20 / np.sqrt(2), 300 + 20 / np.sqrt(2)]))


def test_evader_memory_is_reset_between_episodes():
    env = fugitive_escape.parallel_env()
    env.reset(seed=0)
    ev = env.world.evader
    for _ in range(10):
        ev.heli_tracked.push(True)
        ev.any_tracked.push(True)
    ev.gave_up = True
    env.reset(seed=0)
    ev = env.world.evader
    assert ev.heli_tracked.count == 0 and ev.any_tracked.count == 0 and not ev.gave_up
