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

**Several evaders** (``n_evaders > 1``): step 2 runs for every evader still in the game, in
evader order, then step 3 for each of them; each evader perceives the searchers, decides and
is detected as the single evader is (its own goal, modes, tracked histories and "seen by
all types"; the planner's cost-to-go fields are shared, being the map's). Random draws:
``n_evaders=1`` draws the same numbers in the same order as before evaders could be several
(its code path is unchanged). With several, the reset makes every draw of the one-evader
reset first (evader 0 gets what the single evader would), then evader 1, 2, ... draw their
unknown hideouts (the known ones are the episode's, shared) and starts (in the spawn
square, at least ``evader_start_spacing`` from the earlier starts while the square allows;
or ``evader_starts``); with ``camera_at_evader_start`` every start gets a camera. Each step
then draws one ``(n_evaders, n)`` block for the evaders' perception and one
``(n_evaders, searchers + cameras)`` block for the team's detection, whole blocks whoever is
still in the game, so one evader's leaving does not shift the others' numbers. An evader
within ``hideout_radius`` of one of its hideouts (the known ones and its own unknown ones)
leaves the game at the end of that step: it no longer moves and is no longer detected; the
episode terminates when every evader has left. A searcher's reward is ``detection_reward``
times the evaders it detects minus ``distance_penalty`` times its distance to the nearest
evader in the game this step, over map_size.
"""

from __future__ import annotations

import math

import numpy as np

from fugitive_escape.cameras import camera_net, place_cameras
from fugitive_escape.config import FugitiveConfig
from fugitive_escape.detection import certain_range, detect, detection_probability
from fugitive_escape.evader import Evader
from fugitive_escape.metrics import EpisodeMetrics, MultiEvaderMetrics
from fugitive_escape.observation import ObservationBuilder, ObservationLayout, detection_record
from fugitive_escape.planner import get_planner, hideout_candidates
from fugitive_escape.terrain import get_terrain

#: drawn starts of several evaders keep ``evader_start_spacing`` for this many tries
_SPACING_TRIES = 100
# no searcher positions (what an evader that sees no one is handed); never written to
_NOBODY = np.empty((0, 2))
_NOBODY.flags.writeable = False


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
        self.n_evaders = c.n_evaders
        #: every evader, in index order; ``evader`` is the first (the only one by default)
        self.evaders = [Evader(config, self.terrain, self.planner) for _ in range(c.n_evaders)]
        self.evader = self.evaders[0]
        for p in c.evader_starts:
            if self.terrain.is_mountain(*p):
                raise ValueError(f"evader_starts: point {p!r} is inside a mountain")

    def __getstate__(self) -> dict:
        # The map and planner fields (~40 MB) are rebuilt from the config, not pickled.
        state = self.__dict__.copy()
        del state["terrain"], state["planner"]
        return state

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self.terrain = get_terrain(self.config)
        self.planner = get_planner(self.config, self.terrain)
        for ev in self.evaders:
            ev.terrain, ev.planner = self.terrain, self.planner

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
        if c.evader_starts:  # drawn all the same: the rest of the episode is the seed's
            start = np.array(c.evader_starts[0], dtype=np.float64)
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
        self.evader_starts = start[None]
        self.evader_unknown_targets = [self.unknown_targets]
        #: ``(n_evaders, n_known + n_unknown, 2)`` the hideouts each evader knows (and leaves at)
        self.evader_hideouts = self.hideouts[None]
        if self.n_evaders > 1:
            self._reset_other_evaders(rng)
        self.in_game = np.ones(self.n_evaders, dtype=bool)
        self.reached = np.zeros(self.n_evaders, dtype=bool)
        cam_cells = self.cameras.astype(np.int64)
        m = len(self.cameras)
        self._detector_xy = np.concatenate([np.zeros((self.n, 2)), self.cameras])
        self._detector_vis = np.concatenate(
            [np.zeros(self.n), self.terrain.visibility[cam_cells[:, 0], cam_cells[:, 1]]]
        ).astype(np.float64)
        self._detector_k = np.concatenate([self.detection_k, np.full(m, c.camera_detection_k)])
        self._detector_active = np.ones(self.n + m, dtype=bool)
        self.seen_by_all_types = False
        E = self.n_evaders
        #: ``(n_evaders, n)`` which searchers detect each evader now (``searcher_detected``:
        #: the only evader's row; with several evaders, whether a searcher detects any)
        self.detected = np.zeros((E, self.n), dtype=bool)
        self.camera_detections = np.zeros((E, m), dtype=bool)
        self.evader_seen_by_all_types = [False] * E

        self.last_detection: np.ndarray | None = None
        self.previous_detection: np.ndarray | None = None
        #: each evader's latest and previous team detection (raw records, or ``None``)
        self.last_detections: list[np.ndarray | None] = [None] * E
        self.previous_detections: list[np.ndarray | None] = [None] * E
        self._fields: np.ndarray | None = None
        self._fields_for: np.ndarray | None = None
        self._block_for: list[np.ndarray | None] = [None] * E
        self.metrics = EpisodeMetrics() if E == 1 else MultiEvaderMetrics(E)
        self.rewards = np.zeros(self.n)
        self.terminated = self.truncated = False
        if E == 1:
            self._team_detect()
        else:
            self.evader_xy = self.evader_starts.copy()
            self._team_detect_all(self.evader_xy, [True] * E)

    def _reset_other_evaders(self, rng: np.random.Generator) -> None:
        """Evaders 1, 2, ...: their unknown hideouts and starts (drawn from ``rng`` after
        every draw of the one-evader reset), and a camera at each start."""
        c = self.config
        starts = [self.evader_start]
        for e in range(1, self.n_evaders):
            unknown = np.sort(
                self.n_known_candidates
                + rng.choice(len(c.unknown_hideout_candidates), size=c.n_unknown_hideouts, replace=False)
            )
            if c.evader_starts:
                start = np.array(c.evader_starts[e], dtype=np.float64)
            else:
                start = self._draw_start(rng, np.array(starts))
            self.evaders[e].reset(start, self.known_targets, unknown)
            self.evader_unknown_targets.append(unknown)
            starts.append(start)
        self.evader_starts = np.array(starts)
        self.evader_hideouts = np.stack(
            [np.concatenate([self.known_hideouts, self.candidates[u]]) for u in self.evader_unknown_targets]
        )
        self._hideout_xy = self.evader_hideouts.astype(np.float64).tolist()
        every = np.unique(np.concatenate(self.evader_unknown_targets))
        self.unknown_hideouts = self.candidates[every]  # every evader's (what a frame draws)
        if c.camera_at_evader_start:  # beside the first evader's start camera, unknown to them
            at = len(camera_net(c)) + (len(self.known_hideouts) if c.camera_at_known_hideouts else 0) + 1
            self.cameras = np.insert(self.cameras, at, self.evader_starts[1:], axis=0)
            self.camera_known_to_evader = np.insert(
                self.camera_known_to_evader, at, [False] * (self.n_evaders - 1)
            )

    def _draw_start(self, g: np.random.Generator, taken: np.ndarray) -> np.ndarray:
        """A start in the spawn square off the mountains, ``evader_start_spacing`` from the
        ``taken`` ones (for the first ``_SPACING_TRIES`` tries)."""
        c = self.config
        tries = 0
        while True:
            tries += 1
            p = g.integers(c.evader_spawn_low, c.map_size, size=2).astype(np.float64)
            if self.terrain.is_mountain(*p):
                continue
            if tries <= _SPACING_TRIES and np.hypot(*(taken - p).T).min() < c.evader_start_spacing:
                continue
            return p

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
        if self.n_evaders > 1:
            self._step_evaders()
            return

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

    def _step_evaders(self) -> None:
        """The rest of :meth:`step` with several evaders (see the module docstring)."""
        # (vectorised over the evaders, with few numpy calls: this runs thousands of times
        # a second, on arrays of a few numbers)
        c, n = self.config, self.n
        heli, evaders = self.is_helicopter, self.evaders
        in_game = self.in_game.copy()  # this step's: who moves, is detected, counts
        playing = in_game.tolist()
        # every evader perceives the searchers at once: one (n_evaders, n) block of draws
        speeds = np.sqrt((self.velocities**2).sum(axis=1))
        xy = np.array([ev.position for ev in evaders])
        vis = np.array([self.terrain.visibility_at(x, y) for x, y in xy.tolist()])
        r100 = certain_range(c.detection_factor, vis[:, None], self.detection_k, speeds)
        d = np.sqrt(((self.positions[None, :, :] - xy[:, None, :]) ** 2).sum(axis=2))
        sees = self.rng.random(d.shape) < detection_probability(d, r100)
        sees_any = sees.any(axis=1).tolist()
        for e, ev in enumerate(evaders):
            if not playing[e]:
                continue
            if sees_any[e]:
                s = sees[e]
                ev.step(self.positions[s & heli], self.positions[s & ~heli], self.evader_seen_by_all_types[e])
            else:  # mostly: it sees no one
                ev.step(_NOBODY, _NOBODY, self.evader_seen_by_all_types[e])
        self.t += 1
        xy = np.array([ev.position for ev in evaders])
        self.evader_xy = xy
        d = self._team_detect_all(xy, playing)[:, :n] / c.map_size  # the searchers' distances to each evader

        detected = self.detected
        nearest = d.min(axis=0) if all(playing) else d[in_game].min(axis=0)
        self.rewards = c.detection_reward * detected.sum(axis=0) - c.distance_penalty * nearest
        self.metrics.update(
            playing, detected.any(axis=1).tolist(), d.min(axis=1).tolist(), float(self.rewards.sum())
        )
        radius = c.hideout_radius
        for e, (x, y) in enumerate(xy.tolist()):  # the one-evader rule, in Python floats
            if playing[e] and any(
                math.sqrt((hx - x) ** 2 + (hy - y) ** 2) <= radius for hx, hy in self._hideout_xy[e]
            ):
                self.reached[e] = True  # it leaves the game
                self.in_game[e] = False
        self.terminated = not self.in_game.any()
        self.truncated = not self.terminated and self.t >= c.max_timesteps

    def _team_detect_all(self, xy: np.ndarray, playing: list[bool]) -> np.ndarray:
        """Step 3 for every evader at once (several evaders): one ``(n_evaders, detectors)``
        block of draws, whoever is still in the game.

        :param xy: ``(n_evaders, 2)`` the evaders' positions.
        :param playing: which evaders are in the game.
        :return: ``(n_evaders, detectors)`` the distances from each evader to each detector.
        """
        c, n = self.config, self.n
        det_xy = self._detector_xy
        det_xy[:n] = self.positions
        cells = self.positions.astype(np.int64)
        self._detector_vis[:n] = self.terrain.visibility[cells[:, 0], cells[:, 1]]
        active = self._detector_active
        active[:n] = ~self.grounded()
        evaders = self.evaders
        ev_speed = np.array([[ev.speed] for ev in evaders])
        r100 = certain_range(c.detection_factor, self._detector_vis, self._detector_k, ev_speed)
        d = np.sqrt(((det_xy[None, :, :] - xy[:, None, :]) ** 2).sum(axis=2))
        seen = self.rng.random(d.shape) < detection_probability(d, r100)
        seen &= active
        if not all(playing):
            seen &= np.array(playing)[:, None]  # who left is not seen
        self.detected, self.camera_detections = det, cam = seen[:, :n], seen[:, n:]
        seen_any = seen.any(axis=1)
        if seen_any.any():
            heli = self.is_helicopter
            all_types = (det & heli).any(axis=1) & (det & ~heli).any(axis=1)
            all_types &= (cam & self.camera_known_to_evader).any(axis=1)
            self.evader_seen_by_all_types = all_types.tolist()
            for e in np.flatnonzero(seen_any).tolist():
                ev = evaders[e]
                record = detection_record(self.t, ev.position, ev.velocity)
                self.previous_detections[e], self.last_detections[e] = self.last_detections[e], record
            self.searcher_detected = det.any(axis=0)
            self.camera_detected = cam.any(axis=0)
        else:
            self.evader_seen_by_all_types = [False] * self.n_evaders
            self.searcher_detected = np.zeros(n, dtype=bool)
            self.camera_detected = np.zeros(seen.shape[1] - n, dtype=bool)
        # evader 0's, as with one evader
        self.seen_by_all_types = self.evader_seen_by_all_types[0]
        self.last_detection, self.previous_detection = self.last_detections[0], self.previous_detections[0]
        return d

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
        self.detected[0], self.camera_detections[0] = self.searcher_detected, self.camera_detected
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
            self.last_detections[0], self.previous_detections[0] = record, self.previous_detection

    # -- what the team sees --------------------------------------------------------------
    def observations(self) -> np.ndarray:
        """``(n, layout.size)`` float32 observations, one row per searcher."""
        if self.n_evaders > 1:
            return self._observations_multi()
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

    def _observations_multi(self) -> np.ndarray:
        lay = self.layout
        k = lay.evader_block_size
        if self.t == 0 or self._fields is None:  # a new episode: every block from scratch
            self._fields = np.zeros(lay.size - lay.base_size, dtype=np.float32)
            self._block_for = [False] * self.n_evaders  # never a record (nor None)
            self._time_since_at = lay.detection_field("time_since_detection").start
        fields, t, horizon = self._fields, self.t, lay.max_timesteps
        for e in range(self.n_evaders):
            last = self.last_detections[e]
            if self._block_for[e] is not last:
                fields[e * k : (e + 1) * k] = self.builder.detection_fields(
                    t, self.evader_starts[e], last, self.previous_detections[e]
                )
                self._block_for[e] = last
            else:  # only the time since the last detection changed
                dt = t - last[0] if last is not None else t
                fields[e * k + self._time_since_at] = min(dt / horizon, 1.0)
        return self.builder.build(t, self.positions, self.known_hideouts, self.detected.T, fields)

    def reached_hideout(self) -> bool | np.ndarray:
        """Whether the evader is at a hideout (the episode terminated); with several
        evaders ``(n_evaders,)``, which of them reached one."""
        return self.terminated if self.n_evaders == 1 else self.reached.copy()
