"""PMC and FC: inputs read by name, the motion model, overfitting, self-describing checkpoints."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import fugitive_escape
from fugitive_escape.observation import ObservationLayout
from sb3_pmc.filters import FCFilter, FilterCheckpointError, PMCFilter, load_filter, make_filter

LAYOUT = ObservationLayout.for_config(fugitive_escape.FugitiveConfig())


def observation_with(last, dt_steps, start=(2200.0, 2300.0)) -> torch.Tensor:
    """One observation whose detection fields hold ``last`` = (t, x, y, vx, vy) in cells/steps."""
    obs = np.zeros(LAYOUT.size, dtype=np.float32)
    scale = np.array([4320, 2428, 2428, 15, 15])
    obs[LAYOUT["last_detection"]] = np.asarray(last) / scale
    obs[LAYOUT["previous_detection"]] = [-1, 0, 0, 0, 0]
    obs[LAYOUT["evader_start"]] = np.asarray(start) / 2428
    obs[LAYOUT["time_since_detection"]] = dt_steps / 4320
    return torch.from_numpy(obs)[None]


def test_motion_model_is_constant_velocity_from_the_last_detection():
    x = observation_with(last=(100, 1000.0, 1200.0, -15.0, 5.0), dt_steps=20)
    f = PMCFilter(LAYOUT).fields.decode(PMCFilter(LAYOUT).fields.of(x))
    expected = np.array([1000.0 - 15 * 20, 1200.0 + 5 * 20]) / 2428
    np.testing.assert_allclose(f["motion"][0].numpy(), expected, rtol=1e-5)
    np.testing.assert_allclose(f["t"][0].numpy(), [120 / 4320], rtol=1e-5)


def test_filters_take_full_observations_or_detection_fields_and_reject_others():
    torch.manual_seed(0)
    x = observation_with(last=(0, 2200.0, 2300.0, 0.0, 0.0), dt_steps=10)
    for model in (PMCFilter(LAYOUT), FCFilter(LAYOUT)):
        full = model.predict(x)
        fields = model.predict(x[:, LAYOUT.detection_slice])
        for a, b in zip(full, fields, strict=True):
            torch.testing.assert_close(a, b)
        with pytest.raises(ValueError, match="last axis"):
            model(torch.zeros(1, 7))


def tiny_problem(n: int = 256, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Detections with random positions and velocities; the truth is the motion estimate."""
    rng = np.random.default_rng(seed)
    obs = np.zeros((n, LAYOUT.size), dtype=np.float32)
    last = np.column_stack(
        [rng.uniform(0, 0.05, n), rng.uniform(0.2, 0.8, (n, 2)), rng.uniform(-1, 1, (n, 2))]
    )
    obs[:, LAYOUT["last_detection"]] = last
    obs[:, LAYOUT["previous_detection"]] = [-1, 0, 0, 0, 0]
    obs[:, LAYOUT["evader_start"]] = rng.uniform(0.85, 1.0, (n, 2))
    dt = rng.uniform(0, 0.01, n)
    obs[:, LAYOUT["time_since_detection"]] = dt[:, None]
    y = last[:, 1:3] + dt[:, None] * (4320 * 15 / 2428) * last[:, 3:5]
    return torch.from_numpy(obs), torch.from_numpy(np.clip(y, 0, 1).astype(np.float32))


@pytest.mark.parametrize("arch", ["pmc", "fc"])
def test_each_model_overfits_a_tiny_dataset(arch):
    torch.manual_seed(0)
    x, y = tiny_problem()
    model = make_filter(arch, LAYOUT)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    start = float(model.training_loss(x, y)[0].detach())
    for _ in range(300):
        loss, _ = model.training_loss(x, y)
        opt.zero_grad()
        loss.backward()
        opt.step()
    assert float(loss.detach()) < start - 3.0


@pytest.mark.parametrize("arch", ["pmc", "fc"])
def test_checkpoint_round_trip_gives_identical_outputs(arch, tmp_path):
    torch.manual_seed(1)
    model = make_filter(arch, LAYOUT, hidden=12)
    x, _ = tiny_problem(32)
    model.save(tmp_path / "f.pt", dataset={"policy": "heuristic"}, training={"epochs": 3})
    loaded = load_filter(tmp_path / "f.pt", expected_layout=LAYOUT)
    assert type(loaded) is type(model) and loaded.hparams == model.hparams
    assert loaded.dataset_metadata == {"policy": "heuristic"}
    for a, b in zip(model.predict(x), loaded.predict(x), strict=True):
        torch.testing.assert_close(a, b, rtol=0, atol=0)


def test_checkpoint_from_another_layout_is_refused(tmp_path):
    other = ObservationLayout.for_config(fugitive_escape.FugitiveConfig(n_search_parties=4))
    PMCFilter(other).save(tmp_path / "f.pt")
    with pytest.raises(FilterCheckpointError, match="does not match"):
        load_filter(tmp_path / "f.pt", expected_layout=LAYOUT)


def test_a_layout_that_prints_the_same_is_refused_naming_what_differs(tmp_path):
    # only the time scale differs: the layouts' field lists print identically
    other = ObservationLayout.for_config(fugitive_escape.FugitiveConfig(max_timesteps=200))
    PMCFilter(other).save(tmp_path / "f.pt")
    with pytest.raises(FilterCheckpointError, match=r"max_timesteps: checkpoint 200, env 4320"):
        load_filter(tmp_path / "f.pt", expected_layout=LAYOUT)


def test_corrupt_or_foreign_checkpoint_is_refused(tmp_path):
    PMCFilter(LAYOUT).save(tmp_path / "f.pt")
    raw = (tmp_path / "f.pt").read_bytes()
    (tmp_path / "cut.pt").write_bytes(raw[: len(raw) // 2])
    with pytest.raises(FilterCheckpointError, match="not a readable"):
        load_filter(tmp_path / "cut.pt")
    torch.save({"weights": torch.zeros(2)}, tmp_path / "foreign.pt")
    with pytest.raises(FilterCheckpointError, match="not a filter checkpoint"):
        load_filter(tmp_path / "foreign.pt")
    data = torch.load(tmp_path / "f.pt", weights_only=True)
    data["arch"] = "transformer"
    torch.save(data, tmp_path / "arch.pt")
    with pytest.raises(FilterCheckpointError, match="unknown filter architecture"):
        load_filter(tmp_path / "arch.pt")


def test_unknown_architecture_or_argument():
    with pytest.raises(ValueError, match="unknown filter"):
        make_filter("kalman", LAYOUT)
    with pytest.raises(ValueError, match="bad arguments"):
        make_filter("pmc", LAYOUT, depth=3)


def test_checkpoints_flush_denormal_weights(tmp_path):
    from sb3_pmc.filters.base import flush_denormals

    model = PMCFilter(LAYOUT)
    with torch.no_grad():
        model.decoder.mean.weight[0, :3] = torch.tensor([1e-40, -1e-39, 0.5])
    model.save(tmp_path / "f.pt")
    raw = torch.load(tmp_path / "f.pt", weights_only=True)["state_dict"]["decoder.mean.weight"]
    assert raw[0, :3].tolist() == [0.0, 0.0, 0.5]
    loaded = load_filter(tmp_path / "f.pt")
    assert loaded.decoder.mean.weight[0, :3].tolist() == [0.0, 0.0, 0.5]
    t = torch.tensor([1e-45, 1.0, -1e-38, 2e-38])
    assert flush_denormals(t).tolist() == [0.0, 1.0, 0.0, t[3].item()]  # 2e-38 is a normal float
    assert flush_denormals(torch.tensor([3])).tolist() == [3]
