"""The detection model: certain range, linear fall-off, cut-off, terrain at the detector."""

from __future__ import annotations

import numpy as np

import fugitive_escape
from fugitive_escape.detection import certain_range, detect, detection_probability


def test_certain_range_matches_the_spec_worked_example():
    # evader at 15, search party (k 0.75) in open ground (c 0.8): certain within 37 cells
    np.testing.assert_allclose(certain_range(4.0, 0.8, 0.75, 15.0), 37.0)
    np.testing.assert_allclose(certain_range(4.0, 0.2, 0.75, 15.0), 10.0)
    # a stationary target is still detectable at very short range (the "+1")
    np.testing.assert_allclose(certain_range(4.0, 0.8, 0.75, 0.0), 1.0)


def test_probability_one_inside_r100_linear_then_zero_beyond_3_r100():
    r100 = np.full(7, 10.0)
    d = np.array([0.0, 5.0, 9.999, 10.0, 20.0, 30.0, 30.001])
    np.testing.assert_allclose(detection_probability(d, r100), [1.0, 1.0, 1.0, 1.0, 0.5, 0.0, 0.0], atol=1e-4)
    np.testing.assert_array_equal(detection_probability(np.array([100.0, 1e6]), np.full(2, 10.0)), [0, 0])


def test_detect_draws_are_certain_inside_impossible_outside_and_linear_between():
    # r100 = 10: p = 1 within 10 cells, 1 - (d - 10) / 20 up to 30, 0 beyond
    distances = np.array([0.0, 5.0, 15.0, 20.0, 25.0, 29.0, 31.0])
    p = np.array([1.0, 1.0, 0.75, 0.5, 0.25, 0.05, 0.0])
    n = 20_000  # draws per distance: the 5-sigma band at p = 0.05 is +-0.0077
    rng = np.random.default_rng(0)
    xy = np.stack([np.repeat(distances, n // 4), np.zeros(len(distances) * (n // 4))], axis=1)
    hits = np.zeros(len(distances))
    for _ in range(4):  # one call draws n / 4 per distance
        hits += (
            detect(xy, np.array([0.0, 0.0]), np.full(len(xy), 10.0), rng).reshape(len(distances), -1).sum(1)
        )
    freq = hits / n
    np.testing.assert_array_equal(freq[[0, 1, 6]], [1.0, 1.0, 0.0])  # certain / impossible: exactly
    bound = 5 * np.sqrt(p * (1 - p) / n)  # binomial standard error, 5 sigma
    assert np.all(np.abs(freq - p) <= bound), (freq, p, bound)


def test_detect_inactive_detector_never_sees():
    rng = np.random.default_rng(0)
    seen = detect(np.zeros((2, 2)), np.zeros(2), np.full(2, 10.0), rng, np.array([True, False]))
    np.testing.assert_array_equal(seen, [True, False])


def test_terrain_is_read_at_the_detector_cell():
    env = fugitive_escape.parallel_env()
    env.reset(seed=0)
    w = env.world
    vis = w.terrain.visibility
    # a dense-forest cell and an open cell
    forest = np.argwhere(vis <= 0.2 + 1e-6)[1000]
    open_ = np.argwhere(vis >= 0.75)[1000]
    for cell in (forest, open_):
        w.positions[0] = cell
        w.evader.velocity = np.array([15.0, 0.0])
        w._team_detect()
        expected = 4.0 * vis[cell[0], cell[1]] * 0.75 * 15.0 + 1.0
        got = certain_range(4.0, w._detector_vis[:1], w._detector_k[:1], w.evader.speed)
        np.testing.assert_allclose(got, [expected], rtol=1e-6)


def test_first_detection_at_t0_is_the_start_camera():
    env = fugitive_escape.parallel_env()
    for seed in range(5):
        obs, infos = env.reset(seed=seed)
        o = obs["party_0"]
        last = env.layout.denormalise_detection(env.layout.get(o, "last_detection"))
        start = env.layout.get(o, "evader_start") * env.config.map_size
        np.testing.assert_allclose(last[1:3], start, atol=1e-3)
        assert last[0] == 0
        np.testing.assert_allclose(infos["party_0"]["evader_position"], start, atol=1e-3)
