"""PMC (the authors' layout, its ablation switches, the first version) and FC: inputs read
by name, the motion model, copying the motion estimate, overfitting, self-describing
checkpoints, forward time."""

from __future__ import annotations

import numpy as np
import pytest
import torch

import fugitive_escape
from fugitive_escape.observation import ObservationLayout
from sb3_pmc.filters import FCFilter, FilterCheckpointError, PMCFilter, PMCv1Filter, load_filter, make_filter
from sb3_pmc.filters.mixture import mixture_nll
from sb3_pmc.filters.pmc import FC_INPUT, HEADS, MOTION_INPUT, PRIOR_INPUT, SELECT_INPUT, V1_PRIOR_INPUT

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


def test_input_widths_follow_the_layout_and_stay_the_published_ones():
    fields = PMCFilter(LAYOUT).fields
    decoded = fields.decode(fields.of(observation_with(last=(100, 1000.0, 1200.0, -15.0, 5.0), dt_steps=20)))
    assert fields.widths == {k: v.shape[-1] for k, v in decoded.items()}
    # the authors' (t, x0, y0), (x_hat, y_hat, dt) and all six; FC's 14 raw numbers
    widths = [fields.width(*n) for n in (PRIOR_INPUT, MOTION_INPUT, SELECT_INPUT, V1_PRIOR_INPUT, FC_INPUT)]
    assert widths == [3, 3, 6, 3, 14]
    pmc, v1, fc = PMCFilter(LAYOUT, motion="mlp"), PMCv1Filter(LAYOUT), FCFilter(LAYOUT)
    for h in HEADS:
        assert pmc.prior.embed[h][0].in_features == 3 and pmc.motion[h][0].in_features == 3
        assert pmc.gate[h][0].in_features == 6
    assert PMCFilter(LAYOUT).motion[HEADS[0]].in_features == 3
    assert (v1.prior[0].in_features, v1.motion[0].in_features, v1.confidence[0].in_features) == (3, 3, 6)
    assert fc.encoder[0].in_features == 14


def test_filters_take_full_observations_or_detection_fields_and_reject_others():
    torch.manual_seed(0)
    x = observation_with(last=(0, 2200.0, 2300.0, 0.0, 0.0), dt_steps=10)
    for model in (PMCFilter(LAYOUT), PMCv1Filter(LAYOUT), FCFilter(LAYOUT)):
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


OVERFIT = [
    ("pmc", {}), ("pmc", {"means": "sigmoid"}), ("pmc_v1", {}), ("fc", {}), ("fc", {"means": "clip"}),
    ("pmc", {"prior_input": "start_last", "motion_input": "estimate_last", "sigma_growth": True}),
]  # fmt: skip


@pytest.mark.parametrize(("arch", "hparams"), OVERFIT)
def test_each_model_overfits_a_tiny_dataset(arch, hparams):
    torch.manual_seed(0)
    x, y = tiny_problem()
    model = make_filter(arch, LAYOUT, **hparams)
    opt = torch.optim.Adam(model.parameters(), lr=1e-2)
    start = float(model.training_loss(x, y)[0].detach())
    best = start
    for _ in range(300):
        loss, _ = model.training_loss(x, y)
        opt.zero_grad()
        loss.backward()
        opt.step()
        best = min(best, float(loss.detach()))
    # the best loss, not the last: at lr 1e-2 Adam spikes, and which step a spike lands on
    # depends on the CPU's float rounding (pmc_v1 on an AMD EPYC: best -6.1, last +0.63)
    assert best < start - 3.0


ROUND_TRIP = [
    ("pmc", {}),
    ("pmc", {"means": "sigmoid", "sigma": "softplus", "gate": "scalar", "motion": "mlp", "prior_nll": False}),
    ("pmc", {"prior_input": "start_last", "motion_input": "estimate_last", "sigma_growth": True}),
    ("pmc_v1", {}),
    ("fc", {"means": "clip"}),
]


@pytest.mark.parametrize(("arch", "hparams"), ROUND_TRIP)
def test_checkpoint_round_trip_gives_identical_outputs(arch, hparams, tmp_path):
    torch.manual_seed(1)
    model = make_filter(arch, LAYOUT, hidden=12, **hparams)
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
    with pytest.raises(FilterCheckpointError, match=r"cut\.pt is not a filter checkpoint .*truncated"):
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
    with pytest.raises(ValueError, match="gate must be one of 'per_head', 'scalar'; got 'none'"):
        make_filter("pmc", LAYOUT, gate="none")
    with pytest.raises(ValueError, match="prior_nll must be True or False"):
        make_filter("pmc", LAYOUT, prior_nll="yes")
    with pytest.raises(ValueError, match="means must be one of 'sigmoid', 'clip'"):
        make_filter("fc", LAYOUT, means="linear")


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


