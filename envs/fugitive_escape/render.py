"""Drawing Fugitive Escape: one RGB frame of the map, animated GIFs of whole episodes.

:func:`draw_frame` paints, on a background of the terrain (dense forest dark green, open
ground light, the mountain light grey) that is computed once per terrain and image size:

- the known hideouts (orange stars) and the unknown ones (magenta diamonds), each with a
  faint ring of ``hideout_radius``;
- the cameras (small grey squares; the hidden ones, unknown to the evader, darker);
- every searcher with its detection ranges for the evader's current speed: the certain
  range ``r100`` (filled) and the outer ``3 r100`` (outline). Search parties are blue dots,
  helicopters larger cyan triangles, a grounded helicopter a hollow grey triangle; a
  searcher or camera that detects the evader this step gets a yellow ring;
- the recent trails of the evader (red) and the searchers (blue / cyan);
- the evader (red dot, white outline) and a header with the time and detection count;
- optionally a Gaussian mixture (gold 1- and 2-sigma ellipses, opacity by weight).

Image row 0 is the north edge; a point ``(x, y)`` in cells maps to the pixel
``((x + 0.5) * s, (map_size - y - 0.5) * s)`` with ``s = size / map_size`` (:func:`to_pixel`).

Pillow is needed here only; :meth:`FugitiveEscapeEnv.render` imports this module lazily.
"""

from __future__ import annotations

import functools
import os
import pathlib
import tempfile
import weakref
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from fugitive_escape.detection import certain_range

if TYPE_CHECKING:
    from fugitive_escape.env import FugitiveEscapeEnv
    from fugitive_escape.terrain import Terrain
    from fugitive_escape.world import World

Color = tuple[int, ...]
Trail = Sequence[tuple[np.ndarray, np.ndarray]]
Gaussian = tuple[float, Sequence[float], Sequence[float] | float]

# Terrain palette: (visibility, RGB) stops, interpolated linearly.
_PALETTE_STOPS = (
    (0.00, (10, 48, 24)),
    (0.20, (24, 78, 40)),  # dense forest ("darkened" value)
    (0.35, (64, 110, 54)),
    (0.45, (98, 140, 70)),  # just above the dense-forest threshold
    (0.80, (204, 216, 160)),  # open ground
    (1.00, (232, 236, 200)),
)
MOUNTAIN = (226, 226, 222)
MOUNTAIN_EDGE = (150, 150, 146)
KNOWN_HIDEOUT = (255, 150, 20)
UNKNOWN_HIDEOUT = (230, 40, 220)
CAMERA_KNOWN = (175, 175, 175)
CAMERA_HIDDEN = (95, 95, 95)
PARTY = (30, 90, 255)
PARTY_RANGE = (110, 165, 255)  # lighter, to read on dark forest
HELICOPTER = (0, 220, 255)
GROUNDED = (150, 150, 150)
EVADER = (235, 20, 20)
DETECT = (255, 240, 0)
GOLD = (255, 200, 0)
OUTLINE = (15, 15, 15)

# background cache: terrain object -> {size: RGB image}; weak keys so a dropped map frees it
_BACKGROUNDS: weakref.WeakKeyDictionary[Terrain, dict[int, Image.Image]] = weakref.WeakKeyDictionary()

# a unit 5-pointed star, pointing north (image y grows downwards)
_STAR = np.array(
    [(r * np.sin(a), -r * np.cos(a)) for a, r in zip(np.arange(10) * np.pi / 5, [1.0, 0.45] * 5, strict=True)]
)


def to_pixel(xy: np.ndarray | Sequence[float], map_size: int, size: int) -> np.ndarray:
    """Image coordinates ``(column, row)`` (floats) of map points in cells.

    :param xy: ``(2,)`` or ``(m, 2)`` points ``(x, y)`` in cells (origin bottom-left).
    :param map_size: cells per map side.
    :param size: image side in pixels.
    :return: array of the same shape; ``int()`` of a value is the pixel index.
    """
    p = np.asarray(xy, dtype=np.float64)
    s = size / map_size
    return np.stack([(p[..., 0] + 0.5) * s, (map_size - p[..., 1] - 0.5) * s], axis=-1)


def _compute_background(terrain: Terrain, size: int) -> Image.Image:
    """The terrain and mountain, box-downsampled to ``size x size`` (north up)."""
    # [x, y] -> image [row = north first, column = x]
    vis = np.ascontiguousarray(terrain.visibility.T[::-1], dtype=np.float32)
    small = np.asarray(Image.fromarray(vis).resize((size, size), Image.Resampling.BOX))
    stops = np.array([v for v, _ in _PALETTE_STOPS])
    colors = np.array([c for _, c in _PALETTE_STOPS], dtype=np.float64)
    rgb = np.stack([np.interp(small, stops, colors[:, k]) for k in range(3)], axis=-1)
    mountain = np.ascontiguousarray(terrain.mountain.T[::-1], dtype=np.float32)
    frac = np.asarray(Image.fromarray(mountain).resize((size, size), Image.Resampling.BOX))
    frac = frac[..., None]
    rgb = rgb * (1.0 - frac) + np.array(MOUNTAIN, dtype=np.float64) * frac
    # a thin darker rim on partially covered pixels makes the mountain's outline legible
    rim = (frac > 0.02) & (frac < 0.98)
    rgb = np.where(rim, 0.5 * rgb + 0.5 * np.array(MOUNTAIN_EDGE), rgb)
    image = Image.fromarray(np.clip(np.rint(rgb), 0, 255).astype(np.uint8))
    _draw_scale_bar(image, terrain.size)
    return image


def background(terrain: Terrain, size: int) -> Image.Image:
    """The cached background image of ``terrain`` at ``size`` px (computed on first use).

    :param terrain: the map (cached per object; freed with it).
    :param size: image side in pixels.
    :return: the shared RGB image; copy it before drawing on it.
    """
    per_size = _BACKGROUNDS.setdefault(terrain, {})
    if size not in per_size:
        per_size[size] = _compute_background(terrain, size)
    return per_size[size]


