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
  with several evaders (``n_evaders > 1``) each evader and its trail in its own colour of
  :data:`EVADER_COLOURS` (evader 0 red, as the single one), hollow once it has left the
  game, the ranges for the fastest evader still in it, and the header lists their modes;
- optionally a Gaussian mixture (gold 1- and 2-sigma ellipses, opacity by weight).

Every mark's colours, shape and size come from one table, :data:`MARKS`; the legend
(:func:`legend_band`, :func:`with_legend`: a band below the map naming each mark with an
icon drawn by the same code, :func:`legend_entries`) reads the same table. With
``n_evaders > 1`` the legend has one "evader e + trail" line per evader, in its colour.
:meth:`FugitiveEscapeEnv.render` returns the map alone (``size x size``);
:func:`record_episode` adds the legend to its GIF's frames unless told not to.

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
from dataclasses import dataclass, replace
from typing import TYPE_CHECKING, Any

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from fugitive_escape.detection import certain_range

if TYPE_CHECKING:
    from fugitive_escape.env import FugitiveEscapeEnv
    from fugitive_escape.evader import Evader
    from fugitive_escape.terrain import Terrain
    from fugitive_escape.world import World

Color = tuple[int, ...]
Trail = Sequence[tuple[np.ndarray, np.ndarray]]
Gaussian = tuple[float, Sequence[float], Sequence[float] | float]

FOREST = (24, 78, 40)  # dense forest ("darkened" value)
MID_GROUND = (98, 140, 70)  # just above the dense-forest threshold
OPEN_GROUND = (204, 216, 160)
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
#: evader ``e``'s colour is ``EVADER_COLOURS[e % len(EVADER_COLOURS)]`` (evader 0: the
#: single evader's red); the "evader" mark in that fill
EVADER_COLOURS: tuple[Color, ...] = (EVADER, (150, 60, 255), (255, 120, 0), (255, 255, 255), (255, 105, 180))
GOLD = (255, 200, 0)
OUTLINE = (15, 15, 15)
WHITE = (255, 255, 255)

# Terrain palette: (visibility, RGB) stops, interpolated linearly; the two named ones are
# the "forest" and "open_ground" swatches of MARKS (read from there by the background).
_PALETTE_STOPS = (
    (0.00, (10, 48, 24)),
    (0.20, "forest"),
    (0.35, (64, 110, 54)),
    (0.45, MID_GROUND),
    (0.80, "open_ground"),
    (1.00, (232, 236, 200)),
)


@dataclass(frozen=True)
class MarkStyle:
    """How one kind of mark looks: the frame and the legend both draw it from here.

    :param glyph: the shape: ``"dot"``, ``"ring"``, ``"triangle"``, ``"square"``,
        ``"star"``, ``"diamond"`` (drawn by :func:`_draw_mark`), ``"line"`` (a trail),
        ``"ranges"`` (detection ranges), ``"ellipses"`` (a mixture component) or
        ``"swatch"`` (a terrain colour).
    :param fill: fill colour, RGB or RGBA (the colour of a line); ``None``: none.
    :param outline: outline colour (a mixture's dark halo); ``None``: none.
    :param radius: half-size in pixels at a 512 px frame.
    :param width: outline or line width in pixels at a 512 px frame.
    :param ring: colour of the mark's outer ring: the ``3 r100`` circle of detection
        ranges, the ``hideout_radius`` circle of a hideout.
    """

    glyph: str
    fill: Color | None = None
    outline: Color | None = None
    radius: float = 0.0
    width: float = 1.0
    ring: Color | None = None


