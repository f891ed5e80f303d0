"""Exploration-exploitation dynamics (EED, Kwa et al. 2020), from what the team observes.

A particle-swarm velocity update per searcher (``C`` env copies, ``N`` agents), in units of
the searcher's max speed::

    v <- w_eff v + c_p r_p att(personal best) + c_g r_g att(global best) + c_r rep

- global best: the team's estimate of the evader, its latest detection extrapolated at
  constant velocity (capped) to the next step; before any detection, the evader's start;
- personal best: the same for this searcher's own latest detection (the global best until
  it has one);
- ``att(x)`` points at ``x`` with norm ``min(1, distance / v_max)`` (it lands on a target in
  reach), ``r_p, r_g`` are uniform random in [0, 1];
- ``rep``: repulsion from every other searcher closer than the copy's repulsion radius
  ``R``, ``sum (1 - d / R) * (away from it)``;
- the radius is the exploration-exploitation switch: it grows by ``radius_growth`` every
  step nobody detects (the swarm spreads out and explores around the estimate) and shrinks by
  ``radius_shrink`` every step the evader is tracked, i.e. the team has a fresh detection
  by a searcher or a camera (the swarm closes in and exploits); the
  inertia ``w_eff = w (R - R_min) / (R_max - R_min)`` fades with it, so trackers land on
  the estimate instead of overshooting it.

The evader's true position is never used (the authors' simplified version did use it); the
repulsion reads the other searchers' relative positions from the observation. The bests are
clipped into the map and pulled toward via the same mountain detours as the heuristic.
"""

from __future__ import annotations

import numpy as np

from fugitive_escape.config import FugitiveConfig
from fugitive_escape.observation import RECORD_SIZE, record_position, record_time, record_velocity
from sb3_pmc.teams.base import ScriptedTeam, TeamObservation
from sb3_pmc.teams.steering import clip_unit, unit

_EPS = 1e-9


class EEDTeam(ScriptedTeam):
    """Particle-swarm search and tracking with an adaptive repulsion radius.

    :param config: the env's configuration.
    :param seed: seed of the team's generators (one per env copy).
    :param inertia: ``w``, weight of the previous velocity at the largest radius.
    :param personal_weight: ``c_p``, pull toward the searcher's own latest detection.
    :param global_weight: ``c_g``, pull toward the team's estimate of the evader.
    :param repulsion_weight: ``c_r``, push away from searchers within the radius.
    :param radius_min: smallest repulsion radius (tracking), cells.
    :param radius_max: largest repulsion radius (exploring), cells.
    :param radius_start: repulsion radius at the start of an episode, cells.
    :param radius_growth: factor per step without a detection.
    :param radius_shrink: factor per step with a detection.
    :param extrapolation_cap: steps over which a detection is extrapolated at most.
    """

    name = "eed"

    def __init__(
        self,
        config: FugitiveConfig,
        seed: int | None = None,
        inertia: float = 0.6,
        personal_weight: float = 0.5,
        global_weight: float = 1.5,
        repulsion_weight: float = 1.0,
        radius_min: float = 20.0,
        radius_max: float = 600.0,
        radius_start: float = 200.0,
        radius_growth: float = 1.03,
        radius_shrink: float = 0.7,
        extrapolation_cap: int = 30,
    ) -> None:
        super().__init__(config, seed)
        if not 0 < radius_min <= radius_start <= radius_max:
            raise ValueError("need 0 < radius_min <= radius_start <= radius_max")
        if radius_growth < 1 or not 0 < radius_shrink <= 1:
            raise ValueError("need radius_growth >= 1 and 0 < radius_shrink <= 1")
        self.inertia = inertia
        self.personal_weight = personal_weight
        self.global_weight = global_weight
        self.repulsion_weight = repulsion_weight
        self.radius_min = radius_min
        self.radius_max = radius_max
        self.radius_start = radius_start
        self.radius_growth = radius_growth
        self.radius_shrink = radius_shrink
        self.extrapolation_cap = extrapolation_cap

    # -- memory --------------------------------------------------------------------------
    def _allocate_state(self, n_copies: int) -> None:
        n = self.n_agents
        self.repulsion_radius = np.full(n_copies, self.radius_start)
        self.velocity = np.zeros((n_copies, n, 2))  # previous action, units of v_max
        self.personal = np.zeros((n_copies, n, RECORD_SIZE))  # own latest detection (t, x, y, vx, vy)
        self.has_personal = np.zeros((n_copies, n), dtype=bool)
        self.seen_time = np.full(n_copies, -1.0)

    def _reset_state(self, copies: np.ndarray) -> None:
        self.repulsion_radius[copies] = self.radius_start
        self.velocity[copies] = 0.0
        self.has_personal[copies] = False
        self.seen_time[copies] = -1.0

    # -- policy --------------------------------------------------------------------------
    def _act(self, obs: TeamObservation, ids: np.ndarray, speed: np.ndarray) -> np.ndarray:
        pos = obs.position
        n_copies, n = ids.shape
        last_t = record_time(obs.last)
        new = obs.has_last & (last_t > self.seen_time + 0.5)
        self.seen_time = np.where(new, last_t, self.seen_time)
        # tracked: a fresh detection after the start camera's (searchers or cameras)
        tracked = new & (last_t > 0.5)
        r = np.where(
            tracked,
            np.maximum(self.radius_min, self.repulsion_radius * self.radius_shrink),
            np.minimum(self.radius_max, self.repulsion_radius * self.radius_growth),
        )
        self.repulsion_radius = r
        mine = obs.detected_now & new[:, None]
        self.personal[mine] = np.broadcast_to(obs.last[:, None], self.personal.shape)[mine]
        self.has_personal |= mine

        st = self.steering
        global_best = np.where(obs.has_last[:, None], self._extrapolate(obs.last, obs.t), obs.evader_start)
        global_best = st.reachable(global_best)
        personal = st.reachable(
            self._extrapolate(self.personal.reshape(-1, RECORD_SIZE), np.repeat(obs.t, n))
        )
        personal = np.where(self.has_personal[..., None], personal.reshape(pos.shape), global_best[:, None])
        # attraction heads for each best via a mountain detour when the line is blocked
        flat = pos.reshape(-1, 2)
        g_way = st.waypoint(flat, np.repeat(global_best, n, axis=0)).reshape(pos.shape)
        p_way = st.waypoint(flat, personal.reshape(-1, 2)).reshape(pos.shape)
        att_g = clip_unit((g_way - pos) / speed[..., None])
        att_p = clip_unit((p_way - pos) / speed[..., None])

        # repulsion from the others within the radius (others = other - self, cells)
        away, d = unit(-obs.others)
        push = np.clip(1.0 - d / r[:, None, None], 0.0, None)
        rep = (away * push[..., None]).sum(axis=2)

        draw = np.stack([self.rngs[c].random((n, 2)) for c in range(n_copies)])
        w = self.inertia * (r - self.radius_min) / max(self.radius_max - self.radius_min, _EPS)
        v = (
            w[:, None, None] * self.velocity
            + self.personal_weight * draw[..., :1] * att_p
            + self.global_weight * draw[..., 1:] * att_g
            + self.repulsion_weight * rep
        )
        self.velocity = clip_unit(v)
        return self.velocity

    def _extrapolate(self, record: np.ndarray, t: np.ndarray) -> np.ndarray:
        """``(R, 2)`` records ``(t, x, y, vx, vy)`` extrapolated to step ``t + 1`` (capped)."""
        h = np.clip(t + 1 - record_time(record), 0, self.extrapolation_cap)
        return record_position(record) + record_velocity(record) * h[:, None]
