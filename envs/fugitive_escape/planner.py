"""The evader's path planner: cost-to-go fields on the min-pooled grid, followed downhill.

The published evader re-ran A* on a 20 x 20 min-pooled grid with step cost
``length * (1 + lambda * c)``. Here (spec, **choice**) one Dijkstra per hideout candidate is
run once per map, on the same grid with the same costs, and the evader follows the
resulting shortest-path tree: same paths, constant time per step. The pooling keeps the
remainder rows and columns (the published pooling dropped them).

A pooled cell holding any mountain cell is blocked: no edge enters it, but edges leave it,
so an evader standing beside a mountain still finds its way out.
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import dijkstra

from fugitive_escape.cache import KeyedCache
from fugitive_escape.config import FugitiveConfig
from fugitive_escape.terrain import Terrain

_NEIGHBOURS = ((-1, -1), (-1, 0), (-1, 1), (0, -1), (0, 1), (1, -1), (1, 0), (1, 1))


def pool_grid(terrain: Terrain, pool: int) -> tuple[np.ndarray, np.ndarray]:
    """Min-pooled visibility and "any mountain" blocking on ``pool``-cell blocks.

    :return: ``(visibility, blocked)``, each of shape ``(ceil(N / pool),) * 2``.
    """
    n = terrain.size
    g = -(-n // pool)
    pad = g * pool - n
    vis = np.pad(terrain.visibility, ((0, pad), (0, pad)), constant_values=np.inf)
    mnt = np.pad(terrain.mountain, ((0, pad), (0, pad)), constant_values=False)
    vis = vis.reshape(g, pool, g, pool).min(axis=(1, 3))
    blocked = mnt.reshape(g, pool, g, pool).any(axis=(1, 3))
    return vis, blocked


class CostToGoPlanner:
    """Shortest-path trees to every hideout candidate on the pooled grid.

    :param terrain: the map.
    :param targets: hideout positions ``(K, 2)`` in cells.
    :param pool: side of a pooled block in cells.
    :param visibility_cost: lambda of the step cost.
    """

    def __init__(self, terrain: Terrain, targets: np.ndarray, pool: int, visibility_cost: float):
        self.pool = pool
        self.size = terrain.size
        self.targets = np.asarray(targets, dtype=np.float64)
        vis, blocked = pool_grid(terrain, pool)
        self.grid = g = vis.shape[0]
        idx = np.arange(g * g).reshape(g, g)
        rows, cols, costs = [], [], []
        for dx, dy in _NEIGHBOURS:
            src = idx[max(-dx, 0) : g - max(dx, 0), max(-dy, 0) : g - max(dy, 0)]
            dst = idx[max(dx, 0) : g - max(-dx, 0), max(dy, 0) : g - max(-dy, 0)]
            length = np.hypot(dx, dy) * pool
            c_mean = 0.5 * (vis.ravel()[src] + vis.ravel()[dst])
            keep = ~blocked.ravel()[dst]
            rows.append(src[keep])
            cols.append(dst[keep])
            costs.append((length * (1.0 + visibility_cost * c_mean))[keep])
        graph = coo_matrix(
            (np.concatenate(costs), (np.concatenate(rows), np.concatenate(cols))),
            shape=(g * g, g * g),
        ).tocsr()
        self.target_nodes = np.array([self.node_of(x, y) for x, y in self.targets])
        # Dijkstra on the reversed graph from each target: dist = cost-to-go, and the
        # predecessor of a node is its next hop towards that target.
        dist, pred = dijkstra(
            graph.T.tocsr(), directed=True, indices=self.target_nodes, return_predecessors=True
        )
        self.cost_to_go = dist  # (K, g * g)
        self.next_node = pred.astype(np.int32)  # (K, g * g), < 0 at the target / unreachable
        centres = (np.arange(g) + 0.5) * pool
        self._centre = np.minimum(centres, self.size - 1)

    def node_of(self, x: float, y: float) -> int:
        """Pooled-grid node of the cell containing ``(x, y)``."""
        g = self.grid
        i = min(max(int(x) // self.pool, 0), g - 1)
        j = min(max(int(y) // self.pool, 0), g - 1)
        return i * g + j

    def cost(self, target: int, x: float, y: float) -> float:
        """Travel cost from ``(x, y)`` to target ``target`` (``inf`` if unreachable)."""
        return float(self.cost_to_go[target, self.node_of(x, y)])

    def waypoint(self, target: int, x: float, y: float) -> tuple[float, float]:
        """Where to head next from ``(x, y)`` on the way to target ``target``."""
        nxt = self.next_node[target, self.node_of(x, y)]
        if nxt < 0:
            return float(self.targets[target, 0]), float(self.targets[target, 1])
        if nxt == self.target_nodes[target]:
            return float(self.targets[target, 0]), float(self.targets[target, 1])
        g = self.grid
        return float(self._centre[nxt // g]), float(self._centre[nxt % g])


_CACHE: KeyedCache[CostToGoPlanner] = KeyedCache()


def hideout_candidates(config: FugitiveConfig) -> np.ndarray:
    """All hideout candidates, known first then unknown, as ``(K, 2)`` cells."""
    return np.array(
        list(config.known_hideout_candidates) + list(config.unknown_hideout_candidates),
        dtype=np.float64,
    )


def get_planner(config: FugitiveConfig, terrain: Terrain) -> CostToGoPlanner:
    """The planner of ``config``'s map and hideout candidates, built once per process.

    Target ``k`` is row ``k`` of :func:`hideout_candidates`.
    """
    key = (
        config.terrain_key,
        config.known_hideout_candidates,
        config.unknown_hideout_candidates,
        config.planner_pool,
        config.planner_visibility_cost,
    )
    return _CACHE.get(
        key,
        lambda: CostToGoPlanner(
            terrain, hideout_candidates(config), config.planner_pool, config.planner_visibility_cost
        ),
    )


def clear_cache() -> None:
    """Forget cached planners (used by the construction benchmark)."""
    _CACHE.clear()
