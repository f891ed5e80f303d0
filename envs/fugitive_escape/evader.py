"""The evader: goal choice, downhill planning and evasive behaviour (spec "Evader policy").

Deterministic given what it perceives. Each step, in order:

1. it records whether it sees a helicopter / a search party this step (rolling "tracked"
   histories of ``evasion_window`` and ``give_up_window`` steps);
2. **give up** (latched for the episode): tracked in more than ``give_up_min_tracked`` of the
   last ``give_up_window`` steps, or detected by a helicopter, a search party and a camera
   it knows of at once (on the last step) -> run at cruise speed for the closest known
   hideout;
3. **evade**: a helicopter (search party) seen and tracked in at least ``evasion_min_tracked``
   of the last ``evasion_window`` steps and closer than 100 (50) cells, or 50 (20) when the
   evader is already in dense forest. On entering evasion the goal switches to the cheapest
   *other* unknown hideout. While evading: inside dense forest it sneaks along its plan at
   hiding speed; outside, it runs to the nearest dense forest within
   ``forest_search_radius`` at evasive speed (or along its plan at cruise speed when there
   is no cover within reach);
4. otherwise it follows the cost-to-go field of its goal at cruise speed.

Mountains push it back: a step into a mountain slides along one axis or stays put.
All memory is reset by :meth:`Evader.reset` (the public code leaked it between episodes).
"""

from __future__ import annotations

import math

import numpy as np

from fugitive_escape.config import FugitiveConfig
from fugitive_escape.planner import CostToGoPlanner
from fugitive_escape.terrain import Terrain

MODE_CRUISE, MODE_EVADE, MODE_HIDE, MODE_GIVE_UP = "cruise", "evade", "hide", "give_up"


class _RollingCount:
    """Count of True over the last ``window`` pushes (O(1) per push)."""

    def __init__(self, window: int) -> None:
        self.buf = np.zeros(window, dtype=bool)
        self.i = 0
        self.count = 0

    def push(self, value: bool) -> None:
        self.count += int(value) - int(self.buf[self.i])
        self.buf[self.i] = value
        self.i = (self.i + 1) % self.buf.shape[0]


