"""Generated terrain, mountains, the map cache and the cost-to-go planner."""

from __future__ import annotations

import numpy as np

from fugitive_escape import terrain as terrain_mod
from fugitive_escape.config import FugitiveConfig
from fugitive_escape.planner import get_planner, pool_grid
from fugitive_escape.terrain import generate_visibility, get_terrain, mountain_mask

SMALL = FugitiveConfig(map_size=300, terrain_feature_scale=60.0, mountain_centers=((150, 150),),
                       known_hideout_candidates=((10, 10),), unknown_hideout_candidates=((290, 20), (20, 290)),
                       evader_spawn_low=250, camera_net_x=240, camera_net_y=240, camera_net_start=240,
                       camera_net_end=299, mountain_arm_length=60, mountain_arm_width=30)  # fmt: skip


def test_terrain_is_deterministic_per_map_seed():
    a = generate_visibility(SMALL)
    b = generate_visibility(SMALL)
    c = generate_visibility(SMALL.replace(map_seed=1))
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)


def test_terrain_range_and_darkening():
    vis = generate_visibility(FugitiveConfig())
    assert vis.shape == (2428, 2428) and vis.dtype == np.float32
    assert vis.min() == np.float32(0.2) and np.isclose(vis.max(), 0.8)
    # nothing is left between the dense value and the darkening threshold
    assert not ((vis > 0.2 + 1e-6) & (vis < 0.45 - 1e-6)).any()
    dense = (vis <= 0.2 + 1e-6).mean()
    assert 0.1 < dense < 0.6  # large dense-forest patches, not all forest


def test_mountain_is_a_plus_of_two_rectangles():
    m = mountain_mask(FugitiveConfig())
    assert m[1600, 1800] and m[1600 - 97, 1800] and m[1600, 1800 + 97]
    assert not m[1600 - 97, 1800 - 97]  # the corner of the bounding box is free
    assert not m[1600 - 99, 1800] and not m[1600, 1800 + 99]
    assert m.sum() == 195 * 97 + 97 * 195 - 97 * 97


def test_terrain_is_cached_per_key():
    terrain_mod.clear_cache()
    a = get_terrain(SMALL)
    assert get_terrain(SMALL.replace(detection_factor=7.0)) is a  # same map, other rules
    assert get_terrain(SMALL.replace(map_seed=3)) is not a


def test_pooling_keeps_the_remainder():
    t = get_terrain(FugitiveConfig())
    vis, blocked = pool_grid(t, 20)
    assert vis.shape == (122, 122)  # ceil(2428 / 20), the last 8 cells included
    np.testing.assert_allclose(vis[-1, -1], t.visibility[2420:, 2420:].min())
    assert blocked[1600 // 20, 1800 // 20]


def test_planner_paths_reach_every_hideout_without_entering_the_mountain():
    config = FugitiveConfig()
    t = get_terrain(config)
    p = get_planner(config, t)
    for k in range(len(p.targets)):
        x, y = 2300.0, 2300.0
        for _ in range(1500):
            if np.hypot(x - p.targets[k, 0], y - p.targets[k, 1]) < 10:
                break
            wx, wy = p.waypoint(k, x, y)
            d = np.hypot(wx - x, wy - y)
            x, y = x + (wx - x) / d * min(15, d), y + (wy - y) / d * min(15, d)
            assert not t.is_mountain(x, y)
        else:
            raise AssertionError(f"no path to hideout {k}")


def test_planner_prefers_dense_forest():
    config = FugitiveConfig()
    t = get_terrain(config)
    p = get_planner(config, t)
    x, y, vis_path = 2300.0, 2300.0, []
    k = 16  # (1077, 1445)
    while np.hypot(x - p.targets[k, 0], y - p.targets[k, 1]) > 10:
        wx, wy = p.waypoint(k, x, y)
        d = np.hypot(wx - x, wy - y)
        x, y = x + (wx - x) / d * min(15, d), y + (wy - y) / d * min(15, d)
        vis_path.append(t.visibility_at(x, y))
    # the straight line from the corner is much more exposed than the planned path
    line = np.linspace([2300, 2300], p.targets[k], 200)
    vis_line = [t.visibility_at(*q) for q in line]
    assert np.mean(vis_path) < np.mean(vis_line)
