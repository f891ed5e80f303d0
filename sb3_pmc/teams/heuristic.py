"""The heuristic search team of the paper (section "Heuristic Policy"; spec "Baseline search
policies"): pointwise, intercept, spiral and random-spiral sub-policies over the team's
shared detection history.

Per env copy the team watches the detection record of its observation (the team's latest
two detections, shared by all rows) and switches every searcher between:

- **random spiral** (the episode's start, and after a search failed): go to a random
  location and spiral there. At the start the location is drawn between the evader's
  observed start and the map centre, where the evader must pass; later uniformly on the map.
  A spiral lasts ``search_steps`` steps, then restarts at a new random location;
- **first detection** (the first detection after the start camera's one at t = 0): everyone
  goes to the detected point;
- **track** (every later detection): with the evader's velocity from the record (or the
  difference of the last two records), a searcher within its own speed of the evader's next
  position goes there (pointwise); any other goes for the interception point of
  :func:`intercept_point`;
- **search** (no detection for ``track_steps`` steps, or the first detected point reached):
  spiral around the last estimate (constant-velocity extrapolation, capped at
  ``extrapolation_cap`` steps) with legs of growing length for ``search_steps`` steps, then
  a random spiral.

Every target is clipped into the map and pushed out of mountains, and a straight line that
crosses a mountain is replaced by a detour via one of its corners
(:class:`sb3_pmc.teams.steering.Steering`). The helicopter uses the same logic at its speed,
with wider spiral legs. All geometry is vector maths (no angles), so headings of +-pi/2 or
+-pi and searchers slower than the evader need no special cases.
"""

from __future__ import annotations

import numpy as np

from fugitive_escape.config import FugitiveConfig
from fugitive_escape.observation import record_position, record_time, record_velocity
from sb3_pmc.teams.base import ScriptedTeam, TeamObservation
from sb3_pmc.teams.steering import steer, unit

MODE_RANDOM, MODE_FIRST, MODE_TRACK, MODE_SEARCH = 0, 1, 2, 3
MODE_NAMES = ("random_spiral", "first_detection", "track", "search")
_EPS = 1e-9


def intercept_point(
    searcher: np.ndarray,
    evader: np.ndarray,
    velocity: np.ndarray,
    speed: np.ndarray | float,
) -> np.ndarray:
    """Where a searcher should head for to meet an evader moving at constant velocity.

    The paper's interception: the foot of the perpendicular from the searcher onto the
    evader's line of motion, if it lies ahead of the evader and the searcher gets there first
    (it then waits on the line, and meets the evader head-on). Otherwise (the foot is behind
    the evader, too far for a slower searcher, or the searcher is already on the line) the
    earliest meeting point ``evader + velocity * tau`` with ``|evader + velocity * tau -
    searcher| = speed * tau``; if none exists (a slower searcher that cannot catch up), the
    evader's next position (follow it). A stationary evader is met where it stands.

    All arguments broadcast over leading dimensions; nothing is clipped to the map here.

    :param searcher: ``(..., 2)`` searcher position, cells.
    :param evader: ``(..., 2)`` evader's estimated position now, cells.
    :param velocity: ``(..., 2)`` evader's estimated velocity, cells / step.
    :param speed: ``(...)`` searcher's max speed, cells / step.
    :return: ``(..., 2)`` point to head for.
    """
    s = np.asarray(searcher, dtype=np.float64)
    p = np.asarray(evader, dtype=np.float64)
    v = np.asarray(velocity, dtype=np.float64)
    vs = np.asarray(speed, dtype=np.float64)
    d = p - s
    e2 = (v * v).sum(-1)
    e = np.sqrt(e2)
    moving = e > _EPS
    u = v / np.maximum(e, _EPS)[..., None]
    along = -(d * u).sum(-1)  # how far ahead of the evader the searcher is, along its path
    foot = p + along[..., None] * u
    perp = np.sqrt(((s - foot) ** 2).sum(-1))
    # perp / vs <= along / e without dividing: the searcher reaches the line first
    use_foot = moving & (along > 0) & (perp * e <= along * vs) & (perp > vs)

    # earliest tau > 0 with (e^2 - vs^2) tau^2 + 2 (d . v) tau + |d|^2 = 0
    a = e2 - vs * vs
    b = 2.0 * (d * v).sum(-1)
    c = (d * d).sum(-1)
    with np.errstate(divide="ignore", invalid="ignore"):
        disc = b * b - 4.0 * a * c
        root = np.sqrt(np.maximum(disc, 0.0))
        r1 = (-b - root) / (2.0 * a)
        r2 = (-b + root) / (2.0 * a)
        linear = -c / b  # equal speeds: a = 0
    tau = np.minimum(np.where(r1 > 0, r1, np.inf), np.where(r2 > 0, r2, np.inf))
    tau = np.where(disc >= 0, tau, np.inf)
    tau = np.where(np.abs(a) < _EPS, np.where(linear > 0, linear, np.inf), tau)
    found = np.isfinite(tau)
    # met at p + v tau; without a meeting point, follow: the evader's next position
    out = p + v * np.where(found, tau, 1.0)[..., None]
    out = np.where(use_foot[..., None], foot, out)
    return np.where(moving[..., None], out, np.broadcast_to(p, out.shape))


def spiral_vertices(n_legs: int) -> np.ndarray:
    """``(n_legs + 1, 2)`` corners of a square spiral with unit spacing, from its centre.

    Leg ``i`` runs east, north, west, south in turn, ``i // 2 + 1`` long, so the legs grow
    and neighbouring turns are one spacing apart.
    """
    dirs = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    legs = dirs[np.arange(n_legs) % 4] * (np.arange(n_legs) // 2 + 1)[:, None]
    return np.concatenate([np.zeros((1, 2)), np.cumsum(legs, axis=0)])


class HeuristicTeam(ScriptedTeam):
    """The paper's heuristic: pointwise, intercept, spiral and random spiral.

    :param config: the env's configuration.
    :param seed: seed of the team's generators (one per env copy).
    :param track_steps: steps without a detection before trackers spiral around the estimate.
    :param search_steps: length of a spiral (around the estimate, or at a random location).
    :param extrapolation_cap: steps over which a detection is extrapolated at most.
    :param first_timeout: steps after which the first detected point is too old to go to.
    :param party_spacing: spiral spacing of a search party, cells.
    :param helicopter_spacing: spiral spacing of a helicopter, cells.
    :param start_spread: std of the random start locations around the line from the evader's
        start to the map centre, cells.
    """

    name = "heuristic"
    n_legs = 400

    def __init__(
        self,
        config: FugitiveConfig,
        seed: int | None = None,
        track_steps: int = 8,
        search_steps: int = 120,
        extrapolation_cap: int = 30,
        first_timeout: int = 30,
        party_spacing: float = 60.0,
        helicopter_spacing: float = 100.0,
        start_spread: float = 200.0,
    ) -> None:
        super().__init__(config, seed)
        self.track_steps = track_steps
        self.search_steps = search_steps
        self.extrapolation_cap = extrapolation_cap
        self.first_timeout = first_timeout
        self.start_spread = start_spread
        self.spacing = np.where(self.is_helicopter, helicopter_spacing, party_spacing)
        # each agent turns its spiral by its own angle, so spirals around a shared centre
        # fan out instead of retracing each other
        angle = 2.0 * np.pi * np.arange(self.n_agents) / self.n_agents
        self._cos, self._sin = np.cos(angle), np.sin(angle)
        self._vertices = spiral_vertices(self.n_legs)

    # -- memory --------------------------------------------------------------------------
    def _allocate_state(self, n_copies: int) -> None:
        n = self.n_agents
        self.seen_time = np.full(n_copies, -1.0)  # time of the last record processed
        self.n_detections = np.zeros(n_copies, dtype=np.int64)  # detections at t > 0
        self.first_point = np.zeros((n_copies, 2))
        self.mode = np.zeros((n_copies, n), dtype=np.int64)
        self.centre = np.zeros((n_copies, n, 2))  # random-spiral centre
        self.vertex = np.zeros((n_copies, n), dtype=np.int64)  # spiral corner heading for
        self.spiral_start = np.zeros((n_copies, n))
        self.previous_position = np.full((n_copies, n, 2), np.nan)
        self.stuck = np.zeros((n_copies, n), dtype=np.int64)
        self.target = np.zeros((n_copies, n, 2))  # last target (for inspection)
        self._needs_centre = np.zeros(n_copies, dtype=bool)

    def _reset_state(self, copies: np.ndarray) -> None:
        self.seen_time[copies] = -1.0
        self.n_detections[copies] = 0
        self.mode[copies] = MODE_RANDOM
        self.vertex[copies] = 0
        self.spiral_start[copies] = 0.0
        self.previous_position[copies] = np.nan
        self.stuck[copies] = 0
        self._needs_centre[copies] = True  # drawn on the first step (needs the evader start)

    # -- policy --------------------------------------------------------------------------
    def _act(self, obs: TeamObservation, ids: np.ndarray, speed: np.ndarray) -> np.ndarray:
        t, pos = obs.t, obs.position
        n = self.n_agents
        for c in np.flatnonzero(self._needs_centre):
            self._new_random_spiral(c, np.ones(n, dtype=bool), t[c], obs.evader_start[c], biased=True)
            self._needs_centre[c] = False

        # new team detections (the record's time changed); t = 0 is the start camera
        last_t = record_time(obs.last)
        new = obs.has_last & (last_t > self.seen_time + 0.5)
        self.seen_time = np.where(new, last_t, self.seen_time)
        real = new & (last_t > 0.5)
        self.n_detections += real
        first = real & (self.n_detections == 1)
        later = real & (self.n_detections > 1)
        self.mode[first] = MODE_FIRST
        self.first_point[first] = record_position(obs.last)[first]
        self.mode[later] = MODE_TRACK

        velocity = self.velocity_estimate(obs)
        age = obs.age
        p = record_position(obs.last)
        # the evader now and at the next step (when the team's move is judged), extrapolated
        # at constant velocity over at most extrapolation_cap steps
        horizon = np.minimum(np.where(np.isfinite(age), age, 0.0), self.extrapolation_cap)
        horizon = np.maximum(np.stack([horizon, horizon + 1.0]), 0.0)
        horizon = np.minimum(horizon, self.extrapolation_cap)
        st = self.steering
        est = st.reachable((p[None] + velocity[None] * horizon[..., None]).reshape(-1, 2))
        est_now, est_next = est.reshape(2, -1, 2)

        # switches: first point reached or stale -> search; lost track -> search;
        # spiral over -> random spiral
        first_dist = np.sqrt(((self.first_point[:, None] - pos) ** 2).sum(-1))
        done_first = (self.mode == MODE_FIRST) & ((first_dist <= speed) | (age > self.first_timeout)[:, None])
        lost = (self.mode == MODE_TRACK) & (age > self.track_steps)[:, None]
        to_search = done_first | lost
        self.mode[to_search] = MODE_SEARCH
        self.vertex[to_search] = 0
        self.spiral_start[to_search] = t[np.nonzero(to_search)[0]]
        spiralling = (self.mode == MODE_SEARCH) | (self.mode == MODE_RANDOM)
        expired = spiralling & (t[:, None] - self.spiral_start >= self.search_steps)
        expired |= spiralling & (self.vertex >= self.n_legs)
        for c in np.flatnonzero(expired.any(axis=1)):
            self._new_random_spiral(c, expired[c], t[c], obs.evader_start[c], biased=False)

        # targets per mode
        target = np.empty_like(pos)
        spiralling = (self.mode == MODE_SEARCH) | (self.mode == MODE_RANDOM)
        if spiralling.any():
            centre = np.where((self.mode == MODE_SEARCH)[..., None], est_now[:, None], self.centre)
            spiral = self._spiral_target(centre, ids)
            reached = spiralling & (((spiral - pos) ** 2).sum(-1) <= speed * speed)
            if reached.any():  # corner reached: head for the next one in the same step
                self.vertex += reached
                spiral = self._spiral_target(centre, ids)
            target[spiralling] = spiral[spiralling]
        fm = self.mode == MODE_FIRST
        if fm.any():
            target[fm] = self.first_point[np.nonzero(fm)[0]]
        tm = self.mode == MODE_TRACK
        if tm.any():
            rows, cols = np.nonzero(tm)
            s_pos, s_speed, nxt = pos[rows, cols], speed[rows, cols], est_next[rows]
            close = ((nxt - s_pos) ** 2).sum(-1) <= s_speed * s_speed
            meet = st.reachable(intercept_point(s_pos, est_now[rows], velocity[rows], s_speed))
            target[rows, cols] = np.where(close[:, None], nxt, meet)
        self.target = target

        flat_pos = pos.reshape(-1, 2)
        way = st.waypoint(flat_pos, target.reshape(-1, 2)).reshape(pos.shape)
        actions = steer(pos, way, speed)
        return self._unstick(obs, ids, way, actions)

    def velocity_estimate(self, obs: TeamObservation) -> np.ndarray:
        """``(C, 2)`` the evader's velocity: the latest record's, else the difference of the
        last two records (when the record holds no motion), capped at the evader's speed.

        :param obs: the decoded observations.
        """
        v = record_velocity(obs.last).copy()
        dt = record_time(obs.last) - record_time(obs.previous)
        still = (np.abs(v).sum(-1) < _EPS) & obs.has_previous & (dt > 0.5)
        if still.any():
            moved = record_position(obs.last)[still] - record_position(obs.previous)[still]
            v[still] = moved / dt[still, None]
        direction, norm = unit(v)
        return direction * np.minimum(norm, self.config.evader_max_speed)[:, None]

    def _spiral_target(self, centre: np.ndarray, ids: np.ndarray) -> np.ndarray:
        k = np.minimum(self.vertex, self.n_legs)
        vx, vy = self._vertices[k, 0], self._vertices[k, 1]  # (C, N) each
        cos, sin, spacing = self._cos[ids], self._sin[ids], self.spacing[ids]
        offset = np.stack([cos * vx - sin * vy, sin * vx + cos * vy], -1) * spacing[..., None]
        return self.steering.reachable((centre + offset).reshape(-1, 2)).reshape(centre.shape)

    def _new_random_spiral(
        self, c: int, agents: np.ndarray, t: float, evader_start: np.ndarray, biased: bool
    ) -> None:
        """Send ``agents`` (mask) of copy ``c`` to spiral at fresh random locations."""
        rng = self.rngs[c]
        k = int(agents.sum())
        size = self.config.map_size
        if biased:  # between the evader's start and the map centre, where it must pass
            frac = rng.random(k)[:, None]
            mid = np.full(2, size / 2.0)
            centre = evader_start + frac * (mid - evader_start) + rng.normal(0.0, self.start_spread, (k, 2))
        else:
            centre = rng.random((k, 2)) * (size - 1)
        self.centre[c, agents] = self.steering.reachable(centre)
        self.mode[c, agents] = MODE_RANDOM
        self.vertex[c, agents] = 0
        self.spiral_start[c, agents] = t

    def _unstick(
        self, obs: TeamObservation, ids: np.ndarray, way: np.ndarray, actions: np.ndarray
    ) -> np.ndarray:
        """A searcher that has not moved for 3 steps although it wants to skips its spiral
        corner, or (tracking) takes one random sidestep."""
        pos = obs.position
        moved = np.sqrt(((pos - self.previous_position) ** 2).sum(-1))
        wants = np.sqrt(((way - pos) ** 2).sum(-1)) > 1.0
        idle = (moved < 0.5) & wants & ~self.grounded(obs.t, ids)  # nan (first step) -> False
        self.stuck = np.where(idle, self.stuck + 1, 0)
        self.previous_position = pos.copy()
        stuck = self.stuck >= 3
        if stuck.any():
            spiralling = (self.mode == MODE_SEARCH) | (self.mode == MODE_RANDOM)
            self.vertex += stuck & spiralling
            for c, a in zip(*np.nonzero(stuck & ~spiralling), strict=True):
                angle = 2.0 * np.pi * self.rngs[c].random()
                actions[c, a] = (np.cos(angle), np.sin(angle))
            self.stuck[stuck] = 0
        return actions