# -- the authors' layout ---------------------------------------------------------------------


def dt_zero_rows(n: int = 256, seed: int = 0) -> tuple[torch.Tensor, torch.Tensor]:
    """Rows just detected (dt = 0): the motion estimate is the evader's exact position,
    including the map's corners."""
    rng = np.random.default_rng(seed)
    obs = np.zeros((n, LAYOUT.size), dtype=np.float32)
    pos = rng.uniform(0, 1, (n, 2))
    pos[:4] = [[0, 0], [1, 1], [0, 1], [1, 0]]
    obs[:, LAYOUT["last_detection"]] = np.column_stack(
        [rng.uniform(0, 0.5, n), pos, rng.uniform(-1, 1, (n, 2))]
    )
    obs[:, LAYOUT["previous_detection"]] = [-1, 0, 0, 0, 0]
    obs[:, LAYOUT["evader_start"]] = rng.uniform(0, 1, (n, 2))
    obs[:, LAYOUT["time_since_detection"]] = 0.0
    return torch.from_numpy(obs), torch.from_numpy(pos.astype(np.float32))


def set_copy_weights(model: PMCFilter) -> None:
    """Gates fully open to the motion branch; the means' motion embedding and head pass
    (x_hat, y_hat) through unchanged to every component's mean."""
    with torch.no_grad():
        for gate in model.gate.values():
            gate[-1].weight.zero_()
            gate[-1].bias.copy_(torch.tensor([-30.0, 30.0]))  # (prior, motion) logits
        motion = model.motion["means"]
        motion.weight.zero_()
        motion.bias.zero_()
        motion.weight[0, 0] = motion.weight[1, 1] = 1.0  # hidden 0, 1 = x_hat, y_hat (>= 0: ReLU passes)
        head = model.decoder.mean
        head.weight.zero_()
        head.bias.zero_()
        head.weight[0::2, 0] = head.weight[1::2, 1] = 1.0  # every mean = (hidden 0, hidden 1)


