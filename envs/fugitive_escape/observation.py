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

**Several evaders** (``n_evaders > 1``, version ``OBSERVATION_VERSION_MULTI``,
``fugitive-escape-obs-2``): ``detected_now`` holds ``n_evaders`` numbers (this searcher
detects evader ``e`` now), and the detection fields come once per evader, as consecutive
blocks in evader order, each laid out as version 1's four and named with the evader's
index (``last_detection`` is the *team's* latest detection of that evader):

============================ ======================= =====================================
field                        size                    meaning (normalisation)
============================ ======================= =====================================
``time`` ... ``other_searchers``                     as in version 1
``detected_now``             n_evaders               1 if this searcher detects evader e now
``evader_start_<e>``         2                       evader e's start / map_size
``last_detection_<e>``       5                       the team's latest detection of e
``previous_detection_<e>``   5                       the one before it
``time_since_detection_<e>`` 1                       (t - t_last of e) / max_timesteps
============================ ======================= =====================================

for ``e = 0 .. n_evaders - 1`` (size ``35 + 14 (n_evaders - 1)`` with the default team).
Read them with :meth:`ObservationLayout.evader_field` (``evader_field("last_detection",
e)``), one evader's whole block with :meth:`ObservationLayout.evader_detection_slice`, or
the observation as the one-evader game would show it about evader ``e`` (version 1, so a
filter or a team written for one evader reads it) with
:meth:`ObservationLayout.single_evader_view`:
:meth:`ObservationLayout.detection_field` gives a field's place within any block, so code
written for one evader's detection fields reads each block alike. An evader that has left
the game keeps its last records (its time since detection goes on growing). With one
evader the layout, its version and :meth:`ObservationLayout.to_dict` are version 1's, as
they were before evaders could be several.

Version history: ``fugitive-escape-obs-1``, the one-evader layout (unchanged);
``fugitive-escape-obs-2``, several evaders (the per-evader detection fields above).
A detection record is (t / max_timesteps, x / map_size, y / map_size, vx / v_scale,
vy / v_scale) with ``v_scale`` = the evader's max speed. A record that does not exist yet
(before the second detection) has ``t = MISSING_TIME`` (-1) and zeros elsewhere. Turn a
normalised record back into cells and steps with :meth:`ObservationLayout.denormalise_detection`.

Read a record's parts by name, normalised or not, numpy or torch: :func:`record_time`,
:func:`record_position`, :func:`record_velocity` and :func:`record_exists`; build a raw one
(steps and cells, as the world keeps it) with :func:`detection_record`. One-number fields
read with :meth:`ObservationLayout.scalar`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TypeVar

import numpy as np

ArrayT = TypeVar("ArrayT")  # a numpy array or a torch tensor

#: the layout of one evader (the paper's game)
OBSERVATION_VERSION = "fugitive-escape-obs-1"
#: the layout of several evaders (``n_evaders > 1``): one block of detection fields each
OBSERVATION_VERSION_MULTI = "fugitive-escape-obs-2"
OBSERVATION_VERSIONS = (OBSERVATION_VERSION, OBSERVATION_VERSION_MULTI)
#: the time of a record that does not exist yet (every real record has t >= 0)
MISSING_TIME = -1.0
#: the parts of a detection record, in order
DETECTION_RECORD = ("t", "x", "y", "vx", "vy")
RECORD_SIZE = len(DETECTION_RECORD)
BASE_FIELDS = ("time", "own_position", "identity", "known_hideouts", "other_searchers", "detected_now")
DETECTION_FIELDS = ("evader_start", "last_detection", "previous_detection", "time_since_detection")


def _record_parts(*parts: str) -> slice:
    """The slice of the consecutive ``parts`` of a detection record."""
    start = DETECTION_RECORD.index(parts[0])
    if DETECTION_RECORD[start : start + len(parts)] != parts:
        raise ValueError(f"{parts} are not consecutive parts of a record {DETECTION_RECORD}")
    return slice(start, start + len(parts))


#: where a record's time, position (x, y) and velocity (vx, vy) live in it
RECORD_TIME = _record_parts("t")
RECORD_POSITION = _record_parts("x", "y")
RECORD_VELOCITY = _record_parts("vx", "vy")
# halfway between a missing record's time and the earliest real one (t = 0)
_EXISTS_ABOVE = MISSING_TIME / 2


def record_time(record: ArrayT, keepdims: bool = False) -> ArrayT:
    """The time of ``(..., 5)`` records (numpy or torch): ``(...)``, or ``(..., 1)`` with
    ``keepdims``."""
    return record[..., RECORD_TIME] if keepdims else record[..., RECORD_TIME.start]


def record_position(record: ArrayT) -> ArrayT:
    """The ``(..., 2)`` position (x, y) of ``(..., 5)`` records (numpy or torch)."""
    return record[..., RECORD_POSITION]


def record_velocity(record: ArrayT) -> ArrayT:
    """The ``(..., 2)`` velocity (vx, vy) of ``(..., 5)`` records (numpy or torch)."""
    return record[..., RECORD_VELOCITY]


def record_exists(record: ArrayT, keepdims: bool = False) -> ArrayT:
    """Whether each record of ``(..., 5)`` exists: its time is not :data:`MISSING_TIME`
    (normalised; still negative after :meth:`ObservationLayout.denormalise_detection`).

    :return: ``(...)`` booleans, or ``(..., 1)`` with ``keepdims``.
    """
    return record_time(record, keepdims) > _EXISTS_ABOVE


def detection_record(t: float, position: np.ndarray, velocity: np.ndarray) -> np.ndarray:
    """A raw ``(5,)`` float64 record (t in steps, position in cells, velocity in cells/step).

    :param t: the step of the detection.
    :param position: ``(2,)`` the evader's position.
    :param velocity: ``(2,)`` the evader's velocity of that step.
    """
    record = np.empty(RECORD_SIZE, dtype=np.float64)
    record[RECORD_TIME] = t
    record[RECORD_POSITION] = position
    record[RECORD_VELOCITY] = velocity
    return record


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
    :param n_evaders: evaders of the game: 1 gives layout version 1 (the detection fields
        without an evader index), more give version 2 (one block of them per evader).
    """

    #: the one-evader version (an instance of several evaders has ``OBSERVATION_VERSION_MULTI``)
    version = OBSERVATION_VERSION

    def __init__(
        self,
        n_searchers: int,
        n_known_hideouts: int,
        map_size: int,
        max_timesteps: int,
        velocity_scale: float,
        n_evaders: int = 1,
    ) -> None:
        if n_evaders < 1:
            raise ValueError(f"n_evaders must be >= 1, got {n_evaders!r}")
        self.n_searchers = n_searchers
        self.n_known_hideouts = n_known_hideouts
        self.map_size = map_size
        self.max_timesteps = max_timesteps
        self.velocity_scale = velocity_scale
        self.n_evaders = n_evaders
        #: ``OBSERVATION_VERSION`` for one evader, ``OBSERVATION_VERSION_MULTI`` for several
        self.version = OBSERVATION_VERSION if n_evaders == 1 else OBSERVATION_VERSION_MULTI
        block = (
            ("evader_start", 2, 0.0, 1.0),
            ("last_detection", RECORD_SIZE, -1.0, 1.0),
            ("previous_detection", RECORD_SIZE, -1.0, 1.0),
            ("time_since_detection", 1, 0.0, 1.0),
        )
        if n_evaders == 1:  # version 1: the names without an evader index
            detection = block
        else:  # version 2: one block per evader, ``<name>_<evader>``, in evader order
            detection = tuple((f"{name}_{e}", *rest) for e in range(n_evaders) for name, *rest in block)
        specs = (
            ("time", 1, 0.0, 1.0),
            ("own_position", 2, 0.0, 1.0),
            ("identity", n_searchers, 0.0, 1.0),
            ("known_hideouts", 2 * n_known_hideouts, -1.0, 1.0),
            ("other_searchers", 2 * (n_searchers - 1), -1.0, 1.0),
            ("detected_now", n_evaders, 0.0, 1.0),
            *detection,
        )
        self.fields: dict[str, Field] = {}
        start = 0
        for name, size, low, high in specs:
            self.fields[name] = Field(name, start, size, low, high)
            start += size
        self.size = start
        self.base_size = self.fields[detection[0][0]].start
        #: numbers of one evader's detection fields (13): ``detection_slice`` has ``n_evaders``
        self.evader_block_size = sum(size for _, size, _, _ in block)
        self.low = np.empty(self.size, dtype=np.float32)
        self.high = np.empty(self.size, dtype=np.float32)
        for f in self.fields.values():
            self.low[f.slice], self.high[f.slice] = f.low, f.high
        units = {"t": max_timesteps, "x": map_size, "y": map_size, "vx": velocity_scale, "vy": velocity_scale}
        #: ``(5,)`` what a normalised record's parts are multiplied by to be steps and cells
        self.record_scale = np.array([units[p] for p in DETECTION_RECORD], dtype=np.float64)
        self.record_scale.setflags(write=False)

    @classmethod
    def for_config(cls, config) -> ObservationLayout:
        """The layout of the env built from ``config`` (a :class:`FugitiveConfig`)."""
        return cls(
            config.n_searchers,
            config.n_known_hideouts,
            config.map_size,
            config.max_timesteps,
            config.evader_max_speed,
            config.n_evaders,
        )

    def __getitem__(self, name: str) -> slice:
        """The slice of field ``name`` (``obs[..., layout["own_position"]]``)."""
        try:
            return self.fields[name].slice
        except KeyError:
            hint = ""
            if name in DETECTION_FIELDS and self.n_evaders > 1:
                hint = f" (layout {self.version} has one per evader: evader_field({name!r}, e))"
            raise KeyError(f"no observation field {name!r}{hint}; fields: {', '.join(self.fields)}") from None

    def get(self, obs: np.ndarray, name: str) -> np.ndarray:
        """Field ``name`` of one observation or a batch (last axis is the layout)."""
        return obs[..., self[name]]

    def scalar(self, obs: np.ndarray, name: str) -> np.ndarray:
        """One-number field ``name`` of one observation or a batch, without the field axis
        (``(...)`` from ``(..., size)``)."""
        sl = self[name]  # a helpful KeyError for an unknown name
        if sl.stop - sl.start != 1:
            raise ValueError(f"observation field {name!r} holds {sl.stop - sl.start} numbers, not one")
        return obs[..., sl.start]

    @property
    def base_slice(self) -> slice:
        """The base observation (everything but the detection fields)."""
        return slice(0, self.base_size)

    @property
    def detection_slice(self) -> slice:
        """The detection fields (start, last two detections, time since) of every evader:
        ``n_evaders`` blocks of ``evader_block_size`` numbers, in evader order."""
        return slice(self.base_size, self.size)

    def evader_detection_slice(self, evader: int) -> slice:
        """The detection fields of evader ``evader`` alone (one block, laid out as the
        detection fields of version 1; ``detection_slice`` when there is one evader)."""
        if not 0 <= evader < self.n_evaders:
            raise IndexError(f"evader {evader!r} out of range for {self.n_evaders} evader(s)")
        start = self.base_size + evader * self.evader_block_size
        return slice(start, start + self.evader_block_size)

    def evader_field(self, name: str, evader: int) -> slice:
        """The slice of detection field ``name`` of evader ``evader`` in an observation
        (``layout[name]`` for one evader, ``layout[f"{name}_{evader}"]`` for several)."""
        block = self.evader_detection_slice(evader)
        inner = self.detection_field(name)
        return slice(block.start + inner.start, block.start + inner.stop)

    def detection_field(self, name: str) -> slice:
        """The slice of detection field ``name`` within one evader's detection fields (the
        ``detection_slice`` of an observation of version 1, an ``evader_detection_slice``
        of version 2: each block has the same layout)."""
        if name not in DETECTION_FIELDS:
            raise KeyError(f"no detection field {name!r}; detection fields: {', '.join(DETECTION_FIELDS)}")
        s = self.fields[name if self.n_evaders == 1 else f"{name}_0"].slice
        return slice(s.start - self.base_size, s.stop - self.base_size)

    def single_evader_layout(self) -> ObservationLayout:
        """The one-evader layout (version 1) with this layout's team and scales: what
        :meth:`single_evader_view` returns observations of (``self`` for one evader)."""
        if self.n_evaders == 1:
            return self
        return ObservationLayout(
            self.n_searchers, self.n_known_hideouts, self.map_size, self.max_timesteps, self.velocity_scale
        )

    def single_evader_index(self, evader: int) -> np.ndarray:
        """The indices that make one evader's view of an observation: the base fields, that
        evader's ``detected_now`` and its detection block (``obs[..., index]`` is an
        observation of :meth:`single_evader_layout`). Works for numpy and torch alike.

        :param evader: the evader's index.
        """
        block = self.evader_detection_slice(evader)  # an IndexError names a bad evader
        now = self.fields["detected_now"].start + evader
        base = np.arange(self.fields["detected_now"].start)
        return np.concatenate([base, [now], np.arange(block.start, block.stop)]).astype(np.int64)

    def single_evader_view(self, obs: ArrayT, evader: int) -> ArrayT:
        """Observation(s) ``obs`` as the one-evader game shows them, about evader ``evader``:
        the base fields, whether this searcher detects that evader now, and its detection
        fields, laid out by :meth:`single_evader_layout`. So anything written for one evader
        (a filter, a scripted team, a features extractor) reads each evader alike.

        :param obs: ``(..., size)`` observations of this layout (numpy or torch).
        :param evader: the evader's index.
        """
        if obs.shape[-1] != self.size:
            raise ValueError(
                f"observation must have {self.size} numbers on its last axis, got {obs.shape[-1]}"
            )
        index = self.single_evader_index(evader)
        if isinstance(obs, np.ndarray):
            return obs[..., index]
        import torch

        return obs[..., torch.as_tensor(index, device=obs.device)]

    def denormalise_detection(self, record: np.ndarray) -> np.ndarray:
        """A ``(..., 5)`` normalised record back to (t steps, x, y cells, vx, vy cells/step)."""
        return np.asarray(record, dtype=np.float64) * self.record_scale

    def to_dict(self) -> dict:
        """Everything that makes two layouts compatible (stored in datasets and checkpoints)."""
        data = {
            "version": self.version,
            "n_searchers": self.n_searchers,
            "n_known_hideouts": self.n_known_hideouts,
            "map_size": self.map_size,
            "max_timesteps": self.max_timesteps,
            "velocity_scale": float(self.velocity_scale),
            "fields": {name: [f.start, f.size] for name, f in self.fields.items()},
        }
        if self.n_evaders > 1:  # version 1's dict stays as it was
            data["n_evaders"] = self.n_evaders
        return data

    @classmethod
    def from_dict(cls, data: dict) -> ObservationLayout:
        """Rebuild a layout saved with :meth:`to_dict`; refuses another layout version (and a
        version 2 dict without several evaders)."""
        version = data.get("version")
        n_evaders = data.get("n_evaders", 1)
        if version not in OBSERVATION_VERSIONS:
            raise ValueError(
                f"observation layout version {version!r} is not one of the current "
                f"{', '.join(map(repr, OBSERVATION_VERSIONS))}"
            )
        if (version == OBSERVATION_VERSION) != (n_evaders == 1):
            raise ValueError(f"observation layout version {version!r} does not match n_evaders={n_evaders!r}")
        return cls(
            data["n_searchers"],
            data["n_known_hideouts"],
            data["map_size"],
            data["max_timesteps"],
            data["velocity_scale"],
            n_evaders,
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
        :param detected_now: ``(n,)`` whether each searcher detects the evader now; with
            several evaders ``(n, n_evaders)``, per evader.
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
        obs[:, s["detected_now"]] = detected_now[:, None] if detected_now.ndim == 1 else detected_now
        obs[:, lay.detection_slice] = detection_fields
        return obs

    def detection_fields(
        self,
        t: int,
        evader_start: np.ndarray,
        last: np.ndarray | None,
        previous: np.ndarray | None,
    ) -> np.ndarray:
        """One evader's normalised detection fields (``evader_block_size`` numbers; all of
        them with one evader) from raw records (t, x, y, vx, vy in cells/steps).

        :param t: current step.
        :param evader_start: ``(2,)`` start location in cells.
        :param last: the latest team detection, or ``None``.
        :param previous: the detection before it, or ``None``.
        """
        lay = self.layout
        out = np.zeros(lay.evader_block_size, dtype=np.float32)
        out[lay.detection_field("evader_start")] = evader_start / lay.map_size
        for name, rec in (("last_detection", last), ("previous_detection", previous)):
            sl = lay.detection_field(name)
            if rec is None:
                out[sl][RECORD_TIME] = MISSING_TIME  # the other parts stay 0
            else:
                out[sl] = np.clip(rec / lay.record_scale, -1.0, 1.0)
        self.update_time_since(out, t, last)
        return out

    def update_time_since(self, fields: np.ndarray, t: int, last: np.ndarray | None) -> None:
        """Refresh only ``time_since_detection`` in detection fields built earlier (in place)."""
        lay = self.layout
        dt = (t - record_time(last)) if last is not None else t
        fields[lay.detection_field("time_since_detection")] = min(dt / lay.max_timesteps, 1.0)
