"""The observation layout: named fields, sizes, bounds, round trip, the builder, and the
parts of a detection record read by name."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import fugitive_escape
from fugitive_escape.observation import (
    BASE_FIELDS,
    DETECTION_FIELDS,
    DETECTION_RECORD,
    MISSING_TIME,
    ObservationBuilder,
    ObservationLayout,
    detection_record,
    record_exists,
    record_position,
    record_time,
    record_velocity,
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
            np.testing.assert_allclose(record_time(rec), env.world.t, atol=1e-3)
            np.testing.assert_allclose(record_position(rec), infos["party_0"]["evader_position"], atol=0.05)
            np.testing.assert_allclose(record_velocity(rec), infos["party_0"]["evader_velocity"], atol=1e-3)
            assert env.layout.scalar(obs["party_0"], "time_since_detection") == 0
            return
    raise AssertionError("no detection in 200 steps")


LAYOUT = ObservationLayout(6, 1, 2428, 4320, 15.0)
# raw records (t steps, x, y cells, vx, vy cells / step), as the world keeps them
LAST = detection_record(130, np.array([1000.0, 1200.0]), np.array([-12.0, 5.0]))
PREVIOUS = detection_record(90, np.array([1400.0, 1050.0]), np.array([3.0, -15.0]))


def built(last, previous, t: int = 150) -> np.ndarray:
    """The ``(6, D)`` observation the env's builder makes from raw records."""
    builder = ObservationBuilder(LAYOUT)
    fields = builder.detection_fields(t, np.array([2200.0, 2300.0]), last, previous)
    positions = np.arange(12, dtype=np.float64).reshape(6, 2) * 100
    detected = np.array([True, False, False, True, False, False])
    return builder.build(t, positions, np.array([[323.0, 1623.0]]), detected, fields)


def test_detection_record_holds_its_parts_in_order():
    assert dict(zip(DETECTION_RECORD, LAST.tolist(), strict=True)) == {
        "t": 130.0, "x": 1000.0, "y": 1200.0, "vx": -12.0, "vy": 5.0
    }  # fmt: skip
    assert LAST.dtype == np.float64 and LAST.shape == (len(DETECTION_RECORD),)


def test_record_parts_read_a_built_observation():
    obs = built(LAST, PREVIOUS)
    scale = LAYOUT.record_scale
    np.testing.assert_array_equal(scale, [4320, 2428, 2428, 15, 15])
    for name, raw in (("last_detection", LAST), ("previous_detection", PREVIOUS)):
        record = LAYOUT.get(obs, name)  # (6, 5): every row holds the team's record
        expected = np.broadcast_to((raw / scale).astype(np.float32), record.shape)
        np.testing.assert_array_equal(record_time(record), expected[:, 0])
        np.testing.assert_array_equal(record_time(record, keepdims=True), expected[:, :1])
        np.testing.assert_array_equal(record_position(record), expected[:, 1:3])
        np.testing.assert_array_equal(record_velocity(record), expected[:, 3:5])
        np.testing.assert_array_equal(record_exists(record), np.ones(6, dtype=bool))
        # denormalised, the parts are steps and cells again
        cells = LAYOUT.denormalise_detection(record)
        np.testing.assert_allclose(record_time(cells), np.full(6, raw[0]), rtol=1e-6)
        np.testing.assert_allclose(record_position(cells), np.tile(raw[1:3], (6, 1)), rtol=1e-6)
        np.testing.assert_allclose(record_velocity(cells), np.tile(raw[3:5], (6, 1)), rtol=1e-6)


def test_a_missing_record_does_not_exist_normalised_or_not():
    obs = built(LAST, None)
    missing = LAYOUT.get(obs, "previous_detection")
    np.testing.assert_array_equal(missing, np.tile([MISSING_TIME, 0, 0, 0, 0], (6, 1)))
    np.testing.assert_array_equal(record_exists(missing), np.zeros(6, dtype=bool))
    np.testing.assert_array_equal(record_exists(missing, keepdims=True), np.zeros((6, 1), dtype=bool))
    np.testing.assert_array_equal(
        record_exists(LAYOUT.denormalise_detection(missing)), np.zeros(6, dtype=bool)
    )
    # the start camera's record at t = 0 exists
    start = built(detection_record(0, np.array([2200.0, 2300.0]), np.zeros(2)), None, t=0)
    np.testing.assert_array_equal(record_exists(LAYOUT.get(start, "last_detection")), np.ones(6, dtype=bool))


def test_record_parts_read_torch_batches_alike():
    obs = built(LAST, None)
    both = np.stack([LAYOUT.get(obs[0], "last_detection"), LAYOUT.get(obs[0], "previous_detection")])
    tensor = torch.from_numpy(both)
    for part in (record_position, record_velocity):
        np.testing.assert_array_equal(part(tensor).numpy(), part(both))
    np.testing.assert_array_equal(
        record_time(tensor, keepdims=True).numpy(), record_time(both, keepdims=True)
    )
    np.testing.assert_array_equal(record_exists(tensor, keepdims=True).numpy(), [[True], [False]])


def test_scalar_and_detection_field_read_by_name():
    obs = built(LAST, PREVIOUS)
    np.testing.assert_array_equal(LAYOUT.scalar(obs, "time"), np.full(6, np.float32(150 / 4320)))
    np.testing.assert_array_equal(LAYOUT.scalar(obs, "detected_now"), [1, 0, 0, 1, 0, 0])
    with pytest.raises(ValueError, match="holds 2 numbers"):
        LAYOUT.scalar(obs, "own_position")
    with pytest.raises(KeyError, match="no observation field"):
        LAYOUT.scalar(obs, "evader_position")
    fields = obs[:, LAYOUT.detection_slice]
    for name in DETECTION_FIELDS:
        np.testing.assert_array_equal(fields[:, LAYOUT.detection_field(name)], LAYOUT.get(obs, name))
    with pytest.raises(KeyError, match="no detection field 'time'"):
        LAYOUT.detection_field("time")


@pytest.mark.parametrize("n_evaders", [1, 2, 3])
def test_one_evaders_view_reads_as_the_one_evader_layout(n_evaders):
    """Every field of the view (version 1) holds that evader's field of the observation."""
    lay = ObservationLayout(6, 1, 2428, 4320, 15.0, n_evaders)
    one = lay.single_evader_layout()
    assert one.version == "fugitive-escape-obs-1" and one.size == 35
    obs = np.random.default_rng(0).uniform(-1, 1, size=(4, 6, lay.size)).astype(np.float32)
    for e in range(n_evaders):
        view = lay.single_evader_view(obs, e)
        assert view.shape == (4, 6, 35)
        for name in BASE_FIELDS:
            expected = (
                obs[..., lay["detected_now"].start + e][..., None]
                if name == "detected_now"
                else lay.get(obs, name)
            )
            np.testing.assert_array_equal(one.get(view, name), expected)
        for name in DETECTION_FIELDS:
            np.testing.assert_array_equal(one.get(view, name), obs[..., lay.evader_field(name, e)])
        torch_view = lay.single_evader_view(torch.as_tensor(obs), e)
        np.testing.assert_array_equal(torch_view.numpy(), view)
    if n_evaders == 1:
        np.testing.assert_array_equal(lay.single_evader_view(obs, 0), obs)
    with pytest.raises(IndexError, match="out of range"):
        lay.single_evader_view(obs, n_evaders)
    with pytest.raises(ValueError, match="numbers on its last axis"):
        lay.single_evader_view(obs[..., :-1], 0)