def top_mean_error(model: PMCFilter, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """``(B,)`` max-coordinate error of the heaviest component's mean."""
    mixture = model.predict(x)
    top = mixture.weights.argmax(dim=-1)
    return (mixture.means[torch.arange(len(x)), top] - y).abs().max(dim=-1).values


def test_the_authors_layout_copies_the_motion_estimate_at_dt_zero_and_a_sigmoid_cannot():
    x, y = dt_zero_rows()
    errors = {}
    for means in ("clip", "sigmoid"):
        torch.manual_seed(0)
        model = PMCFilter(LAYOUT, means=means)
        set_copy_weights(model)
        if means == "clip":
            # the linear path is the identity: every mean is x_hat, corners included
            torch.testing.assert_close(
                model.predict(x).means, y[:, None].expand(-1, 8, -1), rtol=0, atol=1e-6
            )
        else:
            torch.testing.assert_close(model.predict(x).means[:, 0], torch.sigmoid(y))
        # a few hundred Adam steps on the NLL from there
        opt = torch.optim.Adam(model.parameters(), lr=1e-2)
        for _ in range(200):
            loss, _ = model.training_loss(x, y)
            opt.zero_grad()
            loss.backward()
            opt.step()
        errors[means] = top_mean_error(model, x, y)
    assert errors["clip"].max() < 1e-3  # the copy is a minimum of the NLL: it stays
    # the sigmoid never reaches 0 or 1: at the corners it is far off, and off in the middle
    assert errors["sigmoid"][:4].min() > 1e-2 and errors["sigmoid"].median() > 1e-3


def test_gates_are_one_softmax_per_head_summing_to_one():
    torch.manual_seed(0)
    x, _ = tiny_problem(16)
    per_head = PMCFilter(LAYOUT).gates(x)
    assert set(per_head) == set(HEADS)
    for w in per_head.values():
        assert w.shape == (16, 2) and (w > 0).all()
        torch.testing.assert_close(w.sum(dim=-1), torch.ones(16))
    assert not torch.allclose(per_head["weights"], per_head["means"])  # separate gates
    scalar = PMCFilter(LAYOUT, gate="scalar").gates(x)
    assert scalar["weights"] is scalar["means"] is scalar["sigmas"]  # one alpha for all heads
    torch.testing.assert_close(scalar["means"].sum(dim=-1), torch.ones(16))


def test_the_authors_layout_has_their_parameters():
    shapes = {n: tuple(p.shape) for n, p in PMCFilter(LAYOUT).named_parameters()}
    for h in HEADS:
        assert shapes[f"motion.{h}.weight"] == (16, 3)  # one Linear(3, 16) per head
        assert shapes[f"gate.{h}.0.weight"] == (16, 6) and shapes[f"gate.{h}.2.weight"] == (2, 16)
        assert shapes[f"prior.embed.{h}.0.weight"] == (16, 3) and shapes[f"prior.embed.{h}.2.weight"] == (
            16,
            16,
        )
    for part in ("decoder", "prior.decoder"):  # the combined heads and the prior's own
        assert shapes[f"{part}.logits.weight"] == (8, 16) and shapes[f"{part}.mean.weight"] == (16, 16)
        assert shapes[f"{part}.sigma.weight"] == (16, 16)
    assert len(shapes) == 3 * 2 + 3 * 4 + 3 * 4 + 2 * 6


def param_shapes(**hparams) -> dict[str, tuple[int, ...]]:
    return {n: tuple(p.shape) for n, p in PMCFilter(LAYOUT, **hparams).named_parameters()}


@pytest.mark.parametrize(
    ("switch", "value", "part"),
    [("gate", "scalar", "gate."), ("motion", "mlp", "motion."), ("means", "sigmoid", None),
     ("sigma", "softplus", None), ("prior_nll", False, None)],
)  # fmt: skip
def test_each_ablation_switch_changes_only_the_part_it_names(switch, value, part):
    default, changed = param_shapes(), param_shapes(**{switch: value})
    differ = {n for n in default.keys() | changed.keys() if default.get(n) != changed.get(n)}
    if part is None:  # a parametrisation or a loss term: the same parameters
        assert not differ
    else:
        assert differ and all(n.startswith(part) for n in differ), differ
    assert PMCFilter(LAYOUT, **{switch: value}).hparams == {**PMCFilter(LAYOUT).hparams, switch: value}


@pytest.mark.parametrize(
    ("switch", "value", "changes"), [("means", "sigmoid", "means"), ("sigma", "softplus", "sigmas")]
)
def test_the_parametrisation_switches_change_only_their_output(switch, value, changes):
    torch.manual_seed(0)
    a = PMCFilter(LAYOUT)
    b = PMCFilter(LAYOUT, **{switch: value})
    b.load_state_dict(a.state_dict())
    x, _ = tiny_problem(64)
    out_a, out_b = a.predict(x)._asdict(), b.predict(x)._asdict()
    for name in out_a:
        assert torch.equal(out_a[name], out_b[name]) == (name != changes), name


def test_the_prior_nll_changes_the_loss_not_the_reported_nll_and_detaches_the_prior():
    torch.manual_seed(0)
    with_term = PMCFilter(LAYOUT)
    without = PMCFilter(LAYOUT, prior_nll=False)
    without.load_state_dict(with_term.state_dict())
    x, y = tiny_problem(64)
    for u, v in zip(with_term.predict(x), without.predict(x), strict=True):
        assert torch.equal(u, v)  # the same combined mixture
    loss_a, nll_a = with_term.training_loss(x, y)
    loss_b, nll_b = without.training_loss(x, y)
    prior_own = mixture_nll(with_term.prior(with_term.inputs(x)["prior"]), y)
    torch.testing.assert_close(nll_a, nll_b, rtol=0, atol=0)
    torch.testing.assert_close(nll_a, mixture_nll(with_term(x), y))  # the combined model's only
    torch.testing.assert_close(loss_a, nll_a + prior_own)
    assert torch.equal(loss_b, nll_b)
    # the authors detach the prior embedding: the combined NLL alone does not train the prior
    nll_a.backward()
    assert all(p.grad is None for p in with_term.prior.parameters())
    nll_b.backward()  # without the term nothing is detached: the prior learns through it
    assert all(p.grad is not None for p in without.prior.embed.parameters())


def test_fc_means_modes_share_parameters_and_clip_reaches_the_map_edges():
    torch.manual_seed(0)
    sig = FCFilter(LAYOUT)
    clip = FCFilter(LAYOUT, means="clip")
    assert sig.hparams["means"] == "sigmoid" and clip.hparams["means"] == "clip"
    clip.load_state_dict(sig.state_dict())  # the same parameters
    with torch.no_grad():
        for model in (sig, clip):
            model.decoder.mean.bias[0::2] = -5.0  # raw x means far below the map
            model.decoder.mean.bias[1::2] = 5.0  # raw y means far above it
    x, _ = tiny_problem(16)
    m_sig, m_clip = sig.predict(x).means, clip.predict(x).means
    assert ((m_sig > 0) & (m_sig < 1)).all()
    assert (m_clip[..., 0] == 0).all() and (m_clip[..., 1] == 1).all()
