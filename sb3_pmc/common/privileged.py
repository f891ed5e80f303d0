"""The privileged state a critic may read at training time (MADDPG's ``privileged_critic``).

Centralised training, decentralised execution: the critics may know what the actors do not.
Here that is the evader's true position and velocity, which the Fugitive Escape env reports
in every agent's info (``evader_position`` in cells, ``evader_velocity`` in cells per step),
scaled as the observation scales positions and velocities (position / map size, velocity /
the evader's top speed, like a detection record). A leaf: numpy only, no env import.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

#: ``(x, y, vx, vy)``
PRIVILEGED_DIM = 4


def evader_states(
    infos: Sequence[dict[str, Any]], n_agents: int, map_size: float, velocity_scale: float
) -> np.ndarray:
    """``(n_copies, 4)`` float32: each env copy's evader ``(x / map_size, y / map_size,
    vx / velocity_scale, vy / velocity_scale)`` from one info dict per VecEnv row (rows copy-major,
    so the copy's first row is read).

    :param infos: the VecEnv's infos (or reset infos), ``n_copies * n_agents`` of them.
    :param n_agents: agents per env copy.
    :param map_size: cells per map side.
    :param velocity_scale: the evader's top speed (cells per step).
    :raises ValueError: an info without ``evader_position`` and ``evader_velocity``.
    """
    try:
        state = np.array(
            [[*info["evader_position"], *info["evader_velocity"]] for info in infos[::n_agents]],
            dtype=np.float64,
        ).reshape(-1, PRIVILEGED_DIM)
    except (KeyError, TypeError, ValueError):
        raise ValueError(
            "privileged_critic needs the env's infos to carry 'evader_position' and 'evader_velocity' "
            "(the Fugitive Escape env's do) while it trains"
        ) from None
    scale = np.array([map_size, map_size, velocity_scale, velocity_scale], dtype=np.float64)
    return (state / scale).astype(np.float32)
