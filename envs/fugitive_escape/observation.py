"""The searchers' observation: one named, versioned layout and the builder that fills it.

Every consumer (filters, features extractor, scripted teams, datasets) reads fields by name
through :class:`ObservationLayout`; nothing hard-codes an index.

Layout (version ``OBSERVATION_VERSION``), per searcher, float32, in order:

============================ ======================= =====================================
field                        size                    meaning (normalisation)
============================ ======================= =====================================
``time``                     1                       t / max_timesteps, in [0, 1]
``own_position``             2                       (x, y) / map_size, in [0, 1)
``identity``                 n_searchers             one-hot of the searcher (tells its type)
``known_hideouts``           2 * n_known_hideouts    (hideout - own position) / map_size
``other_searchers``          2 * (n_searchers - 1)   (other - own position) / map_size, in
                                                     ``possible_agents`` order without self
``detected_now``             1                       1 if *this* searcher detects the evader
``evader_start``             2                       (x0, y0) / map_size
``last_detection``           5                       (t, x, y, vx, vy) of the team's latest
                                                     detection (anyone, cameras included)
``previous_detection``       5                       the detection before it
``time_since_detection``     1                       (t - t_last) / max_timesteps
============================ ======================= =====================================

The first six fields are the *base* observation, the last four the *detection fields*.
A detection record is (t / max_timesteps, x / map_size, y / map_size, vx / v_scale,
vy / v_scale) with ``v_scale`` = the evader's max speed. A record that does not exist yet
(before the second detection) has ``t = MISSING_TIME`` (-1) and zeros elsewhere. Turn a
normalised record back into cells and steps with :meth:`ObservationLayout.denormalise_detection`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

OBSERVATION_VERSION = "fugitive-escape-obs-1"
MISSING_TIME = -1.0
DETECTION_RECORD = ("t", "x", "y", "vx", "vy")
BASE_FIELDS = ("time", "own_position", "identity", "known_hideouts", "other_searchers", "detected_now")
DETECTION_FIELDS = ("evader_start", "last_detection", "previous_detection", "time_since_detection")


@dataclass(frozen=True)
class Field:
    """One named field: where it lives in the vector and its bounds."""

    name: str
    start: int
    size: int
    low: float
    high: float

    @property
    def slice(self) -> slice:
        return slice(self.start, self.start + self.size)


class ObservationLayout:
    """Where each field of a searcher's observation lives, and how it is scaled.

    :param n_searchers: number of learning searchers.
    :param n_known_hideouts: known hideouts per episode.
    :param map_size: cells per map side (position scale).
    :param max_timesteps: episode limit (time scale).
    :param velocity_scale: evader max speed (velocity scale).
    """

    version = OBSERVATION_VERSION

    def __init__(
        self,
        n_searchers: int,
        n_known_hideouts: int,
        map_size: int,
        max_timesteps: int,
        velocity_scale: float,
    ) -> None:
        self.n_searchers = n_searchers
        self.n_known_hideouts = n_known_hideouts
        self.map_size = map_size
        self.max_timesteps = max_timesteps
        self.velocity_scale = velocity_scale
        specs = (
            ("time", 1, 0.0, 1.0),
            ("own_position", 2, 0.0, 1.0),
            ("identity", n_searchers, 0.0, 1.0),
            ("known_hideouts", 2 * n_known_hideouts, -1.0, 1.0),
            ("other_searchers", 2 * (n_searchers - 1), -1.0, 1.0),
            ("detected_now", 1, 0.0, 1.0),
            ("evader_start", 2, 0.0, 1.0),
            ("last_detection", 5, -1.0, 1.0),
            ("previous_detection", 5, -1.0, 1.0),
            ("time_since_detection", 1, 0.0, 1.0),
        )
        self.fields: dict[str, Field] = {}
        start = 0
        for name, size, low, high in specs:
            self.fields[name] = Field(name, start, size, low, high)
            start += size
        self.size = start
        self.base_size = self.fields[DETECTION_FIELDS[0]].start
        self.low = np.empty(self.size, dtype=np.float32)
        self.high = np.empty(self.size, dtype=np.float32)
        for f in self.fields.values():
            self.low[f.slice], self.high[f.slice] = f.low, f.high

    @classmethod
    def for_config(cls, config) -> ObservationLayout:
        """The layout of the env built from ``config`` (a :class:`FugitiveConfig`)."""
        return cls(
            config.n_searchers,
            config.n_known_hideouts,
            config.map_size,
            config.max_timesteps,
            config.evader_max_speed,
        )

    def __getitem__(self, name: str) -> slice:
        """The slice of field ``name`` (``obs[..., layout["own_position"]]``)."""
        try:
            return self.fields[name].slice
        except KeyError:
            raise KeyError(f"no observation field {name!r}; fields: {', '.join(self.fields)}") from None

    def get(self, obs: np.ndarray, name: str) -> np.ndarray:
        """Field ``name`` of one observation or a batch (last axis is the layout)."""
        return obs[..., self[name]]

    @property
    def base_slice(self) -> slice:
        """The base observation (everything but the detection fields)."""
        return slice(0, self.base_size)

    @property
    def detection_slice(self) -> slice:
        """The detection fields (start, last two detections, time since)."""
        return slice(self.base_size, self.size)

    def record_slice(self, record: str, part: str) -> slice:
        """Slice of one part (``t, x, y, vx, vy``) of a detection record field."""
        base = self.fields[record].start
        i = DETECTION_RECORD.index(part)
        return slice(base + i, base + i + 1)

    def denormalise_detection(self, record: np.ndarray) -> np.ndarray:
        """A ``(..., 5)`` normalised record back to (t steps, x, y cells, vx, vy cells/step)."""
        scale = np.array(
            [self.max_timesteps, self.map_size, self.map_size, self.velocity_scale, self.velocity_scale]
        )
        return np.asarray(record, dtype=np.float64) * scale

    def to_dict(self) -> dict:
        """Everything that makes two layouts compatible (stored in datasets and checkpoints)."""
        return {
            "version": self.version,
            "n_searchers": self.n_searchers,
            "n_known_hideouts": self.n_known_hideouts,
            "map_size": self.map_size,
            "max_timesteps": self.max_timesteps,
            "velocity_scale": float(self.velocity_scale),
            "fields": {name: [f.start, f.size] for name, f in self.fields.items()},
        }

    @classmethod
    def from_dict(cls, data: dict) -> ObservationLayout:
        """Rebuild a layout saved with :meth:`to_dict`; refuses another layout version."""
        if data.get("version") != OBSERVATION_VERSION:
            raise ValueError(
                f"observation layout version {data.get('version')!r} is not the current "
                f"{OBSERVATION_VERSION!r}"
            )
        return cls(
            data["n_searchers"],
            data["n_known_hideouts"],
            data["map_size"],
            data["max_timesteps"],
            data["velocity_scale"],
        )

    def __eq__(self, other: object) -> bool:
        return isinstance(other, ObservationLayout) and self.to_dict() == other.to_dict()

    def __hash__(self) -> int:
        return hash(str(sorted(self.to_dict().items())))

    def __repr__(self) -> str:
        parts = ", ".join(f"{n}[{f.start}:{f.start + f.size}]" for n, f in self.fields.items())
        return f"ObservationLayout({self.version}: {parts})"


class ObservationBuilder:
    """Fills the ``(n_searchers, size)`` observation array from the env state.

    :param layout: the layout to fill.
    """

    def __init__(self, layout: ObservationLayout) -> None:
        self.layout = layout
        n = layout.n_searchers
        self._identity = np.eye(n, dtype=np.float32)
        # others[i] = indices of every searcher but i, in order
        self._others = np.array([[j for j in range(n) if j != i] for i in range(n)], dtype=np.int64)
        self._s = {name: f.slice for name, f in layout.fields.items()}

    def build(
        self,
        t: int,
        positions: np.ndarray,
        known_hideouts: np.ndarray,
        detected_now: np.ndarray,
        detection_fields: np.ndarray,
    ) -> np.ndarray:
        """One observation row per searcher.

        :param t: current step.
        :param positions: ``(n, 2)`` searcher positions in cells.
        :param known_hideouts: ``(n_known, 2)`` known hideouts in cells.
        :param detected_now: ``(n,)`` whether each searcher detects the evader now.
        :param detection_fields: the shared, already normalised detection fields
            (``layout.detection_slice`` of every row).
        """
        lay, s = self.layout, self._s
        n = lay.n_searchers
        inv = 1.0 / lay.map_size
        obs = np.empty((n, lay.size), dtype=np.float32)
        obs[:, s["time"]] = t / lay.max_timesteps
        obs[:, s["own_position"]] = positions * inv
        obs[:, s["identity"]] = self._identity
        if lay.n_known_hideouts:
            rel = (known_hideouts[None, :, :] - positions[:, None, :]) * inv
            obs[:, s["known_hideouts"]] = rel.reshape(n, -1)
        if n > 1:
            rel = (positions[self._others] - positions[:, None, :]) * inv
            obs[:, s["other_searchers"]] = rel.reshape(n, -1)
        obs[:, s["detected_now"]] = detected_now[:, None]
        obs[:, lay.detection_slice] = detection_fields
        return obs

    def detection_fields(
        self,
        t: int,
        evader_start: np.ndarray,
        last: np.ndarray | None,
        previous: np.ndarray | None,
    ) -> np.ndarray:
        """The normalised detection fields from raw records (t, x, y, vx, vy in cells/steps).

        :param t: current step.
        :param evader_start: ``(2,)`` start location in cells.
        :param last: the latest team detection, or ``None``.
        :param previous: the detection before it, or ``None``.
        """
        lay = self.layout
        scale = np.array(
            [lay.max_timesteps, lay.map_size, lay.map_size, lay.velocity_scale, lay.velocity_scale]
        )
        out = np.zeros(lay.size - lay.base_size, dtype=np.float32)
        b = lay.base_size
        out[lay["evader_start"].start - b : lay["evader_start"].stop - b] = evader_start / lay.map_size
        for name, rec in (("last_detection", last), ("previous_detection", previous)):
            sl = lay[name]
            if rec is None:
                out[sl.start - b] = MISSING_TIME
            else:
                out[sl.start - b : sl.stop - b] = np.clip(rec / scale, -1.0, 1.0)
        self.update_time_since(out, t, last)
        return out

    def update_time_since(self, fields: np.ndarray, t: int, last: np.ndarray | None) -> None:
        """Refresh only ``time_since_detection`` in detection fields built earlier (in place)."""
        lay = self.layout
        dt = (t - last[0]) if last is not None else t
        fields[lay["time_since_detection"].start - lay.base_size] = min(dt / lay.max_timesteps, 1.0)
