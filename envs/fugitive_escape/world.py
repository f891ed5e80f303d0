"""The game logic of one Fugitive Escape episode, free of any multi-agent API.

State lives in small numpy arrays; one :meth:`World.step` is constant time (no path search,
see :mod:`fugitive_escape.planner`). Order of events within a step:

1. searchers move (a grounded helicopter stays put);
2. the evader perceives the searchers at their new positions, decides and moves;
3. the team (cameras and active searchers) tries to detect the evader at its new position,
   with the evader's speed of this step;
4. the team's detection memory, rewards, metrics and the clock advance.

Random draws come from the generator handed to :meth:`World.reset`, in a fixed order and a
fixed count per step, so an episode is a function of its seed and the actions.
"""

from __future__ import annotations

import numpy as np

from fugitive_escape.cameras import place_cameras
from fugitive_escape.config import FugitiveConfig
from fugitive_escape.detection import certain_range, detect
from fugitive_escape.evader import Evader
from fugitive_escape.metrics import EpisodeMetrics
from fugitive_escape.observation import ObservationBuilder, ObservationLayout, detection_record
from fugitive_escape.planner import get_planner, hideout_candidates
from fugitive_escape.terrain import get_terrain


def helicopters_grounded(config: FugitiveConfig, t: int | np.ndarray) -> bool | np.ndarray:
    """Whether the battery schedule grounds the helicopters at step ``t`` (any shape).

    Every helicopter flies ``helicopter_flight_steps`` steps from t = 0, then recharges on
    the ground (no motion, no detection) for ``helicopter_recharge_steps``, and so on. The
    schedule is published: the scripted teams read it too.

    :param config: the domain figures.
    :param t: the step, or an array of steps.
    """
    cycle = config.helicopter_flight_steps + config.helicopter_recharge_steps
    return (t % cycle) >= config.helicopter_flight_steps


