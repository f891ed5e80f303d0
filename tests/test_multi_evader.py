"""Several evaders at once (``n_evaders``), and the one-evader game kept bit for bit."""

from __future__ import annotations

import json
import pathlib
import pickle

import numpy as np
import pytest
from conftest import random_actions
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test
from single_evader_reference import CASES, episode_digest, layout_record

import fugitive_escape
from fugitive_escape import fugitive_escape_v0, render
from fugitive_escape.observation import (
    OBSERVATION_VERSION,
    OBSERVATION_VERSION_MULTI,
    ObservationLayout,
    detection_record,
)

REFERENCE = pathlib.Path(__file__).parent / "data" / "single_evader_reference.json"
CASE_KWARGS = {name: (kwargs, policy) for name, kwargs, policy, _ in CASES}


def _reference_episodes() -> list[tuple[str, str]]:
    cases = json.loads(REFERENCE.read_text())["cases"]
    return [(case, seed) for case, episodes in cases.items() for seed in episodes if seed != "layout"]


@pytest.mark.parametrize("explicit", [False, True], ids=["default", "n_evaders=1"])
@pytest.mark.parametrize("case,seed", _reference_episodes())
def test_one_evader_episodes_are_bit_identical_to_before(case, seed, explicit):
    """Whole episodes (observations, rewards, terminations, truncations, infos, every byte)
    against digests written by tests/single_evader_reference.py on the env of e0b4f5a."""
    expected = json.loads(REFERENCE.read_text())["cases"][case][seed]
    kwargs, policy = CASE_KWARGS[case]
    kwargs = {**kwargs, "n_evaders": 1} if explicit else kwargs
    assert episode_digest(fugitive_escape.parallel_env, kwargs, policy, int(seed)) == expected


@pytest.mark.parametrize("case", list(CASE_KWARGS))
def test_one_evader_layout_and_spaces_are_those_of_before(case):
    expected = json.loads(REFERENCE.read_text())["cases"][case]["layout"]
    for kwargs in (CASE_KWARGS[case][0], {**CASE_KWARGS[case][0], "n_evaders": 1}):
        record = layout_record(fugitive_escape.parallel_env, kwargs)
        assert record == expected
        assert record["layout"]["version"] == OBSERVATION_VERSION == "fugitive-escape-obs-1"


# -- the API ---------------------------------------------------------------------------
@pytest.mark.parametrize(
    "kwargs",
    [
        {"n_evaders": 2},
        {"n_evaders": 3},
        # no start cameras (no record at t = 0), no known hideouts, a short episode
        {"n_evaders": 3, "camera_at_evader_start": False, "n_known_hideouts": 0, "max_timesteps": 150},
    ],
    ids=["2", "3", "3-bare"],
)
def test_parallel_api(kwargs):
    parallel_api_test(fugitive_escape.parallel_env(**kwargs), num_cycles=400)


@pytest.mark.parametrize("n_evaders", [2, 3])
def test_parallel_seed_test(n_evaders):
    parallel_seed_test(lambda: fugitive_escape.parallel_env(n_evaders=n_evaders), num_cycles=300)


def test_aec_api():
    api_test(fugitive_escape_v0.env(n_evaders=2), num_cycles=200)


@pytest.mark.parametrize(
    "kwargs,message",
    [
        ({"n_evaders": 0}, "n_evaders must be >= 1, got 0"),
        ({"n_evaders": -2}, "n_evaders must be >= 1, got -2"),
        ({"n_evaders": 2.5}, "n_evaders must be an int, got 2.5"),
        ({"n_evaders": "2"}, "n_evaders must be an int, got '2'"),
        ({"n_evaders": True}, "n_evaders must be an int, got True"),
        ({"n_evaders": None}, "n_evaders must be an int, got None"),
        ({"n_evaders": 2, "evader_starts": ((2200, 2200),)}, "evader_starts must hold one"),
        ({"evader_starts": ((3000, 2200),)}, "evader_starts: point (3000, 2200) is not inside"),
        ({"evader_starts": ((1600, 1800),)}, "evader_starts: point (1600, 1800) is inside a mountain"),
        ({"evader_starts": 5}, "evader_starts must be a sequence"),
        ({"evader_start_spacing": -1.0}, "evader_start_spacing must be >= 0, got -1.0"),
    ],
)
def test_bad_evader_arguments_name_the_argument_in_one_line(kwargs, message):
    with pytest.raises(ValueError) as err:
        fugitive_escape.parallel_env(**kwargs)
    assert message in str(err.value)
    assert "\n" not in str(err.value)