class Evader:
    """The scripted evader.

    :param config: the domain figures.
    :param terrain: the map.
    :param planner: cost-to-go fields of every hideout candidate.
    """

    def __init__(self, config: FugitiveConfig, terrain: Terrain, planner: CostToGoPlanner) -> None:
        self.config = config
        self.terrain = terrain
        self.planner = planner
        self.position = np.zeros(2)
        self.velocity = np.zeros(2)

    def __getstate__(self) -> dict:
        # terrain and planner are re-attached by the owning World after unpickling
        state = self.__dict__.copy()
        state["terrain"] = state["planner"] = None
        return state

    def reset(self, start: np.ndarray, known_targets: np.ndarray, unknown_targets: np.ndarray) -> None:
        """Start a new episode at ``start``; forget everything from the last one.

        :param start: ``(2,)`` start cell.
        :param known_targets: planner target indices of this episode's known hideouts.
        :param unknown_targets: planner target indices of this episode's unknown hideouts.
        """
        c = self.config
        self.position = np.asarray(start, dtype=np.float64).copy()
        self.velocity = np.zeros(2)
        self.known_targets = np.asarray(known_targets, dtype=np.int64)
        self.unknown_targets = np.asarray(unknown_targets, dtype=np.int64)
        self.goal = self._cheapest(self.unknown_targets)
        self.mode = MODE_CRUISE
        self.gave_up = False
        self.heli_tracked = _RollingCount(c.evasion_window)
        self.party_tracked = _RollingCount(c.evasion_window)
        self.any_tracked = _RollingCount(c.give_up_window)
        self.last_heli_seen: np.ndarray | None = None
        self.last_party_seen: np.ndarray | None = None

    @property
    def speed(self) -> float:
        """Speed of the last step (cells / step)."""
        return math.hypot(self.velocity[0], self.velocity[1])

    def _cheapest(self, targets: np.ndarray, exclude: int | None = None) -> int:
        x, y = self.position
        best, best_cost = int(targets[0]), math.inf
        for k in targets:
            if k == exclude:
                continue
            cost = self.planner.cost(int(k), x, y)
            if cost < best_cost:
                best, best_cost = int(k), cost
        return best

    def step(
        self,
        seen_helicopters: np.ndarray,
        seen_parties: np.ndarray,
        seen_by_all_types: bool,
    ) -> None:
        """Decide and move one step.

        :param seen_helicopters: ``(h, 2)`` positions of the helicopters it sees now.
        :param seen_parties: ``(p, 2)`` positions of the search parties it sees now.
        :param seen_by_all_types: on the last step a helicopter, a search party and a camera it
            knows of all detected it.
        """
        c = self.config
        sees_heli, sees_party = len(seen_helicopters) > 0, len(seen_parties) > 0
        self.heli_tracked.push(sees_heli)
        self.party_tracked.push(sees_party)
        self.any_tracked.push(sees_heli or sees_party)
        if sees_heli:
            self.last_heli_seen = self._nearest(seen_helicopters)
        if sees_party:
            self.last_party_seen = self._nearest(seen_parties)

        if not self.gave_up and (self.any_tracked.count > c.give_up_min_tracked or seen_by_all_types):
            self.gave_up = True
            self.goal = self._closest_known()
        x, y = self.position
        if self.gave_up:
            self.mode = MODE_GIVE_UP
            self._move_to(*self.planner.waypoint(self.goal, x, y), c.evader_cruise_speed)
            return

        in_forest = self.terrain.in_dense_forest(x, y)
        threatened = self._threatened(
            self.heli_tracked.count,
            self.last_heli_seen,
            c.helicopter_evasion_distance_in_forest if in_forest else c.helicopter_evasion_distance,
        ) or self._threatened(
            self.party_tracked.count,
            self.last_party_seen,
            c.search_party_evasion_distance_in_forest if in_forest else c.search_party_evasion_distance,
        )
        if not threatened:
            self.mode = MODE_CRUISE
            self._move_to(*self.planner.waypoint(self.goal, x, y), c.evader_cruise_speed)
            return
        if self.mode not in (MODE_EVADE, MODE_HIDE) and len(self.unknown_targets) > 1:
            self.goal = self._cheapest(self.unknown_targets, exclude=self.goal)
        if in_forest:
            self.mode = MODE_HIDE
            self._move_to(*self.planner.waypoint(self.goal, x, y), c.evader_hiding_speed)
            return
        self.mode = MODE_EVADE
        cover = self.terrain.nearest_dense_forest(x, y)
        if cover is not None and math.hypot(cover[0] - x, cover[1] - y) <= c.forest_search_radius:
            self._move_to(*cover, c.evader_evasive_speed)
        else:
            self._move_to(*self.planner.waypoint(self.goal, x, y), c.evader_cruise_speed)

    def _threatened(self, tracked: int, last_seen: np.ndarray | None, distance: float) -> bool:
        if tracked < self.config.evasion_min_tracked or last_seen is None:
            return False
        return math.hypot(last_seen[0] - self.position[0], last_seen[1] - self.position[1]) < distance

    def _nearest(self, positions: np.ndarray) -> np.ndarray:
        d = ((positions - self.position) ** 2).sum(axis=1)
        return positions[int(np.argmin(d))].copy()

    def _closest_known(self) -> int:
        if len(self.known_targets) == 0:
            return self.goal
        return self._cheapest(self.known_targets)

    def _move_to(self, wx: float, wy: float, speed: float) -> None:
        x, y = self.position
        dx, dy = wx - x, wy - y
        dist = math.hypot(dx, dy)
        if dist < 1e-9:
            self.velocity = np.zeros(2)
            return
        step = min(speed, dist) / dist
        limit = self.terrain.size - 1
        nx, ny = min(max(x + dx * step, 0.0), limit), min(max(y + dy * step, 0.0), limit)
        if self.terrain.is_mountain(nx, ny):  # pushed back: slide along one axis, or stay
            if not self.terrain.is_mountain(nx, y):
                ny = y
            elif not self.terrain.is_mountain(x, ny):
                nx = x
            else:
                nx, ny = x, y
        self.velocity = np.array([nx - x, ny - y])
        self.position = np.array([nx, ny])
