"""Tests of fugitive_escape.render: frames, the background cache, the legend, GIFs, record_episode."""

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


# -- legend --------------------------------------------------------------------------------
class _Recording(dict):
    """A ``MARKS`` stand-in that notes every style looked up."""

    def __init__(self, *args):
        super().__init__(*args)
        self.used: set[str] = set()

    def __getitem__(self, key):
        self.used.add(key)
        return super().__getitem__(key)


def _legend_keys(gaussians: bool) -> set[str]:
    return {k for e in render.legend_entries(gaussians) for k in e.marks}


def test_legend_names_every_mark_style_once():
    entries = render.legend_entries(gaussians=True)
    assert _legend_keys(True) == set(render.MARKS)
    assert _legend_keys(False) == set(render.MARKS) - {"mixture"}
    keys = [k for e in entries for k in e.marks]
    assert len(keys) == len(set(keys))  # each style in one entry
    labels = [e.label for e in entries]
    assert all(labels) and len(labels) == len(set(labels))


def test_frames_draw_exactly_the_marks_of_the_legend(env, monkeypatch):
    """Two frames with every situation (the helicopter flying, then grounded; detections by a
    searcher and a camera; trails; a mixture) look up every style of the legend, no other."""
    world = env.world
    assert world.is_helicopter.any() and len(env.trail) > 1
    recording = _Recording(render.MARKS)
    monkeypatch.setattr(render, "MARKS", recording)
    monkeypatch.setattr(render, "_BACKGROUNDS", type(render._BACKGROUNDS)())  # the terrain is drawn too
    monkeypatch.setattr(world, "searcher_detected", np.eye(1, len(world.positions), dtype=bool)[0])
    monkeypatch.setattr(world, "camera_detected", np.eye(1, len(world.cameras), dtype=bool)[0])
    used = []
    for t in (0, world.config.helicopter_flight_steps):  # flying, then grounded
        monkeypatch.setattr(world, "t", t)
        recording.used = set()
        render.draw_frame(world, list(env.trail), size=160, gaussians=[(1.0, (0.5, 0.5), 0.05)])
        used.append(recording.used)
    assert "helicopter" in used[0] and "grounded" in used[1]
    assert all(u <= _legend_keys(True) for u in used)
    assert used[0] | used[1] == _legend_keys(True)
    # no mixture, no mixture looked up
    recording.used = set()
    render.draw_frame(world, list(env.trail), size=160)
    assert recording.used <= _legend_keys(False)


def test_legend_icons_are_drawn_from_the_mark_styles(monkeypatch):
    recording = _Recording(render.MARKS)
    monkeypatch.setattr(render, "MARKS", recording)
    render._legend_band.cache_clear()  # drawn once per arguments
    band = render.legend_band(600, gaussians=True)
    assert recording.used == set(render.MARKS)
    # the opaque colours of the marks appear as they are on the map
    opaque = [render.PARTY, render.HELICOPTER, render.EVADER, render.KNOWN_HIDEOUT, render.UNKNOWN_HIDEOUT]
    opaque += [render.CAMERA_KNOWN, render.CAMERA_HIDDEN, render.DETECT, render.MOUNTAIN, render.FOREST]
    opaque += [render.OPEN_GROUND, render.GOLD]
    for color in opaque:
        assert np.all(band == color, axis=-1).any(), color


@pytest.mark.parametrize("width", [200, 512, 1160])
def test_with_legend_adds_a_band_below_the_unchanged_frame(env, width):
    frame = render.draw_frame(env.world, list(env.trail), size=width)
    for gaussians in (False, True):
        out = render.with_legend(frame, gaussians=gaussians)
        scale = render.legend_scale(width)
        height = render.legend_height(width, gaussians, scale)
        assert out.shape == (width + height, width, 3) and out.dtype == np.uint8
        np.testing.assert_array_equal(out[:width], frame)
        np.testing.assert_array_equal(out[width:], render.legend_band(width, gaussians, scale))
    assert render.legend_height(width, True) >= render.legend_height(width, False)


def test_record_episode_frames_have_the_legend_below_the_map(tmp_path, monkeypatch):
    save = render.save_gif

    def record(legend: bool, path) -> list[np.ndarray]:
        """The frames ``record_episode`` saves (before the GIF's palette)."""
        e = fugitive_escape.parallel_env(render_mode="rgb_array", max_timesteps=3)
        rng = np.random.default_rng(0)
        frames = []

        def keep(f, p, fps=10):
            frames.extend(f)
            return save(f, p, fps)

        monkeypatch.setattr(render, "save_gif", keep)
        render.record_episode(
            e, lambda obs, _: {a: rng.uniform(-1, 1, 2) for a in obs}, path, 0, legend=legend
        )
        return frames

    plain = record(False, tmp_path / "plain.gif")
    framed = record(True, tmp_path / "legend.gif")
    height = render.legend_height(SIZE)
    band = render.legend_band(SIZE)
    assert len(framed) == len(plain) == 4
    for with_legend, without in zip(framed, plain, strict=True):
        assert without.shape == (SIZE, SIZE, 3)  # env.render() keeps its size
        assert with_legend.shape == (SIZE + height, SIZE, 3)
        np.testing.assert_array_equal(with_legend[:SIZE], without)  # the map, pixel for pixel
        np.testing.assert_array_equal(with_legend[SIZE:], band)
    with Image.open(tmp_path / "legend.gif") as im:
        assert im.size == (SIZE, SIZE + height)
    with Image.open(tmp_path / "plain.gif") as im:
        assert im.size == (SIZE, SIZE)


def test_gif_keeps_the_colours_of_the_marks(env, tmp_path):
    """The GIF's palette holds the marks' colours: before, the unknown hideouts came out in
    the evader's red and the known ones in the detection yellow."""
    frames = [render.with_legend(render.draw_frame(env.world, list(env.trail)))] * 2
    path = render.save_gif(frames, tmp_path / "colours.gif")
    with Image.open(path) as im:
        back = np.asarray(im.convert("RGB"))
    seen = []
    for color in render._exact_colors():
        mask = np.all(frames[0] == color, axis=-1)
        if mask.any():
            assert np.abs(back[mask].astype(int) - color).max() <= 8, color
            seen.append(color)
    assert {render.EVADER, render.UNKNOWN_HIDEOUT, render.KNOWN_HIDEOUT, render.DETECT} <= set(seen)