#: Every kind of mark a frame has, by name, in drawing order (bottom first).
MARKS: dict[str, MarkStyle] = {
    "forest": MarkStyle("swatch", fill=FOREST),
    "open_ground": MarkStyle("swatch", fill=OPEN_GROUND),
    "mountain": MarkStyle("swatch", fill=MOUNTAIN, outline=MOUNTAIN_EDGE),
    "mixture": MarkStyle("ellipses", fill=GOLD, outline=(0, 0, 0), width=2.0),
    "party_range": MarkStyle(
        "ranges", fill=(*PARTY_RANGE, 60), outline=(*PARTY_RANGE, 235), ring=(*PARTY_RANGE, 175)
    ),
    "helicopter_range": MarkStyle(
        "ranges", fill=(*HELICOPTER, 60), outline=(*HELICOPTER, 235), ring=(*HELICOPTER, 175)
    ),
    "grounded_range": MarkStyle(
        "ranges", fill=(*GROUNDED, 20), outline=(*GROUNDED, 110), ring=(*GROUNDED, 80)
    ),
    "party_trail": MarkStyle("line", fill=(*PARTY, 170), width=1.5),
    "helicopter_trail": MarkStyle("line", fill=(*HELICOPTER, 170), width=1.5),
    "evader_trail": MarkStyle("line", fill=(*EVADER, 230), width=2.0),
    "camera": MarkStyle("square", fill=CAMERA_KNOWN, outline=OUTLINE, radius=2.0),
    "hidden_camera": MarkStyle("square", fill=CAMERA_HIDDEN, outline=OUTLINE, radius=2.0),
    "known_hideout": MarkStyle(
        "star", fill=KNOWN_HIDEOUT, outline=OUTLINE, radius=9.0, ring=(*KNOWN_HIDEOUT, 150)
    ),
    "unknown_hideout": MarkStyle(
        "diamond", fill=UNKNOWN_HIDEOUT, outline=OUTLINE, radius=7.0, ring=(*UNKNOWN_HIDEOUT, 150)
    ),
    "detection": MarkStyle("ring", outline=DETECT, radius=9.0, width=2.0),
    "party": MarkStyle("dot", fill=PARTY, outline=WHITE, radius=4.0),
    "helicopter": MarkStyle("triangle", fill=HELICOPTER, outline=OUTLINE, radius=7.0),
    "grounded": MarkStyle("triangle", fill=(*GROUNDED, 90), outline=(60, 60, 60), radius=7.0, width=2.0),
    "evader": MarkStyle("dot", fill=EVADER, outline=WHITE, radius=5.0, width=1.5),
}
# a detecting camera's ring: smaller and thinner than a searcher's
_CAMERA_DETECTION = {"radius": 5.0, "width": 1.5}


@dataclass(frozen=True)
class LegendEntry:
    """One line of the legend: a label and the marks its icon shows (keys of :data:`MARKS`).

    :param label: what the marks are.
    :param marks: the keys of :data:`MARKS` the icon draws, bottom first.
    """

    label: str
    marks: tuple[str, ...]
    fill: Color | None = None  # drawn in this fill (an evader's colour), not the marks' own


_LEGEND = (
    LegendEntry("search party + trail", ("party_trail", "party")),
    LegendEntry("helicopter + trail", ("helicopter_trail", "helicopter")),
    LegendEntry("grounded helicopter", ("grounded",)),
    LegendEntry("evader + trail", ("evader_trail", "evader")),
    # disc: detection certain (r100); ring: possible up to 3 r100 (search party, helicopter, grounded)
    LegendEntry("sure / possible detection", ("party_range", "helicopter_range", "grounded_range")),
    LegendEntry("detects the evader", ("detection",)),
    LegendEntry("known hideout", ("known_hideout",)),
    LegendEntry("unknown hideout", ("unknown_hideout",)),
    LegendEntry("camera", ("camera",)),
    LegendEntry("hidden camera", ("hidden_camera",)),
    LegendEntry("mountain", ("mountain",)),
    LegendEntry("dense forest", ("forest",)),
    LegendEntry("open ground", ("open_ground",)),
    LegendEntry("filter mixture, 1 & 2 sigma", ("mixture",)),
)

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
    colors = np.array(
        [MARKS[c].fill if isinstance(c, str) else c for _, c in _PALETTE_STOPS], dtype=np.float64
    )
    rgb = np.stack([np.interp(small, stops, colors[:, k]) for k in range(3)], axis=-1)
    mountain = np.ascontiguousarray(terrain.mountain.T[::-1], dtype=np.float32)
    frac = np.asarray(Image.fromarray(mountain).resize((size, size), Image.Resampling.BOX))
    frac = frac[..., None]
    mountain_style = MARKS["mountain"]
    rgb = rgb * (1.0 - frac) + np.array(mountain_style.fill, dtype=np.float64) * frac
    # a thin darker rim on partially covered pixels makes the mountain's outline legible
    rim = (frac > 0.02) & (frac < 0.98)
    rgb = np.where(rim, 0.5 * rgb + 0.5 * np.array(mountain_style.outline), rgb)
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
def load_font(px: int) -> ImageFont.ImageFont | ImageFont.FreeTypeFont:
    """Pillow's default font at ``px`` pixels (its fixed-size bitmap font before Pillow 10.1).

    :param px: the font size in pixels.
    """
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
    font = load_font(max(8, round(11 * u)))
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


