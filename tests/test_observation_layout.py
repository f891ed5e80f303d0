"""The observation layout: named fields, sizes, bounds, round trip, and the builder."""

from __future__ import annotations

import numpy as np
import pytest

import fugitive_escape
from fugitive_escape.observation import (
    BASE_FIELDS,
    DETECTION_FIELDS,
    MISSING_TIME,
    ObservationLayout,
)


def test_fields_tile_the_vector_in_order():
    lay = ObservationLayout(6, 1, 2428, 4320, 15.0)
    pos = 0
    for name in BASE_FIELDS + DETECTION_FIELDS:
        sl = lay[name]
        assert sl.start == pos
        pos = sl.stop
    assert pos == lay.size == 35
    assert lay.base_slice == slice(0, 22) and lay.detection_slice == slice(22, 35)
    with pytest.raises(KeyError, match="no observation field 'evader_position'"):
        lay["evader_position"]


def test_layout_round_trip_and_mismatch():
    lay = ObservationLayout(6, 1, 2428, 4320, 15.0)
    assert ObservationLayout.from_dict(lay.to_dict()) == lay
    assert ObservationLayout(5, 1, 2428, 4320, 15.0) != lay
    bad = lay.to_dict() | {"version": "fugitive-escape-obs-0"}
    with pytest.raises(ValueError, match="version"):
        ObservationLayout.from_dict(bad)


def test_observation_fields_hold_what_they_say():
    env = fugitive_escape.parallel_env()
    obs, _ = env.reset(seed=4)
    lay, w = env.layout, env.world
    for i, agent in enumerate(env.possible_agents):
        o = obs[agent]
        np.testing.assert_allclose(lay.get(o, "own_position"), w.positions[i] / 2428, rtol=1e-6)
        np.testing.assert_array_equal(lay.get(o, "identity"), np.eye(6)[i])
        np.testing.assert_allclose(
            lay.get(o, "known_hideouts"), ((w.known_hideouts - w.positions[i]) / 2428).ravel(), rtol=1e-5
        )
        others = np.delete(w.positions, i, axis=0)
        np.testing.assert_allclose(
            lay.get(o, "other_searchers"), ((others - w.positions[i]) / 2428).ravel(), rtol=1e-5, atol=1e-7
        )
    prev = lay.get(obs["party_0"], "previous_detection")
    np.testing.assert_array_equal(prev, [MISSING_TIME, 0, 0, 0, 0])


def test_detection_record_denormalises_to_cells_and_steps():
    env = fugitive_escape.parallel_env()
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(200):
        if not env.agents:
            break
        obs, _, _, _, infos = env.step({a: rng.uniform(-1, 1, 2) for a in env.agents})
        if infos["party_0"]["camera_detected"] or infos["party_0"]["detected_by"].any():
            rec = env.layout.denormalise_detection(env.layout.get(obs["party_0"], "last_detection"))
            np.testing.assert_allclose(rec[0], env.world.t, atol=1e-3)
            np.testing.assert_allclose(rec[1:3], infos["party_0"]["evader_position"], atol=0.05)
            np.testing.assert_allclose(rec[3:5], infos["party_0"]["evader_velocity"], atol=1e-3)
            assert env.layout.get(obs["party_0"], "time_since_detection")[0] == 0
            return
    raise AssertionError("no detection in 200 steps")
