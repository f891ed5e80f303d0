"""Every figure of the Fugitive Escape domain as one validated, frozen dataclass.

The defaults are the figures of ``shared/spec/fugitive_escape.md`` (the published code's
defaults, or the project's documented choices where that code was buggy or silent). Every
field is a constructor argument of the environment, so ``parallel_env(detection_factor=7.0)``
reproduces the paper's "high" detection setting. Invalid values fail at construction with a
``ValueError`` that names the argument (a camera-net coordinate outside the map too, with
the map's size). Numpy scalars are accepted where a Python number is (``np.int64(3)`` for an
int field) and stored as the Python type.
"""

from __future__ import annotations

import dataclasses
import math
import numbers
from dataclasses import dataclass, fields

import numpy as np

Point = tuple[int, int]

KNOWN_HIDEOUT_CANDIDATES: tuple[Point, ...] = (
    (323, 1623), (1804, 737), (317, 2028), (819, 1615), (1145, 182),
    (1304, 624), (234, 171), (2398, 434), (633, 2136), (1590, 2),
)  # fmt: skip
UNKNOWN_HIDEOUT_CANDIDATES: tuple[Point, ...] = (
    (376, 1190), (909, 510), (397, 798), (2059, 541), (2011, 103),
    (901, 883), (1077, 1445), (602, 372), (80, 2274), (279, 477),
)  # fmt: skip


#: the fields that must be > 0, checked in this order
POSITIVE_FIELDS: tuple[str, ...] = (
    "map_size",
    "terrain_feature_scale",
    "mountain_arm_length",
    "mountain_arm_width",
    "hideout_radius",
    "max_timesteps",
    "evader_max_speed",
    "evader_cruise_speed",
    "evader_evasive_speed",
    "evader_hiding_speed",
    "search_party_speed",
    "helicopter_speed",
    "helicopter_flight_steps",
    "camera_net_spacing",
    "detection_factor",
    "camera_detection_k",
    "helicopter_detection_k",
    "search_party_detection_k",
    "planner_pool",
    "evasion_window",
    "give_up_window",
    "terrain_octaves",
)
#: the fields that must be >= 0, checked in this order (after :data:`POSITIVE_FIELDS`)
NON_NEGATIVE_FIELDS: tuple[str, ...] = (
    "map_seed",  # numpy's seeding would refuse it without naming the argument
    "n_known_hideouts",
    "n_unknown_hideouts",
    "n_search_parties",
    "n_helicopters",
    "helicopter_recharge_steps",
    "n_random_cameras",
    "planner_visibility_cost",
    "forest_search_radius",
    "evader_start_spacing",
    "detection_reward",
    "distance_penalty",
    "helicopter_evasion_distance",
    "helicopter_evasion_distance_in_forest",
    "search_party_evasion_distance",
    "search_party_evasion_distance_in_forest",
)
#: the fields of (x, y) points that must lie inside the map
POINT_FIELDS: tuple[str, ...] = (
    "known_hideout_candidates",
    "unknown_hideout_candidates",
    "mountain_centers",
    "evader_starts",
)
#: the camera net's coordinates, each in ``[0, map_size)``
CAMERA_NET_FIELDS: tuple[str, ...] = ("camera_net_x", "camera_net_y", "camera_net_start", "camera_net_end")


@dataclass(frozen=True)
class FugitiveConfig:
    """All figures of the domain. Distances in cells (1 cell = 21 m), times in steps (1 min).

    :param map_size: side of the square map in cells.
    :param map_seed: seed (an int >= 0) of the generated terrain and of nothing else; fixed
        by default so the default map is the same everywhere.
    :param map_seeds: a pool of map seeds (ints >= 0) to train on a distribution of maps:
        each ``reset`` draws one from the episode's generator and plays on that terrain
        (each map is built once per process and cached); empty (the default): always
        ``map_seed``.
    :param terrain_feature_scale: feature size of the fractal noise, in cells.
    :param terrain_octaves: number of noise octaves (each halves the scale).
    :param terrain_low: lower end of the min-max scaled visibility coefficient.
    :param terrain_high: upper end of the min-max scaled visibility coefficient.
    :param dense_forest_threshold: visibility below this is set to ``dense_forest_value``.
    :param dense_forest_value: visibility of dense forest ("darkened" map).
    :param mountain_centers: centres of the plus-shaped impassable mountains.
    :param mountain_arm_length: long side of each of the two rectangles of a mountain.
    :param mountain_arm_width: short side of each of the two rectangles of a mountain.
    :param known_hideout_candidates: candidates for the hideouts the searchers know.
    :param unknown_hideout_candidates: candidates for the hideouts only the evader knows.
    :param n_known_hideouts: known hideouts drawn per episode.
    :param n_unknown_hideouts: unknown hideouts drawn per episode.
    :param hideout_radius: the evader reaches a hideout within this distance (terminates).
    :param evader_spawn_low: the evader spawns uniformly in ``[low, map_size)^2``.
    :param max_timesteps: episodes are truncated after this many steps.
    :param evader_max_speed: evader's top speed (cells / step).
    :param evader_cruise_speed: evader's speed when not evading.
    :param evader_evasive_speed: speed while running to cover.
    :param evader_hiding_speed: speed while sneaking inside dense forest under pursuit.
    :param n_evaders: evaders in the game (>= 1; 1, the default, is the paper's game and
        keeps its episodes bit for bit). Each has its own start, its own unknown hideouts
        (drawn per evader; the known ones are the episode's), goal, modes and random
        generator; an evader within ``hideout_radius`` of one of its hideouts leaves the
        game and the episode ends when all have. See :mod:`fugitive_escape.world`.
    :param evader_starts: one fixed start cell per evader (``n_evaders`` points, none in a
        mountain); empty (the default): drawn per episode in ``[evader_spawn_low,
        map_size)^2``, the evaders after the first at least ``evader_start_spacing`` apart.
    :param evader_start_spacing: the least distance between the drawn starts of several
        evaders (kept as far as the spawn square allows).
    :param n_search_parties: number of search parties (learning agents).
    :param search_party_speed: max speed of a search party.
    :param n_helicopters: number of helicopters (learning agents).
    :param helicopter_speed: max speed of a helicopter.
    :param helicopter_flight_steps: steps a helicopter flies on one battery.
    :param helicopter_recharge_steps: steps it is then grounded (no motion, no detection).
    :param camera_net_x: x of the north-south leg of the L-shaped camera net.
    :param camera_net_y: y of the east-west leg of the L-shaped camera net.
    :param camera_net_start: first coordinate along each leg.
    :param camera_net_end: last coordinate (inclusive) along each leg.
    :param camera_net_spacing: distance between cameras of the net.
    :param camera_at_known_hideouts: put a camera at each known hideout.
    :param camera_at_evader_start: put a camera at the evader's start (first detection at t=0).
    :param n_random_cameras: cameras at seeded random positions the evader does not know.
    :param detection_factor: 4.0 "moderate" (published), 3.0 low, 7.0 high.
    :param camera_detection_k: type factor k of cameras.
    :param helicopter_detection_k: type factor k of helicopters.
    :param search_party_detection_k: type factor k of search parties.
    :param planner_pool: side of the min-pooled planning grid cells.
    :param planner_visibility_cost: lambda in step cost = length * (1 + lambda * c).
    :param evasion_window: steps of the short "tracked" history.
    :param evasion_min_tracked: tracked steps within ``evasion_window`` that trigger evasion.
    :param helicopter_evasion_distance: helicopter closer than this triggers evasion...
    :param helicopter_evasion_distance_in_forest: ...or this, when already in dense forest.
    :param search_party_evasion_distance: search party closer than this triggers evasion...
    :param search_party_evasion_distance_in_forest: ...or this, when already in dense forest.
    :param forest_search_radius: evasion heads for dense forest within this radius.
    :param give_up_window: steps of the long "tracked" history.
    :param give_up_min_tracked: tracked in more than this many of them: run for a known hideout.
    :param detection_reward: reward of a searcher for detecting the evader itself.
    :param distance_penalty: shaping weight on (distance to the evader) / map_size.
    """

    map_size: int = 2428
    map_seed: int = 0
    map_seeds: tuple[int, ...] = ()
    terrain_feature_scale: float = 250.0
    terrain_octaves: int = 4
    terrain_low: float = 0.2
    terrain_high: float = 0.8
    dense_forest_threshold: float = 0.45
    dense_forest_value: float = 0.2
    mountain_centers: tuple[Point, ...] = ((1600, 1800),)
    mountain_arm_length: int = 194
    mountain_arm_width: int = 97
    known_hideout_candidates: tuple[Point, ...] = KNOWN_HIDEOUT_CANDIDATES
    unknown_hideout_candidates: tuple[Point, ...] = UNKNOWN_HIDEOUT_CANDIDATES
    n_known_hideouts: int = 1
    n_unknown_hideouts: int = 2
    hideout_radius: float = 50.0
    evader_spawn_low: int = 2078
    max_timesteps: int = 4320
    evader_max_speed: float = 15.0
    evader_cruise_speed: float = 15.0
    evader_evasive_speed: float = 10.0
    evader_hiding_speed: float = 4.0
    n_evaders: int = 1
    evader_starts: tuple[Point, ...] = ()
    evader_start_spacing: float = 100.0
    n_search_parties: int = 5
    search_party_speed: float = 20.0
    n_helicopters: int = 1
    helicopter_speed: float = 127.0
    helicopter_flight_steps: int = 200
    helicopter_recharge_steps: int = 40
    camera_net_x: int = 2028
    camera_net_y: int = 2028
    camera_net_start: int = 2028
    camera_net_end: int = 2398
    camera_net_spacing: int = 30
    camera_at_known_hideouts: bool = True
    camera_at_evader_start: bool = True
    n_random_cameras: int = 33
    detection_factor: float = 4.0
    camera_detection_k: float = 1.0
    helicopter_detection_k: float = 0.5
    search_party_detection_k: float = 0.75
    planner_pool: int = 20
    planner_visibility_cost: float = 1000.0
    evasion_window: int = 10
    evasion_min_tracked: int = 7
    helicopter_evasion_distance: float = 100.0
    helicopter_evasion_distance_in_forest: float = 50.0
    search_party_evasion_distance: float = 50.0
    search_party_evasion_distance_in_forest: float = 20.0
    forest_search_radius: float = 250.0
    give_up_window: int = 200
    give_up_min_tracked: int = 180
    detection_reward: float = 3.0
    distance_penalty: float = 0.5

    def __post_init__(self) -> None:
        # the steps run in this order, each raising at its first bad field, so a config with
        # several errors always names the same one first
        self._check_types()
        self._check_ranges()
        self._check_counts()
        self._check_terrain()
        self._check_speeds()
        self._check_hideouts()
        self._check_geometry()
        self._check_evasion()
        self._check_camera_net()

    def _check_types(self) -> None:
        """Each field of its annotated type, stored as the Python type."""
        for f in fields(self):
            # numpy scalars (np.int64(3), np.float32(4.0), np.bool_) are stored as the Python
            # type, so configs compare, hash and serialise the same whatever built them
            object.__setattr__(self, f.name, _check_type(f.name, getattr(self, f.name), f.type))

    def _check_ranges(self) -> None:
        """The fields of :data:`POSITIVE_FIELDS` > 0, then those of :data:`NON_NEGATIVE_FIELDS` >= 0."""
        for name in POSITIVE_FIELDS:
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        for name in NON_NEGATIVE_FIELDS:
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)!r}")

    def _check_counts(self) -> None:
        """At least one evader (one start each when starts are given), searcher and goal."""
        if self.n_evaders < 1:
            raise ValueError(f"n_evaders must be >= 1, got {self.n_evaders!r}")
        if self.evader_starts and len(self.evader_starts) != self.n_evaders:
            raise ValueError(
                f"evader_starts must hold one (x, y) point per evader (n_evaders={self.n_evaders}), "
                f"got {len(self.evader_starts)}"
            )
        if self.n_search_parties + self.n_helicopters < 1:
            raise ValueError("n_search_parties + n_helicopters must be >= 1 (no searchers)")
        if self.n_unknown_hideouts < 1:
            raise ValueError("n_unknown_hideouts must be >= 1: the evader needs a goal")

    def _check_terrain(self) -> None:
        """The visibility coefficients inside (0, 1]."""
        if not 0 < self.terrain_low <= self.terrain_high <= 1:
            raise ValueError(
                f"terrain_low, terrain_high must satisfy 0 < low <= high <= 1, got "
                f"{self.terrain_low}, {self.terrain_high}"
            )
        if not 0 < self.dense_forest_value <= 1:
            raise ValueError(f"dense_forest_value must be in (0, 1], got {self.dense_forest_value}")

    def _check_speeds(self) -> None:
        """The evader's top speed bounds its other speeds."""
        if self.evader_max_speed < max(
            self.evader_cruise_speed, self.evader_evasive_speed, self.evader_hiding_speed
        ):
            raise ValueError("evader_max_speed must be >= the cruise, evasive and hiding speeds")

    def _check_hideouts(self) -> None:
        """No more hideouts drawn than there are candidates."""
        if self.n_known_hideouts > len(self.known_hideout_candidates):
            raise ValueError(
                f"n_known_hideouts={self.n_known_hideouts} exceeds the "
                f"{len(self.known_hideout_candidates)} known_hideout_candidates"
            )
        if self.n_unknown_hideouts > len(self.unknown_hideout_candidates):
            raise ValueError(
                f"n_unknown_hideouts={self.n_unknown_hideouts} exceeds the "
                f"{len(self.unknown_hideout_candidates)} unknown_hideout_candidates"
            )

    def _check_geometry(self) -> None:
        """Every point of :data:`POINT_FIELDS` and the evader's spawn square inside the map."""
        for name in POINT_FIELDS:
            for p in getattr(self, name):
                if len(p) != 2 or not all(0 <= c < self.map_size for c in p):
                    raise ValueError(f"{name}: point {p!r} is not inside the {self.map_size}-cell map")
        if not 0 <= self.evader_spawn_low < self.map_size:
            raise ValueError(f"evader_spawn_low must be in [0, map_size), got {self.evader_spawn_low}")

    def _check_evasion(self) -> None:
        """The tracked-step thresholds within their windows."""
        if self.evasion_min_tracked > self.evasion_window:
            raise ValueError("evasion_min_tracked must be <= evasion_window")
        if self.give_up_min_tracked > self.give_up_window:
            raise ValueError("give_up_min_tracked must be <= give_up_window")

    def _check_camera_net(self) -> None:
        """The camera net's coordinates (:data:`CAMERA_NET_FIELDS`) inside the map, in order."""
        for name in CAMERA_NET_FIELDS:
            # refused rather than clipped: a clipped net is not the net that was asked for
            if not 0 <= getattr(self, name) < self.map_size:
                raise ValueError(
                    f"{name}={getattr(self, name)} is outside the {self.map_size}-cell map "
                    f"(camera coordinates must be in [0, {self.map_size - 1}])"
                )
        if self.camera_net_end < self.camera_net_start:
            raise ValueError("camera_net_end must be >= camera_net_start")

    @property
    def n_searchers(self) -> int:
        """Number of learning agents: search parties first, then helicopters."""
        return self.n_search_parties + self.n_helicopters

    @property
    def terrain_key(self) -> tuple:
        """What the generated terrain, mountains and planner fields depend on (cache key)."""
        return (
            self.map_size, self.map_seed, self.terrain_feature_scale, self.terrain_octaves,
            self.terrain_low, self.terrain_high, self.dense_forest_threshold,
            self.dense_forest_value, self.mountain_centers, self.mountain_arm_length,
            self.mountain_arm_width,
        )  # fmt: skip

    def replace(self, **changes) -> FugitiveConfig:
        """A copy with some fields changed (validated again)."""
        return dataclasses.replace(self, **changes)

    @classmethod
    def from_kwargs(cls, **kwargs) -> FugitiveConfig:
        """Build from keyword arguments, naming any unknown argument in the error."""
        names = {f.name for f in fields(cls)}
        unknown = sorted(set(kwargs) - names)
        if unknown:
            raise ValueError(
                f"unknown argument(s) {', '.join(unknown)} for FugitiveEscape; "
                f"valid arguments: {', '.join(sorted(names))}"
            )
        return cls(**kwargs)