class World:
    """Everything that changes during an episode, and the rules that change it.

    :param config: the domain figures.
    """

    def __init__(self, config: FugitiveConfig) -> None:
        self.config = c = config
        self.terrain = get_terrain(config)
        self.planner = get_planner(config, self.terrain)
        self.candidates = hideout_candidates(config)
        self.n_known_candidates = len(config.known_hideout_candidates)
        self.n = c.n_searchers
        self.is_helicopter = np.array([False] * c.n_search_parties + [True] * c.n_helicopters)
        self.max_speed = np.where(self.is_helicopter, c.helicopter_speed, c.search_party_speed)
        self.detection_k = np.where(self.is_helicopter, c.helicopter_detection_k, c.search_party_detection_k)
        self.layout = ObservationLayout.for_config(config)
        self.builder = ObservationBuilder(self.layout)
        self.evader = Evader(config, self.terrain, self.planner)

    def __getstate__(self) -> dict:
        # The map and planner fields (~40 MB) are rebuilt from the config, not pickled.
        state = self.__dict__.copy()
        del state["terrain"], state["planner"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.terrain = get_terrain(self.config)
        self.planner = get_planner(self.config, self.terrain)
        self.evader.terrain, self.evader.planner = self.terrain, self.planner

    # -- episode start -------------------------------------------------------------------
    def reset(self, rng: np.random.Generator) -> None:
        """Draw a new episode from ``rng``."""
        c = self.config
        self.rng = rng
        self.t = 0
        known = rng.choice(self.n_known_candidates, size=c.n_known_hideouts, replace=False)
        unknown = self.n_known_candidates + rng.choice(
            len(c.unknown_hideout_candidates), size=c.n_unknown_hideouts, replace=False
        )
        self.known_targets, self.unknown_targets = np.sort(known), np.sort(unknown)
        self.known_hideouts = self.candidates[self.known_targets]
        self.unknown_hideouts = self.candidates[self.unknown_targets]
        self.hideouts = np.concatenate([self.known_hideouts, self.unknown_hideouts])

        start = rng.integers(c.evader_spawn_low, c.map_size, size=2).astype(np.float64)
        while self.terrain.is_mountain(*start):
            start = rng.integers(c.evader_spawn_low, c.map_size, size=2).astype(np.float64)
        self.evader_start = start
        self.evader.reset(start, self.known_targets, self.unknown_targets)

        self.positions = np.empty((self.n, 2))
        for i in range(self.n):
            p = rng.integers(0, c.map_size, size=2)
            while self.terrain.mountain[p[0], p[1]]:
                p = rng.integers(0, c.map_size, size=2)
            self.positions[i] = p
        self.velocities = np.zeros((self.n, 2))

        self.cameras, self.camera_known_to_evader = place_cameras(c, self.known_hideouts, start, rng)
        cam_cells = self.cameras.astype(np.int64)
        m = len(self.cameras)
        self._detector_xy = np.concatenate([np.zeros((self.n, 2)), self.cameras])
        self._detector_vis = np.concatenate(
            [np.zeros(self.n), self.terrain.visibility[cam_cells[:, 0], cam_cells[:, 1]]]
        ).astype(np.float64)
        self._detector_k = np.concatenate([self.detection_k, np.full(m, c.camera_detection_k)])
        self._detector_active = np.ones(self.n + m, dtype=bool)
        self.seen_by_all_types = False

        self.last_detection: np.ndarray | None = None
        self.previous_detection: np.ndarray | None = None
        self._fields: np.ndarray | None = None
        self._fields_for: np.ndarray | None = None
        self.metrics = EpisodeMetrics()
        self.rewards = np.zeros(self.n)
        self.terminated = self.truncated = False
        self._team_detect()

    # -- one step ------------------------------------------------------------------------
    def grounded(self) -> np.ndarray:
        """``(n,)`` mask of helicopters grounded for recharging at the current step."""
        return self.is_helicopter & helicopters_grounded(self.config, self.t)

    def step(self, actions: np.ndarray) -> None:
        """Advance one step.

        :param actions: ``(n, 2)`` finite actions, already validated; each component is
            clipped to [-1, 1], a vector longer than 1 is scaled to norm 1, and the
            velocity is ``a * v_max`` of that searcher.
        """
        c = self.config
        a = np.minimum(np.maximum(actions, -1.0), 1.0)
        norm = np.sqrt((a * a).sum(axis=1))
        a = a / np.maximum(norm, 1.0)[:, None]
        grounded = self.grounded()
        vel = a * self.max_speed[:, None]
        vel[grounded] = 0.0
        self._move_searchers(vel)

        # evader perceives the searchers (terrain at its own cell, the searcher's speed)
        ev = self.evader
        speeds = np.sqrt((self.velocities**2).sum(axis=1))
        r100 = certain_range(
            c.detection_factor, self.terrain.visibility_at(*ev.position), self.detection_k, speeds
        )
        sees = detect(self.positions, ev.position, r100, self.rng)
        ev.step(
            self.positions[sees & self.is_helicopter],
            self.positions[sees & ~self.is_helicopter],
            self.seen_by_all_types,
        )
        self.t += 1
        self._team_detect()

        d = np.sqrt(((self.positions - ev.position) ** 2).sum(axis=1)) / c.map_size
        self.rewards = c.detection_reward * self.searcher_detected - c.distance_penalty * d
        self.metrics.update(bool(self.searcher_detected.any()), float(d.min()), float(self.rewards.sum()))
        hd = np.sqrt(((self.hideouts - ev.position) ** 2).sum(axis=1))
        self.terminated = bool((hd <= c.hideout_radius).any())
        self.truncated = not self.terminated and self.t >= c.max_timesteps

    def _move_searchers(self, vel: np.ndarray) -> None:
        limit = self.config.map_size - 1
        old = self.positions
        new = np.minimum(np.maximum(np.rint(old + vel), 0.0), limit)
        blocked = self.terrain.mountain[new[:, 0].astype(np.int64), new[:, 1].astype(np.int64)]
        for i in np.flatnonzero(blocked):  # steer around: slide along one axis, else stay
            slide_x = np.array([new[i, 0], old[i, 1]])
            slide_y = np.array([old[i, 0], new[i, 1]])
            if not self.terrain.is_mountain(*slide_x):
                new[i] = slide_x
            elif not self.terrain.is_mountain(*slide_y):
                new[i] = slide_y
            else:
                new[i] = old[i]
        self.velocities = new - old
        self.positions = new

    def _team_detect(self) -> None:
        # One draw over [searchers; cameras]: the camera rows are fixed for the episode.
        c, ev, n = self.config, self.evader, self.n
        xy = self._detector_xy
        xy[:n] = self.positions
        cells = self.positions.astype(np.int64)
        self._detector_vis[:n] = self.terrain.visibility[cells[:, 0], cells[:, 1]]
        r100 = certain_range(c.detection_factor, self._detector_vis, self._detector_k, ev.speed)
        active = self._detector_active
        active[:n] = ~self.grounded()
        seen = detect(xy, ev.position, r100, self.rng, active)
        self.searcher_detected, self.camera_detected = seen[:n], seen[n:]
        # "seen by helicopter, search party and camera at once" (passive: they detect it),
        # acted upon by the evader on its next move; cameras it knows of only
        det = self.searcher_detected
        self.seen_by_all_types = bool(
            (det & self.is_helicopter).any()
            and (det & ~self.is_helicopter).any()
            and (self.camera_detected & self.camera_known_to_evader).any()
        )
        if seen.any():
            record = detection_record(self.t, ev.position, ev.velocity)
            self.previous_detection, self.last_detection = self.last_detection, record

    # -- what the team sees --------------------------------------------------------------
    def observations(self) -> np.ndarray:
        """``(n, layout.size)`` float32 observations, one row per searcher."""
        # the detection fields change only with a new detection, but for the time since it
        if self._fields_for is not self.last_detection or self._fields is None:
            self._fields = self.builder.detection_fields(
                self.t, self.evader_start, self.last_detection, self.previous_detection
            )
            self._fields_for = self.last_detection
        else:
            self.builder.update_time_since(self._fields, self.t, self.last_detection)
        fields = self._fields
        return self.builder.build(self.t, self.positions, self.known_hideouts, self.searcher_detected, fields)

    def reached_hideout(self) -> bool:
        """Whether the evader is at a hideout (the episode terminated)."""
        return self.terminated