def test_numpy_integer_n_evaders_is_accepted():
    env = fugitive_escape.parallel_env(n_evaders=np.int64(2))
    assert env.config.n_evaders == 2 and type(env.config.n_evaders) is int


# -- the layout --------------------------------------------------------------------------
def test_layout_version_2_has_one_block_of_detection_fields_per_evader():
    env = fugitive_escape.parallel_env(n_evaders=3)
    lay, one = env.layout, fugitive_escape.parallel_env().layout
    assert lay.version == OBSERVATION_VERSION_MULTI == "fugitive-escape-obs-2"
    assert lay.size == one.size + 2 * 14 == 63
    assert lay.base_size == one.base_size + 2  # detected_now: one number per evader
    assert lay["detected_now"] == slice(21, 24)
    names = [f"{n}_{e}" for e in range(3) for n in ("evader_start", "last_detection", "previous_detection")]
    assert all(n in lay.fields for n in names)
    for e in range(3):
        block = lay.evader_detection_slice(e)
        assert block == slice(lay.base_size + 13 * e, lay.base_size + 13 * (e + 1))
        for name in ("evader_start", "last_detection", "previous_detection", "time_since_detection"):
            inner = lay.detection_field(name)  # the same place in every block, and in version 1
            assert inner == one.detection_field(name)
            assert lay.evader_field(name, e) == lay[f"{name}_{e}"]
            assert lay.evader_field(name, e) == slice(block.start + inner.start, block.start + inner.stop)
    assert one.evader_field("last_detection", 0) == one["last_detection"]
    assert one.evader_detection_slice(0) == one.detection_slice
    with pytest.raises(KeyError, match="one per evader"):
        lay["last_detection"]
    with pytest.raises(IndexError, match="evader 3 out of range"):
        lay.evader_detection_slice(3)


def test_layout_dicts_round_trip_and_name_their_version():
    lay = fugitive_escape.parallel_env(n_evaders=2).layout
    data = lay.to_dict()
    assert data["version"] == OBSERVATION_VERSION_MULTI and data["n_evaders"] == 2
    assert ObservationLayout.from_dict(data) == lay
    one = fugitive_escape.parallel_env().layout
    assert "n_evaders" not in one.to_dict()
    assert ObservationLayout.from_dict(one.to_dict()) == one != lay
    with pytest.raises(ValueError, match="does not match n_evaders=1"):
        ObservationLayout.from_dict({**data, "n_evaders": 1})
    with pytest.raises(ValueError, match="'fugitive-escape-obs-9' is not one of"):
        ObservationLayout.from_dict({**data, "version": "fugitive-escape-obs-9"})


# -- the game ----------------------------------------------------------------------------
def _chase(env, infos, rng):
    """Every searcher heads for the nearest evader still in the game (true positions)."""
    info = next(iter(infos.values()))
    xy = np.asarray(info["evader_position"]).reshape(-1, 2)
    inside = np.asarray(info.get("evader_in_game", [True]))
    out = {}
    for i, a in enumerate(env.agents):
        d = xy[inside] - env.world.positions[i]
        d = d[np.argmin(np.hypot(*d.T))]
        out[a] = (d / max(np.hypot(*d), 1e-9) + rng.normal(0, 0.3, size=2)).astype(np.float32)
    return out


def _play(env, seed, policy="chase"):
    """Every step's ``(infos before, rewards, terminations, truncations, infos, obs, world)``
    with ``world`` the searchers' positions and each evader's latest detection after it."""
    rng = np.random.default_rng(seed)
    obs, infos = env.reset(seed=seed)
    steps = []
    while env.agents:
        before = infos
        act = _chase(env, infos, rng) if policy == "chase" else random_actions(env, rng)
        obs, rew, term, trunc, infos = env.step(act)
        w = env.world
        state = {
            "positions": w.positions.copy(),
            "last": list(w.last_detections),
            "previous": list(w.previous_detections),
            "t": w.t,
        }
        steps.append((before, rew, term, trunc, infos, obs, state))
    return steps


def test_each_evader_has_its_own_start_hideouts_and_camera():
    env = fugitive_escape.parallel_env(n_evaders=3)
    obs, infos = env.reset(seed=4)
    w, c = env.world, env.config
    starts = w.evader_starts
    assert starts.shape == (3, 2) and (starts >= c.evader_spawn_low).all() and (starts < c.map_size).all()
    gaps = [np.hypot(*(starts[i] - starts[j])) for i in range(3) for j in range(i)]
    assert min(gaps) >= c.evader_start_spacing
    np.testing.assert_array_equal(infos["party_0"]["evader_position"], starts)
    # evader 0 starts where the single evader of this seed does
    single = fugitive_escape.parallel_env()
    single.reset(seed=4)
    np.testing.assert_array_equal(starts[0], single.world.evader_start)
    np.testing.assert_array_equal(w.positions, single.world.positions)
    # unknown hideouts drawn per evader, known ones shared; each is its goal's set
    for e, ev in enumerate(w.evaders):
        np.testing.assert_array_equal(ev.unknown_targets, w.evader_unknown_targets[e])
        np.testing.assert_array_equal(ev.known_targets, w.known_targets)
        np.testing.assert_array_equal(w.evader_hideouts[e][: c.n_known_hideouts], w.known_hideouts)
        assert ev.goal in ev.unknown_targets
    # a camera at every start: each evader is detected at t = 0, its block says so
    lay = env.layout
    o = obs["party_0"]
    for e in range(3):
        assert any((cam == starts[e]).all() for cam in w.cameras)
        expected = detection_record(0, starts[e], np.zeros(2)) / lay.record_scale
        np.testing.assert_allclose(o[lay.evader_field("last_detection", e)], expected, rtol=1e-6)
        np.testing.assert_allclose(o[lay.evader_field("evader_start", e)], starts[e] / c.map_size, rtol=1e-6)
        assert o[lay.evader_field("previous_detection", e)][0] == -1.0


@pytest.mark.parametrize("n_evaders", [1, 2])
def test_fixed_starts_keep_the_rest_of_the_seeds_episode(n_evaders):
    starts = ((2300, 2300), (2100, 2400))[:n_evaders]
    env = fugitive_escape.parallel_env(n_evaders=n_evaders, evader_starts=starts)
    env.reset(seed=3)
    np.testing.assert_array_equal(env.world.evader_starts, np.array(starts, dtype=float))
    np.testing.assert_array_equal(env.world.evader.position, starts[0])
    assert any((cam == starts[-1]).all() for cam in env.world.cameras)  # the start camera
    drawn = fugitive_escape.parallel_env(n_evaders=n_evaders)
    drawn.reset(seed=3)
    np.testing.assert_array_equal(env.world.positions, drawn.world.positions)
    np.testing.assert_array_equal(env.world.known_hideouts, drawn.world.known_hideouts)


