"""Where the static cameras stand (spec "Agents").

An L-shaped net the evader must cross leaving its corner (every ``camera_net_spacing`` cells
along ``x = camera_net_x`` and ``y = camera_net_y`` from ``camera_net_start`` to
``camera_net_end``), one camera at each known hideout, one at the evader's start (so the team
always gets a first detection at t = 0) and ``n_random_cameras`` hidden ones at random
positions drawn per episode. The evader knows the net and the hideout cameras only.
"""

from __future__ import annotations

import numpy as np

from fugitive_escape.config import FugitiveConfig


def camera_net(config: FugitiveConfig) -> np.ndarray:
    """``(m, 2)`` cells of the L-shaped camera net (corner camera once).

    Every coordinate is inside the map: :class:`FugitiveConfig` refuses a net outside it
    (it used to be clipped onto the edge here, silently).
    """
    along = np.arange(config.camera_net_start, config.camera_net_end + 1, config.camera_net_spacing)
    leg_ns = np.stack([np.full_like(along, config.camera_net_x), along], axis=1)
    leg_ew = np.stack([along, np.full_like(along, config.camera_net_y)], axis=1)
    cams = np.unique(np.concatenate([leg_ns, leg_ew]), axis=0)
    return cams.astype(np.float64)


def place_cameras(
    config: FugitiveConfig,
    known_hideouts: np.ndarray,
    evader_start: np.ndarray,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray]:
    """All cameras of one episode.

    :param config: the domain figures.
    :param known_hideouts: ``(k, 2)`` this episode's known hideouts.
    :param evader_start: ``(2,)`` the evader's start cell.
    :param rng: the episode's generator (draws the hidden cameras).
    :return: ``(positions (m, 2), known_to_evader (m,) bool)``.
    """
    groups = [camera_net(config)]
    if config.camera_at_known_hideouts and len(known_hideouts):
        groups.append(np.asarray(known_hideouts, dtype=np.float64))
    n_known = sum(len(g) for g in groups)
    if config.camera_at_evader_start:
        groups.append(np.asarray(evader_start, dtype=np.float64)[None])
    hidden = rng.integers(0, config.map_size, size=(config.n_random_cameras, 2)).astype(np.float64)
    groups.append(hidden)
    positions = np.concatenate(groups)
    known = np.zeros(len(positions), dtype=bool)
    known[:n_known] = True
    return positions, known