def _is_int(value) -> bool:
    """A Python or numpy integer, not a bool."""
    return isinstance(value, numbers.Integral) and not isinstance(value, bool | np.bool_)


def _check_type(name: str, value, annotation: str):
    """``value`` as the field's Python type, or a ValueError naming the argument.

    Ints take any integral number (``int``, ``np.int64``, ...), floats any finite real one
    (``np.float32`` too; a Python int is kept as it is), bools ``bool`` or ``np.bool_``; sequences from YAML or numpy
    become tuples of Python ints.
    """
    if annotation == "int":
        if not _is_int(value):
            raise ValueError(f"{name} must be an int, got {value!r}")
        return int(value)
    if annotation == "float":
        if (
            isinstance(value, bool | np.bool_)
            or not isinstance(value, numbers.Real)
            or not math.isfinite(value)
        ):
            raise ValueError(f"{name} must be a finite number, got {value!r}")
        # a Python int stays as given (configs written to JSON keep their text); numpy's
        # scalars become float
        return float(value) if isinstance(value, np.generic) else value
    if annotation == "bool":
        if not isinstance(value, bool | np.bool_):
            raise ValueError(f"{name} must be a bool, got {value!r}")
        return bool(value)
    if annotation == "tuple[int, ...]":
        if not isinstance(value, tuple | list | np.ndarray) or not all(_is_int(v) and v >= 0 for v in value):
            raise ValueError(f"{name} must be a sequence of ints >= 0, got {value!r}")
        return tuple(int(v) for v in value)
    if annotation.startswith("tuple"):
        if not isinstance(value, tuple | list | np.ndarray):
            raise ValueError(f"{name} must be a sequence of (x, y) points, got {value!r}")
        for p in value:
            if not isinstance(p, tuple | list | np.ndarray) or not all(_is_int(c) for c in p):
                raise ValueError(f"{name} must hold integer (x, y) points, got {p!r}")
        return tuple(tuple(int(c) for c in p) for p in value)
    return value
