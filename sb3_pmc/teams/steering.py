"""Steering on the map, shared by the scripted teams and the diagnostics: actions toward a
target at a searcher's speed, and targets made reachable (clipped into the map, pushed out
of mountains, routed around a mountain in the way).

Pure vector maths on ``(..., 2)`` cell coordinates, no angles; nothing here reads an
observation.
"""

from __future__ import annotations

import numpy as np

from fugitive_escape.config import FugitiveConfig

_EPS = 1e-9


def clip_unit(a: np.ndarray) -> np.ndarray:
    """Scale each row of ``(..., 2)`` to norm at most 1 (as the env does)."""
    norm = np.sqrt((a * a).sum(axis=-1, keepdims=True))
    # the norm bounds each component; the clip only guards against rounding
    return np.minimum(np.maximum(a / np.maximum(norm, 1.0), -1.0), 1.0)


def steer(position: np.ndarray, target: np.ndarray, speed: np.ndarray) -> np.ndarray:
    """The action that moves at ``speed`` toward ``target`` and lands on it when within reach.

    :param position: ``(..., 2)`` cells.
    :param target: ``(..., 2)`` cells.
    :param speed: ``(...)`` max speed of each agent.
    """
    return clip_unit((target - position) / speed[..., None])


def unit(v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(direction, norm)`` of ``(..., 2)`` vectors; a zero vector has direction 0."""
    norm = np.sqrt((v * v).sum(axis=-1))
    return v / np.maximum(norm, _EPS)[..., None], norm


def segment_hits_box(p0: np.ndarray, p1: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """Whether each segment ``p0 -> p1`` meets each axis-aligned box (Liang-Barsky).

    :param p0: ``(R, 2)`` segment starts.
    :param p1: ``(R, 2)`` segment ends.
    :param boxes: ``(B, 4)`` boxes ``(x_min, x_max, y_min, y_max)``.
    :return: ``(R, B)`` booleans.
    """
    d = (p1 - p0)[:, None, :]  # (R, 1, 2)
    start = p0[:, None, :]
    lo = boxes[None, :, 0::2]  # (1, B, 2): x_min, y_min
    hi = boxes[None, :, 1::2]
    parallel = np.abs(d) < _EPS
    with np.errstate(divide="ignore", invalid="ignore"):
        ra, rb = (lo - start) / d, (hi - start) / d
    near = np.where(parallel, -np.inf, np.minimum(ra, rb))
    far = np.where(parallel, np.inf, np.maximum(ra, rb))
    outside = (parallel & ((start < lo) | (start > hi))).any(-1)
    t0 = np.maximum(near.max(-1), 0.0)
    t1 = np.minimum(far.min(-1), 1.0)
    return ~outside & (t0 <= t1)


def inside_boxes(p: np.ndarray, boxes: np.ndarray) -> np.ndarray:
    """``(R, B)``: whether each point of ``(R, 2)`` lies in each box of ``(B, 4)``."""
    q = p[:, None, :]
    return ((q >= boxes[None, :, 0::2]) & (q <= boxes[None, :, 1::2])).all(-1)


class Steering:
    """Targets made reachable: clipped into the map, pushed out of mountains, and routed
    around a mountain that blocks the straight line (via a corner of its bounding box).

    Each plus-shaped mountain is two rectangles (its arms). A blocked straight line goes to
    the visible corner of the mountain's bounding box (inflated by ``corner_margin``) that
    starts the shortest way around the box to the target; from inside the box (a notch of
    the plus) the only visible corner is the notch's own, so every way out starts there.

    :param config: the env's map size and mountains.
    :param margin: clearance kept from the arms (cells; positions are rounded to cells).
    :param corner_margin: clearance of the detour corners from the bounding box.
    """

    def __init__(self, config: FugitiveConfig, margin: float = 1.5, corner_margin: float = 12.0) -> None:
        self.map_size = config.map_size
        long_half, short_half = config.mountain_arm_length // 2, config.mountain_arm_width // 2
        arms, corners = [], []
        for cx, cy in config.mountain_centers:
            # the mask covers cells c - h .. c + h; a cell is the unit square at its index
            pair = []
            for hx, hy in ((long_half, short_half), (short_half, long_half)):
                pair.append([cx - hx - margin, cx + hx + 1 + margin, cy - hy - margin, cy + hy + 1 + margin])
            arms.append(pair)
            lo_x, hi_x = cx - long_half - corner_margin, cx + long_half + 1 + corner_margin
            lo_y, hi_y = cy - long_half - corner_margin, cy + long_half + 1 + corner_margin
            corners.append([[lo_x, lo_y], [hi_x, lo_y], [hi_x, hi_y], [lo_x, hi_y]])
        self.arms = np.array(arms, dtype=np.float64).reshape(-1, 2, 4)
        self.corners = np.array(corners, dtype=np.float64).reshape(-1, 4, 2)
        self._flat_arms = self.arms.reshape(-1, 4)
        self._edges = np.sqrt(((np.roll(self.corners, -1, axis=1) - self.corners) ** 2).sum(-1))
        step = 1.0  # push-out lands one cell past a face
        self._faces = np.stack(
            [self._flat_arms[:, 0] - step, self._flat_arms[:, 1] + step,
             self._flat_arms[:, 2] - step, self._flat_arms[:, 3] + step], 1
        ).reshape(-1)  # fmt: skip
        self._face_axis = np.tile([0, 0, 1, 1], len(self._flat_arms))

    def clip(self, p: np.ndarray) -> np.ndarray:
        """Points clipped into the map ``[0, map_size - 1]^2``."""
        return np.clip(p, 0.0, self.map_size - 1.0)

    def in_mountain(self, p: np.ndarray) -> np.ndarray:
        """Whether each point of ``(R, 2)`` lies in an (inflated) mountain arm."""
        return inside_boxes(p, self._flat_arms).any(-1)

    def push_out(self, p: np.ndarray) -> np.ndarray:
        """Points of ``(R, 2)`` inside a mountain moved to the nearest free point outside."""
        p = p.copy()
        inside = self.in_mountain(p)
        if not inside.any():
            return p
        q = p[inside]
        # candidates: the point moved just past each face of each arm, along one axis
        cand = np.repeat(q[:, None, :], self._faces.shape[0], axis=1)  # (k, faces, 2)
        cand[:, self._face_axis == 0, 0] = self._faces[self._face_axis == 0]
        cand[:, self._face_axis == 1, 1] = self._faces[self._face_axis == 1]
        cand = self.clip(cand)
        blocked = self.in_mountain(cand.reshape(-1, 2)).reshape(cand.shape[:2])
        dist = np.sqrt(((cand - q[:, None]) ** 2).sum(-1))
        dist[blocked] = np.inf
        p[inside] = cand[np.arange(len(q)), np.argmin(dist, axis=1)]
        return p

    def blocked(self, p0: np.ndarray, p1: np.ndarray, mountain: int) -> np.ndarray:
        """Whether each segment ``p0 -> p1`` crosses an arm of ``mountain``."""
        return segment_hits_box(p0, p1, self.arms[mountain]).any(-1)

    def waypoint(self, position: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Where to head for now to reach ``target`` (a detour corner when blocked).

        :param position: ``(R, 2)`` agent positions.
        :param target: ``(R, 2)`` targets (already inside the map, outside mountains).
        """
        target = target.copy()
        if not len(self.arms):
            return target
        hits = segment_hits_box(position, target, self._flat_arms).reshape(len(target), -1, 2).any(-1)
        if not hits.any():
            return target
        for m in range(len(self.arms)):
            # later mountains see the targets already re-routed around earlier ones
            hit = hits[:, 0] if m == 0 else self.blocked(position, target, m)
            if not hit.any():
                continue
            idx = np.flatnonzero(hit)
            s, g = position[idx], target[idx]
            corners = self.corners[m]  # (4, 2)
            k = len(idx)
            s_rep = np.repeat(s, 4, axis=0)
            c_rep = np.tile(corners, (k, 1))
            d_sc = np.sqrt(((s[:, None] - corners[None]) ** 2).sum(-1))
            inside_map = ((corners >= 0) & (corners <= self.map_size - 1)).all(-1)[None]
            visible = ~self.blocked(s_rep, c_rep, m).reshape(k, 4) & inside_map
            # a corner we stand on is done: the detour continues from it
            visible &= d_sc > 2.0
            # length of the way on from each corner: straight when it sees the target, else
            # along the box edges to a corner that does (at most two more corners)
            sees_g = ~self.blocked(c_rep, np.repeat(g, 4, axis=0), m).reshape(k, 4) & inside_map
            on = np.where(sees_g, np.sqrt(((corners[None] - g[:, None]) ** 2).sum(-1)), np.inf)
            edge = self._edges[m]  # edge[i]: corner i to corner i + 1
            for _ in range(2):
                on = np.minimum(
                    on,
                    np.minimum(np.roll(on, -1, axis=1) + edge, np.roll(on, 1, axis=1) + np.roll(edge, 1)),
                )
                on = np.where(inside_map, on, np.inf)
            cost = np.where(visible, d_sc + on, np.inf)
            best = np.argmin(cost, axis=1)
            none = ~np.isfinite(cost[np.arange(k), best])
            best[none] = np.argmin(np.where(d_sc[none] > 2.0, d_sc[none], np.inf), axis=1)
            target[idx] = self.clip(corners[best])
        return target

    def reachable(self, target: np.ndarray) -> np.ndarray:
        """Targets of ``(R, 2)`` clipped into the map and pushed out of mountains."""
        return self.push_out(self.clip(target))