def _px(width: float, u: float) -> int:
    """A line width of ``width`` px at 512 px, at marker scale ``u`` (at least 1)."""
    return max(1, round(width * u))


def _draw_mark(draw: ImageDraw.ImageDraw, key: str, c: np.ndarray, u: float, **changes: Any) -> None:
    """The point mark ``MARKS[key]`` centred on pixel ``c``.

    :param draw: where to draw.
    :param key: a key of :data:`MARKS` with a point glyph (dot, ring, triangle, square,
        star, diamond, swatch).
    :param c: centre ``(column, row)`` in pixels.
    :param u: marker scale (1 at a 512 px frame).
    :param changes: fields of the style to override (e.g. a camera's smaller ring).
    """
    st = replace(MARKS[key], **changes) if changes else MARKS[key]
    r, w = st.radius * u, _px(st.width, u)
    if st.glyph == "dot":
        _circle(draw, c, r, fill=st.fill, outline=st.outline, width=w)
    elif st.glyph == "ring":
        _circle(draw, c, r, outline=st.outline, width=w)
    elif st.glyph == "triangle":
        draw.polygon(_triangle(c, r), fill=st.fill, outline=st.outline, width=w)
    elif st.glyph in ("square", "swatch"):
        draw.rectangle([c[0] - r, c[1] - r, c[0] + r, c[1] + r], fill=st.fill, outline=st.outline, width=w)
    elif st.glyph == "star":
        draw.polygon([tuple(p) for p in c + r * _STAR], fill=st.fill, outline=st.outline, width=w)
    elif st.glyph == "diamond":
        diamond = [(c[0], c[1] - r), (c[0] + r, c[1]), (c[0], c[1] + r), (c[0] - r, c[1])]
        draw.polygon(diamond, fill=st.fill, outline=st.outline, width=w)
    else:
        raise ValueError(f"mark {key!r} has glyph {st.glyph!r}, not a point glyph")


def _draw_ring(draw: ImageDraw.ImageDraw, key: str, c: np.ndarray, r: float, u: float) -> None:
    """The outer ring of ``MARKS[key]`` (a hideout's radius) of ``r`` pixels around ``c``."""
    _circle(draw, c, r, outline=MARKS[key].ring, width=_px(MARKS[key].width, u))


def _draw_ranges(draw: ImageDraw.ImageDraw, key: str, c: np.ndarray, r: float, u: float) -> None:
    """Detection ranges ``MARKS[key]`` around ``c``: ``r`` pixels filled, ``3 r`` outlined."""
    st = MARKS[key]
    w = _px(st.width, u)
    _circle(draw, c, 3 * r, outline=st.ring, width=w)
    _circle(draw, c, r, fill=st.fill, outline=st.outline, width=w)


def _draw_line(
    draw: ImageDraw.ImageDraw,
    key: str,
    points: Sequence[tuple[float, float]],
    u: float,
    fill: Color | None = None,
) -> None:
    """The polyline ``points`` (pixels) in the style of trail ``MARKS[key]`` (in ``fill``
    instead of its colour, keeping its opacity, when given)."""
    st = MARKS[key]
    colour = st.fill if fill is None else (*fill[:3], *st.fill[3:])
    draw.line(list(points), fill=colour, width=_px(st.width, u), joint="curve")


def evader_colour(evader: int) -> Color:
    """The colour evader ``evader`` is drawn in (:data:`EVADER_COLOURS`, cycled)."""
    return EVADER_COLOURS[evader % len(EVADER_COLOURS)]


def _draw_component(
    draw: ImageDraw.ImageDraw, cx: float, cy: float, rx: float, ry: float, alpha: int, u: float
) -> None:
    """One mixture component (``MARKS["mixture"]``) at pixel ``(cx, cy)``: its 1-sigma
    ellipse of half-axes ``(rx, ry)`` pixels (filled, with a dark halo), the 2-sigma one
    and a cross at the mean; ``alpha`` sets its opacity."""
    st = MARKS["mixture"]
    gold, halo_color = st.fill[:3], st.outline[:3]
    w1 = st.width  # the 2-sigma ellipse is half as wide
    for k, width in ((2.0, w1 / 2), (1.0, w1)):
        ex, ey = max(k * rx, 1.5 * u), max(k * ry, 1.5 * u)
        box = [cx - ex, cy - ey, cx + ex, cy + ey]
        if k == 1.0:  # a dark halo keeps the 1-sigma ring legible on open ground
            halo = [box[0] - u, box[1] - u, box[2] + u, box[3] + u]
            draw.ellipse(halo, outline=(*halo_color, alpha // 2), width=_px(width + 2, u))
        fill = (*gold, alpha // 6) if k == 1.0 else None
        draw.ellipse(box, fill=fill, outline=(*gold, alpha), width=_px(width, u))
    d = 3 * u
    draw.line([(cx - d, cy), (cx + d, cy)], fill=(*gold, alpha), width=_px(1, u))
    draw.line([(cx, cy - d), (cx, cy + d)], fill=(*gold, alpha), width=_px(1, u))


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
        _draw_component(draw, m[0] * size, (1.0 - m[1]) * size, sg[0] * size, sg[1] * size, alpha, u)


def draw_frame(
    world: World, trail: Trail, size: int = 512, gaussians: Sequence[Gaussian] | None = None
) -> np.ndarray:
    """One RGB frame of the current state of ``world``.

    Every mark is drawn in its style of :data:`MARKS`; :func:`with_legend` adds a legend of
    them below a frame.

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
    n_map = world.terrain.size
    u = size / 512  # marker scale: sizes in MARKS are in pixels at 512 px
    image = background(world.terrain, size).copy()
    draw = ImageDraw.Draw(image, "RGBA")  # RGBA colours blend into the RGB image
    # back to front: each step paints over the ones before it
    if gaussians:
        _draw_gaussians(draw, gaussians, size, u)
    pix = to_pixel(np.asarray(world.positions, dtype=np.float64), n_map, size)
    grounded = world.grounded()
    evaders, in_game = _evaders_in_game(world)
    _draw_detection_ranges(draw, world, pix, grounded, evaders, in_game, size, u)
    _draw_trails(draw, trail, world.is_helicopter, n_map, size, u)
    _draw_cameras(draw, world, n_map, size, u)
    _draw_hideouts(draw, world, n_map, size, u)
    _draw_searchers(draw, world, pix, grounded, u)
    _draw_evaders(draw, world, evaders, in_game, n_map, size, u)
    _draw_header(draw, world, evaders, in_game, u)
    return np.array(image)  # a writable copy


def _evaders_in_game(world: World) -> tuple[Sequence[Evader], np.ndarray]:
    """The evaders of ``world`` and which of them are still in the game (bool array)."""
    evaders = getattr(world, "evaders", [world.evader])
    in_game = np.asarray(getattr(world, "in_game", [True] * len(evaders)), dtype=bool)
    return evaders, in_game


def _draw_detection_ranges(
    draw: ImageDraw.ImageDraw,
    world: World,
    pix: np.ndarray,
    grounded: np.ndarray,
    evaders: Sequence[Evader],
    in_game: np.ndarray,
    size: int,
    u: float,
) -> None:
    """The detection ranges of the searchers (at pixels ``pix``) for the speed of the fastest
    evader still in the game."""
    terrain, c = world.terrain, world.config
    n_map = terrain.size
    positions = np.asarray(world.positions, dtype=np.float64)
    cells = np.clip(positions.astype(np.int64), 0, n_map - 1)
    vis = terrain.visibility[cells[:, 0], cells[:, 1]]
    speed = max([ev.speed for ev, inside in zip(evaders, in_game, strict=True) if inside] or [0.0])
    r100 = certain_range(c.detection_factor, vis, world.detection_k, max(speed, 1.0))
    s = size / n_map
    heli = world.is_helicopter
    for i in range(len(positions)):
        key = "grounded_range" if grounded[i] else "helicopter_range" if heli[i] else "party_range"
        _draw_ranges(draw, key, pix[i], r100[i] * s, u)


def _draw_trails(
    draw: ImageDraw.ImageDraw, trail: Trail, heli: np.ndarray, n_map: int, size: int, u: float
) -> None:
    """The searchers' trails, then the evader's (one per evader, in its colour, when the
    trail holds several)."""
    if len(trail) <= 1:
        return
    ev_trail = to_pixel(np.array([e for e, _ in trail]), n_map, size)  # (T, 2) or (T, E, 2)
    se_trail = to_pixel(np.array([p for _, p in trail]), n_map, size)  # (T, n, 2)
    for i in range(se_trail.shape[1]):
        key = "helicopter_trail" if heli[i] else "party_trail"
        _draw_line(draw, key, [tuple(p) for p in se_trail[:, i]], u)
    if ev_trail.ndim == 2:
        _draw_line(draw, "evader_trail", [tuple(p) for p in ev_trail], u)
    else:
        for e in range(ev_trail.shape[1]):
            points = [tuple(p) for p in ev_trail[:, e]]
            _draw_line(draw, "evader_trail", points, u, fill=evader_colour(e))


def _draw_cameras(draw: ImageDraw.ImageDraw, world: World, n_map: int, size: int, u: float) -> None:
    """Every camera (known to the evader or hidden), ringed when it detects the evader."""
    cam_detected = np.asarray(world.camera_detected, dtype=bool)
    for cam, known, seen in zip(
        to_pixel(world.cameras, n_map, size), world.camera_known_to_evader, cam_detected, strict=True
    ):
        if seen:
            _draw_mark(draw, "detection", cam, u, **_CAMERA_DETECTION)
        _draw_mark(draw, "camera" if known else "hidden_camera", cam, u)


def _draw_hideouts(draw: ImageDraw.ImageDraw, world: World, n_map: int, size: int, u: float) -> None:
    """The known and unknown hideouts, each with its radius (drawn over the cameras that
    guard the known ones)."""
    ring = world.config.hideout_radius * (size / n_map)
    for key, hideouts in (
        ("known_hideout", world.known_hideouts),
        ("unknown_hideout", world.unknown_hideouts),
    ):
        for h in to_pixel(hideouts, n_map, size):
            _draw_ring(draw, key, h, ring, u)
            _draw_mark(draw, key, h, u)


def _draw_searchers(
    draw: ImageDraw.ImageDraw, world: World, pix: np.ndarray, grounded: np.ndarray, u: float
) -> None:
    """The searchers at pixels ``pix``, ringed when they detect the evader."""
    detected = np.asarray(world.searcher_detected, dtype=bool)
    heli = world.is_helicopter
    for i in range(len(pix)):
        if detected[i]:
            _draw_mark(draw, "detection", pix[i], u)
        # a grounded helicopter is hollow and grey: no motion, no detection while recharging
        key = ("grounded" if grounded[i] else "helicopter") if heli[i] else "party"
        _draw_mark(draw, key, pix[i], u)


def _draw_evaders(
    draw: ImageDraw.ImageDraw,
    world: World,
    evaders: Sequence[Evader],
    in_game: np.ndarray,
    n_map: int,
    size: int,
    u: float,
) -> None:
    """The evader; several each in its colour, hollow once it has left the game."""
    if len(evaders) <= 1:
        _draw_mark(draw, "evader", to_pixel(world.evader.position, n_map, size), u)
        return
    for e, ev in enumerate(evaders):
        colour = evader_colour(e)
        if in_game[e]:
            _draw_mark(draw, "evader", to_pixel(ev.position, n_map, size), u, fill=colour)
        else:  # it left the game (at a hideout): hollow
            _draw_mark(draw, "evader", to_pixel(ev.position, n_map, size), u, fill=None, outline=colour)


def _draw_header(
    draw: ImageDraw.ImageDraw, world: World, evaders: Sequence[Evader], in_game: np.ndarray, u: float
) -> None:
    """The line at the top: time, detections and the evaders' modes, on a dark box."""
    detected = np.asarray(world.searcher_detected, dtype=bool)
    n_det = int(detected.sum()) + int(np.asarray(world.camera_detected, dtype=bool).sum())
    if len(evaders) > 1:
        modes = "/".join(ev.mode if inside else "out" for ev, inside in zip(evaders, in_game, strict=True))
        text = f"t = {world.t}   detections: {n_det}   evaders: {modes}"
    else:
        text = f"t = {world.t}   detections: {n_det}   evader: {world.evader.mode}"
    font = load_font(max(8, round(13 * u)))
    x0, y0 = 5 * u, 4 * u
    left, top, right, bottom = draw.textbbox((x0, y0), text, font=font)
    draw.rectangle([left - 4 * u, top - 3 * u, right + 4 * u, bottom + 3 * u], fill=(0, 0, 0, 140))
    draw.text((x0, y0), text, fill=(255, 255, 255), font=font)


# -- legend --------------------------------------------------------------------------------
LEGEND_BG = (28, 28, 28)
LEGEND_FG = (235, 235, 235)
_ICON_TILE = MID_GROUND  # behind the icons, so the marks look as on the map
_SWATCH_FRAME = (120, 120, 120)  # around a swatch without an outline of its own


def legend_entries(gaussians: bool = False, n_evaders: int = 1) -> list[LegendEntry]:
    """The legend's lines: one per kind of mark a frame can have, named as the marks they show.

    :param gaussians: include the filter mixture's ellipses (draw it only where frames
        have a mixture).
    :param n_evaders: with more than one, one "evader e + trail" line per evader in its
        colour instead of "evader + trail".
    :return: the entries, in the legend's order; together their ``marks`` are every key of
        :data:`MARKS` (less ``"mixture"`` without ``gaussians``).
    """
    entries = []
    for entry in _LEGEND:
        if not gaussians and "mixture" in entry.marks:
            continue
        if n_evaders > 1 and entry.marks == ("evader_trail", "evader"):
            entries += [
                LegendEntry(f"evader {e} + trail", entry.marks, evader_colour(e)) for e in range(n_evaders)
            ]
        else:
            entries.append(entry)
    return entries


def legend_scale(size: int) -> float:
    """The legend's scale (1 for a 512 px map) for a map ``size`` pixels wide: never so small
    that its text is hard to read, nor larger than twice the 512 px legend."""
    return min(2.0, max(0.9, size / 512))


@dataclass(frozen=True)
class _Layout:
    font: ImageFont.ImageFont | ImageFont.FreeTypeFont
    scale: float  # of the icons (below the one asked for where that is too wide)
    icon: float  # icon width
    gap: float  # icon to label
    col: float  # column width, labels and spacing included
    row: float  # row height
    margin: float  # around the grid
    cols: int
    rows: int
    x0: float  # left of the first column (the grid is centred)


def _layout(width: int, entries: Sequence[LegendEntry], scale: float, min_font: int = 10) -> _Layout:
    font = load_font(max(min_font, round(13 * scale)))
    probe = ImageDraw.Draw(Image.new("RGB", (1, 1)))
    text_w = max(probe.textlength(e.label, font=font) for e in entries)
    icon, gap, spacing, margin = 34 * scale, 6 * scale, 14 * scale, 6 * scale
    col = icon + gap + text_w + spacing
    if col - spacing > width - 2 * margin and min_font > 8:  # too narrow for one column: shrink to fit
        return _layout(width, entries, scale * (width - 2 * margin) / (col - spacing), min_font=8)
    cols = max(1, min(len(entries), int((width - 2 * margin + spacing) // col)))
    rows = -(-len(entries) // cols)
    grid_w = cols * col - spacing
    row = max(22 * scale, font.size * 1.5 if hasattr(font, "size") else 16.0)
    x0 = max(margin, (width - grid_w) / 2)
    return _Layout(font, scale, icon, gap, col, row, margin, cols, rows, x0)


def legend_height(width: int, gaussians: bool = False, scale: float = 1.0, n_evaders: int = 1) -> int:
    """Height in pixels of :func:`legend_band` ``(width, gaussians, scale, n_evaders)``."""
    lay = _layout(width, legend_entries(gaussians, n_evaders), scale)
    return round(2 * lay.margin + lay.rows * lay.row)


def _draw_icon(
    draw: ImageDraw.ImageDraw, entry: LegendEntry, x: float, cy: float, lay: _Layout, u: float
) -> None:
    """The icon of ``entry`` in the box ``[x, x + lay.icon]`` around row ``cy``, each mark
    drawn by the function that draws it on the map."""
    ranges = [k for k in entry.marks if MARKS[k].glyph == "ranges"]
    has_line = any(MARKS[k].glyph == "line" for k in entry.marks)
    # a mark after a trail sits at the trail's head, on the right
    cx = x + (0.72 if has_line else 0.5) * lay.icon
    if not any(MARKS[k].glyph == "swatch" for k in entry.marks):
        tile = [x + u, cy - 10 * u, x + lay.icon - u, cy + 10 * u]
        draw.rounded_rectangle(tile, radius=3 * u, fill=_ICON_TILE)
    for key in entry.marks:
        glyph = MARKS[key].glyph
        if glyph == "line":
            points = [(x + 2 * u, cy + 3 * u), (x + 0.4 * lay.icon, cy - 2 * u), (cx, cy)]
            _draw_line(draw, key, points, u, fill=entry.fill)
        elif glyph == "ranges":  # side by side, small: r100 filled, 3 r100 outlined
            dx = (ranges.index(key) - (len(ranges) - 1) / 2) * 9.8 * u
            _draw_ranges(draw, key, np.array([x + lay.icon / 2 + dx, cy]), 1.6 * u, u)
        elif glyph == "ellipses":
            _draw_component(draw, cx, cy, 7 * u, 4 * u, 255, u)
        elif glyph == "swatch":
            st = MARKS[key]
            box = [x + 4 * u, cy - 6 * u, x + lay.icon - 4 * u, cy + 6 * u]
            draw.rectangle(box, fill=st.fill, outline=st.outline or _SWATCH_FRAME, width=_px(1, u))
        elif entry.fill is not None:
            _draw_mark(draw, key, np.array([cx, cy]), u, fill=entry.fill)
        else:
            _draw_mark(draw, key, np.array([cx, cy]), u)


def legend_band(width: int, gaussians: bool = False, scale: float = 1.0, n_evaders: int = 1) -> np.ndarray:
    """A legend of every mark, as a band ``width`` pixels wide to go below (or beside) maps.

    Entries (:func:`legend_entries`) run left to right in as many columns as fit; each icon
    is drawn with the style of :data:`MARKS` and the same drawing code as the map.

    :param width: the band's width in pixels.
    :param gaussians: include the filter mixture's entry.
    :param scale: size of icons and text (1: as on a 512 px map; see :func:`legend_scale`).
    :param n_evaders: one line per evader, in its colour, when more than one.
    :return: ``(legend_height(width, gaussians, scale, n_evaders), width, 3)`` uint8 array
        (a copy).
    """
    return _legend_band(int(width), bool(gaussians), float(scale), int(n_evaders)).copy()


@functools.lru_cache(maxsize=16)
def _legend_band(width: int, gaussians: bool, scale: float, n_evaders: int = 1) -> np.ndarray:
    """:func:`legend_band`, drawn once per arguments (every frame of a GIF has the same),
    read-only."""
    entries = legend_entries(gaussians, n_evaders)
    lay = _layout(width, entries, scale)
    image = Image.new("RGB", (width, legend_height(width, gaussians, scale, n_evaders)), LEGEND_BG)
    draw = ImageDraw.Draw(image, "RGBA")
    for i, entry in enumerate(entries):
        r, col = divmod(i, lay.cols)
        x = lay.x0 + col * lay.col
        cy = lay.margin + (r + 0.5) * lay.row
        _draw_icon(draw, entry, x, cy, lay, lay.scale)
        draw.text((x + lay.icon + lay.gap, cy), entry.label, fill=LEGEND_FG, font=lay.font, anchor="lm")
    band = np.array(image)
    band.flags.writeable = False
    return band


def with_legend(
    frame: np.ndarray, gaussians: bool = False, scale: float | None = None, n_evaders: int = 1
) -> np.ndarray:
    """``frame`` with :func:`legend_band` below it; the frame's pixels are kept as they are.

    :param frame: ``(H, W, 3)`` uint8 image (a map, or several side by side).
    :param gaussians: include the filter mixture's entry.
    :param scale: legend scale; ``None``: :func:`legend_scale` of the frame's width.
    :param n_evaders: the evaders of the frames (one legend line each when more than one).
    :return: ``(H + legend_height, W, 3)`` uint8 array.
    """
    frame = np.asarray(frame)
    width = frame.shape[1]
    scale = legend_scale(width) if scale is None else float(scale)
    band = _legend_band(int(width), bool(gaussians), scale, int(n_evaders))
    return np.concatenate([frame.astype(np.uint8, copy=False), band], axis=0)


def _exact_colors() -> list[Color]:
    """The opaque colours of the marks and the legend, which a GIF's palette keeps exactly."""
    out: list[Color] = []
    for st in MARKS.values():
        for c in (st.fill, st.outline, st.ring):
            if c is not None and (len(c) == 3 or c[3] == 255) and tuple(c[:3]) not in out:
                out.append(tuple(c[:3]))
    out += [c for c in EVADER_COLOURS if c not in out]
    return out + [c for c in (LEGEND_BG, LEGEND_FG, _ICON_TILE, WHITE) if c not in out]


def _gif_palette(images: Sequence[Image.Image]) -> Image.Image:
    """One 256-colour palette for all ``images``: the marks' colours exactly (so that, e.g.,
    the evader and the unknown hideouts keep their own colours), the rest fitted (median cut)
    to up to 8 of the frames."""
    exact = _exact_colors()
    sample = list(images[:: max(1, len(images) // 8)][:8])
    w, h = sample[0].size
    mosaic = Image.new("RGB", (w, h * len(sample)))
    for i, im in enumerate(sample):
        mosaic.paste(im, (0, i * h))
    n_fit = 256 - len(exact)
    fitted = mosaic.quantize(n_fit, method=Image.Quantize.MEDIANCUT).getpalette() or []
    fitted = (fitted + [0, 0, 0] * n_fit)[: 3 * n_fit]  # fewer colours than asked: pad
    palette = Image.new("P", (1, 1))
    palette.putpalette(fitted + [v for c in exact for v in c])
    return palette


def save_gif(frames: Sequence[np.ndarray], path: str | os.PathLike, fps: int = 10) -> pathlib.Path:
    """Write ``frames`` as a looping animated GIF, atomically.

    The GIF is written to a temporary file next to ``path`` and moved into place with
    :func:`os.replace`, so a reader never sees a partial file. Pillow merges consecutive
    identical frames into one longer frame. All frames share one palette that holds the
    marks' colours (:data:`MARKS`) exactly, the rest fitted to the frames (no dithering).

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
    palette = _gif_palette(images)
    images = [im.quantize(palette=palette, dither=Image.Dither.NONE) for im in images]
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
    legend: bool = True,
) -> dict:
    """Play one episode with ``policy`` and save it as a GIF.

    The first frame is the reset state; then every ``every``-th step is drawn, and the last
    step always is. Each frame is ``env.render()``, with a legend band below it
    (:func:`with_legend`) unless ``legend`` is false.

    :param env: a Fugitive Escape ``ParallelEnv`` built with ``render_mode="rgb_array"``.
    :param policy: ``policy(observations, env) -> {agent: action}`` for the live agents.
    :param path: where the GIF goes (see :func:`save_gif`).
    :param seed: passed to ``env.reset``.
    :param max_steps: stop after this many steps even if the episode goes on.
    :param every: draw one frame every this many steps.
    :param legend: add the legend below the map.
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
    n_evaders = getattr(getattr(env, "config", None), "n_evaders", 1)

    def draw(*_: Any) -> None:
        frame = env.render()
        frames.append(with_legend(frame, n_evaders=n_evaders) if legend else frame)

    metrics, _ = play_episode(env, policy, seed, max_steps, every, draw)
    save_gif(frames, path, fps=env.metadata.get("render_fps", 10))
    return metrics


def _default_file_mode() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return 0o666 & ~umask


class Window:
    """The window of ``render_mode="human"``: a matplotlib figure showing :func:`draw_frame`'s
    frame, pixel for pixel (no axes), refreshed at most ``fps`` times a second.

    With a GUI backend (TkAgg, QtAgg, ...) the figure is a window on the screen; with a
    non-interactive one (``MPLBACKEND=Agg``, what matplotlib picks on a machine without a
    display) it is drawn off screen, which is how the tests run it headless. Matplotlib is
    imported only when the first window opens.

    :param title: the window's title.
    :param fps: the most frames a second a GUI window is paced to.
    """

    def __init__(self, title: str, fps: float) -> None:
        import matplotlib.pyplot as plt

        self._plt = plt
        self.fps = fps
        self.figure = plt.figure(frameon=False)  # a new figure: two envs, two windows
        if self.figure.canvas.manager is not None:
            self.figure.canvas.manager.set_window_title(title)
        self.axes = self.figure.add_axes((0, 0, 1, 1))
        self.axes.set_axis_off()
        self.image: Any = None  # the AxesImage once a frame was shown
        # a GUI canvas names its toolkit; Agg and the file backends have none
        self.interactive = self.figure.canvas.required_interactive_framework is not None

    @property
    def frame(self) -> np.ndarray | None:
        """The frame the window shows now (``None`` before the first)."""
        return None if self.image is None else np.asarray(self.image.get_array())

    def show(self, frame: np.ndarray) -> None:
        """Draw ``frame`` (an ``(h, w, 3)`` uint8 image) in the window."""
        if self.image is None:
            h, w = frame.shape[:2]
            dpi = self.figure.get_dpi()
            self.figure.set_size_inches(w / dpi, h / dpi)
            self.image = self.axes.imshow(frame, interpolation="nearest")
        else:
            self.image.set_data(frame)
        if self.interactive:
            self._plt.pause(1.0 / self.fps)  # shows the window, runs its events, paces frames
        else:
            self.figure.canvas.draw()  # off screen: render into the canvas' buffer

    def close(self) -> None:
        """Close the figure (safe to call twice)."""
        self._plt.close(self.figure)