@functools.lru_cache(maxsize=8)
def _font(px: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    try:
        return ImageFont.load_default(size=px)
    except TypeError:  # Pillow < 10.1: the fixed-size bitmap font
        return ImageFont.load_default()


def _draw_scale_bar(image: Image.Image, map_size: int, cell_m: float = 21.0) -> None:
    """A 10 km scale bar in the bottom-left corner (1 cell = ``cell_m`` metres)."""
    size = image.size[0]
    u = size / 512
    km = 10.0
    length = km * 1000.0 / cell_m * size / map_size
    x0, y0 = 8 * u, size - 9 * u
    draw = ImageDraw.Draw(image, "RGBA")
    font = _font(max(8, round(11 * u)))
    label = f"{km:.0f} km"
    tx = x0 + length + 5 * u
    _, _, r, _ = draw.textbbox((tx, y0), label, font=font, anchor="lm")
    draw.rectangle([x0 - 4 * u, y0 - 7 * u, r + 4 * u, y0 + 6 * u], fill=(255, 255, 255, 140))
    draw.line([(x0, y0), (x0 + length, y0)], fill=OUTLINE, width=max(1, round(2 * u)))
    for x in (x0, x0 + length):
        draw.line([(x, y0 - 4 * u), (x, y0 + 4 * u)], fill=OUTLINE, width=max(1, round(u)))
    draw.text((tx, y0), label, fill=OUTLINE, font=font, anchor="lm")


def _circle(draw: ImageDraw.ImageDraw, c: np.ndarray, r: float, **kwargs: Any) -> None:
    draw.ellipse([c[0] - r, c[1] - r, c[0] + r, c[1] + r], **kwargs)


def _triangle(c: np.ndarray, r: float) -> list[tuple[float, float]]:
    return [(c[0], c[1] - r), (c[0] + 0.87 * r, c[1] + 0.5 * r), (c[0] - 0.87 * r, c[1] + 0.5 * r)]


def _draw_gaussians(draw: ImageDraw.ImageDraw, gaussians: Sequence[Gaussian], size: int, u: float) -> None:
    comps = []
    for weight, mean, sigma in gaussians:
        m = np.asarray(mean, dtype=np.float64).reshape(2)
        sg = np.broadcast_to(np.abs(np.asarray(sigma, dtype=np.float64)), (2,))
        if np.isfinite(weight) and np.isfinite(m).all() and np.isfinite(sg).all() and weight > 0:
            comps.append((float(weight), m, sg))
    if not comps:
        return
    w_max = max(w for w, _, _ in comps)
    for w, m, sg in sorted(comps, key=lambda comp: comp[0]):
        alpha = int(255 * max(0.3, w / w_max))
        cx, cy = m[0] * size, (1.0 - m[1]) * size
        for k, width in ((2.0, 1), (1.0, 2)):
            rx, ry = max(k * sg[0] * size, 1.5 * u), max(k * sg[1] * size, 1.5 * u)
            box = [cx - rx, cy - ry, cx + rx, cy + ry]
            if k == 1.0:  # a dark halo keeps the 1-sigma ring legible on open ground
                halo = [box[0] - u, box[1] - u, box[2] + u, box[3] + u]
                draw.ellipse(halo, outline=(0, 0, 0, alpha // 2), width=max(1, round((width + 2) * u)))
            fill = (*GOLD, alpha // 6) if k == 1.0 else None
            draw.ellipse(box, fill=fill, outline=(*GOLD, alpha), width=max(1, round(width * u)))
        d = 3 * u
        draw.line([(cx - d, cy), (cx + d, cy)], fill=(*GOLD, alpha), width=max(1, round(u)))
        draw.line([(cx, cy - d), (cx, cy + d)], fill=(*GOLD, alpha), width=max(1, round(u)))


def draw_frame(
    world: World, trail: Trail, size: int = 512, gaussians: Sequence[Gaussian] | None = None
) -> np.ndarray:
    """One RGB frame of the current state of ``world``.

    :param world: the episode (after :meth:`World.reset`).
    :param trail: recent steps, oldest first, as ``(evader_position (2,), searcher_positions
        (n, 2))`` in cells; may be empty.
    :param size: side of the square image in pixels.
    :param gaussians: optional mixture to overlay, as ``(weight, mean (2,), sigma (2,) or
        scalar)`` with mean and sigma in map fractions (cells / map_size, like the
        observation's positions); drawn as 1- and 2-sigma ellipses, opacity by weight
        relative to the heaviest component.
    :return: ``(size, size, 3)`` uint8 array, row 0 the north edge.
    """
    if size < 16:
        raise ValueError(f"size must be >= 16 pixels, got {size}")
    terrain, c = world.terrain, world.config
    n_map = terrain.size
    u = size / 512  # marker scale: sizes below are in pixels at 512 px
    s = size / n_map
    image = background(terrain, size).copy()
    draw = ImageDraw.Draw(image, "RGBA")  # RGBA colours blend into the RGB image

    if gaussians:
        _draw_gaussians(draw, gaussians, size, u)

    # detection ranges of the searchers for the evader's current speed
    positions = np.asarray(world.positions, dtype=np.float64)
    pix = to_pixel(positions, n_map, size)
    cells = np.clip(positions.astype(np.int64), 0, n_map - 1)
    vis = terrain.visibility[cells[:, 0], cells[:, 1]]
    r100 = certain_range(c.detection_factor, vis, world.detection_k, max(world.evader.speed, 1.0))
    grounded = world.grounded()
    heli = world.is_helicopter
    for i in range(len(positions)):
        col = GROUNDED if grounded[i] else HELICOPTER if heli[i] else PARTY_RANGE
        a_fill, a_in, a_out = (20, 110, 80) if grounded[i] else (60, 235, 175)
        _circle(draw, pix[i], 3 * r100[i] * s, outline=(*col, a_out), width=max(1, round(u)))
        _circle(draw, pix[i], r100[i] * s, fill=(*col, a_fill), outline=(*col, a_in), width=max(1, round(u)))

    # trails
    if len(trail) > 1:
        ev_trail = to_pixel(np.array([e for e, _ in trail]), n_map, size)
        se_trail = to_pixel(np.array([p for _, p in trail]), n_map, size)  # (T, n, 2)
        lw = max(1, round(1.5 * u))
        for i in range(se_trail.shape[1]):
            col = HELICOPTER if heli[i] else PARTY
            draw.line([tuple(p) for p in se_trail[:, i]], fill=(*col, 170), width=lw, joint="curve")
        draw.line(
            [tuple(p) for p in ev_trail], fill=(*EVADER, 230), width=max(1, round(2 * u)), joint="curve"
        )

    # cameras
    half = 2 * u
    cam_detected = np.asarray(world.camera_detected, dtype=bool)
    for cam, known, seen in zip(
        to_pixel(world.cameras, n_map, size), world.camera_known_to_evader, cam_detected, strict=True
    ):
        box = [cam[0] - half, cam[1] - half, cam[0] + half, cam[1] + half]
        if seen:
            _circle(draw, cam, half + 3 * u, outline=DETECT, width=max(1, round(1.5 * u)))
        draw.rectangle(box, fill=CAMERA_KNOWN if known else CAMERA_HIDDEN, outline=OUTLINE)

    # hideouts (over the cameras that guard the known ones)
    ring = c.hideout_radius * s
    r_star = 9 * u
    for h in to_pixel(world.known_hideouts, n_map, size):
        _circle(draw, h, ring, outline=(*KNOWN_HIDEOUT, 150), width=max(1, round(u)))
        draw.polygon([tuple(p) for p in h + r_star * _STAR], fill=KNOWN_HIDEOUT, outline=OUTLINE)
    r_dia = 7 * u
    for h in to_pixel(world.unknown_hideouts, n_map, size):
        _circle(draw, h, ring, outline=(*UNKNOWN_HIDEOUT, 150), width=max(1, round(u)))
        diamond = [(h[0], h[1] - r_dia), (h[0] + r_dia, h[1]), (h[0], h[1] + r_dia), (h[0] - r_dia, h[1])]
        draw.polygon(diamond, fill=UNKNOWN_HIDEOUT, outline=OUTLINE)

    # searchers
    detected = np.asarray(world.searcher_detected, dtype=bool)
    for i in range(len(positions)):
        p = pix[i]
        if detected[i]:
            _circle(draw, p, 9 * u, outline=DETECT, width=max(1, round(2 * u)))
        if heli[i]:
            tri = _triangle(p, 7 * u)
            if grounded[i]:  # hollow and grey: no motion, no detection while recharging
                draw.polygon(tri, fill=(*GROUNDED, 90), outline=(60, 60, 60), width=max(1, round(2 * u)))
            else:
                draw.polygon(tri, fill=HELICOPTER, outline=OUTLINE, width=max(1, round(u)))
        else:
            _circle(draw, p, 4 * u, fill=PARTY, outline=(255, 255, 255), width=max(1, round(u)))

    # evader
    ev = to_pixel(world.evader.position, n_map, size)
    _circle(draw, ev, 5 * u, fill=EVADER, outline=(255, 255, 255), width=max(1, round(1.5 * u)))

    # header
    n_det = int(detected.sum()) + int(cam_detected.sum())
    text = f"t = {world.t}   detections: {n_det}   evader: {world.evader.mode}"
    font = _font(max(8, round(13 * u)))
    x0, y0 = 5 * u, 4 * u
    left, top, right, bottom = draw.textbbox((x0, y0), text, font=font)
    draw.rectangle([left - 4 * u, top - 3 * u, right + 4 * u, bottom + 3 * u], fill=(0, 0, 0, 140))
    draw.text((x0, y0), text, fill=(255, 255, 255), font=font)
    return np.array(image)  # a writable copy


def save_gif(frames: Sequence[np.ndarray], path: str | os.PathLike, fps: int = 10) -> pathlib.Path:
    """Write ``frames`` as a looping animated GIF, atomically.

    The GIF is written to a temporary file next to ``path`` and moved into place with
    :func:`os.replace`, so a reader never sees a partial file. Pillow merges consecutive
    identical frames into one longer frame.

    :param frames: ``(H, W, 3)`` uint8 RGB arrays, all of one shape.
    :param path: destination; its parent folders are created.
    :param fps: frames per second.
    :return: the path written.
    :raises ValueError: no frames, frames of different shapes or not ``(H, W, 3)``, or
        ``fps <= 0``.
    """
    frames = list(frames)
    if not frames:
        raise ValueError("save_gif needs at least one frame, got an empty list")
    if fps <= 0:
        raise ValueError(f"fps must be > 0, got {fps}")
    arrays = [np.asarray(f) for f in frames]
    shape = arrays[0].shape
    if len(shape) != 3 or shape[2] != 3:
        raise ValueError(f"frames must be (H, W, 3) RGB arrays, got shape {shape}")
    for i, a in enumerate(arrays):
        if a.shape != shape:
            raise ValueError(f"all frames must have one shape: frame 0 is {shape}, frame {i} is {a.shape}")
    images = [Image.fromarray(np.clip(a, 0, 255).astype(np.uint8)) for a in arrays]
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb") as fh:
            images[0].save(
                fh,
                format="GIF",
                save_all=True,
                append_images=images[1:],
                duration=max(1, round(1000 / fps)),
                loop=0,
            )
        os.chmod(tmp, _default_file_mode())  # mkstemp makes 0600 files
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def play_episode(
    env: FugitiveEscapeEnv,
    policy: Callable[[dict[str, np.ndarray], FugitiveEscapeEnv], dict[str, Any]],
    seed: int | None = None,
    max_steps: int | None = None,
    every: int = 1,
    on_frame: Callable[[int, dict, dict], None] | None = None,
) -> tuple[dict, int]:
    """Play one episode, calling ``on_frame(step, observations, infos)`` at the reset
    (step 0), every ``every``-th step and the last step.

    :param env: a Fugitive Escape ``ParallelEnv``.
    :param policy: ``policy(observations, env) -> {agent: action}`` for the live agents.
    :param seed: passed to ``env.reset``.
    :param max_steps: stop after this many steps even if the episode goes on.
    :param every: call ``on_frame`` every this many steps.
    :param on_frame: what draws a frame (``None``: nothing).
    :return: the final step's ``infos[agent]["episode_metrics"]`` when the episode ended
        (else ``{}``), and the steps played.
    :raises ValueError: ``every < 1``.
    """
    if every < 1:
        raise ValueError(f"every must be >= 1, got {every}")
    observations, infos = env.reset(seed=seed)
    if on_frame is not None:
        on_frame(0, observations, infos)
    steps = 0
    while env.agents and (max_steps is None or steps < max_steps):
        observations, _, _, _, infos = env.step(policy(observations, env))
        steps += 1
        last = not env.agents or (max_steps is not None and steps >= max_steps)
        if on_frame is not None and (steps % every == 0 or last):
            on_frame(steps, observations, infos)
    info = next(iter(infos.values()), {}) if infos else {}
    return dict(info.get("episode_metrics", {})), steps


def record_episode(
    env: FugitiveEscapeEnv,
    policy: Callable[[dict[str, np.ndarray], FugitiveEscapeEnv], dict[str, Any]],
    path: str | os.PathLike,
    seed: int | None = None,
    max_steps: int | None = None,
    every: int = 1,
) -> dict:
    """Play one episode with ``policy`` and save it as a GIF.

    The first frame is the reset state; then every ``every``-th step is drawn, and the last
    step always is.

    :param env: a Fugitive Escape ``ParallelEnv`` built with ``render_mode="rgb_array"``.
    :param policy: ``policy(observations, env) -> {agent: action}`` for the live agents.
    :param path: where the GIF goes (see :func:`save_gif`).
    :param seed: passed to ``env.reset``.
    :param max_steps: stop after this many steps even if the episode goes on.
    :param every: draw one frame every this many steps.
    :return: the final step's ``infos[agent]["episode_metrics"]`` when the episode ended,
        else ``{}``.
    :raises ValueError: the env's render_mode is not ``"rgb_array"``, or ``every < 1``.
    """
    if getattr(env, "render_mode", None) != "rgb_array":
        raise ValueError(
            f"record_episode needs an env built with render_mode='rgb_array', "
            f"got render_mode={getattr(env, 'render_mode', None)!r}"
        )
    frames: list[np.ndarray] = []
    metrics, _ = play_episode(env, policy, seed, max_steps, every, lambda *_: frames.append(env.render()))
    save_gif(frames, path, fps=env.metadata.get("render_fps", 10))
    return metrics


def _default_file_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask
