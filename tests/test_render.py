"""Tests of fugitive_escape.render: frames, the background cache, GIFs, record_episode."""

from __future__ import annotations

import numpy as np
import pytest
from PIL import Image

import fugitive_escape
from fugitive_escape import render

SIZE = 512


@pytest.fixture(scope="module")
def env():
    """One rendering env for the module, 40 random steps into a seeded episode."""
    e = fugitive_escape.parallel_env(render_mode="rgb_array")
    e.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(40):
        e.step({a: rng.uniform(-1.0, 1.0, 2) for a in e.agents})
    return e


def _pixel(xy, map_size: int, size: int) -> tuple[int, int]:
    """(row, column) of a map point in cells, origin bottom-left, row 0 north."""
    s = size / map_size
    return int((map_size - xy[1] - 0.5) * s), int((xy[0] + 0.5) * s)


def _is_red(rgb: np.ndarray) -> bool:
    r, g, b = (int(v) for v in rgb)
    return r > 180 and g < 90 and b < 90


def test_frame_shape_and_dtype(env):
    frame = env.render()
    assert frame.shape == (SIZE, SIZE, 3)
    assert frame.dtype == np.uint8
    assert frame.flags.writeable
    small = render.draw_frame(env.world, list(env.trail), size=128)
    assert small.shape == (128, 128, 3)


def test_evader_pixel_is_red_and_frame_follows_the_evader(env):
    world = env.world
    n = world.terrain.size
    before = render.draw_frame(world, [])
    old = world.evader.position.copy()
    row, col = _pixel(old, n, SIZE)
    assert _is_red(before[row, col]), before[row, col]
    new = old + np.array([-300.0, -300.0])
    try:
        world.evader.position = new
        after = render.draw_frame(world, [])
    finally:
        world.evader.position = old
    assert not np.array_equal(before, after)
    row2, col2 = _pixel(new, n, SIZE)
    assert _is_red(after[row2, col2])
    assert not _is_red(after[row, col])


def test_frame_changes_with_a_step(env):
    frame0 = env.render()
    rng = np.random.default_rng(1)
    env.step({a: rng.uniform(-1.0, 1.0, 2) for a in env.agents})
    assert not np.array_equal(frame0, env.render())


def test_gaussians_are_drawn(env):
    plain = render.draw_frame(env.world, [])
    mixture = [(0.7, (0.3, 0.3), (0.05, 0.03)), (0.3, np.array([0.6, 0.2]), 0.02)]
    with_g = render.draw_frame(env.world, [], gaussians=mixture)
    assert with_g.shape == plain.shape
    assert not np.array_equal(plain, with_g)


def test_background_is_cached_per_terrain_and_size(env, monkeypatch):
    terrain = env.world.terrain
    calls = []
    compute = render._compute_background

    def counting(t, size):
        calls.append(size)
        return compute(t, size)

    monkeypatch.setattr(render, "_compute_background", counting)
    size = 200  # not used elsewhere in this module: the first call computes it
    first = render.background(terrain, size)
    for _ in range(3):
        render.draw_frame(env.world, list(env.trail), size=size)
    assert render.background(terrain, size) is first
    assert calls == [size]


def test_save_gif_writes_atomically(tmp_path):
    rng = np.random.default_rng(0)
    frames = [rng.integers(0, 256, size=(32, 48, 3), dtype=np.uint8) for _ in range(4)]
    path = render.save_gif(frames, tmp_path / "sub" / "ep.gif", fps=5)
    assert path == tmp_path / "sub" / "ep.gif"
    with Image.open(path) as im:
        assert im.format == "GIF"
        assert im.n_frames == 4
        assert im.size == (48, 32)
    assert sorted(p.name for p in path.parent.iterdir()) == ["ep.gif"]


def test_save_gif_rejects_bad_frames(tmp_path):
    with pytest.raises(ValueError, match="empty"):
        render.save_gif([], tmp_path / "a.gif")
    a = np.zeros((8, 8, 3), np.uint8)
    with pytest.raises(ValueError, match="shape"):
        render.save_gif([a, np.zeros((8, 9, 3), np.uint8)], tmp_path / "b.gif")
    assert list(tmp_path.iterdir()) == []


def test_render_without_render_mode_returns_none():
    e = fugitive_escape.parallel_env()
    e.reset(seed=0)
    with pytest.warns(UserWarning, match="render_mode"):
        assert e.render() is None


def test_record_episode(tmp_path):
    e = fugitive_escape.parallel_env(render_mode="rgb_array", max_timesteps=5)
    rng = np.random.default_rng(0)

    def policy(observations, env_):
        return {a: rng.uniform(-1.0, 1.0, 2) for a in observations}

    metrics = render.record_episode(e, policy, tmp_path / "ep.gif", seed=0, max_steps=5)
    with Image.open(tmp_path / "ep.gif") as im:
        assert im.n_frames == 6  # reset + 5 steps
    assert metrics["length"] == 5


def test_record_episode_needs_rgb_array(tmp_path):
    e = fugitive_escape.parallel_env()
    with pytest.raises(ValueError, match="render_mode"):
        render.record_episode(e, lambda o, _: {}, tmp_path / "x.gif")


def test_gif_gets_ordinary_file_permissions(tmp_path):
    import os
    import stat

    path = render.save_gif([np.zeros((8, 8, 3), np.uint8)] * 2, tmp_path / "a.gif")
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask
