"""The map: visibility terrain, impassable mountains, dense-forest look-up, cached per seed.

The published maps are not available, so the terrain is generated (spec "World"): fractal
Perlin noise with a feature scale of about 250 cells and several octaves, min-max scaled to
``[terrain_low, terrain_high]``, then every value below ``dense_forest_threshold`` set to
``dense_forest_value`` (the "darkened" map with large dense-forest patches).

Perlin noise is separable per lattice axis, so one octave is two small matrix products
(``N x L @ L x L @ L x N``) instead of a per-cell gather: a 2428^2 map takes a fraction of a
second. Maps are cached in-process per :attr:`FugitiveConfig.terrain_key`, so env copies
share one read-only array.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from fugitive_escape.cache import KeyedCache
from fugitive_escape.config import FugitiveConfig

# Downsampling of the dense-forest distance transform (cells per look-up cell).
FOREST_LOOKUP_STEP = 4


def _fade(t: np.ndarray) -> np.ndarray:
    return t * t * t * (t * (t * 6.0 - 15.0) + 10.0)


def _axis_matrices(n: int, period: float, n_lattice: int) -> tuple[np.ndarray, np.ndarray]:
    """Interpolation matrices of one axis: ``U`` weights gradient dot offsets, ``V`` plain."""
    coord = np.arange(n, dtype=np.float64) / period
    i = np.floor(coord).astype(np.int64)
    f = coord - i
    s = _fade(f)
    u = np.zeros((n, n_lattice))
    v = np.zeros((n, n_lattice))
    rows = np.arange(n)
    # corner a=0 has weight (1 - s) and offset f; corner a=1 has weight s and offset f - 1
    u[rows, i] += (1.0 - s) * f
    u[rows, i + 1] += s * (f - 1.0)
    v[rows, i] += 1.0 - s
    v[rows, i + 1] += s
    return u, v


def perlin_noise(n: int, period: float, rng: np.random.Generator) -> np.ndarray:
    """One octave of 2-D gradient (Perlin) noise on an ``n x n`` grid, indexed ``[x, y]``.

    :param n: side of the grid in cells.
    :param period: lattice spacing in cells (the feature scale).
    :param rng: source of the lattice gradients.
    :return: array of shape ``(n, n)``, values roughly in ``[-0.7, 0.7]``.
    """
    n_lattice = int(np.ceil(n / period)) + 2
    angle = rng.uniform(0.0, 2.0 * np.pi, size=(n_lattice, n_lattice))
    gx, gy = np.cos(angle), np.sin(angle)
    ux, vx = _axis_matrices(n, period, n_lattice)
    # n(x, y) = sum_ab W_a(x) W_b(y) (gx[i+a, j+b] (fx - a) + gy[i+a, j+b] (fy - b))
    return ux @ gx @ vx.T + vx @ gy @ ux.T


def generate_visibility(config: FugitiveConfig) -> np.ndarray:
    """The visibility coefficient ``c[x, y]`` of the spec's recipe, float32, read-only.

    :param config: the domain figures (map size, seed and terrain fields are used).
    """
    rng = np.random.default_rng(config.map_seed)
    n = config.map_size
    total = np.zeros((n, n))
    for octave in range(config.terrain_octaves):
        total += 0.5**octave * perlin_noise(n, config.terrain_feature_scale / 2**octave, rng)
    lo, hi = total.min(), total.max()
    span = hi - lo if hi > lo else 1.0
    c = config.terrain_low + (total - lo) / span * (config.terrain_high - config.terrain_low)
    c[c < config.dense_forest_threshold] = config.dense_forest_value
    out = c.astype(np.float32)
    out.flags.writeable = False
    return out


def mountain_mask(config: FugitiveConfig) -> np.ndarray:
    """Boolean ``[x, y]`` mask of impassable cells: one plus shape per mountain centre."""
    n = config.map_size
    mask = np.zeros((n, n), dtype=bool)
    long_half, short_half = config.mountain_arm_length // 2, config.mountain_arm_width // 2
    for cx, cy in config.mountain_centers:
        for hx, hy in ((long_half, short_half), (short_half, long_half)):
            mask[max(cx - hx, 0) : min(cx + hx + 1, n), max(cy - hy, 0) : min(cy + hy + 1, n)] = True
    mask.flags.writeable = False
    return mask


class Terrain:
    """The static map of one ``terrain_key``: visibility, mountains, nearest dense forest.

    :param config: the domain figures.
    """

    def __init__(self, config: FugitiveConfig) -> None:
        self.size = config.map_size
        self.visibility = generate_visibility(config)
        self.mountain = mountain_mask(config)
        self.dense_forest_value = config.dense_forest_value
        self.is_dense = self.visibility <= config.dense_forest_value + 1e-6
        # Nearest dense-forest cell, on a coarse lattice (exact enough for a 250-cell radius).
        step = FOREST_LOOKUP_STEP
        coarse = self.is_dense[::step, ::step] & ~self.mountain[::step, ::step]
        if coarse.any():
            _, idx = ndimage.distance_transform_edt(~coarse, return_indices=True)
            self._forest_x = (idx[0] * step).astype(np.int32)
            self._forest_y = (idx[1] * step).astype(np.int32)
        else:
            self._forest_x = self._forest_y = None

    def visibility_at(self, x: float, y: float) -> float:
        """Visibility coefficient of the cell containing ``(x, y)``."""
        n = self.size - 1
        return float(self.visibility[min(max(int(x), 0), n), min(max(int(y), 0), n)])

    def is_mountain(self, x: float, y: float) -> bool:
        """Whether the cell containing ``(x, y)`` is impassable."""
        n = self.size - 1
        return bool(self.mountain[min(max(int(x), 0), n), min(max(int(y), 0), n)])

    def in_dense_forest(self, x: float, y: float) -> bool:
        """Whether the cell containing ``(x, y)`` is dense forest."""
        n = self.size - 1
        return bool(self.is_dense[min(max(int(x), 0), n), min(max(int(y), 0), n)])

    def nearest_dense_forest(self, x: float, y: float) -> tuple[float, float] | None:
        """The nearest dense-forest cell to ``(x, y)`` (on the coarse look-up), or ``None``."""
        if self._forest_x is None:
            return None
        step = FOREST_LOOKUP_STEP
        i = min(max(round(x / step), 0), self._forest_x.shape[0] - 1)
        j = min(max(round(y / step), 0), self._forest_x.shape[1] - 1)
        return float(self._forest_x[i, j]), float(self._forest_y[i, j])


_CACHE: KeyedCache[Terrain] = KeyedCache()


def get_terrain(config: FugitiveConfig) -> Terrain:
    """The :class:`Terrain` of ``config``, built once per process per ``terrain_key``."""
    return _CACHE.get(config.terrain_key, lambda: Terrain(config))


def clear_cache() -> None:
    """Forget cached maps (used by the construction benchmark)."""
    _CACHE.clear()