def test_an_evader_at_a_hideout_leaves_and_the_episode_goes_on_until_all_have():
    # one known hideout candidate, evader 1 starts 20 cells from it: it leaves on step 1
    known = (1200, 1200)
    env = fugitive_escape.parallel_env(
        n_evaders=2, known_hideout_candidates=(known,), evader_starts=((2300, 2300), (1220, 1200))
    )
    steps = _play(env, seed=0)
    assert len(steps) > 5
    left_at = steps[0][4]["party_0"]["evader_position"][1]
    for k, (_, _, term, trunc, infos, _, _) in enumerate(steps):
        info = infos["party_0"]
        last = k == len(steps) - 1
        assert not info["evader_in_game"][1]
        assert info["evader_in_game"][0] == (not last or all(trunc.values()))
        # gone: it stays where it left and no one detects it
        np.testing.assert_array_equal(info["evader_position"][1], left_at)
        if k >= 1:
            assert not info["detected_by"][1].any() and not info["camera_detected"][1]
        assert all(term.values()) == (last and not info["evader_in_game"][0])
        assert set(term.values()) == {all(term.values())} and set(trunc.values()) == {all(trunc.values())}
    assert np.hypot(*(left_at - np.array(known))) <= env.config.hideout_radius
    m = steps[-1][4]["party_0"]["episode_metrics"]
    assert m["per_evader"][1]["length"] == 1 and m["per_evader"][1]["reached_hideout"]
    assert m["per_evader"][0]["length"] == len(steps) == m["length"]


def test_rewards_detection_and_metrics_per_evader():
    """Rewards, observations' detected_now and episode_metrics recomputed from the infos."""
    env = fugitive_escape.parallel_env(n_evaders=2, max_timesteps=400)
    c, lay = env.config, env.layout
    steps = _play(env, seed=1)
    in_game_steps, detected_steps, closest, any_steps, team = np.zeros(2), np.zeros(2), np.zeros(2), 0, 0.0
    for before, rew, _, _, infos, obs, state in steps:
        info = infos["party_0"]
        inside = before["party_0"].get("evader_in_game", np.ones(2, dtype=bool))  # this step's
        xy, det = info["evader_position"], info["detected_by"]
        d = np.sqrt(((state["positions"][None] - xy[:, None]) ** 2).sum(axis=2)) / c.map_size
        expected = c.detection_reward * det.sum(axis=0) - c.distance_penalty * d[inside].min(axis=0)
        np.testing.assert_array_equal(np.array(list(rew.values())), expected)
        np.testing.assert_array_equal(
            np.stack([o[lay["detected_now"]] for o in obs.values()]), det.T.astype(np.float32)
        )
        in_game_steps += inside
        detected_steps += det.any(axis=1) & inside
        closest += np.where(inside, d.min(axis=1), 0.0)
        any_steps += bool(det.any())
        team += sum(rew.values())
    assert detected_steps.sum() > 10  # the chase detects both
    m = steps[-1][4]["party_0"]["episode_metrics"]
    rates = detected_steps / in_game_steps
    assert [p["detection_rate"] for p in m["per_evader"]] == pytest.approx(rates.tolist(), rel=1e-12)
    assert [p["closest_distance"] for p in m["per_evader"]] == pytest.approx(
        (closest / in_game_steps).tolist()
    )
    assert [p["length"] for p in m["per_evader"]] == in_game_steps.astype(int).tolist()
    assert m["detection_rate"] == pytest.approx(rates.mean(), rel=1e-12)
    assert m["any_detection_rate"] == pytest.approx(any_steps / len(steps), rel=1e-12)
    assert m["reward"] == pytest.approx(team / len(steps))
    assert m["length"] == len(steps)
    assert m["reached_hideout"] == all(p["reached_hideout"] for p in m["per_evader"])
    assert m["evaders_reached_hideout"] == sum(p["reached_hideout"] for p in m["per_evader"])


def test_each_evader_reacts_to_the_searchers():
    env = fugitive_escape.parallel_env(n_evaders=2)
    modes = [set(), set()]
    for _, _, _, _, infos, _, _ in _play(env, seed=2):
        for e, mode in enumerate(infos["party_0"]["evader_mode"]):
            modes[e].add(mode)
    for e in range(2):
        assert {"evade", "hide"} & modes[e], modes[e]


