"""The env's argument checks: numpy scalars accepted as numbers, an out-of-map camera net refused."""

from __future__ import annotations

import numpy as np
import pytest

import fugitive_escape
from fugitive_escape.cameras import camera_net
from fugitive_escape.config import FugitiveConfig


def test_numpy_scalars_are_accepted_and_stored_as_python_numbers():
    c = FugitiveConfig(
        n_search_parties=np.int64(3),
        n_helicopters=np.int32(1),
        detection_factor=np.float32(7.0),
        camera_at_evader_start=np.bool_(False),
        map_seeds=np.array([4, 2]),
        known_hideout_candidates=np.array([[323, 1623], [1804, 737]]),
    )
    plain = FugitiveConfig(
        n_search_parties=3,
        detection_factor=7.0,
        camera_at_evader_start=False,
        map_seeds=(4, 2),
        known_hideout_candidates=((323, 1623), (1804, 737)),
    )
    assert c == plain and hash(c) == hash(plain)
    assert [type(v) for v in (c.n_search_parties, c.n_helicopters)] == [int, int]
    assert type(c.detection_factor) is float and type(c.camera_at_evader_start) is bool
    assert c.map_seeds == (4, 2) and type(c.map_seeds[0]) is int
    assert type(c.known_hideout_candidates[0][0]) is int
    env = fugitive_escape.parallel_env(n_search_parties=np.int64(3))
    assert env.possible_agents == ["party_0", "party_1", "party_2", "helicopter_0"]


def test_a_python_int_for_a_float_field_is_kept_as_given():
    # configs written to JSON keep their text: 20 stays 20, not 20.0
    assert FugitiveConfig(search_party_speed=20).search_party_speed.__class__ is int


@pytest.mark.parametrize(
    "bad",
    [
        {"n_search_parties": np.float64(3.0)},
        {"n_search_parties": np.bool_(True)},
        {"detection_factor": np.float32("nan")},
        {"camera_at_evader_start": np.int64(1)},
        {"map_seeds": np.array([1.5])},
    ],
)
def test_numpy_values_of_the_wrong_kind_are_still_refused(bad):
    (name,) = bad
    with pytest.raises(ValueError, match=f"^{name} must be"):
        FugitiveConfig(**bad)


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"camera_net_x": 3000}, "camera_net_x=3000 is outside the 2428-cell map"),
        ({"camera_net_y": 2428}, "camera_net_y=2428 is outside the 2428-cell map"),
        ({"camera_net_start": -30}, "camera_net_start=-30 is outside the 2428-cell map"),
        ({"camera_net_end": 2500}, "camera_net_end=2500 is outside the 2428-cell map"),
        (
            {"map_size": 300, "known_hideout_candidates": ((10, 10),),
             "unknown_hideout_candidates": ((290, 20), (20, 290)), "evader_spawn_low": 250,
             "mountain_centers": ((150, 150),), "camera_net_start": 240, "camera_net_end": 299},
            "camera_net_x=2028 is outside the 300-cell map",
        ),
    ],
)  # fmt: skip
def test_camera_net_outside_the_map_is_refused_naming_field_value_and_map(kwargs, message):
    with pytest.raises(ValueError, match=f"^{message} \\(camera coordinates must be in \\[0, "):
        fugitive_escape.parallel_env(**kwargs)


def test_the_default_camera_net_is_the_documented_l():
    along = list(range(2028, 2399, 30))  # 2028, 2058, ..., 2388
    expected = sorted({(2028, a) for a in along} | {(a, 2028) for a in along})
    np.testing.assert_array_equal(camera_net(FugitiveConfig()), np.array(expected, dtype=np.float64))