def test_detection_blocks_follow_each_evaders_records():
    env = fugitive_escape.parallel_env(n_evaders=2, max_timesteps=200)
    lay = env.layout
    steps = _play(env, seed=5)
    assert len({state["last"][1][0] for *_, state in steps}) > 3  # new detections of evader 1
    for *_, obs, state in steps:
        o = obs["helicopter_0"]
        for e in range(2):
            last = state["last"][e]
            np.testing.assert_allclose(
                o[lay.evader_field("last_detection", e)], np.clip(last / lay.record_scale, -1, 1), rtol=1e-6
            )
            assert o[lay.evader_field("time_since_detection", e)][0] == pytest.approx(
                min((state["t"] - last[0]) / lay.max_timesteps, 1.0), rel=1e-6
            )


def test_pickle_round_trip_continues_identically():
    env = fugitive_escape.parallel_env(n_evaders=2)
    rng = np.random.default_rng(0)
    env.reset(seed=11)
    for _ in range(20):
        env.step(random_actions(env, rng))
    clone = pickle.loads(pickle.dumps(env))
    for _ in range(30):
        act = random_actions(env, rng)
        o1, r1, *_ = env.step(act)
        o2, r2, *_ = clone.step(act)
        np.testing.assert_array_equal(np.stack(list(o1.values())), np.stack(list(o2.values())))
        assert r1 == r2


def test_frames_draw_each_evader_in_its_colour_and_the_legend_names_them():
    env = fugitive_escape.parallel_env(n_evaders=3, render_mode="rgb_array")
    env.reset(seed=2)
    frame = env.render()
    size = frame.shape[0]
    for e, ev in enumerate(env.world.evaders):
        col, row = np.rint(render.to_pixel(ev.position, env.config.map_size, size)).astype(int)
        assert tuple(frame[row, col]) == render.evader_colour(e)
    labels = [e.label for e in render.legend_entries(n_evaders=3)]
    assert [lab for lab in labels if lab.startswith("evader")] == [
        "evader 0 + trail",
        "evader 1 + trail",
        "evader 2 + trail",
    ]
    assert "evader + trail" in [e.label for e in render.legend_entries()]
    band = render.legend_band(512, n_evaders=3)
    assert band.shape[0] == render.legend_height(512, n_evaders=3) >= render.legend_height(512)
    assert tuple(render.with_legend(frame, n_evaders=3).shape) == (size + band.shape[0], 512, 3)


def test_observations_never_hold_a_true_evader_position():
    """No field holds any evader's true position, absolute or relative to the searcher, but
    for that evader's detection records of a position it is at again (this very step's, or
    an earlier one it came back to: a hiding evader may step back and forth)."""
    env = fugitive_escape.parallel_env(n_evaders=2, max_timesteps=150)
    lay, size = env.layout, env.config.map_size
    checked = set()
    for _, _, _, _, infos, obs, state in _play(env, seed=3):
        truths = infos["party_0"]["evader_position"] / size
        for o in obs.values():
            own = lay.get(o, "own_position")
            for name, f in lay.fields.items():
                values = o[f.slice].astype(np.float64)
                if len(values) < 2:
                    continue
                pairs = np.lib.stride_tricks.sliding_window_view(values, 2)
                for e, truth in enumerate(truths):
                    record = {
                        f"last_detection_{e}": state["last"][e],
                        f"previous_detection_{e}": state["previous"][e],
                    }
                    rec = record.get(name)
                    if rec is not None and np.array_equal(rec[1:3], infos["party_0"]["evader_position"][e]):
                        continue  # a record of where it is now: legitimately current
                    for target in (truth, truth - own):
                        assert not np.all(np.abs(pairs - target) < 1e-5, axis=1).any(), (name, e, state["t"])
                checked.add(name)
    assert checked == {n for n, f in lay.fields.items() if f.size >= 2}
